"""`habjax winds fetch --bbox/--around`: only the region is stored, and it is the same wind.

Against the loopback bucket of the real GFS GRIB2 files (tests.forecast_server)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from habjax.winds.crop import box_covers
from habjax.winds.fetch import fetch_forecast, read_index
from habjax.winds.forecast import resolve_forecast
from habjax.winds.gridded import read_gridded
from tests.forecast_server import gfs_bucket

CYCLE = datetime(2011, 10, 8, 0, tzinfo=UTC)  # gfs.grb: +72 h
BOX = (30.0, 50.0, -115.0, -95.0)


@pytest.fixture()
def served(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    with gfs_bucket(tmp_path / "www", monkeypatch) as srv:
        srv.grib = srv.www / "gfs.20111008/00/atmos/gfs.t00z.pgrb2.0p25.f072"  # type: ignore[attr-defined]
        yield srv


def test_unknown_model_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="model: unknown 'gfs'"):
        fetch_forecast("gfs", CYCLE, [72])


def test_box_covers() -> None:
    assert box_covers(None, BOX) and not box_covers(BOX, None)
    assert box_covers(BOX, (35.0, 45.0, 250.0, 260.0))  # the other longitude convention
    assert not box_covers(BOX, (35.0, 45.0, -120.0, -100.0))
    assert not box_covers(BOX, (25.0, 45.0, -110.0, -100.0))
    assert box_covers((0.0, 10.0, 170.0, -170.0), (2.0, 8.0, 175.0, 185.0))  # antimeridian


def test_fetch_with_a_box_stores_only_the_box(served) -> None:
    res = fetch_forecast("gfs-0p25", CYCLE, [72], bbox=BOX)
    (path,) = res.files
    assert path.suffix == ".nc" and path.is_file()
    assert not path.with_name("gfs.t00z.pgrb2.0p25.f072.grib2").exists()  # global not kept
    glob_bytes = served.grib.stat().st_size
    assert path.stat().st_size < 0.05 * glob_bytes
    (rec,) = read_index()["files"].values()
    assert rec["bbox"] == list(BOX) and rec["global_bytes"] > rec["size"]
    # The same wind as the global file read with that box: bitwise.
    cropped = read_gridded([path], bbox=BOX)
    ref = read_gridded([served.grib], bbox=BOX)
    np.testing.assert_array_equal(np.asarray(cropped.data), np.asarray(ref.data))
    assert cropped.lat_range_deg == ref.lat_range_deg
    assert cropped.lon_range_deg == ref.lon_range_deg
    # A request inside the box is served from it (no download); a wider one is not.
    n = len(served.log)
    again = fetch_forecast("gfs-0p25", CYCLE, [72], bbox=(35.0, 45.0, 250.0, 260.0))
    assert again.files == [path] and len(served.log) == n and not again.downloaded
    t = datetime(2011, 10, 11, 0, tzinfo=UTC).timestamp()
    fw = resolve_forecast("gfs", t, t, now=CYCLE, bbox=(35.0, 45.0, -110.0, -100.0), fetch=False)
    assert fw.files == (path,)
    with pytest.raises(ValueError, match="not in the cache"):
        resolve_forecast("gfs", t, t, now=CYCLE, bbox=(20.0, 45.0, -110.0, -100.0), fetch=False)


def test_cli_around_crops(served) -> None:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.run(
        [sys.executable, "-m", "habjax.cli", "winds", "fetch", "--model", "gfs"]
        + ["--cycle", "2011-10-08T00", "--hours", "72", "--around", "40,-105"]
        + ["--radius-km", "500", "--json", "--no-progress"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    (f,) = doc["files"]
    assert f.endswith(".nc") and Path(f).stat().st_size < 0.05 * served.grib.stat().st_size
    lat_min, lat_max, west, east = doc["bbox"]
    assert lat_min < 40.0 - 4.0 and lat_max > 40.0 + 4.0 and west < -110.0 and east > -100.0
