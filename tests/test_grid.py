"""The regular-grid wind lookup shared by every gridded source (habjax/winds/grid.py)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHARED_DATA, require_path

from habjax.winds.grid import WindDataError, grid_from_pressure_levels, profile_wind

P_PA = np.array([1000.0, 850.0, 700.0, 500.0, 300.0, 200.0, 100.0]) * 100.0
H_STD = np.array([100.0, 1500.0, 3000.0, 5600.0, 9200.0, 11800.0, 16200.0])


LAT = np.arange(30.0, 41.0, 1.0)
LON_GLOBAL = np.arange(0.0, 360.0, 2.5)


def _synthetic(nt=3, lat=LAT, lon=LON_GLOBAL, members=1):
    """Smooth fields on pressure levels: u = f(t, lat, lon, level) known in closed form."""
    tt, kk, yy, xx = np.meshgrid(np.arange(nt), np.arange(P_PA.size), lat, lon, indexing="ij")
    h = H_STD[kk] + 20.0 * np.cos(np.radians(xx)) + 5.0 * (yy - 35.0)
    u = 10.0 + 2.0 * kk + 0.5 * tt + 3.0 * np.sin(np.radians(xx)) + 0.2 * (yy - 35.0)
    v = -3.0 + kk - 0.3 * tt + np.cos(np.radians(2 * xx))
    t = 288.0 - 6.0 * kk
    shp = (members,) + h.shape
    m = np.arange(members).reshape((members, 1, 1, 1, 1))
    return dict(
        times_posix_s=1.7e9 + 3600.0 * np.arange(nt),
        pressure_pa=P_PA,
        lat_deg=lat,
        lon_deg=lon,
        height_m=np.broadcast_to(h, shp).copy(),
        u_m_s=np.broadcast_to(u, shp) + m,
        v_m_s=np.broadcast_to(v, shp).copy(),
        temperature_k=np.broadcast_to(t, shp).astype(float),
    ), (h, u, v)


def _lookup(g, t, lat, lon, alt, member=0):
    shape = np.broadcast(t, lat, lon, alt).shape or (1,)
    f = jax.jit(jax.vmap(lambda a, b, c, d: g(a, b, c, d, member)))
    return f(*(jnp.broadcast_to(jnp.asarray(x, float), shape) for x in (t, lat, lon, alt)))


def test_values_at_grid_nodes_on_level_heights():
    kw, (h, u, v) = _synthetic()
    g = grid_from_pressure_levels(**kw, source="synthetic", dz_m=10.0, dtype=np.float64)
    rng = np.random.default_rng(0)
    it, k, iy, ix = (rng.integers(0, n, 200) for n in h.shape)
    s = _lookup(g, 3600.0 * it, kw["lat_deg"][iy], kw["lon_deg"][ix], h[it, k, iy, ix])
    # Level heights are not on the 10 m grid: the resampled column is exact at grid
    # nodes and linear between, so the error is bounded by the kink at the level:
    # dz/4 * |slope change| (u changes 2 m/s per level over >= 1.4 km).
    np.testing.assert_allclose(np.asarray(s.u), u[it, k, iy, ix], atol=0.02)
    np.testing.assert_allclose(np.asarray(s.v), v[it, k, iy, ix], atol=0.02)
    np.testing.assert_allclose(np.asarray(s.pressure), P_PA[k], rtol=2e-4)
    assert np.all(np.asarray(s.inside))


def test_continuity_in_every_axis_and_across_the_seam():
    kw, _ = _synthetic()
    g = grid_from_pressure_levels(**kw, source="synthetic", dz_m=50.0, dtype=np.float64)
    n = 20001
    alt = np.linspace(-500.0, 20000.0, n)
    s = _lookup(g, 1800.0, 35.3, 10.0, alt)
    du = np.abs(np.diff(np.asarray(s.u)))
    # Max vertical gradient of u: 2 m/s per 1.4 km level gap -> 1.5e-3 /m.
    assert du.max() <= 1.5e-3 * (alt[1] - alt[0]) * 1.01
    lon = np.linspace(-20.0, 20.0, n)  # crosses 0 = 360 on a global grid
    s = _lookup(g, 1800.0, 35.3, lon, 4000.0)
    d = np.abs(np.diff(np.asarray(s.u)))
    # d u / d lon <= 3 * pi/180 plus height-slope effects; bound 0.1 m/s per degree.
    assert d.max() <= 0.1 * (lon[1] - lon[0])
    # Both conventions give identical winds.
    a = _lookup(g, 1800.0, 35.3, np.array([-10.0, -170.0, 179.9]), 4000.0)
    b = _lookup(g, 1800.0, 35.3, np.array([350.0, 190.0, 179.9]), 4000.0)
    np.testing.assert_allclose(np.asarray(a.u), np.asarray(b.u), atol=1e-10)
    assert np.all(np.asarray(a.inside))
    t = np.linspace(-2000.0, 9200.0, 3001)
    s = _lookup(g, t, 35.3, 10.0, 4000.0)
    assert np.abs(np.diff(np.asarray(s.u))).max() <= 0.5 / 3600.0 * (t[1] - t[0]) * 1.01
    # Inside up to half the 1 h time step beyond the first and last fields (TIME_EDGE_CELLS).
    inside = np.asarray(s.inside)
    np.testing.assert_array_equal(inside, (t >= -1800.0) & (t <= 9000.0))


def test_antimeridian_regional_grid_and_domain_flags():
    lon = np.arange(170.0, 191.0, 1.0)  # 170E .. 170W in 0..360 convention
    kw, _ = _synthetic(lon=lon)
    g = grid_from_pressure_levels(**kw, source="dateline", dz_m=50.0, dtype=np.float64)
    assert not g.global_lon
    s = _lookup(g, 0.0, 35.0, np.array([175.0, 179.999, -179.999, -175.0, -169.0, 160.0]), 3000.0)
    inside = np.asarray(s.inside)
    assert inside[:4].all() and not inside[4] and not inside[5]
    u = np.asarray(s.u)
    assert abs(u[1] - u[2]) < 1e-3  # continuous across 180
    assert g.contains(35.0, -175.0) and not g.contains(35.0, 160.0) and not g.contains(45.0, 175.0)
    s = _lookup(g, 0.0, np.array([29.0, 30.0, 40.0, 41.0]), 175.0, 3000.0)
    np.testing.assert_array_equal(np.asarray(s.inside), [False, True, True, False])


def test_member_axis_and_profiles():
    kw, _ = _synthetic(members=2)
    g = grid_from_pressure_levels(**kw, source="ens", dz_m=50.0, dtype=np.float64)
    assert g.n_members == 2
    a = _lookup(g, 0.0, 35.0, 10.0, 3000.0, member=0)
    b = _lookup(g, 0.0, 35.0, 10.0, 3000.0, member=1)
    assert float((b.u - a.u)[0]) == pytest.approx(1.0, abs=1e-9)
    prof = profile_wind(
        height_m=H_STD, u_m_s=np.arange(7.0), v_m_s=np.zeros(7), source="profile", dtype=np.float64
    )
    s = _lookup(
        prof,
        np.array([0.0, 1e6]),
        np.array([-80.0, 80.0]),
        np.array([0.0, 200.0]),
        np.array([1500.0, 1500.0]),
    )
    np.testing.assert_allclose(np.asarray(s.u), [1.0, 1.0], atol=1e-12)
    assert np.asarray(s.inside).all()


def test_bad_arrays_raise():
    kw, _ = _synthetic()
    bad = dict(kw, height_m=kw["height_m"][..., ::-1, :, :].copy())
    bad["height_m"] = bad["height_m"][:, :, ::-1]  # heights fall as pressure falls
    bad["height_m"] = -kw["height_m"]
    with pytest.raises(WindDataError, match="does not rise"):
        grid_from_pressure_levels(**bad, source="bad")
    irregular = dict(kw, times_posix_s=kw["times_posix_s"] + np.array([0.0, 0.0, 100.0]))
    with pytest.raises(WindDataError, match="regularly spaced"):
        grid_from_pressure_levels(**irregular, source="bad")
    with pytest.raises(WindDataError, match="shape"):
        grid_from_pressure_levels(**dict(kw, u_m_s=kw["u_m_s"][..., :3]), source="bad")


def _tawhiri_order(raw, t, lat, lon, alt):
    """CUSF Tawhiri's scheme in float64 (interpolate.pyx): trilinear weights in
    (time, lat, lon); interpolate each level's height with them; locate the altitude in
    that column (linear, extrapolating beyond the ends); u, v with the same weights."""
    times, lats, lons = raw["times"], raw["lat"], raw["lon"]
    ft = (t - times[0]) / (times[1] - times[0])
    fy = (lat - lats[0]) / (lats[1] - lats[0])
    fx = ((lon - lons[0]) % 360.0) / (lons[1] - lons[0])
    i0, j0, k0 = int(ft), int(fy), int(fx)
    wt, wy, wx = ft - i0, fy - j0, fx - k0

    def tri(a):  # a: (nt, nlev, ny, nx) -> (nlev,)
        out = 0.0
        for di, w1 in ((0, 1 - wt), (1, wt)):
            for dj, w2 in ((0, 1 - wy), (1, wy)):
                for dk, w3 in ((0, 1 - wx), (1, wx)):
                    out = out + w1 * w2 * w3 * a[i0 + di, :, j0 + dj, k0 + dk]
        return out

    h, u, v = tri(raw["h"]), tri(raw["u"]), tri(raw["v"])
    k = int(np.clip(np.searchsorted(h, alt) - 1, 0, h.size - 2))
    w = (alt - h[k]) / (h[k + 1] - h[k])
    return u[k] + w * (u[k + 1] - u[k]), v[k] + w * (v[k + 1] - v[k])


def test_agrees_with_tawhiri_interpolation_order_on_real_gfs():
    """Resampled columns (habjax) vs heights-first (Tawhiri) on the real GFS .dat."""
    from habjax.winds.cusf_dat import list_cusf_dat, parse_cusf_dat, read_cusf_dat

    d = require_path(SHARED_DATA / "winds" / "gfs-2026050118z")
    files = list_cusf_dat(d)[:3]
    parsed = [parse_cusf_dat(f) for _, f in files]
    p0 = parsed[0]
    raw = {
        "times": np.array([t for t, _ in files]),
        "lat": np.asarray(p0.lat_deg),
        "lon": np.asarray(p0.lon_deg),
        "h": np.stack([np.asarray(p.height_m) for p in parsed]),
        "u": np.stack([np.asarray(p.u_m_s) for p in parsed]),
        "v": np.stack([np.asarray(p.v_m_s) for p in parsed]),
    }
    g = read_cusf_dat(d, time_range_posix_s=(raw["times"][0], raw["times"][-1]))
    rng = np.random.default_rng(1)
    n = 1500
    t = rng.uniform(0.0, raw["times"][-1] - raw["times"][0] - 1.0, n)
    lat = rng.uniform(30.0, 46.0, n)
    lon = rng.uniform(-84.0, -68.0, n)
    alt = rng.uniform(500.0, 35000.0, n)
    ref = np.array(
        [
            _tawhiri_order(raw, raw["times"][0] + a, b, c, e)
            for a, b, c, e in zip(t, lat, lon, alt, strict=True)
        ]
    )
    s = _lookup(g, t + raw["times"][0] - g.epoch_posix_s, lat, lon, alt)
    du = np.asarray(s.u) - ref[:, 0]
    dv = np.asarray(s.v) - ref[:, 1]
    rms = float(np.sqrt(np.mean(du**2 + dv**2)))
    print(
        f"habjax vs Tawhiri order: RMS vector difference {rms:.3f} m/s,"
        f" max {np.max(np.hypot(du, dv)):.2f} m/s"
    )
    assert rms < 0.2
    assert np.percentile(np.hypot(du, dv), 99) < 1.0
