"""Learned vehicles: what a fit found, as a file a prediction can use (``vehicle.json``).

A vehicle is a balloon-and-parachute rig as flown: the ascent drag law shared by its
flights (with the fit's covariance) and the *population* of the quantities that change
from flight to flight (fill correction, the parachute's sea-level CdA and its altitude
slope, burst diameter). Each per-flight quantity is summarised hierarchically:
the flights' fitted values ``x_i`` with their Laplace sigmas ``s_i`` are taken as draws
of ``N(mu, tau^2 + s_i^2)`` and ``mu`` and the between-flight scatter ``tau`` are the
restricted maximum-likelihood values (the normal-normal random-effects model;
DerSimonian and Laird 1986, *Controlled Clinical Trials* 7, 177; REML so that ``tau`` is
the ``n - 1`` scatter a Student-t of ``n - 1`` dof needs), on the log scale for positive
quantities. The burst diameter, as a ratio to the catalogue's nominal burst diameter of
each flight's balloon (so it transfers between sizes), follows a two-part law
(:mod:`habjax.burst_law`): normal bursts of a family chosen from the fit's flights by
likelihood (Weibull as in ASTRA, Sobester et al. 2014, *J. Aircraft* 51, 1151, shape k
= 14.36; log-normal; normal: two parameters each), each with a prior of ASTRA's spread
so that five or six flights do not claim a sharper law than the many bursts ASTRA's
value came from, and beside them an early-burst part (a flawed or damaged balloon
bursts anywhere below where sound ones do: uniform from half the nominal diameter to
the normal part's 1 % quantile) whose probability is the Jeffreys posterior mean of the
flights' early bursts, fitted jointly by EM, so a handful of normal bursts still leaves
an early one a probability; a new burst is drawn from the normal part averaged over its
parameters' posterior (five normal bursts pin the centre to ~3 % and the spread to
~30 %, which widens the law's tails). A new flight's fill
and CdA are Student-t on the log scale (n - 2 and n - 1 degrees of freedom,
scale ``tau sqrt(1 + 1/n)``): the predictive law of one more draw when the scatter
itself is estimated from n flights.

The parachute's population is of its sea-level CdA [m^2] itself, not per kilogram of
payload: CdA is the canopy's (area times its drag coefficient), a part of the rig like
the balloon, and a heavier payload under the same canopy falls faster (v ~ sqrt(m /
CdA)). Per kilogram presumed that a team resizes its parachute to every payload, which
the EOSS logs contradict: the 3000 g flight (EOSS-338, 9.5 kg below the neck against
4.9-6.1 kg) flew the lightest parachute logged (``weights.parachute`` 1.15 lb, as
EOSS-325's; metadata.csv), and its CdA per kilogram was 0.62 m^2/kg against the 1500 g
flights' 0.85-1.07, while its CdA (5.8 m^2) lies among theirs (4.8-6.5 m^2). Files
written before (``cda_per_kg_m2_kg``) are still read with their per-kilogram meaning.

The ensemble draws every member's drag parameters from the multivariate normal of the
fit (unconstrained: log Cds, log width; the curve's covariance given the per-flight
values, since its level and the fills are degenerate: see
:func:`_conditional_covariances`), and its fill, CdA and burst diameter from these
distributions (:class:`VehiclePrior`, :meth:`VehiclePrior.draw`), instead of the
hand-set :class:`habjax.ensemble.Uncertainty` fractions for those quantities. Fill and
normal burst are not drawn independently: over the EOSS flights a fill below its line
goes with a larger burst diameter, and a Gaussian copula with the correlation the
training flights show (its Fisher-z posterior, :mod:`habjax.copula`) carries that.

File schema (``"schema": "habjax-vehicle/1"``; every number SI, units in the names):
``name``, ``habjax_version``, ``created_utc``; ``ascent_drag``: ``law`` (``"crisis"`` or
``"constant"``), ``names``, ``values``, ``log_scale`` (which are fitted as logs),
``covariance`` (of the unconstrained parameters, names order); ``fill``,
``parachute_cda_m2`` (the parachute's sea-level CdA [m^2]; files before it carry
``cda_per_kg_m2_kg``, per kg of payload, read as such): ``{"distribution": "lognormal",
"median", "log_sd_between", "log_sd_within", "n", "student_t_dof"}`` (the last optional;
absent: log-normal);
``cda_slope``: ``{"distribution": "normal", "mean", "sd_between", "sd_within", "n"}``;
``burst``: ``{"distribution": "weibull", "shape_k", "scale_ratio", "mean_ratio",
"sd_ratio", "prior_shape_k", "n", "scale_m", "early_fraction", "early_ratio_low",
"log_k_sd", "log_scale_sd", "log_k_scale_corr", "selection_log_likelihood"}``
(``scale_m``: the Weibull scale of the absolute diameter, for a balloon without a
catalogue value; the early part, the parameters' posterior sds and correlation and the
family selection optional, absent: 0 / none), or for ``"lognormal"`` (``"normal"``)
``"median_ratio_center"``, ``"median_m"``, ``"log_sd"`` (``"mean_ratio_center"``,
``"mean_m"``, ``"sd_ratio_scale"``), ``"posterior_dof"``, ``"n_effective"`` and the
common keys (:class:`habjax.burst_law.BurstLaw`);
``fill_burst_dependence``: ``{"copula": "gaussian", "fisher_z", "fisher_z_sd",
"mean_corr", "sample_corr", "n"}`` (optional; absent: independent);
``flights``: one object per flight (name, format, masses, gas, balloon, fitted values and
sigmas, burst altitude); ``fit``: the settings and convergence of the fit.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from habjax import balloon as bmod
from habjax import drag as hdrag
from habjax.burst_law import BurstLaw, fit_burst_law
from habjax.copula import FillBurstDependence, fit_fill_burst_dependence
from habjax.populations import (
    ASTRA_WEIBULL_K,
    Population,
    _get,
    fit_burst_mixture,
    fit_weibull,
    free_lift_fraction,
    hierarchical_normal,
    hierarchical_regression,
    student_t_scale,
    weibull_mean_sd,
    weibull_parameter_posterior,
)

__all__ = [
    "SCHEMA",
    "ASTRA_WEIBULL_K",
    "Population",
    "BurstLaw",
    "LearnedVehicle",
    "VehiclePrior",
    "DRAG_NAMES",
    "hierarchical_normal",
    "hierarchical_regression",
    "free_lift_fraction",
    "fit_weibull",
    "fit_burst_mixture",
    "fit_burst_law",
    "weibull_mean_sd",
    "weibull_parameter_posterior",
    "vehicle_from_fit",
    "read_vehicle",
    "write_vehicle",
]

SCHEMA = "habjax-vehicle/1"
# The drag parameters of each law, in the order of the file's ascent_drag.names: the
# fitted leaves of the law's class (habjax.drag.FitBound labels, field order) and which
# of them are fitted as logs.
_LAWS: dict[str, type[hdrag.AscentDrag]] = {"constant": hdrag.ConstantCd, "crisis": hdrag.CrisisCd}
DRAG_NAMES = {k: tuple(b.label for b in c.fit_bounds.values()) for k, c in _LAWS.items()}
DRAG_LOG = {k: tuple(b.log for b in c.fit_bounds.values()) for k, c in _LAWS.items()}


def _version() -> str:
    from habjax import __version__

    return __version__


# --------------------------------------------------------------------------------------
# The vehicle
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LearnedVehicle:
    """A learned vehicle (module docstring). Read and write with :func:`read_vehicle`,
    :func:`write_vehicle`; build from a joint fit with :func:`vehicle_from_fit`."""

    name: str
    drag_law: str
    drag_names: tuple[str, ...]
    drag_values: tuple[float, ...]
    drag_log_scale: tuple[bool, ...]
    drag_covariance: np.ndarray  # unconstrained parameters, drag_names order
    fill: Population
    cda: Population  # the parachute's sea-level CdA [m^2] (per kg: [m^2/kg], below)
    cda_slope: Population
    burst: BurstLaw
    # The Gaussian copula of fill and normal burst (habjax.copula; default: independent).
    fill_burst: FillBurstDependence = field(default_factory=FillBurstDependence)
    # True for a file of the earlier schema: ``cda`` per kg of payload [m^2/kg].
    cda_per_payload_kg: bool = False
    flights: list[dict[str, Any]] = field(default_factory=list)
    fit: dict[str, Any] = field(default_factory=dict)
    habjax_version: str = field(default_factory=_version)
    created_utc: str = field(
        default_factory=lambda: _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()
    )
    source: str = field(default="", compare=False)  # the file it was read from ("": none)

    def __post_init__(self) -> None:
        names = DRAG_NAMES.get(self.drag_law)
        if names is not None and tuple(self.drag_names) != names:
            raise ValueError(
                f"ascent_drag.names: {list(self.drag_names)}; the {self.drag_law!r} law's"
                f" are {list(names)} (in that order)"
            )
        k = len(self.drag_names)
        if not (len(self.drag_values) == len(self.drag_log_scale) == k):
            raise ValueError("ascent_drag: names, values and log_scale differ in length")
        cov = np.asarray(self.drag_covariance, float)
        if cov.shape != (k, k) or not np.all(np.isfinite(cov)):
            raise ValueError(f"ascent_drag.covariance: must be a finite {k}x{k} matrix")
        if np.min(np.linalg.eigvalsh(0.5 * (cov + cov.T))) < -1e-12 * max(np.abs(cov).max(), 1):
            raise ValueError("ascent_drag.covariance: not positive semi-definite")

    def burst_diameter_m(self, nominal_m: float | None) -> tuple[float, float]:
        """Weibull k (the burst law's; ASTRA's for another family) and the normal
        part's centre [m] (:class:`~habjax.burst_law.BurstLaw`) of a balloon whose
        catalogue burst diameter is ``nominal_m`` (None: the vehicle's absolute law)."""
        if nominal_m is None:
            return self.burst.shape_k, self.burst.scale_m
        return self.burst.shape_k, self.burst.scale_ratio * float(nominal_m)

    def to_json(self) -> dict[str, Any]:
        return {
            "schema": SCHEMA,
            "name": self.name,
            "habjax_version": self.habjax_version,
            "created_utc": self.created_utc,
            "ascent_drag": {
                "law": self.drag_law,
                "names": list(self.drag_names),
                "values": list(self.drag_values),
                "log_scale": list(self.drag_log_scale),
                "covariance": np.asarray(self.drag_covariance).tolist(),
                "covariance_of": "unconstrained parameters (log where log_scale)",
            },
            "fill": self.fill.to_json(),
            ("cda_per_kg_m2_kg" if self.cda_per_payload_kg else "parachute_cda_m2"): (
                self.cda.to_json()
            ),
            "cda_slope": self.cda_slope.to_json(),
            "burst": self.burst.to_json(),
            "fill_burst_dependence": self.fill_burst.to_json(),
            "flights": self.flights,
            "fit": self.fit,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> LearnedVehicle:
        if not isinstance(d, dict):
            raise ValueError("vehicle: the file is not a JSON object")
        if d.get("schema") != SCHEMA:
            raise ValueError(f"schema: {d.get('schema')!r}; allowed: {SCHEMA!r}")
        drag = _get(d, "ascent_drag", "vehicle")
        law = _get(drag, "law", "ascent_drag")
        if law not in ("crisis", "constant"):
            raise ValueError(f"ascent_drag.law: {law!r}; allowed: crisis, constant")
        cda_key = "parachute_cda_m2"
        if cda_key not in d and "cda_per_kg_m2_kg" in d:
            cda_key = "cda_per_kg_m2_kg"  # a file of the per-kilogram population
        try:
            cov = np.asarray(_get(drag, "covariance", "ascent_drag"), float)
            values = tuple(float(v) for v in _get(drag, "values", "ascent_drag"))
        except (TypeError, ValueError):
            raise ValueError("ascent_drag.values/covariance: must be numbers") from None
        return cls(
            name=str(d.get("name", "vehicle")),
            drag_law=law,
            drag_names=tuple(str(n) for n in _get(drag, "names", "ascent_drag")),
            drag_values=values,
            drag_log_scale=tuple(bool(b) for b in _get(drag, "log_scale", "ascent_drag")),
            drag_covariance=cov,
            fill=Population.from_json(_get(d, "fill", "vehicle"), "fill"),
            cda=Population.from_json(_get(d, cda_key, "vehicle"), cda_key),
            cda_per_payload_kg=cda_key == "cda_per_kg_m2_kg",
            cda_slope=Population.from_json(_get(d, "cda_slope", "vehicle"), "cda_slope"),
            burst=BurstLaw.from_json(_get(d, "burst", "vehicle"), "burst"),
            fill_burst=FillBurstDependence.from_json(
                d["fill_burst_dependence"], "fill_burst_dependence"
            )
            if "fill_burst_dependence" in d  # files before it: independent
            else FillBurstDependence(),
            flights=list(d.get("flights", [])),
            fit=dict(d.get("fit", {})),
            habjax_version=str(d.get("habjax_version", "")),
            created_utc=str(d.get("created_utc", "")),
        )

    def prior(
        self,
        payload_mass_kg: float,
        nominal_burst_m: float | None,
        dtype: Any = jnp.float64,
        free_lift_fraction: float | None = None,
    ) -> VehiclePrior:
        """The vehicle's distributions for one flight of ``payload_mass_kg`` [kg] on a
        balloon of catalogue burst diameter ``nominal_burst_m`` [m] (None: unknown);
        ``free_lift_fraction`` [-] (:func:`free_lift_fraction` of the flight's neck
        lift) places the fill median on the fill population's covariate line (None: its
        centre, with the scatter the covariate explains added, :meth:`Population.sd_at`).
        The payload scales the parachute's CdA only for a file whose population is per
        kilogram of payload (:attr:`cda_per_payload_kg`)."""
        u = np.array(
            [
                math.log(v) if lg else v
                for v, lg in zip(self.drag_values, self.drag_log_scale, strict=True)
            ]
        )
        cov = 0.5 * (self.drag_covariance + self.drag_covariance.T)
        w, vecs = np.linalg.eigh(cov)
        chol = vecs * np.sqrt(np.clip(w, 0.0, None))  # cov = chol chol^T
        k, scale = self.burst_diameter_m(nominal_burst_m)
        normal = self.burst.family == "normal"  # its sd is in the ratio's (metres') unit
        a = lambda x: jnp.asarray(x, dtype)
        return VehiclePrior(
            drag_mean=a(u),
            drag_chol=a(chol),
            drag_log=jnp.asarray(self.drag_log_scale),
            log_fill_mu=a(math.log(self.fill.center_at(free_lift_fraction))),
            log_fill_sd=a(self.fill.predictive_sd(free_lift_fraction)),
            log_fill_dof=a(self.fill.dof),
            log_cda_mu=a(
                math.log(self.cda.center * (payload_mass_kg if self.cda_per_payload_kg else 1.0))
            ),
            log_cda_sd=a(self.cda.predictive_sd(None)),
            log_cda_dof=a(self.cda.dof),
            slope_mu=a(self.cda_slope.center),
            slope_sd=a(math.hypot(self.cda_slope.sd_between, self.cda_slope.sd_within)),
            burst_k=a(k),
            burst_scale_m=a(scale),
            burst_family=jnp.asarray(self.burst.family_code),
            burst_sd=a(self.burst.sd * (scale / self.burst.scale_ratio if normal else 1.0)),
            burst_dof=a(self.burst.dof if math.isfinite(self.burst.dof) else 1e6),
            burst_n_eff=a(self.burst.n_eff if math.isfinite(self.burst.n_eff) else 1e12),
            burst_early_frac=a(self.burst.early_fraction),
            burst_early_lo_m=a(self.burst.early_range(scale)[0]),
            burst_early_hi_m=a(self.burst.early_range(scale)[1]),
            burst_log_k_sd=a(self.burst.log_k_sd),
            burst_log_scale_sd=a(self.burst.log_scale_sd),
            burst_log_k_scale_corr=a(self.burst.log_k_scale_corr),
            fill_burst_z=a(self.fill_burst.fisher_z),
            fill_burst_z_sd=a(self.fill_burst.fisher_z_sd),
        )


class VehiclePrior(eqx.Module):
    """A vehicle's distributions for one flight, as arrays (vmappable, traced).

    :meth:`draw` gives one member's values: ``drag`` (constrained drag parameters,
    multivariate normal in the unconstrained space), ``fill`` [-] and ``cda0_m2``
    [m^2] log-Student-t (``*_dof`` degrees of freedom; inf: log-normal), ``cda_slope``
    [-] normal, ``burst_diameter_m`` [m] from the two-part burst law
    (:class:`~habjax.burst_law.BurstLaw`: with probability ``burst_early_frac``
    uniform on ``[burst_early_lo_m, burst_early_hi_m]``, else the normal part's family
    by the inverse CDF of a uniform, its parameters first drawn from their posterior
    (Weibull ``ln k``, ``ln scale``: ``burst_log_*``; log-normal / normal: ``sigma``
    scaled inverse-chi^2, then the centre): the posterior predictive; where
    ``fill_burst_z_sd`` > 0 that uniform
    is ``Phi(rho z_fill + sqrt(1 - rho^2) z')`` of the fill's own normal draw, ``atanh
    rho ~ N(fill_burst_z, fill_burst_z_sd^2)``: :mod:`habjax.copula`). ``mean`` gives
    the nominal (medians, the MAP Weibull's median).
    """

    drag_mean: Array
    drag_chol: Array
    drag_log: Array
    log_fill_mu: Array
    log_fill_sd: Array
    log_fill_dof: Array
    log_cda_mu: Array
    log_cda_sd: Array
    log_cda_dof: Array
    slope_mu: Array
    slope_sd: Array
    burst_k: Array
    burst_scale_m: Array
    burst_early_frac: Array
    burst_early_lo_m: Array
    burst_early_hi_m: Array
    burst_log_k_sd: Array
    burst_log_scale_sd: Array
    burst_log_k_scale_corr: Array
    fill_burst_z: Array  # the fill-burst copula's atanh(rho) posterior (habjax.copula)
    fill_burst_z_sd: Array
    # The normal part's family (habjax.burst_law.FAMILIES index; 0 Weibull, where the
    # fields below are unused) and, for the log-normal (1) and the normal (2), the
    # posterior scale s (of ln D; of D [m]), its dof nu and the normal bursts' weight.
    burst_family: Array
    burst_sd: Array
    burst_dof: Array
    burst_n_eff: Array

    def _drag(self, u: Array) -> Array:
        return jnp.where(self.drag_log, jnp.exp(u), u)

    def draw(self, key: Array) -> dict[str, Array]:
        ks = jax.random.split(key, 5)
        dt = self.drag_mean.dtype
        z = jax.random.normal(ks[0], self.drag_mean.shape, dt)
        uni = jax.random.uniform(ks[4], (), dt, minval=1e-12, maxval=1.0 - 1e-12)
        # Independent streams of the same keys for the t factors and the burst part, so
        # that a vehicle without them (dof inf, no early part) draws what it drew before.
        kt = jax.random.split(jax.random.fold_in(key, 1), 3)
        t_fill = student_t_scale(kt[0], self.log_fill_dof)
        t_cda = student_t_scale(kt[1], self.log_cda_dof)
        u2 = jax.random.uniform(kt[2], (2,), dt)
        early = u2[0] < self.burst_early_frac
        lo, hi = self.burst_early_lo_m, self.burst_early_hi_m
        # The Weibull's parameters from their posterior (a third stream: zero sds draw
        # what a vehicle without them drew before).
        zb = jax.random.normal(jax.random.fold_in(key, 2), (2,), dt)
        rho = self.burst_log_k_scale_corr
        k_m = self.burst_k * jnp.exp(self.burst_log_k_sd * zb[0])
        scale_m = self.burst_scale_m * jnp.exp(
            self.burst_log_scale_sd * (rho * zb[0] + jnp.sqrt(1.0 - rho * rho) * zb[1])
        )
        # The normal burst's uniform from the fill's normal score through the Gaussian
        # copula (habjax.copula; rho drawn from its posterior), where the vehicle has one.
        z_fill = jax.random.normal(ks[1], (), dt)
        zc = jax.random.normal(jax.random.fold_in(key, 3), (2,), dt)
        rho_c = jnp.tanh(self.fill_burst_z + self.fill_burst_z_sd * zc[0])
        u_c = jax.scipy.special.ndtr(rho_c * z_fill + jnp.sqrt(1.0 - rho_c * rho_c) * zc[1])
        uni = jnp.where(self.fill_burst_z_sd > 0, jnp.clip(u_c, 1e-12, 1.0 - 1e-12), uni)
        weibull = scale_m * jnp.power(-jnp.log1p(-uni), 1.0 / k_m)
        # Log-normal / normal: sigma, then the centre, from their posterior (a fourth
        # stream), then the burst by the inverse CDF of the same uniform.
        kl = jax.random.split(jax.random.fold_in(key, 4), 2)
        sig = self.burst_sd * student_t_scale(kl[0], self.burst_dof)
        shift = sig / jnp.sqrt(self.burst_n_eff) * jax.random.normal(kl[1], (), dt)
        z_b = jax.scipy.special.ndtri(uni)
        log_normal = self.burst_scale_m * jnp.exp(shift + sig * z_b)
        plain = jnp.maximum(self.burst_scale_m + shift + sig * z_b, lo)
        normal_burst = jnp.select(
            [self.burst_family == 0, self.burst_family == 1], [weibull, log_normal], plain
        )
        return {
            "drag": self._drag(self.drag_mean + self.drag_chol @ z),
            "fill": jnp.exp(self.log_fill_mu + self.log_fill_sd * t_fill * z_fill),
            "cda0_m2": jnp.exp(
                self.log_cda_mu + self.log_cda_sd * t_cda * jax.random.normal(ks[2], (), dt)
            ),
            "cda_slope": self.slope_mu + self.slope_sd * jax.random.normal(ks[3], (), dt),
            "burst_diameter_m": jnp.where(early, lo + (hi - lo) * u2[1], normal_burst),
        }

    def mean(self) -> dict[str, Array]:
        return {
            "drag": self._drag(self.drag_mean),
            "fill": jnp.exp(self.log_fill_mu),
            "cda0_m2": jnp.exp(self.log_cda_mu),
            "cda_slope": self.slope_mu,
            "burst_diameter_m": jnp.where(
                self.burst_family == 0,
                self.burst_scale_m * jnp.power(math.log(2.0), 1.0 / self.burst_k),
                self.burst_scale_m,  # the log-normal's and the normal's median
            ),
        }


# --------------------------------------------------------------------------------------
# From a fit; files
# --------------------------------------------------------------------------------------


def parachute_population(result: Any) -> Population:
    """The parachute's population of a fit (:class:`habjax.fit.FitResult`): log-normal
    over the flights' fitted sea-level CdA_0 [m^2] and their sigmas, not per kilogram of
    payload (module docstring). A learned vehicle's ``cda``, and the CdA_0 of a flight
    the fit has not seen in :func:`habjax.fit.prediction_values` (its centre)."""
    return Population.from_flights(result.values["cda0_m2"], result.sigmas["cda0_m2"], log=True)


def vehicle_from_fit(result: Any, flights: Sequence[Any], name: str = "vehicle") -> LearnedVehicle:
    """The vehicle of a joint fit (:func:`habjax.fit.fit_flights`, ``joint=True``) of
    ``flights`` (:class:`habjax.fit.FlightData`, in the fit's order)."""
    if not result.joint:
        raise ValueError("result: a vehicle needs a joint fit (one shared drag law)")
    if [f.name for f in flights] != list(result.flights):
        raise ValueError("flights: not the flights of the fit, in its order")
    law = result.settings.cd_model
    names = DRAG_NAMES[law]
    logs = DRAG_LOG[law]
    v, s = result.values, result.sigmas
    values = tuple(float(v[n][0]) for n in names)
    k = len(names)
    cov_c = np.asarray(result.shared_covariance, float)[:k, :k]
    if cov_c.shape != (k, k) or not np.all(np.isfinite(cov_c)):
        cov_c = np.diag([float(s[n][0]) ** 2 if np.isfinite(s[n][0]) else 0.0 for n in names])
    jac = np.diag([1.0 / x if lg else 1.0 for x, lg in zip(values, logs, strict=True)])
    cov_u = jac @ cov_c @ jac.T
    fill_s = np.asarray(s["fill"], float)
    conditional = _conditional_covariances(result, k)
    if conditional is not None:
        cov_u, log_fill_s = conditional
        fill_s = log_fill_s * np.asarray(v["fill"], float)
    d = np.asarray(v["burst_diameter_m"], float)
    nominal = np.asarray([_nominal_burst(f) for f in flights], float)
    ratio = d / np.where(np.isfinite(nominal), nominal, np.nan)
    burst = fit_burst_law(ratio, d)  # the family chosen from these flights only
    phi = [
        free_lift_fraction(f.neck_lift_kg, f.balloon_mass_kg, f.payload_mass_kg) for f in flights
    ]
    fill_pop = Population.from_flights(
        v["fill"], fill_s, log=True, covariate=("free_lift_fraction", phi)
    )
    # The fill residuals and burst ratios of the normal bursts (responsibility > 1/2).
    fill_res = np.log(np.asarray(v["fill"], float)) - np.log([fill_pop.center_at(c) for c in phi])
    normal = np.isfinite(ratio)
    normal[normal] = burst.normal_weights(ratio[normal]) > 0.5
    fill_burst = fit_fill_burst_dependence(
        fill_res[normal], ratio[normal], score=burst.normal_score
    )
    rows: list[dict[str, Any]] = []
    for i, f in enumerate(flights):
        rows.append(
            {
                "name": f.name,
                "format": f.format,
                "gas": f.gas,
                "balloon": f.balloon,
                "balloon_mass_kg": f.balloon_mass_kg,
                "payload_mass_kg": f.payload_mass_kg,
                "neck_lift_kg": f.neck_lift_kg,
                "burst_alt_m": float(f.phases.burst_alt_m),
                "nominal_burst_diameter_m": None if not np.isfinite(nominal[i]) else nominal[i],
                **{key: float(v[key][i]) for key in ("fill", "cda0_m2", "burst_diameter_m")},
                **{
                    key + "_sigma": float(s[key][i])
                    for key in ("fill", "cda0_m2", "burst_diameter_m")
                },
            }
        )
    return LearnedVehicle(
        name=name,
        drag_law=law,
        drag_names=names,
        drag_values=values,
        drag_log_scale=logs,
        drag_covariance=cov_u,
        fill=fill_pop,
        cda=parachute_population(result),
        cda_slope=Population(
            "normal",
            float(np.mean(v["cda_slope"])),
            float(np.std(v["cda_slope"])) if not result.joint else 0.0,
            float(s["cda_slope"][0]) if np.isfinite(s["cda_slope"][0]) else 0.0,
            len(flights),
        ),
        burst=burst,
        fill_burst=fill_burst,
        flights=json.loads(json.dumps(rows)),
        fit=json.loads(  # JSON types (tuples become lists), so a file round trip is exact
            json.dumps(
                {
                    "settings": asdict(result.settings),
                    "loss": result.loss,
                    "converged": result.converged,
                    "n_iterations": result.n_iterations,
                    "at_bounds": list(result.at_bounds),
                }
            )
        ),
    )


def _conditional_covariances(result: Any, k: int) -> tuple[np.ndarray, np.ndarray] | None:
    """``(drag covariance, log-fill sigmas)`` of a joint fit, each *given the other
    parameters* (the inverse of their block of the Laplace precision matrix).

    From the vertical motion alone the Cd curve's level and the fills are degenerate
    (free lift over Cd is what an ascent measures; the fill prior alone separates them),
    so their marginal sigmas are large and strongly correlated. A new flight's ascent
    depends on the curve through its shape and on the level through its own fill:
    the ensemble draws the curve's shape (conditional covariance) and the fill from the
    flights' between-flight scatter, which the conditional fill sigmas (how well each
    flight's fill is pinned once the curve is known) leave visible to
    :func:`hierarchical_normal`. Drawing the marginal drag covariance and the marginal
    fills independently counts the degenerate direction twice (ensembles too wide).
    None when the fit carries no full covariance (a fit without uncertainty).
    """
    cov = np.asarray(getattr(result, "covariance", np.zeros((0, 0))), float)
    labels = [n.split("[")[0] for n in getattr(result, "flat_names", [])]
    drag_names = set(DRAG_NAMES["crisis"]) | set(DRAG_NAMES["constant"])
    i_cd = np.array([i for i, lab in enumerate(labels) if lab in drag_names], int)
    i_fill = np.array([i for i, lab in enumerate(labels) if lab == "fill"], int)
    if i_cd.size != k or i_fill.size == 0 or cov.shape != (len(labels),) * 2:
        return None
    if not np.all(np.isfinite(cov)):
        return None
    try:
        prec = np.linalg.inv(0.5 * (cov + cov.T))
        drag_cov = np.linalg.inv(prec[np.ix_(i_cd, i_cd)])
    except np.linalg.LinAlgError:
        return None
    diag = np.diag(prec)[i_fill]
    if not np.all(diag > 0):
        return None
    return 0.5 * (drag_cov + drag_cov.T), 1.0 / np.sqrt(diag)


def _nominal_burst(f: Any) -> float:
    if f.balloon is None:
        return math.nan
    d = bmod.balloon_spec(f.balloon).burst_diameter_m
    return math.nan if d is None else float(d)


def write_vehicle(vehicle: LearnedVehicle, path: str | Path) -> Path:
    """Write ``vehicle`` as JSON atomically (temporary file, then rename)."""
    from habjax.io.files import atomic_write

    return atomic_write(path, json.dumps(vehicle.to_json(), indent=1) + "\n", field="vehicle")


def read_vehicle(path: str | Path) -> LearnedVehicle:
    """Read a ``vehicle.json``; ValueError naming the field for a malformed file."""
    p = Path(path)
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"vehicle: {p} not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"vehicle: cannot read {p} as JSON: {exc}") from None
    return replace(LearnedVehicle.from_json(d), source=str(p))
