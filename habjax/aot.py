"""Compiled programs kept between processes, so a warm run neither traces nor lowers.

JAX's persistent compilation cache (:func:`habjax.cache.enable_compilation_cache`)
skips the XLA compile, but every process still traces the flight program and lowers it
to StableHLO to compute that cache's key: about half a second of a warm
``habjax predict``. :func:`aot_jit` wraps a function like ``equinox.filter_jit`` (arrays
are traced, everything else is static) and, when the cache is on, stores the compiled
executable (``jax.experimental.serialize_executable``) under
``<cache>/aot/<key>.bin``. The key is a BLAKE2b digest of

* the function (module and qualified name) and the source of every habjax module
  (:func:`code_digest`), so any change to habjax's code misses;
* the versions of jax, jaxlib, equinox, numpy and habjax, the backend and its device,
  and the jax flags that change a program (x64, the PRNG implementation);
* the static part of the arguments (pickled: ``Config``, the wind field's kind, the
  laws' classes...) and the shape, dtype and weak type of every array argument;
* where the arguments are committed to devices (:func:`_placement`: the ids of their
  devices; none for arrays on the default device, uncommitted), so an ensemble's
  program for its second CPU device (:mod:`habjax.ensemble`) is kept beside the first's.

A later process with the same key loads the executable and calls it: the same binary on
the same inputs, so the same bits (``tests/test_startup.py`` checks a loaded program
against a fresh ``filter_jit`` trace). Static parts that cannot be keyed safely (a
closure, an object of a class from outside habjax, jax, equinox and NumPy, whose code
the key would not cover) are compiled in-process only. Within a process a call costs one
dictionary look-up more than ``filter_jit``. Files are written atomically; the directory
keeps the :data:`MAX_ENTRIES` most recently used.

Loading a kept program (deserialising and linking its machine code: ~0.2 s of CPU for
the ensemble's chunk program) needs its key, and the key needs the flight's arguments,
which the command builds only after importing the engine. :func:`prefetch` starts
that work sooner: the ``habjax`` command names its command line (:func:`hint_tag`: the
arguments without the launch's place and time), and a background thread loads the
programs that the last process with that tag used (``<cache>/aot/hints/<tag>.json``,
written by :func:`save_hint` once the command succeeded) while the main thread imports
the engine and reads the winds; a program is taken from the prefetch only when the
call's own key names it (a stale hint loads files no call asks for: some CPU on
another core, nothing else). XLA releases the GIL while it loads.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import functools
import hashlib
import io
import os
import pickle
import tempfile
import threading
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = [
    "AotFunction",
    "MAX_ENTRIES",
    "aot_jit",
    "code_digest",
    "hint_tag",
    "prefetch",
    "save_hint",
]

#: Entries kept in ``<cache>/aot`` (each 0.1-2 MB); the least recently used go first.
MAX_ENTRIES = 200

#: Modules whose objects may appear in a disk key: their code is covered by the key
#: (habjax's source digest, the library versions) or is the interpreter's.
_KEYABLE = (
    "habjax",
    "jax",
    "jaxlib",
    "equinox",
    "numpy",
    "ml_dtypes",
    "builtins",
    "functools",
    "collections",
    "copyreg",
    "math",
    "operator",
    "enum",
    "_operator",
)


#: jax flags that change a compiled program's numbers.
_FLAGS = ("jax_enable_x64", "jax_default_prng_impl", "jax_threefry_partitionable")


#: Kept programs being loaded ahead (:func:`prefetch`): file name -> its load.
_prefetched: dict[str, concurrent.futures.Future[Any]] = {}
#: The programs this process used (:func:`save_hint`): [file name, inputs, placement].
_used: list[list[Any]] = []
#: The hint's tag and what it held when read (None: no :func:`prefetch` this process).
_hint: tuple[str, list[list[Any]]] | None = None

#: Command-line flags whose values do not change a flight program's shape: dropped from
#: the tag (:func:`hint_tag`), so a new launch time or place finds the same hint.
_UNTAGGED = (
    "--launch-latitude",
    "--launch-longitude",
    "--launch-altitude",
    "--launch-datetime",
    "--seed",
    "--out",
)


class _NotKeyable(Exception):
    pass


class _KeyPickler(pickle.Pickler):
    """Pickles the static part of the arguments for the key, refusing what the key
    would not cover (closures, classes and functions from other modules)."""

    def reducer_override(self, obj: Any) -> Any:
        if isinstance(obj, (type, types.FunctionType, types.BuiltinFunctionType)):
            mod = getattr(obj, "__module__", None) or ""
            if getattr(obj, "__closure__", None) or "<locals>" in obj.__qualname__:
                raise _NotKeyable(obj)
        else:
            mod = type(obj).__module__ or ""
        if mod.split(".")[0] not in _KEYABLE:
            raise _NotKeyable(obj)
        return NotImplemented


@functools.cache
def code_digest(root: str | None = None) -> str:
    """BLAKE2b of every ``*.py`` file of the habjax package (path and bytes), or of the
    package at ``root``: any edit to habjax's code gives a new digest."""
    base = Path(root) if root is not None else Path(__file__).resolve().parent
    h = hashlib.blake2b(digest_size=16)
    for path in sorted(base.rglob("*.py")):
        h.update(str(path.relative_to(base)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _environment() -> tuple[Any, ...]:
    import equinox
    import jax
    import jaxlib
    import numpy as np

    from habjax.cli import _version

    dev = jax.devices()[0]
    return (
        jax.__version__,
        jaxlib.__version__,
        equinox.__version__,
        np.__version__,
        _version(),
        dev.platform,
        getattr(dev, "device_kind", ""),
        dev.client.platform_version,
        *(str(getattr(jax.config, flag)) for flag in _FLAGS),
    )


def _placement(leaves: list[Any]) -> tuple[int, ...] | None:
    """The sorted ids of the devices the committed array ``leaves`` are on (None: none
    committed, the program runs on the default device)."""
    ids = {d.id for x in leaves if getattr(x, "committed", False) for d in x.devices()}
    return tuple(sorted(ids)) if ids else None


def _aval(x: Any) -> tuple[tuple[int, ...], str, bool]:
    return (tuple(x.shape), str(x.dtype), bool(getattr(x, "weak_type", False)))


@dataclasses.dataclass(frozen=True)
class _Aval:
    """An array argument in the key: shape, dtype, weak type (a pytree leaf)."""

    spec: tuple[tuple[int, ...], str, bool]


class AotFunction:
    """``fn`` compiled once per (static arguments, argument shapes) and, when the
    persistent cache is on, stored and loaded across processes (:func:`aot_jit`)."""

    def __init__(self, fn: Callable[..., Any]) -> None:
        import equinox as eqx

        self._fn = fn
        self._name = f"{fn.__module__}.{fn.__qualname__}"
        self._plain = eqx.filter_jit(fn)
        self._memo: dict[Any, Any] = {}
        #: Counters (tests, benchmarks): compiled here, loaded from disk, stored.
        self.stats = {"compiled": 0, "loaded": 0, "stored": 0}
        self._lock = threading.Lock()  # an ensemble's device threads count here too
        functools.update_wrapper(self, fn)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        import equinox as eqx
        import jax

        dyn, static = eqx.partition((args, kwargs), eqx.is_array)
        leaves, dyn_def = jax.tree_util.tree_flatten(dyn)
        if any(isinstance(x, jax.core.Tracer) for x in leaves):  # inside jit/grad/vmap
            return self._plain(*args, **kwargs)
        static_leaves, static_def = jax.tree_util.tree_flatten(static)
        try:
            local = (
                dyn_def,
                static_def,
                tuple((type(s), s) for s in static_leaves),
                tuple(_aval(x) for x in leaves),
                _placement(leaves),
            )
            hash(local)
        except TypeError:  # an unhashable static part: filter_jit says why
            return self._plain(*args, **kwargs)
        entry = self._memo.get(local)
        if entry is None:
            entry, path = self._prepare(leaves, dyn_def, static)
            if path is not None:  # loaded from disk: its first call proves it runs
                try:
                    out = entry[0](*leaves)
                except jax.errors.JaxRuntimeError:  # not runnable here: compile afresh
                    path.unlink(missing_ok=True)
                    entry = self._compile(leaves, dyn_def, static, None)[0]
                    out = entry[0](*leaves)
                self._memo[local] = entry
                return self._unflatten(entry, out)
            self._memo[local] = entry
        return self._unflatten(entry, entry[0](*leaves))

    def _count(self, what: str) -> None:
        with self._lock:
            self.stats[what] = self.stats.get(what, 0) + 1

    @staticmethod
    def _unflatten(entry: tuple[Any, Any, Any], out: Any) -> Any:
        import equinox as eqx
        import jax

        _, out_def, out_static = entry
        return eqx.combine(jax.tree_util.tree_unflatten(out_def, list(out)), out_static)

    def disk_key(self, *args: Any, **kwargs: Any) -> str | None:
        """The disk cache's key of a call with these arguments (None: not keyable)."""
        import equinox as eqx
        import jax

        dyn, static = eqx.partition((args, kwargs), eqx.is_array)
        leaves, dyn_def = jax.tree_util.tree_flatten(dyn)
        return self._disk_key(leaves, dyn_def, static)

    def _prepare(
        self, leaves: list[Any], dyn_def: Any, static: Any
    ) -> tuple[tuple[Any, Any, Any], Path | None]:
        """The compiled program, and its file when it was loaded from the disk cache;
        else compiled (and stored)."""
        from habjax.cache import aot_cache_dir

        directory = aot_cache_dir()
        key = self._disk_key(leaves, dyn_def, static) if directory is not None else None
        path = directory / f"{key}.bin" if directory is not None and key else None
        if path is not None:
            placement = _placement(leaves)
            ahead = _prefetched.pop(path.name, None)
            loaded = ahead.result() if ahead is not None else None
            if loaded is None:
                loaded = _load(path, len(leaves), placement)
            else:
                self._count("prefetched")
            _used.append([path.name, len(leaves), None if placement is None else list(placement)])
            if loaded is not None:
                self._count("loaded")
                return loaded, path
        entry, serialized = self._compile(leaves, dyn_def, static, key)
        if path is not None and serialized is not None:
            _store(path, serialized)
            self._count("stored")
        return entry, None

    def _disk_key(self, leaves: list[Any], dyn_def: Any, static: Any) -> str | None:
        """The key of the disk entry, or None when the static part cannot be keyed."""
        import equinox as eqx
        import jax

        avals = jax.tree_util.tree_unflatten(dyn_def, [_Aval(_aval(x)) for x in leaves])
        head: tuple[Any, ...] = (self._name, code_digest(), _environment())
        placement = _placement(leaves)
        if placement is not None:  # (none: the key of every earlier one-device program)
            head = (*head, placement)
        buf = io.BytesIO()
        try:
            _KeyPickler(buf, protocol=5).dump((head, eqx.combine(avals, static)))
        except (_NotKeyable, pickle.PicklingError, TypeError, AttributeError):
            return None
        return hashlib.blake2b(buf.getvalue(), digest_size=20).hexdigest()

    def _compile(
        self, leaves: list[Any], dyn_def: Any, static: Any, key: str | None
    ) -> tuple[tuple[Any, Any, Any], bytes | None]:
        """Trace, lower and compile ``fn``; with a disk ``key``, also serialise it.

        The program is named after the key (``jit_habjax_aot_<key>``), so JAX's
        persistent cache, whose key covers the module's name, never hands back an
        executable loaded from it: such a one serialises without its code here."""
        import equinox as eqx
        import jax

        box: dict[str, Any] = {}

        def flat(*lv: Any) -> tuple[Any, ...]:
            args, kwargs = eqx.combine(jax.tree_util.tree_unflatten(dyn_def, lv), static)
            out_dyn, out_static = eqx.partition(self._fn(*args, **kwargs), eqx.is_array)
            out_leaves, box["def"] = jax.tree_util.tree_flatten(out_dyn)
            box["static"] = out_static
            return tuple(out_leaves)

        if key is not None:
            flat.__name__ = flat.__qualname__ = f"habjax_aot_{key[:24]}"
        compiled = jax.jit(flat).lower(*leaves).compile()
        self._count("compiled")
        entry = (compiled, box["def"], box["static"])
        if key is None:
            return entry, None
        try:
            from jax.experimental.serialize_executable import serialize

            exe, _, _ = serialize(compiled)
            skeleton = jax.tree_util.tree_unflatten(box["def"], [0] * box["def"].num_leaves)
            blob = pickle.dumps((exe, skeleton, box["static"]), protocol=5)
        except Exception:  # not serialisable here (a backend, a constant): in-process only
            return entry, None
        return entry, blob


def _load(
    path: Path, n_in: int, placement: tuple[int, ...] | None = None
) -> tuple[Any, Any, Any] | None:
    """A stored entry loaded onto the default backend, for the devices of
    ``placement`` (None: the default device), or None (absent, unreadable)."""
    import jax
    from jax.experimental.serialize_executable import deserialize_and_load

    try:
        by_id = {d.id: d for d in jax.devices()}
        devices = [by_id[i] for i in placement] if placement else [jax.devices()[0]]
        exe, skeleton, out_static = pickle.loads(path.read_bytes())
        out_def = jax.tree_util.tree_structure(skeleton)
        in_tree = jax.tree_util.tree_structure((tuple([0] * n_in), {}))
        out_tree = jax.tree_util.tree_structure(
            tuple([0] * len(jax.tree_util.tree_leaves(skeleton)))
        )
        compiled = deserialize_and_load(exe, in_tree, out_tree, execution_devices=devices)
    except Exception:  # absent, truncated, from another build: compile afresh
        return None
    with contextlib.suppress(OSError):
        os.utime(path)  # last use, for the bound on entries
    return compiled, out_def, out_static


def _store(path: Path, blob: bytes) -> None:
    """Write ``blob`` to ``path`` atomically, then keep the newest :data:`MAX_ENTRIES`."""
    _write_pruned(path, lambda f: f.write(blob), "wb")


def _write_pruned(path: Path, write: Callable[[Any], Any], mode: str) -> None:
    """Write ``path`` atomically by ``write(file)`` (opened with ``mode``), then keep the
    newest :data:`MAX_ENTRIES` files of its suffix in its directory; OS errors dropped."""
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
        with os.fdopen(fd, mode) as f:
            write(f)
        os.replace(tmp, path)
        entries = sorted(path.parent.glob(f"*{path.suffix}"), key=lambda p: p.stat().st_mtime)
        for old in entries[:-MAX_ENTRIES]:
            old.unlink(missing_ok=True)
    except OSError:
        with contextlib.suppress(OSError, UnboundLocalError):
            os.unlink(tmp)


def hint_tag(argv: list[str]) -> str:
    """The tag of a command line for :func:`prefetch`: a digest of its arguments with
    the values of :data:`_UNTAGGED` (the launch's place and time, the seed, the output
    file) left out."""
    kept: list[str] = []
    skip = False
    for a in argv:
        if skip:
            skip = False
            continue
        name = a.split("=", 1)[0]
        if name in _UNTAGGED:
            skip = "=" not in a
            kept.append(name)
            continue
        kept.append(a)
    return hashlib.blake2b("\0".join(kept).encode(), digest_size=12).hexdigest()


def _hint_path(tag: str) -> Path | None:
    from habjax.cache import aot_cache_dir

    directory = aot_cache_dir()
    return None if directory is None else directory / "hints" / f"{tag}.json"


def prefetch(tag: str) -> int:
    """Start loading, on a daemon thread, the kept programs the last successful process
    with ``tag`` used (module docstring); returns how many. Call once jax's devices are
    what the command will use (the backend starts here) and the cache is on."""
    global _hint
    import json

    path = _hint_path(tag)
    if path is None:
        return 0
    try:
        entries = json.loads(path.read_text())
        wanted = [(str(n), int(k), None if p is None else tuple(p)) for n, k, p in entries]
    except (OSError, ValueError, TypeError):
        wanted, entries = [], []
    _hint = (tag, entries)
    if not wanted:
        return 0
    jobs: list[tuple[concurrent.futures.Future[Any], str, int, tuple[int, ...] | None]]
    jobs = [(concurrent.futures.Future(), *w) for w in wanted]
    for fut, name, _, _ in jobs:
        _prefetched[name] = fut

    def load_all() -> None:
        for fut, name, n_in, placement in jobs:  # every future gets a result
            try:
                fut.set_result(_load(path.parent.parent / name, n_in, placement))
            except BaseException:  # None: the caller loads it itself
                fut.set_result(None)

    threading.Thread(target=load_all, name="habjax-aot-prefetch", daemon=True).start()
    return len(wanted)


def save_hint() -> None:
    """After a successful command that called :func:`prefetch`: remember the programs
    it used under its tag (atomically; only when they changed)."""
    import json

    if _hint is None or not _used or _used == _hint[1]:
        return
    path = _hint_path(_hint[0])
    if path is None:
        return
    try:
        path.parent.mkdir(mode=0o700, exist_ok=True)
    except OSError:
        return
    _write_pruned(path, lambda f: json.dump(_used, f), "w")


def aot_jit(fn: Callable[..., Any]) -> AotFunction:
    """``equinox.filter_jit(fn)`` whose compiled programs are also kept on disk in the
    user cache when the persistent cache is on (module docstring)."""
    return AotFunction(fn)
