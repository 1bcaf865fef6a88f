"""The fit problem: fitting the vertical-motion parameters of habjax to flown balloon tracks.

What is fitted (physics note 3, "the value habjax ships ... should be the one fitted
to the real flights"): leaves of the engine's vehicle (:class:`habjax.vehicle.FreeBalloon`:
its balloon's drag law, gas amount and its parachute's CdA and CdA slope;
:func:`habjax.fit.shooting.fitted_vehicle`), flown by the engine's own time loop
(:func:`habjax.integrate.run_steps`, physics mode), by ``jax.value_and_grad``:

* the balloon's ascent drag coefficient, either a constant (``cd_model="constant"``) or a
  smooth drag-crisis curve in the Reynolds number (``cd_model="crisis"``, see
  :func:`habjax.drag.crisis_cd`): the sphere's subcritical-to-supercritical step (physics note
  2), which Gallice et al. (2011, *Atmos. Meas. Tech.* 4, 2235, "Modeling the ascent of
  sounding balloons: derivation of the vertical air motion") built into the drag of
  sounding balloons; the EOSS flights show it plainly (Cd ~ 0.15 near the ground,
  ~ 1 near burst);
* a fill correction: the gas amount is ``fill x`` the amount that the logged neck lift
  implies (:func:`habjax.balloon.gas_moles_from_neck_lift`);
* the parachute's full drag area CdA, constant or varying with altitude as
  ``CdA(z) = CdA_0 exp(k z / 10 km)`` (``cda_model="altitude"``);
* the burst diameter, by the direct relation: the diameter the fitted fill reaches at
  the observed burst altitude (ideal gas, US76 T and the logged pressure at burst where the
  log has a barometer, else US76 p; physics note 9).

The parameters are the vehicle's own leaves, selected by a filter spec and split off by
``eqx.partition`` (:func:`fit_spec`): those named in the ``fit_bounds`` table of each
model class (:class:`habjax.drag.FitBound`: box, log or not, start value, per flight or
shared); the fit has no parameter table of its own. Positive parameters are fitted as
logarithms. The ascent Cd curve and the altitude slope of CdA are shared by all flights
of a joint fit (``joint=True``) or fitted per flight;
fill and CdA_0 are always per flight (each flight had its own fill and parachute).

Loss (multiple shooting). Each phase (ascent from launch to burst, descent from burst to
landing) is cut into segments of ``segment_s`` seconds. Every segment starts from the
observed altitude at its first fix, at the vehicle's own steady vertical speed there
(:func:`habjax.fit.shooting.steady_vz`; see :func:`habjax.fit.shooting.simulate_segments`
for why not the observed speed), and
is an engine run (:func:`habjax.integrate.run_steps`: a fixed-length ``lax.scan`` of the
engine's step, ``dt_s``; no horizontal wind, since it does not enter the vertical
motion; US76 air), so one bad minute cannot spoil the fit of the rest. At fixes
``sample_s`` apart the simulated altitude and vertical speed (linearly interpolated
between steps) are compared with the GPS altitude and the smoothed vertical speed
(:func:`habjax.io.telemetry.vertical_speed`). Residuals are scaled by ``sigma_alt_m`` and
``hypot(sigma_vz_m_s, sigma_vz_frac |vz|)`` and enter a Huber loss (threshold
``huber_delta``; Huber 1964, *Ann. Math. Statist.* 35, 73), robust to GPS outliers and to
the odd turbulent minute. The log fill corrections carry a Gaussian prior of width
``fill_prior_frac``: from the vertical motion alone, fill and ascent Cd are degenerate
(free lift over Cd is what the ascent rate measures), so the prior says how far the
logged neck lift is trusted.

Optimiser: ``scipy.optimize.minimize(method="L-BFGS-B")`` on the jitted
``jax.value_and_grad`` of the loss (float64), in the unconstrained (log) parameters,
inside a box of physically possible values (the ``fit_bounds`` table of each model
class; the log fill within three prior sigmas). One compiled value-and-grad also gives
the residual tables and the reference-Cd comparisons (they are points of the same parameter space).

Uncertainty (Laplace approximation): the Gauss-Newton Hessian ``J^T W J`` of the
residuals at the optimum (``jax.jacfwd``; ``W`` the Huber IRLS weights), per phase and
residual kind scaled by the weighted residual variance and inflated by ``(1 + rho) /
(1 - rho)`` for the lag-one autocorrelation ``rho`` of the residuals along the segments
(an AR(1) effective sample size), plus the fill prior, inverted, and mapped to the
constrained parameters with the delta method. Parameters at a bound (``at_bounds``)
have no meaningful Laplace sigma.

Float64 is required (``jax.config.update("jax_enable_x64", True)`` before use; the CLI
and the benchmark scripts do it).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.flatten_util import ravel_pytree
from jax.typing import ArrayLike

from habjax import parachute
from habjax.atmosphere import standard_atmosphere
from habjax.drag import FitBound
from habjax.fit.data import FlightData
from habjax.fit.segments import FitSettings, Segments, build_segments
from habjax.fit.shooting import (
    base_params,
    fitted_vehicle,
    law_class,
    simulate_segments,
)
from habjax.state import Config, Env, Params
from habjax.vehicle import FreeBalloon

# --------------------------------------------------------------------------------------
# The fit problem: parameters (leaves of the vehicle, eqx.partition), loss, residuals
# --------------------------------------------------------------------------------------

_FILL_BOUND_SIGMAS = 3.0  # log fill within +-3 prior sigmas (a truncated prior)
_SEGMENT_BUCKET = 8  # pad the segment count to a multiple of this: fewer recompiles
# The models of a FreeBalloon whose ``fit_bounds`` tables (drag.FitBound) name the leaves
# that the fit fits: the balloon's drag law, the balloon, the parachute.
_FIT_MODELS = (
    lambda v: v.balloon.drag,
    lambda v: v.balloon,
    lambda v: v.parachute,
)


def _leaf_getter(get: Callable[[FreeBalloon], Any], name: str) -> Callable[[FreeBalloon], Any]:
    return lambda v: getattr(get(v), name)


def fit_spec(vehicle: FreeBalloon, cda_model: str) -> tuple[FreeBalloon, tuple[FitBound, ...]]:
    """The filter spec of the fitted leaves of ``vehicle`` (a PyTree like it, True at each
    fitted leaf; ``eqx.partition(vehicle, spec)`` splits it) and their
    :class:`habjax.drag.FitBound` in the leaves' order: every leaf named in the
    ``fit_bounds`` table of its drag law, its balloon and its parachute (the parachute's
    ``cda_slope`` only with ``cda_model="altitude"``)."""
    wheres: list[Callable[[FreeBalloon], Any]] = []
    bounds: list[FitBound] = []
    for get in _FIT_MODELS:
        for name, b in type(get(vehicle)).fit_bounds.items():
            if name == "cda_slope" and cda_model != "altitude":
                continue
            wheres.append(_leaf_getter(get, name))
            bounds.append(b)
    pick = lambda v: [w(v) for w in wheres]
    spec = eqx.tree_at(pick, jax.tree.map(lambda _: False, vehicle), [True] * len(wheres))
    index = eqx.tree_at(pick, jax.tree.map(lambda _: -1, vehicle), list(range(len(wheres))))
    order = [i for i in jax.tree.leaves(index) if i >= 0]
    return spec, tuple(bounds[i] for i in order)


def _to_free(x: Array, b: FitBound) -> Array:
    """Unconstrained value of a leaf value (a factor of the vehicle's own if relative)."""
    return jnp.log(x) if b.log else x


def _from_free(u: Array, b: FitBound) -> Array:
    return jnp.exp(u) if b.log else u


class _Data(eqx.Module):
    """Everything the loss needs besides the parameters (arrays traced, rest static)."""

    params: Params  # base Params, leading flight axis
    env: Env
    seg: dict[str, Array]
    static: FreeBalloon  # eqx.partition: the vehicle's leaves the fit does not fit
    reference: FreeBalloon  # ... the fitted leaves' own values (relative leaves' unit)
    group: Array  # (n,) int: entry of a shared leaf each flight uses
    fill_prior_frac: Array
    huber_delta: Array
    bounds: tuple[FitBound, ...] = eqx.field(static=True)  # fitted leaves, leaf order
    cfg: Config = eqx.field(static=True)
    n_steps: int = eqx.field(static=True)
    cd_model: str = eqx.field(static=True)
    cda_model: str = eqx.field(static=True)


def _leaf_values(theta: FreeBalloon, data: _Data, absolute: bool) -> list[Array]:
    """The fitted leaves' constrained values per flight ((n,) each, leaf order): the
    leaf itself (``absolute``) or, for a relative leaf, its factor."""
    out = []
    refs = jax.tree.leaves(data.reference)
    for u, r, b in zip(jax.tree.leaves(theta), refs, data.bounds, strict=True):
        x = _from_free(u, b)
        if not b.per_flight:
            x = x[data.group]
        out.append(x * r if (absolute and b.relative) else x)
    return out


def fitted_leaves(theta: FreeBalloon, data: _Data) -> FreeBalloon:
    """The flights' stacked vehicles of the unconstrained fitted leaves ``theta`` (the
    fitted half of ``eqx.partition``): ``eqx.combine`` with the rest."""
    treedef = jax.tree.structure(theta)
    diff = jax.tree.unflatten(treedef, _leaf_values(theta, data, absolute=True))
    return eqx.combine(diff, data.static)


def named_values(theta: FreeBalloon, data: _Data) -> dict[str, Array]:
    """The fitted values per flight by their ``FitBound.label`` ((n,) each; the fill a
    factor of the neck-lift gas amount)."""
    vals = _leaf_values(theta, data, absolute=False)
    return {b.label: v for b, v in zip(data.bounds, vals, strict=True)}


def _fitted_params(theta: FreeBalloon, data: _Data) -> Params:
    """The flights' stacked Params with the vehicle leaves of ``theta``."""
    return eqx.tree_at(lambda p: p.vehicle, data.params, fitted_leaves(theta, data))


def _fill_prior(theta: FreeBalloon, data: _Data) -> Array:
    """Sum over the relative leaves (the fill) of ``(log factor / fill_prior_frac)^2 / 2``."""
    total = jnp.zeros((), data.fill_prior_frac.dtype)
    for u, b in zip(jax.tree.leaves(theta), data.bounds, strict=True):
        if b.relative:
            total = total + 0.5 * jnp.sum((u / data.fill_prior_frac) ** 2)
    return total


def _scaled_residuals(theta: FreeBalloon, data: _Data) -> tuple[Array, Array]:
    """(r_z, r_v), (S, J): scaled altitude and vertical-speed residuals (0 where masked)."""
    params = _fitted_params(theta, data)
    z, v = simulate_segments(params, data.env, data.cfg, data.seg, data.n_steps)
    s = data.seg
    rz = jnp.where(s["mask"], (z - s["z_obs_m"]) / s["sigma_z_m"], 0.0)
    rv = jnp.where(s["mask"], (v - s["vz_obs_m_s"]) / s["sigma_vz_m_s"], 0.0)
    return rz, rv


def huber(r: ArrayLike, delta: ArrayLike) -> Array:
    """Huber's loss ``r^2/2`` for ``|r| <= delta``, ``delta (|r| - delta/2)`` beyond (C1)."""
    a = jnp.abs(jnp.asarray(r))
    return jnp.where(a <= delta, 0.5 * a * a, delta * (a - 0.5 * delta))


def _loss(theta: FreeBalloon, data: _Data) -> tuple[Array, tuple[Array, Array]]:
    """Huber loss of the scaled residuals plus the fill prior; aux: the residuals."""
    rz, rv = _scaled_residuals(theta, data)
    d = data.huber_delta
    total = jnp.sum(huber(rz, d)) + jnp.sum(huber(rv, d)) + _fill_prior(theta, data)
    return total, (rz, rv)


# One compiled function serves the optimiser, the residual tables and the reference Cds
# (they are points of the same parameter space), so a fit compiles the engine's
# gradient once.
_loss_and_grad = eqx.filter_jit(jax.value_and_grad(_loss, has_aux=True))


@eqx.filter_jit
def _residual_jacobian(theta: FreeBalloon, data: _Data) -> tuple[Array, Array]:
    """d(r_z, r_v)/d(theta) flattened: (2, S*J, P) and the residuals (2, S*J)."""
    flat, unravel = ravel_pytree(theta)

    def f(x: Array) -> Array:
        rz, rv = _scaled_residuals(unravel(x), data)
        return jnp.stack([rz.ravel(), rv.ravel()])

    return jax.jacfwd(f)(flat), f(flat)


@dataclass(frozen=True, eq=False)
class FitProblem:
    """A set of flights ready to fit: segments, base Params, the fitted leaves.

    Build with :meth:`FitProblem.create`. The parameters ``theta`` are the fitted half of
    ``eqx.partition`` of the flights' vehicle (:func:`fit_spec`), unconstrained (logs of
    positive leaves, the fill as the log of its factor; :class:`habjax.drag.FitBound`).
    ``joint`` shares the leaves that are not ``per_flight`` (the drag law, the CdA
    altitude slope) between flights (shape (1,)); otherwise every flight has its own
    (shape (n,)).
    """

    flights: tuple[FlightData, ...]
    settings: FitSettings
    joint: bool
    segments: Segments
    data: _Data
    theta0: FreeBalloon

    @classmethod
    def create(
        cls,
        flights: Sequence[FlightData],
        settings: FitSettings | None = None,
        joint: bool = True,
        n_segments: int | None = None,
    ) -> FitProblem:
        """Segments, base Params and the starting parameters of ``flights``.

        ``n_segments`` pads the segment axis to that length (problems of the same shape
        share one compiled loss); default: the next multiple of 8.
        """
        _require_x64()
        s = FitSettings() if settings is None else settings
        flights = tuple(flights)
        if not flights:
            raise ValueError("flights: need at least one flight")
        seg = _pad_segments(build_segments(flights, s), n_segments)
        bases = [base_params(f, s.dt_s) for f in flights]
        params = jax.tree.map(lambda *a: jnp.stack(a), *[b[0] for b in bases])
        cfg, env = bases[0][1], bases[0][2]
        n = len(flights)
        groups = np.zeros(n, np.int32) if joint else np.arange(n, dtype=np.int32)
        n_groups = 1 if joint else n
        veh = params.vehicle
        assert isinstance(veh, FreeBalloon)
        law_cls = law_class(s.cd_model)
        dtype = veh.balloon.gas_moles.dtype
        law = law_cls(
            *(jnp.full((n,), cast(float, b.init), dtype) for b in law_cls.fit_bounds.values())
        )
        cda0 = jnp.asarray([_cda_guess(f) for f in flights], dtype)
        template = fitted_vehicle(veh, law, 1.0, cda0, 0.0)
        spec, bounds = fit_spec(template, s.cda_model)
        reference, static = eqx.partition(template, spec)

        def start(x: Array, b: FitBound) -> Array:
            x0 = jnp.ones_like(x) if b.relative else x if b.init is None else x * 0 + b.init
            u = _to_free(x0, b)
            return u if b.per_flight else u[:n_groups]

        leaves, treedef = jax.tree.flatten(reference)
        theta0 = jax.tree.unflatten(
            treedef, [start(x, b) for x, b in zip(leaves, bounds, strict=True)]
        )
        data = _Data(
            params=params,
            env=env,
            seg=seg.device(),
            static=static,
            reference=reference,
            group=jnp.asarray(groups),
            fill_prior_frac=jnp.asarray(s.fill_prior_frac),
            huber_delta=jnp.asarray(s.huber_delta),
            bounds=bounds,
            cfg=cfg,
            n_steps=s.n_steps,
            cd_model=s.cd_model,
            cda_model=s.cda_model,
        )
        return cls(flights, s, joint, seg, data, theta0)

    @property
    def labels(self) -> tuple[str, ...]:
        """The fitted leaves' labels, leaf order (``FitBound.label``)."""
        return tuple(b.label for b in self.data.bounds)

    def values(self, theta: FreeBalloon) -> dict[str, Array]:
        """The constrained fitted values per flight by label (:func:`named_values`)."""
        return named_values(theta, self.data)

    def vehicle(self, theta: FreeBalloon) -> FreeBalloon:
        """The flights' stacked vehicles (leading flight axis) of ``theta``."""
        return fitted_leaves(theta, self.data)

    def loss(self, theta: FreeBalloon) -> float:
        """The loss at ``theta`` (float)."""
        return float(self.loss_and_grad(theta)[0])

    def loss_and_grad(self, theta: FreeBalloon) -> tuple[Array, FreeBalloon]:
        """The jitted ``jax.value_and_grad`` of the loss at ``theta``: (loss, grad)."""
        (val, _), grad = _loss_and_grad(theta, self.data)
        return val, grad

    def residuals(self, theta: FreeBalloon) -> tuple[np.ndarray, np.ndarray]:
        """Simulated minus observed altitude [m] and vertical speed [m/s] at the compared
        fixes, (S, J) each, 0 where masked."""
        (_, (rz, rv)), _ = _loss_and_grad(theta, self.data)
        seg = self.segments
        return np.asarray(rz) * seg.sigma_z_m, np.asarray(rv) * seg.sigma_vz_m_s

    def theta_of(self, values: dict[str, ArrayLike]) -> FreeBalloon:
        """The parameters of constrained ``values`` by label (scalars or one per entry;
        labels not given keep :attr:`theta0`'s)."""
        leaves, treedef = jax.tree.flatten(self.theta0)
        out = []
        for u0, b in zip(leaves, self.data.bounds, strict=True):
            if b.label in values:
                x = jnp.broadcast_to(jnp.asarray(values[b.label], u0.dtype), u0.shape)
                u0 = _to_free(x, b)
            out.append(u0)
        return jax.tree.unflatten(treedef, out)

    def reference_theta(
        self, cd: float, cda0_m2: Sequence[float] | np.ndarray, fill: float = 1.0
    ) -> FreeBalloon:
        """The parameters of a constant ascent ``cd``, a constant CdA per flight and a
        fill factor (the crisis curve with equal ends is a constant)."""
        return self.theta_of(
            {
                "cd": cd,
                "cd_subcritical": cd,
                "cd_supercritical": cd,
                "fill": fill,
                "cda0_m2": np.asarray(cda0_m2, float),
                "cda_slope": 0.0,
            }
        )

    def bounds(self) -> tuple[FreeBalloon, FreeBalloon]:
        """The L-BFGS-B box of ``theta`` (low, high trees): each leaf's
        :class:`~habjax.drag.FitBound` box, unconstrained; the fill's also within
        +-3 prior sigmas."""
        leaves, treedef = jax.tree.flatten(self.theta0)
        f = _FILL_BOUND_SIGMAS * self.settings.fill_prior_frac
        lo, hi = [], []
        for u0, b in zip(leaves, self.data.bounds, strict=True):
            a, c = (math.log(b.lo), math.log(b.hi)) if b.log else (b.lo, b.hi)
            if b.relative:
                a, c = max(a, -f), min(c, f)
            lo.append(jnp.full_like(u0, a))
            hi.append(jnp.full_like(u0, c))
        return jax.tree.unflatten(treedef, lo), jax.tree.unflatten(treedef, hi)

    def flat_names(self) -> list[str]:
        """A name for every entry of the flattened ``theta`` (``ravel_pytree`` order),
        e.g. ``cd_subcritical[0]``, ``fill[3]``."""
        return [
            f"{b.label}[{i}]"
            for u, b in zip(jax.tree.leaves(self.theta0), self.data.bounds, strict=True)
            for i in range(int(np.asarray(u).size))
        ]


def _require_x64() -> None:
    if not jax.config.read("jax_enable_x64"):
        raise RuntimeError(
            "habjax.fit needs float64: call jax.config.update('jax_enable_x64', True) first"
        )


def _pad_segments(seg: Segments, target: int | None = None) -> Segments:
    n = seg.n
    if target is None:
        target = -(-n // _SEGMENT_BUCKET) * _SEGMENT_BUCKET
    if target < n:
        raise ValueError(f"n_segments: {target} is fewer than the {n} segments of the flights")
    if target == n:
        return seg
    extra = target - n

    def pad(a: np.ndarray) -> np.ndarray:
        fill = a[-1:] if a.dtype != bool else np.zeros_like(a[-1:])
        return np.concatenate([a, np.repeat(fill, extra, axis=0)])

    return Segments(**{f.name: pad(getattr(seg, f.name)) for f in dataclasses.fields(seg)})


def _cda_guess(fl: FlightData) -> float:
    """CdA_0 [m^2]: the launch facts' parachute, else from the descent below 10 km (median
    of ``2 m g / (rho v^2)``)."""
    if fl.cda_guess_m2 is not None:
        b = parachute.Parachute.fit_bounds["cda_m2"]
        return float(np.clip(fl.cda_guess_m2, b.lo, b.hi))
    ph = fl.phases
    sel = np.zeros(len(fl.tel), bool)
    sel[ph.descent] = True
    sel &= (fl.tel.alt_m < 10_000.0) & (fl.vz_m_s < -1.0)
    if sel.sum() < 10:
        return 4.0
    rho = np.asarray(standard_atmosphere(fl.tel.alt_m[sel]).density)
    cda = 2.0 * fl.payload_mass_kg * 9.80665 / (rho * fl.vz_m_s[sel] ** 2)
    return float(np.clip(np.median(cda), 0.1, 100.0))
