"""The balloon's ascent-drag laws (one ``eqx.Module`` each) and the drag force.

An ascent-drag law is a PyTree: its Python type picks the formula (static: part of the
compiled program, like a diffrax solver) and its numbers are array leaves (vmappable,
perturbed by the ensemble, fitted by ``eqx.partition``). Every law has
``cd(reynolds, mach)`` and ``cd_re(reynolds, mach)`` (``Cd * Re``, finite at Re = 0, what
the drag force uses). The laws (physics note 3):

* :class:`CrisisCd` ``(cd_subcritical, cd_supercritical, log10_re_critical,
  width_decades)``: a drag crisis in log10(Re) (:func:`crisis_cd`);
  :meth:`CrisisCd.fitted` is the curve fitted to the six EOSS flights, read from the
  package data file ``habjax/data/fitted_vehicle.json`` (written by
  ``benchmarks/fit_flights.py``): the physics mode's default;
* :class:`ConstantCd` ``(value)``: a constant (the CUSF / seed band 0.25-0.30, default 0.27);
* :class:`UltraLowCd` ``(value=0.05)``: the seed's "ultra-low drag" 0.05 for
  1e4 < Re < 2e5, the sphere curve outside;
* :class:`AstraCd` ``()``: ASTRA's 0.425 -> 0.225 transition at Re 3.3e5;
* :class:`SphereCd` ``(variant)``: the smooth sphere of :mod:`habjax.sphere`.

Below Re ~ 1e3 a balloon is a sphere in viscous flow: every law is joined to the sphere's
Stokes / Oseen / Schiller-Naumann Cd over Re 316-3162, which keeps the drag Stokes-like,
not zero, as the relative speed goes to 0; the Mach factor (physics note 4)
multiplies the result. A law only says its Cd above Re ~ 1e3 (``high_cd``).

Adding a drag law (one class and its test). Say a balloon whose Cd falls as a power of
Re, ``Cd = a (Re / 1e5)^-b``::

    class PowerLawCd(drag.AscentDrag):
        a: Array                      # Cd at Re = 1e5 [-]
        b: Array                      # exponent [-]
        cd_leaves = ("a",)            # what scales the curve (ensemble Cd spread)
        fit_bounds = {                # what habjax.fit fits: box, log, start, label
            "a": drag.FitBound(0.02, 3.0, True, 0.3, "a"),
            "b": drag.FitBound(-1.0, 1.0, False, 0.0, "b"),
        }

        def high_cd(self, reynolds, log10_re):
            return self.a * jnp.exp(-self.b * (log10_re - 5.0) * math.log(10.0))

    b = habjax.build(launch, Flight(profile="physics", balloon="k1500", ...), winds)
    law = PowerLawCd(jnp.asarray(0.3), jnp.asarray(0.2))
    params = eqx.tree_at(lambda p: p.vehicle.balloon.drag, b.params, law)
    habjax.simulate(params, b.env, b.cfg)

That is all the engine needs: :func:`habjax.integrate.step` calls ``law.cd_re`` of
whatever law the vehicle's balloon carries; :mod:`habjax.fit` fits ``a`` and ``b`` as
leaves of the vehicle (its filter spec comes from ``fit_bounds``; ``eqx.partition``).
Its test checks ``high_cd`` against a hand value and that ``cd`` equals it above Re 1e4
(``tests/test_vehicle.py::test_a_new_law_is_one_class``). To offer it by name on the
command line, add it to :func:`drag_law`.

Decision on the seed: ASTRA's linear ramp is replaced by a smoothstep in log10(Re) over
the same interval (same end values, C1; physics note 1).
"""

from __future__ import annotations

import abc
import functools
import json
import math
from collections.abc import Callable
from importlib import resources
from typing import Any, ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from habjax.catalogue import BALLOON_MODELS
from habjax.smooth import blend, blend_weight, safe_norm
from habjax.sphere import (
    CD_MACH_REFERENCE,
    MACH_MODELS,
    RE_MIN,
    SPHERE_VARIANTS,
    as_floats,
    check_choice,
    compressible_cd,
    compressible_cd_re,
    join_viscous,
    log10_re,
    mach_factor,
    mach_number,
    reynolds_number,
    roughness_factor,
    roughness_shift,
    sphere_cd,
    sphere_cd_re,
    sphere_high_cd,
)
from habjax.startup import device_array

__all__ = [
    "RE_MIN",
    "SPHERE_VARIANTS",
    "MACH_MODELS",
    "BALLOON_MODELS",
    "BALLOON_CD_ASCENT_DEFAULT",
    "BALLOON_CD_ULTRA_LOW",
    "BALLOON_CD_FITTED",
    "FitBound",
    "CD_MACH_REFERENCE",
    "reynolds_number",
    "mach_number",
    "sphere_cd_re",
    "sphere_cd",
    "mach_factor",
    "roughness_shift",
    "roughness_factor",
    "AscentDrag",
    "ConstantCd",
    "CrisisCd",
    "UltraLowCd",
    "AstraCd",
    "SphereCd",
    "drag_law",
    "fitted_vehicle",
    "balloon_cd",
    "balloon_cd_re",
    "crisis_cd",
    "drag_rate",
    "cda_drag_rate",
    "drag_force",
]

# CUSF burst calculator / seed "published research" band 0.25-0.30 (physics note 3): the
# default Cd of the constant law.
BALLOON_CD_ASCENT_DEFAULT = 0.27
# The seed's "ultra-low drag" ascending-balloon Cd for 1e4 < Re < 2e5.
BALLOON_CD_ULTRA_LOW = 0.05

_ULTRA_LOW_RE = (1e4, 2e5)  # seed: Cd 0.05 for 1e4 < Re < 2e5
_ULTRA_LOW_BLEND_DECADES = 0.3  # blends lie outside that band, 0.3 decade wide each
_ASTRA_CD = (0.425, 0.225)  # ASTRA: below / above the transition
_ASTRA_RE = (3.296e5, 3.296e5 + 0.363e5)  # ASTRA: transition Re and width
_CRISIS_FIELDS = ("cd_subcritical", "cd_supercritical", "log10_re_critical", "width_decades")


@functools.cache
def fitted_vehicle() -> dict[str, Any]:
    """The fitted vehicle values of the package data file ``data/fitted_vehicle.json``.

    Written by ``benchmarks/fit_flights.py`` (the joint fit to the six EOSS flights);
    ``balloon_drag`` holds the :class:`CrisisCd` numbers, ``parachute.cda_slope`` the
    parachute's CdA altitude slope k [-] per 10 km.
    """
    text = resources.files("habjax").joinpath("data/fitted_vehicle.json").read_text("utf-8")
    return json.loads(text)


# The fitted crisis curve as a tuple (cd_sub, cd_sup, log10 Re_c, width [decades]).
BALLOON_CD_FITTED: tuple[float, float, float, float] = tuple(  # type: ignore[assignment]
    float(fitted_vehicle()["balloon_drag"][k]) for k in _CRISIS_FIELDS
)


def crisis_cd(
    reynolds: ArrayLike,
    cd_subcritical: ArrayLike,
    cd_supercritical: ArrayLike,
    log10_re_critical: ArrayLike,
    width_decades: ArrayLike,
) -> Array:
    """Ascent Cd [-] of a balloon through the drag crisis: a logistic step in log10(Re).

    ``log Cd = log Cd_sup + (log Cd_sub - log Cd_sup) sigma(-(log10 Re - x_c) / w)`` with
    ``sigma`` the logistic function: ``Cd_sub`` well below ``Re_c = 10^x_c``,
    ``Cd_sup`` well above, the geometric mean at ``Re_c``; ``w`` [decades] sets the
    width (Cd goes 12 % to 88 % of the way in log over ``x_c -+ 2w``). C-infinity in Re
    (physics note 1); Re is floored at 1 so ``Re = 0`` stays finite. The shape is
    the sphere's drag crisis (physics note 2) that Gallice et al. (2011, AMT 4,
    2235) found in the ascent of sounding balloons; its four numbers are fitted to
    flights by :func:`habjax.fit.fit_flights`.
    """
    x = jnp.log10(jnp.maximum(jnp.asarray(reynolds), 1.0))
    lo = jnp.log(jnp.asarray(cd_subcritical))
    hi = jnp.log(jnp.asarray(cd_supercritical))
    s = jax.nn.sigmoid(-(x - log10_re_critical) / width_decades)
    return jnp.exp(hi + (lo - hi) * s)


# --- the laws ----------------------------------------------------------------------------


class FitBound(NamedTuple):
    """How :mod:`habjax.fit` treats one leaf of a model (the ``fit_bounds`` table of each
    model class, keyed by field name): the box ``[lo, hi]`` of physically possible values
    (the leaf's unit; with ``relative``, factors of the vehicle's own value), fitted as a
    logarithm (``log``, positive leaves) or as is, started at ``init`` (None: the
    vehicle's own value), ``per_flight`` (every flight has its own value even in a joint
    fit: its fill, its parachute), and ``label``, the name the fit reports it under."""

    lo: float
    hi: float
    log: bool
    init: float | None
    label: str
    per_flight: bool = False
    relative: bool = False


class AscentDrag(eqx.Module):
    """An ascending balloon's drag law: ``Cd(Re, Ma)``. Subclass and define ``high_cd``.

    ``cd_leaves`` names the leaves that scale the whole curve (the ensemble multiplies
    them by one log-normal factor per member; a law with none has no Cd spread).
    ``fit_bounds`` (:class:`FitBound` per field) are the leaves :mod:`habjax.fit` fits
    (their filter spec; none: a law with nothing to fit).
    """

    cd_leaves: ClassVar[tuple[str, ...]] = ()
    fit_bounds: ClassVar[dict[str, FitBound]] = {}

    @abc.abstractmethod
    def high_cd(self, reynolds: Array, log10_re: Array) -> Array:
        """Cd [-] above Re ~ 1e3 (``log10_re`` is log10 of Re floored at RE_MIN)."""

    def cd_re(
        self, reynolds: ArrayLike, mach: ArrayLike = 0.0, mach_model: str = "prandtl-glauert"
    ) -> Array:
        """``Cd * Re`` [-] at Reynolds number ``reynolds`` and Mach ``mach``; 24 at Re 0."""
        re, m = as_floats(reynolds, mach)
        x = log10_re(re)
        cd_re, _ = join_viscous(re, x, self.high_cd(re, x))
        return compressible_cd_re(cd_re, re, m, mach_model)

    def cd(
        self, reynolds: ArrayLike, mach: ArrayLike = 0.0, mach_model: str = "prandtl-glauert"
    ) -> Array:
        """Drag coefficient Cd [-] (Re floored at :data:`RE_MIN`)."""
        re, m = as_floats(reynolds, mach)
        x = log10_re(re)
        _, cd = join_viscous(re, x, self.high_cd(re, x))
        return compressible_cd(cd, m, mach_model)

    def scaled(self, factor: ArrayLike) -> AscentDrag:
        """The law with its Cd multiplied by ``factor`` (the leaves of ``cd_leaves``)."""
        if not self.cd_leaves:
            return self
        return eqx.tree_at(
            lambda law: [getattr(law, k) for k in law.cd_leaves],
            self,
            replace_fn=lambda x: x * factor,
        )


def _leaf(x: ArrayLike) -> Array:
    """A float leaf: arrays keep their dtype, Python numbers get the default float."""
    if isinstance(x, int | float):  # host-built: no conversion program at start-up
        return device_array(x, jnp.result_type(float))
    return jnp.asarray(x)


def _like(leaf: Array, x: Array) -> Array:
    """A law's leaf in the dtype of the flow quantities (float32 engines stay float32)."""
    return jnp.asarray(leaf).astype(jnp.asarray(x).dtype)


class ConstantCd(AscentDrag):
    """A constant ascent Cd ``value`` [-] (CUSF's calculator, the seed's 0.25-0.30 band)."""

    value: Array = eqx.field(converter=_leaf, default=BALLOON_CD_ASCENT_DEFAULT)
    cd_leaves: ClassVar[tuple[str, ...]] = ("value",)
    # A bluff body's Cd; the box keeps the optimiser out of the corner where a
    # near-zero free lift and Cd let the balloon's inertia imitate speed changes.
    fit_bounds: ClassVar[dict[str, FitBound]] = {"value": FitBound(0.02, 3.0, True, 0.27, "cd")}

    def high_cd(self, reynolds: Array, log10_re: Array) -> Array:
        return _like(self.value, log10_re) * jnp.ones_like(log10_re)


class CrisisCd(AscentDrag):
    """A drag crisis in log10(Re) (:func:`crisis_cd`); ``CrisisCd.fitted()`` is the
    curve fitted to the EOSS flights (package data, :func:`fitted_vehicle`)."""

    cd_subcritical: Array = eqx.field(converter=_leaf)
    cd_supercritical: Array = eqx.field(converter=_leaf)
    log10_re_critical: Array = eqx.field(converter=_leaf)
    width_decades: Array = eqx.field(converter=_leaf)
    # Scaling both plateaus by f multiplies the whole curve by f (it is log-linear).
    cd_leaves: ClassVar[tuple[str, ...]] = ("cd_subcritical", "cd_supercritical")
    # Bluff-body Cds, the crisis inside Re 1e4-3e6 (start: a crisis near Re 2.5e5).
    fit_bounds: ClassVar[dict[str, FitBound]] = {
        "cd_subcritical": FitBound(0.02, 3.0, True, 0.6, "cd_subcritical"),
        "cd_supercritical": FitBound(0.02, 3.0, True, 0.2, "cd_supercritical"),
        "log10_re_critical": FitBound(4.0, 6.5, False, 5.4, "log10_re_critical"),
        "width_decades": FitBound(0.02, 2.0, True, 0.15, "width_decades"),
    }

    @classmethod
    def fitted(cls) -> CrisisCd:
        """The joint fit to the six EOSS flights (``habjax/data/fitted_vehicle.json``)."""
        return cls(*(_leaf(x) for x in BALLOON_CD_FITTED))

    def high_cd(self, reynolds: Array, log10_re: Array) -> Array:
        return crisis_cd(
            reynolds,
            _like(self.cd_subcritical, reynolds),
            _like(self.cd_supercritical, reynolds),
            _like(self.log10_re_critical, reynolds),
            _like(self.width_decades, reynolds),
        )


class UltraLowCd(AscentDrag):
    """The seed's "ultra-low drag": ``value`` (0.05) inside 1e4 < Re < 2e5, the sphere
    curve (``variant``, ``roughness`` k/D) outside, blended over 0.3 decade outside."""

    value: Array = eqx.field(converter=_leaf, default=BALLOON_CD_ULTRA_LOW)
    roughness: Array = eqx.field(converter=_leaf, default=0.0)
    variant: str = eqx.field(static=True, default="enhanced")
    cd_leaves: ClassVar[tuple[str, ...]] = ("value",)

    def __check_init__(self) -> None:
        check_choice("variant", self.variant, SPHERE_VARIANTS)

    def high_cd(self, reynolds: Array, log10_re: Array) -> Array:
        sphere = sphere_high_cd(reynolds, log10_re, _like(self.roughness, reynolds), self.variant)
        lo, hi = (math.log10(v) for v in _ULTRA_LOW_RE)
        d = _ULTRA_LOW_BLEND_DECADES
        inside = blend_weight(log10_re, lo - d, lo) * (1.0 - blend_weight(log10_re, hi, hi + d))
        return blend(inside, sphere, _like(self.value, reynolds))


class AstraCd(AscentDrag):
    """ASTRA's balloon Cd: 0.425 below Re 3.296e5, 0.225 above 3.659e5 (smoothstep in
    log10(Re) instead of ASTRA's linear ramp). No leaves: nothing to perturb or fit."""

    def high_cd(self, reynolds: Array, log10_re: Array) -> Array:
        w = blend_weight(log10_re, math.log10(_ASTRA_RE[0]), math.log10(_ASTRA_RE[1]))
        return blend(w, _ASTRA_CD[0], _ASTRA_CD[1])


class SphereCd(AscentDrag):
    """The smooth sphere (:func:`habjax.sphere.sphere_cd`), ``variant`` "enhanced" or
    "standard", relative roughness ``roughness`` k/D [-]."""

    roughness: Array = eqx.field(converter=_leaf, default=0.0)
    variant: str = eqx.field(static=True, default="enhanced")

    def __check_init__(self) -> None:
        check_choice("variant", self.variant, SPHERE_VARIANTS)

    def high_cd(self, reynolds: Array, log10_re: Array) -> Array:
        return sphere_high_cd(reynolds, log10_re, _like(self.roughness, reynolds), self.variant)


def drag_law(
    model: str,
    cd: ArrayLike | None = None,
    *,
    variant: str = "enhanced",
    roughness: ArrayLike = 0.0,
) -> AscentDrag:
    """The ascent-drag law of a name (:data:`BALLOON_MODELS`), as the CLI and API name it.

    ``cd`` [-] is the constant of ``"constant"`` (default 0.27) and of ``"ultra-low"``
    (default 0.05); the other laws have no single Cd, and giving one raises ValueError
    naming ``balloon cd`` (a constant Cd is chosen with ``model="constant"``).
    """
    check_choice("balloon cd model", model, BALLOON_MODELS)
    if cd is not None and model not in ("constant", "ultra-low"):
        raise ValueError(
            f"balloon cd: a constant Cd ({cd}) needs balloon cd model 'constant' (or"
            f" 'ultra-low'); the {model!r} law has no single Cd"
        )
    if model == "constant":
        return ConstantCd(_leaf(BALLOON_CD_ASCENT_DEFAULT if cd is None else cd))
    if model == "fitted":
        return CrisisCd.fitted()
    if model == "ultra-low":
        value = BALLOON_CD_ULTRA_LOW if cd is None else cd
        return UltraLowCd(_leaf(value), _leaf(roughness), variant)
    if model == "astra":
        return AstraCd()
    return SphereCd(_leaf(roughness), variant)


# --- function interface (curves for plots and tests) ---------------------------------------


def _balloon_parts(
    reynolds: ArrayLike,
    mach: ArrayLike,
    phase: ArrayLike,
    law: AscentDrag,
    roughness: ArrayLike,
    variant: str,
) -> tuple[Array, Array, Array, Array]:
    """``(Cd*Re, Cd, Re, Ma)`` of the balloon before the Mach correction."""
    re, m, p, k = as_floats(reynolds, mach, phase, roughness)
    x = log10_re(re)
    # A phase known at trace time needs only its own branch.
    static_phase = phase if isinstance(phase, int | float) else None
    if static_phase is not None and static_phase <= 0.0:
        a = join_viscous(re, x, law.high_cd(re, x))
        return a[0], a[1], re, m
    if static_phase is not None and static_phase >= 1.0:
        d = join_viscous(re, x, sphere_high_cd(re, x, k, variant))
        return d[0], d[1], re, m
    ascent = join_viscous(re, x, law.high_cd(re, x))
    descent = join_viscous(re, x, sphere_high_cd(re, x, k, variant))
    p = jnp.clip(p, 0.0, 1.0)
    return blend(p, ascent[0], descent[0]), blend(p, ascent[1], descent[1]), re, m


def _law(model: str | AscentDrag, cd: Any, variant: str, roughness: Any) -> AscentDrag:
    if isinstance(model, AscentDrag):
        return model
    check_choice("model", model, BALLOON_MODELS)
    return drag_law(model, cd, variant=variant, roughness=roughness)


def balloon_cd(
    reynolds: ArrayLike,
    mach: ArrayLike = 0.0,
    phase: ArrayLike = 0.0,
    model: str | AscentDrag = "constant",
    cd_ascent: ArrayLike | None = None,
    *,
    roughness: ArrayLike = 0.0,
    variant: str = "enhanced",
    mach_model: str = "prandtl-glauert",
) -> Array:
    """Drag coefficient Cd [-] of a latex weather balloon (physics note 3).

    ``phase`` [-] in [0, 1] (clipped): 0 ascending, 1 descending, linear blend between;
    descending uses the sphere curve (:func:`sphere_cd`, ``variant``, ``roughness``).
    Ascending: ``model``, a law (:class:`AscentDrag`) or its name in
    :data:`BALLOON_MODELS` (``"fitted"`` :meth:`CrisisCd.fitted`, ``"constant"``
    :class:`ConstantCd` (``cd_ascent``, default 0.27), ``"ultra-low"`` :class:`UltraLowCd`
    (``cd_ascent``, default 0.05), ``"astra"`` :class:`AstraCd`, ``"sphere"``
    :class:`SphereCd`). The Mach factor (``mach``, ``mach_model``) multiplies the result.
    Raises ``ValueError`` for an unknown ``model``, ``variant`` or ``mach_model``, or a
    ``cd_ascent`` given to a law without a single Cd.
    """
    check_choice("variant", variant, SPHERE_VARIANTS)
    check_choice("mach_model", mach_model, MACH_MODELS)
    law = _law(model, cd_ascent, variant, roughness)
    _, cd, _, m = _balloon_parts(reynolds, mach, phase, law, roughness, variant)
    return compressible_cd(cd, m, mach_model)


def balloon_cd_re(
    reynolds: ArrayLike,
    mach: ArrayLike = 0.0,
    phase: ArrayLike = 0.0,
    model: str | AscentDrag = "constant",
    cd_ascent: ArrayLike | None = None,
    *,
    roughness: ArrayLike = 0.0,
    variant: str = "enhanced",
    mach_model: str = "prandtl-glauert",
) -> Array:
    """``Cd * Re`` [-] of :func:`balloon_cd` (same arguments), finite at Re = 0 (24).

    Use it for the drag force (:func:`drag_force`), which stays finite at zero speed.
    """
    check_choice("variant", variant, SPHERE_VARIANTS)
    check_choice("mach_model", mach_model, MACH_MODELS)
    law = _law(model, cd_ascent, variant, roughness)
    cd_re, _, re, m = _balloon_parts(reynolds, mach, phase, law, roughness, variant)
    return compressible_cd_re(cd_re, re, m, mach_model)


CdReFn = Callable[[Array, Array], Array]


def drag_rate(viscosity_pa_s: ArrayLike, diameter_m: ArrayLike, cd_re: ArrayLike) -> Array:
    """Drag force per unit relative speed ``|F| / |v_rel| = (pi/8) mu D (Cd Re)`` [kg/s]
    of a sphere of diameter ``diameter_m`` (what the engine's exponential integrator
    linearises; :func:`drag_force` is ``-drag_rate * v_rel``)."""
    return (math.pi / 8.0) * jnp.asarray(viscosity_pa_s) * jnp.asarray(diameter_m) * cd_re


def cda_drag_rate(density_kg_m3: ArrayLike, cda_m2: ArrayLike, speed_m_s: ArrayLike) -> Array:
    """Drag force per unit relative speed ``0.5 rho CdA |v_rel|`` [kg/s] of a body of drag
    area ``cda_m2`` (a parachute), at relative speed ``speed_m_s``."""
    return 0.5 * jnp.asarray(density_kg_m3) * jnp.asarray(cda_m2) * jnp.asarray(speed_m_s)


def drag_force(
    v_rel_m_s: ArrayLike,
    density_kg_m3: ArrayLike,
    viscosity_pa_s: ArrayLike,
    diameter_m: ArrayLike,
    cd_re: ArrayLike | None = None,
    *,
    cd_re_fn: CdReFn | None = None,
    speed_of_sound_m_s: ArrayLike | None = None,
) -> Array:
    """Drag force [N] on a sphere of diameter ``diameter_m`` [m] (seed "Drag Force").

    ``F = -(pi/8) mu D (Cd Re) v_rel``, algebraically ``-0.5 rho Cd A |v_rel| v_rel`` with
    ``A = pi D^2 / 4`` and ``Re = rho |v_rel| D / mu``; at small speed it tends to the
    Stokes drag ``-3 pi mu D v_rel`` and it is finite, continuous and differentiable at
    ``v_rel = 0``.

    ``v_rel_m_s``: velocity of the body relative to the air [m/s], vectors along the
    last axis (3 for ENU, any size); ``density_kg_m3``, ``viscosity_pa_s`` (dynamic, Pa s)
    and ``diameter_m`` broadcast with the leading axes.

    Which Cd curve is used (first one given wins):

    * ``cd_re``: a precomputed ``Cd * Re`` (e.g. from :func:`balloon_cd_re`), broadcast
      with the leading axes;
    * ``cd_re_fn(reynolds, mach) -> Cd * Re``: any curve as a function of Re and Ma, e.g.
      ``lambda re, ma: balloon_cd_re(re, ma, phase=p)``;
    * neither: :func:`sphere_cd_re` (enhanced smooth sphere).

    ``mach`` is ``|v_rel| / speed_of_sound_m_s`` [-] when ``speed_of_sound_m_s`` [m/s] is
    given, otherwise 0 (incompressible).
    """
    a = 1.0 if speed_of_sound_m_s is None else speed_of_sound_m_s
    v, rho, mu, diameter, a = as_floats(v_rel_m_s, density_kg_m3, viscosity_pa_s, diameter_m, a)
    speed = safe_norm(v, axis=-1)
    if cd_re is None:
        re = reynolds_number(speed, diameter, rho, mu)
        mach = jnp.zeros_like(speed) if speed_of_sound_m_s is None else mach_number(speed, a)
        if cd_re_fn is None:
            cd_re = sphere_cd_re(re, mach=mach)
        else:
            cd_re = cd_re_fn(re, mach)
    coefficient = -drag_rate(mu, diameter, jnp.asarray(cd_re, v.dtype))
    return coefficient[..., None] * v
