"""Terrain as the ground model: DEM readers on real DEMs, the lookup, landing on terrain.

The DEMs are matplotlib's real sample DEMs (Jacksboro fault, Tennessee, 3"; Salish Sea
topography and bathymetry, 2') written into SRTM ``.hgt``, GeoTIFF and NetCDF by
``tests/dem_files.py``; the fallback is the real GFS ``orog`` of ``gfs.grb``.
"""

from __future__ import annotations

import math
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import require_path
from dem_files import jacksboro, topobathy, write_geotiff, write_hgt, write_netcdf
from scipy.interpolate import RegularGridInterpolator

from habjax.integrate import simulate
from habjax.prediction import Flight, Launch, build
from habjax.terrain import Terrain, TerrainError, bbox_around, load_terrain, open_dem

T0 = "2026-05-01T18:00:00Z"
sim = eqx.filter_jit(simulate)


@pytest.fixture(scope="module")
def jb() -> dict:
    return jacksboro()


@pytest.fixture(scope="module")
def dem_dir(tmp_path_factory, jb) -> Path:
    d = tmp_path_factory.mktemp("dem")
    write_hgt(d, jb)
    write_geotiff(d / "jacksboro.tif", jb)
    write_netcdf(d / "jacksboro_etopo.nc", jb, "etopo")
    tb = topobathy()
    write_geotiff(d / "topobathy.tif", tb)
    write_netcdf(d / "topobathy_gebco.nc", tb, "gebco")
    return d


@pytest.fixture(scope="module")
def gfs_orog(shared_data) -> Terrain:
    return load_terrain(require_path(shared_data / "winds" / "gfs-grib2" / "gfs.grb"))


def _ref(dem: dict) -> RegularGridInterpolator:
    return RegularGridInterpolator((dem["lat"], dem["lon"]), dem["z"])


def _points(dem: dict, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return (
        rng.uniform(dem["lat"][0], dem["lat"][-1], n),
        rng.uniform(dem["lon"][0], dem["lon"][-1], n),
    )


@pytest.mark.parametrize("name", ["N36W085.hgt", "jacksboro.tif", "jacksboro_etopo.nc"])
def test_readers_on_jacksboro(dem_dir, jb, name):
    """Each reader gives the DEM's values at its nodes and bilinear ones between."""
    t = load_terrain(dem_dir / name, bbox=(36.44, -84.42, 36.74, -84.07))
    lat, lon = _points(jb, 3000)
    np.testing.assert_allclose(t.height(lat, lon), _ref(jb)(np.c_[lat, lon]), atol=0.01)
    i, j = np.array([0, 100, 343, 200]), np.array([0, 402, 17, 300])
    np.testing.assert_allclose(t.height(jb["lat"][i], jb["lon"][j]), jb["z"][i, j], atol=1e-3)
    assert t.covers(lat, lon).all()
    assert 236.0 <= float(t.height(36.6, -84.2)) <= 1076.0


@pytest.mark.parametrize("name", ["topobathy.tif", "topobathy_gebco.nc"])
def test_readers_on_topobathy(dem_dir, name):
    tb = topobathy()
    t = load_terrain(dem_dir / name)
    lat, lon = _points(tb, 2000, 1)
    np.testing.assert_allclose(t.height(lat, lon), _ref(tb)(np.c_[lat, lon]), atol=1e-2)
    assert t.height(48.5, -125.5) < -100.0  # the Pacific west of Vancouver Island
    assert t.height(49.7, -122.5) > 500.0  # the Coast Mountains


def test_hgt_is_memory_mapped_and_voids_fall_back(dem_dir, jb, gfs_orog):
    dem = open_dem(dem_dir / "N36W085.hgt")
    src = dem.sources[0]
    assert isinstance(src._mm, np.memmap) and src.dlat_deg == pytest.approx(1 / 1200)
    t = load_terrain(dem, bbox=(36.3, -84.6, 36.8, -84.0), fallback=gfs_orog)
    # Outside the Jacksboro data the tile is void: the GFS orog answers, flagged.
    lat, lon = np.array([36.6, 36.35]), np.array([-84.2, -84.5])
    names = t.source_names(lat, lon)
    assert names[0].startswith("SRTM") and names[1].startswith("forecast orog")
    assert t.height(lat[1], lon[1]) == pytest.approx(float(gfs_orog.height(lat[1], lon[1])))


def test_host_lookups_are_compiled_once(monkeypatch, jb):
    """``covers``, ``height`` and ``source_names`` (the server's per-request calls) run a
    compiled program: a second call, with other points and another terrain of the same
    shape, does not trace the lookup again (before: an eager ``vmap``, traced each call)."""
    from habjax.terrain import terrain_from_grid

    lat_n, lon_n = jb["lat"][:40], jb["lon"][:50]
    coarse = terrain_from_grid(lat_n[::13], lon_n[::7], jb["z"][:40:13, :50:7], name="coarse")

    def fine(z: np.ndarray) -> Terrain:
        return terrain_from_grid(lat_n[5:30], lon_n[5:40], z, name="fine", fallback=coarse)

    traces = []
    lookup = Terrain._lookup

    def counted(self: Terrain, a: jnp.ndarray, b: jnp.ndarray) -> tuple:
        traces.append(1)
        return lookup(self, a, b)

    monkeypatch.setattr(Terrain, "_lookup", counted)
    lat, lon = np.array([lat_n[10], lat_n[1]]), np.array([lon_n[10], lon_n[1]])
    first = fine(jb["z"][5:30, 5:40])
    first.covers(lat, lon), first.height(lat, lon), first.source_names(lat, lon)
    assert traces  # the first calls traced
    traces.clear()
    other = fine(jb["z"][5:30, 5:40] + 100.0)
    cov = other.covers(lat[::-1], lon[::-1])
    h = other.height(lat[::-1], lon[::-1])
    names = other.source_names(lat[::-1], lon[::-1])
    assert traces == []
    assert list(cov) == [False, True] and list(names) == ["coarse", "fine"]
    assert h[1] == pytest.approx(jb["z"][10, 10] + 100.0, abs=1e-3)
    assert h[0] == pytest.approx(float(coarse.height(lat[1], lon[1])), abs=1e-3)


def test_gfs_orog_values(gfs_orog):
    """GFS orog on its 2.5 degree nodes: Tibet high, the ocean at 0, wraps at 0 E."""
    assert gfs_orog.global_lon and gfs_orog.shape == (73, 144)
    assert float(gfs_orog.height(32.5, 90.0)) > 4000.0
    assert abs(float(gfs_orog.height(0.0, -150.0))) < 1.0
    a, b = gfs_orog.height([45.0, 45.0], [-1e-9, 359.999999999])
    assert a == pytest.approx(b, abs=1e-3)


def test_global_lookup_is_bilinear_across_the_seam(gfs_orog, jb):
    """The four-corner lookup on the global orog equals SciPy's bilinear interpolation of
    the grid with its first column repeated at 360 E, on both sides of the seam and on
    it; a point a few float32 ulps west of a regional grid is outside it (the remainder
    keeps the 360 that ``jnp.mod`` rounds to: the fallback answers, as before)."""
    h = np.asarray(gfs_orog.heights_m, np.float64)
    lat_n = float(gfs_orog.lat0_deg) + float(gfs_orog.dlat_deg) * np.arange(h.shape[0])
    lon_n = float(gfs_orog.dlon_deg) * np.arange(h.shape[1] + 1)
    ref = RegularGridInterpolator((lat_n, lon_n), np.concatenate([h, h[:, :1]], axis=1))
    rng = np.random.default_rng(7)
    lat = rng.uniform(-89.0, 89.0, 4000)
    lon = np.r_[rng.uniform(-180.0, 180.0, 3000), rng.uniform(-3.0, 3.0, 1000)]
    lon[:10] = [0.0, -2.5, 357.5 - 360.0, -1e-9, 2.5, -180.0, 179.99, -0.3, 0.3, 1.25]
    # Away from the node lines: within 1e-4 of a cell the lookup snaps onto the node.
    fy, fx = ((lat - lat_n[0]) / 2.5) % 1.0, (lon % 360.0 / 2.5) % 1.0
    off = (np.minimum(fy, 1 - fy) > 2e-4) & (np.minimum(fx, 1 - fx) > 2e-4)
    got = gfs_orog.height(lat, lon)
    np.testing.assert_allclose(got[off], ref(np.c_[lat, lon % 360.0])[off], atol=1e-6)
    np.testing.assert_allclose(got[:10], ref(np.c_[lat, lon % 360.0])[:10], atol=1e-6)
    t = Terrain(
        jnp.asarray(np.asarray(jb["z"], np.float32)),
        jnp.asarray(np.float32(jb["lat"][0])),
        jnp.asarray(np.float32(jb["lat"][1] - jb["lat"][0])),
        jnp.asarray(np.float32(jb["lon"][0])),
        jnp.asarray(np.float32(jb["lon"][1] - jb["lon"][0])),
        outside_m=-1.0,
    )
    west = np.nextafter(np.float32(jb["lon"][0]), np.float32(-180.0))
    lat0 = jnp.float32(jb["lat"][100])
    assert float(t(lat0, jnp.float32(west))) == -1.0
    assert float(t(lat0, jnp.float32(jb["lon"][0]))) == pytest.approx(jb["z"][100, 0], abs=1.0)


def test_chain_lookup_is_the_chain_bitwise(dem_dir, jb, gfs_orog):
    """The engine's one-lookup chain (``habjax.terrain.grid.ChainLookup``: every grid's
    heights in one array, the covering grid chosen before four corner gathers, not four
    per grid) gives the Terrain chain's heights bitwise, in float64 and float32: inside
    the DEMs, on their edges and nodes, a few ulps outside them, in the fallback (the
    global orog, across its seam and at the poles), outside every grid, and at NaN or
    infinite coordinates (``outside_m``, as the chain). A chain with
    voids, or one that ends on another function, keeps its own lookup (None)."""
    import jax

    from habjax.terrain import terrain_from_grid
    from habjax.terrain.grid import ChainLookup, chain_lookup

    alone = terrain_from_grid(jb["lat"], jb["lon"], jb["z"], outside_m=-5.0)
    chains = [
        load_terrain(dem_dir / "jacksboro.tif", fallback=gfs_orog),
        load_terrain(dem_dir / "topobathy.tif", fallback=gfs_orog),
        gfs_orog,
        alone,
    ]
    rng = np.random.default_rng(11)
    for t in chains:
        one = chain_lookup(t)
        assert isinstance(one, ChainLookup)
        s, w, n, e = t.bounds
        # ... and points no grid has: NaN and infinite coordinates (a diverged member).
        edge_lat = [s, n, s, n, 0.5 * (s + n), 90.0, -90.0, 45.0, 45.0, 45.0, np.nan, 45.0]
        edge_lon = [w, e, e, w, np.nextafter(w, -180.0), 0.0, 10.0, -1e-9, 359.9999]
        edge_lon += [np.nan, 10.0, np.inf]
        node_lat = s + float(t.dlat_deg) * rng.integers(0, t.shape[0], 50)
        node_lon = w + float(t.dlon_deg) * rng.integers(0, t.shape[1], 50)
        lat = np.r_[
            rng.uniform(s - 0.5, n + 0.5, 20000), edge_lat, node_lat, rng.uniform(-90, 90, 500)
        ]
        lon = np.r_[
            rng.uniform(w - 0.5, e + 0.5, 20000), edge_lon, node_lon, rng.uniform(-180, 180, 500)
        ]
        for dtype in (jnp.float64, jnp.float32):
            a, b = jnp.asarray(lat, dtype), jnp.asarray(lon, dtype)
            want = jax.jit(jax.vmap(t))(a, b)
            got = jax.jit(jax.vmap(one))(a, b)
            assert got.dtype == want.dtype == dtype
            assert not np.any(np.isnan(np.asarray(want)))  # outside_m where no grid has it
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want), t.name)
    assert float(alone(jnp.asarray(0.0), jnp.asarray(0.0))) == -5.0
    voids = load_terrain(
        dem_dir / "N36W085.hgt", bbox=(36.3, -84.6, 36.8, -84.0), fallback=gfs_orog
    )
    assert not voids.void_free and chain_lookup(voids) is None
    assert chain_lookup(lambda lat, lon: lat) is None and chain_lookup(None) is None


def test_mosaic_prefers_the_finest_and_window_is_small(dem_dir, jb):
    """The directory mosaic: the 3" sources over Jacksboro, the 2' one over the coast,
    and only the box's nodes in memory."""
    dem = open_dem(dem_dir)
    assert len(dem.sources) == 5
    t = load_terrain(dem, bbox=(36.5, -84.3, 36.6, -84.2))
    assert t.shape[0] * t.shape[1] < 20_000 and t.resolution_m < 100.0
    lat, lon = np.array([36.55]), np.array([-84.25])
    assert float(t.height(lat, lon)[0]) == pytest.approx(float(_ref(jb)((36.55, -84.25))), abs=1e-3)
    coast = load_terrain(dem, bbox=(48.2, -125.0, 48.8, -123.0))
    assert 2000.0 < coast.resolution_m < 3000.0  # its 1.3 arc-minute latitude spacing


def test_decimation_caps_memory(dem_dir, jb):
    t = load_terrain(dem_dir / "jacksboro.tif", max_cells=10_000)
    assert t.shape[0] * t.shape[1] <= 12_000
    # Every 4th node: still the DEM's values at the kept nodes.
    assert float(t.height(jb["lat"][0], jb["lon"][0])) == pytest.approx(jb["z"][0, 0], abs=1e-3)


def test_bad_inputs_name_the_field(tmp_path, dem_dir):
    with pytest.raises(TerrainError, match="no such file"):
        load_terrain(tmp_path / "missing.tif")
    # A box the DEM does not meet is not an error (issue 10): the fallback, flagged.
    off = load_terrain(dem_dir / "jacksboro.tif", bbox=(10.0, 10.0, 11.0, 11.0))
    assert "no DEM data in 10.00..11.00 N" in off.describe()
    assert off.height(10.5, 10.5) == 0.0 and not off.covers(10.5, 10.5)
    with pytest.raises(TerrainError, match="bbox"):
        load_terrain(dem_dir / "jacksboro.tif", bbox=(37.0, -84.0, 36.0, -83.0))
    bad = tmp_path / "N36W085.hgt"
    bad.write_bytes(b"\0" * 1000)
    with pytest.raises(TerrainError, match="neither"):
        open_dem(bad)
    with pytest.raises(ValueError, match="radius"):
        bbox_around(36.0, -84.0, -5.0)


def test_bbox_around():
    # One home (habjax.geodesy): the terrain box and the forecast region agree.
    from habjax.geodesy import bbox_around as geo_box
    from habjax.geodesy import box_around

    one_deg_km = math.radians(1.0) * 6371.009  # 1 degree of the 6371.009 km sphere
    s, w, n, e = bbox_around(60.0, 10.0, one_deg_km)
    assert (s, n) == pytest.approx((59.0, 61.0))
    assert e - 10.0 == pytest.approx(1.0 / math.cos(math.radians(61.0)))
    assert bbox_around is geo_box
    assert box_around(60.0, 10.0, one_deg_km) == pytest.approx((s, n, w, e))


# --- landing on terrain ---------------------------------------------------------------

# A standard flight on the real GFS 2026-05-01 18Z forecast, launched so that it comes
# down in the Jacksboro hills (found by shooting: the flat-ground landing is at
# 36.590 N, 84.250 W).
JB_LAUNCH = (36.5182, -85.9135)
JB_FLIGHT = Flight(
    ascent_rate_m_s=5.0, burst_altitude_m=12000.0, descent_rate_m_s=5.0, ground_altitude_m=0.0
)


@pytest.fixture(scope="module")
def gfs(shared_data):
    from habjax.winds.cusf_dat import read_cusf_dat

    return read_cusf_dat(require_path(shared_data / "winds" / "gfs-2026050118z"))


@pytest.fixture(scope="module")
def jb_terrain(dem_dir, gfs_orog) -> Terrain:
    return load_terrain(dem_dir / "jacksboro.tif", fallback=gfs_orog)


def _fly(gfs, terrain, dt, save_every=0):
    b = build(
        Launch(*JB_LAUNCH, 300.0, T0),
        JB_FLIGHT,
        gfs,
        dt_s=dt,
        ground_fn=terrain,
        save_every=save_every,
    )
    return sim(b.params, b.env, b.cfg)


@pytest.fixture(scope="module")
def flights(gfs, jb_terrain) -> dict:
    """The Jacksboro flight on the DEM at dt 60 s and 20 s, and on flat ground at 20 s
    with its trajectory saved at every step."""
    return {
        "hill60": _fly(gfs, jb_terrain, 60.0),
        "hill20": _fly(gfs, jb_terrain, 20.0, save_every=1),
        "flat20": _fly(gfs, None, 20.0, save_every=1),
    }


@pytest.mark.parametrize("name", ["hill60", "hill20"])
def test_landing_altitude_is_the_dem_height(flights, jb, name):
    """On sloping ground the landing altitude is the DEM's height at the landing point
    (an independent bilinear interpolation of the DEM) within 1 m, at any step."""
    r = flights[name]
    assert bool(r.landed)
    lat, lon = float(r.land_lat_deg), float(r.land_lon_deg)
    assert jb["lat"][0] < lat < jb["lat"][-1] and jb["lon"][0] < lon < jb["lon"][-1]
    dem_h = float(_ref(jb)((lat, lon)))
    assert float(r.land_alt_m) == pytest.approx(dem_h, abs=1.0)
    assert 300.0 < dem_h < 1076.0
    assert float(flights["flat20"].land_alt_m) == 0.0  # flat ground: the constant


def test_terrain_landing_follows_the_descent_geometry(flights, jb):
    """The flight is the flat-ground one until it meets the hills: the terrain landing
    is where the flat-ground trajectory (saved every step) first crosses the DEM,
    found here by bisection on the DEM itself, and the shortening of the flight is the
    time the flat flight took from that height to sea level."""
    flat, hill = flights["flat20"], flights["hill20"]
    tr = {k: np.asarray(v) for k, v in flat.trajectory.items()}
    ref = _ref(jb)
    t_land = float(flat.land_t_s)
    keep = (tr["phase"] == 2) & (tr["t_s"] <= t_land)
    t, lat, lon, alt = (tr[k][keep] for k in ("t_s", "lat_deg", "lon_deg", "alt_m"))
    inside = (lat > jb["lat"][0]) & (lat < jb["lat"][-1]) & (lon > jb["lon"][0])
    inside &= lon < jb["lon"][-1]
    clipped = np.c_[np.clip(lat, *jb["lat"][[0, -1]]), np.clip(lon, *jb["lon"][[0, -1]])]
    h = np.where(inside, alt - ref(clipped), 1e9)
    k = int(np.nonzero(h <= 0.0)[0][0])  # first saved point below the DEM
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        p = [a[k - 1] + mid * (a[k] - a[k - 1]) for a in (lat, lon, alt)]
        if p[2] - ref((p[0], p[1])) > 0.0:
            lo = mid
        else:
            hi = mid
    want = [a[k - 1] + lo * (a[k] - a[k - 1]) for a in (t, lat, lon, alt)]
    m_per_deg = 111_320.0
    coslat = math.cos(math.radians(want[1]))
    d_n = (float(hill.land_lat_deg) - want[1]) * m_per_deg
    d_e = (float(hill.land_lon_deg) - want[2]) * m_per_deg * coslat
    assert math.hypot(d_n, d_e) < 2.0
    assert float(hill.land_alt_m) == pytest.approx(want[3], abs=1.0)
    assert float(hill.land_t_s) == pytest.approx(want[0], abs=1.0)
    # The hills cut the flight short by the flat flight's time below the landing
    # height, about h / (descent rate near the ground), and move the landing upwind by
    # the drift of that last stretch.
    short_s = t_land - float(hill.land_t_s)
    assert short_s == pytest.approx(want[3] / 5.0, rel=0.1)
    shift_m = math.hypot(
        (float(flat.land_lat_deg) - float(hill.land_lat_deg)) * m_per_deg,
        (float(flat.land_lon_deg) - float(hill.land_lon_deg)) * m_per_deg * coslat,
    )
    assert shift_m > 300.0  # hundreds of metres of ground: the Colorado problem


def test_terrain_is_a_traced_leaf(jb_terrain, dem_dir):
    """A new window of the same shape reuses the compiled flight (no retrace)."""
    calls = []

    @eqx.filter_jit
    def f(t, lat, lon):
        calls.append(1)
        return t(lat, lon)

    a = load_terrain(dem_dir / "jacksboro.tif", bbox=(36.5, -84.3, 36.6, -84.2))
    b = load_terrain(dem_dir / "jacksboro.tif", bbox=(36.55, -84.35, 36.65, -84.25))
    assert a.shape == b.shape
    f(a, jnp.asarray(36.55), jnp.asarray(-84.25))
    f(b, jnp.asarray(36.60), jnp.asarray(-84.30))
    assert len(calls) == 1


def test_ground_lookup_skipped_far_above_gives_the_same_ensemble(gfs, jb_terrain, jb):
    """Issue 12: under vmap the DEM lookup runs only for members in descent at or below
    the ground's bound in the box of the descending members (``habjax.ground_lookup``),
    The bounds hold (every lookup at or below
    them), the box bound is the DEM's and the nearby orog's, not Tibet's, and a
    256-member ensemble on the DEM lands where the same DEM behind a plain function (no
    bound: looked up at every step) lands, to rounding (the programs compile apart)."""
    import jax

    from habjax import ensemble
    from habjax.ground_lookup import ground_bound, ground_bound_m, ground_when_near

    orog = np.asarray(jb_terrain.fallback.heights_m)
    top = float(ground_bound_m(jb_terrain))
    assert top == pytest.approx(max(float(np.nanmax(jb["z"])), float(np.nanmax(orog))))
    assert ground_bound_m(lambda lat, lon: lat) is None
    # The server's engine keeps the bound too (it looked the DEM up at every step).
    from habjax.server_engine import BatchEngine

    assert float(BatchEngine(gfs, ground_fn=jb_terrain).env.ground_bound.top_m) == top
    assert BatchEngine(gfs).env.ground_bound is None
    bound = ground_bound(jb_terrain)
    rng = np.random.default_rng(5)
    for _ in range(20):  # random boxes, in and around the DEM and across the globe
        c_lat, c_lon = rng.uniform(-80, 80), rng.uniform(-180, 180)
        if rng.uniform() < 0.5:
            c_lat, c_lon = rng.uniform(36.3, 36.9), rng.uniform(-84.6, -83.9)
        half = rng.uniform(0.001, 3.0, 2)
        lat = jnp.asarray(c_lat + rng.uniform(-1, 1, 400) * half[0], jnp.float32)
        lon = jnp.asarray(c_lon + rng.uniform(-1, 1, 400) * half[1], jnp.float32)
        lon = jnp.where(lon >= 180.0, lon - 360.0, jnp.where(lon < -180.0, lon + 360.0, lon))
        box = bound.in_box(lat.min(), lat.max(), lon.min(), lon.max())
        assert float(jnp.max(jax.vmap(jb_terrain)(lat, lon))) <= float(box) <= top
    near_dem = float(bound.in_box(36.5, 36.6, -84.3, -84.2))
    inside = np.ix_(
        (jb["lat"] >= 36.5) & (jb["lat"] <= 36.6), (jb["lon"] >= -84.3) & (jb["lon"] <= -84.2)
    )
    assert float(np.nanmax(jb["z"][inside])) <= near_dem < 1500.0 < top
    # Member 1 of 8 in descent below the bound: the chunk is looked up; the others keep
    # their ground or get the bound, below them either way.
    pts_lat = jnp.asarray(jb["lat"][np.arange(8) * 40 + 10], jnp.float32)
    pts_lon = jnp.asarray(jb["lon"][np.arange(8) * 45 + 20], jnp.float32)
    look = jax.vmap(lambda d, z, a, b: ground_when_near(jb_terrain, bound, d, z, a, b))
    direct = np.asarray(jax.vmap(jb_terrain)(pts_lat, pts_lon))
    desc = jnp.ones(8, bool)
    far = np.asarray(look(desc, jnp.full(8, 1e5, jnp.float32), pts_lat, pts_lon))
    np.testing.assert_array_equal(far, np.full(8, top, np.float32))
    for low in ([1], [0, 2, 3, 5, 7]):
        alt = jnp.full(8, 1e4, jnp.float32).at[jnp.asarray(low)].set(0.0)
        got = np.asarray(look(desc, alt, pts_lat, pts_lon))
        np.testing.assert_allclose(got[low], direct[low], rtol=1e-6)
        rest = np.setdiff1d(np.arange(8), low)
        assert np.all(got[rest] >= direct[rest] - 1e-3) and np.all(got[rest] < 1e4)
    one = ground_when_near(
        jb_terrain, bound, jnp.bool_(True), jnp.float32(0.0), pts_lat[3], pts_lon[3]
    )
    assert float(one) == pytest.approx(float(direct[3]), rel=1e-6)

    def run(ground, launch=None):
        launch = launch or Launch(*JB_LAUNCH, 300.0, T0)
        b = build(launch, JB_FLIGHT, gfs, dt_s=60.0, ground_fn=ground)
        return ensemble.run_ensemble(b.params, b.env, b.cfg, 256, key=3, chunk_size=256).results

    plain_fn = lambda la, lo: jb_terrain(la, lo)  # noqa: E731
    skip, plain = run(jb_terrain), run(plain_fn)
    assert bool(np.all(skip.landed))
    # The same landing step and point to rounding: the programs compile apart (the two
    # passes' steps run in a chunk-level conditional, the plain function's with a lookup).
    for field, tol in (("land_t_s", 1e-3), ("land_lat_deg", 1e-8), ("land_lon_deg", 1e-8)):
        np.testing.assert_allclose(getattr(skip, field), getattr(plain, field), atol=tol)
    np.testing.assert_allclose(skip.land_alt_m, plain.land_alt_m, atol=1e-2)
    np.testing.assert_array_equal(np.ceil(skip.land_t_s / 60.0), np.ceil(plain.land_t_s / 60.0))
    # Descents started above the hills (the same compiled programs; the first steps
    # have no vertical speed yet) land on the same step as the lookup at every step and
    # at the same point to rounding (the float32 DEM turns last-bit differences of the
    # programs into ~1e-6 s).
    landing_steps = []
    for alt in (900.0, 1600.0, 2600.0):
        launch = Launch(36.59, -84.25, alt, T0, phase="descent")
        gated, each = run(jb_terrain, launch), run(plain_fn, launch)
        assert bool(np.all(gated.landed)) and bool(np.all(each.landed))
        steps = np.ceil(np.asarray(gated.land_t_s) / 60.0).astype(int)
        np.testing.assert_array_equal(steps, np.ceil(np.asarray(each.land_t_s) / 60.0))
        landing_steps.extend(steps)
        np.testing.assert_allclose(gated.land_t_s, each.land_t_s, atol=1e-3)
        for field in ("land_lat_deg", "land_lon_deg"):
            np.testing.assert_allclose(getattr(gated, field), getattr(each, field), atol=1e-8)
        np.testing.assert_allclose(gated.land_alt_m, each.land_alt_m, atol=1e-2)
    assert min(landing_steps) <= 4 and len(set(landing_steps)) >= 8


def test_engine_lands_on_the_chain_lookup_as_on_the_chain(gfs, jb_terrain):
    """The engine flies on the one-lookup chain (``with_ground_bound``, once per flight,
    also the server's) and lands where the same flights on the Terrain chain's own
    lookup land, bitwise (a 256-member ensemble in the Jacksboro hills)."""
    import dataclasses

    from habjax import ensemble
    from habjax.ground_lookup import ground_bound, with_ground_bound
    from habjax.server_engine import BatchEngine
    from habjax.state import Env
    from habjax.terrain.grid import ChainLookup

    b = build(Launch(*JB_LAUNCH, 300.0, T0), JB_FLIGHT, gfs, dt_s=60.0, ground_fn=jb_terrain)
    assert isinstance(with_ground_bound(b.env).ground_fn, ChainLookup)
    assert isinstance(BatchEngine(gfs, ground_fn=jb_terrain).env.ground_fn, ChainLookup)
    assert with_ground_bound(Env(gfs)).ground_fn is None
    # A bound already set: with_ground_bound leaves the env as it is (the chain's lookup).
    own = dataclasses.replace(b.env, ground_bound=ground_bound(jb_terrain))
    assert with_ground_bound(own).ground_fn is jb_terrain
    run = lambda env: ensemble.run_ensemble(b.params, env, b.cfg, 256, key=4, chunk_size=256)
    one, chain = run(b.env).results, run(own).results
    assert bool(np.all(one.landed))
    for field in ("land_t_s", "land_lat_deg", "land_lon_deg", "land_alt_m", "flight_time_s"):
        np.testing.assert_array_equal(getattr(one, field), getattr(chain, field), field)


@pytest.mark.parametrize("k", [4, 3])
def test_land_block_lands_where_a_lookup_at_every_step_does(gfs, jb_terrain, k):
    """The second pass's block (``habjax.ground_lookup.land_block``; 4 steps on the whole
    batch, 3 in its tail): its steps look no ground up, then the ground under their end
    points is looked up at once. A member that met the ground ends as the steps with a
    lookup at every step leave it (the landing step whole, its start in ``events``, the
    same time, point and flags); one that did not is the plain steps' member."""
    import dataclasses

    import jax

    from habjax import integrate
    from habjax.ground_lookup import NoLookup, land_block

    plain_fn = lambda la, lo: jb_terrain(la, lo)  # noqa: E731
    landed = []
    for alt in (700.0, 1300.0, 2000.0, 4000.0):
        launch = Launch(36.59, -84.25, alt, T0, phase="descent")
        b = build(launch, JB_FLIGHT, gfs, dt_s=60.0, ground_fn=jb_terrain)
        p, cfg = b.params, b.cfg
        s0 = integrate.initial_state(p, b.env, cfg)
        free = dataclasses.replace(b.env, hold_bound=NoLookup())
        each = dataclasses.replace(b.env, ground_fn=plain_fn)  # no bound: a lookup every step

        def steps(s, e=each, p=p, cfg=cfg):
            for _ in range(k):
                s = integrate.step(s, p, e, cfg)
            return s

        got = jax.jit(lambda s, p=p, e=free, cfg=cfg: land_block(integrate._step, s, p, e, cfg, k))(
            s0
        )
        want = jax.jit(steps)(s0)
        landed.append(int(got.phase) == 3)
        assert int(got.phase) == int(want.phase)
        fields = ["t_s", "dlat_deg", "dlon_deg", "alt_m", "left_domain", "max_alt_m"]
        for f in fields:
            np.testing.assert_array_equal(
                np.asarray(getattr(got, f)), np.asarray(getattr(want, f)), f
            )
        for f in ("land_t_s", "land_lat_deg", "land_lon_deg", "land_alt_m", "burst_t_s"):
            np.testing.assert_array_equal(
                np.asarray(getattr(got.events, f)), np.asarray(getattr(want.events, f)), f
            )
    assert landed[0] and not landed[-1]  # 700 m lands in the block, 4 km does not


def test_hold_box_bounds_the_ground_a_block_can_reach(jb_terrain, jb):
    """The first pass's box (``habjax.ground_lookup.HoldBox``): its ground is the
    chain's highest in the members' box widened by the block's reach (the DEM's hills,
    not Tibet), a member outside the box or whose next step could reach that ground is
    held, any other is not; a chunk across the antimeridian boxes every longitude."""
    from habjax.ground_lookup import ground_bound, hold_box
    from habjax.motion import descent_rate

    bound = ground_bound(jb_terrain)
    factor = lambda alt: descent_rate(jnp.ones((), alt.dtype), alt)  # noqa: E731
    lat = jnp.asarray([36.55, 36.60, 36.62], jnp.float32)
    lon = jnp.asarray([-84.30, -84.25, -84.20], jnp.float32)
    fly = jnp.ones(3, bool)
    box = hold_box(bound, fly, lat, lon, 20_000.0, factor)
    dem_max = float(np.nanmax(jb["z"]))
    assert dem_max <= float(box.top_m) - 1.0 < 1500.0  # 1 m for rounding
    assert float(box.rate_factor) == pytest.approx(float(factor(box.top_m + 3000.0)))
    assert float(box.lat_lo) == pytest.approx(36.55 - 20_000.0 / 111_320.0, abs=1e-5)
    high, drop = jnp.float32(5000.0), jnp.float32(300.0)
    assert not bool(box.holds(high, drop, lat[1], lon[1]))
    assert bool(box.holds(box.top_m + 299.0, drop, lat[1], lon[1]))  # its step could land
    assert bool(box.holds(high, drop, jnp.float32(36.0), lon[1]))  # south of the box
    assert bool(box.holds(high, drop, lat[1], jnp.float32(-83.0)))  # east of the box
    assert not bool(box.holds(high, drop, lat[1], lon[1] + 360.0))  # unwrapped longitude
    assert bool(box.holds(high, jnp.float32(4000.0), lat[1], lon[1]))  # beyond the bound
    seam = hold_box(
        bound, fly, lat, jnp.asarray([179.9, -179.9, 179.5], jnp.float32), 20_000.0, factor
    )
    assert float(seam.lon_hi - seam.lon_lo) >= 360.0
    band = bound.in_box(seam.lat_lo - 0.2, seam.lat_hi + 0.2, -180.0, 540.0)
    assert float(seam.top_m) == pytest.approx(float(band) + 1.0)  # every longitude's ground
