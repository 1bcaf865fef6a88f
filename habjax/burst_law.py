"""A learned vehicle's burst-diameter law: its family, chosen from the training flights.

The burst diameter, as a ratio to the catalogue's nominal burst diameter of each
flight's balloon, is a two-part law: with probability ``1 - early_fraction`` a *normal*
burst, with ``early_fraction`` an early one (a flawed or damaged balloon bursts anywhere
below where sound ones do: uniform from ``early_ratio_low`` of the nominal to the normal
part's 1 % quantile), fitted jointly by EM (:func:`habjax.populations.fit_burst_mixture`;
the fraction is the Jeffreys posterior mean ``(n_early + 1/2) / (n + 1)``).

The normal part's family is a property of the method, decided inside each fit from its
flights only (:func:`fit_burst_law`): Weibull (ASTRA's; Sobester et al. 2014, *J.
Aircraft* 51, 1151), log-normal or normal, whichever gives the two-part law the largest
maximised log-likelihood; the three have two parameters each, so the likelihood compares
them at equal parameter count. Why a choice at all: a Weibull of shape k ~ 14-19 is
left-skewed (a long lower tail, a short upper one), while burst diameters are positive
and, over the EOSS flights, right-skewed (in every leave-one-out training set three near
1.0 of nominal and two near 1.12); a latex balloon that is thicker than its siblings
stretches further, an upper-tail event the Weibull makes rare. Where the flights are
left-skewed the Weibull is kept.

Each family is then fitted as the method fits it, with a prior of ASTRA's spread and the
parameters' uncertainty carried into a new flight's draw (the posterior predictive, not
the plug-in law): the Weibull by MAP with a log-normal prior on k centred on ASTRA's
(:func:`habjax.populations.fit_weibull`) and its ``(ln k, ln lambda)`` posterior
(:func:`habjax.populations.weibull_parameter_posterior`); the log-normal (on ``ln``
ratio) and the normal (on the ratio) with a flat prior on the centre and a scaled
inverse-chi^2 prior on the variance, ``nu0 = 2`` degrees of freedom (about the Weibull
prior's 0.5 sd in ln k, as ``sd ln sigma ~ 1 / sqrt(2 nu0)``) at ASTRA's spread
(:data:`ASTRA_LOG_SD`: a Weibull of shape k has ``sd ln x = pi / (k sqrt 6)``). Given
``n`` normal bursts (responsibility-weighted) of mean ``m`` and sum of squares ``S``, the
variance's posterior is scaled inverse-chi^2 with ``nu = nu0 + n - 1`` and ``s^2 = (nu0
s0^2 + S) / nu``, the centre's ``N(m, sigma^2 / n)`` (Gelman et al., *Bayesian Data
Analysis*, 3rd ed., section 3.2, with a flat prior on the mean): a member draws
``sigma``, then the centre, then its burst, which makes the marginal a Student-t of
``nu`` degrees of freedom and scale ``s sqrt(1 + 1/n)`` (:meth:`BurstLaw.cdf_ratio`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import special, stats

from habjax.populations import (
    ASTRA_SCALE_RATIO,
    ASTRA_WEIBULL_K,
    EARLY_RATIO_LOW,
    _get,
    _num,
    burst_mixture_weights,
    fit_burst_mixture,
    fit_weibull,
    weibull_mean_sd,
    weibull_parameter_posterior,
    weibull_quantile,
)

__all__ = [
    "FAMILIES",
    "ASTRA_LOG_SD",
    "BurstLaw",
    "fit_burst_law",
    "family_log_likelihoods",
]

#: The normal-burst families, in the order of :attr:`BurstLaw.family_code`.
FAMILIES = ("weibull", "lognormal", "normal")
#: ASTRA's spread as an sd of ln(ratio): a Weibull of shape k has sd ln x = pi / (k sqrt 6).
ASTRA_LOG_SD = math.pi / (ASTRA_WEIBULL_K * math.sqrt(6.0))
PRIOR_DOF = 2.0  # nu0 of the variance's scaled inverse-chi^2 prior (module docstring)
_Q_EARLY = 0.01  # the early part ends at the normal part's 1 % quantile
_MAX_EARLY_START = 4  # EM starts with up to this many of the smallest ratios early


def _plugin_cdf(family: str, x: np.ndarray, a: float, b: float) -> np.ndarray:
    """CDF of the normal part with fixed parameters: Weibull ``(k, lambda)``,
    log-normal ``(median, sd ln)``, normal ``(mean, sd)``."""
    if family == "weibull":
        return -np.expm1(-((np.maximum(x, 0.0) / b) ** a))
    if family == "lognormal":
        return special.ndtr(np.log(np.maximum(x, 1e-300) / a) / b)
    return special.ndtr((x - a) / b)


def _plugin_pdf(family: str, x: np.ndarray, a: float, b: float) -> np.ndarray:
    if family == "weibull":
        z = x / b
        return (a / b) * z ** (a - 1.0) * np.exp(-(z**a))
    if family == "lognormal":
        return stats.norm.pdf(np.log(x / a) / b) / (b * x)
    return stats.norm.pdf((x - a) / b) / b


def _plugin_quantile(family: str, q: float, a: float, b: float) -> float:
    if family == "weibull":
        return weibull_quantile(a, b, q)
    if family == "lognormal":
        return float(a * math.exp(b * special.ndtri(q)))
    return float(a + b * special.ndtri(q))


def _weighted_fit(family: str, x: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Weighted maximum-likelihood parameters of one family (``_plugin_cdf``'s order)."""
    if family == "weibull":
        return fit_weibull(x, prior_log_sd=math.inf, weights=w)
    y = np.log(x) if family == "lognormal" else x
    m = float(np.sum(w * y) / np.sum(w))
    sd = math.sqrt(max(float(np.sum(w * (y - m) ** 2) / np.sum(w)), 1e-12))
    return (math.exp(m), sd) if family == "lognormal" else (m, sd)


def _mixture_em(
    family: str, x: np.ndarray, early_low: float
) -> tuple[float, float, float, np.ndarray, float]:
    """EM of the two-part law with the normal part of ``family`` at maximum likelihood:
    ``(a, b, early_fraction, responsibilities, log-likelihood)``, the best of the starts
    with none and with the ``j`` smallest ratios early (``j <= min(n / 3, 4)``: from
    all-normal alone, EM stays where the normal part has swallowed an early burst)."""
    starts = []
    for j in range(min(x.size // 3, _MAX_EARLY_START) + 1):
        w0 = np.ones_like(x)
        w0[np.argsort(x)[:j]] = 0.0
        starts.append(_em_from(family, x, early_low, w0))
    return max(starts, key=lambda r: r[4])


def _em_from(
    family: str, x: np.ndarray, early_low: float, w: np.ndarray, iterations: int = 100
) -> tuple[float, float, float, np.ndarray, float]:
    a, b = _weighted_fit(family, x, np.maximum(w, 1e-9))
    frac = 0.5 / (x.size + 1.0)
    for _ in range(iterations):
        a, b = _weighted_fit(family, x, np.maximum(w, 1e-9))
        hi = _plugin_quantile(family, _Q_EARLY, a, b)
        f_e = np.where((x >= early_low) & (x <= hi), 1.0 / max(hi - early_low, 1e-9), 0.0)
        f_m = _plugin_pdf(family, x, a, b)
        frac = (float(np.sum(1.0 - w)) + 0.5) / (x.size + 1.0)
        mix = (1.0 - frac) * f_m + frac * f_e
        w_new = (1.0 - frac) * f_m / np.maximum(mix, 1e-300)
        if np.allclose(w_new, w, atol=1e-10):
            break
        w = w_new
    return a, b, frac, w, float(np.sum(np.log(np.maximum(mix, 1e-300))))


def family_log_likelihoods(
    ratio: Sequence[float] | np.ndarray, early_low: float = EARLY_RATIO_LOW
) -> dict[str, float]:
    """The maximised log-likelihood of the two-part law with each normal-burst family
    (:data:`FAMILIES`; each by its own EM, maximum likelihood, no prior)."""
    xa = np.asarray(ratio, float)
    if xa.size == 0 or np.any(~(xa > 0)):
        raise ValueError("ratio: need positive values")
    return {f: _mixture_em(f, xa, early_low)[4] for f in FAMILIES}


@dataclass(frozen=True)
class BurstLaw:
    """Burst diameter ``D = ratio * D_nominal`` (or ``D`` itself with ``scale_m`` for a
    balloon with no nominal), the two-part law of the module docstring. ``family`` the
    normal part's: ``"weibull"`` (``shape_k``, ``scale_ratio``; ``log_k_sd``,
    ``log_scale_sd``, ``log_k_scale_corr`` the posterior of ``(ln k, ln scale)``, 0:
    none), ``"lognormal"`` (``scale_ratio`` the median, ``sd`` the posterior scale ``s``
    of ln ratio) or ``"normal"`` (``scale_ratio`` the mean, ``sd`` that of the ratio);
    for the last two ``dof`` the variance posterior's ``nu`` and ``n_eff`` the normal
    bursts' weight (the centre's sd is ``sigma / sqrt(n_eff)``). ``scale_m``: the
    centre in metres. ``selection``: each family's maximised log-likelihood."""

    shape_k: float
    scale_ratio: float
    scale_m: float
    prior_shape_k: float
    n: int
    early_fraction: float = 0.0
    early_ratio_low: float = EARLY_RATIO_LOW
    log_k_sd: float = 0.0
    log_scale_sd: float = 0.0
    log_k_scale_corr: float = 0.0
    family: str = "weibull"
    sd: float = 0.0
    dof: float = math.inf
    n_eff: float = math.inf
    selection: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"burst.distribution: {self.family!r}; allowed: {FAMILIES}")

    @property
    def family_code(self) -> int:
        return FAMILIES.index(self.family)

    def _ab(self, scale: float) -> tuple[float, float]:
        """The plug-in parameters for a centre ``scale`` (ratio or metres)."""
        if self.family == "weibull":
            return self.shape_k, scale
        if self.family == "lognormal":
            return scale, self.sd
        return scale, self.sd * scale / self.scale_ratio

    @property
    def mean_sd_ratio(self) -> tuple[float, float]:
        if self.family == "weibull":
            return weibull_mean_sd(self.shape_k, self.scale_ratio)
        if self.family == "lognormal":
            m = self.scale_ratio * math.exp(0.5 * self.sd**2)
            return m, m * math.sqrt(math.expm1(self.sd**2))
        return self.scale_ratio, self.sd

    def median(self, scale: float) -> float:
        """The plug-in normal part's median for a centre ``scale`` (ratio or metres)."""
        return _plugin_quantile(self.family, 0.5, *self._ab(scale))

    def early_range(self, scale: float) -> tuple[float, float]:
        """The early part's range for a normal part of centre ``scale`` (ratio or m)."""
        hi = _plugin_quantile(self.family, _Q_EARLY, *self._ab(scale))
        return self.early_ratio_low * scale / self.scale_ratio, hi

    def normal_score(self, ratio: np.ndarray) -> np.ndarray:
        """``Phi^-1`` of each ratio's plug-in normal-part CDF (the copula's scale)."""
        u = _plugin_cdf(self.family, np.asarray(ratio, float), *self._ab(self.scale_ratio))
        return np.asarray(special.ndtri(np.clip(u, 1e-12, 1.0 - 1e-12)))

    def normal_weights(self, ratio: np.ndarray) -> np.ndarray:
        """Each flight's responsibility of the normal part (near 0: an early burst)."""
        x = np.asarray(ratio, float)
        if self.family == "weibull":
            return burst_mixture_weights(
                x, self.shape_k, self.scale_ratio, self.early_fraction, self.early_ratio_low
            )
        lo, hi = self.early_range(self.scale_ratio)
        f_e = np.where((x >= lo) & (x <= hi), 1.0 / max(hi - lo, 1e-9), 0.0)
        num = (1.0 - self.early_fraction) * _plugin_pdf(self.family, x, *self._ab(self.scale_ratio))
        return np.asarray(num / np.maximum(num + self.early_fraction * f_e, 1e-300))

    def cdf_ratio(self, ratio: Any) -> Any:
        """P(burst ratio <= ``ratio``) under the two-part law, the normal part averaged
        over its parameters' posterior (Weibull: 20 x 20 Gauss-Hermite nodes; the
        others: their Student-t predictive, module docstring). A float for a number, an
        array for an array."""
        x = np.asarray(ratio, float)
        if self.family == "weibull":
            zk, zl, w = _gauss_hermite_2d(self.log_k_scale_corr)
            k = self.shape_k * np.exp(self.log_k_sd * zk)
            lam = self.scale_ratio * np.exp(self.log_scale_sd * zl)
            main = np.sum(w * -np.expm1(-((x[..., None] / lam) ** k)), axis=-1)
        else:
            log = self.family == "lognormal"
            y = np.log(np.maximum(x, 1e-300)) if log else x
            c = math.log(self.scale_ratio) if log else self.scale_ratio
            scale = self.sd * math.sqrt(1.0 + 1.0 / self.n_eff)
            main = stats.t.cdf((y - c) / scale, self.dof)
        lo, hi = self.early_range(self.scale_ratio)
        early = np.clip((x - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
        out = self.early_fraction * early + (1.0 - self.early_fraction) * main
        return float(out) if np.ndim(out) == 0 else out

    def to_json(self) -> dict[str, Any]:
        m, s = self.mean_sd_ratio
        common = {
            "distribution": self.family,
            "mean_ratio": m,
            "sd_ratio": s,
            "n": self.n,
            "early_fraction": self.early_fraction,
            "early_ratio_low": self.early_ratio_low,
            **({"selection_log_likelihood": dict(self.selection)} if self.selection else {}),
        }
        if self.family == "weibull":
            return {
                **common,
                "shape_k": self.shape_k,
                "scale_ratio": self.scale_ratio,
                "scale_m": self.scale_m,
                "prior_shape_k": self.prior_shape_k,
                "log_k_sd": self.log_k_sd,
                "log_scale_sd": self.log_scale_sd,
                "log_k_scale_corr": self.log_k_scale_corr,
            }
        centre = "median" if self.family == "lognormal" else "mean"
        return {
            **common,
            f"{centre}_ratio_center": self.scale_ratio,
            f"{centre}_m": self.scale_m,
            ("log_sd" if self.family == "lognormal" else "sd_ratio_scale"): self.sd,
            "posterior_dof": self.dof,
            "n_effective": self.n_eff,
            "prior_sd_dof": PRIOR_DOF,
            "prior_shape_k": self.prior_shape_k,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any], where: str) -> BurstLaw:
        fam = _get(d, "distribution", where)
        if fam not in FAMILIES:
            raise ValueError(f"{where}.distribution: {fam!r}; allowed: {', '.join(FAMILIES)}")
        sel = d.get("selection_log_likelihood", {})
        if not isinstance(sel, dict) or any(k not in FAMILIES for k in sel):
            raise ValueError(f"{where}.selection_log_likelihood: must map {FAMILIES} to numbers")
        selection = tuple((k, _num(sel, k, f"{where}.selection_log_likelihood")) for k in sel)
        early = (
            _num(d, "early_fraction", where, nonneg=True) if "early_fraction" in d else 0.0,
            _num(d, "early_ratio_low", where, positive=True)
            if "early_ratio_low" in d
            else EARLY_RATIO_LOW,
        )
        n = int(_num(d, "n", where, nonneg=True))
        if fam == "weibull":
            return cls(
                _num(d, "shape_k", where, positive=True),
                _num(d, "scale_ratio", where, positive=True),
                _num(d, "scale_m", where, positive=True),
                _num(d, "prior_shape_k", where, positive=True),
                n,
                *early,
                _num(d, "log_k_sd", where, nonneg=True) if "log_k_sd" in d else 0.0,
                _num(d, "log_scale_sd", where, nonneg=True) if "log_scale_sd" in d else 0.0,
                _corr(d, where),
                selection=selection,
            )
        centre = "median" if fam == "lognormal" else "mean"
        return cls(
            ASTRA_WEIBULL_K,
            _num(d, f"{centre}_ratio_center", where, positive=True),
            _num(d, f"{centre}_m", where, positive=True),
            _num(d, "prior_shape_k", where, positive=True),
            n,
            *early,
            family=fam,
            sd=_num(d, "log_sd" if fam == "lognormal" else "sd_ratio_scale", where, positive=True),
            dof=_num(d, "posterior_dof", where, positive=True),
            n_eff=_num(d, "n_effective", where, positive=True),
            selection=selection,
        )


def fit_burst_law(
    ratio: Sequence[float] | np.ndarray,
    diameter_m: Sequence[float] | np.ndarray,
    family: str | None = None,
    early_low: float = EARLY_RATIO_LOW,
) -> BurstLaw:
    """The burst law of flights' burst-diameter ``ratio`` to nominal (finite ones) and
    their ``diameter_m`` [m] (every flight's: the absolute centre's scale): the family
    by :func:`family_log_likelihoods` (``family`` given: that one), then fitted as the
    module docstring says. No finite ratio: ASTRA's Weibull."""
    r = np.asarray(ratio, float)
    r = r[np.isfinite(r)]
    d_med = float(np.median(np.asarray(diameter_m, float)))
    if r.size == 0:
        k = ASTRA_WEIBULL_K
        return BurstLaw(k, ASTRA_SCALE_RATIO, d_med / math.log(2.0) ** (1 / k), k, 0)
    ll = family_log_likelihoods(r, early_low)
    fam = family or max(FAMILIES, key=lambda f: ll[f])
    selection = tuple(ll.items())
    if fam == "weibull":  # MAP with ASTRA's prior on k, and the parameters' posterior
        k, lam, early = fit_burst_mixture(r, early_low)
        unc = weibull_parameter_posterior(r, burst_mixture_weights(r, k, lam, early, early_low))
        lam_m = d_med / math.log(2.0) ** (1.0 / k)  # absolute, same shape
        return BurstLaw(k, lam, lam_m, ASTRA_WEIBULL_K, r.size, early, early_low, *unc,
                        selection=selection)  # fmt: skip
    _, _, early, w, _ = _mixture_em(fam, r, early_low)
    y = np.log(r) if fam == "lognormal" else r
    n_eff = float(np.sum(w))
    m = float(np.sum(w * y) / n_eff)
    ss = float(np.sum(w * (y - m) ** 2))
    s0 = ASTRA_LOG_SD if fam == "lognormal" else ASTRA_LOG_SD * math.exp(m)
    nu = PRIOR_DOF + max(n_eff - 1.0, 0.0)
    s = math.sqrt((PRIOR_DOF * s0 * s0 + ss) / nu)
    centre = math.exp(m) if fam == "lognormal" else m
    return BurstLaw(
        ASTRA_WEIBULL_K,
        centre,
        d_med,
        ASTRA_WEIBULL_K,
        r.size,
        early,
        early_low,
        family=fam,
        sd=s,
        dof=nu,
        n_eff=max(n_eff, 1e-6),
        selection=selection,
    )


def _corr(d: dict[str, Any], where: str) -> float:
    if "log_k_scale_corr" not in d:
        return 0.0
    r = _num(d, "log_k_scale_corr", where)
    if not -1.0 <= r <= 1.0:
        raise ValueError(f"{where}.log_k_scale_corr: must be in [-1, 1], got {r!r}")
    return r


def _gauss_hermite_2d(corr: float, n: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nodes ``(z1, z2)`` and weights of a standard bivariate normal of correlation
    ``corr`` (``n x n`` Gauss-Hermite product rule)."""
    t, w = np.polynomial.hermite_e.hermegauss(n)
    w = w / w.sum()
    a, b = np.meshgrid(t, t, indexing="ij")
    z2 = corr * a + math.sqrt(max(1.0 - corr * corr, 0.0)) * b
    return a.ravel(), z2.ravel(), np.outer(w, w).ravel()
