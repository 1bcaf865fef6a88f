"""Drag coefficient of a sphere: viscous regimes, drag crisis, roughness and Mach number.

Pure ``jax.numpy`` functions of arrays: they broadcast, and are safe under ``jit``,
``vmap`` and ``grad`` everywhere, including Reynolds number 0 and relative speed 0.
Every regime switch is a C1 smoothstep blend (physics note 1), in log10(Re) for
Reynolds edges and in Ma for Mach edges; no Python ``if`` touches a traced value.
:mod:`habjax.drag` builds the balloon's ascent-drag laws and the drag force on these.

Why the force is written with ``Cd * Re``: ``Cd = 24/Re`` diverges as the speed goes
to 0 but ``Cd * Re`` tends to 24 (Stokes), so
``F = -(pi/8) mu D (Cd Re) v_rel`` (algebraically ``-0.5 rho Cd A |v| v``) is finite,
continuous and differentiable at ``v_rel = 0``. Functions ending in ``_re`` return
``Cd * Re``; the plain ones return ``Cd``, whose Re is floored at :data:`RE_MIN`
(so ``Cd(0) = 24 / RE_MIN = 2.4e13``, large but finite, also in float32).

Sources (seed = the aerodynamics specification habjax was written from; "physics note N"
is item N of the README's "Physics notes"):

* sphere curve: seed "Empirical Correlations" (``"standard"``) and "Enhanced Drag
  Model" (``"enhanced"``), as decided in physics note 2;
* Mach factor: seed "Compressibility Corrections" and the enhanced model's
  ``_apply_mach_correction``, physics note 4;
* roughness: seed "Surface Roughness Effects" (exp(-5 k/D), 1 + 20 k/D), physics
  note 5.

Decisions on the seed's contradictions (each also stated where it is implemented):

* ``"standard"`` supercritical: the seed's ``0.06 + 0.5 exp(-(Re - 5e5)/1e6)`` is 0.56
  at the very Re (5e5) where its own crisis ends at 0.06; joined by a blend it would put a
  second hump (Cd 0.36 at Re 1e6) after the crisis. habjax drops the exponential term and
  keeps the seed's 0.06 floor after the crisis (the default ``"enhanced"`` variant carries
  the supercritical recovery).
* ``"enhanced"``: the crisis ends at 0.05 at Re 3.5e5 but the seed's supercritical
  formula gives 0.144 there; the supercritical formula is blended in after the crisis,
  over Re 3.5e5-7e5, so the curve touches the seed's 0.05 floor and then recovers.
* The seed's linear ramps (standard crisis) are replaced by smoothstep ramps over the
  same Re interval (same end values, C1).
* Roughness: the seed's "early transition" clause (Cd forced from 0.47 to 0.25 between
  the rough and the smooth critical Re, then back to the smooth curve) jumps at 2e5 and is
  dropped; the critical-Re shift and the supercritical factor are kept.
* Mach: the transonic bump uses ``exp(-25 (M - 0.95)^2)`` (the seed's formula writes
  ``exp(+25 ...)``, a sign typo; its code has the minus sign).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from habjax.smooth import blend, blend_weight

__all__ = [
    "RE_MIN",
    "SPHERE_VARIANTS",
    "MACH_MODELS",
    "CD_MACH_REFERENCE",
    "reynolds_number",
    "mach_number",
    "roughness_shift",
    "roughness_factor",
    "sphere_cd_re",
    "sphere_cd",
    "mach_factor",
    "sphere_high_cd",
    "join_viscous",
    "compressible_cd",
    "compressible_cd_re",
    "check_choice",
    "as_floats",
    "log10_re",
]

RE_MIN = 1e-12  # floor of Re in Cd = (Cd Re) / Re [-]; Cd(Re <= RE_MIN) = 24 / RE_MIN

SPHERE_VARIANTS = ("enhanced", "standard")
MACH_MODELS = ("prandtl-glauert", "karman-tsien", "none")
# Incompressible Cd assumed by mach_factor when none is given: the enhanced subcritical
# plateau (the Mach data the seed's corrections describe are for a subcritical sphere).
CD_MACH_REFERENCE = 0.47

# --- low-Re sphere regimes (seed "_smooth_sphere_cd"): log10(Re) blend bands ----------
_STOKES_OSEEN_BAND = (-1.5, -0.5)  # around the seed's edge Re = 0.1
_OSEEN_SN_BAND = (-0.5, 0.5)  # around Re = 1
_SN_PLATEAU_BAND = (2.5, 3.5)  # around Re = 1e3 (Schiller-Naumann ends there)
# Schiller-Naumann uses Re**0.687, whose derivative is infinite at Re = 0; it is only
# weighted above Re ~ 0.3, so it is evaluated at Re floored here (finite gradient).
_SN_RE_FLOOR = 1e-3
# The post-crisis formulas contain sqrt(Re); they are weighted only above Re ~ 3e2.
_HIGH_RE_FLOOR = 1.0

# --- drag crisis and supercritical, per variant: (plateau, crisis start, crisis end,
# post-crisis floor, end of the band over which the supercritical formula is blended in)
_STANDARD = (0.44, 2e5, 5e5, 0.06)
_ENHANCED = (0.47, 2e5, 3.5e5, 0.05, 7e5)

# --- Mach factor -------------------------------------------------------------------------
_MACH_INCOMPRESSIBLE = 0.3  # factor exactly 1 below this
_MACH_COMPRESSIBLE_BAND = (_MACH_INCOMPRESSIBLE, 0.5)  # 1 -> Prandtl-Glauert / Karman-Tsien
_MACH_BETA_CAP_BAND = (0.7, 0.9)  # beta = sqrt(1 - M^2) blended to its Ma-0.8 value
_BETA_MIN = 0.6  # sqrt(1 - 0.8^2): the seed applies Prandtl-Glauert up to Ma 0.8
_MACH_BETA_EVAL_MAX = 0.9  # beta is evaluated at min(Ma, 0.9): no pole, no NaN
_TRANSONIC_DCD = 0.2  # seed: Delta Cd = 0.2 exp(-25 (M - 0.95)^2)
_TRANSONIC_CENTRE, _TRANSONIC_WIDTH = 0.95, 25.0
_TRANSONIC_WINDOW = (0.6, 0.8)  # the seed applies the bump from Ma 0.8
_SUPERSONIC_BAND = (1.0, 1.3)  # transonic -> supersonic (seed edge 1.2)
_WAVE_CD = (0.82, 0.18)  # seed enhanced model: Cd_wave = 0.82 + 0.18 / M^2
_SMOOTH_MAX_WIDTH = 0.02  # smooth max(Cd, Cd_wave): exceeds max by at most 0.01
_CD_FACTOR_MIN = 1e-6  # floor of the Cd that mach_factor divides by

# --- roughness (seed "Surface Roughness Effects", enhanced model) --------------------
_ROUGH_SHIFT = 5.0  # Re_crit = Re_crit_smooth exp(-5 k/D)
_ROUGH_SUPER = 20.0  # Cd_super,rough = Cd_super,smooth (1 + 20 k/D)


def check_choice(name: str, value: object, allowed: tuple[str, ...]) -> None:
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


def as_floats(*values: ArrayLike) -> tuple[Array, ...]:
    """The values as arrays of one floating dtype: that of the array inputs (Python
    scalars do not widen float32), float64/float32 per ``jax_enable_x64`` otherwise."""
    arrays = [jnp.asarray(v) for v in values]
    dtype = jnp.result_type(*arrays, float)
    return tuple(a.astype(dtype) for a in arrays)


def log10_re(reynolds: ArrayLike) -> Array:
    """log10 of Re floored at RE_MIN (finite value and gradient, also in float32)."""
    return jnp.log10(jnp.maximum(jnp.asarray(reynolds), RE_MIN))


def _band_weight(x: ArrayLike, band: tuple[float, float]) -> Array:
    return blend_weight(x, band[0], band[1])


def _log_band(re0: float, re1: float) -> tuple[float, float]:
    return (math.log10(re0), math.log10(re1))


def reynolds_number(
    speed_m_s: ArrayLike,
    length_m: ArrayLike,
    density_kg_m3: ArrayLike,
    viscosity_pa_s: ArrayLike,
) -> Array:
    """Reynolds number ``Re = rho v L / mu`` [-] (seed "Reynolds Number and Flow Regimes").

    ``speed_m_s`` is the (non-negative) relative speed [m/s], ``length_m`` the diameter
    [m], ``density_kg_m3`` [kg/m^3], ``viscosity_pa_s`` the dynamic viscosity [Pa s].
    Re is 0 at zero speed.
    """
    return (
        jnp.asarray(density_kg_m3)
        * jnp.asarray(speed_m_s)
        * jnp.asarray(length_m)
        / jnp.asarray(viscosity_pa_s)
    )


def mach_number(speed_m_s: ArrayLike, speed_of_sound_m_s: ArrayLike) -> Array:
    """Mach number ``Ma = v / a`` [-] (seed "Compressibility Effects")."""
    return jnp.asarray(speed_m_s) / jnp.asarray(speed_of_sound_m_s)


def roughness_shift(roughness: ArrayLike) -> Array:
    """Factor ``exp(-5 k/D)`` [-] on the critical Reynolds numbers (seed, physics note 5).

    ``roughness`` is the relative roughness k/D [-], clipped at 0 (k/D = 0 gives exactly
    1, i.e. the smooth curve).
    """
    r = jnp.maximum(jnp.asarray(roughness), 0.0)
    return jnp.exp(-_ROUGH_SHIFT * r)


def roughness_factor(roughness: ArrayLike) -> Array:
    """Factor ``1 + 20 k/D`` [-] on the post-crisis Cd (seed, physics note 5); k/D >= 0."""
    r = jnp.maximum(jnp.asarray(roughness), 0.0)
    return 1.0 + _ROUGH_SUPER * r


def _low_re_cd_re(reynolds: Array, x: Array) -> Array:
    """Cd*Re of the low-Re sphere: Stokes 24, Oseen 24(1 + 3Re/16), Schiller-Naumann
    24(1 + 0.15 Re^0.687), blended in log10(Re) (seed ``_smooth_sphere_cd``). Finite at 0.
    """
    re = jnp.maximum(reynolds, 0.0)
    stokes = 24.0 * jnp.ones_like(re)
    oseen = 24.0 * (1.0 + 3.0 * re / 16.0)
    # Re^0.687 as exp(0.687 ln Re): XLA:CPU lowers ``pow`` (and its derivative, another
    # ``pow``) to a scalar libm call per element, exp and log are vectorised
    # (benchmarks/PROFILE.md); the same value to float rounding.
    sn_pow = jnp.exp(0.687 * jnp.log(jnp.maximum(re, _SN_RE_FLOOR)))
    schiller_naumann = 24.0 * (1.0 + 0.15 * sn_pow)
    low = blend(_band_weight(x, _STOKES_OSEEN_BAND), stokes, oseen)
    return blend(_band_weight(x, _OSEEN_SN_BAND), low, schiller_naumann)


def sphere_high_cd(reynolds: Array, x: Array, roughness: Array, variant: str) -> Array:
    """Cd above Re ~ 1e3: subcritical plateau, drag crisis, post-crisis (physics notes 2, 5).

    Roughness moves every crisis edge by ``exp(-5 k/D)`` (equivalently log10(Re) is
    shifted up by ``5 k/D log10(e)``) and multiplies the post-crisis Cd by ``1 + 20 k/D``.
    """
    r = jnp.maximum(roughness, 0.0)
    x_eff = x + (_ROUGH_SHIFT / math.log(10.0)) * r  # log10(Re / exp(-5 k/D))
    rough = roughness_factor(r)
    if variant == "standard":
        plateau, re_start, re_end, floor = _STANDARD
        # Seed's supercritical 0.06 + 0.5 exp(-(Re-5e5)/1e6) dropped (module docstring):
        # after the crisis Cd stays at the seed's 0.06 (times the roughness factor).
        post = floor * rough
        w_crisis = _band_weight(x_eff, _log_band(re_start, re_end))
        return blend(w_crisis, plateau * jnp.ones_like(x), post * jnp.ones_like(x))
    plateau, re_start, re_end, floor, re_super = _ENHANCED
    re_hi = jnp.maximum(reynolds, _HIGH_RE_FLOOR)
    supercritical = floor + 0.15 / (1.0 + jnp.sqrt(re_hi / 1e6))
    w_super = _band_weight(x_eff, _log_band(re_end, re_super))
    post = blend(w_super, floor, supercritical) * rough
    w_crisis = _band_weight(x_eff, _log_band(re_start, re_end))
    return blend(w_crisis, plateau, post)


def join_viscous(reynolds: Array, x: Array, high_cd: Array) -> tuple[Array, Array]:
    """Join the low-Re Cd*Re to a Cd valid above Re ~ 1e3; returns ``(Cd*Re, Cd)``.

    Both are computed from the same parts so that Cd above the join is exactly
    ``high_cd`` and Cd*Re at Re = 0 is exactly 24.
    """
    w = _band_weight(x, _SN_PLATEAU_BAND)
    low_cd_re = _low_re_cd_re(reynolds, x)
    re_pos = jnp.maximum(reynolds, 0.0)
    cd_re = (1.0 - w) * low_cd_re + w * re_pos * high_cd
    cd = (1.0 - w) * low_cd_re / jnp.maximum(reynolds, RE_MIN) + w * high_cd
    return cd_re, cd


def _cd_incompressible(re: Array, roughness: Array, variant: str) -> tuple[Array, Array]:
    x = log10_re(re)
    return join_viscous(re, x, sphere_high_cd(re, x, roughness, variant))


def _compressible(cd_scaled: Array, scale: Array, mach: Array, mach_model: str) -> Array:
    """``Cd(Ma) * scale`` from ``cd_scaled = Cd(0) * scale`` (physics note 4).

    With ``scale = 1`` this is Cd; with ``scale = Re`` it is Cd*Re, exact and smooth down
    to Re = 0 because every absolute Cd term (transonic rise, wave drag) enters times Re.

    * Ma <= 0.3: Cd(0) exactly.
    * 0.3-0.5: blended into Prandtl-Glauert ``cd/beta`` or Karman-Tsien
      ``cd/(beta + Ma^2/(1+beta) cd/2)`` (seed "Compressibility Corrections"; the ``cd``
      in the correction term saturated smoothly above 1, see :func:`mach_factor`).
    * Pole removed: ``beta = sqrt(1-Ma^2)`` is blended over Ma 0.7-0.9 into its Ma-0.8
      value 0.6 (the seed applies Prandtl-Glauert up to Ma 0.8), so the factor stays
      near 1/0.6 through the transonic range.
    * Transonic drag rise ``+ 0.2 exp(-25 (Ma - 0.95)^2)`` (seed; sign typo fixed),
      switched on over Ma 0.6-0.8.
    * Supersonic: blended over Ma 1.0-1.3 into ``max(Cd(0), 0.82 + 0.18/Ma^2)`` (seed
      enhanced model's wave-drag limit), with a smooth max (width 0.02 in Cd).
    """
    m = jnp.maximum(mach, 0.0)
    if mach_model == "none":
        return cd_scaled * jnp.ones_like(m)
    m_sub = jnp.minimum(m, _MACH_BETA_EVAL_MAX)
    beta = jnp.sqrt(1.0 - m_sub * m_sub)
    beta = blend(blend_weight(m, *_MACH_BETA_CAP_BAND), beta, _BETA_MIN)
    if mach_model == "karman-tsien":
        # The rule is the seed's pressure-coefficient formula applied to Cd: meaningful for
        # Cd of order 1. For viscous-flow Cd ~ 24/Re it would cancel the drag, so the Cd
        # in its correction term saturates smoothly above 1 (C1 at 1, limit 2).
        cd = cd_scaled / jnp.maximum(scale, RE_MIN)
        cd_kt = jnp.where(cd > 1.0, 2.0 - jnp.exp(1.0 - jnp.maximum(cd, 1.0)), cd)
        compressible = cd_scaled / (beta + m_sub * m_sub / (1.0 + beta) * cd_kt / 2.0)
    else:
        compressible = cd_scaled / beta
    subsonic = blend(blend_weight(m, *_MACH_COMPRESSIBLE_BAND), cd_scaled, compressible)
    bump = _TRANSONIC_DCD * jnp.exp(-_TRANSONIC_WIDTH * (m - _TRANSONIC_CENTRE) ** 2)
    transonic = subsonic + blend_weight(m, *_TRANSONIC_WINDOW) * bump * scale
    m_sup = jnp.maximum(m, 1.0)
    wave = (_WAVE_CD[0] + _WAVE_CD[1] / (m_sup * m_sup)) * scale
    diff = cd_scaled - wave
    width = _SMOOTH_MAX_WIDTH * scale
    # sqrt argument > 0 unless Cd(0) = Cd_wave and scale = 0 (Re = 0 never has Cd*Re = 0).
    smooth_max = 0.5 * (cd_scaled + wave + jnp.sqrt(diff * diff + width * width))
    return blend(blend_weight(m, *_SUPERSONIC_BAND), transonic, smooth_max)


def compressible_cd(cd_inc: Array, mach: Array, mach_model: str) -> Array:
    """Cd at Mach ``mach`` from the incompressible ``cd_inc`` (see :func:`_compressible`)."""
    return _compressible(cd_inc, jnp.ones_like(cd_inc), mach, mach_model)


def mach_factor(
    mach: ArrayLike,
    model: str = "prandtl-glauert",
    cd_incompressible: ArrayLike | None = None,
) -> Array:
    """Compressibility factor ``Cd(Ma) / Cd(0)`` [-] (physics note 4).

    ``mach`` [-] (clipped at 0); ``model`` one of :data:`MACH_MODELS`. The factor is
    exactly 1 below Ma 0.3, finite and C1 on any Ma >= 0 (see :func:`_compressible`
    for the regimes). Because the seed's transonic rise (Delta Cd = 0.2) and supersonic
    limit (Cd_wave) are absolute Cd values, and Karman-Tsien depends on Cd itself, the
    factor depends on the incompressible Cd ``cd_incompressible`` (broadcast with
    ``mach``, floored at 1e-6 so the ratio stays finite); when omitted,
    :data:`CD_MACH_REFERENCE` (0.47, a subcritical sphere) is used. :func:`sphere_cd` and
    :func:`balloon_cd` apply the same correction to their own incompressible Cd.
    Karman-Tsien is the seed's pressure-coefficient rule applied to Cd; the Cd in its
    correction term saturates smoothly above 1 (at 2) so that viscous-flow Cd ~ 24/Re
    does not drive the factor to 0.
    """
    check_choice("model", model, MACH_MODELS)
    cd_value = CD_MACH_REFERENCE if cd_incompressible is None else cd_incompressible
    m, cd = as_floats(mach, cd_value)
    cd = jnp.maximum(cd, _CD_FACTOR_MIN)
    return compressible_cd(cd, m, model) / cd


def compressible_cd_re(cd_re_inc: Array, reynolds: Array, mach: Array, mach_model: str) -> Array:
    """Cd*Re at Mach ``mach`` from the incompressible Cd*Re; exact and finite at Re = 0."""
    return _compressible(cd_re_inc, reynolds, mach, mach_model)


def sphere_cd_re(
    reynolds: ArrayLike,
    variant: str = "enhanced",
    *,
    mach: ArrayLike = 0.0,
    roughness: ArrayLike = 0.0,
    mach_model: str = "prandtl-glauert",
) -> Array:
    """Product ``Cd * Re`` [-] of a sphere (physics notes 2, 4, 5); 24 at Re = 0.

    Same curve as :func:`sphere_cd` (see there), times Re, computed so that it is finite
    and smooth down to Re = 0 (Stokes: ``Cd Re -> 24``); use it for the drag force.
    ``reynolds`` [-] (>= 0); ``mach`` [-]; ``roughness`` k/D [-].
    """
    check_choice("variant", variant, SPHERE_VARIANTS)
    check_choice("mach_model", mach_model, MACH_MODELS)
    re, m, k = as_floats(reynolds, mach, roughness)
    cd_re, _ = _cd_incompressible(re, k, variant)
    return compressible_cd_re(cd_re, re, m, mach_model)


def sphere_cd(
    reynolds: ArrayLike,
    mach: ArrayLike = 0.0,
    roughness: ArrayLike = 0.0,
    variant: str = "enhanced",
    mach_model: str = "prandtl-glauert",
) -> Array:
    """Sphere drag coefficient Cd [-] of Re, Ma and roughness (physics notes 2, 4, 5).

    Regimes, joined by smoothstep blends in log10(Re) (C1):

    * Stokes ``24/Re`` (Re < ~0.03), Oseen ``24/Re (1 + 3Re/16)`` (blended over
      Re 0.03-0.3), Schiller-Naumann ``24/Re (1 + 0.15 Re^0.687)`` (over Re 0.3-3);
    * subcritical plateau (blended in over Re 316-3162): 0.47 (``"enhanced"``, seed
      "Enhanced Drag Model") or 0.44 (``"standard"``, seed "Empirical Correlations");
    * drag crisis, smoothstep in log10(Re): enhanced 0.47 -> 0.05 over 2e5-3.5e5, then the
      seed's supercritical ``0.05 + 0.15/(1 + sqrt(Re/1e6))`` blended in over 3.5e5-7e5;
      standard 0.44 -> 0.06 over 2e5-5e5, then 0.06 (the seed's exponential term is
      dropped: it would jump to 0.56 at 5e5; module docstring);
    * roughness ``k/D`` (``roughness``, clipped at 0): every crisis edge times
      ``exp(-5 k/D)``, post-crisis Cd times ``1 + 20 k/D``; k/D = 0 gives the smooth curve
      exactly;
    * Mach factor :func:`mach_factor` (``mach_model``), applied to the rough Cd.

    Cd at Re -> 0 is infinite; here Re is floored at :data:`RE_MIN` (1e-12), so
    ``Cd(0) = 2.4e13``. The drag force uses :func:`sphere_cd_re` instead.
    Raises ``ValueError`` for an unknown ``variant`` or ``mach_model``.
    """
    check_choice("variant", variant, SPHERE_VARIANTS)
    check_choice("mach_model", mach_model, MACH_MODELS)
    re, m, k = as_floats(reynolds, mach, roughness)
    _, cd = _cd_incompressible(re, k, variant)
    return compressible_cd(cd, m, mach_model)
