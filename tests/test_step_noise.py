"""The step noise (habjax.step_noise): jax's Threefry hash, standard-normal draws."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.random import threefry2x32_p
from scipy import stats

from habjax.step_noise import step_normals, threefry2x32


def test_threefry_is_jax_random_hash_bit_for_bit():
    rng = np.random.default_rng(7)
    for _ in range(3):
        k = rng.integers(0, 2**32, 2, dtype=np.uint64).astype(np.uint32)
        x = rng.integers(0, 2**32, (2, 4096), dtype=np.uint64).astype(np.uint32)
        args = (jnp.uint32(k[0]), jnp.uint32(k[1]), jnp.asarray(x[0]), jnp.asarray(x[1]))
        ref = threefry2x32_p.bind(*args)
        mine = threefry2x32(*args)
        for a, b in zip(ref, mine, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _draws(key: jax.Array, steps: int, dtype=jnp.float64) -> np.ndarray:
    f = jax.vmap(lambda s: step_normals(key, s, 5, dtype))
    return np.asarray(f(jnp.arange(steps, dtype=jnp.int32)))


def test_normal_moments_independence_and_distribution():
    z = _draws(jax.random.PRNGKey(3), 40_000)  # (steps, 5)
    n = z.shape[0]
    assert np.all(np.isfinite(z))
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=4.5 / np.sqrt(n))
    np.testing.assert_allclose(z.std(axis=0), 1.0, atol=4.5 / np.sqrt(2 * n))
    # components of one step and consecutive steps are uncorrelated
    c = np.corrcoef(z.T)
    assert np.max(np.abs(c - np.eye(5))) < 4.5 / np.sqrt(n)
    lag = [np.corrcoef(z[:-1, j], z[1:, j])[0, 1] for j in range(5)]
    assert np.max(np.abs(lag)) < 4.5 / np.sqrt(n)
    for j in range(5):
        assert stats.kstest(z[:, j], "norm").pvalue > 1e-3


def test_deterministic_per_key_and_step_and_key_dependent():
    k1, k2 = jax.random.PRNGKey(1), jax.random.PRNGKey(2)
    a = np.asarray(step_normals(k1, jnp.int32(17), 5, jnp.float32))
    b = np.asarray(step_normals(k1, jnp.int32(17), 5, jnp.float32))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, np.asarray(step_normals(k2, jnp.int32(17), 5, jnp.float32)))
    assert not np.allclose(a, np.asarray(step_normals(k1, jnp.int32(18), 5, jnp.float32)))
    # members of different keys are uncorrelated
    keys = jax.random.split(jax.random.PRNGKey(0), 20_000)
    z = np.asarray(jax.vmap(lambda k: step_normals(k, jnp.int32(5), 5, jnp.float32))(keys))
    assert abs(np.corrcoef(z[:-1, 0], z[1:, 0])[0, 1]) < 4.5 / np.sqrt(len(z))


def test_one_draw_of_five_is_the_wind_error_and_gust_streams():
    # integrate.step draws a step's five normals in one call when both processes run:
    # the same numbers as the wind error's stream 0 (two) and the gusts' streams 1-2.
    key = jax.random.PRNGKey(3)
    for s in (0, 1, 17, 2**20):
        z = np.asarray(step_normals(key, jnp.int32(s), 5, jnp.float64))
        werr = np.asarray(step_normals(key, jnp.int32(s), 2, jnp.float64, stream=0))
        gust = np.asarray(step_normals(key, jnp.int32(s), 3, jnp.float64, stream=1))
        np.testing.assert_array_equal(z[:2], werr)
        np.testing.assert_array_equal(z[2:], gust)
