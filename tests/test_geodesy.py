"""habjax.geodesy against published WGS84 values and PROJ's geodesic (pyproj.Geod)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from habjax import geodesy as g

pyproj = pytest.importorskip("pyproj")
WGS84 = pyproj.Geod(ellps="WGS84")
SPHERE = pyproj.Geod(a=g.SPHERE_RADIUS_M, f=0.0)


def test_radii_match_published_wgs84_values():
    """NIMA TR8350.2 table 3.3 / 3.1: M and N at the equator, the polar radius a^2/b."""
    m, n = g.radii_m(np.array([0.0, 90.0]))
    np.testing.assert_allclose(n[0], 6378137.0, rtol=0, atol=1e-6)
    np.testing.assert_allclose(m[0], 6335439.327, rtol=0, atol=1e-3)  # a (1 - e^2)
    np.testing.assert_allclose(m[1], 6399593.626, rtol=0, atol=1e-3)  # a^2 / b
    np.testing.assert_allclose(n[1], 6399593.626, rtol=0, atol=1e-3)
    ms, ns = g.radii_m(np.array([10.0, -70.0]), earth="sphere")
    np.testing.assert_array_equal(ms, g.SPHERE_RADIUS_M)
    np.testing.assert_array_equal(ns, g.SPHERE_RADIUS_M)


def test_radii_give_the_geodesic_length_of_a_small_arc():
    """One arc-second north / east at several latitudes: M dphi and N cos(phi) dlambda are
    PROJ's geodesic lengths to 1e-9 (the arc is locally a meridian / parallel)."""
    d = 1.0 / 3600.0
    for lat in (-75.0, -30.0, 0.0, 12.5, 45.0, 80.0):
        m, n = g.radii_m(lat)
        _, _, north = WGS84.inv(0.0, lat - d / 2, 0.0, lat + d / 2)
        _, _, east = WGS84.inv(-d / 2, lat, d / 2, lat)
        assert np.radians(d) * m == pytest.approx(north, rel=1e-9)
        assert np.radians(d) * n * np.cos(np.radians(lat)) == pytest.approx(east, rel=1e-8)


@pytest.mark.parametrize("earth,geod", [("wgs84", WGS84), ("sphere", SPHERE)])
def test_displace_matches_the_geodesic(earth, geod):
    """A 300 m step (a few seconds of flight) at 12 headings: PROJ's geodesic from start
    to end has the step's length to 1e-7 and, at its midpoint, the step's heading to
    1e-4 degrees (the step moves along its midpoint heading, as the engine does)."""
    rng = np.random.default_rng(3)
    for lat0, lon0 in ((52.2, 0.1), (-33.9, 151.2), (0.0, 179.99), (78.0, 15.0)):
        az = np.linspace(0.0, 330.0, 12)
        dist = 300.0 + 50.0 * rng.random(12)
        east, north = dist * np.sin(np.radians(az)), dist * np.cos(np.radians(az))
        lat_mid = lat0 + 0.5 * g.enu_to_dlatlon_deg(lat0, 0.0, east, north, earth)[0]
        lat, lon, alt = g.displace(
            lat0, lon0, 0.0, np.stack([east, north, np.zeros(12)]), lat_mid, earth
        )
        az12, az21, length = geod.inv(np.full(12, lon0), np.full(12, lat0), lon, lat)
        np.testing.assert_allclose(length, dist, rtol=1e-7)
        az_mid = np.degrees(np.angle(np.exp(1j * np.radians(az12)) - np.exp(1j * np.radians(az21))))
        np.testing.assert_allclose((az_mid - az + 180.0) % 360.0 - 180.0, 0.0, atol=1e-4)
        assert np.all((lon >= -180.0) & (lon < 180.0))
        np.testing.assert_array_equal(alt, 0.0)


def test_local_plane_and_distances_against_geodesic():
    """Below 100 km: the mean-latitude distance within 1e-4 of the geodesic, the tangent
    plane about the first point within its stated 0.5 (d / R) tan(lat) (0.2 %);
    haversine (mean radius) within 0.5 % at intercontinental range; to_latlon inverts
    to_local_m."""
    rng = np.random.default_rng(7)
    lat0, lon0 = 40.0, -105.0
    lat = lat0 + rng.uniform(-0.6, 0.6, 200)
    lon = lon0 + rng.uniform(-0.6, 0.6, 200)
    _, _, ref = WGS84.inv(np.full(200, lon0), np.full(200, lat0), lon, lat)
    d = g.local_distance_m(lat0, lon0, lat, lon)
    np.testing.assert_allclose(d, ref, rtol=1e-4)
    e, n = g.to_local_m(lat, lon, lat0, lon0)
    bound = 0.5 * ref / g.WGS84_A_M * np.tan(np.radians(lat0))
    assert np.all(np.abs(np.hypot(e, n) / ref - 1.0) < bound + 1e-5)
    lat2, lon2 = g.to_latlon(e, n, lat0, lon0)
    np.testing.assert_allclose(lat2, lat, atol=1e-12)
    np.testing.assert_allclose(lon2, lon, atol=1e-12)
    # Long lines: London - New York, Sydney - Santiago.
    for a, b in (((51.5, -0.13), (40.7, -74.0)), ((-33.9, 151.2), (-33.4, -70.7))):
        _, _, ref = WGS84.inv(a[1], a[0], b[1], b[0])
        assert g.great_circle_m(a[0], a[1], b[0], b[1]) == pytest.approx(ref, rel=5e-3)
        _, _, ref_s = SPHERE.inv(a[1], a[0], b[1], b[0])
        assert g.great_circle_m(a[0], a[1], b[0], b[1]) == pytest.approx(ref_s, rel=1e-10)


def test_antimeridian_and_pole():
    """Wrapping to [-180, 180), the short way across the antimeridian, and the pole fold."""
    np.testing.assert_allclose(
        g.wrap_lon(np.array([180.0, -180.0, 540.5, -190.0])), [-180.0, -180.0, -179.5, 170.0]
    )
    e, _ = g.to_local_m(np.array([0.0]), np.array([-179.9]), 0.0, 179.9)
    assert e[0] == pytest.approx(np.radians(0.2) * g.WGS84_A_M, rel=1e-12)
    lat, lon, folded = g.fold_pole(np.array([91.0, -92.0, 10.0]), np.array([10.0, 0.0, 5.0]))
    np.testing.assert_allclose(lat, [89.0, -88.0, 10.0])
    np.testing.assert_allclose(lon, [190.0, 180.0, 5.0])
    np.testing.assert_array_equal(folded, [True, True, False])
    # Over the pole by displacement: 2 km north from 89.99 N.
    lat, lon, _ = g.displace(89.99, 20.0, 0.0, np.array([0.0, 2000.0, 0.0]))
    assert lat < 90.0 and lon == pytest.approx(-160.0)


def test_jax_and_numpy_paths_agree_and_trace():
    """The same function under jit on JAX float64 arrays and on NumPy: equal to 1e-12."""
    lat = np.linspace(-89.0, 89.0, 31)
    enu = np.stack([np.full(31, 250.0), np.full(31, -120.0), np.full(31, 5.0)])

    @jax.jit
    def f(lat, enu):
        return g.displace(lat, jnp.zeros_like(lat), jnp.full_like(lat, 1000.0), enu)

    out_j = f(jnp.asarray(lat), jnp.asarray(enu))
    out_n = g.displace(lat, np.zeros(31), np.full(31, 1000.0), enu)
    assert all(isinstance(o, jax.Array) for o in out_j)
    assert all(isinstance(o, np.ndarray) for o in out_n)
    for a, b in zip(out_j, out_n, strict=True):
        np.testing.assert_allclose(np.asarray(a), b, rtol=1e-12, atol=1e-12)


def test_unknown_earth_is_refused():
    with pytest.raises(ValueError, match="earth must be one of"):
        g.radii_m(0.0, earth="flat")


def test_box_around_spans_the_radius_on_the_sphere() -> None:
    lat_min, lat_max, west, east = g.box_around(52.0, 0.1, 111.19)  # 1 deg of latitude
    assert (lat_min, lat_max) == pytest.approx((51.0, 53.0), abs=1e-3)
    # the box's corners are at least the radius from the centre (east-west at its poleward edge)
    assert g.great_circle_m(53.0, 0.1, 53.0, east, 6371e3) == pytest.approx(111.19e3, rel=2e-3)
    assert east - 0.1 == pytest.approx(0.1 - west)
    w, e = g.box_around(10.0, 179.5, 200.0)[2:]  # across the antimeridian: east passes 180
    assert -180.0 <= w < 180.0 and e > 180.0
    assert g.box_around(89.0, 0.0, 500.0)[2:] == (-180.0, 180.0)  # near a pole: every longitude
    with pytest.raises(ValueError, match="latitude"):
        g.box_around(95.0, 0.0, 10.0)


def test_bbox_around_holds_the_circle():
    # Every point radius_km from the centre (great circle on the same sphere) is inside
    # the box, and the box's edges are touched (it is no larger than needed).
    for lat, lon, r in ((38.0, -77.0, 300.0), (64.0, 179.5, 500.0), (-45.0, -179.0, 800.0)):
        s, w, n, e = g.bbox_around(lat, lon, r)
        assert -180.0 <= w < 180.0 and e > w
        brg = np.radians(np.arange(0.0, 360.0, 0.5))
        d = r * 1000.0 / g.SPHERE_RADIUS_M
        p1, l1 = np.radians(lat), np.radians(lon)
        p2 = np.arcsin(np.sin(p1) * np.cos(d) + np.cos(p1) * np.sin(d) * np.cos(brg))
        l2 = l1 + np.arctan2(
            np.sin(brg) * np.sin(d) * np.cos(p1), np.cos(d) - np.sin(p1) * np.sin(p2)
        )
        plat, plon = np.degrees(p2), w + (np.degrees(l2) - w) % 360.0
        assert np.allclose(g.great_circle_m(lat, lon, plat, plon), r * 1000.0)
        assert plat.min() >= s - 1e-9 and plat.max() <= n + 1e-9
        assert plon.min() >= w - 1e-9 and plon.max() <= e + 1e-9
        assert plat.min() == pytest.approx(s, abs=0.01) and plat.max() == pytest.approx(n, abs=0.01)
    assert g.bbox_around(89.0, 0.0, 300.0)[1:4:2] == (-180.0, 180.0)  # reaches the pole
    for bad in ((91.0, 0.0, 10.0), (0.0, 400.0, 10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 3e4)):
        with pytest.raises(ValueError, match="latitude|longitude|radius"):
            g.bbox_around(*bad)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_mod_360_is_bitwise_jnp_mod_where_the_engine_uses_it(dtype) -> None:
    """The floor form (no scalar fmod call on XLA:CPU) equals ``jnp.mod(x, 360)`` for
    |x| < 720 (the sign of a zero aside), except where ``jnp.mod`` rounds a tiny negative
    x up to 360 itself (then it is 0), and stays in [0, 360) for any finite x."""
    rng = np.random.default_rng(0)
    edges = np.array([0.0, -0.0, 360.0, -360.0, 719.9, -719.9, 1e-7, -1e-7, -1e-14, 359.99997])
    x = np.concatenate([rng.uniform(-720.0, 720.0, 200_000), edges]).astype(dtype)
    x = jnp.asarray(x)
    fast = np.asarray(jax.jit(g.mod_360)(x))
    ref = np.asarray(jax.jit(lambda v: jnp.mod(v, 360.0))(x))
    assert fast.dtype == ref.dtype
    at_360 = ref == 360.0
    assert np.any(at_360) and np.all(fast[at_360] == 0.0)
    assert np.array_equal(fast[~at_360], ref[~at_360])  # equal values (a zero's sign aside)
    wrapped = np.asarray(jax.jit(g.wrap_lon)(x))
    ref_w = np.asarray(jnp.mod(x + 180.0, 360.0) - 180.0)
    same = ref_w < 180.0
    assert np.array_equal(wrapped[same], ref_w[same]) and np.all(wrapped[~same] == -180.0)
    big = jnp.asarray(rng.uniform(-1e7, 1e7, 100_000).astype(dtype))
    out = np.asarray(jax.jit(g.mod_360)(big))
    assert np.all((out >= 0.0) & (out < 360.0))
    ref_big = np.mod(np.asarray(big, np.float64), 360.0)
    diff = np.abs(out - ref_big)
    assert np.all(np.minimum(diff, 360.0 - diff) < 1e-9 * 1e7 * 10)
