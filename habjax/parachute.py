"""Parachute types, deployment, terminal velocity, opening shock and pendulum frequency.

Source: seed "Parachute Aerodynamics" (type table, terminal velocity, opening dynamics,
stability) and its ``ParachuteAerodynamics`` class; physics note 7.

Choices where the seed is ambiguous or not smooth:

* Deployment. The seed grows a fraction ``f`` linearly from 0 to 1 over
  ``deployment_time`` (2 s) and scales area by ``f^2`` and Cd by ``f``, so CdA grows as
  ``f^3`` and its slope jumps at full inflation. habjax keeps the ``f^3`` law but makes
  ``f`` the cubic smoothstep of ``t / deployment_time`` (physics note 1), so CdA is
  C1 in time with zero slope at both ends of the inflation.
* Drag stays deterministic. The seed's random "stability oscillation" force (white noise
  scaled by ``1 - stability`` and by ``0.1 |F_drag|``, drawn afresh every step) is not
  implemented: drawn per step it makes the velocity variance depend on the step size
  (the flaw physics note 6 removes from the seed's turbulence), and the seed gives
  no correlation time for it. Stochastic air motion enters through
  :mod:`habjax.turbulence`. The stability values are kept in the table as data.
* The seed uses g = 9.81 m/s^2; habjax uses standard gravity ``G0_M_S2`` (9.80665) by
  default, passed explicitly where it matters.
"""

from __future__ import annotations

import math
import warnings
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from habjax.atmosphere import G0_M_S2
from habjax.catalogue import PARACHUTE_TYPES, ParachuteType
from habjax.drag import FitBound, fitted_vehicle
from habjax.inputs import InputError
from habjax.smooth import safe_divide, smoothstep
from habjax.startup import device_array

__all__ = [
    "Parachute",
    "CDA_ALTITUDE_SCALE_M",
    "PARACHUTE_CDA_SLOPE_FITTED",
    "cda_at_altitude",
    "ParachuteType",
    "PARACHUTE_TYPES",
    "SEA_LEVEL_DENSITY_KG_M3",
    "OPENING_SHOCK_LIMIT",
    "DEFAULT_DEPLOYMENT_TIME_S",
    "OpeningShock",
    "parachute_properties",
    "parachute_cda",
    "deployment_fraction",
    "deployed_cda",
    "terminal_velocity",
    "descent_rate_to_cda",
    "cda_to_descent_rate",
    "opening_shock",
    "check_opening_shock",
    "pendulum_frequency",
]

SEA_LEVEL_DENSITY_KG_M3 = 1.225  # US76 sea-level density [kg/m^3]
OPENING_SHOCK_LIMIT = 10.0  # seed: keep the opening shock factor n below 10 [-]
DEFAULT_DEPLOYMENT_TIME_S = 2.0  # seed ParachuteAerodynamics.deployment_time [s]


def parachute_properties(kind: str) -> ParachuteType:
    """Drag coefficient and stability of a parachute type (seed table).

    Raises ValueError naming ``parachute type`` and the allowed names for an unknown kind.
    """
    try:
        return PARACHUTE_TYPES[kind]
    except (KeyError, TypeError):
        allowed = ", ".join(sorted(PARACHUTE_TYPES))
        raise InputError(
            "parachute",
            kind,
            allowed,
            f"unknown parachute type {kind!r}; allowed values: {allowed}",
            label="parachute type",
        ) from None


def _check_positive(name: str, value: ArrayLike) -> None:
    """Raise ValueError if a concrete ``value`` is not > 0 everywhere (tracers pass)."""
    if isinstance(value, jax.core.Tracer):
        return
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")


def parachute_cda(kind: str, diameter_m: ArrayLike) -> Array:
    """Full drag area ``CdA = Cd * pi D^2 / 4`` [m^2] of a canopy of nominal diameter [m].

    The seed's reference area is the disc of the nominal diameter. Raises ValueError for
    an unknown type or a diameter <= 0.
    """
    props = parachute_properties(kind)
    _check_positive("diameter_m", diameter_m)
    if isinstance(diameter_m, (int, float, np.ndarray, np.generic)):
        # on the host (the same correctly rounded products): no program at start-up
        dh = np.asarray(diameter_m, dtype=jnp.result_type(float))
        return device_array(props.cd * (math.pi / 4.0) * dh * dh, dh.dtype)
    d = jnp.asarray(diameter_m, dtype=jnp.result_type(float))
    return props.cd * (math.pi / 4.0) * d * d


def deployment_fraction(
    time_since_deploy_s: ArrayLike, deployment_time_s: ArrayLike = DEFAULT_DEPLOYMENT_TIME_S
) -> Array:
    """Inflation fraction ``f = S(t / T)`` [-], 0 before deployment, 1 after ``T`` seconds.

    ``S`` is the cubic smoothstep (C1, zero slope at both ends; physics note 1).
    ``T <= 0`` means instantaneous inflation (``f = 1`` for any ``t > 0``).
    """
    t = jnp.asarray(time_since_deploy_s, dtype=jnp.result_type(float))
    return smoothstep(safe_divide(t, jnp.maximum(jnp.asarray(deployment_time_s), 0.0)))


def deployed_cda(
    cda_full_m2: ArrayLike,
    time_since_deploy_s: ArrayLike,
    deployment_time_s: ArrayLike = DEFAULT_DEPLOYMENT_TIME_S,
) -> Array:
    """Drag area [m^2] during inflation: ``CdA_full * f^3``, f from deployment_fraction.

    Seed ``calculate_drag_force``: area grows as ``f^2`` and Cd as ``f``; with the smooth
    ``f`` the product is C1 in time and monotone from 0 to ``CdA_full``.
    """
    f = deployment_fraction(time_since_deploy_s, deployment_time_s)
    return jnp.asarray(cda_full_m2) * f * f * f


def terminal_velocity(
    mass_kg: ArrayLike, density_kg_m3: ArrayLike, cda_m2: ArrayLike, g: ArrayLike = G0_M_S2
) -> Array:
    """Terminal descent speed ``sqrt(2 m g / (rho CdA))`` [m/s] (seed "Terminal Velocity").

    Infinite where ``rho * CdA`` is 0 (no drag: no terminal velocity).
    """
    m = jnp.asarray(mass_kg, dtype=jnp.result_type(float))
    return jnp.sqrt(2.0 * m * g / (jnp.asarray(density_kg_m3) * jnp.asarray(cda_m2)))


def descent_rate_to_cda(descent_rate_sl_m_s: ArrayLike, mass_kg: ArrayLike) -> Array:
    """Drag area [m^2] that gives a sea-level descent rate [m/s] for a mass [kg].

    Inverse of :func:`terminal_velocity` at 1.225 kg/m^3 and standard gravity:
    ``CdA = 2 m g0 / (rho0 v^2)``.
    """
    v = jnp.asarray(descent_rate_sl_m_s, dtype=jnp.result_type(float))
    return 2.0 * jnp.asarray(mass_kg) * G0_M_S2 / (SEA_LEVEL_DENSITY_KG_M3 * v * v)


def cda_to_descent_rate(cda_m2: ArrayLike, mass_kg: ArrayLike) -> Array:
    """Sea-level (1.225 kg/m^3, standard gravity) descent rate [m/s] of a drag area."""
    return terminal_velocity(mass_kg, SEA_LEVEL_DENSITY_KG_M3, cda_m2)


class OpeningShock(NamedTuple):
    """Seed "Opening Dynamics" result."""

    shock_factor: Array  # n = F_opening / (m g) [-]
    force_n: Array  # peak opening force F_opening [N]
    safe: Array  # bool: n < 10 (seed design limit)


def opening_shock(
    deploy_speed_m_s: ArrayLike,
    density_kg_m3: ArrayLike,
    cda_m2: ArrayLike,
    mass_kg: ArrayLike,
    g: ArrayLike = G0_M_S2,
) -> OpeningShock:
    """Opening force ``F = 0.5 rho v^2 CdA`` [N] and shock factor ``n = F / (m g)``.

    Seed "Opening Dynamics" (full inflated drag area at the deployment speed, no reefing
    or inflation-time reduction). ``deploy_speed_m_s`` is the relative airspeed [m/s].
    """
    v = jnp.asarray(deploy_speed_m_s, dtype=jnp.result_type(float))
    force = 0.5 * jnp.asarray(density_kg_m3) * v * v * jnp.asarray(cda_m2)
    n = force / (jnp.asarray(mass_kg) * g)
    return OpeningShock(shock_factor=n, force_n=force, safe=n < OPENING_SHOCK_LIMIT)


def check_opening_shock(
    deploy_speed_m_s: ArrayLike,
    density_kg_m3: ArrayLike,
    cda_m2: ArrayLike,
    mass_kg: ArrayLike,
    g: ArrayLike = G0_M_S2,
) -> OpeningShock:
    """Host-side :func:`opening_shock` that warns (UserWarning) where ``n >= 10``.

    physics note 7. Call it outside jit, e.g. when a flight is set up or on the
    results of an ensemble.
    """
    res = opening_shock(deploy_speed_m_s, density_kg_m3, cda_m2, mass_kg, g)
    n = np.asarray(res.shock_factor)
    if np.any(n >= OPENING_SHOCK_LIMIT):
        warnings.warn(
            f"parachute opening shock factor n = {float(np.max(n)):.3g} >= "
            f"{OPENING_SHOCK_LIMIT:g} (peak force {float(np.max(np.asarray(res.force_n))):.4g}"
            " N): risk of structural damage; deploy slower or use reefing",
            UserWarning,
            stacklevel=2,
        )
    return res


def pendulum_frequency(length_m: ArrayLike, g: ArrayLike = G0_M_S2) -> Array:
    """Pendulum oscillation frequency ``f = sqrt(g / L) / (2 pi)`` [Hz] (seed "Stability").

    ``length_m`` is the effective pendulum length from canopy to payload [m].
    """
    length = jnp.asarray(length_m, dtype=jnp.result_type(float))
    return jnp.sqrt(g / length) / (2.0 * math.pi)


CDA_ALTITUDE_SCALE_M = 10_000.0  # CdA(z) = CdA_0 exp(k z / 10 km)
# Joint fit to the six EOSS descents (benchmarks/fit_flights.py, package data file
# habjax/data/fitted_vehicle.json): the effective drag area falls with altitude,
# k = -0.179 +- 0.009 per 10 km (a constant CdA fits the descent rates worse: RMS 0.82
# vs 0.65 m/s). The engine's default for physics mode.
PARACHUTE_CDA_SLOPE_FITTED = float(fitted_vehicle()["parachute"]["cda_slope"])


def cda_at_altitude(cda0_m2: ArrayLike, alt_m: ArrayLike, slope: ArrayLike) -> Array:
    """Parachute drag area [m^2] at altitude ``alt_m`` [m]: ``CdA_0 exp(k z / 10 km)``.

    ``cda0_m2`` is the sea-level value, ``slope`` = k [-] per 10 km (0: constant CdA).
    """
    return jnp.asarray(cda0_m2) * jnp.exp(
        jnp.asarray(slope) * jnp.asarray(alt_m) / CDA_ALTITUDE_SCALE_M
    )


class Parachute(eqx.Module):
    """The descent half of a physics-mode vehicle. Leaves in SI units.

    ``cda_m2``: full-open drag area Cd*A at sea level [m^2]; ``cda_slope``: k [-] of
    ``CdA(z) = CdA exp(k z / 10 km)`` (:func:`cda_at_altitude`; 0 for a constant CdA);
    ``deploy_s``: inflation time after burst [s] (:func:`deployed_cda`).
    """

    cda_m2: Array
    cda_slope: Array
    deploy_s: Array
    # What habjax.fit fits (drag.FitBound): CdA of any parachute; each flight its own.
    fit_bounds: ClassVar[dict[str, FitBound]] = {
        "cda_m2": FitBound(0.05, 100.0, True, None, "cda0_m2", per_flight=True),
        "cda_slope": FitBound(-3.0, 3.0, False, 0.0, "cda_slope"),
    }

    def cda(self, alt_m: Array, time_since_deploy_s: Array) -> Array:
        """Drag area [m^2] at altitude ``alt_m`` [m], ``time_since_deploy_s`` after burst."""
        full = cda_at_altitude(self.cda_m2, alt_m, self.cda_slope)
        return deployed_cda(full, time_since_deploy_s, self.deploy_s)

    def size_m(self) -> Array:
        """Diameter [m] of a disc of area CdA (ground effect, Magnus radius)."""
        return jnp.sqrt(4.0 * self.cda_m2 / jnp.pi)
