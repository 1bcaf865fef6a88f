"""habjax's user cache directory and JAX's persistent compilation cache.

One directory holds everything habjax keeps between runs (downloaded forecasts, the
resampled wind grids, compiled XLA executables, cfgrib indexes):

* ``$HABJAX_CACHE_DIR`` when set (tests and CI point it at a temporary directory);
* else ``$XDG_CACHE_HOME/habjax`` (XDG Base Directory specification);
* else ``~/.cache/habjax``.

Directories are created private to the user (mode 0700), because cached files are
read back and trusted (an index written by another user must not be able to steer a
load). Nothing here imports jax until :func:`enable_compilation_cache` is called.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = [
    "CACHE_ENV",
    "aot_cache_dir",
    "NO_COMPILE_CACHE_ENV",
    "compilation_cache_enabled",
    "enable_compilation_cache",
    "user_cache_dir",
]

CACHE_ENV = "HABJAX_CACHE_DIR"
NO_COMPILE_CACHE_ENV = "HABJAX_NO_COMPILE_CACHE"

#: ``<cache>/aot`` once :func:`enable_compilation_cache` has run (:mod:`habjax.aot`).
_aot_dir: Path | None = None


def user_cache_dir(*parts: str, create: bool = True) -> Path:
    """habjax's cache directory (or ``parts`` below it), created 0700 when ``create``."""
    root = os.environ.get(CACHE_ENV)
    if root:
        base = Path(root).expanduser()
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        base = (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "habjax"
    path = base.joinpath(*parts)
    if create:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
    return path


def _truthy(value: str | None) -> bool:
    return (value or "").strip().lower() in ("1", "true", "yes", "on")


def compilation_cache_enabled() -> bool:
    """False when ``$HABJAX_NO_COMPILE_CACHE`` is set to 1/true/yes/on."""
    return not _truthy(os.environ.get(NO_COMPILE_CACHE_ENV))


def enable_compilation_cache(directory: str | os.PathLike[str] | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache in ``<cache>/jax`` (or ``directory``).

    Every compiled executable is stored (no minimum compile time or size), keyed by JAX
    on the program, the jax/jaxlib versions, the backend and the compile options, so a
    second process running the same prediction loads the executable instead of
    compiling it. The flight programs of :mod:`habjax.aot` are also kept, beside it in
    ``<cache>/aot`` (or ``directory/../aot``), so that process does not even trace them.
    Returns the directory, or None when the cache is switched off by
    ``$HABJAX_NO_COMPILE_CACHE`` or cannot be created.
    """
    global _aot_dir
    if not compilation_cache_enabled():
        return None
    if directory is None:
        from habjax.io.files import private_cache_dir

        path = private_cache_dir("jax")  # executables are trusted when loaded
        if path is None:
            return None
    else:
        try:
            path = Path(directory)
            path.mkdir(mode=0o700, parents=True, exist_ok=True)
        except OSError:
            return None
    if directory is None:
        from habjax.io.files import private_cache_dir

        _aot_dir = private_cache_dir("aot")
    else:
        _aot_dir = path.parent / "aot"
        try:
            _aot_dir.mkdir(mode=0o700, exist_ok=True)
        except OSError:
            _aot_dir = None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def aot_cache_dir() -> Path | None:
    """Where :mod:`habjax.aot` keeps compiled flight programs: ``<cache>/aot`` once
    :func:`enable_compilation_cache` has turned the persistent cache on, else None."""
    return _aot_dir if compilation_cache_enabled() else None
