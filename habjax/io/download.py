"""Resumable, verified HTTP downloads into a cache: the one download loop of ``habjax
terrain fetch`` (DEM tiles, :mod:`habjax.terrain.fetch`) and ``habjax winds fetch``
(forecast byte ranges, :mod:`habjax.winds.fetch`).

:func:`download` fetches byte ranges of one URL (a whole file is ``[[0, size - 1]]``)
into ``<dest>.part`` beside ``<dest>.part.json``, the plan: URL, ranges and whatever
identifies the remote file (its size, its ETag). It is

* **resumable**: an interrupted transfer (a dropped connection, a killed process)
  continues with HTTP ``Range`` requests from the bytes already in the ``.part``, on a
  retry or on the next run; a changed plan (the remote file changed) restarts it;
* **verified** by the source's own ``verify(part)`` before it is kept (an S3 MD5 ETag and
  a GeoTIFF decode for a tile; GRIB framing and a cfgrib decode for a forecast subset);
  a file that fails is deleted with its plan and reported, never kept;
* **atomic**: renamed into place with ``os.replace``, so ``dest`` is complete or absent.

Progress is a ``progress(done_bytes, total_bytes)`` callback, the shape every long
habjax call reports in (:func:`byte_counter`); the CLI draws it
(:func:`habjax.cli.progress.progress_bar`). Errors are the caller's ``error`` class (a
:class:`DownloadError`), naming the URL and why.
"""

from __future__ import annotations

import json
import os
import urllib.error
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "USER_AGENT",
    "DownloadError",
    "Progress",
    "byte_counter",
    "download",
    "get_text",
    "head",
    "open_url",
]

USER_AGENT = "habjax-fetch (+https://github.com/; resumable byte-range downloads)"
_CHUNK = 1 << 20  # bytes read per call [B]

Progress = Callable[[int, int], None]  # progress(done, total), bytes
T = TypeVar("T")


class DownloadError(ValueError):
    """A download that failed or did not verify; the message names the URL and why."""


class _Gone(DownloadError):
    """The server answered 403/404 to a ranged GET (the file was withdrawn)."""


class _Interrupted(Exception):
    """A response that ended before its bytes did (resumable)."""


def open_url(
    url: str, timeout_s: float, headers: dict[str, str] | None = None, method: str = "GET"
) -> Any:
    """``urllib`` response of ``url`` (http/https) with habjax's User-Agent."""
    req = urllib.request.Request(
        url, headers={"User-Agent": USER_AGENT, **(headers or {})}, method=method
    )
    return urllib.request.urlopen(req, timeout=timeout_s)  # noqa: S310 (http/https only)


def _reason(exc: BaseException) -> str:
    return str(getattr(exc, "reason", exc))


def get_text(
    url: str, timeout_s: float, *, error: type[DownloadError] = DownloadError
) -> str | None:
    """The body of ``url``, or None on 404/403 (S3 answers 403 for a missing key)."""
    try:
        with open_url(url, timeout_s) as resp:
            return resp.read().decode("utf-8", errors="replace")
    except urllib.error.HTTPError as exc:
        if exc.code in (403, 404):
            return None
        raise error(f"{url}: HTTP {exc.code} {exc.reason}") from None
    except (urllib.error.URLError, OSError) as exc:
        raise error(f"{url}: {_reason(exc)}") from None


def head(
    url: str,
    timeout_s: float,
    *,
    error: type[DownloadError] = DownloadError,
    missing_ok: bool = False,
) -> tuple[int, str | None] | None:
    """``(size [B], ETag or None)`` of ``url`` from a HEAD request; None when the server
    has no such file (404/403) and ``missing_ok``."""
    try:
        with open_url(url, timeout_s, method="HEAD") as resp:
            size, etag = resp.headers.get("Content-Length"), resp.headers.get("ETag")
    except urllib.error.HTTPError as exc:
        if missing_ok and exc.code in (403, 404):
            return None
        raise error(f"{url}: HTTP {exc.code} {exc.reason}") from None
    except (urllib.error.URLError, OSError) as exc:
        raise error(f"{url}: {_reason(exc)}") from None
    if size is None or not size.isdigit():
        raise error(f"{url}: the server gave no Content-Length")
    return int(size), (etag.strip().strip('"') if etag else None)


def byte_counter(progress: Progress | None, total: int) -> Callable[[int], None]:
    """``advance(n_bytes)``: adds up the bytes of one or more downloads and reports
    ``progress(done, total)`` [B] after each chunk (nothing without ``progress``)."""
    if progress is None:
        return lambda n: None
    done = 0

    def advance(n: int) -> None:
        nonlocal done
        done += n
        progress(done, total)

    return advance


def _append_ranges(
    url: str,
    ranges: list[list[int]],
    part: Path,
    timeout_s: float,
    advance: Callable[[int], None],
    error: type[DownloadError],
) -> int:
    """Append the bytes of ``ranges`` still missing from ``part``; returns bytes read."""
    have = part.stat().st_size if part.exists() else 0
    got = 0
    with open(part, "ab") as out:
        skip = have
        for start, end in ranges:
            n = end - start + 1
            if skip >= n:
                skip -= n
                continue
            first, skip = start + skip, 0
            try:
                resp = open_url(url, timeout_s, {"Range": f"bytes={first}-{end}"})
            except urllib.error.HTTPError as exc:
                if exc.code in (403, 404):
                    why = f"HTTP {exc.code}, gone from the server during the download"
                    raise _Gone(f"{url}: {why} (withdrawn?)") from None
                raise error(f"{url}: HTTP {exc.code} {exc.reason}") from None
            except (urllib.error.URLError, OSError) as exc:
                raise _Interrupted(_reason(exc)) from None
            with resp:
                if resp.status != 206:
                    raise error(
                        f"{url}: the server ignored the byte range (HTTP {resp.status}); "
                        "it must support HTTP Range requests"
                    )
                want = end - first + 1
                while want > 0:
                    try:
                        chunk = resp.read1(min(_CHUNK, want))
                    except (OSError, ValueError) as exc:  # IncompleteRead, reset
                        out.flush()
                        raise _Interrupted(str(exc)) from None
                    if not chunk:
                        out.flush()
                        raise _Interrupted(f"connection closed with {want} bytes to go")
                    out.write(chunk)
                    want -= len(chunk)
                    got += len(chunk)
                    advance(len(chunk))
                out.flush()
    return got


def download(
    url: str,
    dest: Path,
    ranges: list[list[int]],
    verify: Callable[[Path], T],
    *,
    identity: dict[str, Any] | None = None,
    timeout_s: float = 60.0,
    retries: int = 3,
    advance: Callable[[int], None] = lambda n: None,
    error: type[DownloadError] = DownloadError,
    gone: type[DownloadError] | None = None,
) -> tuple[int, T]:
    """Download ``ranges`` (``[start, end_inclusive]`` byte pairs, file order) of ``url``
    one after another into ``dest``: resumed from ``<dest>.part``, ``verify(part)``-ed,
    renamed into place. Returns ``(bytes read now, what verify returned)``.

    ``identity`` (e.g. the remote size and ETag) joins the plan: when it changes, a kept
    ``.part`` is restarted. ``advance(n)`` is told every chunk (and, when resuming, the
    bytes already there). After ``retries`` resumed attempts an interrupted transfer
    raises ``error`` saying how much is kept; a 403/404 mid-download raises ``gone``
    (default ``error``); a file ``verify`` rejects (raising a :class:`DownloadError`) is
    deleted and raises ``error``.
    """
    expected = sum(e - s + 1 for s, e in ranges)
    part = dest.with_name(dest.name + ".part")
    plan_path = dest.with_name(dest.name + ".part.json")
    plan = {"url": url, "ranges": ranges, **(identity or {})}
    try:
        old = json.loads(plan_path.read_text())
    except (OSError, ValueError):
        old = None
    if old != plan or not part.exists() or part.stat().st_size > expected:
        part.unlink(missing_ok=True)
        plan_path.write_text(json.dumps(plan))
    else:
        advance(part.stat().st_size)  # resumed: count what is already there
    got = 0
    for attempt in range(retries + 1):
        try:
            got += _append_ranges(url, ranges, part, timeout_s, advance, error)
            break
        except _Gone as exc:
            raise (gone or error)(str(exc)) from None
        except _Interrupted as exc:
            if attempt == retries:
                raise error(
                    f"{url}: download interrupted ({exc}); {part.stat().st_size} of "
                    f"{expected} bytes kept in {part}, run again to resume"
                ) from None
    try:
        checked = verify(part)
    except DownloadError as exc:
        part.unlink(missing_ok=True)
        plan_path.unlink(missing_ok=True)
        raise error(f"{url}: rejected, {exc}") from None
    os.replace(part, dest)
    plan_path.unlink(missing_ok=True)
    return got, checked
