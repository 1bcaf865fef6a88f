"""``habjax terrain fetch``: Copernicus GLO-90 tiles from a loopback server in the real
bucket layout, made from matplotlib's real DEMs (``tests/dem_files.py``).

The server (``tests/forecast_server.py``, a real ``http.server`` thread on 127.0.0.1
answering HEAD and ranged GET with S3-style ETags) serves ``tileList.txt`` and
``{name}/{name}.tif`` for three tiles: N36 W085 (the Jacksboro fault DEM, 3", its values
exactly), N48 W126 and N48 W125 (Salish Sea topography and bathymetry). N47 W126 is the
open Pacific: not listed, as on the real bucket, where ocean has no tile.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from dem_files import jacksboro, topobathy, write_geotiff, write_glo90_tile
from forecast_server import ForecastServer

from habjax.terrain import load_terrain
from habjax.terrain.fetch import (
    TerrainFetchError,
    fetch_tiles,
    read_index,
    terrain_cache_dir,
    tile_name,
    tiles_in_bbox,
)

JB_TILE = tile_name(36, -85)
SEA_TILE = tile_name(47, -126)
JB_BOX = (36.44, -84.42, 36.74, -84.07)  # the Jacksboro DEM and a margin
SALISH_BOX = (47.5, -125.9, 48.99, -125.1)  # N47 W126 (sea), N48 W126
REPO = Path(__file__).resolve().parents[1]


def _path(name: str) -> str:
    return f"/{name}/{name}.tif"


@pytest.fixture(scope="module")
def jb() -> dict:
    return jacksboro()


@pytest.fixture(scope="module")
def bucket(tmp_path_factory, jb) -> tuple[Path, dict[str, str]]:
    """The served tree and each tile's MD5 (its ETag, as S3 records at upload)."""
    root = tmp_path_factory.mktemp("glo90")
    tb = topobathy()
    tiles = [write_glo90_tile(root, jb, 36, -85)]
    tiles += [write_glo90_tile(root, tb, 48, lon) for lon in (-126, -125)]
    (root / "tileList.txt").write_text("".join(f"{p.stem}\n" for p in tiles))
    etags = {_path(p.stem): hashlib.md5(p.read_bytes()).hexdigest() for p in tiles}
    return root, etags


@pytest.fixture
def server(bucket, tmp_path, monkeypatch):
    """A fresh copy of the bucket (a test may corrupt it) and an empty cache."""
    import shutil

    root = tmp_path / "bucket"
    shutil.copytree(bucket[0], root)
    monkeypatch.setenv("HABJAX_CACHE_DIR", str(tmp_path / "cache"))
    with ForecastServer(root, etags=bucket[1]) as srv:
        monkeypatch.setenv("HABJAX_TERRAIN_BASE_URL", srv.url)
        srv.root = root  # type: ignore[attr-defined]
        yield srv


def test_terrain_package_and_help_import_no_jax():
    """``import habjax.terrain`` (settings, indexing, fetching) and ``habjax terrain
    --help`` leave jax unloaded: only building a Terrain (the jit-able lookup) needs it."""
    code = (
        "import sys, json, contextlib, io\n"
        "import habjax.terrain, habjax.terrain.fetch\n"
        "from habjax.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    rc = [main(['terrain', '--help']), main(['terrain', 'fetch', '--help'])]\n"
        "print(json.dumps([rc, 'jax' in sys.modules, 'equinox' in sys.modules]))"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == [[0, 0], False, False]


def test_tile_names_follow_the_bucket_layout():
    assert tile_name(36, -85) == "Copernicus_DSM_COG_30_N36_00_W085_00_DEM"
    assert tile_name(-14, 172) == "Copernicus_DSM_COG_30_S14_00_E172_00_DEM"
    assert tiles_in_bbox(JB_BOX) == [(36, -85)]
    assert tiles_in_bbox((10.5, 179.5, 11.5, 180.5)) == [
        (10, 179), (10, -180), (11, 179), (11, -180)
    ]  # fmt: skip


def test_fetch_lands_the_real_values_in_the_cache(server, jb):
    seen: list[tuple[int, int]] = []
    res = fetch_tiles(JB_BOX, progress=lambda done, total: seen.append((done, total)))
    assert res.tiles == {JB_TILE: "tile"} and res.downloaded == [JB_TILE]
    gets = [(m, p) for m, p, _ in server.log]
    assert ("GET", "/tileList.txt") in gets and ("GET", _path(JB_TILE)) in gets
    root = terrain_cache_dir()
    assert root.stat().st_mode & 0o777 == 0o700
    rec = read_index()["tiles"][JB_TILE]
    assert rec["md5"] == server.httpd.etags[_path(JB_TILE)]
    assert rec["size"] == (server.root / JB_TILE / f"{JB_TILE}.tif").stat().st_size
    # progress(done, total) [bytes]: rising to the tile's size.
    assert seen[-1] == (rec["size"], rec["size"]) and len(seen) >= 2
    assert all(a[0] < b[0] for a, b in zip(seen, seen[1:], strict=False))
    # --terrain cache: the tile's heights are the Jacksboro DEM's at its nodes.
    t = load_terrain("cache", bbox=JB_BOX)
    lat, lon = np.meshgrid(jb["lat"][::7], jb["lon"][::7], indexing="ij")
    h = np.asarray(t.height(lat.ravel(), lon.ravel()))
    assert np.allclose(h, jb["z"][::7, ::7].ravel(), atol=1e-3)
    # A second fetch of the same box asks the server nothing.
    n = len(server.log)
    assert fetch_tiles(JB_BOX).downloaded == []
    assert len(server.log) == n


def test_a_truncated_download_resumes_with_a_range_request(server):
    path = _path(JB_TILE)
    server.faults.cut[path] = 100_000
    with pytest.raises(TerrainFetchError, match="run again to resume"):
        fetch_tiles(JB_BOX, retries=0)
    part = terrain_cache_dir() / f"{JB_TILE}.tif.part"
    assert part.stat().st_size == 100_000
    assert JB_TILE not in read_index()["tiles"]
    fetch_tiles(JB_BOX)
    ranges = [r for m, p, r in server.log if m == "GET" and p == path]
    assert ranges[-1].startswith("bytes=100000-")
    assert not part.exists()
    rec = read_index()["tiles"][JB_TILE]
    assert rec["md5"] == server.httpd.etags[path]


def test_a_corrupt_tile_is_rejected(server):
    tif = server.root / JB_TILE / f"{JB_TILE}.tif"
    raw = bytearray(tif.read_bytes())
    raw[len(raw) // 2 : len(raw) // 2 + 64] = bytes(64)  # damaged after upload
    tif.write_bytes(bytes(raw))
    with pytest.raises(TerrainFetchError, match="MD5 .* differs from the server's ETag"):
        fetch_tiles(JB_BOX)
    cache = terrain_cache_dir()
    assert not list(cache.glob("*.tif*")) and JB_TILE not in read_index()["tiles"]
    # A well-formed GeoTIFF of another tile under this name (its ETag its own MD5):
    # rejected by its grid.
    other = server.root / tile_name(48, -126) / f"{tile_name(48, -126)}.tif"
    tif.write_bytes(other.read_bytes())
    server.httpd.etags[_path(JB_TILE)] = hashlib.md5(tif.read_bytes()).hexdigest()
    with pytest.raises(TerrainFetchError, match="is not tile"):
        fetch_tiles(JB_BOX)
    # Not a GeoTIFF at all (an HTML error page with a 200).
    tif.write_bytes(b"<html>rate limited</html>" * 40)
    server.httpd.etags.pop(_path(JB_TILE))
    with pytest.raises(TerrainFetchError, match="does not decode as a GeoTIFF"):
        fetch_tiles(JB_BOX)
    assert not list(cache.glob("*.tif*"))


def test_an_ocean_tile_is_sea_level_and_flagged(server):
    res = fetch_tiles(SALISH_BOX)
    assert res.tiles == {SEA_TILE: "sea", tile_name(48, -126): "tile"}
    assert ("HEAD", _path(SEA_TILE), None) not in server.log  # the list said so
    assert read_index()["tiles"][SEA_TILE]["status"] == "sea"
    t = load_terrain("cache", bbox=SALISH_BOX)
    # Open Pacific off Washington; the highest node of Vancouver Island in the box.
    tb = topobathy()
    in_lat = (tb["lat"] > 48.0) & (tb["lat"] < 48.99)
    sub = np.ix_(in_lat, (tb["lon"] > -125.9) & (tb["lon"] < -125.1))
    i, j = np.unravel_index(np.argmax(tb["z"][sub]), tb["z"][sub].shape)
    peak_lat, peak_lon = tb["lat"][sub[0]][i, 0], tb["lon"][sub[1]][0, j]
    lat, lon = np.array([47.6, peak_lat]), np.array([-125.5, peak_lon])
    h = np.asarray(t.height(lat, lon))
    assert h[0] == 0.0 and not bool(t.covers(lat, lon)[0])
    assert bool(t.covers(lat, lon)[1]) and h[1] == pytest.approx(tb["z"][sub].max(), abs=30.0)


def test_a_box_without_cached_tiles_is_the_fallback_flagged(server, jb):
    """--terrain cache where no cached tile reaches (it raised): a cache of sea tiles
    only, then a cache holding the Jacksboro tile and a box 500 km east of it. The
    ground there is the fallback (0 m, or the one given), flagged as outside."""
    from habjax.terrain import TerrainSetting, terrain_from_grid

    sea_box = (47.1, -125.9, 47.9, -125.1)
    assert fetch_tiles(sea_box).tiles == {SEA_TILE: "sea"}
    lat, lon = np.array([47.5, 47.2]), np.array([-125.5, -125.8])
    t = load_terrain("cache", bbox=sea_box)
    assert np.all(t.height(lat, lon) == 0.0) and not t.covers(lat, lon).any()
    fetch_tiles(JB_BOX)
    t = TerrainSetting("cache").load(around=(38.0, -77.0))
    lat, lon = np.array([38.0, 37.5]), np.array([-77.0, -75.0])
    assert np.all(t.height(lat, lon) == 0.0) and not t.covers(lat, lon).any()
    assert list(t.source_names(lat, lon)) == ["constant", "constant"]
    # A fallback grid answers there instead (a real one: the Jacksboro heights moved).
    moved = terrain_from_grid(jb["lat"] + 1.5, jb["lon"] + 7.3, jb["z"], name="moved")
    t = load_terrain("cache", around=(38.0, -77.0), fallback=moved)
    np.testing.assert_allclose(t.height(lat[:1], lon[:1]), moved.height(lat[:1], lon[:1]))
    assert not t.covers(lat, lon).any() and t.source_names(lat, lon)[0] == "moved"


def test_the_index_survives_a_killed_fetch(server, tmp_path):
    """A fetch killed (SIGKILL) in the middle of its second tile: the index lists the
    first tile only, the second's bytes wait in its .part, and the next run resumes."""
    box = (48.2, -125.9, 48.8, -124.1)  # N48 W126 then N48 W125
    first, second = tile_name(48, -126), tile_name(48, -125)
    server.faults.stall[_path(second)] = 200_000
    env = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu"}
    cmd = [sys.executable, "-m", "habjax.cli", "terrain", "fetch", "--no-progress"]
    cmd += ["--bbox", ",".join(map(str, box))]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    part = Path(os.environ["HABJAX_CACHE_DIR"]) / "terrain" / f"{second}.tif.part"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if part.exists() and part.stat().st_size >= 150_000:  # less what is buffered
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    server.faults.stall.clear()
    index = json.loads((terrain_cache_dir() / "index.json").read_text())
    assert set(index["tiles"]) == {first}
    kept = part.stat().st_size
    assert 150_000 <= kept <= 200_000
    res = fetch_tiles(box)
    assert res.downloaded == [second]
    rng = [r for m, p, r in server.log if m == "GET" and p == _path(second)][-1]
    assert rng.startswith(f"bytes={kept}-")
    assert set(read_index()["tiles"]) == {first, second}


def test_cli_fetch_then_predict_on_the_cache(server, shared_data, tmp_path, jb, capsys):
    """``habjax terrain fetch --around`` then ``habjax predict --terrain cache``: the
    Jacksboro flight lands on the fetched tile, at the DEM's height there."""
    from conftest import require_path
    from scipy.interpolate import RegularGridInterpolator

    from habjax.cli import main

    fetch = ["terrain", "fetch", "--around", "36.59,-84.25", "--radius-km", "5", "--progress"]
    assert main(fetch) == 0
    err = capsys.readouterr().err
    # The byte progress bar (rich, stderr): done / total with a unit (not "MB/s" alone,
    # which a fast loopback shows as "GB/s").
    assert "GLO-90 tiles" in err
    assert re.search(r"\d+(\.\d+)?/\d+(\.\d+)? (bytes|kB|MB|GB)", err), err
    assert main(["terrain", "fetch", "--around", "36.59,-84.25", "--radius-km", "-5"]) == 2
    out = tmp_path / "p.json"
    winds = require_path(shared_data / "winds" / "gfs-2026050118z")
    argv = [
        "predict", "--launch-latitude", "36.5182", "--launch-longitude", "-85.9135",
        "--launch-datetime", "2026-05-01T18:00:00Z", "--burst-altitude", "12000",
        "--ascent-rate", "5", "--descent-rate", "5", "--launch-altitude", "300",
        "--winds", str(winds), "--terrain", "cache", "--out", str(out),
    ]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads(out.read_text())
    g, land = doc["ground"], doc["landing"]
    assert g["model"] == "terrain" and g["outside_terrain"] is False
    assert JB_TILE in g["source"]
    ref = RegularGridInterpolator((jb["lat"], jb["lon"]), jb["z"])
    dem_h = float(ref((land["latitude"], land["longitude"])))
    assert land["altitude"] == pytest.approx(dem_h, abs=1.0) and dem_h > 300.0
    # The same DEM read from its own GeoTIFF gives the same ground there.
    tif = write_geotiff(tmp_path / "jb.tif", jb)
    t = load_terrain(tif, bbox=JB_BOX)
    assert g["altitude"] == pytest.approx(
        float(t.height(np.array([land["latitude"]]), np.array([land["longitude"]]))[0]), abs=1e-3
    )
