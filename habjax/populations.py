"""Population estimates for learned vehicles: what a handful of flights says about a
quantity that changes from flight to flight.

* :func:`hierarchical_normal`: the normal-normal random-effects model (the flights'
  fitted values ``x_i`` with Laplace sigmas ``s_i`` as draws of ``N(mu, tau^2 + s_i^2)``;
  DerSimonian and Laird 1986, *Controlled Clinical Trials* 7, 177), restricted ML;
* :func:`hierarchical_regression`: the same with a covariate (the fill on the logged
  free-lift fraction, :func:`free_lift_fraction`);
* :func:`fit_weibull`: the burst-diameter ratio's Weibull law as in ASTRA (Sobester et
  al. 2014, *J. Aircraft* 51, 1151; shape k = 14.36), maximum a posteriori with a
  log-normal prior on k centred on ASTRA's; :func:`fit_burst_mixture`: that law with an
  early-burst part (EM; the early fraction's Jeffreys posterior mean);
  :func:`weibull_parameter_posterior`: the uncertainty of that Weibull's ``(ln k, ln
  lambda)`` (posterior moments on a grid), which the burst law's predictive draws carry;
* Student-t predictive laws of a new flight's fill and CdA (:attr:`Population.dof`,
  :func:`student_t_scale`): the scatter of a few flights is itself uncertain;
* :class:`Population`: a fitted distribution as stored in ``vehicle.json``
  (:mod:`habjax.learned`), with its JSON reader; the burst law and its family are
  :mod:`habjax.burst_law`'s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import optimize, special

__all__ = [
    "ASTRA_WEIBULL_K",
    "ASTRA_SCALE_RATIO",
    "Population",
    "fit_weibull",
    "fit_burst_mixture",
    "burst_mixture_weights",
    "weibull_parameter_posterior",
    "weibull_quantile",
    "student_t_scale",
    "free_lift_fraction",
    "hierarchical_normal",
    "hierarchical_regression",
    "weibull_mean_sd",
]

ASTRA_WEIBULL_K = 14.3577  # ASTRA available_balloons_parachutes: shape of every balloon
ASTRA_SCALE_RATIO = 1.1224  # ASTRA: Weibull lambda / nominal burst diameter (TA1500)
_PRIOR_LOG_K_SD = 0.5
# Lower end of the early-burst part of the burst law, as a fraction of the nominal burst
# diameter: a balloon that bursts at half its nominal diameter has lost ~7/8 of its gas
# volume capacity; EOSS-323 burst at 0.67.
EARLY_RATIO_LOW = 0.5


def _get(d: Any, key: str, where: str) -> Any:
    if not isinstance(d, dict) or key not in d:
        raise ValueError(f"{where}.{key}: missing")
    return d[key]


def _num(
    d: dict[str, Any], key: str, where: str, positive: bool = False, nonneg: bool = False
) -> float:
    v = _get(d, key, where)
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{where}.{key}: must be a number, got {v!r}") from None
    if not math.isfinite(x) or (positive and x <= 0) or (nonneg and x < 0):
        rule = "> 0" if positive else ">= 0" if nonneg else "finite"
        raise ValueError(f"{where}.{key}: must be {rule}, got {v!r}")
    return x


def hierarchical_normal(
    x: Sequence[float] | np.ndarray, s: Sequence[float] | np.ndarray
) -> tuple[float, float]:
    """REML ``(mu, tau)`` of ``x_i ~ N(mu, tau^2 + s_i^2)`` (random effects; tau >= 0).

    ``tau`` maximises the restricted likelihood (the marginal one plus ``-1/2 ln sum
    w_i``, ``w_i = 1 / (tau^2 + s_i^2)``: the mean's own uncertainty, so that without
    errors ``tau`` is the ``n - 1`` sd, the scale a Student-t predictive of ``n - 1``
    degrees of freedom needs; plain ML gives the ``n``-divisor sd, too narrow by
    ``sqrt((n - 1) / n)``; Viechtbauer 2005, *J. Educ. Behav. Stat.* 30, 261); ``mu`` is
    the precision-weighted mean at it (a 1-D bounded search); one value gives ``(x, 0)``.
    """
    xa = np.asarray(x, float)
    sa = np.where(np.isfinite(np.asarray(s, float)), np.asarray(s, float), 0.0)
    if xa.size == 0:
        raise ValueError("x: need at least one value")
    if xa.size == 1:
        return float(xa[0]), 0.0

    def mu_of(tau: float) -> float:
        w = 1.0 / np.maximum(tau * tau + sa * sa, 1e-300)
        return float(np.sum(w * xa) / np.sum(w))

    def nll(log_tau: float) -> float:
        tau = math.exp(log_tau)
        v = tau * tau + sa * sa
        return float(0.5 * (np.sum(np.log(v) + (xa - mu_of(tau)) ** 2 / v) + np.log(np.sum(1 / v))))

    tau = _ml_tau(nll, xa, sa)
    return mu_of(tau), tau


def _ml_tau(nll: Any, xa: np.ndarray, sa: np.ndarray) -> float:
    """The between-flight scatter tau >= 0 minimising ``nll(log tau)``: a bounded search
    over six decades below to one above the data's spread; 0 where it runs to the floor."""
    spread = float(np.std(xa)) + float(np.max(sa)) + 1e-12
    res = optimize.minimize_scalar(
        nll, bounds=(math.log(spread * 1e-6), math.log(spread * 10)), method="bounded"
    )
    tau = math.exp(float(res.x))
    return 0.0 if tau < spread * 1e-5 else tau


def hierarchical_regression(
    x: Sequence[float] | np.ndarray,
    s: Sequence[float] | np.ndarray,
    c: Sequence[float] | np.ndarray,
) -> tuple[float, float, float, float]:
    """``(mu, slope, tau, c_center)`` of ``x_i ~ N(mu + slope (c_i - c_center), tau^2 +
    s_i^2)``: :func:`hierarchical_normal` with a covariate ``c`` (``c_center`` its mean).

    For each ``tau`` the line is the weighted least-squares one; ``tau`` maximises the
    profile likelihood, then is scaled by ``sqrt(n / (n - 2))`` (two fitted line
    parameters: the unbiased residual variance; fewer than three values or a constant
    covariate give the plain :func:`hierarchical_normal` with slope 0).
    """
    xa = np.asarray(x, float)
    sa = np.where(np.isfinite(np.asarray(s, float)), np.asarray(s, float), 0.0)
    ca = np.asarray(c, float)
    center = float(np.mean(ca)) if ca.size else 0.0
    if xa.size < 3 or float(np.ptp(ca)) <= 0.0:
        mu, tau = hierarchical_normal(xa, sa)
        return mu, 0.0, tau, center
    d = ca - center

    def line(tau: float) -> tuple[float, float, np.ndarray]:
        w = 1.0 / np.maximum(tau * tau + sa * sa, 1e-300)
        a = np.array([[w.sum(), (w * d).sum()], [(w * d).sum(), (w * d * d).sum()]])
        mu, slope = np.linalg.solve(a, np.array([(w * xa).sum(), (w * d * xa).sum()]))
        return float(mu), float(slope), w

    def nll(log_tau: float) -> float:
        tau = math.exp(log_tau)
        mu, slope, w = line(tau)
        r = xa - mu - slope * d
        return float(0.5 * np.sum(-np.log(w) + w * r * r))

    tau = _ml_tau(nll, xa, sa)
    mu, slope, _ = line(tau)
    return mu, slope, tau * math.sqrt(xa.size / (xa.size - 2.0)), center


def free_lift_fraction(
    neck_lift_kg: float, balloon_mass_kg: float, payload_mass_kg: float
) -> float:
    """Free lift over gross lift ``(L - m_payload) / (L + m_balloon)`` [-] of a neck lift
    ``L`` [kg]: the covariate of a vehicle's fill population."""
    return (neck_lift_kg - payload_mass_kg) / (neck_lift_kg + balloon_mass_kg)


def fit_weibull(
    x: Sequence[float] | np.ndarray,
    prior_k: float = ASTRA_WEIBULL_K,
    prior_log_sd: float = _PRIOR_LOG_K_SD,
    weights: Sequence[float] | np.ndarray | None = None,
) -> tuple[float, float]:
    """MAP ``(k, lambda)`` of a Weibull law for positive ``x``, log-normal prior on ``k``.

    Log-likelihood ``sum w (ln(k/l) + (k-1) ln(x/l) - (x/l)^k)`` (``weights`` w, default
    1); for a given ``k`` the best ``l = (sum w x^k / sum w)^(1/k)``; ``ln k`` is searched
    in [ln 1, ln 100] with the prior ``N(ln prior_k, prior_log_sd^2)`` (``prior_log_sd``
    inf: plain ML).
    """
    xa = np.asarray(x, float)
    if xa.size == 0 or np.any(~(xa > 0)):
        raise ValueError("x: need positive values")
    wa = np.ones_like(xa) if weights is None else np.asarray(weights, float)

    def lam(k: float) -> float:
        return float((np.sum(wa * xa**k) / np.sum(wa)) ** (1.0 / k))

    def neg_post(log_k: float) -> float:
        k = math.exp(log_k)
        lm = lam(k)
        ll = np.sum(wa * (math.log(k / lm) + (k - 1.0) * np.log(xa / lm) - (xa / lm) ** k))
        prior = 0.0
        if math.isfinite(prior_log_sd):
            prior = 0.5 * ((log_k - math.log(prior_k)) / prior_log_sd) ** 2
        return float(-ll + prior)

    res = optimize.minimize_scalar(neg_post, bounds=(0.0, math.log(100.0)), method="bounded")
    k = math.exp(float(res.x))
    return k, lam(k)


def student_t_scale(key: Any, dof: Any, shape: tuple[int, ...] = ()) -> Any:
    """A factor that turns a standard normal draw into a Student-t draw of ``dof`` degrees
    of freedom (``sqrt(dof / chi2_dof)``, ``chi2 = 2 Gamma(dof / 2)``); 1 for ``dof``
    inf (the normal). jax; traced."""
    import jax
    import jax.numpy as jnp

    finite = jnp.isfinite(dof)
    a = jnp.where(finite, dof / 2.0, 1.0)
    g = jax.random.gamma(key, a, shape, dtype=jnp.asarray(dof).dtype)
    return jnp.where(finite, jnp.sqrt(a / jnp.maximum(g, 1e-300)), 1.0)


def weibull_quantile(k: float, lam: float, q: float) -> float:
    """The ``q`` quantile of a Weibull(k, lambda) law: ``lambda (-ln(1 - q))^(1/k)``."""
    return float(lam * (-math.log1p(-q)) ** (1.0 / k))


def fit_burst_mixture(
    ratio: Sequence[float] | np.ndarray,
    early_low: float = EARLY_RATIO_LOW,
    iterations: int = 50,
) -> tuple[float, float, float]:
    """``(k, lambda, early_fraction)`` of the burst-diameter ratio's two-part law: a
    Weibull(k, lambda) of the normal bursts (:func:`fit_weibull`, ASTRA's prior on k)
    and, with probability ``early_fraction``, an early burst uniform on ``[early_low,
    q01]`` (``q01`` the Weibull's 1 % quantile: a flaw or an under-filled balloon bursts
    anywhere below where sound balloons burst). EM: each flight's responsibility of the
    normal part weights the Weibull fit; the fraction is the posterior mean under
    Jeffreys' Beta(1/2, 1/2) prior, ``(n_early + 1/2) / (n + 1)``, so that flights with
    no early burst still leave it a probability, as a handful of flights must."""
    xa = np.asarray(ratio, float)
    if xa.size == 0 or np.any(~(xa > 0)):
        raise ValueError("ratio: need positive values")
    w = np.ones_like(xa)
    k, lam = fit_weibull(xa)
    frac = 0.5 / (xa.size + 1.0)
    for _ in range(iterations):
        k, lam = fit_weibull(xa, weights=np.maximum(w, 1e-9))
        hi = weibull_quantile(k, lam, 0.01)
        f_e = np.where((xa >= early_low) & (xa <= hi), 1.0 / max(hi - early_low, 1e-9), 0.0)
        z = xa / lam
        f_m = (k / lam) * z ** (k - 1.0) * np.exp(-(z**k))
        frac = (float(np.sum(1.0 - w)) + 0.5) / (xa.size + 1.0)
        w_new = (1.0 - frac) * f_m / np.maximum((1.0 - frac) * f_m + frac * f_e, 1e-300)
        if np.allclose(w_new, w, atol=1e-10):
            break
        w = w_new
    return k, lam, frac


def burst_mixture_weights(
    ratio: Sequence[float] | np.ndarray,
    k: float,
    lam: float,
    early_fraction: float,
    early_low: float = EARLY_RATIO_LOW,
) -> np.ndarray:
    """Each flight's responsibility of the normal (Weibull) part of the two-part law
    :func:`fit_burst_mixture` found: 1 for a burst only the Weibull explains, near 0 for
    an early one."""
    xa = np.asarray(ratio, float)
    hi = weibull_quantile(k, lam, 0.01)
    f_e = np.where((xa >= early_low) & (xa <= hi), 1.0 / max(hi - early_low, 1e-9), 0.0)
    z = xa / lam
    f_m = (k / lam) * z ** (k - 1.0) * np.exp(-(z**k))
    num = (1.0 - early_fraction) * f_m
    return np.asarray(num / np.maximum(num + early_fraction * f_e, 1e-300))


def weibull_parameter_posterior(
    x: Sequence[float] | np.ndarray,
    weights: Sequence[float] | np.ndarray | None = None,
    prior_k: float = ASTRA_WEIBULL_K,
    prior_log_sd: float = _PRIOR_LOG_K_SD,
    n_grid: int = 241,
) -> tuple[float, float, float]:
    """``(sd of ln k, sd of ln lambda, their correlation)`` of the Weibull's posterior
    given ``x`` (the likelihood and prior of :func:`fit_weibull`, flat in ``ln lambda``):
    its moments on a grid about the MAP, ``+-8`` asymptotic sds each way (for many
    values the maximum-likelihood covariance of Cohen 1965, *Technometrics* 7, 579:
    ``var(ln k) = 0.608 / n``, ``var(ln lambda) = 1.109 / (k^2 n)``, correlation
    0.313). A burst law drawn from a handful of flights is uncertain in its shape and
    scale; a new balloon's burst diameter is the Weibull averaged over them (the
    posterior predictive, as the fill's Student-t law averages over its scatter)."""
    xa = np.asarray(x, float)
    wa = np.ones_like(xa) if weights is None else np.asarray(weights, float)
    n = float(np.sum(wa))
    if xa.size == 0 or n <= 0:
        return 0.0, 0.0, 0.0
    k0, lam0 = fit_weibull(xa, prior_k, prior_log_sd, wa)
    sk = math.sqrt(0.608 / n)
    if math.isfinite(prior_log_sd):
        sk = 1.0 / math.sqrt(1.0 / sk**2 + 1.0 / prior_log_sd**2)
    sl = math.sqrt(1.109 / n) / k0
    lk = math.log(k0) + 8.0 * sk * np.linspace(-1.0, 1.0, n_grid)
    ll = math.log(lam0) + 8.0 * sl * np.linspace(-1.0, 1.0, n_grid)
    log_k, log_l = np.meshgrid(lk, ll, indexing="ij")
    kk, lm = np.exp(log_k), np.exp(log_l)
    logp = np.zeros_like(kk)
    for xi, wi in zip(xa, wa, strict=True):
        z = xi / lm
        logp += wi * (np.log(kk / lm) + (kk - 1.0) * np.log(z) - z**kk)
    if math.isfinite(prior_log_sd):
        logp -= 0.5 * ((log_k - math.log(prior_k)) / prior_log_sd) ** 2
    w = np.exp(logp - logp.max())
    w /= w.sum()
    mk, ml = float(np.sum(w * log_k)), float(np.sum(w * log_l))
    vk = float(np.sum(w * (log_k - mk) ** 2))
    vl = float(np.sum(w * (log_l - ml) ** 2))
    c = float(np.sum(w * (log_k - mk) * (log_l - ml)))
    return math.sqrt(vk), math.sqrt(vl), c / math.sqrt(max(vk * vl, 1e-300))


def weibull_mean_sd(k: float, lam: float) -> tuple[float, float]:
    """Mean and standard deviation of a Weibull(k, lambda) law."""
    g1 = special.gamma(1.0 + 1.0 / k)
    g2 = special.gamma(1.0 + 2.0 / k)
    return float(lam * g1), float(lam * math.sqrt(max(g2 - g1 * g1, 0.0)))


@dataclass(frozen=True)
class Population:
    """A per-flight quantity over flights: ``"lognormal"`` (``center`` the median,
    sds of the log) or ``"normal"`` (``center`` the mean, sds in the quantity's unit);
    ``sd_between`` the between-flight scatter, ``sd_within`` the flights' mean fit sigma."""

    distribution: str
    center: float
    sd_between: float
    sd_within: float
    n: int
    # Optional covariate (the fill's: the logged free-lift fraction): the centre (log
    # centre for log-normal) moves by ``slope * (c - covariate_center)``, ``c`` clipped to
    # ``covariate_range`` (no extrapolation beyond the flights seen).
    covariate: str | None = None
    slope: float = 0.0
    covariate_center: float = 0.0
    covariate_range: tuple[float, float] = (0.0, 0.0)
    covariate_sd: float = 0.0  # the covariate's sd over the flights
    # Degrees of freedom of the predictive law of a new flight (inf: normal). With the
    # scatter estimated from n flights, a new flight's value is Student-t with n - p
    # degrees of freedom (p: fitted centre and slope) and scale ``sd sqrt(1 + h)``, h the
    # leverage ``1/n + (c - c_mean)^2 / sum (c_i - c_mean)^2`` (Gelman et al., Bayesian
    # Data Analysis, 3rd ed., sections 3.2 and 14.2): heavier tails than the normal, as
    # few flights warrant, and wider towards the edge of the covariate range.
    dof: float = math.inf

    def predictive_sd(self, c: float | None) -> float:
        """The scale of a new flight's value about :meth:`center_at` ``c``:
        :meth:`sd_at`, times ``sqrt(1 + h)`` (module comment at :attr:`dof`) where the
        law is a Student-t (``c`` clipped to the covariate range as the centre is)."""
        sd = self.sd_at(c)
        if not math.isfinite(self.dof):
            return sd
        h = 1.0 / max(self.n, 1)
        if self.covariate is not None and c is not None and math.isfinite(c):
            lo, hi = self.covariate_range
            ss = self.n * self.covariate_sd**2
            if ss > 0:
                h += (min(max(c, lo), hi) - self.covariate_center) ** 2 / ss
        return sd * math.sqrt(1.0 + h)

    def sd_at(self, c: float | None) -> float:
        """The scatter about :meth:`center_at` ``c``: ``sd_between``, or, for a flight
        whose covariate is unknown (None), that plus what the covariate explains
        (``hypot(sd_between, slope * covariate_sd)``)."""
        if self.covariate is None or (c is not None and math.isfinite(c)):
            return self.sd_between
        return math.hypot(self.sd_between, self.slope * self.covariate_sd)

    @classmethod
    def from_flights(
        cls,
        values: Sequence[float] | np.ndarray,
        sigmas: Sequence[float] | np.ndarray,
        log: bool,
        covariate: tuple[str, Sequence[float]] | None = None,
    ) -> Population:
        v = np.asarray(values, float)
        s = np.asarray(sigmas, float)
        if log:
            x, sx = np.log(v), s / v
        else:
            x, sx = v, s
        sw = float(np.sqrt(np.nanmean(sx * sx))) if np.isfinite(sx).any() else 0.0
        extra: dict[str, Any] = {"dof": max(float(v.size - 1), 1.0)}
        if covariate is None:
            mu, tau = hierarchical_normal(x, sx)
        else:
            name, c = covariate
            ca = np.asarray(c, float)
            mu, slope, tau, c0 = hierarchical_regression(x, sx, ca)
            extra = {
                "dof": max(float(v.size - 2), 1.0),
                "covariate": name,
                "slope": slope,
                "covariate_center": c0,
                "covariate_range": (float(ca.min()), float(ca.max())),
                "covariate_sd": float(np.std(ca)),
            }
        return cls(
            "lognormal" if log else "normal",
            float(math.exp(mu)) if log else mu,
            tau,
            sw,
            int(v.size),
            **extra,
        )

    def center_at(self, c: float | None) -> float:
        """The centre (median / mean) for covariate value ``c`` (None: at its centre)."""
        if self.covariate is None or c is None or not math.isfinite(c):
            return self.center
        lo, hi = self.covariate_range
        shift = self.slope * (min(max(c, lo), hi) - self.covariate_center)
        return (
            self.center * math.exp(shift)
            if self.distribution == "lognormal"
            else (self.center + shift)
        )

    def _covariate_json(self) -> dict[str, Any]:
        t = {"student_t_dof": self.dof} if math.isfinite(self.dof) else {}
        if self.covariate is None:
            return t
        return {
            **t,
            "covariate": self.covariate,
            "slope": self.slope,
            "covariate_center": self.covariate_center,
            "covariate_range": list(self.covariate_range),
            "covariate_sd": self.covariate_sd,
        }

    def to_json(self) -> dict[str, Any]:
        if self.distribution == "lognormal":
            return {
                "distribution": "lognormal",
                "median": self.center,
                "log_sd_between": self.sd_between,
                "log_sd_within": self.sd_within,
                "n": self.n,
                **self._covariate_json(),
            }
        return {
            "distribution": "normal",
            "mean": self.center,
            "sd_between": self.sd_between,
            "sd_within": self.sd_within,
            "n": self.n,
            **self._covariate_json(),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any], where: str) -> Population:
        dist = _get(d, "distribution", where)
        extra: dict[str, Any] = {}
        if "student_t_dof" in d:
            extra["dof"] = _num(d, "student_t_dof", where, positive=True)
        if d.get("covariate") is not None:
            rng = _get(d, "covariate_range", where)
            if not (isinstance(rng, list) and len(rng) == 2):
                raise ValueError(f"{where}.covariate_range: must be [low, high]")
            extra |= {
                "covariate": str(d["covariate"]),
                "slope": _num(d, "slope", where),
                "covariate_center": _num(d, "covariate_center", where),
                "covariate_range": (
                    _num({"v": rng[0]}, "v", f"{where}.covariate_range"),
                    _num({"v": rng[1]}, "v", f"{where}.covariate_range"),
                ),
                "covariate_sd": _num(d, "covariate_sd", where, nonneg=True)
                if "covariate_sd" in d
                else 0.0,
            }
        if dist == "lognormal":
            return cls(
                dist,
                _num(d, "median", where, positive=True),
                _num(d, "log_sd_between", where, nonneg=True),
                _num(d, "log_sd_within", where, nonneg=True),
                int(_num(d, "n", where, nonneg=True)),
                **extra,
            )
        if dist == "normal":
            return cls(
                dist,
                _num(d, "mean", where),
                _num(d, "sd_between", where, nonneg=True),
                _num(d, "sd_within", where, nonneg=True),
                int(_num(d, "n", where, nonneg=True)),
                **extra,
            )
        raise ValueError(f"{where}.distribution: {dist!r}; allowed: lognormal, normal")
