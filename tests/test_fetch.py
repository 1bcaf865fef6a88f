"""`habjax winds fetch` end to end against a loopback server of real GFS GRIB2 files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from habjax.winds.fetch import CycleNotPublished, FetchError, fetch_forecast, read_index
from tests.conftest import REPO_ROOT
from tests.forecast_server import corrupt_message_end, gfs_bucket

A = "gfs.20111008/00/atmos/gfs.t00z.pgrb2.0p25.f072"  # cycle 2011-10-08 00Z, +72 h
B = "gfs.20110110/12/atmos/gfs.t12z.pgrb2.0p25.f120"  # cycle 2011-01-10 12Z, +120 h


@pytest.fixture()
def served(tmp_path: Path):
    with gfs_bucket(tmp_path / "www") as srv:
        yield srv, srv.www, srv.messages


def _wanted(msgs: list[dict]) -> list[dict]:
    """Messages the predictor needs, found independently of habjax's index parser."""
    keep = [
        m
        for m in msgs
        if (m["tol"] == "isobaricInhPa" and m["short"] in ("gh", "t", "u", "v"))
        or (m["tol"] == "surface" and m["short"] == "orog")
    ]
    return sorted(keep, key=lambda m: m["offset"])


def _wanted_messages(msgs: list[dict]) -> list[dict]:
    """One per GRIB message (u and v share a multi-field message in NCEP files)."""
    return list({m["offset"]: m for m in _wanted(msgs)}.values())


def _expected_bytes(www: Path, stem: str, msgs: list[dict]) -> bytes:
    data = (www / stem).read_bytes()
    # Each message's length from its own GRIB2 section 0 (octets 9-16, WMO FM 92).
    size = lambda off: int.from_bytes(data[off + 8 : off + 16], "big")
    return b"".join(
        data[m["offset"] : m["offset"] + size(m["offset"])] for m in _wanted_messages(msgs)
    )


def test_byte_range_subset_is_exactly_the_needed_messages(served, tmp_path: Path) -> None:
    srv, www, msgs = served
    root = tmp_path / "cache"
    seen: list[tuple[int, int]] = []
    res = fetch_forecast(
        "gfs-0p25",
        "2011-10-08T00",
        [72],
        base_url=srv.url,
        root=root,
        progress=lambda done, total: seen.append((done, total)),
    )
    (path,) = res.files
    assert path == root / "gfs-0p25" / "2011100800" / "gfs.t00z.pgrb2.0p25.f072.grib2"
    body = path.read_bytes()
    assert body == _expected_bytes(www, A, msgs[A])
    assert len(_wanted(msgs[A])) == 4 * 26 + 1  # gh, t, u, v on 26 levels, surface height
    assert len(_wanted_messages(msgs[A])) == 3 * 26 + 1  # u and v share a message
    assert res.bytes_downloaded == len(body) < 0.6 * (www / A).stat().st_size
    assert seen[-1][0] == len(body)  # progress(done, total) [bytes] reached the end
    gets = [r for r in srv.log if r[0] == "GET" and r[1] == "/" + A]
    assert gets and all(r[2] is not None and r[2].startswith("bytes=") for r in gets)
    rec = read_index(root)["files"]["gfs-0p25/2011100800/gfs.t00z.pgrb2.0p25.f072.grib2"]
    assert rec["cycle"] == "2011-10-08T00Z" and rec["valid_time"] == "2011-10-11T00Z"
    assert rec["size"] == len(body) and rec["messages"] == 79
    # A second fetch finds the file in the cache and downloads nothing.
    n = len(srv.log)
    again = fetch_forecast("gfs-0p25", "2011-10-08T00", [72], base_url=srv.url, root=root)
    assert again.files == [path] and again.downloaded == [] and len(srv.log) == n
    # The subset decodes as winds: 26 levels from 1000 to 10 hPa.
    from habjax.winds.gridded import open_pressure_levels

    fields = open_pressure_levels(path, None, None, None)
    assert np.asarray(fields["pressure_pa"]).size == 26


def test_cycle_not_published(served, tmp_path: Path) -> None:
    srv, _, _ = served
    with pytest.raises(CycleNotPublished, match=r"gfs-0p25 cycle 2011-10-08 06Z is not published"):
        fetch_forecast("gfs-0p25", "2011100806", [72], base_url=srv.url, root=tmp_path / "c")
    # The CLI says the same, exit status 2, no traceback.
    proc = subprocess.run(
        [sys.executable, "-m", "habjax.cli", "winds", "fetch", "--model", "gfs-0p25"]
        + ["--cycle", "2011-10-08T06", "--hours", "72", "--base-url", srv.url]
        + ["--cache-dir", str(tmp_path / "c")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert "not published" in proc.stderr and "Traceback" not in proc.stderr


def test_latest_falls_back_to_an_older_published_cycle(served, tmp_path: Path) -> None:
    srv, _, _ = served
    now = datetime(2011, 10, 8, 13, 0, tzinfo=UTC)  # 12Z and 06Z not published yet
    res = fetch_forecast("gfs-0p25", "latest", [72], base_url=srv.url, root=tmp_path / "c", now=now)
    assert res.cycle == datetime(2011, 10, 8, 0, tzinfo=UTC)
    tried = [r[1] for r in srv.log if r[1].endswith(".idx")]
    assert tried[:3] == [
        "/gfs.20111008/12/atmos/gfs.t12z.pgrb2.0p25.f072.idx",
        "/gfs.20111008/06/atmos/gfs.t06z.pgrb2.0p25.f072.idx",
        "/" + A + ".idx",
    ]
    with pytest.raises(CycleNotPublished, match="no cycle with forecast hour 72"):
        fetch_forecast(
            "gfs-0p25",
            "latest",
            [72],
            base_url=srv.url,
            root=tmp_path / "c2",
            now=datetime(2011, 10, 20, tzinfo=UTC),
            max_back_cycles=4,
        )


def test_truncated_download_resumes_where_it_stopped(served, tmp_path: Path) -> None:
    srv, www, msgs = served
    root = tmp_path / "cache"
    srv.faults.cut["/" + A] = 10_000  # the first ranged response stops after 10 kB
    with pytest.raises(FetchError, match="interrupted.*run again to resume"):
        fetch_forecast("gfs-0p25", "2011-10-08T00", [72], base_url=srv.url, root=root, retries=0)
    dest = root / "gfs-0p25" / "2011100800" / "gfs.t00z.pgrb2.0p25.f072.grib2"
    part = dest.with_name(dest.name + ".part")
    assert part.stat().st_size == 10_000 and not dest.exists()
    assert read_index(root)["files"] == {}
    first = [r[2] for r in srv.log if r[1] == "/" + A and r[0] == "GET"]
    res = fetch_forecast("gfs-0p25", "2011-10-08T00", [72], base_url=srv.url, root=root)
    ranges = [r[2] for r in srv.log if r[1] == "/" + A and r[0] == "GET"][len(first) :]
    start0 = int(first[0].removeprefix("bytes=").split("-")[0])
    assert int(ranges[0].removeprefix("bytes=").split("-")[0]) == start0 + 10_000
    assert res.bytes_downloaded == dest.stat().st_size - 10_000
    assert dest.read_bytes() == _expected_bytes(www, A, msgs[A])
    assert not part.exists()
    # The automatic retry resumes within one call, too.
    srv.faults.cut["/" + B] = 5_000
    res = fetch_forecast("gfs-0p25", "2011-01-10T12", [120], base_url=srv.url, root=root)
    assert res.files[0].read_bytes() == _expected_bytes(www, B, msgs[B])


def test_corrupt_file_is_rejected(served, tmp_path: Path) -> None:
    srv, www, msgs = served
    victim = _wanted_messages(msgs[A])[10]
    data = (www / A).read_bytes()
    length = int.from_bytes(data[victim["offset"] + 8 : victim["offset"] + 16], "big")
    corrupt_message_end(www / A, victim["offset"], length)
    root = tmp_path / "cache"
    with pytest.raises(FetchError, match=r"rejected.*corrupt GRIB message 11"):
        fetch_forecast("gfs-0p25", "2011-10-08T00", [72], base_url=srv.url, root=root)
    out = root / "gfs-0p25" / "2011100800"
    assert sorted(p.name for p in out.iterdir()) == []  # no file, no .part left
    assert read_index(root)["files"] == {}


def test_cache_index_survives_a_killed_fetch(served, tmp_path: Path) -> None:
    srv, www, msgs = served
    root = tmp_path / "cache"
    fc = root / "forecasts"  # what --cache-dir root puts the forecasts in
    fetch_forecast("gfs-0p25", "2011-01-10T12", [120], base_url=srv.url, root=fc)
    srv.faults.stall["/" + A] = 8_000  # the fetch hangs after 8 kB ...
    env = {**os.environ, "HABJAX_CACHE_DIR": str(tmp_path / "unused")}
    cmd = [sys.executable, "-m", "habjax.cli", "winds", "fetch", "--model", "gfs-0p25"]
    cmd += ["--cycle", "2011100800", "--hours", "72", "--base-url", srv.url]
    cmd += ["--cache-dir", str(root), "--no-progress"]
    proc = subprocess.Popen(cmd, env=env, cwd=REPO_ROOT, stderr=subprocess.PIPE)
    part = fc / "gfs-0p25" / "2011100800" / "gfs.t00z.pgrb2.0p25.f072.grib2.part"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and not (part.exists() and part.stat().st_size >= 8_000):
        time.sleep(0.05)
    assert part.exists(), proc.stderr.read().decode() if proc.poll() is not None else "no part"
    os.kill(proc.pid, signal.SIGKILL)  # ... and is killed mid-file
    proc.wait(timeout=30)
    srv.faults.stall.clear()
    # The index is intact JSON listing only the complete file.
    index = json.loads((fc / "index.json").read_text())
    assert list(index["files"]) == ["gfs-0p25/2011011012/gfs.t12z.pgrb2.0p25.f120.grib2"]
    assert not any(p.name.startswith(".index.") for p in fc.iterdir())
    res = fetch_forecast("gfs-0p25", "2011100800", [72], base_url=srv.url, root=fc)
    assert res.files[0].read_bytes() == _expected_bytes(www, A, msgs[A])
    assert res.bytes_downloaded < res.files[0].stat().st_size  # resumed, not restarted
    assert len(read_index(fc)["files"]) == 2


def test_public_layouts_and_ecmwf_index() -> None:
    """URLs as the providers publish them (the paths Herbie and ecmwf-opendata use)."""
    from habjax.winds.sources import MODELS, parse_index, select_messages

    c = datetime(2026, 12, 16, 6, tzinfo=UTC)
    gfs = MODELS["gfs-0p50"]
    assert gfs.url(gfs.base_url, c, 3) == (
        "https://noaa-gfs-bdp-pds.s3.amazonaws.com/gfs.20261216/06/atmos/gfs.t06z.pgrb2.0p50.f003"
    )
    gefs = MODELS["gefs"]
    assert gefs.url(gefs.base_url, c, 12, 7) == (
        "https://noaa-gefs-pds.s3.amazonaws.com/gefs.20261216/06/atmos/pgrb2ap5/"
        "gep07.t06z.pgrb2a.0p50.f012"
    )
    assert gefs.file_name(c, 12, 0).startswith("gec00.")
    ifs = MODELS["ecmwf-ifs"]
    url = ifs.url(ifs.base_url, c, 24)
    assert url == (
        "https://data.ecmwf.int/forecasts/20261216/06z/ifs/0p25/scda/"
        "20261216060000-24h-scda-fc.grib2"
    )
    assert ifs.index_url(url).endswith("-24h-scda-fc.index")
    lines = [
        {"param": p, "levtype": "pl", "levelist": str(lev), "_offset": 1000 * i, "_length": 900}
        for i, (p, lev) in enumerate((p, lev) for lev in (1000, 500) for p in "u v gh t r".split())
    ]
    lines.append({"param": "2t", "levtype": "sfc", "_offset": 99000, "_length": 10})
    entries = parse_index("\n".join(json.dumps(x) for x in lines), "ecmwf")
    sel = select_messages(entries)
    assert [(e.var, e.pressure_hpa) for e in sel] == [
        (v, p) for p in (1000.0, 500.0) for v in ("u", "v", "gh", "t")
    ]
    with pytest.raises(ValueError, match="fewer than two pressure levels"):
        select_messages([e for e in entries if e.var != "t"])
