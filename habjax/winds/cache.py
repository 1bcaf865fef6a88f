"""On-disk cache of resampled wind grids: a second run loads them by memory-mapping.

Reading a forecast and resampling it onto the regular altitude grid
(:func:`habjax.winds.grid.grid_from_pressure_levels`) costs seconds (1.6 s for the
9-file GFS ``.dat`` of ``../shared/data``); the result is a plain array plus a few
numbers, so it is written once into ``<cache>/grids/<key>/`` as ``data.npy`` (the
``(member, time, altitude, lat, lon, 4)`` array, loaded with ``mmap_mode="r"``) and
``meta.json`` (axis origins and spacings, epoch, flags, source name).

The key is a SHA-256 of: the content of every file of the source (BLAKE2b digests,
remembered per (path, size, mtime, inode) in ``<cache>/grids/digests.json`` so that a
large file is hashed once), the reader options (box, ``dz_m``, dtype, engine), and the
source code of the readers and the resampler (a changed algorithm never meets an old
grid). A changed file therefore gets a new key and is read afresh; the old entry stays
until removed. The whole source is cached (all its times) and returned whole: a
requested time window is only checked (:func:`select_times`), so launches at different
times share one entry and one compiled program.

Entries are written to a temporary directory and renamed into place, so a killed run
leaves either a complete entry or none. The cache is bounded (:mod:`habjax.winds.evict`:
``$HABJAX_CACHE_MAX_GB``, oldest-used first, never an entry a process has mapped).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["GRID_CACHE_ENV", "cached_grid", "grid_cache_dir", "select_times", "source_files"]

GRID_CACHE_ENV = "HABJAX_NO_WIND_CACHE"
_SCALARS = ("t0_s", "dt_s", "z0_m", "dz_m", "lat0_deg", "dlat_deg", "lon0_deg", "dlon_deg")
_CODE = ("grid.py", "load.py", "cusf_dat.py", "gridded.py", "cache.py")
_FORMAT = 1


def grid_cache_dir() -> Path | None:
    """``<user cache>/grids``, or None when it cannot be made private to the user
    (:func:`habjax.io.files.private_cache_dir`: cached grids are trusted when read)."""
    from habjax.io.files import private_cache_dir

    return private_cache_dir("grids")


def source_files(path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> list[Path]:
    """The files a wind source is read from: every regular file of a directory (a CUSF
    cache), the file itself, or each file of a list; resolved, sorted for directories."""
    if not isinstance(path, (str, os.PathLike)):
        return [Path(p).resolve() for p in path]
    p = Path(path).resolve()
    if p.is_dir():
        return sorted(f for f in p.iterdir() if f.is_file())
    return [p]


def _atomic_json(path: Path, obj: Any) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(obj, fh, indent=1, sort_keys=True)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _digests(files: list[Path], root: Path) -> list[str]:
    """BLAKE2b content digest of each file, remembered per (path, size, mtime, inode)."""
    memo_path = root / "digests.json"
    try:
        memo: dict[str, str] = json.loads(memo_path.read_text())
    except (OSError, ValueError):
        memo = {}
    out, changed = [], False
    for f in files:
        st = f.stat()
        stamp = f"{f}|{st.st_size}|{st.st_mtime_ns}|{st.st_ino}"
        digest = memo.get(stamp)
        if digest is None:
            h = hashlib.blake2b(digest_size=20)
            with open(f, "rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 22), b""):
                    h.update(chunk)
            digest = memo[stamp] = h.hexdigest()
            changed = True
        out.append(digest)
    if changed:
        live = {k: v for k, v in memo.items() if Path(k.split("|", 1)[0]).exists()}
        try:
            _atomic_json(memo_path, live)
        except OSError:
            pass  # a read-only cache still works, it just hashes again next time
    return out


def _code_digest() -> str:
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in _CODE:
        h.update((here / name).read_bytes())
    return h.hexdigest()[:16]


def grid_key(files: list[Path], options: dict[str, Any], root: Path) -> str:
    """Cache key of a source: file contents, reader options, reader code."""
    spec = {
        "format": _FORMAT,
        "code": _code_digest(),
        "files": [[str(f), d] for f, d in zip(files, _digests(files, root), strict=True)],
        "options": {k: repr(v) for k, v in sorted(options.items())},
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:32]


def _store(grid: Any, entry: Path) -> None:
    meta: dict[str, Any] = {name: float(np.asarray(getattr(grid, name))) for name in _SCALARS}
    meta.update(
        format=_FORMAT,
        dtype=str(np.asarray(grid.data).dtype),
        shape=list(grid.data.shape),
        epoch=float(np.asarray(grid.epoch)),
        time_range=[float(x) for x in np.asarray(grid.time_range, np.float64)],
        global_lon=bool(grid.global_lon),
        source=grid.source,
        atmosphere_from_source=bool(grid.atmosphere_from_source),
    )
    tmp = Path(tempfile.mkdtemp(dir=entry.parent, prefix=f".{entry.name}."))
    try:
        np.save(tmp / "data.npy", np.asarray(grid.data), allow_pickle=False)
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1, sort_keys=True))
        try:
            os.rename(tmp, entry)
        except OSError:
            if not (entry / "meta.json").exists():
                raise
            shutil.rmtree(tmp, ignore_errors=True)  # another process stored it first
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _load(entry: Path) -> Any:
    from habjax.startup import device_array
    from habjax.winds.grid import GridWind

    meta = json.loads((entry / "meta.json").read_text())
    if meta.get("format") != _FORMAT:
        raise ValueError("old cache format")
    data = np.load(entry / "data.npy", mmap_mode="r", allow_pickle=False)
    if list(data.shape) != meta["shape"] or str(data.dtype) != meta["dtype"]:
        raise ValueError("cache entry does not match its meta")
    from habjax.winds.evict import hold, touch

    hold(entry / "data.npy", data)  # in use while the mapping lives: never pruned
    touch(entry / "meta.json")  # last use, for the cache bound
    dtype = data.dtype
    return GridWind(
        data=data,  # type: ignore[arg-type]  # made a device array by select_times
        **{name: device_array(meta[name], dtype) for name in _SCALARS},  # no program
        epoch=np.asarray(meta["epoch"], np.float64),
        time_range=np.asarray(meta["time_range"], np.float64),
        global_lon=meta["global_lon"],
        source=meta["source"],
        atmosphere_from_source=meta["atmosphere_from_source"],
    )


def select_times(grid: Any, time_range_posix_s: tuple[float, float] | None) -> Any:
    """``grid`` with its data as a device array, after checking that its times bracket
    ``(start, end)`` [POSIX s] (raises ValueError, as the readers do, when they do not).

    All of the source's times are kept: on the CPU a memory-mapped, 64-byte aligned
    ``.npy`` becomes a jax array without a copy (``jax.device_put`` aliases the
    mapping), so a warm load costs milliseconds whatever the file size and only the
    pages a flight touches are read; and one grid shape per source means one compiled
    program for every launch time.
    """
    import dataclasses

    import jax

    from habjax.winds.select import select_time_indices

    nt = grid.data.shape[1]
    if time_range_posix_s is not None and nt > 1:
        epoch = float(np.asarray(grid.epoch))
        times = epoch + float(np.asarray(grid.dt_s)) * np.arange(nt)
        times[-1] = float(np.asarray(grid.time_range)[1])
        select_time_indices(times, time_range_posix_s)  # validates the window
    return dataclasses.replace(grid, data=jax.device_put(grid.data))


def cached_grid(
    path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    read: Callable[[], Any],
    options: dict[str, Any],
    root: Path | None = None,
) -> Any:
    """The whole-source grid of ``path`` from the cache, or ``read()`` stored there.

    ``read`` returns a :class:`~habjax.winds.grid.GridWind` of all the source's times
    (other wind fields are returned as they are, uncached). A broken or unreadable
    entry is read afresh and replaced; a cache that cannot be written is skipped.
    """
    default_root = root is None
    root = grid_cache_dir() if root is None else root
    if root is None:
        return read()
    key = grid_key(source_files(path), options, root)
    entry = root / key
    if (entry / "meta.json").exists():
        try:
            return _load(entry)
        except (OSError, ValueError, KeyError):
            shutil.rmtree(entry, ignore_errors=True)
    grid = read()
    from habjax.winds.grid import GridWind

    if isinstance(grid, GridWind):
        try:
            _store(grid, entry)
        except OSError:
            pass
        else:
            if default_root:  # the user cache: keep it within its bound
                from habjax.winds.evict import auto_prune

                auto_prune(keep=[entry])
    return grid
