"""The flight engine: physics against hand calculations, convergence, events, vmap,
determinism, recompilation, gradients and bad input (issue: flight simulator)."""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import PHYS, SHARED_DATA, T0, require_path, sim
from scipy import integrate as spi

import habjax
from habjax import balloon as bmod
from habjax import drag
from habjax.atmosphere import G0_M_S2, standard_atmosphere
from habjax.geodesy import radii_m
from habjax.integrate import R_UNIVERSAL_J_MOL_K, simulate
from habjax.prediction import Flight, Launch, build
from habjax.state import DESCENT, LANDED
from habjax.winds.analytic import ConstantWind, SeedProfileWind


@pytest.fixture(scope="module")
def gfs():
    from habjax.winds.cusf_dat import read_cusf_dat

    return read_cusf_dat(require_path(SHARED_DATA / "winds" / "gfs-2026050118z"))


def _landing(res) -> np.ndarray:
    return np.array([float(res.land_lat_deg), float(res.land_lon_deg)])


def _dist_m(a: np.ndarray, b: np.ndarray) -> float:
    m, n = radii_m(jnp.asarray(a[0]))
    dn = math.radians(a[0] - b[0]) * float(m)
    de = math.radians(a[1] - b[1]) * float(n) * math.cos(math.radians(a[0]))
    return math.hypot(dn, de)


@pytest.mark.parametrize(("model", "balloon_cd"), [("fitted", None), ("constant", 0.27)])
def test_physics_ascent_rate_matches_free_lift_balance(model, balloon_cd):
    """Steady ascent near the ground: free lift g = 0.5 rho Cd A v^2 (by hand), for the
    fitted Cd(Re) (default) and a constant Cd."""
    fl = dataclasses.replace(PHYS, balloon_cd_model=model, balloon_cd=balloon_cd)
    b = build(Launch(45.0, 5.0, 0.0, T0), fl, ConstantWind(0.0, 0.0), dt_s=1.0, save_every=1)
    law = b.params.vehicle.balloon.drag
    assert isinstance(law, drag.CrisisCd if balloon_cd is None else drag.ConstantCd)
    res = sim(b.params, b.env, b.cfg)
    t, z = np.asarray(res.trajectory["t_s"]), np.asarray(res.trajectory["alt_m"])
    # Velocity between 60 s and 120 s after launch (transient of a few seconds gone).
    i0, i1 = np.searchsorted(t, 60.0), np.searchsorted(t, 120.0)
    v_sim = (z[i1] - z[i0]) / (t[i1] - t[i0])
    z_mid = 0.5 * (z[i0] + z[i1])
    atm = standard_atmosphere(np.float64(z_mid))
    n = b.info["gas_moles"]
    volume = n * R_UNIVERSAL_J_MOL_K * float(atm.temperature) / float(atm.pressure)
    area = math.pi * (0.75 * volume / math.pi) ** (2.0 / 3.0)
    diameter = (6.0 * volume / math.pi) ** (1.0 / 3.0)
    m_gas = n * bmod.GASES["helium"]
    g = G0_M_S2 * (6356766.0 / (6356766.0 + z_mid)) ** 2
    f_net = (float(atm.density) * volume - (2.0 + 1.5 + m_gas)) * g
    if balloon_cd is None:  # Cd at the simulated Reynolds number, from the fitted curve
        re = float(atm.density) * v_sim * diameter / float(atm.viscosity)
        cd = float(drag.crisis_cd(re, *drag.BALLOON_CD_FITTED))
    else:
        cd = balloon_cd
    v_hand = math.sqrt(2.0 * f_net / (float(atm.density) * cd * area))
    assert v_sim == pytest.approx(v_hand, rel=5e-3)
    assert 3.0 < v_hand < 10.0


def test_physics_burst_at_catalogue_diameter_and_terminal_descent():
    b = build(Launch(45.0, 5.0, 0.0, T0), PHYS, ConstantWind(0.0, 0.0), dt_s=2.0, save_every=1)
    res = sim(b.params, b.env, b.cfg)
    assert bool(res.burst) and bool(res.landed)
    atm = standard_atmosphere(res.burst_alt_m)
    v = b.info["gas_moles"] * R_UNIVERSAL_J_MOL_K * float(atm.temperature) / float(atm.pressure)
    d = (6.0 * v / math.pi) ** (1.0 / 3.0)
    assert d == pytest.approx(bmod.balloon_spec("k1500").burst_diameter_m, rel=5e-3)
    # Burst altitude agrees with the burst calculator's (same gas, same atmosphere).
    z_calc = bmod.burst_altitude(b.info["gas_moles"], 9.44)
    assert float(res.burst_alt_m) == pytest.approx(z_calc, abs=30.0)
    # Under the parachute, the descent speed at ~1 km is the terminal velocity there.
    t, z = np.asarray(res.trajectory["t_s"]), np.asarray(res.trajectory["alt_m"])
    ph = np.asarray(res.trajectory["phase"])
    sel = np.where((ph == DESCENT) & (z < 1500.0) & (z > 500.0))[0]
    v_sim = -(z[sel[-1]] - z[sel[0]]) / (t[sel[-1]] - t[sel[0]])
    z_mid = 0.5 * (z[sel[0]] + z[sel[-1]])
    rho = float(standard_atmosphere(np.float64(z_mid)).density)
    # CdA at that altitude: the fitted fall with altitude, exp(k z / 10 km).
    slope = float(b.params.vehicle.parachute.cda_slope)
    cda = b.info["parachute_cda_m2"] * math.exp(slope * z_mid / 1e4)
    v_term = math.sqrt(2.0 * 2.0 * G0_M_S2 / (rho * cda))
    assert v_sim == pytest.approx(v_term, rel=5e-3)


def _closed_form_landing(lat0, lon0, u, rate, burst, v0, dt_rel=0.0):
    """Constant eastward wind u: lon advances by u dt / ((N + h) cos lat)."""
    t_up = burst / rate
    rho0 = 1.225

    def speed_down(z):
        return v0 * math.sqrt(rho0 / float(standard_atmosphere(np.float64(z)).density))

    t_down, _ = spi.quad(lambda z: 1.0 / speed_down(z), 0.0, burst, limit=200, epsabs=1e-6)
    _, n = radii_m(jnp.asarray(lat0))
    coslat = math.cos(math.radians(lat0))
    # Ascent: h = rate t; descent: dt = dz / speed.
    a_up, _ = spi.quad(lambda t: 1.0 / (float(n) + rate * t), 0.0, t_up)
    a_dn, _ = spi.quad(lambda z: 1.0 / ((float(n) + z) * speed_down(z)), 0.0, burst, limit=200)
    lon = lon0 + math.degrees(u * (a_up + a_dn) / coslat)
    return lat0, lon, t_up + t_down


def test_constant_rate_constant_wind_closed_form():
    la = Launch(40.0, 10.0, 0.0, T0)
    fl = Flight(ascent_rate_m_s=5.0, burst_altitude_m=30000.0, descent_rate_m_s=6.0)
    lat, lon, t_total = _closed_form_landing(40.0, 10.0, 12.0, 5.0, 30000.0, 6.0)
    p = habjax.predict(la, fl, ConstantWind(12.0, 0.0), dt_s=5.0, save_every=0)
    assert p.landing["latitude"] == pytest.approx(lat, abs=1e-9)
    assert p.landing["longitude"] == pytest.approx(lon, abs=2e-4)  # ~17 m
    assert p.landing["time_s"] == pytest.approx(t_total, abs=2.0)
    assert p.burst["time_s"] == pytest.approx(6000.0, abs=1e-6)
    assert p.burst["altitude"] == pytest.approx(30000.0, abs=1e-6)


def test_burst_on_the_last_step_is_recorded():
    """A burst on the step that reaches the flight-time bound, the last of a block of 16:
    no later step runs, so the event is recorded from the final state
    (integrate.record_events in the result)."""
    fl = Flight(ascent_rate_m_s=5.0, burst_altitude_m=4800.0, descent_rate_m_s=6.0)
    p = habjax.predict(
        Launch(40.0, 10.0, 0.0, T0),
        fl,
        ConstantWind(12.0, 0.0),
        dt_s=60.0,
        max_flight_time_s=960.0,
        save_every=0,
    )
    assert p.flags["burst"] and not p.flags["landed"]
    assert p.burst["time_s"] == pytest.approx(960.0, abs=1e-9)
    assert p.burst["altitude"] == pytest.approx(4800.0, abs=1e-9)
    r = p.result  # a member still flying reports its last point as the "land" fields
    last = {
        "time_s": r["land_t_s"],
        "latitude": r["land_lat_deg"],
        "longitude": r["land_lon_deg"],
        "altitude": r["land_alt_m"],
    }
    for k, v in last.items():
        assert p.burst[k] == pytest.approx(float(v), abs=1e-9), k
    east_m = 12.0 * 960.0
    dlon = math.degrees(east_m / (radii_m(40.0)[1] * math.cos(math.radians(40.0))))
    assert p.burst["longitude"] - 10.0 == pytest.approx(dlon, rel=1e-3)


def test_float_profile_stops_at_stop_time():
    la = Launch(40.0, 10.0, 0.0, T0)
    fl = Flight(
        profile="float",
        ascent_rate_m_s=5.0,
        float_altitude_m=20000.0,
        stop_time="2026-05-01T21:00:00Z",
    )
    p = habjax.predict(la, fl, ConstantWind(10.0, 0.0), dt_s=20.0)
    assert p.landing["time_s"] == pytest.approx(3 * 3600.0, abs=1e-6)
    assert p.landing["altitude"] == pytest.approx(20000.0, abs=1e-6)
    assert p.flags["ended"] and not p.flags["landed"] and not p.flags["burst"]
    assert p.burst is None


@pytest.mark.slow
def test_physics_convergence_on_real_gfs(gfs):
    la = Launch(38.0, -77.0, 0.0, T0)
    out, burst_t = {}, {}
    for dt in (30.0, 10.0, 1.0, 0.25):
        # The references (1 s, 0.25 s) at one step throughout; dt 10 and 30 s as built
        # by default: 3 dt steps in the climb above 15 km.
        ref = {"stratosphere_step_factor": 1.0} if dt <= 1.0 else {}
        b = build(la, PHYS, gfs, dt_s=dt, **ref)
        res = sim(b.params, b.env, b.cfg)
        assert bool(res.landed) and not bool(res.left_domain)
        assert np.all(np.isfinite(_landing(res)))
        out[dt] = _landing(res)
        burst_t[dt] = float(res.burst_t_s)
    d_fine = _dist_m(out[1.0], out[0.25])
    d = {dt: _dist_m(out[dt], out[1.0]) for dt in (10.0, 30.0)}
    print(f"landing change dt 1 -> 0.25 s: {d_fine:.1f} m; from dt 1 s: {d}")
    # Measured 0.1 m, 15 m (dt 10 s) and 48 m (dt 30 s, issue 12's goal: 100 m), bursts
    # 0.5 s and 2.7 s from dt 1 s's, with the climb above 15 km in 3 dt steps (one step
    # throughout: 7 m and 44 m, bursts 0.3 s); with the geometric velocity sub-steps
    # (motion.substeps: 2 and 3 of them; a single 30 s one overshoots the payload's fall
    # after burst: 974 m); 2 m and 36 m with uniform 2.5 s sub-steps; before the
    # relative velocity carried across steps and the drag crisis's Cd(Re) slope in the
    # step's Jacobian, 391 m at dt 10 s with a burst 8.9 s early (the jet's shear and
    # the crisis, README physics mode).
    assert d_fine < 2.0
    assert d[10.0] < 25.0
    assert d[30.0] < 70.0
    assert abs(burst_t[10.0] - burst_t[1.0]) < 1.5
    assert abs(burst_t[30.0] - burst_t[1.0]) < 4.0


def _members(params, n, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    rates = params.vehicle.ascent_rate_m_s * (1.0 + 0.1 * jax.random.normal(keys[0], (n,)))
    return jax.vmap(
        lambda r, k: eqx.tree_at(lambda p: (p.vehicle.ascent_rate_m_s, p.key), params, (r, k))
    )(rates, keys)


def test_vmap_equals_loop_and_landed_members_frozen():
    b = build(Launch(52.0, 0.0, 0.0, T0), Flight(), SeedProfileWind(), dt_s=30.0, save_every=4)
    ps = _members(b.params, 5)
    batch = eqx.filter_jit(jax.vmap(simulate, in_axes=(0, None, None)))(ps, b.env, b.cfg)
    for i in range(5):
        one = sim(jax.tree.map(lambda a, i=i: a[i], ps), b.env, b.cfg)
        np.testing.assert_allclose(
            float(one.land_lon_deg), float(batch.land_lon_deg[i]), rtol=1e-12
        )
        np.testing.assert_allclose(
            float(one.flight_time_s), float(batch.flight_time_s[i]), rtol=1e-12
        )
    # After landing, the saved trajectory stays exactly at the landing point.
    ph = np.asarray(batch.trajectory["phase"])
    for i in range(5):
        idx = np.where(ph[i] == LANDED)[0]
        assert idx.size > 1
        lon = np.asarray(batch.trajectory["lon_deg"][i])[idx]
        assert np.all(lon == lon[0])
        assert lon[0] == pytest.approx(float(batch.land_lon_deg[i]), abs=1e-12)


def test_simulate_batch_compacts_and_is_bitwise_vmap():
    """The batch runner finishes its last members in a compacted buffer; every result
    equals ``vmap(simulate)`` bit for bit."""
    from habjax.integrate import _BLOCK_STEPS, COMPACT_FRACTION, simulate_batch

    b = build(Launch(52.0, 0.0, 0.0, T0), Flight(), SeedProfileWind(), dt_s=30.0)
    n = 64
    ps = _members(b.params, n)
    ref = eqx.filter_jit(jax.vmap(simulate, in_axes=(0, None, None)))(ps, b.env, b.cfg)
    got = eqx.filter_jit(simulate_batch)(ps, b.env, b.cfg)
    for x, y in zip(jax.tree.leaves(ref), jax.tree.leaves(got), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert bool(np.all(got.landed))
    # The flights' spread takes the compacted path: at some block boundary a few
    # members (at most N / COMPACT_FRACTION) still fly.
    blocks = np.ceil(np.asarray(got.flight_time_s) / 30.0 / _BLOCK_STEPS)
    still = [int(np.sum(blocks > k)) for k in range(int(blocks.max()))]
    assert any(0 < s <= n // COMPACT_FRACTION for s in still)


def test_simulate_batch_tail_keeps_the_time_bound():
    """Members still flying at the flight-time bound end there in the compacted tail, as
    in ``vmap(simulate)`` (the gated blocks end part-way; the loops' step bound counts
    the steps flown, so it never cuts a flight before its time bound)."""
    from habjax.integrate import COMPACT_FRACTION, simulate_batch

    n = 64
    free = build(Launch(52.0, 0.0, 0.0, T0), Flight(), SeedProfileWind(), dt_s=30.0)
    t = np.sort(
        np.asarray(
            eqx.filter_jit(simulate_batch)(
                _members(free.params, n), free.env, free.cfg
            ).flight_time_s
        )
    )
    bound = float(t[n - n // COMPACT_FRACTION + 2])  # the slowest few (< N/8) hit it
    b = build(
        Launch(52.0, 0.0, 0.0, T0), Flight(), SeedProfileWind(), dt_s=30.0, max_flight_time_s=bound
    )
    ps = _members(b.params, n)
    ref = eqx.filter_jit(jax.vmap(simulate, in_axes=(0, None, None)))(ps, b.env, b.cfg)
    got = eqx.filter_jit(simulate_batch)(ps, b.env, b.cfg)
    cut = ~np.asarray(got.landed)
    assert 0 < cut.sum() < n // COMPACT_FRACTION
    np.testing.assert_allclose(got.flight_time_s, ref.flight_time_s, rtol=0, atol=1e-6)
    assert np.all(np.asarray(got.flight_time_s)[cut] >= bound)
    for name in ("land_lat_deg", "land_lon_deg"):
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=0, atol=1e-9)


def test_simulate_batch_keeps_simulate_s_step_bound():
    """A static step bound (``cfg.max_flight_time_s``) below the slowest member's flight,
    the runtime time bound far above it: ``vmap(simulate)`` cuts that member after its
    last block of steps. The batch runner's gated blocks end part-way, so it counts the
    steps flown and gates each step on that count: the same cut, to the step (counting
    blocks cut it up to a block early; gating on blocks alone, up to a block late)."""
    from habjax.integrate import _BLOCK_STEPS, simulate_batch

    n, dt = 64, 30.0
    b = build(Launch(52.0, 0.0, 0.0, T0), Flight(), SeedProfileWind(), dt_s=dt)
    ps = _members(b.params, n)
    t = np.sort(np.asarray(eqx.filter_jit(simulate_batch)(ps, b.env, b.cfg).flight_time_s))
    steps = _BLOCK_STEPS * int(t[-1] // (_BLOCK_STEPS * dt))  # a block bound below it
    assert t[-2] < steps * dt - dt  # one member is cut, in the compacted tail
    cfg = dataclasses.replace(b.cfg, max_flight_time_s=(steps - 3) * dt)  # n_steps: steps
    assert cfg.n_steps == steps and float(b.params.max_flight_time_s) > t[-1]
    ref = eqx.filter_jit(jax.vmap(simulate, in_axes=(0, None, None)))(ps, b.env, cfg)
    got = eqx.filter_jit(simulate_batch)(ps, b.env, cfg)
    assert np.asarray(ref.landed).sum() == n - 1 == np.asarray(got.landed).sum()
    np.testing.assert_allclose(got.flight_time_s, ref.flight_time_s, rtol=0, atol=1e-6)
    for name in ("land_lat_deg", "land_lon_deg", "land_alt_m"):
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=0, atol=1e-9)


def test_no_recompilation_for_new_values():
    traces = []

    @eqx.filter_jit
    def f(params, env, cfg):
        traces.append(1)
        return simulate(params, env, cfg)

    b1 = build(Launch(52.0, 0.0, 0.0, T0), Flight(), SeedProfileWind(), dt_s=30.0)
    b2 = build(
        Launch(50.0, 3.0, 100.0, T0),
        Flight(ascent_rate_m_s=4.0, burst_altitude_m=25000.0),
        SeedProfileWind(surface_speed_m_s=8.0, direction_from_deg=200.0),
        dt_s=30.0,
    )
    r1 = f(b1.params, b1.env, b1.cfg)
    r2 = f(b2.params, b2.env, b2.cfg)
    assert len(traces) == 1
    assert float(r1.land_lon_deg) != float(r2.land_lon_deg)


def test_determinism_with_turbulence():
    b = build(Launch(45.0, 5.0, 0.0, T0), PHYS, SeedProfileWind(), dt_s=5.0, turbulence=True)
    r1 = sim(b.params, b.env, b.cfg)
    r2 = sim(b.params, b.env, b.cfg)
    assert float(r1.land_lon_deg) == float(r2.land_lon_deg)
    other = dataclasses.replace(b.params, key=jax.random.PRNGKey(7))
    r3 = sim(other, b.env, b.cfg)
    assert float(r3.land_lon_deg) != float(r1.land_lon_deg)


def test_turbulence_intensity_is_a_runtime_leaf():
    """A new Dryden intensity (the seed's 1 light .. 4 severe) flies the same program
    (issue 14: Config keeps only static switches); zero intensity is a gust-free flight,
    and a stronger one moves the landing further from it."""
    traces = []

    @eqx.filter_jit
    def f(params, env, cfg):
        traces.append(1)
        return simulate(params, env, cfg)

    launch = Launch(45.0, 5.0, 0.0, T0)
    runs = {
        i: build(launch, PHYS, SeedProfileWind(), dt_s=5.0, turbulence=True, turbulence_intensity=i)
        for i in (0.0, 1.0, 4.0)
    }
    assert all(b.cfg == runs[1.0].cfg for b in runs.values())
    land = {i: f(b.params, b.env, b.cfg) for i, b in runs.items()}
    assert len(traces) == 1
    calm = build(launch, PHYS, SeedProfileWind(), dt_s=5.0)
    r0 = sim(calm.params, calm.env, calm.cfg)
    off = {
        i: math.hypot(
            float(r.land_lat_deg - r0.land_lat_deg), float(r.land_lon_deg - r0.land_lon_deg)
        )
        for i, r in land.items()
    }
    assert off[0.0] < 1e-9 < off[1.0] < off[4.0]
    with pytest.raises(ValueError, match="turbulence intensity"):
        build(launch, PHYS, SeedProfileWind(), turbulence=True, turbulence_intensity=-1.0)


# The leaves whose landing gradients are checked, by their path in Params.
LEAVES = {
    "balloon_cd": lambda p: p.vehicle.balloon.drag.cd_supercritical,
    "gas_moles": lambda p: p.vehicle.balloon.gas_moles,
    "parachute_cda_m2": lambda p: p.vehicle.parachute.cda_m2,
    "descent_rate_sl_m_s": lambda p: p.vehicle.descent_rate_sl_m_s,
    "ascent_rate_m_s": lambda p: p.vehicle.ascent_rate_m_s,
}


#: The leaves checked per profile. Each profile's leaves share one flight and one set of
#: compiled programs (forward Jacobian, value, reverse gradient): every leaf is still
#: checked against its own central difference and its own reverse-mode derivative.
GRAD_LEAVES = {
    "physics": ("balloon_cd", "gas_moles", "parachute_cda_m2"),
    "standard": ("descent_rate_sl_m_s", "ascent_rate_m_s"),
}


def _land_fn(b, fields):
    def f(x):
        p = b.params
        for i, name in enumerate(fields):
            p = eqx.tree_at(LEAVES[name], p, x[i])
        r = simulate(p, b.env, b.cfg)
        return jnp.stack([r.land_lat_deg, r.land_lon_deg])

    return f


@pytest.mark.parametrize("profile", ["physics", "standard"])
def test_landing_gradients_match_finite_differences(profile):
    wind = SeedProfileWind(surface_speed_m_s=6.0, direction_from_deg=240.0)
    # Ascent 5.1 m/s: the burst falls inside a step, not on a step boundary (a tie
    # where a one-sided derivative is the honest answer and finite differences straddle).
    fl = PHYS if profile == "physics" else Flight(ascent_rate_m_s=5.1)
    b = build(Launch(45.0, 5.0, 0.0, T0), fl, wind, dt_s=10.0 if profile == "physics" else 30.0)
    fields = GRAD_LEAVES[profile]
    f = _land_fn(b, fields)
    x0 = jnp.stack([jnp.asarray(LEAVES[name](b.params), jnp.float64) for name in fields])
    jac = np.asarray(jax.jit(jax.jacfwd(f))(x0))  # (lat, lon) x leaves
    assert jac.shape == (2, len(fields)) and np.all(np.isfinite(jac))
    f_jit = jax.jit(f)
    for i, name in enumerate(fields):
        # A relative step of 1e-5: at 1e-4 the physics flight's parachute CdA difference
        # straddles a kink of the landing point (the difference quotient moves 0.071,
        # 0.073, 0.064, 0.0610, 0.0610 for steps 1e-2 ... 1e-6; forward mode: 0.0610).
        h = 1e-5 * float(x0[i])
        e = jnp.zeros_like(x0).at[i].set(h)
        fd = np.asarray((f_jit(x0 + e) - f_jit(x0 - e)) / (2 * h))
        np.testing.assert_allclose(jac[:, i], fd, rtol=2e-3, atol=1e-9, err_msg=name)
        assert abs(jac[1, i]) > 0, name  # the landing longitude does depend on it
    # Reverse mode needs the fixed-length scan (early_exit=False): same values.
    b_rev = dataclasses.replace(b, cfg=dataclasses.replace(b.cfg, early_exit=False))
    gr = np.asarray(jax.jit(jax.grad(lambda x: _land_fn(b_rev, fields)(x)[1]))(x0))
    np.testing.assert_allclose(gr, jac[1], rtol=1e-6)


def test_poles_and_antimeridian_no_nan():
    fl = Flight(ascent_rate_m_s=5.0, burst_altitude_m=30000.0)
    p = habjax.predict(Launch(89.95, 179.99, 0.0, T0), fl, ConstantWind(30.0, 25.0), dt_s=30.0)
    assert p.flags["landed"]
    assert -90.0 <= p.landing["latitude"] <= 90.0
    assert -180.0 <= p.landing["longitude"] < 180.0
    assert np.all(np.isfinite(p.trajectory["lat_deg"]))
    q = habjax.predict(Launch(10.0, 179.9, 0.0, T0), fl, ConstantWind(20.0, 0.0), dt_s=30.0)
    assert -180.0 < q.landing["longitude"] < -170.0  # crossed the antimeridian eastwards


def test_members_that_leave_the_grid_are_flagged(gfs):
    # Launch near the east edge (294 E = -66) with westerlies: the member leaves the grid.
    p = habjax.predict(Launch(38.0, -66.5, 0.0, T0), Flight(), gfs, dt_s=30.0)
    assert p.flags["left_domain"]
    q = habjax.predict(Launch(38.0, -77.0, 0.0, T0), Flight(), gfs, dt_s=30.0)
    assert not q.flags["left_domain"] and q.flags["landed"]


def test_never_landing_members_reported():
    fl = dataclasses.replace(
        PHYS, parachute=None, parachute_diameter_m=None, burst_diameter_m=30.0
    )  # never bursts
    p = habjax.predict(
        Launch(45.0, 5.0, 0.0, T0), fl, ConstantWind(0, 0), dt_s=20.0, max_flight_time_s=3600.0
    )
    assert not p.flags["landed"] and p.flags["burst_failed"]
    assert p.result["flight_time_s"] == pytest.approx(3600.0, abs=60.0)


@pytest.mark.parametrize(
    ("launch", "flight", "match"),
    [
        (dict(latitude_deg=95.0, longitude_deg=0.0), {}, "launch latitude"),
        (
            dict(latitude_deg=45.0, longitude_deg=0.0, altitude_m=500.0),
            dict(burst_altitude_m=400.0),
            "burst altitude",
        ),
        (dict(latitude_deg=45.0, longitude_deg=0.0), dict(payload_mass_kg=-1.0), "payload mass"),
        (
            dict(latitude_deg=45.0, longitude_deg=0.0),
            dict(profile="physics", balloon="zz9"),
            "balloon",
        ),
        (
            dict(latitude_deg=45.0, longitude_deg=0.0),
            dict(profile="physics", balloon="k1500", payload_mass_kg=5.0, neck_lift_kg=2.0),
            "lift",
        ),
        (dict(latitude_deg=45.0, longitude_deg=0.0), dict(profile="warp"), "profile"),
    ],
)
def test_bad_input_raises_value_error(launch, flight, match):
    with pytest.raises(ValueError, match=match):
        la = Launch(**launch, time=T0)
        build(la, Flight(**flight), ConstantWind(0, 0))


def test_launch_outside_wind_grid_or_time(gfs):
    with pytest.raises(ValueError, match="launch position"):
        build(Launch(10.0, -77.0, 0.0, T0), Flight(), gfs)
    with pytest.raises(ValueError, match="launch time"):
        build(Launch(38.0, -77.0, 0.0, "2026-06-01T00:00:00Z"), Flight(), gfs)


def test_float32_matches_float64_landing():
    b = build(Launch(45.0, 5.0, 0.0, T0), PHYS, SeedProfileWind(), dt_s=2.0)
    r64 = sim(b.params, b.env, b.cfg)
    p32 = jax.tree.map(lambda a: a.astype(jnp.float32) if a.dtype == jnp.float64 else a, b.params)
    env32 = jax.tree.map(
        lambda a: a.astype(jnp.float32) if getattr(a, "dtype", None) == jnp.float64 else a, b.env
    )
    r32 = sim(p32, env32, b.cfg)
    d = _dist_m(_landing(r64), _landing(r32))
    assert d < 20.0, d


def test_ground_function_landing():
    """Landing on a user ground function: the landing altitude is the ground there."""

    def ground(lat, lon):
        return 200.0 + 100.0 * (lon - 5.0)  # rises 100 m per degree eastwards

    fl = Flight(
        ascent_rate_m_s=5.0, burst_altitude_m=20000.0, descent_rate_m_s=5.0, ground_altitude_m=0.0
    )
    b = build(
        Launch(45.0, 5.0, 300.0, T0), fl, ConstantWind(15.0, 0.0), dt_s=30.0, ground_fn=ground
    )
    res = sim(b.params, b.env, b.cfg)
    assert bool(res.landed)
    lon = float(res.land_lon_deg)
    assert lon > 5.5
    assert float(res.land_alt_m) == pytest.approx(200.0 + 100.0 * (lon - 5.0), abs=0.5)
