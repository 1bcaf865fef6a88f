"""``habjax serve``'s XLA:CPU thread pool (:mod:`habjax.server_xla`): one thread per
kernel in the server process, every thread still free to run on every core, and no
effect once the backend exists (so tests and ensembles in other processes keep
jax's default)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from conftest import REPO_ROOT

PROBE = """
import os
from habjax.server_xla import limit_xla_threads, xla_pool_threads
cores = len(os.sched_getaffinity(0))
assert limit_xla_threads(1) is True
import jax.numpy as jnp
assert float(jnp.arange(10000.0).sum()) == 49995000.0  # runs on the pool
tids = os.listdir("/proc/self/task")
print(xla_pool_threads(), cores, min(len(os.sched_getaffinity(int(t))) for t in tids))
assert limit_xla_threads(1) is False  # the backend exists now: left as it is
"""


@pytest.mark.skipif(
    not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="needs Linux CPU affinity and at least 2 cores",
)
def test_one_pool_thread_and_full_affinity_back():
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT), JAX_PLATFORMS="cpu")
    p = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 0, p.stderr
    pool, cores, least = (int(x) for x in p.stdout.split())
    assert pool == 1  # jax's default is one per core
    assert least == cores  # every thread (the pool's too) may run on every core again


def test_default_pool_is_one_per_core_and_zero_keeps_it():
    from habjax.server_xla import limit_xla_threads, xla_pool_threads

    assert limit_xla_threads(0) is False and limit_xla_threads(None) is False
    import jax.numpy as jnp

    jnp.ones(3).block_until_ready()
    assert limit_xla_threads(1) is False  # this process's backend exists already
    n = xla_pool_threads()
    assert n is None or n == len(os.sched_getaffinity(0))
