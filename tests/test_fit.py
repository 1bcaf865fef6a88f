"""Tests of habjax.fit: the Cd curve, the gradient, identifiability, and real flights.

Every fit here shares one problem shape (one flight, padded to 16 segments of 60 fixes,
dt 4 s), so the engine's value-and-grad is compiled once for the whole file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHARED_DATA, require_path

from habjax import balloon as bmod
from habjax import fit
from habjax.cli import fit as fit_cli
from habjax.integrate import initial_state, run_steps
from habjax.io.telemetry import Telemetry
from habjax.prediction import Flight, Launch, build
from habjax.state import LANDED
from habjax.winds.analytic import ConstantWind

SETTINGS = fit.FitSettings(dt_s=4.0, segment_s=600.0, sample_s=10.0)
EOSS = SHARED_DATA / "flights" / "eoss"

# The synthetic flight's true parameters (a 1500 g hydrogen balloon like EOSS's).
TRUE_CD = (0.9, 0.17, 5.45, 0.2)  # Cd_sub, Cd_sup, log10 Re_c, width [decades]
TRUE_CDA0_M2 = 5.0
TRUE_SLOPE = -0.15
TRUE_BURST_D_M = 7.5
PAYLOAD_KG, BALLOON_KG, NECK_LIFT_KG = 5.5, 1.5, 7.3


def test_crisis_cd_limits_and_smoothness() -> None:
    re = jnp.logspace(0, 8, 2001)
    cd = fit.crisis_cd(re, 0.9, 0.15, 5.5, 0.2)
    assert float(cd[0]) == pytest.approx(0.9, rel=1e-4)  # 27 widths below Re_c
    assert float(cd[-1]) == pytest.approx(0.15, rel=1e-4)  # 12 widths above
    assert float(fit.crisis_cd(10**5.5, 0.9, 0.15, 5.5, 0.2)) == pytest.approx(
        math.sqrt(0.9 * 0.15), rel=1e-12
    )
    assert bool(jnp.all(jnp.diff(cd) < 0.0))
    # C1: neighbouring values on the grid (0.004 decade) differ by far less than the step.
    assert float(jnp.max(jnp.abs(jnp.diff(jnp.log(cd))))) < 0.02
    g = jax.grad(lambda r: fit.crisis_cd(r, 0.9, 0.15, 5.5, 0.2))(0.0)
    assert bool(jnp.isfinite(g))
    with pytest.raises(ValueError, match="cd_model"):
        fit.ascent_law(jnp.ones(1), "ultra")


def test_settings_validation() -> None:
    with pytest.raises(ValueError, match="cd_model"):
        fit.FitSettings(cd_model="linear")
    with pytest.raises(ValueError, match="dt_s"):
        fit.FitSettings(dt_s=0.0)
    with pytest.raises(ValueError, match="phases"):
        fit.FitSettings(phases=("float",))


def test_burst_diameter_inverts_the_burst_calculator() -> None:
    """The fit's direct relation against habjax.balloon's independent root finder."""
    moles = bmod.gas_moles_from_neck_lift(NECK_LIFT_KG, BALLOON_KG, "hydrogen")
    z = bmod.burst_altitude(moles, TRUE_BURST_D_M)
    assert float(fit.burst_diameter_at(moles, z)) == pytest.approx(TRUE_BURST_D_M, rel=1e-5)


def test_steady_ascent_time() -> None:
    """v ~ Cd^-1/2, so the time to an altitude goes as sqrt(Cd); and for a thin layer
    the time is its depth over habjax.balloon's ascent rate there."""
    t1 = fit.steady_ascent_time_s(7.3, 1.5, 5.5, 1600.0, 25000.0, cd=0.25)
    t2 = fit.steady_ascent_time_s(7.3, 1.5, 5.5, 1600.0, 25000.0, cd=1.0)
    assert t2 / t1 == pytest.approx(2.0, rel=1e-9)
    moles = bmod.gas_moles_from_neck_lift(7.3, 1.5, "hydrogen")
    v = bmod.ascent_rate(moles, "hydrogen", 1.5, 5.5, 10000.0, 0.25)
    t_layer = fit.steady_ascent_time_s(7.3, 1.5, 5.5, 9995.0, 10005.0, cd=0.25)
    assert t_layer == pytest.approx(10.0 / v, rel=1e-5)


def _synthetic_flight(seed: int = 1) -> fit.FlightData:
    """A flight flown by habjax with TRUE_* parameters, sampled at 1 Hz with GPS noise
    (3 m), 0.5 % outliers (+-60 m) and ground time before launch and after landing."""
    flight = Flight(
        profile="physics",
        balloon_mass_kg=BALLOON_KG,
        burst_diameter_m=TRUE_BURST_D_M,
        gas="hydrogen",
        neck_lift_kg=NECK_LIFT_KG,
        payload_mass_kg=PAYLOAD_KG,
        parachute_cda_m2=TRUE_CDA0_M2,
        ground_altitude_m=1500.0,
    )
    b = build(
        Launch(39.6, -104.0, 1600.0),
        flight,
        ConstantWind(0.0, 0.0),
        dt_s=1.0,
        max_flight_time_s=3.0 * 3600.0,
    )
    vehicle = fit.fitted_vehicle(
        b.params.vehicle,
        fit.ascent_law(jnp.asarray(TRUE_CD), "crisis"),
        1.0,
        TRUE_CDA0_M2,
        TRUE_SLOPE,
    )
    params = eqx.tree_at(lambda p: p.vehicle, b.params, vehicle)
    s0 = initial_state(params, b.env, b.cfg)  # the engine's own loop, from launch
    final, traj = jax.device_get(eqx.filter_jit(run_steps)(s0, params, b.env, b.cfg, b.cfg.n_steps))
    tr = {"t_s": traj["t_s"], "alt_m": traj["alt_m"]}
    assert int(final.phase) == LANDED
    t_land = float(final.events.land_t_s)
    t = np.arange(-300.0, t_land + 300.0, 1.0)
    keep = np.concatenate([[True], np.diff(tr["t_s"]) > 0])
    alt = np.interp(t, tr["t_s"][keep], tr["alt_m"][keep])
    rng = np.random.default_rng(seed)
    alt = alt + rng.normal(0.0, 3.0, t.size)
    bad = rng.random(t.size) < 0.005
    alt[bad] += rng.choice([-60.0, 60.0], bad.sum())
    t0 = 1.65e9
    tel = Telemetry.from_samples(
        t0 + t, np.full(t.size, 39.6), np.full(t.size, -104.0), alt, source="synthetic"
    )
    return fit.flight_data(
        tel,
        payload_mass_kg=PAYLOAD_KG,
        balloon_mass_kg=BALLOON_KG,
        neck_lift_kg=NECK_LIFT_KG,
        name="synthetic",
    )


@pytest.fixture(scope="module")
def real_problem() -> fit.FitProblem:
    path = require_path(EOSS / "EOSS-322-22.csv")
    return fit.FitProblem.create([fit.load_eoss_flight(path)], SETTINGS, joint=False)


def test_gradient_matches_finite_differences(real_problem: fit.FitProblem) -> None:
    """jax.value_and_grad through the engine against central differences (float64)."""
    p = real_problem
    # Off the start point in every fitted leaf of the vehicle (unconstrained values).
    step = {"cd_subcritical": 0.2, "cd_supercritical": -0.1, "log10_re_critical": 0.05}
    step |= {"width_decades": 0.1, "cda_slope": -0.1, "fill": 0.02}
    leaves, treedef = jax.tree.flatten(p.theta0)
    theta = jax.tree.unflatten(
        treedef, [u + step.get(lab, 0.0) for u, lab in zip(leaves, p.labels, strict=True)]
    )
    _, grad = p.loss_and_grad(theta)
    flat, unravel = jax.flatten_util.ravel_pytree(theta)
    g = np.asarray(jax.flatten_util.ravel_pytree(grad)[0])
    h = 1e-6
    fd = np.empty_like(g)
    for i in range(flat.size):
        e = jnp.zeros_like(flat).at[i].set(h)
        fd[i] = (p.loss(unravel(flat + e)) - p.loss(unravel(flat - e))) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-4 * np.max(np.abs(g)))


def test_identifiability_on_a_synthetic_flight() -> None:
    """A habjax-flown flight plus noise is fitted back: Cd(Re) within 5 % over the
    flown Re range, CdA_0 within 3 %, its altitude slope within 0.03, burst diameter
    within 1 %, fill within 2 % (its prior is centred on the truth: fill and Cd are not
    separately identifiable from vertical motion, see habjax.fit)."""
    fl = _synthetic_flight()
    problem = fit.FitProblem.create([fl], SETTINGS, joint=False)
    assert problem.segments.n == 16
    res = fit.fit_flights(problem, uncertainty=False, references=False)
    v = res.values
    for re in (1.2e5, 2e5, 3e5, 5e5, 8e5):
        got = float(fit.crisis_cd(re, *(float(v[k][0]) for k in fit.CRISIS_NAMES)))
        want = float(fit.crisis_cd(re, *TRUE_CD))
        assert got == pytest.approx(want, rel=0.05), re
    assert float(v["cda0_m2"][0]) == pytest.approx(TRUE_CDA0_M2, rel=0.03)
    assert float(v["cda_slope"][0]) == pytest.approx(TRUE_SLOPE, abs=0.03)
    assert float(v["burst_diameter_m"][0]) == pytest.approx(TRUE_BURST_D_M, rel=0.01)
    assert float(v["fill"][0]) == pytest.approx(1.0, abs=0.02)
    rms = res.rms["synthetic"]
    assert rms["fit_ascent_vz_m_s"] < 0.3 and rms["fit_descent_vz_m_s"] < 0.3


def test_fit_reduces_vertical_speed_rms_on_a_real_flight(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``habjax fit`` on EOSS-322 (default settings, the shape the other tests compiled):
    the fit beats habjax's defaults, and the seed's and CUSF's constant Cds."""
    path = require_path(EOSS / "EOSS-322-22.csv")
    out = tmp_path / "fit.json"
    assert fit_cli.main([str(path), "--no-uncertainty", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "EOSS-322" in printed and "cusf_0.25" in printed
    res = json.loads(out.read_text())
    row = res["per_flight"][0]
    rms = row["rms"]
    assert rms["fit_ascent_vz_m_s"] < 0.5 * rms["default_ascent_vz_m_s"]
    assert rms["fit_descent_vz_m_s"] < rms["default_descent_vz_m_s"]
    for ref in fit.REFERENCE_CDS:
        assert rms["fit_ascent_vz_m_s"] < 0.5 * rms[f"{ref}_ascent_vz_m_s"]
    # The flight rises through the drag crisis: Cd far higher below it than above.
    assert row["cd_subcritical"] > 3.0 * row["cd_supercritical"]
    assert 5.0 < row["log10_re_critical"] < 6.0
    assert 8.0 < row["burst_diameter_m"] < 10.5


def test_cli_rejects_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    assert fit_cli.main(["/nonexistent/EOSS-999.csv"]) == 2
    assert "neither a file nor a directory" in capsys.readouterr().err


def test_fitted_parameters_are_leaves_of_the_vehicle(real_problem: fit.FitProblem) -> None:
    """The fit's parameters are the vehicle's own leaves: the filter spec (from the model
    classes' ``fit_bounds``) selects the drag law's four leaves, the gas amount and the
    parachute's CdA and slope, ``eqx.partition`` splits them off, and the start point
    combined back is the vehicle with the classes' start values."""
    import equinox as eqx

    from habjax import balloon as bmod
    from habjax import drag, parachute

    p = real_problem
    veh = p.vehicle(p.theta0)
    spec, bounds = fit.fit_spec(veh, "altitude")
    picked = eqx.filter(veh, spec)
    assert isinstance(picked.balloon.drag, drag.CrisisCd)
    assert picked.balloon.mass_kg is None and picked.payload_mass_kg is None
    assert picked.parachute.deploy_s is None and picked.balloon.gas_moles is not None
    want = [*drag.CrisisCd.fit_bounds.values()]
    want = [*bmod.Balloon.fit_bounds.values(), *want, *parachute.Parachute.fit_bounds.values()]
    assert bounds == tuple(want) and p.labels == tuple(b.label for b in want)
    assert jax.tree.structure(eqx.filter(p.theta0, spec)) == jax.tree.structure(p.theta0)
    for name, b in drag.CrisisCd.fit_bounds.items():
        assert float(getattr(veh.balloon.drag, name)[0]) == pytest.approx(b.init)
    # Without the altitude model the slope is not fitted.
    assert "cda_slope" not in [b.label for b in fit.fit_spec(veh, "constant")[1]]
