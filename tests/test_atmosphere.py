"""US Standard Atmosphere 1976 (habjax.atmosphere) against the ICAO/US76 reference table,
plus continuity, behaviour outside 0-86 km, gradients and float32 (physics note 8).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from habjax import atmosphere
from habjax.atmosphere import (
    G0_M_S2,
    MAX_ALTITUDE_M,
    MIN_ALTITUDE_M,
    R_AIR_J_KG_K,
    geopotential_height,
)

# Run under jax.jit: one XLA compile per input shape instead of one per primitive (eager),
# which keeps the file fast. The eager path is the same code (checked once below).
standard_atmosphere = jax.jit(atmosphere.standard_atmosphere)

FIELDS = ("temperature", "pressure", "density", "speed_of_sound", "viscosity")
# Column of the reference table for each Atmosphere field.
TABLE_COLUMN = {
    "temperature": "temperature",
    "pressure": "pressure",
    "density": "density",
    "speed_of_sound": "speed_of_sound",
    "viscosity": "dynamic_viscosity",
}

# Coldest US76 temperature between -5 and 120 km (86 km and above, molecular-scale) [K].
T_MIN_K = 186.8
# Largest |lapse rate| of US76 [K/m'] (troposphere), and dH/dz <= 1 above sea level.
MAX_LAPSE_K_M = 0.0065


@pytest.fixture(scope="module")
def table(shared_data):
    path = shared_data / "reference" / "ussa1976_icao_table.csv"
    return np.genfromtxt(path, delimiter=",", names=True)


def test_table_relative_error_below_1e_3(table):
    """Every row of the table (-5 to 81 km): T, p, rho, a, mu within 1e-3 relative."""
    alt = table["h_geometric_m"]
    assert alt.min() <= -5000.0 and alt.max() >= 81000.0
    atm = standard_atmosphere(alt)
    for field in FIELDS:
        ref = table[TABLE_COLUMN[field]]
        rel = np.abs(np.asarray(getattr(atm, field)) / ref - 1.0)
        worst = int(np.argmax(rel))
        print(f"{field}: max rel error {rel[worst]:.2e} at {alt[worst]:.0f} m")
        assert rel.max() < 1e-3, (field, alt[worst], rel[worst])


def test_kinematic_viscosity_matches_table_eager(table):
    atm = atmosphere.standard_atmosphere(table["h_geometric_m"])
    rel = np.abs(np.asarray(atm.kinematic_viscosity) / table["kinematic_viscosity"] - 1.0)
    assert rel.max() < 1e-3


def _fields(alt):
    atm = standard_atmosphere(alt)
    return {f: np.asarray(getattr(atm, f)) for f in FIELDS}


def test_below_sea_level_first_layer_continued_then_clamped():
    # Continuation of the first layer: T = 288.15 - 0.0065 H (H geopotential, US76).
    z = np.array([-4000.0, -1000.0, -1.0])
    h = np.asarray(geopotential_height(z))
    np.testing.assert_allclose(_fields(z)["temperature"], 288.15 - 0.0065 * h, rtol=1e-12)
    # Clamped at -5 km: anything lower equals -5 km exactly.
    low = _fields(np.array([-5000.0, -6000.0, -1e6]))
    for f in FIELDS:
        assert np.all(np.isfinite(low[f]))
        np.testing.assert_array_equal(low[f][1:], low[f][0])
    assert MIN_ALTITUDE_M == -5000.0


def test_above_86_km_isothermal_hydrostatic_then_clamped():
    z = np.array([86000.0, 90000.0, 100000.0, 110000.0, 120000.0])
    f = _fields(z)
    np.testing.assert_allclose(f["temperature"], f["temperature"][0], rtol=1e-12)
    # Isothermal hydrostatic: p(H) = p(H0) exp(-g0 (H - H0) / (R T)).
    h = np.asarray(geopotential_height(z))
    expected = f["pressure"][0] * np.exp(
        -G0_M_S2 * (h - h[0]) / (R_AIR_J_KG_K * f["temperature"][0])
    )
    np.testing.assert_allclose(f["pressure"], expected, rtol=1e-10)
    np.testing.assert_allclose(
        f["density"], f["pressure"] / (R_AIR_J_KG_K * f["temperature"]), rtol=1e-12
    )
    high = _fields(np.array([120000.0, 150000.0, 1e7]))
    for name in FIELDS:
        assert np.all(np.isfinite(high[name])) and np.all(high[name] > 0)
        np.testing.assert_array_equal(high[name][1:], high[name][0])
    assert MAX_ALTITUDE_M == 120000.0
    # Still representable in float32 at the clamp.
    f32 = standard_atmosphere(jnp.asarray([120000.0, 2e5], jnp.float32))
    assert f32.density.dtype == jnp.float32
    assert bool(jnp.all(f32.density > 0)) and bool(jnp.all(jnp.isfinite(f32.pressure)))


def _max_log_slopes_per_m():
    """Stated maximum |d ln X / dz| [1/m] of each field (US76 physics, not the code).

    T: |lapse| / T_min. p: hydrostatic g0 / (R T_min) (dH/dz <= 1). rho = p / (R T):
    sum of both. a ~ sqrt(T): half of T's. Sutherland mu: d ln mu / d ln T <= 1.5.
    """
    s_t = MAX_LAPSE_K_M / T_MIN_K
    s_p = G0_M_S2 / (R_AIR_J_KG_K * T_MIN_K)
    return {
        "temperature": s_t,
        "pressure": s_p,
        "density": s_p + s_t,
        "speed_of_sound": 0.5 * s_t,
        "viscosity": 1.5 * s_t,
    }


@pytest.mark.parametrize(
    "lo_m, hi_m",
    [(0.0, 86000.0), (MIN_ALTITUDE_M - 1000.0, 1000.0), (85000.0, MAX_ALTITUDE_M + 1000.0)],
)
def test_continuity_on_dense_grid(lo_m, hi_m):
    """1e5 points: no neighbour pair differs by more than (max slope) x (spacing)."""
    z = np.linspace(lo_m, hi_m, 100_000)
    dz = z[1] - z[0]
    slopes = _max_log_slopes_per_m()
    f = _fields(z)
    for name in FIELDS:
        jumps = np.abs(np.diff(np.log(f[name])))
        bound = slopes[name] * dz * 1.001 + 1e-13
        assert jumps.max() <= bound, (name, jumps.max(), bound, z[np.argmax(jumps)])


def test_gradient_finite_on_grid():
    z = jnp.linspace(-6000.0, 121000.0, 100_000)
    for name in FIELDS:
        fn = lambda a, n=name: getattr(atmosphere.standard_atmosphere(a), n)
        g = jax.jit(jax.vmap(jax.grad(fn)))(z)
        assert bool(jnp.all(jnp.isfinite(g))), name


# Points inside layers (away from the layer bases, where the lapse rate changes).
INTERIOR_M = [-3000.0, 500.0, 5000.0, 15000.0, 25000.0, 40000.0, 49000.0, 60000.0, 80000.0]
INTERIOR_M += [84000.0, 95000.0]


def test_gradient_matches_central_difference():
    def fields(a):
        atm = atmosphere.standard_atmosphere(a)
        return jnp.stack([getattr(atm, n) for n in FIELDS])

    z = np.asarray(INTERIOR_M)
    grad = np.asarray(jax.jit(jax.vmap(jax.jacfwd(fields)))(jnp.asarray(z))).T  # (field, pt)
    jac_rev = np.asarray(jax.jit(jax.vmap(jax.jacrev(fields)))(jnp.asarray(z))).T
    fields = jax.jit(fields)
    np.testing.assert_allclose(jac_rev, grad, rtol=1e-12, atol=0)
    h = 0.5  # [m]
    fd = (np.asarray(fields(z + h)) - np.asarray(fields(z - h))) / (2 * h)
    # Relative 1e-6, or 1e-9 of the value per km where the slope is ~0 (isothermal layers).
    tol = 1e-6 * np.abs(fd) + 1e-9 * np.abs(np.asarray(fields(z))) / 1000.0
    err = np.abs(grad - fd)
    assert np.all(err <= tol), np.argwhere(err > tol)


def test_float32_matches_float64():
    z64 = np.linspace(-5000.0, 120000.0, 2001)
    a64 = standard_atmosphere(jnp.asarray(z64, jnp.float64))
    a32 = standard_atmosphere(jnp.asarray(z64, jnp.float32))
    for name in FIELDS:
        v32 = getattr(a32, name)
        assert v32.dtype == jnp.float32, name
        rel = np.abs(np.asarray(v32, np.float64) / np.asarray(getattr(a64, name)) - 1.0)
        assert rel.max() < 1e-4, (name, rel.max())


def test_vmap_equals_loop_and_no_retrace():
    rng = np.random.default_rng(0)
    z = rng.uniform(-5000.0, 120000.0, 1000)
    traces = []

    @jax.jit
    def density(a):
        traces.append(1)
        return standard_atmosphere(a).density

    looped = np.array([float(density(jnp.asarray(v))) for v in z])
    assert len(traces) == 1  # traced once for the scalar shape, never again for new values
    batched = np.asarray(jax.vmap(standard_atmosphere)(jnp.asarray(z)).density)
    np.testing.assert_allclose(batched, looped, rtol=1e-13)


@pytest.mark.parametrize("model", ["us76", "tawhiri"])
def test_tabulated_descent_factor_matches_the_atmosphere(model):
    """The constant-rate descent's 50 m table against the atmosphere it tabulates:
    within 3e-6 below 84 km (US76 layer edges are nodes of its geopotential table);
    NASA Glenn's fit is discontinuous at 11 and 25 km, blended over the 50 m above."""
    from habjax.motion import descent_factor, descent_rate

    z = np.linspace(-4900.0, 84000.0, 200_001)
    if model == "tawhiri":
        z = z[~(((z > 11000.0) & (z < 11050.0)) | ((z > 25000.0) & (z < 25050.0)))]
    exact = np.asarray(descent_factor(jnp.asarray(z), model))
    tab = np.asarray(jax.jit(lambda a: descent_rate(1.0, a, model))(jnp.asarray(z)))
    assert np.max(np.abs(tab / exact - 1.0)) < 3e-6
    # The exact factor itself is the published law: sqrt(1.225 / rho) of US76.
    if model == "us76":
        rho = np.asarray(standard_atmosphere(jnp.asarray(z)).density)
        np.testing.assert_allclose(exact, np.sqrt(1.225 / rho), rtol=1e-14)
