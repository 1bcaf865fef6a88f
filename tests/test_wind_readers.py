"""Wind readers against the real files in ../shared/data/winds.

Checks are physical (heights rise as pressure falls, geostrophic balance, bounds), or
compare one reader path with another (GRIB vs NetCDF written from it, Wyoming vs Iowa
Mesonet for the same ascent), or compare lookups with the raw file values at grid nodes
with a tolerance derived from the resampling. No number here is copied from the code
under test.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pytest
import xarray as xr

from habjax.winds.cusf_dat import list_cusf_dat, parse_cusf_dat, read_cusf_dat
from habjax.winds.grid import GridWind, WindDataError
from habjax.winds.gridded import check_grib_file, open_pressure_levels, read_gridded
from habjax.winds.load import detect_format, load_winds
from habjax.winds.select import BBox, select_lon_indices
from habjax.winds.soundings import (
    igra2_headers,
    parse_iastate_json,
    parse_igra2,
    parse_wyoming_csv,
    read_sounding,
    wind_components,
)

G0 = 9.80665  # standard gravity [m/s^2] (WMO); ERA5 z = g0 * geopotential height
OMEGA_EARTH = 7.2921159e-5  # Earth rotation rate [rad/s] (IERS)
R_EARTH_M = 6371008.8  # mean Earth radius [m] (IUGG)
HOURS_3_S = 3 * 3600.0


@pytest.fixture(scope="module")
def gfs_dir(shared_data: Path) -> Path:
    return shared_data / "winds" / "gfs-2026050118z"


@pytest.fixture(scope="module")
def grib_a(shared_data: Path) -> Path:
    return shared_data / "winds" / "gfs-grib2" / "gfs.t12z.pgrbf120.2p5deg.grib2"


@pytest.fixture(scope="module")
def grib_b(shared_data: Path) -> Path:
    return shared_data / "winds" / "gfs-grib2" / "gfs.grb"


@pytest.fixture(scope="module")
def sounding_dir(shared_data: Path) -> Path:
    return shared_data / "winds" / "soundings"


@pytest.fixture(scope="module")
def ds_a(grib_a: Path) -> xr.Dataset:
    return _grib_dataset(grib_a)


@pytest.fixture(scope="module")
def ds_b(grib_b: Path) -> xr.Dataset:
    return _grib_dataset(grib_b)


@pytest.fixture(scope="module")
def wind_a(grib_a: Path) -> GridWind:
    return read_gridded(grib_a)


@pytest.fixture(scope="module")
def dat_files(gfs_dir: Path):
    return [parse_cusf_dat(p) for _, p in list_cusf_dat(gfs_dir)]


@pytest.fixture(scope="module")
def dat_wind(gfs_dir: Path) -> GridWind:
    return read_cusf_dat(gfs_dir)


@jax.jit
def _lookup(w: GridWind, t_s, lat, lon, alt, member):
    return jax.vmap(lambda t, a, b, z: w(t, a, b, z, member))(t_s, lat, lon, alt)


def lookup(w: GridWind, t_s, lat, lon, alt, member=0):
    """Vectorised lookups (GridWind evaluates one point; vmap over the arrays)."""
    shape = np.broadcast(t_s, lat, lon, alt).shape
    args = [np.broadcast_to(np.asarray(x, np.float64), shape).ravel() for x in (t_s, lat, lon, alt)]
    return jax.tree_util.tree_map(np.asarray, _lookup(w, *args, member))


def _grib_dataset(path: Path) -> xr.Dataset:
    keys = {"typeOfLevel": "isobaricInhPa", "shortName": ["gh", "u", "v", "t"]}
    return xr.open_dataset(
        path, engine="cfgrib", backend_kwargs={"filter_by_keys": keys, "indexpath": ""}
    ).load()


def _era5_like(ds: xr.Dataset, times, new_names: bool = False) -> xr.Dataset:
    """ERA5 naming and units from a cfgrib GFS dataset: z = gh g0 [m^2/s^2]."""
    tdim, ldim = ("valid_time", "pressure_level") if new_names else ("time", "level")
    dims = (tdim, ldim, "latitude", "longitude")
    nt = len(times)

    def rep(a: np.ndarray) -> np.ndarray:
        return np.repeat(np.asarray(a, np.float32)[None], nt, axis=0)

    return xr.Dataset(
        {
            "z": (
                dims,
                rep(ds.gh.values * G0),
                {"units": "m**2 s**-2", "standard_name": "geopotential"},
            ),
            "u": (dims, rep(ds.u.values), {"units": "m s**-1"}),
            "v": (dims, rep(ds.v.values), {"units": "m s**-1"}),
            "t": (dims, rep(ds.t.values), {"units": "K"}),
        },
        coords={
            tdim: np.asarray(times, "datetime64[ns]"),
            ldim: (ldim, ds.isobaricInhPa.values.astype(np.int32), {"units": "hPa"}),
            "latitude": ds.latitude.values,
            "longitude": ds.longitude.values,
        },
    )


# --- GFS .dat cache ------------------------------------------------------------------


def test_dat_files_plausible(dat_files):
    assert len(dat_files) == 9
    times = np.array([f.time_posix_s for f in dat_files])
    np.testing.assert_array_equal(np.diff(times), HOURS_3_S)
    for f in dat_files:
        assert f.height_m.shape == (31, 41, 41)
        # Header axes agree with the window in the file name (centre 38, 284; radius 10).
        assert f.lat_deg[0] == 28.0 and f.lat_deg[-1] == 48.0
        assert f.lon_deg[0] == 274.0 and f.lon_deg[-1] == 294.0
        assert f.pressure_hpa[0] == 1000.0 and f.pressure_hpa[-1] == 1.0
        assert np.all(np.diff(f.height_m, axis=0) > 0), "height must rise as p falls"
        assert np.all(np.abs(f.u_m_s) < 120.0) and np.all(np.abs(f.v_m_s) < 120.0)
        # 500 hPa near 5.5 km, 1 hPa near 48 km (US76: 5.57 km, 47.8 km).
        assert 5000 < f.height_m[12].mean() < 6000
        assert 45000 < f.height_m[-1].mean() < 50000


def test_dat_wind_metadata_and_temperature(dat_wind, dat_files):
    assert dat_wind.epoch_posix_s == dat_files[0].time_posix_s
    assert dat_wind.time_range_posix_s == (dat_files[0].time_posix_s, dat_files[-1].time_posix_s)
    assert dat_wind.contains(38.0, -76.0) and dat_wind.contains(38.0, 284.0)
    assert not dat_wind.contains(50.0, 284.0) and not dat_wind.contains(38.0, 300.0)
    # Temperature the builder derives from the thickness, on the resampled grid.
    temp = np.asarray(dat_wind.data[..., 2])
    assert 180.0 < temp.min() and temp.max() < 320.0


def test_dat_grid_node_values(dat_wind, dat_files):
    """Lookups at (node lat, lon, time, height of level k) reproduce the file's u, v.

    Tolerance: resampling a piecewise-linear column onto nodes dz apart and
    interpolating back at a level height h_k (the kink) errs by w(1-w) dz |s_up - s_down|
    <= dz/4 |s_up - s_down| (s = du/dz of the layers above and below; every GFS layer is
    thicker than dz = 100 m), plus float32 storage (1e-2 m/s allowance).
    """
    rng = np.random.default_rng(1)
    n = 300
    it = rng.integers(0, 9, n)
    k = rng.integers(0, 31, n)
    iy = rng.integers(0, 41, n)
    ix = rng.integers(0, 41, n)
    f0 = dat_files[0]
    h = np.stack([f.height_m for f in dat_files])
    u = np.stack([f.u_m_s for f in dat_files])
    v = np.stack([f.v_m_s for f in dat_files])
    t_s = np.array([dat_files[i].time_posix_s for i in it]) - dat_wind.epoch_posix_s
    s = lookup(dat_wind, t_s, f0.lat_deg[iy], f0.lon_deg[ix], h[it, k, iy, ix])
    dz = float(dat_wind.dz_m)
    for field, got in ((u, s.u), (v, s.v)):
        col_h = h[it, :, iy, ix]  # (n, 31)
        col_f = field[it, :, iy, ix]
        slopes = np.diff(col_f, axis=1) / np.diff(col_h, axis=1)
        slopes = np.pad(slopes, ((0, 0), (1, 1)))  # constant beyond the end levels
        rows = np.arange(n)
        kink = np.abs(slopes[rows, k + 1] - slopes[rows, k])
        tol = dz / 4.0 * kink + 1e-2
        err = np.abs(got - field[it, k, iy, ix])
        assert np.all(err <= tol), f"max excess {np.max(err - tol)} m/s"
    assert np.all(s.inside)


def test_dat_time_edges_hold_the_end_fields_and_flag_beyond_half_a_step(dat_wind, dat_files):
    """Before the first field and after the last the values are the end field's; a point
    counts as inside up to half the data's time step (3 h here) beyond either end, as
    far from a field as a mid-interval point inside, and outside after that."""
    dt = dat_files[1].time_posix_s - dat_files[0].time_posix_s
    last = dat_files[-1].time_posix_s - dat_wind.epoch_posix_s
    f0 = dat_files[0]
    lat, lon = np.full(5, f0.lat_deg[20]), np.full(5, f0.lon_deg[20])
    alt = np.full(5, 10_000.0)
    before = lookup(dat_wind, np.array([0.0, -0.49, -0.51, -1.0, -3.0]) * dt, lat, lon, alt)
    after = lookup(dat_wind, last + np.array([0.0, 0.49, 0.51, 1.0, 3.0]) * dt, lat, lon, alt)
    for s in (before, after):
        assert list(np.asarray(s.inside)) == [True, True, False, False, False]
        np.testing.assert_array_equal(s.u, np.full(5, s.u[0]))  # held at the end field
        np.testing.assert_array_equal(s.v, np.full(5, s.v[0]))
    assert before.u[0] != after.u[0]  # two different fields


def test_dat_geostrophic_balance(dat_files):
    """500 hPa winds against the geostrophic wind of the 500 hPa height field.

    u_g = -(g0/f) dZ/dy, v_g = (g0/f) dZ/dx, f = 2 Omega sin(lat), centred differences
    on the sphere (dy = R dlat, dx = R cos(lat) dlon). At 28-48 N the synoptic Rossby
    number is about 0.1-0.3, so the ageostrophic part is a fraction of the wind: we ask
    for correlation > 0.9 and an RMS vector difference < 0.35 of the RMS speed. A grid
    read in the wrong order, a swapped u/v or a sign error would fail by far.
    """
    for f in dat_files:
        k = int(np.nonzero(f.pressure_hpa == 500.0)[0][0])
        z = f.height_m[k]
        lat = np.deg2rad(f.lat_deg)
        lon = np.deg2rad(f.lon_deg)
        fcor = 2.0 * OMEGA_EARTH * np.sin(lat[1:-1])[:, None]
        dzdy = (z[2:, 1:-1] - z[:-2, 1:-1]) / (R_EARTH_M * (lat[2:] - lat[:-2]))[:, None]
        dzdx = (z[1:-1, 2:] - z[1:-1, :-2]) / (
            R_EARTH_M * np.cos(lat[1:-1])[:, None] * (lon[2:] - lon[:-2])[None, :]
        )
        ug, vg = -G0 / fcor * dzdy, G0 / fcor * dzdx
        u, v = f.u_m_s[k, 1:-1, 1:-1], f.v_m_s[k, 1:-1, 1:-1]
        corr = np.corrcoef(np.r_[ug.ravel(), vg.ravel()], np.r_[u.ravel(), v.ravel()])[0, 1]
        rms_diff = np.sqrt(np.mean((ug - u) ** 2 + (vg - v) ** 2))
        rms_speed = np.sqrt(np.mean(u**2 + v**2))
        assert corr > 0.9, (f.path.name, corr)
        assert rms_diff < 0.35 * rms_speed, (f.path.name, rms_diff, rms_speed)


def test_dat_longitude_conventions_and_window(gfs_dir, dat_wind):
    lat = np.array([30.2, 38.0, 45.7])
    lon_w = np.array([-85.3, -76.0, -67.1])
    alt = np.array([500.0, 9000.0, 20000.0])
    a = lookup(dat_wind, 4000.0, lat, lon_w, alt)
    b = lookup(dat_wind, 4000.0, lat, lon_w + 360.0, alt)
    # Same grid cells and weights; float32 longitude arithmetic differs in the last bits.
    np.testing.assert_allclose(a.u, b.u, atol=1e-4)
    np.testing.assert_allclose(a.v, b.v, atol=1e-4)
    window = (1777665000.0, 1777672000.0)  # between files 1 and 2 (0-based)
    w1 = read_cusf_dat(gfs_dir, bbox=(35, 40, -80, -75), time_range_posix_s=window)
    w2 = read_cusf_dat(gfs_dir, bbox=(35, 40, 280, 285), time_range_posix_s=window)
    np.testing.assert_array_equal(np.asarray(w1.data), np.asarray(w2.data))
    assert w1.time_range_posix_s == (1777658400.0, 1777680000.0)  # bracketing files
    assert w1.shape["latitudes"] == 13 and w1.shape["longitudes"] == 13  # 1-cell margin
    t_rel = 5000.0 + dat_wind.epoch_posix_s - w1.epoch_posix_s
    c = lookup(w1, t_rel, 37.3, -77.7, 12000.0)
    d = lookup(dat_wind, 5000.0, 37.3, -77.7, 12000.0)
    np.testing.assert_allclose(c.u, d.u, atol=1e-4)
    np.testing.assert_allclose(c.v, d.v, atol=1e-4)


# --- GRIB2 and NetCDF ------------------------------------------------------------------


def test_grib_plausible(grib_a, grib_b):
    for path in (grib_a, grib_b):
        f = open_pressure_levels(path)
        h, u, v, t = f["height_m"], f["u_m_s"], f["v_m_s"], f["temperature_k"]
        assert h.shape == (1, 1, 26, 73, 144)
        assert np.all(np.diff(h[0, 0], axis=0) > 0)
        assert np.all(np.abs(u) < 120.0) and np.all(np.abs(v) < 120.0)
        assert 180.0 < t.min() and t.max() < 320.0
        assert f["pressure_pa"][0] == 100000.0 and f["pressure_pa"][-1] == 1000.0
        assert check_grib_file(path) > 4 * 26


def test_grib_longitude_conventions(grib_a, wind_a):
    east = read_gridded(grib_a, bbox=(20, 60, 260, 300))
    west = read_gridded(grib_a, bbox=(20, 60, -100, -60))
    np.testing.assert_array_equal(np.asarray(east.data), np.asarray(west.data))
    lat = np.array([25.0, 41.3, 57.9])
    lon = np.array([-97.5, -80.2, -62.6])
    alt = np.array([1500.0, 10000.0, 25000.0])
    ref = lookup(wind_a, 0.0, lat, lon, alt)
    for w in (east, west):
        for lo in (lon, lon + 360.0):
            s = lookup(w, 0.0, lat, lo, alt)
            np.testing.assert_allclose(s.u, ref.u, atol=1e-4)
            np.testing.assert_allclose(s.v, ref.v, atol=1e-4)


def test_grib_antimeridian_box(grib_a, wind_a):
    w = read_gridded(grib_a, bbox=(20, 60, 170, -170))
    assert w.shape["longitudes"] == 11  # 167.5 .. 192.5 with one cell of margin
    assert w.contains(40.0, 180.0) and w.contains(40.0, -175.0) and w.contains(40.0, 175.0)
    assert not w.contains(40.0, 160.0) and not w.contains(40.0, -160.0)
    # Same values as the global grid on either side of 180 deg.
    lon = np.linspace(175.0, 185.0, 41)
    lon_mixed = np.where(lon > 180.0, lon - 360.0, lon)
    ref = lookup(wind_a, 0.0, 45.0, lon, 11000.0)
    s = lookup(w, 0.0, 45.0, lon_mixed, 11000.0)
    np.testing.assert_allclose(s.u, ref.u, atol=1e-4)
    assert np.all(s.inside)
    # Continuity across 180: steps of 0.001 deg change u by at most the largest grid
    # gradient times the step.
    fine = np.linspace(179.9, 180.1, 201)
    fine_mixed = np.where(fine > 180.0, fine - 360.0, fine)
    su = lookup(w, 0.0, 45.0, fine_mixed, 11000.0).u
    nodes = lookup(wind_a, 0.0, 45.0, np.arange(165.0, 196.0, 2.5), 11000.0).u
    max_grad = np.max(np.abs(np.diff(nodes))) / 2.5  # m/s per degree
    assert np.max(np.abs(np.diff(su))) <= max_grad * 0.001 * 1.01 + 1e-4


def test_select_lon_indices_wraps():
    lon = np.arange(0.0, 360.0, 2.5)
    idx, out = select_lon_indices(lon, BBox(0, 10, -10, 10))
    assert np.all(np.diff(out) == 2.5)
    np.testing.assert_array_equal(lon[idx] % 360.0, out % 360.0)
    assert out[0] == 347.5 and out[-1] == 372.5
    idx2, out2 = select_lon_indices(lon - 180.0, BBox(0, 10, 350, 10))
    np.testing.assert_array_equal(out2 % 360.0, out % 360.0)


@pytest.mark.parametrize("new_names", [False, True])
def test_era5_netcdf_matches_grib(tmp_path, ds_a, wind_a, new_names):
    path = tmp_path / "era5.nc"
    _era5_like(ds_a, [ds_a.valid_time.values], new_names).to_netcdf(path)
    assert detect_format(path) == "netcdf"
    n = load_winds(path)
    assert n.epoch_posix_s == wind_a.epoch_posix_s
    rng = np.random.default_rng(3)
    lat = rng.uniform(-80, 80, 200)
    lon = rng.uniform(-180, 360, 200)
    alt = rng.uniform(0, 30000, 200)
    a, b = lookup(wind_a, 0.0, lat, lon, alt), lookup(n, 0.0, lat, lon, alt)
    # z/g0 round trip in float32 moves heights by ~2 mm: float32-level agreement.
    for x, y in ((a.u, b.u), (a.v, b.v), (a.temperature, b.temperature)):
        np.testing.assert_allclose(x, y, atol=1e-3)
    np.testing.assert_allclose(a.pressure, b.pressure, rtol=1e-5)
    # And with a box given in the other convention.
    nb = read_gridded(path, bbox=(-30, 30, 150, 210))
    c = lookup(nb, 0.0, 10.0, -175.0, 8000.0)
    d = lookup(wind_a, 0.0, 10.0, 185.0, 8000.0)
    np.testing.assert_allclose(c.u, d.u, atol=1e-3)


def test_lazy_box_on_global_quarter_degree_netcdf(tmp_path):
    """A global 0.25 deg file in -180..180 convention: a small box is read without
    loading the whole field (tracemalloc peak of the read < 5 % of one full variable;
    the box is 0.2 % of it), values at
    the nodes are the file's, and boxes across the antimeridian or in 0..360 work."""
    import tracemalloc

    lat = np.arange(90.0, -90.01, -0.25)
    lon = np.arange(-180.0, 180.0, 0.25)
    levels = np.array([1000.0, 850.0, 500.0, 250.0])  # hPa
    heights = np.array([110.0, 1457.0, 5574.0, 10363.0])  # US76 at those pressures [m]
    la, lo = np.meshgrid(np.deg2rad(lat), np.deg2rad(lon), indexing="ij")
    u2 = 10.0 * np.cos(la) + 5.0 * np.sin(lo)  # analytic, smooth across 180 deg
    v2 = 3.0 * np.sin(2.0 * lo)
    shape = (1, levels.size, lat.size, lon.size)
    dims = ("time", "level", "latitude", "longitude")
    ones = np.ones(shape, np.float32)
    ds = xr.Dataset(
        {
            "z": (
                dims,
                ones * (G0 * heights)[None, :, None, None].astype(np.float32),
                {"units": "m**2 s**-2"},
            ),
            "u": (dims, ones * u2.astype(np.float32)),
            "v": (dims, ones * v2.astype(np.float32)),
            "t": (dims, ones * 250.0),
        },
        coords={
            "time": [np.datetime64("2024-01-01", "ns")],
            "level": levels,
            "latitude": lat,
            "longitude": lon,
        },
    )
    path = tmp_path / "global_0p25.nc"
    ds.to_netcdf(path)
    full_var_mib = levels.size * lat.size * lon.size * 8 / 2**20  # one variable, float64
    box = (40.0, 45.0, 170.0, -170.0)
    open_pressure_levels(path, bbox=box)  # first call: library caches, imports
    tracemalloc.start()
    fields = open_pressure_levels(path, bbox=box)  # the reading step (builder excluded)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak / 2**20 < 0.05 * full_var_mib, (peak / 2**20, full_var_mib)
    assert fields["u_m_s"].shape == (1, 1, 4, 23, 83)
    w = read_gridded(path, bbox=box)
    assert w.shape["latitudes"] == 23 and w.shape["longitudes"] == 83  # 1-cell margin
    qlat = np.array([40.0, 42.25, 45.0, 43.0])
    qlon = np.array([170.0, 180.0, -170.0, -179.75])
    s = lookup(w, 0.0, qlat, qlon, 3000.0)
    exp_u = 10.0 * np.cos(np.deg2rad(qlat)) + 5.0 * np.sin(np.deg2rad(qlon))
    np.testing.assert_allclose(s.u, exp_u, atol=1e-4)
    np.testing.assert_allclose(s.v, 3.0 * np.sin(2.0 * np.deg2rad(qlon)), atol=1e-4)
    w360 = read_gridded(path, bbox=(40.0, 45.0, 280.0, 285.0))
    s360 = lookup(w360, 0.0, 42.0, np.array([-78.0, 282.0]), 3000.0)
    np.testing.assert_allclose(
        s360.u, 10.0 * np.cos(np.deg2rad(42.0)) + 5.0 * np.sin(np.deg2rad(-78.0)), atol=1e-4
    )


BOX = (0.0, 60.0, 200.0, 300.0)  # keeps the multi-file tests fast (lazy box read)


def test_time_axis_linear_interpolation(tmp_path, ds_a, ds_b):
    """Two NetCDF files 3 h apart (fields of the two GRIB files): lookups in between are
    linear in time; one file with a time dimension gives the same; a window keeps the
    bracketing times."""
    t0 = np.datetime64("2020-01-01T00:00", "ns")
    times = [t0 + np.timedelta64(3 * i, "h") for i in range(3)]
    pa, pb, pc = (tmp_path / f"f{i}.nc" for i in range(3))
    _era5_like(ds_a, [times[0]]).to_netcdf(pa)
    _era5_like(ds_b, [times[1]]).to_netcdf(pb)
    _era5_like(ds_a, [times[2]]).to_netcdf(pc)
    wa, wb = read_gridded(pa, bbox=BOX), read_gridded(pb, bbox=BOX)
    w = read_gridded([pb, pa], bbox=BOX)  # order of the list does not matter
    assert w.shape["times"] == 2 and w.epoch_posix_s == wa.epoch_posix_s
    assert w.time_range_posix_s == (wa.epoch_posix_s, wa.epoch_posix_s + HOURS_3_S)
    rng = np.random.default_rng(5)
    lat, lon, alt = rng.uniform(2, 58, 50), rng.uniform(-158, -62, 50), rng.uniform(0, 2e4, 50)
    sa, sb = lookup(wa, 0.0, lat, lon, alt), lookup(wb, 0.0, lat, lon, alt)
    for frac in (0.0, 0.25, 0.5, 1.0):
        s = lookup(w, frac * HOURS_3_S, lat, lon, alt)
        np.testing.assert_allclose(s.u, (1 - frac) * sa.u + frac * sb.u, atol=2e-4)
        np.testing.assert_allclose(s.v, (1 - frac) * sa.v + frac * sb.v, atol=2e-4)
    # One file holding both times.
    both = xr.concat([_era5_like(ds_a, [times[0]]), _era5_like(ds_b, [times[1]])], dim="time")
    both.to_netcdf(tmp_path / "both.nc")
    w2 = read_gridded(tmp_path / "both.nc", bbox=BOX)
    np.testing.assert_array_equal(np.asarray(w2.data), np.asarray(w.data))
    # Time window inside the second interval keeps times 1 and 2 only.
    start = wa.epoch_posix_s
    w3 = read_gridded(
        [pa, pb, pc], bbox=BOX, time_range_posix_s=(start + 4 * 3600, start + 5 * 3600)
    )
    assert w3.time_range_posix_s == (start + HOURS_3_S, start + 2 * HOURS_3_S)
    s3 = lookup(w3, 0.0, lat, lon, alt)
    np.testing.assert_allclose(s3.u, sb.u, atol=1e-5)


def test_grib_files_as_time_series_and_members(tmp_path, grib_a, grib_b, ds_a, ds_b, wind_a):
    g = read_gridded([grib_b, grib_a], bbox=BOX)  # 2011-10-11 and 2011-01-15 valid times
    assert g.epoch_posix_s == wind_a.epoch_posix_s and g.shape["times"] == 2
    # GEFS-style ensemble: a 'number' dimension is the member axis (fields of A and B).
    t = [np.datetime64("2020-01-01T00:00", "ns")]
    ens = xr.concat([_era5_like(ds_a, t), _era5_like(ds_b, t)], dim="number")
    ens = ens.assign_coords(number=[0, 1]).transpose("time", "number", ...)
    ens.to_netcdf(tmp_path / "ens.nc")
    we = read_gridded(tmp_path / "ens.nc", bbox=BOX)
    assert we.n_members == 2
    t_b = g.time_range_posix_s[1] - g.epoch_posix_s
    lat, lon, alt = np.array([5.0, 40.0, 55.0]), np.array([-150.0, 255.0, -70.0]), 1e4
    for m, t_g in ((0, 0.0), (1, t_b)):
        s = lookup(we, 0.0, lat, lon, alt, member=m)
        r = lookup(g, t_g, lat, lon, alt)
        np.testing.assert_allclose(s.u, r.u, atol=1e-3)
        np.testing.assert_allclose(s.v, r.v, atol=1e-3)
    np.testing.assert_allclose(
        lookup(g, 0.0, lat, lon, alt).u, lookup(wind_a, 0.0, lat, lon, alt).u, atol=1e-5
    )


# --- Soundings ---------------------------------------------------------------------------


def test_wind_components_convention():
    u, v = wind_components(np.array([10.0, 10.0, 10.0]), np.array([0.0, 90.0, 270.0]))
    np.testing.assert_allclose(u, [0.0, -10.0, 10.0], atol=1e-12)  # from E blows west
    np.testing.assert_allclose(v, [-10.0, 0.0, 0.0], atol=1e-12)  # from N blows south


def test_soundings_load_plausible(sounding_dir):
    for path in sorted(sounding_dir.glob("*_*")):
        if path.name.startswith("LICENSE"):
            continue
        w = load_winds(path)
        assert w.shape["latitudes"] == 1 and w.shape["longitudes"] == 1
        z = np.linspace(1000.0, 10000.0, 19)
        s = lookup(w, 0.0, 40.0, -100.0, z)
        assert np.all(np.abs(s.u) < 120) and np.all(np.abs(s.v) < 120)
        assert np.all((s.temperature > 180) & (s.temperature < 320))
        assert np.all(np.diff(s.pressure) < 0)
        assert w.has_atmosphere


def test_boise_wyoming_vs_iowa(sounding_dir):
    """The same ascent in two formats: Wyoming (m/s) and Iowa Mesonet (knots)."""
    a = parse_wyoming_csv(sounding_dir / "wyoming_BOI_2010-12-09_12Z.csv")
    b = parse_iastate_json(sounding_dir / "iastate_BOI_2010-12-09_12Z.json")
    ia, ib = [], []
    ok_b = np.isfinite(b.u_m_s)
    for i in np.nonzero(np.isfinite(a.u_m_s))[0]:
        j = np.nonzero(ok_b & (np.abs(b.height_m - a.height_m[i]) <= 20.0))[0]
        if j.size:
            ia.append(i)
            ib.append(j[np.argmin(np.abs(b.height_m[j] - a.height_m[i]))])
    assert len(ia) > 40
    du, dv = a.u_m_s[ia] - b.u_m_s[ib], a.v_m_s[ia] - b.v_m_s[ib]
    # Iowa rounds speed to 1 kt (0.26 m/s half-step) and direction to 5 deg.
    assert np.max(np.abs(du)) < 1.0 and np.max(np.abs(dv)) < 1.0
    wa = read_sounding(sounding_dir / "wyoming_BOI_2010-12-09_12Z.csv")
    wb = read_sounding(sounding_dir / "iastate_BOI_2010-12-09_12Z.json")
    z = a.height_m[ia]
    sa, sb = lookup(wa, 0.0, 0.0, 0.0, z), lookup(wb, 0.0, 0.0, 0.0, z)
    assert np.max(np.abs(sa.u - sb.u)) < 1.5 and np.max(np.abs(sa.v - sb.v)) < 1.5
    zz = np.arange(1000.0, 32000.0, 250.0)
    sa, sb = lookup(wa, 0.0, 0.0, 0.0, zz), lookup(wb, 0.0, 0.0, 0.0, zz)
    assert np.sqrt(np.mean((sa.u - sb.u) ** 2 + (sa.v - sb.v) ** 2)) < 1.0
    assert abs(a.time_posix_s - b.time_posix_s) < 3600.0  # launch 11:06 vs nominal 12Z


def test_igra2_three_soundings(sounding_dir):
    path = sounding_dir / "igra2_USM00070026_data_excerpt.txt"
    heads = igra2_headers(path)
    assert [h.n_levels for h in heads] == [158, 157, 147]
    assert np.all(np.diff([h.time_posix_s for h in heads]) == 12 * 3600.0)
    # The excerpt stops after the third header record: that sounding has no data lines.
    with pytest.raises(WindDataError, match="sounding 2 declares 147 levels, found 0"):
        parse_igra2(path, index=2)
    assert heads[0].lat_deg == pytest.approx(71.2889) and heads[0].lon_deg == pytest.approx(
        -156.7833
    )
    for k, h in enumerate(heads[:2]):
        s = parse_igra2(path, index=k)
        assert s.height_m.size == h.n_levels
        by_time = parse_igra2(path, time_posix_s=h.time_posix_s)
        np.testing.assert_array_equal(by_time.u_m_s, s.u_m_s)
        ok = np.isfinite(s.pressure_pa) & np.isfinite(s.height_m)
        order = np.argsort(-s.pressure_pa[ok])
        assert np.all(np.diff(s.height_m[ok][order]) > 0)
        speed = np.hypot(s.u_m_s, s.v_m_s)
        assert 5.0 < np.nanmax(speed) < 80.0  # tenths of m/s decoded
        t = s.temperature_k[np.isfinite(s.temperature_k)]
        assert 180 < t.min() and t.max() < 320
    # Fixed-width decoding of one record of sounding 0 (file line 6):
    # "10   518  85000  1383B  -35B  946     8    64    21"
    s0 = parse_igra2(path, index=0)
    j = int(np.nonzero(s0.pressure_pa == 85000.0)[0][0])
    assert s0.height_m[j] == 1383.0
    assert s0.temperature_k[j] == pytest.approx(273.15 - 3.5)
    assert s0.u_m_s[j] == pytest.approx(-2.1 * np.sin(np.deg2rad(64.0)))
    assert s0.v_m_s[j] == pytest.approx(-2.1 * np.cos(np.deg2rad(64.0)))
    w1 = read_sounding(path, index=1)
    assert w1.epoch_posix_s == heads[1].time_posix_s
    with pytest.raises(WindDataError, match="no sounding at POSIX"):
        parse_igra2(path, time_posix_s=0.0)


# --- Bad files ---------------------------------------------------------------------------


def test_truncated_grib(tmp_path, grib_a):
    raw = grib_a.read_bytes()
    for frac in (0.5, 0.9999):
        bad = tmp_path / f"cut{frac}.grib2"
        bad.write_bytes(raw[: int(len(raw) * frac)])
        with pytest.raises(WindDataError, match=r"cut.*truncated GRIB"):
            load_winds(bad)


def test_netcdf_without_winds(tmp_path, ds_a):
    ds = _era5_like(ds_a, [np.datetime64("2020-01-01", "ns")])
    path = tmp_path / "nowind.nc"
    ds.drop_vars(["u", "v"]).to_netcdf(path)
    with pytest.raises(WindDataError, match=r"nowind\.nc: no wind variables"):
        load_winds(path)
    path2 = tmp_path / "noheight.nc"
    ds.drop_vars(["z"]).to_netcdf(path2)
    with pytest.raises(WindDataError, match=r"noheight\.nc: no geopotential height"):
        load_winds(path2)


def test_sounding_without_heights(tmp_path, sounding_dir):
    df = pd.read_csv(sounding_dir / "wyoming_BOI_2010-12-09_12Z.csv")
    df["geopotential height_m"] = np.nan
    path = tmp_path / "wyoming_noheights.csv"
    df.to_csv(path, index=False)
    with pytest.raises(WindDataError, match=r"wyoming_noheights\.csv: sounding has no heights"):
        load_winds(path)


def test_dat_wrong_point_count(tmp_path, gfs_dir):
    d = tmp_path / "cache"
    d.mkdir()
    shutil.copy(gfs_dir / "dataset.txt", d)
    src = list_cusf_dat(gfs_dir)[0][1]
    lines = src.read_text().splitlines(keepends=True)
    (d / src.name).write_text("".join(lines[:-10]))
    with pytest.raises(
        WindDataError, match=rf"{src.name}: wrong point count: expected 52111.*found 52101"
    ):
        load_winds(d)
    # A half-written last line is caught too.
    (d / src.name).write_text("".join(lines[:-1]) + lines[-1].split(",")[0] + ",\n")
    with pytest.raises(WindDataError, match=src.name):
        load_winds(d)


def test_load_winds_dispatch_and_errors(tmp_path, gfs_dir, grib_a, sounding_dir):
    assert detect_format(gfs_dir) == "cusf_dat"
    assert detect_format(grib_a) == "grib"
    assert detect_format(sounding_dir / "igra2_USM00070026_data_excerpt.txt") == "sounding"
    junk = tmp_path / "winds.xyz"
    junk.write_bytes(b"\x00\x01\x02 not a wind file")
    with pytest.raises(WindDataError, match=r"winds\.xyz: unrecognised"):
        load_winds(junk)
    with pytest.raises(WindDataError, match="no such file"):
        load_winds(tmp_path / "missing.grib2")
    empty = tmp_path / "emptydir"
    empty.mkdir()
    with pytest.raises(WindDataError, match="emptydir"):
        load_winds(empty)
    with pytest.raises(ValueError, match="bbox"):
        read_gridded(grib_a, bbox=(10, 0, 0, 10))
