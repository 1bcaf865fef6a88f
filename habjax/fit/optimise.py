"""The optimiser (L-BFGS-B on the jitted value-and-grad) and the Laplace uncertainty."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.flatten_util import ravel_pytree
from scipy import optimize

from habjax import balloon as bmod
from habjax.atmosphere import G0_M_S2
from habjax.fit.data import FlightData
from habjax.fit.problem import _SEGMENT_BUCKET, FitProblem, _residual_jacobian
from habjax.fit.segments import FitSettings, build_segments
from habjax.fit.shooting import burst_diameter_at
from habjax.parachute import SEA_LEVEL_DENSITY_KG_M3
from habjax.state import ASCENT, DESCENT
from habjax.vehicle import FreeBalloon

# --------------------------------------------------------------------------------------
# Fitting
# --------------------------------------------------------------------------------------


def _lag1(r: np.ndarray, mask: np.ndarray) -> float:
    """Lag-one autocorrelation of residuals along each segment (pairs both present)."""
    a, b = r[:, :-1], r[:, 1:]
    both = mask[:, :-1] & mask[:, 1:]
    if both.sum() < 3:
        return 0.0
    x, y = a[both], b[both]
    den = math.sqrt(float(np.sum(x * x) * np.sum(y * y)))
    return float(np.clip(np.sum(x * y) / den, 0.0, 0.95)) if den > 0 else 0.0


@dataclass
class FitResult:
    """The outcome of :func:`fit_flights` (NumPy / Python values).

    ``values`` / ``sigmas``: constrained parameters per flight (dict name -> (n,) array;
    the Cd-curve entries are shared in a joint fit, so all rows are equal) with their
    Laplace standard deviations; ``shared`` names what a joint fit shares. ``theta``:
    the unconstrained fitted leaves (the fitted half of ``eqx.partition`` of the
    vehicle, NumPy leaves), ``flat_names`` the name of each entry of its flattening
    (the order of ``covariance``).
    ``rms``: vertical-speed and altitude residual RMS per flight, phase and parameter
    set (``"fit"``, ``"default"``, seed / CUSF reference Cds; see
    :func:`rms_table`).
    """

    flights: list[str]
    payload_mass_kg: list[float]
    settings: FitSettings
    joint: bool
    theta: Any  # FreeBalloon with the fitted leaves (None elsewhere), unconstrained
    covariance: np.ndarray  # of the flattened unconstrained theta
    values: dict[str, np.ndarray]
    sigmas: dict[str, np.ndarray]
    loss: float
    loss_initial: float
    n_iterations: int
    n_evaluations: int
    converged: bool
    message: str
    wall_s: float
    residual_scale: dict[str, float]
    residual_lag1: dict[str, float]
    at_bounds: list[str] = field(default_factory=list)
    shared_covariance: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    rms: dict[str, dict[str, float]] = field(default_factory=dict)
    flat_names: list[str] = field(default_factory=list)
    shared_names: list[str] = field(default_factory=list)

    @property
    def shared(self) -> list[str]:
        return list(self.shared_names) if self.joint else []

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary."""
        per = []
        for i, name in enumerate(self.flights):
            row: dict[str, Any] = {"flight": name}
            for k, v in self.values.items():
                row[k] = float(v[i])
                row[k + "_sigma"] = float(self.sigmas[k][i])
            row["rms"] = self.rms.get(name, {})
            per.append(row)
        return {
            "flights": self.flights,
            "payload_mass_kg": self.payload_mass_kg,
            "joint": self.joint,
            "shared": self.shared,
            "settings": dataclasses.asdict(self.settings),
            "per_flight": per,
            "loss": self.loss,
            "loss_initial": self.loss_initial,
            "n_iterations": self.n_iterations,
            "n_evaluations": self.n_evaluations,
            "converged": self.converged,
            "message": self.message,
            "wall_s": self.wall_s,
            "residual_scale": self.residual_scale,
            "residual_lag1": self.residual_lag1,
            "at_bounds": self.at_bounds,
            "shared_covariance": {
                "names": self.shared,
                "matrix": np.asarray(self.shared_covariance).tolist(),
            },
            "optimiser": "scipy.optimize L-BFGS-B on jitted jax.value_and_grad (float64)",
            "uncertainty": "Laplace: Gauss-Newton J^T W J (Huber weights), scaled by the "
            "residual variance per phase and kind, inflated (1+rho)/(1-rho) "
            "for lag-1 autocorrelation, delta method to constrained values",
        }


def _derived(theta: Any, problem: FitProblem) -> dict[str, Array]:
    """Named constrained parameters per flight (n,) from theta (differentiable): the
    fitted leaves by label, the CdA slope (0 where not fitted), the burst diameter, the
    sea-level descent rate and the free lift."""
    data = problem.data
    out = problem.values(theta)
    fill = out["fill"]
    out.setdefault("cda_slope", jnp.zeros_like(fill))
    burst_alt = jnp.asarray([f.phases.burst_alt_m for f in problem.flights])
    baro = jnp.asarray([f.burst_pressure_pa for f in problem.flights])
    veh = data.params.vehicle
    assert isinstance(veh, FreeBalloon)
    bal = veh.balloon
    out["burst_diameter_m"] = burst_diameter_at(bal.gas_moles * fill, burst_alt, baro)
    out["descent_rate_sl_m_s"] = jnp.sqrt(
        2.0 * veh.payload_mass_kg * G0_M_S2 / (SEA_LEVEL_DENSITY_KG_M3 * out["cda0_m2"])
    )
    out["free_lift_kg"] = (
        bal.gas_moles * fill * (bmod.M_AIR_KG_MOL - bal.gas_molar_mass_kg_mol)
        - bal.mass_kg
        - veh.payload_mass_kg
    )
    return out


def fit_flights(
    flights: Sequence[FlightData] | FitProblem,
    settings: FitSettings | None = None,
    joint: bool = True,
    *,
    uncertainty: bool = True,
    references: bool = True,
    verbose: bool = False,
) -> FitResult:
    """Fit the vertical-motion parameters to one flight or jointly to several.

    Minimises the robust multiple-shooting loss (module docstring) with L-BFGS-B on
    ``jax.value_and_grad`` of the loss, then computes the Laplace uncertainty
    (``uncertainty``) and the residual RMS table (:func:`rms_table`; with
    ``references`` also for the seed's and CUSF's reference Cds).

    ``flights``: the flights (then ``settings`` and ``joint`` build the
    :class:`FitProblem`) or a ready :class:`FitProblem` (whose own settings and layout are
    used; ``settings`` and ``joint`` must then be left at their defaults).
    """
    t_start = time.perf_counter()
    if isinstance(flights, FitProblem) and (settings is not None or not joint):
        raise ValueError("settings/joint: give them to FitProblem.create, not with a FitProblem")
    if not isinstance(flights, FitProblem) and not joint and len(flights) > 1:
        # Separate fits are independent problems: fit them one at a time (better
        # conditioned than one problem of all their parameters), padded to one shape so
        # the engine's gradient is compiled once.
        st = FitSettings() if settings is None else settings
        n_seg = max(build_segments([f], st).n for f in flights)
        n_seg = -(-n_seg // _SEGMENT_BUCKET) * _SEGMENT_BUCKET
        parts = [
            fit_flights(
                FitProblem.create([f], st, joint=False, n_segments=n_seg),
                uncertainty=uncertainty,
                references=references,
                verbose=verbose,
            )
            for f in flights
        ]
        merged = _merge_results(parts)
        merged.wall_s = time.perf_counter() - t_start
        return merged
    problem = (
        flights if isinstance(flights, FitProblem) else FitProblem.create(flights, settings, joint)
    )
    s = problem.settings
    flat0, unravel = ravel_pytree(problem.theta0)
    n_eval = 0

    def fg(x: np.ndarray) -> tuple[float, np.ndarray]:
        nonlocal n_eval
        n_eval += 1
        val, g = problem.loss_and_grad(unravel(jnp.asarray(x)))
        gflat = np.asarray(ravel_pytree(g)[0], np.float64)
        if not np.isfinite(val):
            return 1e30, np.zeros_like(gflat)
        return float(val), gflat

    loss0 = fg(np.asarray(flat0))[0]
    lo, hi = (np.asarray(ravel_pytree(b)[0]) for b in problem.bounds())
    res = optimize.minimize(
        fg,
        np.clip(np.asarray(flat0), lo, hi),
        jac=True,
        method="L-BFGS-B",
        bounds=list(zip(lo, hi, strict=True)),
        options={"maxiter": s.max_iter, "ftol": 1e-12, "gtol": 1e-6, "maxcor": 30},
    )
    x = np.asarray(res.x)
    span = hi - lo
    at_bound = (np.abs(x - lo) < 1e-6 * span) | (np.abs(hi - x) < 1e-6 * span)
    bound_names = problem.flat_names()
    theta = unravel(jnp.asarray(x))
    if verbose:
        print(f"fit: loss {loss0:.1f} -> {res.fun:.1f} in {res.nit} iterations ({res.message})")

    cov = np.full((x.size, x.size), np.nan)
    scales: dict[str, float] = {}
    lags: dict[str, float] = {}
    if uncertainty:
        cov, scales, lags = _laplace(theta, problem)
    derived_fn = lambda xx: _derived(unravel(xx), problem)
    values = {k: np.asarray(v) for k, v in derived_fn(jnp.asarray(x)).items()}
    sig: dict[str, np.ndarray] = {}
    jac = jax.jacfwd(derived_fn)(jnp.asarray(x))
    for k, jk in jac.items():
        jk = np.asarray(jk)
        sig[k] = np.sqrt(np.maximum(np.einsum("ip,pq,iq->i", jk, cov, jk), 0.0))
    # Covariance of the shared (joint) values: the Cd curve's parameters are correlated.
    shared_names = [b.label for b in problem.data.bounds if not b.per_flight]
    g_shared = np.stack([np.asarray(jac[k])[0] for k in shared_names])
    shared_cov = g_shared @ cov @ g_shared.T if problem.joint else np.zeros((0, 0))
    result = FitResult(
        flights=[f.name for f in problem.flights],
        payload_mass_kg=[f.payload_mass_kg for f in problem.flights],
        settings=s,
        joint=problem.joint,
        theta=jax.tree.map(np.asarray, theta),
        covariance=cov,
        values=values,
        sigmas=sig,
        loss=float(res.fun),
        loss_initial=float(loss0),
        n_iterations=int(res.nit),
        n_evaluations=n_eval,
        converged=bool(res.success),
        message=str(res.message),
        wall_s=0.0,
        residual_scale=scales,
        residual_lag1=lags,
        at_bounds=[bound_names[i] for i in np.nonzero(at_bound)[0]],
        shared_covariance=shared_cov,
        flat_names=bound_names,
        shared_names=shared_names,
    )
    from habjax.fit.report import rms_table

    result.rms = rms_table(problem, theta, references=references)
    result.wall_s = time.perf_counter() - t_start
    return result


def _merge_results(parts: Sequence[FitResult]) -> FitResult:
    """Separate one-flight fits as one per-flight :class:`FitResult` (block-diagonal
    covariance; theta entries concatenated along their flight axis)."""
    import scipy.linalg

    first = parts[0]
    cat = lambda key, attr: {
        k: np.concatenate([np.atleast_1d(getattr(p, attr)[k]) for p in parts])
        for k in getattr(first, attr)
    }
    theta = jax.tree.map(lambda *a: np.concatenate(a, axis=0), *[p.theta for p in parts])
    rms: dict[str, dict[str, float]] = {}
    for p in parts:
        rms.update(p.rms)
    return FitResult(
        flights=[n for p in parts for n in p.flights],
        payload_mass_kg=[m for p in parts for m in p.payload_mass_kg],
        settings=first.settings,
        joint=False,
        theta=theta,
        covariance=scipy.linalg.block_diag(*[p.covariance for p in parts]),
        values=cat("values", "values"),
        sigmas=cat("sigmas", "sigmas"),
        loss=float(sum(p.loss for p in parts)),
        loss_initial=float(sum(p.loss_initial for p in parts)),
        n_iterations=int(sum(p.n_iterations for p in parts)),
        n_evaluations=int(sum(p.n_evaluations for p in parts)),
        converged=all(p.converged for p in parts),
        message="; ".join(f"{p.flights[0]}: {p.message}" for p in parts),
        wall_s=float(sum(p.wall_s for p in parts)),
        residual_scale={
            f"{p.flights[0]}:{k}": v for p in parts for k, v in p.residual_scale.items()
        },
        residual_lag1={f"{p.flights[0]}:{k}": v for p in parts for k, v in p.residual_lag1.items()},
        at_bounds=[f"{p.flights[0]}:{b}" for p in parts for b in p.at_bounds],
        rms=rms,
        flat_names=[f"{p.flights[0]}:{n}" for p in parts for n in p.flat_names],
        shared_names=first.shared_names,
    )


def _laplace(
    theta: Any, problem: FitProblem
) -> tuple[np.ndarray, dict[str, float], dict[str, float]]:
    """Covariance of the flattened unconstrained theta (module docstring)."""
    data = problem.data
    jac_d, r_d = _residual_jacobian(theta, data)
    jac, r = np.asarray(jac_d), np.asarray(r_d)
    mask = np.asarray(data.seg["mask"])
    phase = np.asarray(data.seg["phase"])
    delta = float(data.huber_delta)
    p = jac.shape[-1]
    hess = np.zeros((p, p))
    n_total = int(mask.sum()) * 2
    scales, lags = {}, {}
    for kind, idx in (("alt", 0), ("vz", 1)):
        rk = r[idx].reshape(mask.shape)
        for ph_name, ph in (("ascent", ASCENT), ("descent", DESCENT)):
            sel = mask & (phase[:, None] == ph)
            if sel.sum() < 3:
                continue
            rr = rk[sel]
            w = np.minimum(1.0, delta / np.maximum(np.abs(rr), 1e-12))
            dof = max(sel.sum() - p * sel.sum() / n_total, 1.0)
            s2 = float(np.sum(w * rr * rr) / dof)
            rho = _lag1(np.where(sel, rk, 0.0), sel)
            infl = (1.0 + rho) / (1.0 - rho)
            jj = jac[idx][sel.ravel()]
            hess += (jj * w[:, None]).T @ jj / (s2 * infl)
            key = f"{ph_name}_{kind}"
            scales[key] = math.sqrt(s2)
            lags[key] = rho
    # Prior on the log fills (the relative leaves).
    sel_fill = np.concatenate(
        [
            np.full(int(np.asarray(u).size), b.relative)
            for u, b in zip(jax.tree.leaves(theta), data.bounds, strict=True)
        ]
    )
    hess[sel_fill, sel_fill] += 1.0 / float(data.fill_prior_frac) ** 2
    try:
        cov = np.linalg.inv(hess)
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(hess)
    return cov, scales, lags
