"""Safe files: atomic writes, checked inputs, output locks, a private cache, short messages.

Every file habjax writes (prediction outputs, batch CSVs and journals, fit results) goes
through :func:`atomic_write`; every file it reads from a user's path is checked first
with :func:`check_input_path` (``stat`` before ``open``, so a FIFO or a device never
blocks a reader). The rules:

* **Atomic, and no surprises.** A regular file (or a new one) is written through a
  temporary file in the same directory, flushed, fsynced, then ``os.replace``: a reader
  or a crash never sees half a file. The existing file's permission bits (and, as root,
  its owner) are kept; a new file gets ``0o666 & ~umask`` like any ``open``.
  A symlink is followed: its target is replaced, the link stays a link. A character
  device (``/dev/null``, a terminal) or a FIFO with a reader is written in place,
  never replaced; a FIFO without a reader, a directory, a block device or a socket is
  refused with :class:`FileError`.
* **Inputs are regular files** (or directories where a reader wants one): anything
  else, a missing file, a symlink loop or an unreadable file is refused by name before
  any ``open``.
* **One writer per output.** :func:`output_lock` holds an ``fcntl`` lock on
  ``OUT.lock`` beside the output; a second writer is refused at once.
* **A private cache.** :func:`private_cache_dir` is under habjax's user cache
  (:mod:`habjax.cache`), created ``0700``; one owned by someone else, writable by group
  or others, or a symlink is not used (the cfgrib index cache unpickles what it finds).
* **Short messages.** :func:`excerpt` quotes at most a few dozen characters of input,
  control characters escaped; :func:`safe_message` bounds a whole error message.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import stat
import tempfile
import unicodedata
from collections.abc import Callable, Iterator
from pathlib import Path

from habjax.inputs import InputError

__all__ = [
    "FileError",
    "EXCERPT_CHARS",
    "MESSAGE_CHARS",
    "excerpt",
    "safe_message",
    "check_input_path",
    "check_output_path",
    "atomic_write",
    "output_lock",
    "lock_path",
    "private_cache_dir",
]

EXCERPT_CHARS = 40  # characters of input quoted in a message
MESSAGE_CHARS = 600  # longest error message printed or returned


class FileError(InputError):
    """A path that cannot be read or written as asked, for the input ``field``."""

    def __init__(self, field: str, problem: str):
        super().__init__(field, None, "a usable path", problem)


def _clean(text: str) -> str:
    out = []
    for ch in text:
        if ch in "\t\n\r":
            out.append(" ")
        elif unicodedata.category(ch) in ("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"):
            out.append(f"\\x{ord(ch):02x}" if ord(ch) < 256 else f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return "".join(out)


def excerpt(value: object, limit: int = EXCERPT_CHARS) -> str:
    """A short, printable, quoted excerpt of ``value`` for an error message: at most
    ``limit`` characters of its text (``...`` marks a cut), control and format
    characters escaped (``\\x1b``); text with a NUL byte is binary (``/proc/self/environ``
    is NUL-joined) and is not quoted at all; bytes decoded as UTF-8 with replacement, a list or
    tuple (of column names, say) joined with commas."""
    if isinstance(value, list | tuple):
        value = ", ".join(str(v) for v in value)
    if isinstance(value, bytes | bytearray):
        text = bytes(value[: 4 * limit]).decode("utf-8", errors="replace")
    else:
        text = str(value)
    if "\x00" in text:  # binary (/proc/self/environ is NUL-joined): nothing quoted
        return "(binary data, not quoted)"
    cut = len(text) > limit
    text = _clean(text[:limit])
    return "'" + text.replace("'", "\\'") + ("...'" if cut else "'")


def safe_message(message: object, limit: int = MESSAGE_CHARS) -> str:
    """One printable line of at most ``limit`` characters: control characters
    escaped, an overlong message cut (`` ...``). A last guard: messages quote input
    through :func:`excerpt` in the first place."""
    text = " ".join(_clean(str(message)).split())
    return text if len(text) <= limit else text[: limit - 4] + " ..."


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _stat(path: Path, field: str) -> os.stat_result | None:
    """``os.stat`` (following links) or None when nothing is there; errors named."""
    try:
        return os.stat(path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise FileError(field, f"{path}: symbolic link loop") from None
        raise FileError(field, f"{path}: {exc.strerror or exc}") from None


def check_input_path(
    path: str | os.PathLike[str],
    field: str | None,
    *,
    directory: bool = False,
    error: Callable[[str], ValueError] | None = None,
) -> Path:
    """The path, checked for reading without opening it: it must exist and be a
    regular file (or a directory, when ``directory``) that this process may read.
    Raises :class:`FileError` for the input ``field`` (or ``error(message)``, a reader's
    own error class, with a message that starts with the path) naming the problem: a
    FIFO, device, socket or directory, a symlink loop, a missing or unreadable file."""
    p = Path(path)

    def fail(problem: str) -> ValueError:
        return error(problem) if error is not None else FileError(field or "path", problem)

    if str(path) == "":
        raise fail("empty path")
    try:
        st = _stat(p, field or "path")
    except FileError as exc:
        raise fail(exc.problem) from None
    if st is None:
        raise fail(f"{p}: no such file or directory")
    if stat.S_ISDIR(st.st_mode) and directory:
        if not os.access(p, os.R_OK | os.X_OK):
            raise fail(f"{p}: permission denied")
        return p
    if not stat.S_ISREG(st.st_mode):
        want = "a regular file or a directory" if directory else "a regular file"
        raise fail(f"{p} is {_kind(st.st_mode)}, not {want}")
    if not os.access(p, os.R_OK):
        raise fail(f"{p}: permission denied")
    return p


def _target(path: str | os.PathLike[str], field: str) -> tuple[Path, os.stat_result | None]:
    """Where a write to ``path`` lands (symlinks followed) and what is there now."""
    if str(path) == "":
        raise FileError(field, "empty path (give a file name, or - for standard output)")
    p = Path(path)
    st = _stat(p, field)
    target = Path(os.path.realpath(p)) if p.is_symlink() else p
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise FileError(field, f"{p} is a directory")
    if st is not None and not (
        stat.S_ISREG(st.st_mode) or stat.S_ISCHR(st.st_mode) or stat.S_ISFIFO(st.st_mode)
    ):
        raise FileError(field, f"{p} is {_kind(st.st_mode)}; refusing to write to it")
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise FileError(field, f"directory {parent} does not exist")
    return target, st


def check_output_path(path: str | os.PathLike[str], field: str = "out") -> Path:
    """Check, before long work, that :func:`atomic_write` can write ``path``: a
    temporary file is created in its directory and removed again (this catches
    read-only file systems and ``/proc``, where permission bits say nothing).
    Returns the path written to (symlinks followed). Raises :class:`FileError`."""
    target, st = _target(path, field)
    if st is not None and not stat.S_ISREG(st.st_mode):
        return target  # a device or FIFO is written in place
    parent = target.parent if str(target.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".check", dir=parent)
    except OSError as exc:
        raise FileError(field, f"cannot write in {parent}: {exc.strerror or exc}") from None
    os.close(fd)
    os.unlink(tmp)
    return target


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _write_in_place(target: Path, st: os.stat_result, raw: bytes, field: str) -> None:
    """Write to a character device or a FIFO without replacing it."""
    flags = os.O_WRONLY | (os.O_NONBLOCK if stat.S_ISFIFO(st.st_mode) else 0)
    try:
        fd = os.open(target, flags)
    except OSError as exc:
        if exc.errno == errno.ENXIO:
            raise FileError(field, f"{target} is a FIFO with no reader") from None
        raise FileError(field, f"cannot write {target}: {exc.strerror or exc}") from None
    try:
        if stat.S_ISFIFO(st.st_mode):
            os.set_blocking(fd, True)
        view = memoryview(raw)
        while view:
            n = os.write(fd, view)
            view = view[n:]
    except OSError as exc:
        raise FileError(field, f"cannot write {target}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike[str], data: str | bytes, *, field: str = "out") -> Path:
    """Write ``data`` (text is UTF-8) to ``path`` as the module docstring says: a
    regular or new file atomically with its mode kept, a symlink's target, a device or
    FIFO in place. Returns the path written. Raises :class:`FileError` naming
    ``field`` (a ``ValueError``) for anything that cannot be written."""
    target, st = _target(path, field)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    if st is not None and not stat.S_ISREG(st.st_mode):
        _write_in_place(target, st, raw, field)
        return target
    parent = target.parent if str(target.parent) else Path(".")
    mode = stat.S_IMODE(st.st_mode) if st is not None else 0o666 & ~_umask()
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=parent)
    except OSError as exc:
        raise FileError(field, f"cannot write in {parent}: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
            os.fchmod(fh.fileno(), mode)
            if st is not None and os.geteuid() == 0:
                os.fchown(fh.fileno(), st.st_uid, st.st_gid)
        os.replace(tmp, target)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise FileError(field, f"cannot write {target}: {exc.strerror or exc}") from None
        raise
    with contextlib.suppress(OSError):  # make the rename itself durable
        dfd = os.open(parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    return target


@contextlib.contextmanager
def index_lock(root: str | os.PathLike[str]) -> Iterator[None]:
    """Hold an exclusive ``fcntl`` lock on ``ROOT/index.lock`` while the body runs
    (waiting for another holder): a cache index (forecasts, terrain tiles) is read,
    changed and rewritten by one process at a time. Dies with the process."""
    with open(Path(root) / "index.lock", "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def lock_path(out: str | os.PathLike[str]) -> Path:
    """The lock file beside an output: ``OUT.lock`` (beside a symlink's target)."""
    p = Path(out)
    target = Path(os.path.realpath(p)) if p.is_symlink() else p
    return target.with_name(target.name + ".lock")


@contextlib.contextmanager
def output_lock(out: str | os.PathLike[str], field: str = "out") -> Iterator[Path]:
    """Hold an exclusive ``fcntl`` lock on ``OUT.lock`` while the body runs; a second
    holder (another process writing the same output) is refused at once with
    :class:`FileError`. The lock dies with the process (nothing stale after a kill);
    the lock file is left in place (removing it would race a waiting writer)."""
    lp = lock_path(out)
    try:
        fd = os.open(lp, os.O_RDWR | os.O_CREAT, 0o666 & ~_umask())
    except OSError as exc:
        raise FileError(field, f"cannot create lock {lp}: {exc.strerror or exc}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise FileError(
                    field,
                    f"{out} is being written by another habjax process "
                    f"(lock {lp} is held); wait for it or choose another output",
                ) from None
            raise FileError(field, f"cannot lock {lp}: {exc.strerror or exc}") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield lp
    finally:
        os.close(fd)


def _private(path: Path) -> bool:
    st = os.lstat(path)
    return (
        stat.S_ISDIR(st.st_mode)
        and st.st_uid == os.geteuid()
        and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)
    )


def private_cache_dir(name: str) -> Path | None:
    """``<cache>/<name>`` under habjax's user cache (:func:`habjax.cache.user_cache_dir`:
    ``$HABJAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/habjax``, else ``~/.cache/habjax``),
    created ``0700``, or None when it cannot be made private: when it or the cache
    directory above it is a symlink, owned by another user, or writable by group or
    others. A caller given None works without a cache."""
    from habjax.cache import user_cache_dir

    try:
        base = user_cache_dir(create=False)
        base.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        for d in (base, base / name):
            with contextlib.suppress(FileExistsError):
                d.mkdir(mode=0o700)
            if not _private(d):
                return None
    except OSError:
        return None
    return base / name
