"""The physics step's cost-driven forms (issue 12): no scalar libm call (``pow``, ``cbrt``)
left in the traced step, each replacement equal to the textbook formula to float
rounding, and the geometric velocity sub-steps."""

from __future__ import annotations

import math

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import PHYS, T0, sim

from habjax import balloon as bmod
from habjax import motion
from habjax.atmosphere import (
    SUTHERLAND_MU0_PA_S,
    SUTHERLAND_S_K,
    SUTHERLAND_T0_K,
    sutherland_viscosity,
)
from habjax.integrate import initial_state, step
from habjax.prediction import Launch, build
from habjax.sphere import _low_re_cd_re, log10_re
from habjax.state import ASCENT, DESCENT, STRATOSPHERE_ALT_M, Config
from habjax.winds.analytic import ConstantWind


def _primitives(jaxpr) -> set[str]:
    names = {eqn.primitive.name for eqn in jaxpr.eqns}
    for sub in jax.extend.core.subjaxprs(jaxpr):
        names |= _primitives(sub)
    return names


def test_physics_step_has_no_scalar_libm_calls():
    """XLA:CPU lowers ``pow`` and ``cbrt`` to one libm call per element (14-22 ns,
    benchmarks/PROFILE.md); the step (its forward-mode pass through the drag law
    included) has neither."""
    wind = ConstantWind(10.0, 0.0)  # its air is US76's (a gridded source's is tabulated)
    b = build(Launch(45.0, 5.0, 0.0, T0), PHYS, wind, dt_s=30.0, turbulence=True)
    state = jax.eval_shape(lambda: initial_state(b.params, b.env, b.cfg))
    jaxpr = jax.make_jaxpr(lambda s: step(s, b.params, b.env, b.cfg))(state)
    prims = _primitives(jaxpr.jaxpr)
    assert "exp" in prims  # the walk sees the step's operations
    assert not prims & {"pow", "cbrt"}, prims & {"pow", "cbrt"}


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_libm_free_forms_match_the_formulas(dtype):
    rtol = 4e-6 if dtype == np.float32 else 1e-13
    v = np.geomspace(1e-3, 2e4, 400).astype(dtype)  # balloon volumes [m^3]
    np.testing.assert_allclose(
        np.asarray(bmod.volume_diameter(jnp.asarray(v))), np.cbrt(6.0 * v / math.pi), rtol=rtol
    )
    t = np.linspace(150.0, 350.0, 401).astype(dtype)  # [K]
    ref = (
        SUTHERLAND_MU0_PA_S
        * (t.astype(np.float64) / SUTHERLAND_T0_K) ** 1.5
        * (SUTHERLAND_T0_K + SUTHERLAND_S_K)
        / (t.astype(np.float64) + SUTHERLAND_S_K)
    )
    np.testing.assert_allclose(np.asarray(sutherland_viscosity(jnp.asarray(t))), ref, rtol=rtol)
    re = np.geomspace(1e-2, 1e4, 300).astype(dtype)
    got = np.asarray(_low_re_cd_re(jnp.asarray(re), log10_re(jnp.asarray(re))))
    # Far above Oseen's band the curve is Schiller-Naumann alone.
    hi = re > 2e3
    sn = 24.0 * (1.0 + 0.15 * re.astype(np.float64) ** 0.687)
    np.testing.assert_allclose(got[hi], sn[hi], rtol=rtol)


@pytest.mark.parametrize("dt", [0.5, 2.5, 5.0, 10.0, 20.0, 30.0, 60.0, 120.0])
def test_substeps_geometric(dt):
    hs = motion.substeps(dt)
    assert sum(hs) == pytest.approx(dt, rel=1e-12)
    assert hs[0] <= motion.SUBSTEP_S * (1 + 1e-9)
    # Fewest such sub-steps: one fewer would need a longer first one.
    n = len(hs)
    if n > 1:
        w = sum(motion.SUBSTEP_GROWTH**i for i in range(n - 1))
        assert dt / w > motion.SUBSTEP_S
    assert all(
        b == pytest.approx(motion.SUBSTEP_GROWTH * a) for a, b in zip(hs[:-1], hs[1:], strict=True)
    )
    assert len(hs) == {0.5: 1, 2.5: 1, 5.0: 2, 10.0: 2, 20.0: 3, 30.0: 3, 60.0: 4, 120.0: 5}[dt]


def test_stratosphere_steps_longer_in_the_climb_only():
    b = build(Launch(45.0, 5.0, 0.0, T0), PHYS, ConstantWind(5.0, 0.0), save_every=1)
    assert b.cfg.dt_s == 30.0 and b.cfg.stratosphere_step_factor == 3.0
    tr = sim(b.params, b.env, b.cfg).trajectory
    t, alt, ph = (np.asarray(tr[k]) for k in ("t_s", "alt_m", "phase"))
    dt = np.diff(t)
    same = ph[:-1] == ph[1:]  # not an event step (burst, landing: cut inside)
    up = same & (ph[:-1] == ASCENT)
    high = up & (alt[:-1] > STRATOSPHERE_ALT_M)
    np.testing.assert_allclose(dt[high], 90.0, rtol=1e-9)
    np.testing.assert_allclose(dt[up & ~high], 30.0, rtol=1e-9)
    np.testing.assert_allclose(dt[same & (ph[:-1] == DESCENT)], 30.0, rtol=1e-9)
    assert high.sum() > 20 and (up & ~high).sum() > 50


def test_stratosphere_step_factor_range():
    with pytest.raises(ValueError, match="stratosphere step factor"):
        Config(dt_s=30.0, stratosphere_step_factor=0.5)
    with pytest.raises(ValueError, match="stratosphere step factor"):
        Config(dt_s=300.0, stratosphere_step_factor=3.0)
