"""Motion laws of one step: how a vehicle moves over ``dt`` in its phase.

The constant-rate profile (:func:`constant_rate_motion`) and the physics mode's forces
with the exponential-Euler drag update (:func:`physics_motion`), plus the start-point
vertical speed (:func:`start_vz`). :func:`habjax.integrate.step` calls one of them, then
applies the stage's terminator; the integrator is described in :mod:`habjax.integrate`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from habjax import balloon as bmod
from habjax import drag, parachute, turbulence
from habjax import forces as fmod
from habjax.atmosphere import (
    EARTH_RADIUS_US76_M,
    G0_M_S2,
    MAX_ALTITUDE_M,
    MIN_ALTITUDE_M,
    R_AIR_J_KG_K,
    air_properties,
    geometric_height,
    gravity,
    nasa_glenn_density,
    standard_atmosphere,
)
from habjax.geodesy import displace
from habjax.smooth import safe_norm
from habjax.state import ASCENT, DESCENT, FLOAT, Config, Env, Params, State
from habjax.vehicle import FloatRates, FreeBalloon, Rates

__all__ = [
    "descent_rate",
    "descent_factor",
    "wind_time",
    "start_vz",
    "constant_rate_motion",
    "physics_motion",
    "SUBSTEP_S",
    "SUBSTEP_GROWTH",
    "substeps",
]

RHO_SEA_LEVEL_KG_M3 = 1.225  # US76 sea-level density, the reference of descent rates
TAWHIRI_DESCENT_FACTOR = 1.1045  # Tawhiri models.py make_drag_descent [sqrt(kg/m^3)]


def descent_factor(alt_m: Array, density_model: str = "us76") -> Array:
    """The constant-rate descent's altitude factor: descent speed over sea-level rate.

    The "standard profile" of CUSF Tawhiri (``make_drag_descent``): ``sqrt(rho0 / rho)``.
    ``density_model`` ``"us76"`` (default) uses the US Standard Atmosphere 1976 with
    rho0 = 1.225 kg/m^3; ``"tawhiri"`` uses Tawhiri's own choice, NASA Glenn's density fit
    with ``1.1045 / sqrt(rho)`` (rho0 = 1.1045^2 = 1.2199 kg/m^3), for like-for-like
    comparisons. Evaluated from the atmosphere itself: the reference that
    :func:`descent_rate`'s table is built from and tested against.
    """
    if density_model == "tawhiri":
        return TAWHIRI_DESCENT_FACTOR / jnp.sqrt(nasa_glenn_density(alt_m))
    return jnp.sqrt(RHO_SEA_LEVEL_KG_M3 / standard_atmosphere(alt_m).density)


# The descent factor tabulated once, every 50 m over the atmosphere's altitude range
# (outside it US76 holds its end values, and so does the table). The flight step looks
# it up twice per step: a two-value gather and one blend, where evaluating US76 costs a
# 7-layer select chain, a ``pow`` (a scalar libm call on XLA:CPU, ~14 ns an element) and
# an ``exp`` (benchmarks/PROFILE.md). The US76 table is laid out in geopotential height,
# so that its layer edges (11, 20, 32, 47, 51, 71 km') are nodes; NASA Glenn's fit in
# geometric altitude (edges 11 and 25 km). Linear interpolation of the smooth factor
# (~exp(z / 2H)) is within 3e-6 of it (tested), which moves a 30 km descent by
# milliseconds; the one exception is NASA Glenn's own 1.6 % pressure jump at 25 km,
# blended over the 50 m above it.
FACTOR_DZ_M = 50.0
_FACTOR_H0_M = {"us76": -5050.0, "tawhiri": MIN_ALTITUDE_M}  # first node [m' / m]
_FACTOR_N = int(round((MAX_ALTITUDE_M - MIN_ALTITUDE_M) / FACTOR_DZ_M)) + 2


def _factor_coordinate(alt_m: Array, density_model: str) -> Array:
    """The table's abscissa: geopotential height [m'] (US76) or the altitude [m]."""
    if density_model == "tawhiri":
        return alt_m
    return EARTH_RADIUS_US76_M * alt_m / (EARTH_RADIUS_US76_M + alt_m)


@functools.cache
def _factor_table(density_model: str, x64: bool) -> np.ndarray:
    h = _FACTOR_H0_M[density_model] + FACTOR_DZ_M * np.arange(_FACTOR_N)
    with jax.ensure_compile_time_eval():  # constants, even when first called in a trace
        z = jnp.asarray(h) if density_model == "tawhiri" else geometric_height(h)
        return np.asarray(descent_factor(z, density_model), np.float64)


def descent_rate(descent_rate_sl_m_s: Array, alt_m: Array, density_model: str = "us76") -> Array:
    """Descent speed [m/s] at ``alt_m`` [m]: the sea-level rate times
    :func:`descent_factor`, linearly interpolated in its 50 m table."""
    alt = jnp.asarray(alt_m)
    dtype = jnp.result_type(alt.dtype, jnp.float32)
    table = jnp.asarray(
        _factor_table(density_model, bool(jax.config.read("jax_enable_x64"))), dtype
    )
    h = _factor_coordinate(alt, density_model)
    f = (h - _FACTOR_H0_M[density_model]) * (1.0 / FACTOR_DZ_M)
    f = jnp.clip(f, 0.0, float(_FACTOR_N - 1))
    i0 = jnp.minimum(jnp.floor(f), float(_FACTOR_N - 2))
    w = f - i0
    i = i0.astype(jnp.int32)
    return descent_rate_sl_m_s * (table[i] + w * (table[i + 1] - table[i]))


def _phis(z: Array) -> tuple[Array, Array]:
    """``(phi1(z), phi2(z))`` sharing one ``expm1`` (series near 0, finite gradients)."""
    small = jnp.abs(z) < 1e-3
    zs = jnp.where(small, 1.0, z)
    e = jnp.expm1(zs)
    p1 = jnp.where(small, 1.0 + z / 2.0 + z * z / 6.0, e / zs)
    p2 = jnp.where(small, 0.5 + z / 6.0 + z * z / 24.0, (e - zs) / (zs * zs))
    return p1, p2


def wind_time(params: Params, t_s: Array) -> Array:
    return params.launch_time_s + t_s


def start_vz(params: Params, env: Env) -> Array:
    """Vertical speed [m/s] at the start point (physics mode): the steady rate there.

    A released balloon reaches its terminal ascent rate within seconds (drag time
    constant ~2 s), so the flight starts there rather than at rest: starting at rest
    would linearise the quadratic drag at zero speed and overshoot on long steps
    (:meth:`habjax.balloon.Balloon.ascent_rate`). Descent starts at the parachute's
    terminal speed, float at 0.
    """
    v = params.vehicle
    assert isinstance(v, FreeBalloon)
    lat, lon, alt = params.launch_lat_deg, params.launch_lon_deg, params.launch_alt_m
    ws = env.wind(wind_time(params, jnp.zeros_like(alt)), lat, lon, alt, params.member)
    air = air_properties(ws.temperature, ws.pressure)
    g = gravity(alt)
    up = v.balloon.ascent_rate(v.payload_mass_kg, air, g)
    cda = parachute.cda_at_altitude(v.parachute.cda_m2, alt, v.parachute.cda_slope)
    down = -parachute.terminal_velocity(v.payload_mass_kg, air.density, cda, g)
    phase = params.start_phase
    return jnp.where(phase == ASCENT, up, jnp.where(phase == DESCENT, down, 0.0))


def _vertical_rate(params: Params, phase: Array, alt_m: Array, cfg: Config) -> Array:
    """Vertical speed [m/s] of a constant-rate vehicle in ``phase`` at ``alt_m``."""
    v = params.vehicle
    if isinstance(v, FloatRates):
        return jnp.where(phase == ASCENT, v.ascent_rate_m_s, 0.0)
    assert isinstance(v, Rates)
    return jnp.where(
        phase == ASCENT,
        v.ascent_rate_m_s,
        jnp.where(
            phase == FLOAT,
            0.0,
            -descent_rate(v.descent_rate_sl_m_s, alt_m, cfg.density_model),
        ),
    )


#: Offset of the two Gauss-Legendre nodes from the step's midpoint, in steps [-].
GAUSS_OFFSET = 0.5 / float(np.sqrt(3.0))


def constant_rate_motion(
    state: State, params: Params, env: Env, cfg: Config, dt: float | Array
) -> tuple[Array, Array, Array]:
    """ENU displacement, end velocity and inside-flag of a constant-rate step.

    The horizontal displacement is ``dt`` times the wind along the step: at the midpoint
    predictor (the position half a step ahead along the previous step's velocity) or,
    in the ascent with :attr:`Config.ascent_dt_s` set, the mean of the winds at the two
    Gauss-Legendre nodes ``1/2 -+ 1/(2 sqrt 3)`` of the step (fourth order where the
    wind is smooth; two lookups per step, as two midpoint steps of half the length, so
    the longer climb step samples the profile as densely as ``dt_s`` does). The
    vertical motion of the climb is exact (a constant rate); the descent rate is taken
    at the predicted midpoint altitude. Other phases keep the midpoint rule (both nodes
    on the midpoint: the same arithmetic).
    """
    dtype = state.alt_m.dtype
    vz_now = _vertical_rate(params, state.phase, state.alt_m, cfg)

    def wind_at(c: float | Array) -> tuple[Array, Array, Array, Array]:
        """Wind [m/s] and inside-flag at the fraction ``c`` of the step, and the
        predicted altitude [m] there."""
        h = c * dt
        alt_c = state.alt_m + h * vz_now
        pred = jnp.stack([h * state.vel_m_s[0], h * state.vel_m_s[1], h * vz_now])
        lat_c, lon_c, _ = displace(
            state.lat_deg, state.lon_deg, state.alt_m, pred, earth=cfg.earth_model
        )
        u, v, inside = env.wind.uv(
            wind_time(params, state.t_s + h), lat_c, lon_c, alt_c, params.member
        )
        return u, v, inside, alt_c

    if cfg.ascent_dt_s is None:
        u, v, inside, alt_mid = wind_at(0.5)
    else:
        g = jnp.where(state.phase == ASCENT, GAUSS_OFFSET, 0.0).astype(dtype)
        ua, va, ia, _ = wind_at(0.5 - g)
        ub, vb, ib, _ = wind_at(0.5 + g)
        u, v, inside = 0.5 * (ua + ub), 0.5 * (va + vb), ia & ib
        alt_mid = state.alt_m + (0.5 * dt) * vz_now
    u = u + state.wind_err_m_s[0]
    v = v + state.wind_err_m_s[1]
    vz = _vertical_rate(params, state.phase, alt_mid, cfg)
    vel = jnp.stack([u, v, vz]).astype(dtype)
    return dt * vel, vel, inside


SUBSTEP_S = 2.5  # longest first velocity sub-step of the physics mode [s]
SUBSTEP_GROWTH = 3.0  # each further sub-step this many times the last [-]
SPEED_FLOOR_M_S = 0.5  # below this the drag rate is not scaled with speed [m/s]
Q_FLOOR = 0.25  # least along-speed drag rate, in units of lam (1 + q >= Q_FLOOR) [-]


def substeps(dt: float) -> tuple[float, ...]:
    """Velocity sub-step lengths [s] of a physics step of ``dt`` [s]: a geometric series.

    The drag law is re-linearised at each sub-step's start speed. Where the member is at
    its terminal speed (all but a few steps of a flight) one exponential-Euler step of any
    length is exact; the sub-steps serve the transient after burst, where the payload
    falls from ~0 to ~40 m/s within its relaxation time ``v_t / g`` (1-4 s): linearised
    at the start speed the drag rate is ~10x too small, and a single 30 s step
    overshoots to ~130 m/s. A first sub-step of at most :data:`SUBSTEP_S` resolves
    that, and since each re-linearised step is a Newton step toward the terminal speed
    (the error falls quadratically), the later sub-steps may grow by
    :data:`SUBSTEP_GROWTH` each: dt 10 s -> 2.5 + 7.5 s, dt 30 s -> 2.3 + 6.9 + 20.8 s
    (uniform 2.5 s sub-steps: 4 and 12; the real-GFS landing differs by under 10 m,
    ``tests/test_engine.py``).
    """
    n = 1
    while dt > SUBSTEP_S * sum(SUBSTEP_GROWTH**i for i in range(n)) * (1.0 + 1e-9):
        n += 1
    w = [SUBSTEP_GROWTH**i for i in range(n)]
    return tuple(dt * x / sum(w) for x in w)


def _exp_euler(
    vr: Array, f: Array, lam: Array, speed: Array, h: float | Array, q: Array
) -> tuple[Array, Array]:
    """Exponential Euler step of ``dv/dt = a - lam(v) v`` linearised at ``v``.

    With ``lam`` going as ``|v|^q`` (``q = dln(Cd Re)/dln|v|``: 1 for a constant Cd, 0 in
    Stokes flow, below 1 through a drag crisis), the drag's Jacobian is
    ``lam (I + q r r^T)``: rate ``(1 + q) lam`` along ``v``, ``lam`` across it, both exact in
    closed form. Returns the new velocity and the displacement ``int v dt`` over ``h``.
    """
    r_hat = vr / jnp.maximum(speed, 1e-12)
    f_par = jnp.dot(r_hat, f) * r_hat
    f_perp = f - f_par
    (p1_par, p2_par), (p1_perp, p2_perp) = _phis(-(1.0 + q) * lam * h), _phis(-lam * h)
    vr1 = vr + h * (p1_par * f_par + p1_perp * f_perp)
    disp = h * vr + h * h * (p2_par * f_par + p2_perp * f_perp)
    return vr1, disp


def _drag_relax(
    vr0: Array, a_ext: Array, lam0: Array, speed0: Array, hs: tuple[float | Array, ...], q: Array
) -> tuple[Array, Array]:
    """Relative velocity and displacement after the sub-steps ``hs`` [s] (their sum is
    the step) under drag and ``a_ext``.

    Sub-steps (:func:`substeps`) re-scale the drag rate with the speed as
    ``lam = lam0 (|v| / |v0|)^q`` (``q`` from the step start: 1 is quadratic drag), so a
    body that speeds up or slows down a lot within a long step (a payload just after
    burst) does so at the right rate, and a balloon whose Cd(Re) falls with speed (the
    drag crisis) settles at its terminal speed within the step instead of lagging it by
    several steps. The sub-steps need no new wind or Cd evaluation.
    """
    log_s0 = jnp.log(jnp.maximum(speed0, SPEED_FLOOR_M_S))
    vr, speed, lam = vr0, speed0, lam0
    disp = jnp.zeros_like(vr0)
    for i, h in enumerate(hs):
        if i > 0:
            speed = safe_norm(vr)
            log_s = jnp.log(jnp.maximum(speed, SPEED_FLOOR_M_S))
            lam = lam0 * jnp.exp(q * (log_s - log_s0))
        vr, d = _exp_euler(vr, a_ext - lam * vr, lam, speed, h, q)
        disp = disp + d
    return vr, disp


def physics_motion(
    state: State, params: Params, env: Env, cfg: Config, dt: float | Array, noise: Array
) -> tuple[Array, Array, Array, Array, Array, tuple[Array, Array]]:
    """Physics-mode step: ENU displacement, end velocity, air velocity of the step (wind
    + error + gust, constant over it), gust, inside, (D0, D1).

    ``dt`` [s]: ``cfg.dt_s``, or a per-member array (the longer stratosphere step,
    :attr:`habjax.state.Config.stratosphere_step_factor`): then the sub-steps of ``cfg.dt_s``
    are scaled to it (the same count; the ascent has no transient to resolve).

    D0 and D1 are the balloon diameter at the start and end altitude of the step (for
    the burst event), from the midpoint air extrapolated hydrostatically.
    """
    dtype = state.alt_m.dtype
    half = 0.5 * dt
    ascending = state.phase == ASCENT
    pred = half * state.vel_m_s
    lat_mid, lon_mid, alt_mid = displace(
        state.lat_deg, state.lon_deg, state.alt_m, pred, earth=cfg.earth_model
    )
    ws = env.wind(wind_time(params, state.t_s + half), lat_mid, lon_mid, alt_mid, params.member)
    air = air_properties(ws.temperature, ws.pressure)
    rho, mu = air.density, air.viscosity
    wind = jnp.stack(
        [ws.u + state.wind_err_m_s[0], ws.v + state.wind_err_m_s[1], jnp.zeros_like(ws.u)]
    )
    wind = wind + state.gust_m_s
    # The relative velocity carries over from the last step (against the air it moved
    # in then), not v - wind(mid): the air changes along the path (shear: ~0.5 m/s per
    # 10 s step in a jet), and restarting each step from the ground velocity would
    # add a transient horizontal air speed of shear x dz that feeds the drag's |v_r|
    # (9 s early burst, 380 m at dt 10 s). The member follows the air's change at once
    # (its drag time ~1 s is far below the air's time scales along the path).
    vr0 = state.vel_m_s - state.air_m_s
    speed = safe_norm(vr0)

    # Balloon (ascent) or payload under parachute (descent).
    veh = params.vehicle
    assert isinstance(veh, FreeBalloon)
    bal, chute = veh.balloon, veh.parachute
    volume = bal.volume(air.temperature, air.pressure)
    diameter = bmod.volume_diameter(volume)
    mass = jnp.where(ascending, bal.total_mass(veh.payload_mass_kg), veh.payload_mass_kg)
    re = drag.reynolds_number(speed, diameter, rho, mu)
    mach = drag.mach_number(speed, air.speed_of_sound)
    # Cd Re and its log-slope in speed (Re and Ma both scale with |v|): one forward-mode
    # pass through the drag law.
    cd_re_of = lambda e: jnp.log(bal.drag.cd_re(re * jnp.exp(e), mach * jnp.exp(e)))
    log_cd_re, q_balloon = jax.jvp(cd_re_of, (jnp.zeros_like(re),), (jnp.ones_like(re),))
    c_balloon = drag.drag_rate(mu, diameter, jnp.exp(log_cd_re))
    # Along-speed rate (1 + q) lam kept positive should a law's crisis be steeper than
    # Cd ~ Re^-2 (none of habjax's laws is: the fitted one's steepest is ~Re^-1).
    q = jnp.where(ascending, jnp.maximum(q_balloon, Q_FLOOR - 1.0), 1.0)
    t_since_burst = jnp.maximum(state.t_s + half - state.events.burst_t_s, 0.0)
    t_since_burst = jnp.where(jnp.isnan(t_since_burst), 0.0, t_since_burst)
    c_chute = drag.cda_drag_rate(rho, chute.cda(alt_mid, t_since_burst), speed)
    c = jnp.where(ascending, c_balloon, c_chute)
    if cfg.ground_effect:
        size = jnp.where(ascending, diameter, chute.size_m())
        height = state.alt_m - env.ground(params, state.lat_deg, state.lon_deg)
        c = c * fmod.ground_effect_factor(height, size, enabled=True)
    m_eff = mass
    if cfg.added_mass:
        m_eff = mass + jnp.where(ascending, fmod.added_mass(rho, volume), 0.0)
    g = gravity(alt_mid)
    buoy = jnp.where(ascending, fmod.buoyancy_force(rho, volume, g), 0.0)
    a_ext = (buoy + fmod.gravity_force(mass, alt_mid)) / m_eff
    if cfg.coriolis:
        a_ext = a_ext + fmod.coriolis_acceleration(state.vel_m_s, lat_mid) * (mass / m_eff)
    if cfg.magnus:
        radius = 0.5 * jnp.where(ascending, diameter, chute.size_m())
        a_ext = a_ext + fmod.magnus_force(rho, radius, vr0, veh.spin_rad_s) / m_eff

    hs: tuple[float | Array, ...] = substeps(cfg.dt_s)
    if not isinstance(dt, float):
        hs = tuple(h * (dt / cfg.dt_s) for h in hs)
    vr1, disp_rel = _drag_relax(vr0, a_ext, c / m_eff, speed, hs, q)
    disp = dt * wind + disp_rel
    vel1 = vr1 + wind
    # Floating: carried by the (perturbed) wind at constant altitude.
    floating = state.phase == FLOAT
    wind_flat = wind * jnp.array([1.0, 1.0, 0.0], dtype)
    disp = jnp.where(floating, dt * wind_flat, disp)
    vel1 = jnp.where(floating, wind_flat, vel1).astype(dtype)

    gust1 = state.gust_m_s
    if cfg.turbulence:
        gust1 = turbulence.dryden_update(
            state.gust_m_s, noise[:3], dt, alt_mid, safe_norm(vr1), params.turbulence_intensity
        ).astype(dtype)

    # Diameter at the start and end altitudes: the volume goes as 1/p and p is
    # hydrostatic about the midpoint air, so D = D_mid exp(g dz / (3 R T)).
    inv_scale = G0_M_S2 / (3.0 * R_AIR_J_KG_K * air.temperature)
    d0 = diameter * jnp.exp(inv_scale * (state.alt_m - alt_mid))
    d1 = diameter * jnp.exp(inv_scale * (state.alt_m + disp[2] - alt_mid))
    return disp.astype(dtype), vel1, wind.astype(dtype), gust1, ws.inside, (d0, d1)
