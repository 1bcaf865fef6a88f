"""Land or water, landing on terrain through the API and the CLI, coastlines.

Real data: the GLOBE land mask (``global-land-mask``), matplotlib's Jacksboro DEM, the
real GFS 2026-05-01 18Z forecast of ``../shared/data``.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import require_path
from dem_files import jacksboro, write_geotiff
from global_land_mask import globe
from scipy.interpolate import RegularGridInterpolator

from habjax.prediction import Flight, Launch, predict, predict_ensemble
from habjax.terrain import TerrainSetting, load_terrain
from habjax.terrain.coast import coastlines_geojson
from habjax.terrain.landmask import GridMask, is_water

T0 = "2026-05-01T20:00:00Z"
JB_LAUNCH = (36.5182, -85.9135)
JB_FLIGHT = Flight(
    ascent_rate_m_s=5.0, burst_altitude_m=12000.0, descent_rate_m_s=5.0, ground_altitude_m=0.0
)


@pytest.fixture(scope="module")
def gfs(shared_data):
    from habjax.winds.cusf_dat import read_cusf_dat

    return read_cusf_dat(require_path(shared_data / "winds" / "gfs-2026050118z"))


@pytest.fixture(scope="module")
def jb_tif(tmp_path_factory):
    return write_geotiff(tmp_path_factory.mktemp("dem") / "jacksboro.tif", jacksboro())


def test_land_mask_is_global_land_mask():
    """The memory-mapped bits give exactly the package's answer (its cells, its index)."""
    rng = np.random.default_rng(3)
    lat, lon = rng.uniform(-90.0, 90.0, 100_000), rng.uniform(-180.0, 180.0, 100_000)
    np.testing.assert_array_equal(is_water(lat, lon), globe.is_ocean(lat, lon))
    assert is_water(38.0, -74.0) and not is_water(36.6, -84.2)  # off Delmarva; Tennessee
    assert is_water(38.0, 286.0)  # the 0-360 convention


def test_gfs_lsm_mask(shared_data):
    m = GridMask.from_grib_lsm(require_path(shared_data / "winds" / "gfs-grib2" / "gfs.grb"))
    lat, lon = np.array([0.0, 40.0, 50.0, 36.6]), np.array([-150.0, -100.0, -30.0, -84.2])
    np.testing.assert_array_equal(m.is_water(lat, lon), [True, False, True, False])


def test_coastlines_geojson_follow_the_mask():
    g = coastlines_geojson((37.0, -78.0, 40.0, -74.0))
    lines = g["features"][0]["geometry"]["coordinates"]
    assert len(lines) > 10
    pts = np.array([p for line in lines for p in line])
    assert (pts[:, 0] >= -78.1).all() and (pts[:, 0] <= -73.9).all()
    # Every vertex lies on the land/sea boundary: within one 30" cell of both.
    d = 1.0 / 120.0
    sample = pts[:: max(1, len(pts) // 300)]
    near_land = ~is_water(sample[:, 1] + d, sample[:, 0]) | ~is_water(
        sample[:, 1] - d, sample[:, 0]
    )
    near_land |= ~is_water(sample[:, 1], sample[:, 0] + d) | ~is_water(
        sample[:, 1], sample[:, 0] - d
    )
    near_sea = is_water(sample[:, 1] + d, sample[:, 0]) | is_water(sample[:, 1] - d, sample[:, 0])
    near_sea |= is_water(sample[:, 1], sample[:, 0] + d) | is_water(sample[:, 1], sample[:, 0] - d)
    assert np.mean(near_land & near_sea) > 0.95
    assert (
        coastlines_geojson((36.5, -84.5, 36.7, -84.1))["features"][0]["geometry"]["coordinates"]
        == []
    )  # inland Tennessee: no coast


def test_ensembles_water_probability(gfs, jb_tif):
    """0 where every member lands in the Tennessee hills, 1 for the quick-start flight
    that comes down off Delmarva, and in between for one launched to land on the coast,
    equal to global_land_mask's verdict on the members' landings."""
    hills = predict_ensemble(
        Launch(*JB_LAUNCH, None, T0), JB_FLIGHT, gfs, members=64, terrain=jb_tif
    )
    assert hills.geography["water_probability"] == 0.0
    assert hills.geography["ground_model"] == "terrain"
    sea = predict_ensemble(Launch(38.0, -77.0, 0.0, T0), Flight(), gfs, members=64)
    assert sea.geography["water_probability"] == 1.0
    assert sea.deterministic.ground["water"] is True
    coast = predict_ensemble(Launch(38.0, -77.85, 0.0, T0), Flight(), gfs, members=64)
    p = coast.geography["water_probability"]
    r = coast.run.results
    ok = np.asarray(r.ended) & ~np.asarray(r.left_domain)
    want = float(np.mean(globe.is_ocean(r.land_lat_deg[ok], r.land_lon_deg[ok])))
    assert p == pytest.approx(want, abs=1e-12)
    assert 0.05 < p < 0.95
    d = coast.to_dict()["ensemble"]
    assert d["water_probability"] == p


def test_ensemble_members_land_on_the_terrain_under_them(gfs, jb_tif):
    jb = jacksboro()
    terrain = load_terrain(jb_tif)
    ens = predict_ensemble(
        Launch(*JB_LAUNCH, 300.0, T0), JB_FLIGHT, gfs, members=64, terrain=terrain
    )
    r = ens.run.results
    lat, lon, alt = (
        np.asarray(x, np.float64) for x in (r.land_lat_deg, r.land_lon_deg, r.land_alt_m)
    )
    inside = (lat > jb["lat"][0]) & (lat < jb["lat"][-1]) & (lon > jb["lon"][0])
    inside &= (lon < jb["lon"][-1]) & np.asarray(r.landed)
    assert inside.sum() >= 20
    ref = RegularGridInterpolator((jb["lat"], jb["lon"]), jb["z"])
    np.testing.assert_allclose(alt[inside], ref(np.c_[lat[inside], lon[inside]]), atol=1.0)
    assert np.ptp(alt[inside]) > 50.0  # they land on different hills
    # Partial coverage: the members that come down off the DEM land on the fallback
    # (0 m here), and the ensemble's fraction outside the terrain counts exactly them.
    counted = np.asarray(r.ended) & ~np.asarray(r.left_domain)
    off = counted & ~inside
    assert off.sum() >= 5
    np.testing.assert_allclose(alt[off], 0.0, atol=1.0)
    frac = ens.geography["fraction_outside_terrain"]
    assert frac == pytest.approx(off.sum() / counted.sum(), abs=1e-12)


def test_omitted_launch_altitude_is_the_terrain_height(gfs, jb_tif):
    jb = jacksboro()
    p = predict(Launch(36.55, -84.35, None, T0), JB_FLIGHT, gfs, terrain=jb_tif)
    want = float(RegularGridInterpolator((jb["lat"], jb["lon"]), jb["z"])((36.55, -84.35)))
    assert p.launch.altitude_m == pytest.approx(want, abs=0.01)
    assert p.to_dict()["launch"]["altitude"] == pytest.approx(want, abs=0.01)
    g = p.to_dict()["ground"]
    assert g["model"] == "terrain" and g["water"] is False
    flat = predict(Launch(36.55, -84.35, None, T0), JB_FLIGHT, gfs)
    assert flat.launch.altitude_m == 0.0 and flat.ground["model"] == "constant"


def test_cli_terrain(shared_data, jb_tif, tmp_path):
    out = tmp_path / "p.json"
    cmd = [
        sys.executable, "-m", "habjax.cli", "predict",
        "--launch-latitude", str(JB_LAUNCH[0]), "--launch-longitude", str(JB_LAUNCH[1]),
        "--launch-datetime", "2026-05-01T18:00:00Z", "--burst-altitude", "12000",
        "--winds", str(shared_data / "winds" / "gfs-2026050118z"),
        "--terrain", str(jb_tif), "--out", str(out),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["ground"]["model"] == "terrain" and doc["ground"]["outside_terrain"] is False
    assert doc["landing"]["altitude"] == pytest.approx(doc["ground"]["altitude"], abs=1e-3)
    assert doc["landing"]["altitude"] > 300.0
    bad = subprocess.run(
        cmd[:-4] + ["--terrain", str(tmp_path / "none.tif")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and "no such file" in bad.stderr


def test_cli_terrain_fallback(shared_data, jb_tif, tmp_path, monkeypatch):
    """--terrain-fallback: outside the DEM the ground is the forecast's own surface
    height (GFS orog of gfs.grb), flagged; without it, 0 m. Launched west of the
    Jacksboro DEM with the altitude omitted, the launch stands on that ground."""
    from habjax.cli import main

    grb = require_path(shared_data / "winds" / "gfs-grib2" / "gfs.grb")
    orog = load_terrain(grb)
    want = float(orog.height(np.array([JB_LAUNCH[0]]), np.array([JB_LAUNCH[1]]))[0])
    assert want > 100.0  # the Cumberland Plateau on the 2.5 degree grid
    argv = [
        "predict", "--launch-latitude", str(JB_LAUNCH[0]),
        "--launch-longitude", str(JB_LAUNCH[1]), "--launch-datetime", T0,
        "--burst-altitude", "12000", "--winds", str(shared_data / "winds" / "gfs-2026050118z"),
        "--terrain", str(jb_tif),
    ]  # fmt: skip
    monkeypatch.delenv("HABJAX_TERRAIN_FALLBACK", raising=False)
    docs = {}
    for name, extra in (("orog", ["--terrain-fallback", str(grb)]), ("none", [])):
        out = tmp_path / f"{name}.json"
        assert main([*argv, *extra, "--out", str(out)]) == 0
        docs[name] = json.loads(out.read_text())
    assert docs["orog"]["launch"]["altitude"] == pytest.approx(want, abs=0.01)
    assert docs["none"]["launch"]["altitude"] == 0.0
    # The env setting is the flag's default.
    monkeypatch.setenv("HABJAX_TERRAIN_FALLBACK", str(grb))
    out = tmp_path / "env.json"
    assert main([*argv, "--out", str(out)]) == 0
    assert json.loads(out.read_text())["launch"]["altitude"] == pytest.approx(want, abs=0.01)


def test_server_terrain_setting(monkeypatch, gfs, jb_tif):
    """HABJAX_TERRAIN: /api/ruaumoko/ answers the DEM's height, and a /api/v1/
    prediction (over real HTTP on loopback) lands on the DEM."""
    import httpx

    from habjax.server import ServerThread, create_app, load_server_terrain

    jb = jacksboro()
    ref = RegularGridInterpolator((jb["lat"], jb["lon"]), jb["z"])
    monkeypatch.setenv("HABJAX_TERRAIN", str(jb_tif))
    app = create_app(gfs, batch_sizes=(32,), terrain=load_server_terrain(None, gfs))
    with (
        ServerThread(app, timeout_s=300.0) as srv,
        httpx.Client(base_url=srv.url, timeout=300.0) as client,
    ):
        q = {"latitude": "36.55", "longitude": str(360.0 - 84.35)}
        doc = client.get("/api/ruaumoko/", params=q).json()
        assert doc["altitude"] == pytest.approx(float(ref((36.55, -84.35))), abs=0.01)
        pred = client.get(
            "/api/v1/",
            params={
                "launch_latitude": str(JB_LAUNCH[0]),
                "launch_longitude": str(360.0 + JB_LAUNCH[1]),
                "launch_datetime": "2026-05-01T18:00:00Z",
                "launch_altitude": "300",
                "ascent_rate": "5",
                "burst_altitude": "12000",
                "descent_rate": "5",
            },
        ).json()
    assert "prediction" in pred, pred
    last = pred["prediction"][-1]["trajectory"][-1]
    lat, lon = last["latitude"], last["longitude"] - 360.0
    assert jb["lon"][0] < lon < jb["lon"][-1] and jb["lat"][0] < lat < jb["lat"][-1]
    assert last["altitude"] == pytest.approx(float(ref((lat, lon))), abs=1.0)


# The quick-start launch: it lands in the Atlantic off Delmarva, and its 300 km box is
# 500 km east of the Jacksboro DEM: no DEM data at all where it flies.
QUICK = (38.0, -77.0)


@pytest.fixture(scope="module")
def orog(shared_data):
    """GFS surface height (``orog`` of the real gfs.grb): the coarse fallback."""
    grb = require_path(shared_data / "winds" / "gfs-grib2" / "gfs.grb")
    return grb, load_terrain(grb)


def test_a_flight_off_the_dem_flies_on_the_fallback(gfs, jb_tif, orog):
    """A box the DEM does not meet flies on the fallback, flagged (it raised "no DEM
    data in the box"): 0 m without one; with the GFS orog fallback the launch stands on
    orog and every landing is the orog height under it, single flight and ensemble."""
    grb, oro = orog
    p = predict(Launch(*QUICK, None, T0), Flight(), gfs, terrain=jb_tif)
    g = p.to_dict()["ground"]
    assert g["model"] == "terrain" and g["outside_terrain"] is True
    assert g["source"] == "constant" and g["altitude"] == 0.0 and g["water"] is True
    assert p.launch.altitude_m == 0.0
    assert p.landing["altitude"] == pytest.approx(0.0, abs=1.0)

    on_orog = TerrainSetting(str(jb_tif), str(grb))
    ens = predict_ensemble(Launch(*QUICK, None, T0), Flight(), gfs, members=16, terrain=on_orog)
    at = lambda lat, lon: np.asarray(oro.height(np.asarray(lat), np.asarray(lon)), np.float64)
    det = ens.deterministic
    assert det.launch.altitude_m == pytest.approx(float(at([QUICK[0]], [QUICK[1]])[0]), abs=0.01)
    assert det.launch.altitude_m > 20.0  # the 2.5 degree grid's land at the launch
    land = det.landing
    want = float(at([land["latitude"]], [land["longitude"]])[0])
    assert land["altitude"] == pytest.approx(want, abs=1.0)
    assert det.ground["outside_terrain"] is True and det.ground["source"] == oro.name
    assert ens.to_dict()["ensemble"]["fraction_outside_terrain"] == 1.0
    r = ens.run.results
    ok = np.asarray(r.landed)
    assert ok.sum() >= 12
    lat, lon = np.asarray(r.land_lat_deg)[ok], np.asarray(r.land_lon_deg)[ok]
    np.testing.assert_allclose(np.asarray(r.land_alt_m)[ok], at(lat, lon), atol=1.0)


def test_cli_batch_and_server_terrain_off_the_dem(shared_data, gfs, jb_tif, orog, tmp_path):
    """The same off-DEM flight through ``habjax predict`` (its JSON flag) and ``habjax
    batch`` (a row, not an error); the server's terrain, cut to the winds' domain, which
    the Salish Sea DEM does not meet, is the orog fallback there (it refused to start)."""
    from dem_files import topobathy

    from habjax.batch import read_rows
    from habjax.cli import main
    from habjax.server import load_server_terrain

    grb, oro = orog
    winds = str(shared_data / "winds" / "gfs-2026050118z")
    where = ["--launch-latitude", str(QUICK[0]), "--launch-longitude", str(QUICK[1])]
    out = tmp_path / "p.json"
    argv = ["predict", *where, "--launch-datetime", T0, "--winds", winds]
    assert main([*argv, "--terrain", str(jb_tif), "--out", str(out)]) == 0
    g = json.loads(out.read_text())["ground"]
    assert g["outside_terrain"] is True and g["altitude"] == 0.0
    rows_csv = tmp_path / "b.csv"
    argv = ["batch", "--name", "q", *where, "--start", T0, "--end", T0, "--every", "3h"]
    argv += ["--members", "16", "--winds", winds, "--terrain", str(jb_tif)]
    assert main([*argv, "--terrain-fallback", str(grb), "--out", str(rows_csv)]) == 0
    (row,) = read_rows(rows_csv)
    assert row["status"] == "ok", row
    assert float(row["water_probability"]) > 0.5
    assert float(row["fraction_outside_terrain"]) == 1.0  # every member on the fallback

    tb_tif = write_geotiff(tmp_path / "salish.tif", topobathy())
    terrain = load_server_terrain(str(tb_tif), gfs, str(grb))
    lat, lon = np.array([QUICK[0], 40.0]), np.array([QUICK[1], -80.0])
    assert not terrain.covers(lat, lon).any()
    np.testing.assert_allclose(terrain.height(lat, lon), oro.height(lat, lon), atol=1e-6)
