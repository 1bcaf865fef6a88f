"""Stages and terminators: a flight may start in any stage (ascent at any altitude, float,
descent = "burst now"); start phase, float stop and flight-time bound are runtime values;
the flight-time bound follows from the flight (issue 14, item 2)."""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import PHYS, T0, T0_S, sim
from scipy import integrate as spi

from habjax import balloon as bmod
from habjax.atmosphere import air_properties, gravity, standard_atmosphere
from habjax.geodesy import radii_m
from habjax.integrate import initial_state, run_steps, simulate
from habjax.prediction import Flight, Launch, build, predict
from habjax.state import ASCENT, DESCENT, FLOAT, LANDED
from habjax.winds.analytic import ConstantWind


def _descent_speed(v0: float, z: float) -> float:
    """Tawhiri's standard descent, US76: v0 sqrt(rho0 / rho(z)) [m/s]."""
    return v0 * math.sqrt(1.225 / float(standard_atmosphere(np.float64(z)).density))


def _descent_closed_form(lat0: float, z0: float, z1: float, u: float, v0: float):
    """Constant eastward wind u from z0 down to z1: time [s] and longitude advance [deg]."""
    t, _ = spi.quad(lambda z: 1.0 / _descent_speed(v0, z), z1, z0, limit=200, epsabs=1e-6)
    _, n = radii_m(jnp.asarray(lat0))
    a, _ = spi.quad(lambda z: 1.0 / ((float(n) + z) * _descent_speed(v0, z)), z1, z0, limit=200)
    return t, math.degrees(u * a / math.cos(math.radians(lat0)))


def test_start_in_descent_at_15_km_lands_where_the_analytic_descent_does():
    """ "Burst now" at 15 km in a 12 m/s westerly: the landing is the closed-form
    descent-only landing (Tawhiri's descent law in US76 air); the burst is the start."""
    la = Launch(40.0, 10.0, 15000.0, T0, phase="descent")
    fl = Flight(descent_rate_m_s=6.0)
    p = predict(la, fl, ConstantWind(12.0, 0.0), dt_s=5.0, save_every=0)
    t, dlon = _descent_closed_form(40.0, 15000.0, 0.0, 12.0, 6.0)
    assert p.flags["landed"] and p.flags["burst"] and not p.flags["burst_failed"]
    assert p.burst["time_s"] == 0.0 and p.burst["altitude"] == pytest.approx(15000.0)
    assert p.landing["altitude"] == pytest.approx(0.0, abs=1e-6)  # ground: sea level
    assert p.landing["time_s"] == pytest.approx(t, abs=2.0)
    assert p.landing["longitude"] == pytest.approx(10.0 + dlon, abs=2e-4)  # ~17 m
    assert p.landing["latitude"] == pytest.approx(40.0, abs=1e-9)


def test_start_in_descent_physics_falls_at_terminal_speed():
    la = Launch(45.0, 5.0, 15000.0, T0, phase="descent")
    b = build(la, PHYS, ConstantWind(0.0, 0.0), dt_s=2.0, save_every=1)
    s0 = initial_state(b.params, b.env, b.cfg)
    atm = standard_atmosphere(np.float64(15000.0))
    chute = b.params.vehicle.parachute
    cda = float(chute.cda_m2) * math.exp(float(chute.cda_slope) * 1.5)
    v_term = math.sqrt(2.0 * 2.0 * float(gravity(15000.0)) / (float(atm.density) * cda))
    assert float(s0.vel_m_s[2]) == pytest.approx(-v_term, rel=1e-9)
    assert int(s0.phase) == DESCENT
    res = sim(b.params, b.env, b.cfg)
    assert bool(res.landed) and float(res.burst_alt_m) == pytest.approx(15000.0)
    assert float(res.max_alt_m) == pytest.approx(15000.0)  # never went up


def test_start_floating_then_descending():
    """Standard profile picked up floating at 20 km: float (vertical speed 0) to the stop
    time, then the descent from there (the cut-down is recorded as the burst)."""
    la = Launch(40.0, 10.0, 20000.0, T0, phase="float")
    fl = Flight(descent_rate_m_s=5.0, stop_time=T0_S + 3600.0)
    p = predict(la, fl, ConstantWind(10.0, 0.0), dt_s=10.0, save_every=0)
    _, n = radii_m(jnp.asarray(40.0))
    coslat = math.cos(math.radians(40.0))
    dlon_float = math.degrees(10.0 * 3600.0 / ((float(n) + 20000.0) * coslat))
    t_down, dlon_down = _descent_closed_form(40.0, 20000.0, 0.0, 10.0, 5.0)
    assert p.burst["time_s"] == pytest.approx(3600.0, abs=1e-6)
    assert p.burst["altitude"] == pytest.approx(20000.0, abs=1e-6)
    assert p.burst["longitude"] == pytest.approx(10.0 + dlon_float, abs=1e-6)
    assert p.flags["landed"]
    assert p.landing["time_s"] == pytest.approx(3600.0 + t_down, abs=2.0)
    assert p.landing["longitude"] == pytest.approx(10.0 + dlon_float + dlon_down, abs=2e-4)


def test_start_floating_float_profile_ends_at_stop_and_physics_floats_level():
    la = Launch(40.0, 10.0, 18000.0, T0, phase="float")
    fl = Flight(profile="float", float_altitude_m=20000.0, stop_time=T0_S + 1800.0)
    p = predict(la, fl, ConstantWind(10.0, 0.0), dt_s=20.0)
    assert p.flags["ended"] and not p.flags["landed"] and p.burst is None
    assert p.landing["time_s"] == pytest.approx(1800.0, abs=1e-6)
    assert p.landing["altitude"] == pytest.approx(18000.0, abs=1e-6)
    # Physics vehicle floating: level at its altitude until the stop, then it descends.
    fl = dataclasses.replace(PHYS, stop_time=T0_S + 1800.0)
    b = build(la, fl, ConstantWind(10.0, 0.0), dt_s=5.0, save_every=1)
    res = sim(b.params, b.env, b.cfg)
    t = np.asarray(res.trajectory["t_s"])
    z = np.asarray(res.trajectory["alt_m"])
    before = t < 1800.0
    assert np.all(z[before] == 18000.0)
    assert float(res.burst_t_s) == pytest.approx(1800.0, abs=1e-6)
    assert bool(res.landed) and float(res.max_alt_m) == 18000.0


def test_start_ascending_at_12_km():
    """Standard: burst after (30 - 12) km / 5 m/s; physics: starts at the balloon's steady
    ascent rate at 12 km and bursts at its catalogue diameter."""
    la = Launch(40.0, 10.0, 12000.0, T0, phase="ascent")
    p = predict(la, Flight(ascent_rate_m_s=5.0), ConstantWind(8.0, 0.0), dt_s=10.0)
    assert p.burst["time_s"] == pytest.approx(3600.0, abs=1e-6)
    assert p.burst["altitude"] == pytest.approx(30000.0, abs=1e-6)
    t_down, _ = _descent_closed_form(40.0, 30000.0, 0.0, 8.0, 5.0)
    assert p.landing["time_s"] == pytest.approx(3600.0 + t_down, abs=2.0)
    b = build(la, PHYS, ConstantWind(0.0, 0.0), dt_s=2.0)
    s0 = initial_state(b.params, b.env, b.cfg)
    ws = b.env.wind(b.params.launch_time_s, 40.0, 10.0, 12000.0)
    air = air_properties(ws.temperature, ws.pressure)
    v = b.params.vehicle
    want = v.balloon.ascent_rate(v.payload_mass_kg, air, gravity(12000.0))
    assert float(s0.vel_m_s[2]) == pytest.approx(float(want), rel=1e-12)
    assert 3.0 < float(want) < 12.0
    res = sim(b.params, b.env, b.cfg)
    z_burst = bmod.burst_altitude(b.info["gas_moles"], 9.44)
    assert float(res.burst_alt_m) == pytest.approx(z_burst, abs=30.0)
    assert bool(res.landed)


def test_start_phase_stop_time_and_bound_do_not_recompile():
    traces = []

    @eqx.filter_jit
    def f(params, env, cfg):
        traces.append(1)
        return simulate(params, env, cfg)

    wind = ConstantWind(5.0, 0.0)
    cases = [
        (Launch(40.0, 10.0, 0.0, T0), Flight()),
        (Launch(40.0, 10.0, 15000.0, T0, phase="descent"), Flight()),
        (Launch(40.0, 10.0, 20000.0, T0, phase="float"), Flight(stop_time=T0_S + 600.0)),
        (Launch(40.0, 10.0, 20000.0, T0, phase="float"), Flight(stop_time=T0_S + 5400.0)),
        (Launch(40.0, 10.0, 9000.0, T0, phase="ascent"), Flight(descent_rate_m_s=3.0)),
    ]
    ends = []
    for la, fl in cases:
        b = build(la, fl, wind, dt_s=60.0, max_flight_time_s=7.0 * 3600.0 + len(ends))
        assert b.cfg.max_flight_time_s == 8.0 * 3600.0  # one bucket
        ends.append(float(f(b.params, b.env, b.cfg).land_t_s))
    assert len(traces) == 1
    assert len(set(ends)) == len(ends)


def test_slow_descent_is_not_cut_off():
    """A 0.5 m/s (sea-level) descent from 30 km takes ~9 h: past the old fixed 8 h bound.
    The bound now follows from the flight, and the flight lands."""
    fl = Flight(ascent_rate_m_s=5.0, burst_altitude_m=30000.0, descent_rate_m_s=0.5)
    b = build(Launch(40.0, 10.0, 0.0, T0), fl, ConstantWind(3.0, 0.0), dt_s=60.0)
    t_down, _ = _descent_closed_form(40.0, 30000.0, 0.0, 3.0, 0.5)
    assert 6000.0 + t_down > 8.0 * 3600.0
    assert float(b.params.max_flight_time_s) > 6000.0 + t_down
    res = sim(b.params, b.env, b.cfg)
    assert bool(res.landed)
    assert float(res.flight_time_s) == pytest.approx(6000.0 + t_down, abs=60.0)
    # A bound given explicitly is kept: the same flight stops at 3 h, not landed.
    b3 = build(Launch(40.0, 10.0, 0.0, T0), fl, ConstantWind(3.0, 0.0), max_flight_time_s=10800.0)
    r3 = sim(b3.params, b3.env, b3.cfg)
    assert not bool(r3.landed) and float(r3.flight_time_s) == pytest.approx(10800.0)


def test_run_steps_is_the_engine_loop():
    b = build(Launch(40.0, 10.0, 0.0, T0), PHYS, ConstantWind(4.0, 1.0), dt_s=10.0, save_every=1)
    res = sim(b.params, b.env, b.cfg)
    s0 = initial_state(b.params, b.env, b.cfg)
    final, traj = eqx.filter_jit(run_steps)(s0, b.params, b.env, b.cfg, 50)
    # The same step in two compiled programs: equal to the last bits XLA may fuse apart.
    np.testing.assert_allclose(
        np.asarray(traj["alt_m"]), np.asarray(res.trajectory["alt_m"][:51]), rtol=1e-13
    )
    assert traj["vz_m_s"].shape == (51,) and float(final.t_s) == pytest.approx(500.0)
    # From an observed state: 8 km, ascending at 4 m/s, 1000 s after launch.
    obs = dataclasses.replace(s0, t_s=jnp.asarray(1000.0), alt_m=jnp.asarray(8000.0))
    obs = dataclasses.replace(obs, vel_m_s=obs.vel_m_s.at[2].set(4.0))
    _, tr = run_steps(obs, b.params, b.env, b.cfg, 30)
    assert np.all(np.diff(np.asarray(tr["alt_m"])) > 0) and int(tr["phase"][-1]) == ASCENT


@pytest.mark.parametrize(
    ("launch", "flight", "match"),
    [
        (dict(altitude_m=15000.0), {}, "launch altitude"),  # "launch": a ground site
        (dict(altitude_m=61000.0, phase="descent"), {}, "launch altitude"),
        (dict(phase="drifting"), {}, "launch phase"),
        (dict(altitude_m=20000.0, phase="float"), {}, "stop time"),
        (
            dict(altitude_m=20000.0, phase="descent"),
            dict(profile="float", float_altitude_m=25000.0, stop_time=T0_S + 60.0),
            "launch phase",
        ),
        (dict(altitude_m=31000.0, phase="ascent"), {}, "burst altitude"),
        # From the ground (assemble.check_profile, the one home of these checks):
        (dict(altitude_m=1000.0), dict(burst_altitude_m=500.0), "burst altitude"),
        (
            dict(altitude_m=1000.0),
            dict(profile="float", float_altitude_m=500.0, stop_time=T0_S + 86400.0),
            "float altitude",
        ),
        ({}, dict(profile="float", float_altitude_m=25000.0, stop_time=T0_S + 60.0), "stop time"),
        ({}, dict(balloon_cd=0.3), "balloon cd"),  # a constant Cd is chosen explicitly
        ({}, dict(balloon_cd_model="cusf"), "balloon cd model"),
    ],
)
def test_bad_start_raises_value_error(launch, flight, match):
    with pytest.raises(ValueError, match=match):
        la = Launch(**({"latitude_deg": 45.0, "longitude_deg": 0.0, "time": T0} | launch))
        build(la, Flight(**flight), ConstantWind(0, 0))


def test_phase_names_map_to_engine_phases():
    assert Launch(0.0, 0.0).start_phase == ASCENT
    assert Launch(0.0, 0.0, 100.0, phase="ascent").start_phase == ASCENT
    assert Launch(0.0, 0.0, 100.0, phase="float").start_phase == FLOAT
    assert Launch(0.0, 0.0, 100.0, phase="descent").start_phase == DESCENT
    assert LANDED not in (ASCENT, FLOAT, DESCENT)
    assert jax.numpy.asarray(0).dtype is not None
