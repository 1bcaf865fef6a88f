"""Analytic wind fields: the seed's altitude profile and a constant wind.

Source: seed "Wind Profile Integration" (``WindProfile.get_wind_vector``): a power law
``s (z / 10 m)^0.14`` below 1 km, ``s + 30 (z - 1 km) / 11 km`` [m/s] from 1 to 12 km
(towards the jet), and ``30 exp(-(z - 12 km) / 10 km)`` above 12 km, one direction at all
heights.

What habjax changes, and why:

* **C1 joins** (physics note 1). The seed's pieces jump at 1 km (``s 100^0.14 =
  1.905 s`` against ``s``) and at 12 km (``s + 30`` against 30). Each pair of
  neighbouring pieces is blended with a cubic smoothstep over 0.75-1.25 km and over
  11-13 km; outside those bands the speed is the seed's formula exactly.
* **At and below the ground.** ``z^0.14`` has an infinite slope at ``z = 0`` and no value
  below it. The power law is evaluated at a C1 soft floor of the height,
  ``z_eff = z`` for ``z >= 2 m``, ``z_eff = 1 m`` for ``z <= 0`` and the quadratic
  ``1 + z^2 / 4`` [m] in between, so the speed is finite with a finite slope everywhere
  (``0.724 s`` at and below the ground).
* **Direction.** habjax uses the meteorological convention: ``direction_from_deg`` is
  where the wind blows FROM, clockwise from north, so ``u = -s sin(d)`` (east) and
  ``v = -s cos(d)`` (north): a 270 deg (westerly) wind blows towards the east. The seed's
  code returns ``(s sin d, s cos d)``, the direction the wind blows towards; with the
  seed's numbers read as the customary "from" direction that points the other way.
"""

from __future__ import annotations

import abc
import math

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from habjax.atmosphere import standard_atmosphere
from habjax.smooth import blend, blend_weight
from habjax.startup import device_array
from habjax.winds.base import WindField, WindSample

__all__ = [
    "POWER_LAW_ALPHA",
    "POWER_LAW_Z_REF_M",
    "JET_SPEED_M_S",
    "seed_wind_speed",
    "seed_wind_profile",
    "SeedProfileWind",
    "ConstantWind",
]

POWER_LAW_ALPHA = 0.14  # seed: open-terrain boundary-layer exponent [-]
POWER_LAW_Z_REF_M = 10.0  # seed: reference (measurement) height of the surface wind [m]
JET_SPEED_M_S = 30.0  # seed: jet speed added over 1-12 km and decaying above 12 km [m/s]
BOUNDARY_LAYER_TOP_M = 1000.0  # seed edge between power law and linear piece [m]
JET_ALTITUDE_M = 12000.0  # seed edge between linear piece and decay [m]
DECAY_SCALE_M = 10000.0  # seed e-folding height above the jet [m]
BOUNDARY_LAYER_BAND_M = (750.0, 1250.0)  # blend band of the 1 km join [m]
JET_BAND_M = (11000.0, 13000.0)  # blend band of the 12 km join [m]
_Z_FLOOR_M = 1.0  # soft floor of the power-law height [m]
_Z_FLOOR_HALF_WIDTH_M = 1.0  # half width of the soft floor's quadratic join [m]


def _soft_floor(z: Array, floor: float, half_width: float) -> Array:
    """C1 ``max(z, floor)``: exact beyond ``floor +- half_width``, quadratic between."""
    lo, hi = floor - half_width, floor + half_width
    quad = floor + (z - lo) ** 2 / (4.0 * half_width)
    return jnp.where(z >= hi, z, jnp.where(z <= lo, floor, quad))


def seed_wind_speed(altitude_m: ArrayLike, surface_speed_m_s: ArrayLike = 5.0) -> Array:
    """Seed wind-speed profile [m/s] at altitude [m], made C1 (module docstring).

    ``surface_speed_m_s`` is the speed at the 10 m reference height. Broadcasts.
    """
    z = jnp.asarray(altitude_m, dtype=jnp.result_type(float))
    s = jnp.asarray(surface_speed_m_s, dtype=z.dtype)
    z_pl = _soft_floor(z, _Z_FLOOR_M, _Z_FLOOR_HALF_WIDTH_M)
    power = s * (z_pl / POWER_LAW_Z_REF_M) ** POWER_LAW_ALPHA
    linear = s + JET_SPEED_M_S * (z - BOUNDARY_LAYER_TOP_M) / (
        JET_ALTITUDE_M - BOUNDARY_LAYER_TOP_M
    )
    decay = JET_SPEED_M_S * jnp.exp(-(z - JET_ALTITUDE_M) / DECAY_SCALE_M)
    low = blend(blend_weight(z, *BOUNDARY_LAYER_BAND_M), power, linear)
    return blend(blend_weight(z, *JET_BAND_M), low, decay)


def seed_wind_profile(
    altitude_m: ArrayLike,
    surface_speed_m_s: ArrayLike = 5.0,
    direction_from_deg: ArrayLike = 270.0,
) -> tuple[Array, Array]:
    """``(u, v)`` [m/s] of the seed profile blowing FROM ``direction_from_deg``.

    Meteorological convention (module docstring): ``u = -s sin(d)``, ``v = -s cos(d)``.
    """
    s = seed_wind_speed(altitude_m, surface_speed_m_s)
    d = jnp.asarray(direction_from_deg, dtype=s.dtype) * (math.pi / 180.0)
    return -s * jnp.sin(d), -s * jnp.cos(d)


class _AltitudeProfileWind(WindField):
    """A wind that depends on altitude only, with US Standard Atmosphere 1976 air.

    Subclasses give :meth:`profile_uv`; the call broadcasts over all its arguments and is
    ``inside`` everywhere.
    """

    @abc.abstractmethod
    def profile_uv(self, alt_m: Array) -> tuple[Array, Array]:
        """``(u, v)`` [m/s] (towards east, towards north) at altitudes ``alt_m`` [m]."""

    def __call__(
        self,
        t_s: ArrayLike,
        lat_deg: ArrayLike,
        lon_deg: ArrayLike,
        alt_m: ArrayLike,
        member: ArrayLike = 0,
    ) -> WindSample:
        """Wind and air at the given point(s), broadcast over all arguments."""
        alt = jnp.asarray(alt_m, dtype=jnp.result_type(float))
        u, v = self.profile_uv(alt)
        atm = standard_atmosphere(alt)
        args = (u, v, alt, t_s, lat_deg, lon_deg, member)
        shape = jnp.broadcast_shapes(*(jnp.shape(x) for x in args))
        u, v, t, p = (jnp.broadcast_to(x, shape) for x in (u, v, atm.temperature, atm.pressure))
        return WindSample(u=u, v=v, temperature=t, pressure=p, inside=jnp.ones(shape, bool))


class SeedProfileWind(_AltitudeProfileWind):
    """The seed's altitude profile as a wind field (same everywhere and at all times).

    ``surface_speed_m_s`` [m/s] at 10 m and ``direction_from_deg`` (meteorological, where
    the wind comes from) are array leaves: new values do not recompile. Temperature and
    pressure are the US Standard Atmosphere 1976.
    """

    surface_speed_m_s: Array
    direction_from_deg: Array

    def __init__(self, surface_speed_m_s: ArrayLike = 5.0, direction_from_deg: ArrayLike = 270.0):
        # Host-built (habjax.startup.device_array): no conversion program at start-up.
        self.surface_speed_m_s = device_array(surface_speed_m_s, jnp.result_type(float))
        self.direction_from_deg = device_array(direction_from_deg, jnp.result_type(float))

    def profile_uv(self, alt_m: Array) -> tuple[Array, Array]:
        return seed_wind_profile(alt_m, self.surface_speed_m_s, self.direction_from_deg)

    def describe(self) -> str:
        return "seed analytic wind profile"


class ConstantWind(_AltitudeProfileWind):
    """A uniform, steady wind ``(u_m_s, v_m_s)`` [m/s] (east, north: the blowing-TO vector).

    Both are array leaves: new values do not recompile. Temperature and pressure are the
    US Standard Atmosphere 1976.
    """

    u_m_s: Array
    v_m_s: Array

    def __init__(self, u_m_s: ArrayLike = 0.0, v_m_s: ArrayLike = 0.0):
        self.u_m_s = jnp.asarray(u_m_s, dtype=jnp.result_type(float))
        self.v_m_s = jnp.asarray(v_m_s, dtype=jnp.result_type(float))

    def profile_uv(self, alt_m: Array) -> tuple[Array, Array]:
        return self.u_m_s, self.v_m_s

    def describe(self) -> str:
        return f"constant wind u={float(self.u_m_s):g} m/s, v={float(self.v_m_s):g} m/s"
