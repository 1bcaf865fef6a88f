"""The dependence between a learned vehicle's fill and its burst diameter.

The vehicle's fill population (:class:`habjax.populations.Population`, the fill's
residual about its free-lift-fraction line) and its burst law
(:class:`habjax.burst_law.BurstLaw`, the normal bursts' part) are fitted from the
same flights, and over the EOSS flights they are not independent: in every
leave-one-out training set the flights whose fill sits below the line burst at larger
diameters (over the normal bursts, sample correlation -0.6 to -0.98; a heavier, thicker
balloon of the same model would do both: less free lift, more latex to stretch). A
flight that is slow because its free lift is low then also bursts high, and its time to
burst (burst altitude over ascent rate) lies further out than independent draws put it.

The dependence is a Gaussian copula (the marginal laws stay the populations'): a member
draws its fill from a standard normal ``z_fill`` and its normal burst by the
inverse CDF of ``Phi(rho z_fill + sqrt(1 - rho^2) z')``. ``rho`` is estimated from the
training flights' fill residuals and the normal scores of their burst ratios under the
burst law's normal part (its family's, :mod:`habjax.burst_law`), and, with a handful
of flights, carried with its uncertainty: Fisher's
``atanh(r) ~ N(atanh(rho), 1 / (n - 3))`` (Fisher 1921, *Metron* 1, 3), so that with a flat
prior on ``atanh(rho)`` a member's ``rho`` is ``tanh`` of a draw of ``N(atanh r, 1 / (n -
3))`` (the posterior predictive, as the burst law's Weibull parameters are drawn). Fewer
than four normal bursts: no dependence (independent draws, as before).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import special

__all__ = ["FillBurstDependence", "fit_fill_burst_dependence"]

_R_MAX = 0.999  # |r| clipped below 1 before atanh (two or three collinear flights)


@dataclass(frozen=True)
class FillBurstDependence:
    """Posterior of the Gaussian copula's correlation between the fill's normal score and
    the normal burst's: ``atanh(rho) ~ N(fisher_z, fisher_z_sd^2)`` (module docstring);
    ``sample_corr`` the flights' ``r``, ``n`` how many normal bursts gave it.
    ``fisher_z_sd`` 0: no dependence."""

    fisher_z: float = 0.0
    fisher_z_sd: float = 0.0
    sample_corr: float = 0.0
    n: int = 0

    def mean_corr(self) -> float:
        """``E[rho]`` over the posterior (40 Gauss-Hermite nodes)."""
        t, w = np.polynomial.hermite_e.hermegauss(40)
        return float(np.sum(w * np.tanh(self.fisher_z + self.fisher_z_sd * t)) / np.sum(w))

    def to_json(self) -> dict[str, Any]:
        return {
            "copula": "gaussian",
            "of": "fill residual (log, about its covariate line) and normal-burst normal score",
            "fisher_z": self.fisher_z,
            "fisher_z_sd": self.fisher_z_sd,
            "mean_corr": self.mean_corr(),
            "sample_corr": self.sample_corr,
            "n": self.n,
        }

    @classmethod
    def from_json(cls, d: Any, where: str) -> FillBurstDependence:
        if not isinstance(d, dict):
            raise ValueError(f"{where}: must be an object")
        out: list[float] = []
        for key in ("fisher_z", "fisher_z_sd", "sample_corr", "n"):
            try:
                x = float(d[key])
            except KeyError:
                raise ValueError(f"{where}.{key}: missing") from None
            except (TypeError, ValueError):
                raise ValueError(f"{where}.{key}: must be a number, got {d[key]!r}") from None
            if not math.isfinite(x):
                raise ValueError(f"{where}.{key}: must be finite, got {d[key]!r}")
            out.append(x)
        if out[1] < 0 or out[3] < 0:
            raise ValueError(f"{where}.fisher_z_sd/n: must be >= 0")
        if not -1.0 <= out[2] <= 1.0:
            raise ValueError(f"{where}.sample_corr: must be in [-1, 1], got {out[2]!r}")
        return cls(out[0], out[1], out[2], int(out[3]))


def fit_fill_burst_dependence(
    fill_residual: Sequence[float] | np.ndarray,
    burst_ratio: Sequence[float] | np.ndarray,
    shape_k: float | None = None,
    scale_ratio: float | None = None,
    score: Callable[[np.ndarray], np.ndarray] | None = None,
) -> FillBurstDependence:
    """The copula's correlation posterior from the normal bursts' log-fill residuals and
    burst-diameter ratios, each ratio's normal score ``Phi^-1(F(ratio))`` under the
    burst law's normal part: ``score`` (the law's own,
    :meth:`habjax.burst_law.BurstLaw.normal_score`) or a Weibull of ``shape_k``,
    ``scale_ratio``; fewer than four flights or no variation: none."""
    e = np.asarray(fill_residual, float)
    x = np.asarray(burst_ratio, float)
    ok = np.isfinite(e) & np.isfinite(x) & (x > 0)
    e, x = e[ok], x[ok]
    if e.size < 4 or np.ptp(e) <= 0 or np.ptp(x) <= 0:
        return FillBurstDependence(n=int(e.size))
    if score is None:
        if shape_k is None or scale_ratio is None:
            raise ValueError("score: give the law's score or a Weibull's shape_k, scale_ratio")
        u = -np.expm1(-((x / scale_ratio) ** shape_k))
        z_b = special.ndtri(np.clip(u, 1e-12, 1.0 - 1e-12))
    else:
        z_b = np.asarray(score(x), float)
    r = float(np.corrcoef(e, z_b)[0, 1])
    z = math.atanh(min(max(r, -_R_MAX), _R_MAX))
    return FillBurstDependence(z, 1.0 / math.sqrt(e.size - 3.0), r, int(e.size))
