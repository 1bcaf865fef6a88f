"""habjax.burst_law: the normal-burst family chosen from the flights, its posterior
predictive draws, its file form; the leave-one-out script's finished-run cleanup."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from scipy import stats

from habjax import burst_law, learned
from habjax.copula import FillBurstDependence

jax.config.update("jax_enable_x64", True)

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("family", "draw"),
    [
        ("weibull", stats.weibull_min(5.0, scale=1.05)),  # left-skewed
        ("lognormal", stats.lognorm(0.25, scale=1.02)),  # right-skewed
        ("normal", stats.norm(1.03, 0.12)),  # symmetric
    ],
)
def test_family_selection_picks_the_family_the_bursts_came_from(family, draw) -> None:
    """300 draws of one family (two parameters each): the two-part law's maximised
    likelihood is largest for that family, and the fitted law is of it."""
    x = draw.rvs(300, random_state=3)
    x = x[x > 0.55]  # the early part's range starts at 0.5 of nominal
    ll = burst_law.family_log_likelihoods(x)
    assert max(ll, key=lambda f: ll[f]) == family
    law = burst_law.fit_burst_law(x, 9.44 * x)
    assert law.family == family and law.early_fraction < 0.02


def test_log_normal_law_is_the_conjugate_posterior_and_keeps_the_early_burst() -> None:
    """Five normal bursts and an early one (EOSS-like ratios): the early one gets ~0
    responsibility and the early fraction 1.5 / 7; the log-normal's centre is the mean
    of ln ratio over the five and its scale the scaled inverse-chi^2 posterior's, nu =
    2 + 4, s^2 = (2 s0^2 + sum (y - m)^2) / nu with s0 ASTRA's spread."""
    five = np.array([1.064, 1.058, 1.053, 1.159, 1.034])
    x = np.append(five, 0.648)
    law = burst_law.fit_burst_law(x, 9.44 * x, family="lognormal")
    y = np.log(five)
    assert law.scale_ratio == pytest.approx(math.exp(y.mean()), rel=1e-4)
    assert law.n_eff == pytest.approx(5.0, abs=1e-3) and law.dof == pytest.approx(6.0, abs=1e-3)
    s2 = (2 * burst_law.ASTRA_LOG_SD**2 + np.sum((y - y.mean()) ** 2)) / 6.0
    assert law.sd == pytest.approx(math.sqrt(s2), rel=1e-3)
    assert law.early_fraction == pytest.approx(1.5 / 7, rel=1e-3)
    w = law.normal_weights(x)
    assert w[-1] < 1e-3 and np.all(w[:-1] > 0.999)
    assert 0.03 < law.cdf_ratio(0.66) < 0.15  # the early part keeps it plausible
    # ASTRA's spread: ln x of a Weibull of shape k is a (minimum) Gumbel of scale 1 / k.
    gumbel = stats.gumbel_l(scale=1.0 / burst_law.ASTRA_WEIBULL_K)
    assert burst_law.ASTRA_LOG_SD == pytest.approx(gumbel.std(), rel=1e-9)


@jax.jit
def _draw(prior: learned.VehiclePrior, keys: jax.Array) -> dict[str, jax.Array]:
    return jax.vmap(prior.draw)(keys)


def _law(family: str) -> burst_law.BurstLaw:
    return burst_law.fit_burst_law(
        np.array([1.064, 1.058, 1.053, 1.159, 1.166, 1.034, 0.648]),
        np.full(7, 9.9),
        family=family,
    )


@pytest.mark.parametrize("family", ["lognormal", "normal"])
def test_members_draw_the_family_s_posterior_predictive(family: str, tmp_path: Path) -> None:
    """The ensemble's burst draws (``VehiclePrior.draw``, what each member gets) follow
    the law's two-part posterior predictive (KS against ``cdf_ratio``: Student-t normal
    part, early part), not the plug-in law (its tails are lighter); through the fill
    copula the marginal is unchanged and the rank correlation is there; the file round
    trip keeps the family and draws the same."""
    law = _law(family)
    assert law.family == family and law.early_fraction > 0.1
    base = dataclasses.replace(_vehicle(), burst=law)
    v = learned.read_vehicle(learned.write_vehicle(base, tmp_path / "v.json"))
    assert v.burst == law and v.to_json() == base.to_json()
    nominal = 9.44
    keys = jax.random.split(jax.random.PRNGKey(4), 20_000)

    def draws(veh: learned.LearnedVehicle) -> dict[str, np.ndarray]:
        return jax.device_get(_draw(veh.prior(6.0, nominal, free_lift_fraction=0.2), keys))

    d = draws(v)
    ratio = d["burst_diameter_m"] / nominal
    assert stats.kstest(ratio, law.cdf_ratio).pvalue > 1e-3
    plugin = dataclasses.replace(law, dof=1e9, n_eff=1e12)
    assert stats.kstest(ratio, plugin.cdf_ratio).pvalue < 1e-3
    np.testing.assert_array_equal(draws(base)["burst_diameter_m"], d["burst_diameter_m"])
    dep = dataclasses.replace(v, fill_burst=FillBurstDependence(math.atanh(-0.8), 0.3, -0.8, 5))
    dc = draws(dep)
    assert stats.kstest(dc["burst_diameter_m"] / nominal, law.cdf_ratio).pvalue > 1e-3
    normal = dc["burst_diameter_m"] > law.early_range(nominal * law.scale_ratio)[1]
    assert stats.spearmanr(dc["fill"][normal], dc["burst_diameter_m"][normal]).statistic < -0.5
    mean = v.prior(6.0, nominal).mean()["burst_diameter_m"]
    assert float(mean) == pytest.approx(law.median(nominal * law.scale_ratio), rel=1e-9)


def test_a_log_normal_vehicle_flies_its_median_burst() -> None:
    """``predict --vehicle``'s nominal flight takes the log-normal part's median burst
    diameter (the ratio's median times the catalogue balloon's nominal)."""
    from habjax import balloon, learned_flight
    from habjax.prediction import Flight

    v = dataclasses.replace(_vehicle(), burst=_law("lognormal"))
    flight = Flight(profile="physics", balloon="h1200", neck_lift_kg=2.6, payload_mass_kg=1.3)
    got = learned_flight.nominal(v, flight, np.float64).flight.burst_diameter_m
    d_nominal = balloon.balloon_spec("h1200").burst_diameter_m
    assert got == pytest.approx(v.burst.scale_ratio * d_nominal, rel=1e-12)


def test_burst_file_forms_and_errors() -> None:
    """Every family's JSON reads back equal; a Weibull file of before (no family
    selection) still loads as the Weibull; a wrong family names the field."""
    for family in burst_law.FAMILIES:
        law = _law(family)
        d = law.to_json()
        assert d["distribution"] == family and set(d["selection_log_likelihood"]) == set(
            burst_law.FAMILIES
        )
        assert burst_law.BurstLaw.from_json(json.loads(json.dumps(d)), "burst") == law
    old = _law("weibull").to_json()
    del old["selection_log_likelihood"]
    assert burst_law.BurstLaw.from_json(old, "burst").family == "weibull"
    with pytest.raises(ValueError, match=r"burst\.distribution: 'gamma'; allowed"):
        burst_law.BurstLaw.from_json(dict(old, distribution="gamma"), "burst")
    bad = _law("lognormal").to_json()
    bad["log_sd"] = -0.1
    with pytest.raises(ValueError, match=r"burst\.log_sd: must be > 0"):
        burst_law.BurstLaw.from_json(bad, "burst")


def test_a_finished_leave_one_out_run_removes_its_partial_file(tmp_path: Path) -> None:
    """``validate_flights.write_results`` writes the JSON atomically and removes the
    run's ``.partial`` (the folds done so far), which a failed run leaves behind."""
    spec = importlib.util.spec_from_file_location(
        "validate_flights", REPO / "benchmarks" / "validate_flights.py"
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("validate_flights", mod)
    spec.loader.exec_module(mod)
    out = tmp_path / "results" / "validate_flights.json"
    out.parent.mkdir()
    partial = out.with_suffix(".partial")
    partial.write_text('{"flights": {}}')
    mod.write_results({"flights": {"EOSS-322": {}}}, out)
    assert json.loads(out.read_text()) == {"flights": {"EOSS-322": {}}}
    assert not partial.exists() and not out.with_suffix(".tmp").exists()
    assert not (REPO / "benchmarks" / "results" / "validate_flights.partial").exists()


def _vehicle() -> learned.LearnedVehicle:
    return learned.LearnedVehicle(
        name="test",
        drag_law="crisis",
        drag_names=("cd_subcritical", "cd_supercritical", "log10_re_critical", "width_decades"),
        drag_values=(1.0, 0.15, 5.48, 0.22),
        drag_log_scale=(True, True, False, True),
        drag_covariance=np.diag([0.01, 0.008, 0.0001, 0.004]),
        fill=learned.Population(
            "lognormal", 1.01, 0.03, 0.02, 6, "free_lift_fraction", -1.2, 0.2, (0.17, 0.23), 0.02
        ),
        cda=learned.Population("lognormal", 5.7, 0.07, 0.02, 6),
        cda_slope=learned.Population("normal", -0.18, 0.0, 0.01, 6),
        burst=learned.BurstLaw(12.0, 1.02, 9.6, learned.ASTRA_WEIBULL_K, 6),
    )
