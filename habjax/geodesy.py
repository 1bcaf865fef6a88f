"""Earth geometry: radii of curvature, displacements, local planes and distances.

The one home of habjax's geodesy. The engine (:mod:`habjax.integrate`), the landing
dispersion (:mod:`habjax.dispersion`) and the telemetry derivatives
(:mod:`habjax.io.telemetry`) all use these functions, so a flight, its statistics and the
ground truth it is compared with are measured on the same Earth.

Every function works on NumPy values and on JAX arrays (inside ``jit``/``vmap`` too): it
computes with ``jax.numpy`` when any argument is a JAX array and with NumPy (float64)
otherwise, so host-side statistics never lose precision to JAX's float32 default.

Earths (``earth=``):

* ``"wgs84"`` (default): the WGS84 ellipsoid, ``a = 6378137 m``, ``f = 1/298.257223563``
  (NIMA TR8350.2). Meridional and prime-vertical radii of curvature
  ``M = a (1 - e^2) / (1 - e^2 sin^2 phi)^1.5``, ``N = a / sqrt(1 - e^2 sin^2 phi)``
  (Torge & Mueller, *Geodesy*, 4th ed., eq. 6.23-6.24).
* ``"sphere"``: the sphere of radius 6371009 m (the IUGG mean radius) on which CUSF
  Tawhiri moves its balloons; used for like-for-like comparisons with Tawhiri.

A displacement ``(east, north)`` [m] at height ``h`` [m] above the surface changes
latitude by ``north / (M + h)`` and longitude by ``east / ((N + h) cos phi)`` (radians).
This local, first-order mapping is what a time step of a few seconds (a few hundred
metres) needs; its error is below 1e-7 of the step. Longitudes are wrapped to
[-180, 180); a point pushed past a pole is reflected (latitude folds back, longitude
turns by 180 degrees), never NaN.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np

__all__ = [
    "WGS84_A_M",
    "WGS84_F",
    "WGS84_E2",
    "SPHERE_RADIUS_M",
    "EARTHS",
    "radii_m",
    "wrap_lon",
    "mod_360",
    "enu_to_dlatlon_deg",
    "dlatlon_to_enu_m",
    "fold_pole",
    "displace",
    "to_local_m",
    "to_latlon",
    "great_circle_m",
    "local_distance_m",
    "box_around",
    "bbox_around",
    "MAX_BOX_RADIUS_KM",
]

WGS84_A_M = 6378137.0  # semi-major axis [m]
WGS84_F = 1.0 / 298.257223563  # flattening [-]
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared [-]
SPHERE_RADIUS_M = 6371009.0  # IUGG mean Earth radius, Tawhiri's sphere [m]
EARTHS = ("wgs84", "sphere")
_MIN_COS_LAT = 1e-9  # keeps east/(N cos phi) finite at a pole
MAX_BOX_RADIUS_KM = 20_000.0  # half the Earth's circumference: any larger is the globe


def _xp(*xs: Any) -> Any:
    """``jax.numpy`` if any argument is a JAX array (tracers included), else NumPy."""
    jax = sys.modules.get("jax")  # a JAX array exists only once jax is imported
    if jax is not None and any(isinstance(x, jax.Array) for x in xs):
        return jax.numpy
    return np


def _check_earth(earth: str) -> None:
    if earth not in EARTHS:
        raise ValueError(f"earth must be one of {EARTHS}, got {earth!r}")


def radii_m(lat_deg: Any, earth: str = "wgs84") -> tuple[Any, Any]:
    """Meridional ``M`` and prime-vertical ``N`` radii of curvature [m] at ``lat_deg``.

    On ``earth="sphere"`` both are :data:`SPHERE_RADIUS_M` (broadcast to ``lat_deg``).
    """
    _check_earth(earth)
    xp = _xp(lat_deg)
    lat = xp.asarray(lat_deg, dtype=float) if xp is np else xp.asarray(lat_deg)
    if earth == "sphere":
        r = xp.full_like(lat, SPHERE_RADIUS_M, dtype=lat.dtype)
        return r, r
    s = xp.sin(xp.deg2rad(lat))
    w = 1.0 - WGS84_E2 * s * s
    n = WGS84_A_M / xp.sqrt(w)
    m = WGS84_A_M * (1.0 - WGS84_E2) / (w * xp.sqrt(w))
    return m, n


def mod_360(x_deg: Any) -> Any:
    """``x_deg mod 360`` in [0, 360) [deg].

    On JAX arrays without a floating-point remainder: XLA:CPU lowers ``jnp.mod`` to one
    scalar ``fmod`` call per element (about 13 ns on these cores, against about 1 ns for
    ``x - 360 floor(x / 360)``), and a flight step wraps longitudes several times. The
    floor form is bitwise equal to ``jnp.mod(x, 360)`` for ``|x| < 720`` (the only
    multiples of 360 it subtracts are exact there; tested), and in [0, 360) for any
    finite ``x``. NumPy values use ``np.mod``.
    """
    xp = _xp(x_deg)
    if xp is np:
        return np.mod(x_deg, 360.0)
    r = x_deg - 360.0 * xp.floor(x_deg / 360.0)
    return xp.where(r >= 360.0, r - 360.0, xp.where(r < 0.0, r + 360.0, r))


def wrap_lon(lon_deg: Any) -> Any:
    """Longitude [deg] wrapped to [-180, 180)."""
    return mod_360(lon_deg + 180.0) - 180.0


def enu_to_dlatlon_deg(
    lat_deg: Any, alt_m: Any, east_m: Any, north_m: Any, earth: str = "wgs84"
) -> tuple[Any, Any]:
    """Latitude and (unwrapped) longitude increments [deg] of a local ENU displacement.

    ``dlat = north / (M + h)``, ``dlon = east / ((N + h) cos phi)`` with the radii at
    ``lat_deg`` and the height ``alt_m`` [m].
    """
    xp = _xp(lat_deg, alt_m, east_m, north_m)
    m, n = radii_m(lat_deg, earth)
    coslat = xp.maximum(xp.cos(xp.deg2rad(lat_deg)), _MIN_COS_LAT)
    dlat = xp.rad2deg(north_m / (m + alt_m))
    dlon = xp.rad2deg(east_m / ((n + alt_m) * coslat))
    return dlat, dlon


def dlatlon_to_enu_m(
    lat_deg: Any, alt_m: Any, dlat_deg: Any, dlon_deg: Any, earth: str = "wgs84"
) -> tuple[Any, Any]:
    """East and north lengths [m] of small increments ``dlat_deg``, ``dlon_deg`` [deg].

    The inverse of :func:`enu_to_dlatlon_deg` (radii at ``lat_deg``, height ``alt_m``);
    applied to rates [deg/s] it gives velocities [m/s].
    """
    xp = _xp(lat_deg, alt_m, dlat_deg, dlon_deg)
    m, n = radii_m(lat_deg, earth)
    north = xp.deg2rad(dlat_deg) * (m + alt_m)
    east = xp.deg2rad(dlon_deg) * (n + alt_m) * xp.cos(xp.deg2rad(lat_deg))
    return east, north


def fold_pole(lat_deg: Any, lon_deg: Any) -> tuple[Any, Any, Any]:
    """Reflect latitudes [deg] beyond a pole: ``(lat, lon, folded)``.

    A latitude of ``90 + x`` becomes ``90 - x`` and its longitude turns by 180 degrees
    (not wrapped: the caller wraps); ``folded`` says where that happened.
    """
    xp = _xp(lat_deg, lon_deg)
    over = lat_deg > 90.0
    under = lat_deg < -90.0
    lat = xp.where(over, 180.0 - lat_deg, xp.where(under, -180.0 - lat_deg, lat_deg))
    folded = over | under
    return lat, xp.where(folded, lon_deg + 180.0, lon_deg), folded


def displace(
    lat_deg: Any,
    lon_deg: Any,
    alt_m: Any,
    enu_m: Any,
    lat_mid_deg: Any = None,
    earth: str = "wgs84",
) -> tuple[Any, Any, Any]:
    """Move a point by an ENU displacement ``enu_m`` = (east, north, up) [m].

    The radii are taken at ``lat_mid_deg`` (default ``lat_deg``; a step's midpoint makes
    the move second order) and at the mean height of the move. Returns ``(lat, lon,
    alt)`` with the longitude wrapped and a pole crossing folded.
    """
    lat_mid = lat_deg if lat_mid_deg is None else lat_mid_deg
    dlat, dlon = enu_to_dlatlon_deg(lat_mid, alt_m + 0.5 * enu_m[2], enu_m[0], enu_m[1], earth)
    lat, lon, _ = fold_pole(lat_deg + dlat, lon_deg + dlon)
    return lat, wrap_lon(lon), alt_m + enu_m[2]


def to_local_m(
    lat_deg: Any, lon_deg: Any, lat0_deg: float, lon0_deg: float, earth: str = "wgs84"
) -> tuple[Any, Any]:
    """East and north offsets [m] of points from ``(lat0, lon0)`` in its tangent plane.

    Radii at ``lat0``, on the surface; longitude differences are taken the short way
    round the antimeridian. Lengths from ``(lat0, lon0)`` agree with the geodesic to
    about ``0.5 (d / R) tan(lat0)`` relative: 0.2 % at 100 km and 40 degrees (a landing
    cloud).
    """
    xp = _xp(lat_deg, lon_deg)
    dlon = wrap_lon(xp.asarray(lon_deg) - lon0_deg)
    return dlatlon_to_enu_m(lat0_deg, 0.0, xp.asarray(lat_deg) - lat0_deg, dlon, earth)


def to_latlon(
    east_m: Any, north_m: Any, lat0_deg: float, lon0_deg: float, earth: str = "wgs84"
) -> tuple[Any, Any]:
    """Inverse of :func:`to_local_m`: ``(lat, lon)`` [deg], longitude wrapped."""
    dlat, dlon = enu_to_dlatlon_deg(lat0_deg, 0.0, east_m, north_m, earth)
    return lat0_deg + dlat, wrap_lon(lon0_deg + dlon)


def local_distance_m(
    lat1_deg: Any, lon1_deg: Any, lat2_deg: Any, lon2_deg: Any, earth: str = "wgs84"
) -> Any:
    """Distance [m] between nearby points, radii and ``cos(lat)`` at the mean latitude.

    For short distances (landing errors, a step): within 1e-4 of the ellipsoidal
    geodesic below 100 km. Use :func:`great_circle_m` for long ones.
    """
    xp = _xp(lat1_deg, lon1_deg, lat2_deg, lon2_deg)
    dlat = xp.asarray(lat2_deg) - lat1_deg
    dlon = wrap_lon(xp.asarray(lon2_deg) - lon1_deg)
    e, n = dlatlon_to_enu_m(lat1_deg + 0.5 * dlat, 0.0, dlat, dlon, earth)
    return xp.hypot(e, n)


def great_circle_m(
    lat1_deg: Any, lon1_deg: Any, lat2_deg: Any, lon2_deg: Any, radius_m: float = SPHERE_RADIUS_M
) -> Any:
    """Great-circle (haversine) distance [m] on a sphere of ``radius_m`` [m].

    The default radius is Tawhiri's sphere; on WGS84 it is within 0.5 % of the geodesic.
    """
    xp = _xp(lat1_deg, lon1_deg, lat2_deg, lon2_deg)
    p1, p2 = xp.deg2rad(lat1_deg), xp.deg2rad(lat2_deg)
    dp, dl = p2 - p1, xp.deg2rad(xp.asarray(lon2_deg) - lon1_deg)
    a = xp.sin(0.5 * dp) ** 2 + xp.cos(p1) * xp.cos(p2) * xp.sin(0.5 * dl) ** 2
    return 2.0 * radius_m * xp.arcsin(xp.minimum(1.0, xp.sqrt(a)))


def bbox_around(
    lat_deg: float, lon_deg: float, radius_km: float
) -> tuple[float, float, float, float]:
    """``(south, west, north, east)`` [deg] of the box reaching ``radius_km`` [km] from a
    point in every direction: the one home of "a region around a launch" (terrain
    boxes, forecast regions, tile fetches).

    On the sphere of :data:`SPHERE_RADIUS_M`: the latitude half-span is
    ``radius / R`` (radians), the longitude half-span ``radius / (R cos phi)`` at the
    box's most poleward latitude ``phi`` (so the box holds the whole circle), capped
    at the poles. ``west`` is wrapped into [-180, 180) and ``east = west + span`` may
    pass 180; a box that reaches a pole or spans 360 degrees is ``-180..180``.
    Raises ValueError naming the argument outside its range.
    """
    lat, lon, r = float(lat_deg), float(lon_deg), float(radius_km)
    if not -90.0 <= lat <= 90.0:
        raise ValueError(f"latitude: {lat} is outside the allowed range -90 to 90 degrees")
    if not -360.0 <= lon <= 360.0:
        raise ValueError(f"longitude: {lon} is outside the allowed range -360 to 360 degrees")
    if not 0.0 < r <= MAX_BOX_RADIUS_KM:
        raise ValueError(
            f"radius: {radius_km} km is outside the allowed range 0 to {MAX_BOX_RADIUS_KM:g} km"
        )
    r_km = SPHERE_RADIUS_M / 1000.0
    dlat = math.degrees(r / r_km)
    south, north = max(lat - dlat, -90.0), min(lat + dlat, 90.0)
    c = math.cos(math.radians(max(abs(south), abs(north))))
    dlon = 180.0 if c < 1e-3 else min(math.degrees(r / (r_km * c)), 180.0)
    if dlon >= 180.0:
        return (south, -180.0, north, 180.0)
    west = ((lon - dlon + 180.0) % 360.0) - 180.0
    return (south, west, north, west + 2.0 * dlon)


def box_around(lat_deg: float, lon_deg: float, radius_km: float) -> tuple[float, ...]:
    """``(lat_min, lat_max, lon_west, lon_east)`` [deg] within ``radius_km`` of a point:
    :func:`bbox_around` in the forecast loaders' order. Used for the wind region of a
    download (``habjax winds fetch --around``) and of a prediction (``--winds-radius-km``).
    """
    south, west, north, east = bbox_around(lat_deg, lon_deg, radius_km)
    return (south, north, west, east)
