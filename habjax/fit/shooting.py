"""Multiple-shooting segments of the fit: engine runs started from observed states.

The fit (:mod:`habjax.fit.problem`) compares the flown track with runs of the engine's
own time loop (:func:`habjax.integrate.run_steps`, physics mode) started at the first fix
of each segment (:func:`segment_start`: altitude, the vehicle's steady vertical speed
there, the phase), on the vehicle whose leaves the fit sets (:func:`fitted_vehicle`).
This module holds those pieces: the coefficient models in the fit's parameters
(parachute CdA(z), the burst diameter a fill reaches, the ascent-drag law of a
parameter vector), the per-flight base ``Params`` / ``Config`` / ``Env``, the steady
vertical speed, and the vmapped segment runner (:func:`simulate_segments`).
"""

from __future__ import annotations

import dataclasses
from typing import cast

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from habjax import balloon as bmod
from habjax import drag, parachute
from habjax.atmosphere import air_properties, gravity, standard_atmosphere
from habjax.fit.data import FlightData
from habjax.fit.segments import CD_MODELS
from habjax.integrate import initial_state, run_steps
from habjax.prediction import Flight, build
from habjax.state import DESCENT, Config, Env, Params, State
from habjax.vehicle import FreeBalloon
from habjax.winds.analytic import ConstantWind

__all__ = [
    "CDA_ALTITUDE_SCALE_M",
    "CRISIS_NAMES",
    "parachute_cda_at",
    "burst_diameter_at",
    "ascent_law",
    "law_class",
    "fitted_vehicle",
    "base_params",
    "steady_vz",
    "segment_start",
    "simulate_segments",
]

CDA_ALTITUDE_SCALE_M = parachute.CDA_ALTITUDE_SCALE_M
# Parameters of the crisis curve: Cd below / above the crisis, log10 of its Reynolds
# number, and its width in decades of Re (logistic scale).
CRISIS_NAMES = tuple(drag.CrisisCd.fit_bounds)
_NO_BURST_DIAMETER_M = 1.0e3  # segments never burst: they end at the observed burst
_NO_GROUND_M = -1.0e4  # ... nor land: they end before the observed landing
_PAST_S = -1.0e6  # descent segments: burst long ago, parachute fully open


# --------------------------------------------------------------------------------------
# Coefficient models (pure jnp)
# --------------------------------------------------------------------------------------


def parachute_cda_at(alt_m: ArrayLike, cda0_m2: ArrayLike, slope: ArrayLike) -> Array:
    """Parachute drag area [m^2] at ``alt_m``: :func:`habjax.parachute.cda_at_altitude`."""
    return parachute.cda_at_altitude(cda0_m2, alt_m, slope)


def burst_diameter_at(
    gas_moles: ArrayLike, burst_alt_m: ArrayLike, pressure_pa: ArrayLike | None = None
) -> Array:
    """Balloon diameter [m] of ``gas_moles`` [mol] at ``burst_alt_m`` [m].

    Ideal gas at ambient p and T (physics note 9): ``D = (6 n R T / (pi p))^(1/3)``,
    the same relation the engine uses to trigger burst; T from US76, p the logged
    pressure at burst where given (finite), else US76's.
    """
    atm = standard_atmosphere(jnp.asarray(burst_alt_m))
    p = atm.pressure
    if pressure_pa is not None:
        pp = jnp.asarray(pressure_pa, p.dtype)
        p = jnp.where(jnp.isfinite(pp), pp, p)
    return bmod.volume_diameter(bmod.gas_volume(jnp.asarray(gas_moles), atm.temperature, p))


# --------------------------------------------------------------------------------------
# The fitted vehicle, flown by the engine
# --------------------------------------------------------------------------------------


def ascent_law(cd_params: ArrayLike, cd_model: str) -> drag.AscentDrag:
    """The engine's ascent-drag law of a parameter vector (last axis; leading axes stay,
    e.g. one row per flight): ``"constant"`` ``(cd,)`` -> :class:`habjax.drag.ConstantCd`,
    ``"crisis"`` ``(cd_sub, cd_sup, log10_re_c, width)`` -> :class:`habjax.drag.CrisisCd`."""
    p = jnp.asarray(cd_params)
    if cd_model == "constant":
        return drag.ConstantCd(p[..., 0])
    if cd_model == "crisis":
        return drag.CrisisCd(p[..., 0], p[..., 1], p[..., 2], p[..., 3])
    raise ValueError(f"cd_model: unknown {cd_model!r}; allowed: {', '.join(CD_MODELS)}")


def law_class(cd_model: str) -> type[drag.AscentDrag]:
    """The drag law class of a ``cd_model`` name: ``"constant"`` :class:`habjax.drag.ConstantCd`,
    ``"crisis"`` :class:`habjax.drag.CrisisCd`."""
    laws = {"constant": drag.ConstantCd, "crisis": drag.CrisisCd}
    if cd_model not in laws:
        raise ValueError(f"cd_model: unknown {cd_model!r}; allowed: {', '.join(CD_MODELS)}")
    return cast("type[drag.AscentDrag]", laws[cd_model])


def fitted_vehicle(
    vehicle: FreeBalloon,
    law: drag.AscentDrag,
    fill: ArrayLike,
    cda0_m2: ArrayLike,
    cda_slope: ArrayLike,
    burst_diameter_m: ArrayLike | None = None,
) -> FreeBalloon:
    """``vehicle`` with the fitted leaves: the balloon's drag ``law``, its gas amount times
    ``fill`` [-], the parachute's sea-level CdA ``cda0_m2`` [m^2] and altitude slope
    ``cda_slope`` [-] (and, if given, the burst diameter [m]). Works on one vehicle or on
    a stack of them (leading flight axis)."""
    bal, chute = vehicle.balloon, vehicle.parachute
    dtype = bal.gas_moles.dtype
    leaves = (
        law,
        bal.gas_moles * jnp.asarray(fill, dtype),
        jnp.asarray(cda0_m2, dtype) + jnp.zeros_like(chute.cda_m2),
        jnp.asarray(cda_slope, dtype) + jnp.zeros_like(chute.cda_slope),
    )
    out = eqx.tree_at(
        lambda v: (v.balloon.drag, v.balloon.gas_moles, v.parachute.cda_m2, v.parachute.cda_slope),
        vehicle,
        leaves,
    )
    if burst_diameter_m is not None:
        d = jnp.asarray(burst_diameter_m, dtype) + jnp.zeros_like(bal.burst_diameter_m)
        out = eqx.tree_at(lambda v: v.balloon.burst_diameter_m, out, d)
    return out


def base_params(fl: FlightData, cfg_dt_s: float) -> tuple[Params, Config, Env]:
    """The engine's Params/Config/Env of a flight as logged (neck-lift fill, US76 air,
    no wind): the start point of every fit (:func:`fitted_vehicle` sets the fitted
    leaves). Burst and landing are switched off (the segments end before them)."""
    flight = Flight(
        profile="physics",
        balloon_mass_kg=fl.balloon_mass_kg,
        burst_diameter_m=50.0,
        gas=fl.gas,
        neck_lift_kg=fl.neck_lift_kg,
        payload_mass_kg=fl.payload_mass_kg,
        parachute_cda_m2=1.0,
        parachute_cda_slope=0.0,
        balloon_cd_model="constant",
    )
    # Every step dt: a segment's n-th step is compared with the fix n dt after its start
    # (build's physics default climbs above 15 km in 3 dt steps).
    b = build(
        fl.launch, flight, ConstantWind(0.0, 0.0), dt_s=cfg_dt_s, stratosphere_step_factor=1.0
    )
    dtype = b.params.ground_alt_m.dtype
    p = eqx.tree_at(
        lambda q: (q.vehicle.balloon.burst_diameter_m, q.ground_alt_m),
        b.params,
        (jnp.asarray(_NO_BURST_DIAMETER_M, dtype), jnp.asarray(_NO_GROUND_M, dtype)),
    )
    return p, b.cfg, b.env


def steady_vz(params: Params, env: Env, phase: Array, t0_s: Array, alt_m: Array) -> Array:
    """The vehicle's steady vertical speed [m/s] at ``alt_m`` [m] in ``phase``.

    Ascent: :func:`habjax.balloon.steady_ascent_rate` with the vehicle's drag law (the
    engine's one formula; the net force floored at 1 uN so that its gradient stays
    finite where a fill explored by the optimiser leaves no free lift); descent: minus
    :func:`habjax.parachute.terminal_velocity` of the fully open parachute at
    ``alt_m``. Air from the wind field (US76 unless the source has its own), gravity
    ``g(z)``. The start speed of the shooting segments.
    """
    ws = env.wind(
        params.launch_time_s + t0_s,
        params.launch_lat_deg,
        params.launch_lon_deg,
        alt_m,
        params.member,
    )
    air = air_properties(ws.temperature, ws.pressure)
    g = gravity(alt_m)
    veh = params.vehicle
    assert isinstance(veh, FreeBalloon)
    bal = veh.balloon
    vol = bal.volume(air.temperature, air.pressure)
    lift = jnp.maximum((air.density * vol - bal.total_mass(veh.payload_mass_kg)) * g, 1e-6)
    v_up = bmod.steady_ascent_rate(
        lift, air.density, air.viscosity, bmod.volume_diameter(vol), bal.drag.cd_re
    )
    cda = parachute.cda_at_altitude(veh.parachute.cda_m2, alt_m, veh.parachute.cda_slope)
    v_down = -parachute.terminal_velocity(veh.payload_mass_kg, air.density, cda, g)
    return jnp.where(phase == DESCENT, v_down, v_up)


def segment_start(
    params: Params, env: Env, cfg: Config, phase: Array, t0: Array, z0: Array, vz0: Array
) -> State:
    """The engine state of an observed fix: :func:`habjax.integrate.initial_state` moved to
    time ``t0`` [s after launch], altitude ``z0`` [m], vertical speed ``vz0`` [m/s], in
    ``phase``; in descent the parachute is fully open (burst long ago)."""
    s = initial_state(params, env, cfg)
    dtype = s.alt_m.dtype
    ev = dataclasses.replace(
        s.events, burst_t_s=jnp.where(phase == DESCENT, _PAST_S, jnp.nan).astype(dtype)
    )
    return dataclasses.replace(
        s,
        t_s=jnp.asarray(t0, dtype),
        alt_m=jnp.asarray(z0, dtype),
        max_alt_m=jnp.asarray(z0, dtype),
        vel_m_s=jnp.stack([jnp.zeros_like(z0), jnp.zeros_like(z0), vz0]).astype(dtype),
        air_m_s=jnp.zeros((3,), dtype),
        phase=phase.astype(jnp.int32),
        events=ev,
    )


def simulate_segments(
    params: Params,
    env: Env,
    cfg: Config,
    seg: dict[str, Array],
    n_steps: int,
    start_observed: bool = False,
) -> tuple[Array, Array]:
    """Simulated altitude [m] and vertical speed [m/s] at every compared fix, (S, J).

    ``params`` are the flights' Params stacked on a leading flight axis, their vehicles
    carrying the fitted leaves (:func:`fitted_vehicle`); ``seg`` is
    :meth:`Segments.device`. Each segment is ``n_steps`` steps of the engine
    (:func:`habjax.integrate.run_steps`, a fixed-length scan; vmapped over segments) from
    the observed altitude at its first fix and either the vehicle's steady vertical
    speed there (default, :func:`steady_vz`) or, with ``start_observed``, the observed
    smoothed vertical speed. Starting at the steady speed keeps the fit from using the
    balloon's inertia to carry the observed speed (vertical air motion the model does not
    have) through the segment, which would favour a small free lift with a small Cd
    (slow relaxation).
    """

    def one(
        fi: Array, phase: Array, t0: Array, z0: Array, vz0: Array, k: Array, w: Array
    ) -> tuple[Array, Array]:
        p = jax.tree.map(lambda a: a[fi], params)
        vz_start = vz0 if start_observed else steady_vz(p, env, phase, t0, z0)
        s0 = segment_start(p, env, cfg, phase, t0, z0, vz_start)
        _, traj = run_steps(s0, p, env, cfg, n_steps)
        zs, vs = traj["alt_m"], traj["vz_m_s"]
        z = zs[k] * (1.0 - w) + zs[k + 1] * w
        v = vs[k] * (1.0 - w) + vs[k + 1] * w
        return z, v

    return jax.vmap(one)(
        seg["flight"], seg["phase"], seg["t0_s"], seg["z0_m"], seg["vz0_m_s"], seg["k"], seg["w"]
    )
