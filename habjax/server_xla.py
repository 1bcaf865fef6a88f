"""The XLA:CPU thread pool of ``habjax serve``: one thread per kernel by default.

XLA:CPU splits each kernel of a compiled program over its intra-op thread pool, one
thread per schedulable core. The server's batches are small (about 10 rows at 20
concurrent requests), so each of the ~40 kernels of a step is a fork/join over both
cores that costs more than the kernel: with one pool thread the engine's CPU time per
request fell from about 200 to 125 us and the server's total from about 790 to 630 us
(``benchmarks/HISTORY.md``, 2026-12-16 22:40 UTC, load 4.3-4.8). Ensembles are not
affected: only the ``habjax serve`` process calls :func:`limit_xla_threads`.

jaxlib has no option for the pool's size; it sizes the pool from the process's CPU
affinity when the CPU backend is created. So :func:`limit_xla_threads` narrows the
affinity to ``n`` cores, creates the backend, then gives every thread of the process
(the pool's included) its full affinity back: the pool keeps ``n`` threads, free to run
on any core.
"""

from __future__ import annotations

import logging
import os

__all__ = ["limit_xla_threads", "xla_pool_threads"]

log = logging.getLogger("habjax.server")

_POOL_THREAD_NAME = "tf_XLAEigen"


def _task_ids() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # not Linux: only this thread is known
        return [0]


def xla_pool_threads() -> int | None:
    """The number of XLA:CPU intra-op pool threads of this process (from
    ``/proc/self/task``), or None where that cannot be read."""
    n = 0
    for tid in _task_ids():
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                n += f.read().strip() == _POOL_THREAD_NAME
        except OSError:
            return None
    return n


def limit_xla_threads(n: int | None) -> bool:
    """Create jax's CPU backend with an intra-op pool of ``n`` threads (None or 0: jax's
    default, one per core). Must run before anything in the process creates a jax array
    or compiles; returns True when it set the pool, False when it could not (the backend
    already exists: logged; no affinity control on this platform; ``n`` not below the
    cores this process may use). ``n``: threads, 1 to the number of cores."""
    if not n:
        return False
    if not hasattr(os, "sched_getaffinity"):
        return False
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        log.warning("habjax: XLA's CPU backend already exists; its thread pool stays as it is")
        return False
    full = os.sched_getaffinity(0)
    if n >= len(full):
        return False
    os.sched_setaffinity(0, set(sorted(full)[:n]))
    try:
        import jax

        jax.devices()  # creates the backend (and its pool) under the narrow affinity
    finally:
        for tid in _task_ids():  # every thread, the pool's too, may use every core again
            try:
                os.sched_setaffinity(tid, full)
            except OSError:  # a thread that has ended since
                pass
    return True
