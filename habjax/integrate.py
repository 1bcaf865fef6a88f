"""One flight: the step function, events inside the step, and the time loop.

``step(state, params, env, cfg) -> state`` is the whole physics of one time step for one
member; :func:`simulate` runs it to the ground. The ensemble is ``jax.vmap`` of
:func:`simulate` over ``Params`` at the top, done in :mod:`habjax.ensemble`. The motion
laws of a step (constant rates, forces) live in :mod:`habjax.motion`; the stages and
their terminators in :mod:`habjax.stages`.

Integrator (physics note 10):

* One wind evaluation per step, at a midpoint predictor: the position half a step
  ahead along the previous step's velocity. That makes the wind, and so the horizontal
  motion, second-order accurate in dt with a single lookup.
* Constant-rate modes: the horizontal velocity is the wind at the midpoint; the vertical
  rate is the profile's (ascent rate; zero in float; the sea-level descent rate scaled
  by ``sqrt(rho0 / rho)`` at the midpoint altitude, as Tawhiri does).
* Physics mode: the relative velocity ``v_r = v - (wind + gust)`` obeys
  ``dv_r/dt = a_ext - lambda(v_r) v_r`` with ``lambda = c / m_eff`` from drag. Linearised
  about the step start, the drag Jacobian is ``lambda (I + r r^T)`` (quadratic drag),
  whose exponential is exact in closed form, so the update is the exponential Euler
  step ``v_r1 = v_r0 + dt phi1(-dt J) f0`` and the displacement uses
  ``dt v_r0 + dt^2 phi2(-dt J) f0``. It is stable at any dt (the stiff parachute drag
  relaxes in a fraction of a second) and exact at terminal velocity.
* Horizontal motion on the WGS84 ellipsoid (or Tawhiri's sphere) by
  :mod:`habjax.geodesy`: radii at the midpoint latitude plus altitude; longitude wrapped
  to [-180, 180); a member crossing a pole is reflected, never NaN.
* Events: burst (altitude in the constant-rate modes, diameter in physics mode), float
  reached / float ended, and landing on flat ground are located inside the step by
  linear interpolation of the crossing, and the member's state is set to the
  interpolated point; landed members are frozen with masks. Landing on a ground
  function (terrain) is detected inside the step and located after the loop, on the
  landing step's line, by a bracketed root search (:func:`settle_landing`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array, lax

from habjax import balloon as bmod
from habjax import stages, turbulence
from habjax.geodesy import enu_to_dlatlon_deg, fold_pole, wrap_lon
from habjax.ground_lookup import (
    REACH_SPEED_M_S,
    HoldBox,
    NoLookup,
    ground_when_near,
    hold_box,
    land_block,
    settle_landing,
    with_ground_bound,
)
from habjax.motion import (
    RHO_SEA_LEVEL_KG_M3,
    SUBSTEP_S,
    TAWHIRI_DESCENT_FACTOR,
    constant_rate_motion,
    descent_rate,
    physics_motion,
    start_vz,
    wind_time,
)
from habjax.state import (
    ASCENT,
    DESCENT,
    HELD,
    LANDED,
    STRATOSPHERE_ALT_M,
    Config,
    Env,
    Events,
    FlightResult,
    Params,
    State,
)
from habjax.step_noise import step_normals
from habjax.vehicle import FloatRates, FreeBalloon, Rates

__all__ = [
    "R_UNIVERSAL_J_MOL_K",
    "descent_rate",
    "initial_state",
    "step",
    "simulate",
    "simulate_batch",
    "run_steps",
    "settle_landing",
    "RHO_SEA_LEVEL_KG_M3",
    "TAWHIRI_DESCENT_FACTOR",
    "SUBSTEP_S",
]

R_UNIVERSAL_J_MOL_K = bmod.R_UNIVERSAL  # molar gas constant [J/(mol K)]
_INIT_KEY_DATA = 0x7FFFFFFF

# --- state -------------------------------------------------------------------------------


def initial_state(params: Params, env: Env, cfg: Config) -> State:
    """State at the start point: in ``params.start_phase``, moving with the wind there.

    A start in descent is a burst at the start point ("burst now": the burst event is
    recorded there, the parachute opens).
    """
    dtype = params.launch_lat_deg.dtype
    lat, lon, alt = params.launch_lat_deg, params.launch_lon_deg, params.launch_alt_m
    t0 = jnp.zeros((), dtype)
    u, v, inside = env.wind.uv(wind_time(params, t0), lat, lon, alt, params.member)
    k0 = jax.random.fold_in(params.key, _INIT_KEY_DATA)
    werr = params.wind_error_sigma_m_s * jax.random.normal(k0, (2,), dtype)
    werr = jnp.where(cfg.wind_error, werr, jnp.zeros_like(werr))
    vz = jnp.zeros_like(u)
    if isinstance(params.vehicle, FreeBalloon):
        vz = start_vz(params, env).astype(dtype)
    vel = jnp.stack([u + werr[0], v + werr[1], vz])
    phase = jnp.asarray(params.start_phase, jnp.int32)
    nan = jnp.full((), jnp.nan, dtype)
    burst_now = phase == DESCENT
    pick = lambda x: jnp.where(burst_now, jnp.asarray(x, dtype), nan)
    ev = Events(pick(t0), pick(lat), pick(wrap_lon(lon)), pick(alt), nan, nan, nan, nan)
    return State(
        t_s=t0,
        lat0_deg=lat,
        lon0_deg=wrap_lon(lon),
        dlat_deg=jnp.zeros((), dtype),
        dlon_deg=jnp.zeros((), dtype),
        alt_m=alt,
        pos_comp=jnp.zeros((3,), dtype),
        vel_m_s=vel,
        air_m_s=vel.at[2].set(0.0),
        gust_m_s=jnp.zeros((3,), dtype),
        wind_err_m_s=werr,
        phase=phase,
        step=jnp.zeros((), jnp.int32),
        max_alt_m=alt,
        left_domain=~inside,
        events=ev,
    )


# --- the step ------------------------------------------------------------------------------


def _kahan_add(total: Array, comp: Array, inc: Array) -> tuple[Array, Array]:
    """Compensated (Kahan) sum ``total + inc``; returns the new total and compensation."""
    y = inc - comp
    t = total + y
    return t, (t - total) - y


def record_events(state: State, land: bool = True) -> State:
    """The state with the events its phase implies recorded at its own point.

    A step that ends on an event leaves the member exactly on it (the step is cut
    there), so a member in descent without a burst time has just burst (or ended its
    float) at the state's point, and a landed member without a landing time has landed
    there. The step records them from the carried state at the start of the next step
    (the burst) or :func:`_result` (both), not from the new point it has just computed:
    XLA:CPU copies that point's arithmetic into each output that reads it, and the eight
    event outputs were a quarter of the step's operations (benchmarks/PROFILE.md step 5).
    A landing on a ground function is recorded by the step itself (its event point is
    the step's start, kept for :func:`settle_landing`). ``land`` False: the burst only
    (inside the loop: a landed member is frozen there).
    """
    ev = state.events
    point = (state.t_s, state.lat_deg, state.lon_deg, state.alt_m)
    burst = (state.phase == DESCENT) & jnp.isnan(ev.burst_t_s)
    b = [jnp.where(burst, p, o) for p, o in zip(point, ev_burst(ev), strict=True)]
    la = list(ev_land(ev))
    if land:
        landed = (state.phase == LANDED) & jnp.isnan(ev.land_t_s)
        la = [jnp.where(landed, p, o) for p, o in zip(point, la, strict=True)]
    return dataclasses.replace(state, events=Events(*b, *la))


def ev_burst(ev: Events) -> tuple[Array, Array, Array, Array]:
    """``(t, lat, lon, alt)`` of the burst (NaN until it happened)."""
    return ev.burst_t_s, ev.burst_lat_deg, ev.burst_lon_deg, ev.burst_alt_m


def ev_land(ev: Events) -> tuple[Array, Array, Array, Array]:
    """``(t, lat, lon, alt)`` of the landing or end (NaN until it happened)."""
    return ev.land_t_s, ev.land_lat_deg, ev.land_lon_deg, ev.land_alt_m


def step(state: State, params: Params, env: Env, cfg: Config) -> State:
    """Advance one member by one step ``cfg.dt_s`` (or to an event inside it).

    The vehicle's motion in its phase (constant rates or forces), then the stage's
    terminator (:mod:`habjax.stages`) cuts the step at its event and moves the member to
    the next phase. Ended members, and members past the flight-time bound, are returned
    unchanged.
    """
    return _step(state, params, env, cfg)[0]


def _step(
    state: State, params: Params, env: Env, cfg: Config
) -> tuple[State, tuple[Array, Array, Array, Array]]:
    """:func:`step`, and where it would look its ground up: ``(lat1, lon1, alt1, can)``
    [deg, deg, m] (the step's end before an event cuts it; active and in descent)."""
    state = record_events(state, land=False)  # the burst the last step ended on
    dtype = state.alt_m.dtype
    phase = state.phase
    dt: float | Array = cfg.dt_s
    if cfg.ascent_dt_s is not None and not isinstance(params.vehicle, FreeBalloon):
        dt = jnp.where(phase == ASCENT, cfg.ascent_dt_s, cfg.dt_s).astype(dtype)
    # The step's noise, from the member's key and the step number: the same whatever the
    # chunking (habjax.step_noise: an unrolled hash, not jax.random's rolled CPU loop).
    # Wind error: stream 0 (one hash); gusts: streams 1-2. Both drawn by one call when
    # both run (the same numbers): two calls were two fusions that each hashed all five
    # lanes of the noise vector (benchmarks/PROFILE.md, step 5).
    noise = jnp.zeros((5,), dtype)
    gusts = cfg.turbulence and isinstance(params.vehicle, FreeBalloon)
    if cfg.wind_error and gusts:
        z = step_normals(params.key, state.step, 5, dtype, stream=0)
        noise = jnp.concatenate([z[2:], z[:2]])
    elif cfg.wind_error:
        noise = noise.at[3:].set(step_normals(params.key, state.step, 2, dtype, stream=0))
    elif gusts:
        noise = noise.at[:3].set(step_normals(params.key, state.step, 3, dtype, stream=1))
    if isinstance(params.vehicle, FreeBalloon):
        if cfg.stratosphere_step_factor != 1.0:  # the climb above 15 km: longer steps
            upper = (phase == ASCENT) & (state.alt_m > STRATOSPHERE_ALT_M)
            long_dt = cfg.stratosphere_step_factor * cfg.dt_s
            dt = jnp.where(upper, long_dt, cfg.dt_s).astype(dtype)
        motion = physics_motion(state, params, env, cfg, dt, noise)
        disp, vel1, air1, gust1, inside, (d0, d1) = motion
    else:
        disp, vel1, inside = constant_rate_motion(state, params, env, cfg, dt)
        air1, gust1 = state.air_m_s, state.gust_m_s
        d0 = d1 = jnp.zeros((), dtype)

    # Wind error: OU in time and in altitude travelled.
    werr1 = state.wind_err_m_s
    if cfg.wind_error:
        # Exact OU in the combined "distance" dt/tau + |dz|/L (unit time constant).
        dist = dt / params.wind_error_tau_s + jnp.abs(disp[2]) / params.wind_error_length_m
        werr1 = turbulence.ou_step(
            state.wind_err_m_s, noise[3:], dist, 1.0, params.wind_error_sigma_m_s
        )

    earth = cfg.earth_model
    lat_mid = (
        state.lat_deg
        + 0.5 * enu_to_dlatlon_deg(state.lat_deg, state.alt_m, disp[0], disp[1], earth)[0]
    )
    dlat, dlon = enu_to_dlatlon_deg(lat_mid, state.alt_m + 0.5 * disp[2], disp[0], disp[1], earth)
    alt1 = state.alt_m + disp[2]
    t1 = state.t_s + dt

    # The stage's terminator: does its event happen inside the step, and where? On a
    # ground function the landing step is taken whole and located after the loop
    # (:func:`settle_landing`): one ground lookup per step.
    lat1 = jnp.clip(state.lat_deg + dlat, -90.0, 90.0)
    lon1 = wrap_lon(state.lon_deg + dlon)
    active = (phase < LANDED) & (state.t_s < params.max_flight_time_s)  # not HELD either
    hold = env.hold_bound is not None
    if hold:  # a terrain's passes (_passes): no lookup; in the first some wait (_hold)
        ground1 = jnp.full_like(alt1, -1e6)
    elif env.ground_fn is not None and env.ground_bound is not None:
        # Only a member in descent whose step ends at or below the ground's bound around
        # it can land: only those are looked up (habjax.ground_lookup).
        desc = active & (phase == DESCENT)
        ground1 = ground_when_near(env.ground_fn, env.ground_bound, desc, alt1, lat1, lon1)
    else:
        ground1 = env.ground(params, lat1, lon1)
    deferred = env.ground_fn is not None and not hold
    end = stages.StepEnd(
        params, state.t_s, t1, state.alt_m, alt1, disp[2], ground1, d0, d1, deferred
    )
    hit, frac, phase_n = stages.end_of_step(phase, end)
    # Materialised once: XLA would otherwise copy the event logic into each of the
    # step's outputs (benchmarks/PROFILE.md).
    hit, frac, phase_n, active = lax.optimization_barrier((hit, frac, phase_n, active))

    # Per component (scalars under vmap: (N,) arrays), stacked only into the State.
    (dlat_n, c_lat), (dlon_n, c_lon), (alt_n, c_alt) = (
        _kahan_add(total, state.pos_comp[i], frac * inc)
        for i, (total, inc) in enumerate(
            ((state.dlat_deg, dlat), (state.dlon_deg, dlon), (state.alt_m, disp[2]))
        )
    )
    comp = jnp.stack([c_lat, c_lon, c_alt])
    lat_n, _, folded = fold_pole(state.lat0_deg + dlat_n, state.lon0_deg)
    dlat_n = jnp.where(folded, lat_n - state.lat0_deg, dlat_n)
    dlon_n = jnp.where(folded, dlon_n + 180.0, dlon_n)
    # Wrap without adding 180 first: that would round the offset to 1.5e-5 deg each step.
    dlon_n = jnp.where(
        dlon_n >= 180.0, dlon_n - 360.0, jnp.where(dlon_n < -180.0, dlon_n + 360.0, dlon_n)
    )
    lon_n = wrap_lon(state.lon0_deg + dlon_n)
    comp = jnp.where(folded, jnp.zeros_like(comp), comp)
    t_n = state.t_s + frac * dt
    vel_n = state.vel_m_s + frac * (vel1 - state.vel_m_s)
    vel_n = jnp.where(folded, vel_n * jnp.array([-1.0, -1.0, 1.0], dtype), vel_n)
    land_hit = hit & (phase == DESCENT) & (phase_n == LANDED)
    if not deferred:
        alt_n = jnp.where(land_hit, ground1, alt_n)

    ev = state.events
    if deferred:
        # The landing on a ground function: the landing step's start, for settle_landing.
        ended = hit & (phase_n == LANDED)
        start = (state.t_s, state.lat_deg, state.lon_deg, state.alt_m)
        land_at = tuple(
            jnp.where(land_hit, a, b)
            for a, b in zip(start, (t_n, lat_n, lon_n, alt_n), strict=True)
        )
        land = (
            jnp.where(ended, v, o).astype(dtype) for v, o in zip(land_at, ev_land(ev), strict=True)
        )
        ev = Events(*ev_burst(ev), *land)
    new = State(
        t_s=t_n.astype(dtype),
        lat0_deg=state.lat0_deg,
        lon0_deg=state.lon0_deg,
        dlat_deg=dlat_n.astype(dtype),
        dlon_deg=dlon_n.astype(dtype),
        alt_m=alt_n.astype(dtype),
        pos_comp=comp.astype(dtype),
        vel_m_s=vel_n.astype(dtype),
        air_m_s=air1.astype(dtype),
        gust_m_s=gust1,
        wind_err_m_s=werr1.astype(dtype),
        phase=phase_n,
        step=state.step + 1,
        max_alt_m=jnp.maximum(state.max_alt_m, alt_n).astype(dtype),
        left_domain=state.left_domain | ~inside,
        events=ev,
    )
    # The flight-time bound ends every stage (``active``): the member is frozen from then on.
    out = jax.tree.map(lambda old, nw: jnp.where(active, nw, old), state, new)
    if isinstance(env.hold_bound, HoldBox):
        out = _hold(out, params, env, cfg)
    return out, (lat1, lon1, alt1, active & (phase == DESCENT))


def _hold(s: State, params: Params, env: Env, cfg: Config) -> State:
    """The first pass on a terrain: a member in descent whose next step could end at or
    below the highest ground of the block's box, or that is outside the box, waits for
    the second pass (phase HELD; :func:`_passes`). Decided on the step's new state and
    carried in its phase, so the next step's freeze mask stays the plain ``active``:
    a hold mask in the state's ~25 selects made XLA copy its arithmetic into each of
    them (1.5x the flat step)."""
    box = env.hold_bound
    drop = cfg.dt_s * params.vehicle.descent_rate_sl_m_s * box.rate_factor  # type: ignore[union-attr]
    # The longitude unwrapped: wrap_lon is a scalar fmod.
    wait = box.holds(s.alt_m, drop, s.lat_deg, s.lon0_deg + s.dlon_deg)
    return dataclasses.replace(s, phase=jnp.where((s.phase == DESCENT) & wait, HELD, s.phase))


# --- the loop ------------------------------------------------------------------------------

_BLOCK_STEPS = 16


def _result(state: State, params: Params, trajectory: dict[str, Array] | None) -> FlightResult:
    state = record_events(state)  # an event the last step ended on
    ev = state.events
    landed_or_ended = state.phase == LANDED
    burst = ~jnp.isnan(ev.burst_t_s)
    if isinstance(params.vehicle, FloatRates):
        landed = jnp.zeros((), bool)
        burst_failed = jnp.zeros((), bool)
    else:
        landed = landed_or_ended
        burst_failed = ~burst
    # Members still flying report their last point as "land" fields (flags say so).
    pick = lambda e, s: jnp.where(landed_or_ended, e, s)
    return FlightResult(
        burst_t_s=ev.burst_t_s,
        burst_lat_deg=ev.burst_lat_deg,
        burst_lon_deg=ev.burst_lon_deg,
        burst_alt_m=ev.burst_alt_m,
        land_t_s=pick(ev.land_t_s, state.t_s),
        land_lat_deg=pick(ev.land_lat_deg, state.lat_deg),
        land_lon_deg=pick(ev.land_lon_deg, state.lon_deg),
        land_alt_m=pick(ev.land_alt_m, state.alt_m),
        flight_time_s=pick(ev.land_t_s, state.t_s),
        max_alt_m=state.max_alt_m,
        burst=burst,
        landed=landed,
        ended=landed_or_ended,
        left_domain=state.left_domain,
        burst_failed=burst_failed,
        trajectory=trajectory,
    )


def _snapshot(state: State) -> dict[str, Array]:
    return {
        "t_s": state.t_s,
        "lat_deg": state.lat_deg,
        "lon_deg": state.lon_deg,
        "alt_m": state.alt_m,
        "phase": state.phase,
    }


def run_steps(
    state0: State, params: Params, env: Env, cfg: Config, n_steps: int
) -> tuple[State, dict[str, Array]]:
    """``n_steps`` engine steps from ``state0`` (a fixed-length scan: reverse-mode
    differentiable), keeping every state: the segment runner of multiple shooting.

    Returns the final state and ``t_s``, ``lat_deg``, ``lon_deg``, ``alt_m``, ``vz_m_s``,
    ``phase``, each ``(n_steps + 1,)`` (``state0`` first). ``state0`` is any state, e.g.
    :func:`initial_state` of Params whose start point and ``start_phase`` are an
    observed fix. Pure: jit / vmap it.
    """

    def snap(s: State) -> dict[str, Array]:
        return _snapshot(s) | {"vz_m_s": s.vel_m_s[2]}

    def body(s: State, _: None) -> tuple[State, dict[str, Array]]:
        s1 = step(s, params, env, cfg)
        return s1, snap(s1)

    final, traj = lax.scan(body, state0, None, length=n_steps)
    first = snap(state0)
    return record_events(final), jax.tree.map(
        lambda a, b: jnp.concatenate([a[None], b]), first, traj
    )


#: Steps per block of the second pass on a terrain (members from their bound to the ground):
#: 4 on the whole batch (one block lands ~99.5 %), 3 in simulate_batch's tail (its last
#: members need 4-6 steps: two blocks of 3 are 2 steps fewer than two of 4; the landings
#: are the same, bitwise).
_SECOND_PASS_STEPS, _TAIL_SECOND_PASS_STEPS = 4, 3


class Pass(NamedTuple):
    """A pass of the early-exit loops: at most ``n_blocks`` blocks, each an env made from
    the flying mask and points [deg], ``start`` then ``units`` of ``unit`` (a step or a
    :func:`~habjax.ground_lookup.land_block`), both ``(state, params, env, cfg)``."""

    env_of: Callable[[Array, Array, Array], Env]
    start: Callable[..., State]
    unit: Callable[..., State]
    units: int
    n_blocks: int


def _passes(
    env: Env, cfg: Config, vehicle: object, land_steps: int = _SECOND_PASS_STEPS
) -> list[Pass]:
    """The early-exit loop's passes (:class:`Pass`) on ``env`` as
    :func:`~habjax.ground_lookup.with_ground_bound` prepared it.

    On a :class:`~habjax.terrain.Terrain` chain and a constant-rate vehicle, two. The
    first looks no ground up: a member in descent whose step could end at or below the
    highest ground of its block's :class:`~habjax.ground_lookup.HoldBox` waits, phase
    ``HELD``, at that step's start. The second flies the waiting members on in blocks of
    ``land_steps``, all near their ground at once, and looks the ground up after each
    (:func:`~habjax.ground_lookup.land_block`). Each member's steps are the same
    arithmetic as one pass with a lookup at every step (a member above the bound
    cannot land), so landings are bit-identical, and the long part of the flight has
    no lookup and no landing logic: the flat ground's step. Otherwise one pass, the
    ground's bounds (if any) cutting the lookups."""
    n_blocks = -(-cfg.n_steps // _BLOCK_STEPS)
    bound = env.ground_bound
    if bound is None or not isinstance(vehicle, Rates):
        return [Pass(lambda *_: env, _start_block, step, _BLOCK_STEPS, n_blocks)]
    reach_m = _BLOCK_STEPS * max(cfg.dt_s, cfg.ascent_dt_s or 0.0) * REACH_SPEED_M_S
    plain = dataclasses.replace(env, ground_bound=None)
    factor = lambda alt: descent_rate(jnp.ones((), alt.dtype), alt, cfg.density_model)

    def first(flying: Array, lat: Array, lon: Array) -> Env:
        box = hold_box(bound, flying, lat, lon, reach_m, factor)
        return dataclasses.replace(plain, hold_bound=box)

    free = dataclasses.replace(plain, hold_bound=NoLookup())
    land = lambda s, p, e, c: land_block(_step, s, p, e, c, land_steps)
    return [
        Pass(first, _start_block, step, _BLOCK_STEPS, n_blocks),
        Pass(lambda *_: free, _start_block, land, 1, cfg.n_steps),
    ]


def _start_block(s: State, params: Params, env: Env, cfg: Config) -> State:
    """A block's start: in the first pass on a terrain its box may be new, so holds are
    re-decided; otherwise the state as it is."""
    return _hold(s, params, env, cfg) if isinstance(env.hold_bound, HoldBox) else s


def _release(s: State) -> State:
    """The held members back in descent, for the second pass."""
    return dataclasses.replace(s, phase=jnp.where(s.phase == HELD, DESCENT, s.phase))


def simulate(params: Params, env: Env, cfg: Config, state0: State | None = None) -> FlightResult:
    """Fly one member from its start to the ground (or its end, or the time bound).

    Pure; vmap it. ``state0`` (default :func:`initial_state`) lets a flight start from
    any state. Without a trajectory (and with ``cfg.early_exit``) the loop is a
    ``lax.while_loop`` over blocks of steps that ends when the member has ended or
    passed ``params.max_flight_time_s`` (under ``vmap``: when every member has), so the
    bound is a runtime value (on a terrain in two passes: :func:`_passes`); otherwise it
    is a fixed-length nested ``lax.scan`` of ``cfg.n_steps`` (reverse-mode
    differentiable) that keeps every ``save_every``-th state, so memory is
    N x (n_steps / save_every).
    """
    env = with_ground_bound(env)
    if state0 is None:
        state0 = initial_state(params, env, cfg)
    n_steps = cfg.n_steps

    def one(s: State, _: None) -> tuple[State, None]:
        return step(s, params, env, cfg), None

    if cfg.save_every > 0 or not cfg.early_exit:
        k = max(cfg.save_every, 1)
        n_blocks = -(-n_steps // k)

        def block(s: State, _: None) -> tuple[State, dict[str, Array]]:
            s, _ = lax.scan(lambda x, _: (step(x, params, env, cfg), None), s, None, length=k)
            return s, _snapshot(s)

        final, traj = lax.scan(block, state0, None, length=n_blocks)
        if cfg.save_every == 0:
            return _result(settle_landing(final, params, env, cfg), params, None)
        first = _snapshot(state0)
        traj = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, traj)
        return _result(settle_landing(final, params, env, cfg), params, traj)

    final = state0
    flying = lambda s: (s.phase < LANDED) & (s.t_s < params.max_flight_time_s)
    for ps in _passes(env, cfg, params.vehicle):
        cond = lambda c, nb=ps.n_blocks: (c[1] < nb) & flying(c[0])

        def body(c: tuple[State, Array], ps: Pass = ps) -> tuple[State, Array]:
            e = ps.env_of(flying(c[0]), c[0].lat_deg, c[0].lon_deg)
            one = lambda x, _: (ps.unit(x, params, e, cfg), None)
            x = lax.scan(one, ps.start(c[0], params, e, cfg), None, length=ps.units)[0]
            return x, c[1] + 1

        final, _ = lax.while_loop(cond, body, (_release(final), jnp.zeros((), jnp.int32)))
    return _result(settle_landing(final, params, env, cfg), params, None)


#: The still-flying members are moved into a buffer of 1/COMPACT_FRACTION of the batch
#: once no more than that many fly (:func:`simulate_batch`).
COMPACT_FRACTION = 8


def simulate_batch(params: Params, env: Env, cfg: Config) -> FlightResult:
    """``jax.vmap(simulate)`` over ``params`` (every leaf batched on axis 0), cheaper.

    Each member's steps are the same arithmetic as in :func:`simulate`; the results are
    bitwise the same for any batch size and any order of the members (the ensemble's
    chunk and device invariance), and equal ``vmap(simulate)``'s to rounding: the step
    compiles apart (in float32 about 0.3 % of members land one ulp apart).

    A batch runs until its slowest member (benchmarks/PROFILE.md). Here each step runs
    behind the batch's test (``lax.cond``), so the whole batch stops at the step where
    at most ``M = ceil(N / COMPACT_FRACTION)`` members fly, not at its block's end (8
    steps of everyone a phase on average), and XLA:CPU runs the step faster inside the
    conditional; the test also counts the steps flown, so a flight meets simulate's step
    bound at the same step. Those M (a padded static buffer; none under ``2 * COMPACT_FRACTION``)
    are gathered, finished on their own (on a terrain both passes again, the second in
    blocks of :data:`_TAIL_SECOND_PASS_STEPS`) and scattered back. A trajectory or a
    fixed-length loop is the plain vmap.
    """
    if cfg.save_every > 0 or not cfg.early_exit:
        return jax.vmap(lambda p: simulate(p, env, cfg))(params)
    env = with_ground_bound(env)  # once, before its passes and its landing search
    n = params.launch_lat_deg.shape[0]
    compact = n >= 2 * COMPACT_FRACTION
    m = -(-n // COMPACT_FRACTION) if compact else 0
    flying = jax.vmap(lambda s, p: (s.phase < LANDED) & (s.t_s < p.max_flight_time_s))

    def loop(s: State, p: Params, k: Array, ps: Pass, more: Any) -> tuple[State, Array]:
        # simulate's step bound, in units flown (the second pass's: n_steps land blocks of
        # 3-4 steps, never reached before the time bound ends every member).
        bound = ps.n_blocks * ps.units

        def run(c: tuple[State, Array]) -> tuple[State, Array]:
            e = ps.env_of(flying(c[0], p), c[0].lat_deg, c[0].lon_deg)
            unit = lambda x: jax.vmap(lambda a, q: ps.unit(a, q, e, cfg))(x, p)

            def gated(x: State, i: Array) -> tuple[State, Array]:  # see the docstring
                go = more(flying(x, p)) & (c[1] + i < bound)
                return lax.cond(go, unit, lambda y: y, x), go.astype(jnp.int32)

            x = jax.vmap(lambda a, q: ps.start(a, q, e, cfg))(c[0], p)
            x, went = lax.scan(gated, x, jnp.arange(ps.units, dtype=jnp.int32))
            return x, c[1] + jnp.sum(went, dtype=jnp.int32)

        cond = lambda c: (c[1] < bound) & more(flying(c[0], p))
        return lax.while_loop(cond, run, (s, k))

    # Every pass on the whole batch while more than M fly (on a terrain the first pass's
    # last members fly on in the second's), then every pass again on the last M.
    state = jax.vmap(lambda p: initial_state(p, env, cfg))(params)
    passes = _passes(env, cfg, params.vehicle)  # on a terrain two (see simulate)
    flown, zero = [], jnp.zeros((), jnp.int32)
    for ps in passes:
        state, k = loop(_release(state), params, zero, ps, lambda f: jnp.sum(f) > m)
        flown.append(k)
    if compact:
        idx = jnp.nonzero(flying(state, params), size=m, fill_value=n)[0]
        take = lambda a: a[jnp.minimum(idx, n - 1)]  # padding: a copy of the last member
        sub, sub_params = jax.tree.map(take, state), jax.tree.map(take, params)
        tail = _passes(env, cfg, params.vehicle, _TAIL_SECOND_PASS_STEPS)
        for ps, k in zip(tail, flown, strict=True):
            sub, _ = loop(_release(sub), sub_params, k, ps, jnp.any)
        state = jax.tree.map(lambda a, x: a.at[idx].set(x, mode="drop"), state, sub)
    finish = lambda s, p: _result(settle_landing(s, p, env, cfg), p, None)
    return jax.vmap(finish)(state, params)
