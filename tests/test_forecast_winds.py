"""`--winds gfs`: the newest cached or fetched cycle, fallback with a warning, the provider."""

from __future__ import annotations

import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from habjax.winds.fetch import read_index
from habjax.winds.forecast import WindsProvider, hours_for, resolve_forecast
from habjax.winds.sources import MODELS
from tests.forecast_server import gfs_bucket

VALID_A = datetime(2011, 10, 11, 0, tzinfo=UTC).timestamp()  # cycle 2011-10-08 00Z +72 h


@pytest.fixture()
def served(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    with gfs_bucket(tmp_path / "www", monkeypatch, bound=True) as srv:
        yield srv


def test_hours_bracket_the_flight() -> None:
    m = MODELS["gfs-0p25"]
    c = datetime(2026, 12, 16, 6, tzinfo=UTC)
    t = c.timestamp()
    assert hours_for(m, c, t + 4 * 3600, t + 7.5 * 3600) == [3, 6, 9]
    assert hours_for(m, c, t + 3 * 3600, t + 3 * 3600) == [3]
    with pytest.raises(ValueError, match="before cycle"):
        hours_for(m, c, t - 1, t)
    with pytest.raises(ValueError, match="last forecast hour"):
        hours_for(m, c, t, t + 400 * 3600)


def test_falls_back_to_an_older_cycle_with_a_warning(served) -> None:
    warnings: list[str] = []
    now = datetime(2011, 10, 8, 13, 0, tzinfo=UTC)
    fw = resolve_forecast("gfs", VALID_A, VALID_A, now=now, warn=warnings.append)
    assert fw.cycle == datetime(2011, 10, 8, 0, tzinfo=UTC) and fw.model == "gfs-0p25"
    assert fw.age_h(VALID_A) == 72.0
    assert "72.0 h old at launch" in fw.describe(VALID_A)
    (w,) = warnings
    assert "using gfs-0p25 cycle 2011-10-08 00Z, 12 h older" in w
    assert "2011-10-08 12Z: not published" in w and "2011-10-08 06Z: not published" in w
    assert fw.wind.source == "GFS 0.25 deg cycle 2011-10-08 00Z"
    assert fw.wind.describe().startswith("GFS 0.25 deg cycle 2011-10-08 00Z: 1 times")
    # The fetched cycle is now in the cache: without fetching it is found again, and a
    # prediction flies on it (one valid time: used for the whole flight).
    n = len(served.log)
    again = resolve_forecast("gfs", VALID_A, VALID_A, now=now, fetch=False, warn=warnings.append)
    assert again.cycle == fw.cycle and len(served.log) == n
    np.testing.assert_array_equal(np.asarray(again.wind.data), np.asarray(fw.wind.data))
    import habjax

    pred = habjax.predict(habjax.Launch(40.0, -105.0, 1600.0, VALID_A), winds=again.wind)
    assert pred.wind_source.startswith("GFS 0.25 deg cycle 2011-10-08 00Z")
    assert pred.flags["landed"] and not pred.flags["left_domain"]
    assert pred.landing is not None and abs(pred.landing["latitude"] - 40.0) < 5.0


def test_no_cycle_anywhere_names_every_attempt(served) -> None:
    now = datetime(2011, 10, 8, 13, 0, tzinfo=UTC)
    with pytest.raises(ValueError, match=r"no gfs-0p25 cycle covers .*not in the cache"):
        resolve_forecast("gfs", VALID_A, VALID_A, now=now, fetch=False)
    assert read_index()["files"] == {}


def test_provider_swaps_in_a_newer_cycle(served) -> None:
    clock = {"now": datetime(2011, 1, 10, 13, 0, tzinfo=UTC)}
    p = WindsProvider("gfs", horizon_h=0.0, now=lambda: clock["now"], max_back_cycles=24)
    # At 2011-01-15 12Z (= 12Z + 120 h) the 2011-01-10 12Z cycle covers "now".
    clock["now"] = datetime(2011, 1, 15, 12, 0, tzinfo=UTC)
    first = p.current()
    assert first.cycle == datetime(2011, 1, 10, 12, tzinfo=UTC)
    assert p.refresh() is False and p.current() is first  # nothing newer yet
    clock["now"] = datetime(2011, 10, 11, 0, 0, tzinfo=UTC)  # a newer cycle covers now
    held = p.current()  # a request in flight keeps its value across the swap
    assert p.refresh() is True
    assert p.current().cycle == datetime(2011, 10, 8, 0, tzinfo=UTC)
    assert held is first


def test_cli_predict_without_a_cached_cycle_is_a_clear_error(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "habjax.cli", "predict", "--launch-latitude", "40"]
        + ["--launch-longitude", "-105", "--launch-datetime", "2011-10-11T00:00:00Z"]
        + ["--winds", "gfs", "--no-fetch"],
        capture_output=True,
        text=True,
        timeout=300,
        env={**__import__("os").environ, "HABJAX_CACHE_DIR": str(tmp_path / "empty")},
    )
    assert proc.returncode == 2, proc.stderr
    assert "--winds: winds: no gfs-0p25 cycle covers" in proc.stderr
    assert "fetching is off" in proc.stderr and "Traceback" not in proc.stderr
