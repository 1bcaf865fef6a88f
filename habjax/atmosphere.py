"""US Standard Atmosphere 1976 and air properties, as pure JAX functions.

Source: U.S. Standard Atmosphere, 1976 (NOAA-S/T 76-1562), section 1.2: seven
geopotential layers from 0 to 84.852 km' (86 km geometric). Viscosity by Sutherland's law
with the seed's constants (seed "Viscosity Models"; physics note 8).

Behaviour outside 0-86 km geometric altitude (never NaN):

* below 0 m the first layer's formula is continued (the ICAO table does the same down
  to -5 km); altitudes below -5 km are clamped to -5 km;
* above 86 km the atmosphere is continued isothermally at the 86 km temperature
  (186.946 K) with hydrostatic pressure; altitudes above 120 km are clamped to 120 km, so
  density stays positive and representable in float32.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

__all__ = [
    "G0_M_S2",
    "R_AIR_J_KG_K",
    "GAMMA_AIR",
    "EARTH_RADIUS_US76_M",
    "Atmosphere",
    "standard_atmosphere",
    "air_properties",
    "sutherland_viscosity",
    "speed_of_sound",
    "geopotential_height",
    "geometric_height",
    "gravity",
    "MIN_ALTITUDE_M",
    "MAX_ALTITUDE_M",
]

G0_M_S2 = 9.80665  # standard gravity [m/s^2]
R_AIR_J_KG_K = 287.05287  # specific gas constant of dry air, R*/M0 of US76 [J/(kg K)]
GAMMA_AIR = 1.4  # ratio of specific heats [-]
EARTH_RADIUS_US76_M = 6356766.0  # US76 effective Earth radius for geopotential [m]

SUTHERLAND_MU0_PA_S = 1.716e-5  # seed: viscosity at T0 [Pa s]
SUTHERLAND_T0_K = 273.15  # seed: reference temperature [K]
SUTHERLAND_S_K = 110.4  # seed: Sutherland constant for air [K]

MIN_ALTITUDE_M = -5000.0
MAX_ALTITUDE_M = 120000.0

# Geopotential layer bases [m'], lapse rates [K/m'], the last row is the 84.852 km' top
# where the isothermal continuation starts.
_H_BASE = np.array([0.0, 11000.0, 20000.0, 32000.0, 47000.0, 51000.0, 71000.0, 84852.0])
_LAPSE = np.array([-0.0065, 0.0, 0.0010, 0.0028, 0.0, -0.0028, -0.0020, 0.0])


def _layer_bases() -> tuple[np.ndarray, np.ndarray]:
    """Base temperature and pressure of each layer, integrated from sea level."""
    t_base = np.empty_like(_H_BASE)
    p_base = np.empty_like(_H_BASE)
    t_base[0], p_base[0] = 288.15, 101325.0
    for i in range(1, _H_BASE.size):
        dh = _H_BASE[i] - _H_BASE[i - 1]
        lapse, tb, pb = _LAPSE[i - 1], t_base[i - 1], p_base[i - 1]
        t_base[i] = tb + lapse * dh
        if lapse == 0.0:
            p_base[i] = pb * np.exp(-G0_M_S2 * dh / (R_AIR_J_KG_K * tb))
        else:
            p_base[i] = pb * (tb / t_base[i]) ** (G0_M_S2 / (R_AIR_J_KG_K * lapse))
    return t_base, p_base


_T_BASE, _P_BASE = _layer_bases()


class Atmosphere(NamedTuple):
    """Air state at a point (SI units). A PyTree, so it passes through jit/vmap."""

    temperature: Array  # [K]
    pressure: Array  # [Pa]
    density: Array  # [kg/m^3]
    speed_of_sound: Array  # [m/s]
    viscosity: Array  # dynamic viscosity [Pa s]

    @property
    def kinematic_viscosity(self) -> Array:
        """Kinematic viscosity ``mu / rho`` [m^2/s]."""
        return self.viscosity / self.density


def geopotential_height(altitude_m: ArrayLike) -> Array:
    """Geopotential height [m'] of a geometric altitude [m] (US76 eq. 18)."""
    z = jnp.asarray(altitude_m)
    return EARTH_RADIUS_US76_M * z / (EARTH_RADIUS_US76_M + z)


def geometric_height(geopotential_m: ArrayLike) -> Array:
    """Geometric altitude [m] of a geopotential height [m'] (inverse of US76 eq. 18)."""
    h = jnp.asarray(geopotential_m)
    return EARTH_RADIUS_US76_M * h / (EARTH_RADIUS_US76_M - h)


def gravity(altitude_m: ArrayLike) -> Array:
    """Gravitational acceleration [m/s^2] at geometric altitude, inverse square (US76)."""
    z = jnp.asarray(altitude_m)
    return G0_M_S2 * (EARTH_RADIUS_US76_M / (EARTH_RADIUS_US76_M + z)) ** 2


def sutherland_viscosity(temperature_k: ArrayLike) -> Array:
    """Dynamic viscosity of air [Pa s], Sutherland's law with the seed's constants.

    ``(T / T0)^1.5`` as ``r sqrt(r)``: a ``pow`` is a scalar libm call on XLA:CPU, a
    square root is vectorised (benchmarks/PROFILE.md); equal to float rounding."""
    t = jnp.maximum(jnp.asarray(temperature_k), 1.0)
    r = t / SUTHERLAND_T0_K
    return (
        SUTHERLAND_MU0_PA_S
        * (r * jnp.sqrt(r))
        * (SUTHERLAND_T0_K + SUTHERLAND_S_K)
        / (t + SUTHERLAND_S_K)
    )


def speed_of_sound(temperature_k: ArrayLike) -> Array:
    """Speed of sound [m/s] of an ideal gas with gamma 1.4, R 287.05 (physics note 8)."""
    t = jnp.maximum(jnp.asarray(temperature_k), 1.0)
    return jnp.sqrt(GAMMA_AIR * R_AIR_J_KG_K * t)


def air_properties(temperature_k: ArrayLike, pressure_pa: ArrayLike) -> Atmosphere:
    """Full :class:`Atmosphere` from temperature and pressure (e.g. from a wind source).

    Density from the ideal-gas law; speed of sound and viscosity from temperature.
    """
    t = jnp.maximum(jnp.asarray(temperature_k), 1.0)
    p = jnp.maximum(jnp.asarray(pressure_pa), 1e-6)
    t, p = jnp.broadcast_arrays(t, p)
    return Atmosphere(
        temperature=t,
        pressure=p,
        density=p / (R_AIR_J_KG_K * t),
        speed_of_sound=speed_of_sound(t),
        viscosity=sutherland_viscosity(t),
    )


def standard_atmosphere(altitude_m: ArrayLike) -> Atmosphere:
    """US Standard Atmosphere 1976 at geometric altitude ``altitude_m`` [m] (any shape).

    Returns an :class:`Atmosphere` with fields ``temperature`` [K], ``pressure`` [Pa],
    ``density`` [kg/m^3], ``speed_of_sound`` [m/s] and ``viscosity`` [Pa s] (Sutherland).
    See the module docstring for the behaviour outside 0-86 km.
    """
    z = jnp.clip(jnp.asarray(altitude_m), MIN_ALTITUDE_M, MAX_ALTITUDE_M)
    if not jnp.issubdtype(z.dtype, jnp.floating):
        z = z.astype(jnp.result_type(float))
    h = geopotential_height(z)
    # Layer index 0..7 (7 = isothermal continuation above 84.852 km').
    # Layer constants by a chain of selects over the 7 layer edges: under vmap on CPU
    # this is ~10x faster than a gather from the tables (or a one-hot product).
    hb = jnp.full_like(h, float(_H_BASE[0]))
    lapse = jnp.full_like(h, float(_LAPSE[0]))
    tb = jnp.full_like(h, float(_T_BASE[0]))
    pb = jnp.full_like(h, float(_P_BASE[0]))
    for i in range(1, _H_BASE.size):
        above = h >= float(_H_BASE[i])
        hb = jnp.where(above, float(_H_BASE[i]), hb)
        lapse = jnp.where(above, float(_LAPSE[i]), lapse)
        tb = jnp.where(above, float(_T_BASE[i]), tb)
        pb = jnp.where(above, float(_P_BASE[i]), pb)
    dh = h - hb
    t = tb + lapse * dh
    isothermal = lapse == 0.0
    lapse_safe = jnp.where(isothermal, 1.0, lapse)
    # (tb / t)^k as exp(k ln(tb / t)): a ``pow`` is a scalar libm call on XLA:CPU, exp
    # and log are vectorised (benchmarks/PROFILE.md); equal to float rounding.
    p_grad = pb * jnp.exp(G0_M_S2 / (R_AIR_J_KG_K * lapse_safe) * jnp.log(tb / t))
    p_iso = pb * jnp.exp(-G0_M_S2 * dh / (R_AIR_J_KG_K * tb))
    p = jnp.where(isothermal, p_iso, p_grad)
    return air_properties(t, p)


def nasa_glenn_density(altitude_m: ArrayLike) -> Array:
    """Air density [kg/m^3] of NASA Glenn's three-layer "Earth Atmosphere Model".

    The fit (NASA Glenn Research Center, Beginner's Guide to Aeronautics) that CUSF
    Tawhiri uses for its descent rate: troposphere below 11 km, lower stratosphere to
    25 km, upper stratosphere above; temperature in degC, pressure in kPa. Kept only
    for like-for-like comparisons with Tawhiri (``Config.density_model="tawhiri"``);
    it is 1.6 % discontinuous in pressure at 25 km, so habjax defaults to US76.
    """
    alt = jnp.asarray(altitude_m)
    if not jnp.issubdtype(alt.dtype, jnp.floating):
        alt = alt.astype(jnp.result_type(float))
    t_hi = -131.21 + 0.00299 * alt
    t_lo = 15.04 - 0.00649 * alt
    upper = alt > 25000.0
    middle = (alt > 11000.0) & ~upper
    t_c = jnp.where(upper, t_hi, jnp.where(middle, -56.46, t_lo))
    t_k = jnp.maximum(t_c + 273.1, 150.0)
    p_hi = 2.488 * (jnp.where(upper, t_k, 216.6) / 216.6) ** -11.388
    p_mid = 22.65 * jnp.exp(1.73 - 0.000157 * alt)
    p_lo = 101.29 * (jnp.where(upper | middle, 288.08, t_k) / 288.08) ** 5.256
    p_kpa = jnp.where(upper, p_hi, jnp.where(middle, p_mid, p_lo))
    return p_kpa / (0.2869 * t_k)
