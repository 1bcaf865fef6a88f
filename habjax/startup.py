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
"""

from __future__ import annotations

import atexit
import importlib.metadata as _md
import os
import sys
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ["exit_process", "import_jax"]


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
