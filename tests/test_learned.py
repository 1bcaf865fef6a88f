"""habjax.learned: population estimates, the file round trip, and the sampled spreads."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from habjax import learned as vehicle

jax.config.update("jax_enable_x64", True)

REPO = Path(__file__).resolve().parents[1]


def test_hierarchical_normal_reduces_to_the_textbook_cases() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 0.4, 12)
    # No measurement error: the mean and the unbiased (ddof 1) standard deviation
    # (REML; ML's ddof 0 made a Student-t predictive of n - 1 dof too narrow).
    mu, tau = vehicle.hierarchical_normal(x, np.zeros_like(x))
    assert mu == pytest.approx(x.mean(), rel=1e-6)
    assert tau == pytest.approx(x.std(ddof=1), rel=1e-4)
    # Equal errors s: tau^2 = var - s^2 (REML: ddof 1), the mean unchanged.
    s = 0.2
    mu, tau = vehicle.hierarchical_normal(x, np.full_like(x, s))
    assert mu == pytest.approx(x.mean(), rel=1e-6)
    assert tau == pytest.approx(math.sqrt(x.var(ddof=1) - s * s), rel=1e-3)
    # Errors larger than the scatter: no between-flight scatter at all.
    assert vehicle.hierarchical_normal(x, np.full_like(x, 5.0))[1] == 0.0


def test_hierarchical_regression_is_least_squares_without_errors() -> None:
    """With no measurement error the line is the ordinary least-squares one and the
    scatter the unbiased residual sd (n - 2 degrees of freedom); a constant covariate
    falls back to the plain random-effects mean (slope 0)."""
    rng = np.random.default_rng(4)
    c = np.linspace(0.16, 0.24, 9)
    x = 0.02 - 1.3 * (c - c.mean()) + rng.normal(0.0, 0.01, c.size)
    mu, slope, tau, c0 = vehicle.hierarchical_regression(x, np.zeros_like(x), c)
    b, a = np.polyfit(c - c.mean(), x, 1)
    assert (mu, slope, c0) == (pytest.approx(a), pytest.approx(b), pytest.approx(c.mean()))
    rss = np.sum((x - a - b * (c - c.mean())) ** 2)
    assert tau == pytest.approx(math.sqrt(rss / (c.size - 2)), rel=1e-3)
    mu1, slope1, tau1, _ = vehicle.hierarchical_regression(x, np.zeros_like(x), np.ones(9))
    assert slope1 == 0.0 and mu1 == pytest.approx(x.mean())
    assert tau1 == pytest.approx(x.std(ddof=1), rel=1e-3)


def test_fill_population_follows_its_covariate_inside_the_range_seen() -> None:
    fills = np.exp([0.04, 0.0, 0.005, -0.04])
    phi = [0.167, 0.2, 0.2, 0.231]
    pop = vehicle.Population.from_flights(
        fills, np.full(4, 1e-3), log=True, covariate=("free_lift_fraction", phi)
    )
    assert pop.slope < 0 and pop.covariate_range == (0.167, 0.231)
    assert pop.center_at(None) == pop.center
    assert math.log(pop.center_at(0.167) / pop.center) == pytest.approx(
        pop.slope * (0.167 - pop.covariate_center)
    )
    # Outside the flights seen it stays at the edge (no extrapolation).
    assert pop.center_at(0.5) == pytest.approx(pop.center_at(0.231))
    back = vehicle.Population.from_json(pop.to_json(), "fill")
    assert back == pop
    assert vehicle.free_lift_fraction(8.0, 1.5, 6.0) == pytest.approx(2.0 / 9.5)


def test_drag_is_drawn_given_the_fills() -> None:
    """The vehicle's drag covariance and fill sigmas are the conditional ones of the
    fit's Laplace covariance (inverse of the precision blocks = Schur complements),
    found by the names of the flattened theta (``FitResult.flat_names``)."""
    from types import SimpleNamespace

    rng = np.random.default_rng(5)
    names = ["cd_subcritical[0]", "cd_supercritical[0]", "cda_slope[0]"]
    names += [f"fill[{i}]" for i in range(3)]
    a = rng.normal(size=(6, 6))
    cov = a @ a.T + 0.5 * np.eye(6)
    drag, fill_sd = vehicle._conditional_covariances(
        SimpleNamespace(covariance=cov, flat_names=names), 2
    )
    i, o = [0, 1], [2, 3, 4, 5]
    schur = cov[np.ix_(i, i)] - cov[np.ix_(i, o)] @ np.linalg.solve(
        cov[np.ix_(o, o)], cov[np.ix_(o, i)]
    )
    np.testing.assert_allclose(drag, schur, rtol=1e-10)
    for j, k in enumerate([3, 4, 5]):
        rest = [m for m in range(6) if m != k]
        var = cov[k, k] - cov[k, rest] @ np.linalg.solve(cov[np.ix_(rest, rest)], cov[rest, k])
        assert fill_sd[j] == pytest.approx(math.sqrt(var), rel=1e-10)
    assert (
        vehicle._conditional_covariances(SimpleNamespace(covariance=np.eye(2), flat_names=names), 2)
        is None
    )


def test_weibull_fit_is_scipy_without_prior_and_shrinks_to_astra_with_one() -> None:
    x = stats.weibull_min(8.0, scale=9.5).rvs(400, random_state=1)
    k, lam = vehicle.fit_weibull(x, prior_log_sd=math.inf)
    k_ref, _, lam_ref = stats.weibull_min.fit(x, floc=0.0)
    assert k == pytest.approx(k_ref, rel=1e-3) and lam == pytest.approx(lam_ref, rel=1e-4)
    # Five near-equal bursts: ML would claim a very sharp law; the prior keeps k near
    # ASTRA's; one early burst among them widens it (smaller k).
    five = np.array([0.97, 0.98, 0.99, 1.0, 1.03])
    k5, _ = vehicle.fit_weibull(five)
    k6, _ = vehicle.fit_weibull(np.append(five, 0.63))
    assert vehicle.fit_weibull(five, prior_log_sd=math.inf)[0] > k5
    assert 10.0 < k5 < 60.0 and k6 < 0.5 * k5


def test_burst_law_keeps_a_probability_for_early_bursts() -> None:
    """The two-part burst law (Weibull + early part, EM): five normal bursts leave an
    early burst the Jeffreys posterior mean 0.5 / 6 and a 0.67 burst (EOSS-323) a
    plausible probability; with that burst among them the fraction is ~1.5 / 7 and the
    Weibull of the others stays as sharp as without it (it is not widened to fit it)."""
    five = np.array([0.97, 0.98, 0.99, 1.0, 1.03])
    k5, lam5, f5 = vehicle.fit_burst_mixture(five)
    assert f5 == pytest.approx(0.5 / 6, rel=1e-3)
    assert (k5, lam5) == pytest.approx(vehicle.fit_weibull(five), rel=1e-3)
    law5 = vehicle.BurstLaw(k5, lam5, 9.4, vehicle.ASTRA_WEIBULL_K, 5, f5)
    assert 0.01 < law5.cdf_ratio(0.67) < 0.1
    # Without the early part the Weibull alone makes it all but impossible.
    assert vehicle.BurstLaw(k5, lam5, 9.4, vehicle.ASTRA_WEIBULL_K, 5).cdf_ratio(0.67) < 1e-3
    k6, lam6, f6 = vehicle.fit_burst_mixture(np.append(five, 0.67))
    assert f6 == pytest.approx(1.5 / 7, rel=0.02)
    assert k6 == pytest.approx(k5, rel=0.05) and lam6 == pytest.approx(lam5, rel=0.01)
    law6 = vehicle.BurstLaw(k6, lam6, 9.4, vehicle.ASTRA_WEIBULL_K, 6, f6)
    assert 0.05 < law6.cdf_ratio(0.67) < 0.3
    assert law6.cdf_ratio(0.4) < 1e-9 and law6.cdf_ratio(5.0) == pytest.approx(1.0)
    back = vehicle.BurstLaw.from_json(law6.to_json(), "burst")
    assert back == law6


def test_burst_law_carries_its_parameters_posterior() -> None:
    """The Weibull's (ln k, ln lambda) posterior: for many bursts (flat prior on k) its
    sds and correlation are the maximum-likelihood asymptotics (Cohen 1965: var ln k =
    0.608 / n, var ln lambda = 1.109 / (k^2 n), correlation 0.313); for five bursts it
    is wide. The ensemble's draws follow the posterior predictive (the Weibull averaged
    over the parameters: KS test against cdf_ratio, heavier tails than the MAP law), and
    the file keeps it."""
    x = stats.weibull_min(14.0, scale=1.1).rvs(400, random_state=2)
    sk, sl, r = vehicle.weibull_parameter_posterior(x, prior_log_sd=math.inf)
    k, _ = vehicle.fit_weibull(x, prior_log_sd=math.inf)
    assert sk == pytest.approx(math.sqrt(0.608 / 400), rel=0.05)
    assert sl == pytest.approx(math.sqrt(1.109 / 400) / k, rel=0.05)
    assert r == pytest.approx(0.313, abs=0.05)
    five = np.array([1.06, 1.054, 1.049, 1.155, 1.03])
    k5, lam5 = vehicle.fit_weibull(five)
    sk5, sl5, r5 = vehicle.weibull_parameter_posterior(five)
    assert 0.2 < sk5 < 0.5 and 0.02 < sl5 < 0.05  # the prior on k bounds sk5 by 0.5
    law = vehicle.BurstLaw(k5, lam5, 9.9, vehicle.ASTRA_WEIBULL_K, 5, 0.0, 0.5, sk5, sl5, r5)
    plain = vehicle.BurstLaw(k5, lam5, 9.9, vehicle.ASTRA_WEIBULL_K, 5)
    assert law.cdf_ratio(1.16) < plain.cdf_ratio(1.16) - 0.02  # wider upper tail
    assert law.cdf_ratio(0.95) > plain.cdf_ratio(0.95)  # and lower
    assert vehicle.BurstLaw.from_json(law.to_json(), "burst") == law
    v = dataclasses.replace(_vehicle(), burst=law)
    prior = v.prior(6.0, 9.44)
    keys = jax.random.split(jax.random.PRNGKey(5), 20_000)
    ratio = np.asarray(jax.jit(jax.vmap(lambda k: prior.draw(k)["burst_diameter_m"]))(keys))
    ratio = ratio / 9.44
    assert stats.kstest(ratio, np.vectorize(law.cdf_ratio)).pvalue > 1e-3
    assert stats.kstest(ratio, np.vectorize(plain.cdf_ratio)).pvalue < 1e-3


def test_new_flight_fill_is_student_t_with_the_flights_dof() -> None:
    """A population fitted from n flights predicts a new flight with a Student-t of n - 2
    (covariate line) or n - 1 degrees of freedom and scale tau sqrt(1 + leverage); the
    ensemble's draws follow it (KS test) and the file keeps it."""
    phi = [0.167, 0.19, 0.2, 0.21, 0.22, 0.231]
    fills = np.exp([0.05, -0.03, 0.04, -0.02, 0.03, -0.04])
    pop = vehicle.Population.from_flights(
        fills, np.full(6, 1e-3), log=True, covariate=("free_lift_fraction", phi)
    )
    assert pop.dof == 4.0
    h = 1 / 6 + (0.2 - np.mean(phi)) ** 2 / np.sum((np.asarray(phi) - np.mean(phi)) ** 2)
    assert pop.predictive_sd(0.2) == pytest.approx(pop.sd_between * math.sqrt(1 + h))
    assert pop.predictive_sd(0.5) == pytest.approx(pop.predictive_sd(0.231))  # clipped
    assert vehicle.Population.from_flights(fills, np.full(6, 1e-3), log=True).dof == 5.0
    assert vehicle.Population.from_json(pop.to_json(), "fill") == pop
    v = dataclasses.replace(_vehicle(), fill=pop)
    prior = v.prior(6.0, 9.44, free_lift_fraction=0.2)
    keys = jax.random.split(jax.random.PRNGKey(11), 20_000)
    lf = np.log(np.asarray(jax.jit(jax.vmap(lambda k: prior.draw(k)["fill"]))(keys)))
    t = stats.t(4.0, loc=float(prior.log_fill_mu), scale=float(prior.log_fill_sd))
    assert stats.kstest(lf, t.cdf).pvalue > 1e-3
    assert stats.kstest(lf, stats.norm(t.mean(), t.std()).cdf).pvalue < 1e-3


def _vehicle() -> vehicle.LearnedVehicle:
    cov = np.array(
        [
            [0.010, 0.002, 0.0005, 0.0],
            [0.002, 0.008, -0.0004, 0.0],
            [0.0005, -0.0004, 0.0001, 0.0],
            [0.0, 0.0, 0.0, 0.004],
        ]
    )
    return vehicle.LearnedVehicle(
        name="test",
        drag_law="crisis",
        drag_names=("cd_subcritical", "cd_supercritical", "log10_re_critical", "width_decades"),
        drag_values=(1.0, 0.15, 5.48, 0.22),
        drag_log_scale=(True, True, False, True),
        drag_covariance=cov,
        fill=vehicle.Population(
            "lognormal", 1.01, 0.03, 0.02, 6, "free_lift_fraction", -1.2, 0.2, (0.17, 0.23), 0.02
        ),
        cda=vehicle.Population("lognormal", 5.7, 0.07, 0.02, 6),
        cda_slope=vehicle.Population("normal", -0.18, 0.0, 0.01, 6),
        burst=vehicle.BurstLaw(12.0, 1.02, 9.6, vehicle.ASTRA_WEIBULL_K, 6),
        flights=[{"name": "EOSS-322", "format": "eoss"}],
    )


def test_file_round_trip_and_errors_name_the_field(tmp_path: Path) -> None:
    v = _vehicle()
    path = vehicle.write_vehicle(v, tmp_path / "v.json")
    back = vehicle.read_vehicle(path)
    assert back.to_json() == v.to_json()
    np.testing.assert_array_equal(back.drag_covariance, v.drag_covariance)
    d = json.loads(path.read_text())
    assert d["schema"] == vehicle.SCHEMA and d["habjax_version"]
    bad = dict(d, schema="other/9")
    with pytest.raises(ValueError, match="schema"):
        vehicle.LearnedVehicle.from_json(bad)
    bad = json.loads(path.read_text())
    bad["fill"]["log_sd_between"] = -1
    with pytest.raises(ValueError, match=r"fill\.log_sd_between: must be >= 0"):
        vehicle.LearnedVehicle.from_json(bad)
    bad = json.loads(path.read_text())
    bad["ascent_drag"]["covariance"] = [[1.0, 0.0], [0.0, 1.0]]
    with pytest.raises(ValueError, match="ascent_drag.covariance"):
        vehicle.LearnedVehicle.from_json(bad)
    with pytest.raises(ValueError, match="not found"):
        vehicle.read_vehicle(tmp_path / "missing.json")
    bad = json.loads(path.read_text())
    del bad["parachute_cda_m2"]
    with pytest.raises(ValueError, match="parachute_cda_m2: missing"):
        vehicle.LearnedVehicle.from_json(bad)


def test_parachute_cda_is_the_canopy_s_not_per_payload_kg() -> None:
    """The vehicle's parachute population is of the canopy's CdA [m^2]: a heavier
    payload flies the same median CdA (it falls faster). A file of the earlier schema
    (``cda_per_kg_m2_kg``) keeps its meaning: CdA per kg times the flight's payload."""
    v = _vehicle()
    for payload in (4.9, 9.5):
        assert float(v.prior(payload, 9.44).log_cda_mu) == pytest.approx(math.log(5.7))
    d = v.to_json()
    assert "cda_per_kg_m2_kg" not in d and d["parachute_cda_m2"]["median"] == 5.7
    d["cda_per_kg_m2_kg"] = d.pop("parachute_cda_m2") | {"median": 0.95}
    old = vehicle.LearnedVehicle.from_json(d)
    assert old.cda_per_payload_kg and old.to_json() == d
    assert float(old.prior(9.5, 9.44).log_cda_mu) == pytest.approx(math.log(0.95 * 9.5))


def test_sampled_spreads_match_the_vehicle() -> None:
    """Draws of :meth:`VehiclePrior.draw` (what each ensemble member gets) have the
    vehicle's distributions: the drag parameters' unconstrained covariance, the log-sd
    of fill and CdA, the CdA slope's sd, and the Weibull burst law (scaled by the
    balloon's nominal burst diameter)."""
    v = _vehicle()
    payload, nominal = 6.0, 9.44
    prior = v.prior(payload, nominal)
    n = 40_000
    keys = jax.random.split(jax.random.PRNGKey(3), n)
    d = jax.device_get(jax.jit(jax.vmap(prior.draw))(keys))
    u = np.asarray(d["drag"]).copy()
    u[:, [0, 1, 3]] = np.log(u[:, [0, 1, 3]])
    cov = np.cov(u.T)
    se = np.sqrt((v.drag_covariance**2 + np.outer(*[np.diag(v.drag_covariance)] * 2)) / n)
    assert np.all(np.abs(cov - v.drag_covariance) < 5 * se + 1e-12)
    # No free-lift fraction given: the fill's scatter includes what the covariate explains.
    lf = np.log(d["fill"])
    sd_fill = math.hypot(0.03, 1.2 * 0.02)
    assert lf.mean() == pytest.approx(math.log(1.01), abs=5 * sd_fill / math.sqrt(n))
    assert lf.std() == pytest.approx(sd_fill, rel=0.02)
    lc = np.log(d["cda0_m2"])
    assert lc.mean() == pytest.approx(math.log(5.7), abs=5 * 0.07 / math.sqrt(n))
    assert lc.std() == pytest.approx(0.07, rel=0.02)
    assert np.std(d["cda_slope"]) == pytest.approx(0.01, rel=0.02)
    m, s = vehicle.weibull_mean_sd(12.0, 1.02 * nominal)
    assert np.mean(d["burst_diameter_m"]) == pytest.approx(m, abs=5 * s / math.sqrt(n))
    assert np.std(d["burst_diameter_m"]) == pytest.approx(s, rel=0.03)
    ks = stats.kstest(d["burst_diameter_m"], stats.weibull_min(12.0, scale=1.02 * nominal).cdf)
    assert ks.pvalue > 1e-3
    # Without a catalogue value the vehicle's absolute scale is used.
    assert float(v.prior(payload, None).burst_scale_m) == pytest.approx(9.6)
    # The flight's free-lift fraction moves the fill median along the population's line.
    moved = v.prior(payload, nominal, free_lift_fraction=0.17)
    assert float(moved.log_fill_mu) == pytest.approx(math.log(1.01) - 1.2 * (0.17 - 0.2))
    assert float(moved.log_fill_sd) == pytest.approx(0.03)
    mean = prior.mean()
    assert float(mean["fill"]) == pytest.approx(1.01) and float(jnp.sum(mean["drag"])) > 0


def test_calibration_table_was_written_by_the_current_code() -> None:
    """benchmarks/results/validate_flights.json comes from this tree's script (its
    SHA-256), covers the seven flights and the four models."""
    res = json.loads((REPO / "benchmarks" / "results" / "validate_flights.json").read_text())
    for rel, digest in res["sources_sha256"].items():
        assert hashlib.sha256((REPO / rel).read_bytes()).hexdigest() == digest, rel
    assert len(res["flights"]) == 7 and "EOSS-338" in res["flights"]
    for rec in res["flights"].values():
        for model in ("default", "constant_0.25", "constant_0.30", "vehicle"):
            assert 0.0 <= rec[model]["ascent_rate_m_s"]["pit"] <= 1.0


def test_fill_burst_dependence_is_fisher_s_posterior() -> None:
    """The copula's correlation from the normal bursts' fill residuals and Weibull normal
    scores: the sample r on the Fisher scale, sd 1 / sqrt(n - 3); none below four."""
    from habjax.copula import FillBurstDependence, fit_fill_burst_dependence

    rng = np.random.default_rng(7)
    n, rho = 4000, -0.6
    z = rng.multivariate_normal([0.0, 0.0], [[1.0, rho], [rho, 1.0]], n)
    k, lam = 15.0, 1.05
    ratio = lam * (-np.log(stats.norm.sf(z[:, 1]))) ** (1.0 / k)  # Weibull by its score
    dep = fit_fill_burst_dependence(0.02 * z[:, 0], ratio, k, lam)
    assert dep.sample_corr == pytest.approx(rho, abs=0.03)
    assert dep.fisher_z == pytest.approx(math.atanh(dep.sample_corr))
    assert dep.fisher_z_sd == pytest.approx(1.0 / math.sqrt(n - 3))
    assert dep.mean_corr() == pytest.approx(dep.sample_corr, abs=1e-3)
    few = fit_fill_burst_dependence([0.01, -0.02, 0.0], [1.0, 1.1, 1.05], k, lam)
    assert few.fisher_z_sd == 0.0 and few.n == 3
    assert FillBurstDependence.from_json(dep.to_json(), "d") == dep
    with pytest.raises(ValueError, match=r"fill_burst_dependence\.fisher_z_sd: missing"):
        FillBurstDependence.from_json({"fisher_z": 0.0}, "fill_burst_dependence")


def test_members_draw_fill_and_burst_through_the_copula(tmp_path: Path) -> None:
    """With a fill-burst dependence the members' marginals stay the populations' (fill
    log-normal, burst Weibull: KS) and their rank correlation is the copula's, Spearman
    (6 / pi) asin(rho / 2) averaged over rho's posterior; a file without it (earlier
    files) reads as independent and draws what it drew before."""
    from habjax.copula import FillBurstDependence

    base = _vehicle()
    dep = FillBurstDependence(math.atanh(-0.8), 0.5, -0.8, 5)
    v = dataclasses.replace(base, fill_burst=dep)
    back = vehicle.read_vehicle(vehicle.write_vehicle(v, tmp_path / "v.json"))
    assert back.fill_burst == dep and back.to_json() == v.to_json()
    nominal = 9.44
    keys = jax.random.split(jax.random.PRNGKey(8), 20_000)

    def draws(veh: vehicle.LearnedVehicle) -> dict[str, np.ndarray]:
        prior = veh.prior(6.0, nominal, free_lift_fraction=0.2)
        return jax.device_get(jax.jit(jax.vmap(prior.draw))(keys))

    d, d0 = draws(v), draws(base)
    t, w = np.polynomial.hermite_e.hermegauss(40)
    rho = np.tanh(dep.fisher_z + dep.fisher_z_sd * t)
    spearman = float(np.sum(w * 6.0 / math.pi * np.arcsin(rho / 2.0)) / np.sum(w))
    got = stats.spearmanr(d["fill"], d["burst_diameter_m"]).statistic
    assert got == pytest.approx(spearman, abs=0.02) and got < -0.6
    assert abs(stats.spearmanr(d0["fill"], d0["burst_diameter_m"]).statistic) < 0.03
    burst = stats.weibull_min(12.0, scale=1.02 * nominal).cdf
    assert stats.kstest(d["burst_diameter_m"], burst).pvalue > 1e-3
    np.testing.assert_array_equal(d["fill"], d0["fill"])
    old = v.to_json()
    del old["fill_burst_dependence"]
    legacy = vehicle.LearnedVehicle.from_json(old)
    assert legacy.fill_burst == FillBurstDependence()
    np.testing.assert_array_equal(draws(legacy)["burst_diameter_m"], d0["burst_diameter_m"])
