"""Process start-up and exit helpers for the ``habjax`` command (nothing runs on import).

:func:`import_jax` imports ``jax.numpy`` faster. jax 0.10 looks for a ROCm plugin at
import by reading the metadata of *every* installed distribution
(``importlib.metadata.distributions()`` then ``dist.metadata`` for each, in
``jax/_src/numpy/array_constructors.py``): with the ~190 distributions of this
environment that parse costs 0.2-1 s, a fifth of the import. During that one import the
listing is narrowed to distributions whose (directory-derived) name starts with
``jax``, which still includes every ``jax-rocm*-plugin``; the original function is put
back right after, so entry points and metadata work as usual afterwards.

:func:`exit_process` ends the command without the interpreter's teardown: with jax and
XLA loaded, finalisation (a garbage collection over every object, the modules' dicts,
the backend's destructors) costs 0.3-1.5 s on these 2 cores, after the answer is
written.

:func:`pause_gc` and :func:`resume_gc` keep Python's cyclic garbage collector off
while the command starts: importing jax, equinox and habjax allocates ~175,000 objects
that live to the end, and every generation-2 collection during those imports scans all
of them (a full collection after the imports takes 0.16 s of CPU here, and they find
about a thousand unreachable objects). Once the command's modules are imported,
``gc.freeze()`` moves what is alive to the permanent generation, which later
collections skip, and the collector is switched back on: 15 % of a warm ``habjax
predict``'s CPU time (``benchmarks/startup_timeline.py``).

:func:`device_array` and :func:`prng_key` build the engine's small inputs (a launch's
scalars, the key of seed 0) on the host and hand them to the device: ``jnp.asarray(x,
dtype)`` of a Python number and ``jax.random.PRNGKey`` each run a little XLA program
(``convert_element_type``, ``threefry_seed``), and a process's first such program pays
for setting up MLIR and the lowering: 0.1-0.3 s of a warm ``habjax predict`` whose
flight program itself is loaded precompiled (:mod:`habjax.aot`). Same dtypes, same
bits.

:func:`use_cpu_cores` gives jax one CPU device per usable core before its backend
starts: XLA:CPU runs a flight program on one core at a time (a chunk of 10^4 members
keeps one core busy; two programs dispatched to one device run one after the other), so
an ensemble's chunks spread over two CPU devices run on both cores at once
(:mod:`habjax.ensemble`).
"""

from __future__ import annotations

import atexit
import gc
import importlib.metadata as _md
import os
import sys
import threading
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import jax

__all__ = [
    "device_array",
    "exit_process",
    "import_jax",
    "pause_gc",
    "prng_key",
    "resume_gc",
    "use_cpu_cores",
]

#: True while :func:`pause_gc` holds the collector off.
_gc_paused = False

#: Host values that :func:`device_array` converts with NumPy (jax arrays and tracers go
#: to ``jnp.asarray``).
_HOST = (bool, int, float, complex)


def import_jax() -> None:
    """Import ``jax.numpy`` (no-op when jax is already imported)."""
    if "jax" in sys.modules:
        return
    original = _md.distributions

    def jax_distributions(**kw: Any) -> Iterator[Any]:
        for dist in original(**kw):
            name = getattr(dist, "_normalized_name", None)
            if name is None or str(name).startswith("jax"):
                yield dist

    _md.distributions = jax_distributions  # type: ignore[assignment]
    try:
        import jax.numpy  # noqa: F401
    finally:
        _md.distributions = original


def pause_gc() -> None:
    """Switch the cyclic garbage collector off for the start-up (no-op when it is off
    already: whoever switched it off keeps it so)."""
    global _gc_paused
    if gc.isenabled():
        gc.disable()
        _gc_paused = True


def resume_gc() -> None:
    """After :func:`pause_gc`: freeze every object alive now (the imported modules)
    into the permanent generation and switch the collector back on; else a no-op."""
    global _gc_paused
    if _gc_paused:
        _gc_paused = False
        gc.freeze()
        gc.enable()


def exit_process(status: int) -> int:
    """End the process with ``status`` now: flush stdout and stderr, run the ``atexit``
    handlers (temporary directories, logging, jax's own), then ``os._exit``.

    Returns ``status`` instead (the caller then exits normally) while another
    non-daemon thread is alive, whose end the interpreter would wait for, and under a
    profiler or tracer (``python -m cProfile``, a debugger), which write at the end.
    """
    main = threading.main_thread()
    if any(t is not main and not t.daemon and t.is_alive() for t in threading.enumerate()):
        return status
    if sys.getprofile() is not None or sys.gettrace() is not None:
        return status
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more to say
            pass
    os._exit(status)


#: Environment variable: the number of CPU devices :func:`use_cpu_cores` asks for
#: (1: one, as jax's default; unset: one per usable core).
CPU_DEVICES_ENV = "HABJAX_CPU_DEVICES"


def use_cpu_cores(streams: int) -> int:
    """Before jax's backend starts (jax imported, no array made yet): ask for
    ``min(streams, usable cores)`` CPU devices (``$HABJAX_CPU_DEVICES`` instead when
    set; a count the user gave ``XLA_FLAGS`` or ``jax_num_cpu_devices`` is kept).
    Returns the number of CPU devices asked for (0: nothing changed, because the
    backend had started, a count was given, or one device is enough). Only the CPU
    client changes; a GPU stays the default device."""
    import jax

    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return 0
    if int(getattr(jax.config, "jax_num_cpu_devices", -1)) >= 0:
        return 0
    raw = os.environ.get(CPU_DEVICES_ENV, "").strip()
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        cores = os.cpu_count() or 1
    n = min(streams, cores)
    if raw:
        try:
            n = int(raw)
        except ValueError:
            n = 0
        if n < 1:
            from habjax.inputs import InputError

            raise InputError(
                CPU_DEVICES_ENV, raw, "an integer >= 1", f"{CPU_DEVICES_ENV}={raw!r}: must be >= 1"
            )
    if n <= 1:
        return 0
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # the backend has started: its devices stay
        return 0
    return n


def device_array(x: Any, dtype: Any) -> jax.Array:
    """``jnp.asarray(x, dtype)`` without compiling a conversion program: a Python or
    NumPy number or array is converted by NumPy (round to nearest, as XLA does) and put
    on the default device, uncommitted. Anything else (a jax array, a tracer) goes to
    ``jnp.asarray``."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    if isinstance(x, (*_HOST, np.ndarray, np.generic)):
        return jax.device_put(np.asarray(x, jnp.dtype(dtype)))
    return jnp.asarray(x, dtype)


def prng_key(seed: int) -> jax.Array:
    """``jax.random.PRNGKey(seed)`` (a raw ``uint32[2]`` threefry key) built on the host.

    jax's threefry seed is ``[seed >> 32, seed & 0xFFFFFFFF]`` of the seed as the
    default integer (``int32``, or ``int64`` with x64; a shift by the width is 0). Any
    other PRNG implementation, a seed outside that integer's range (jax's own error)
    or a non-integer goes to ``jax.random.PRNGKey``.
    """
    import jax
    import numpy as np

    impl = str(getattr(jax.config, "jax_default_prng_impl", ""))
    custom = bool(getattr(jax.config, "jax_enable_custom_prng", False))
    if impl != "threefry2x32" or custom or isinstance(seed, bool) or not isinstance(seed, int):
        return jax.random.PRNGKey(seed)
    x64 = bool(getattr(jax.config, "jax_enable_x64", False))
    bits = 64 if x64 else 32
    if not -(2 ** (bits - 1)) <= seed < 2 ** (bits - 1):
        return jax.random.PRNGKey(seed)
    unsigned = seed % 2**bits
    hi = (unsigned >> 32) if x64 else 0
    return jax.device_put(np.array([hi, unsigned & 0xFFFFFFFF], np.uint32))
