"""Download the forecast fields habjax needs, by byte ranges, into the user cache.

For each forecast file (one model, cycle, forecast hour and member) the provider's
index (:mod:`habjax.winds.sources`) says where each GRIB message starts; only the
messages of gh, t, u, v on pressure levels and the surface height are requested, with
HTTP ``Range`` headers (adjacent messages merged into one request), and written one
after another into a GRIB2 file of their own by :func:`habjax.io.download.download`
(the download loop ``habjax terrain fetch`` uses too). Each file is

* **resumable**: bytes go into ``<file>.part`` beside a ``<file>.part.json`` that
  records the plan (URL, ranges, remote size); an interrupted download (a dropped
  connection, a killed process) continues from the bytes already there, on a retry or
  on the next run;
* **verified** before it is kept: its size is the sum of the ranges, the GRIB framing
  of every message is intact (``GRIB`` ... ``7777``, as many messages as requested),
  and cfgrib decodes the pressure-level fields with all four variables on every level;
  a file that fails is deleted and reported, never kept;
* **stored atomically**: renamed from ``.part`` into place, then recorded in the cache
  index ``<cache>/forecasts/index.json`` (rewritten through a temporary file and
  ``os.replace`` under a lock), so the index always lists complete files only, even
  when a fetch is killed.

Layout: ``<cache>/forecasts/<model>/<YYYYMMDDHH>/<provider file name>.grib2``.
The base URL of each model family is a setting: ``base_url=``, else
``$HABJAX_GFS_BASE_URL`` / ``$HABJAX_GEFS_BASE_URL`` / ``$HABJAX_ECMWF_BASE_URL``, else
the public source of :data:`habjax.winds.sources.MODELS`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from habjax.io.download import DownloadError, Progress, byte_counter, download, get_text, head
from habjax.winds.sources import MODELS, IndexEntry, Model, parse_index, select_messages

__all__ = [
    "CycleNotPublished",
    "FetchError",
    "FetchResult",
    "base_url_for",
    "cached_files",
    "fetch_forecast",
    "forecast_dir",
    "parse_cycle",
    "read_index",
]

_FORMAT = 1


class FetchError(DownloadError):
    """A forecast that cannot be fetched; the message names the URL and the reason."""


class CycleNotPublished(FetchError):
    """The provider does not (yet) have a file of the requested cycle."""


@dataclass
class FetchResult:
    """What :func:`fetch_forecast` produced: the cycle and one path per (hour, member)."""

    model: str
    cycle: datetime
    files: list[Path]
    downloaded: list[Path] = field(default_factory=list)
    bytes_downloaded: int = 0
    hours: list[int] = field(default_factory=list)
    members: list[int | None] = field(default_factory=list)


def forecast_dir() -> Path:
    """``<user cache>/forecasts``, private to the user (0700, not a symlink, not
    writable by others: the index and the files in it are trusted when read)."""
    from habjax.cache import user_cache_dir
    from habjax.io.files import private_cache_dir

    path = private_cache_dir("forecasts")
    if path is None:
        raise FetchError(
            f"{user_cache_dir(create=False) / 'forecasts'}: cannot be made private to this "
            "user (a symlink, another owner, or writable by others); set HABJAX_CACHE_DIR"
        )
    return path


def base_url_for(model: Model, base_url: str | None = None) -> str:
    """The base URL of ``model``: the argument, else the family's env setting, else the
    public default."""
    if base_url:
        return base_url
    family = model.name.split("-")[0].upper()
    return os.environ.get(f"HABJAX_{family}_BASE_URL") or model.base_url


def parse_cycle(text: str | datetime, model: Model | None = None) -> datetime:
    """A cycle time from ``YYYY-MM-DDTHH[Z]``, ``YYYYMMDDHH`` or a datetime (UTC)."""
    dt: datetime | None = None
    if isinstance(text, datetime):
        dt = text if text.tzinfo else text.replace(tzinfo=UTC)
    else:
        s = text.strip().upper().rstrip("Z")
        for fmt in ("%Y%m%d%H", "%Y-%m-%dT%H", "%Y-%m-%dT%H:%M", "%Y-%m-%dT%H:%M:%S", "%Y-%m-%d"):
            try:
                dt = datetime.strptime(s, fmt).replace(tzinfo=UTC)
                break
            except ValueError:
                continue
        if dt is None:
            raise ValueError(f"cycle: {text!r} is not 'latest', YYYY-MM-DDTHH or YYYYMMDDHH (UTC)")
    assert dt is not None
    dt = dt.astimezone(UTC)
    if dt.minute or dt.second or dt.microsecond:
        raise ValueError(f"cycle: {text!s} is not on the hour")
    if model is not None and dt.hour not in model.cycles_h:
        hours = ", ".join(f"{h:02d}" for h in model.cycles_h)
        raise ValueError(f"cycle: {model.name} runs at {hours} UTC, not {dt:%H} UTC")
    return dt


# --- the cache index ---------------------------------------------------------------------


def read_index(root: Path | None = None) -> dict[str, Any]:
    """The cache index ``{"format": 1, "files": {relative path: record}}``; records of
    files no longer on disk are left out."""
    root = forecast_dir() if root is None else root
    try:
        data = json.loads((root / "index.json").read_text())
    except FileNotFoundError:
        return {"format": _FORMAT, "files": {}}
    except (OSError, ValueError) as exc:
        raise FetchError(f"{root / 'index.json'}: unreadable forecast index ({exc})") from None
    files = {k: v for k, v in data.get("files", {}).items() if (root / k).is_file()}
    return {"format": _FORMAT, "files": files}


def write_index(root: Path, index: dict[str, Any]) -> None:
    """Rewrite ``index.json`` atomically (call under :func:`habjax.io.files.index_lock`)."""
    from habjax.io.files import atomic_write

    atomic_write(root / "index.json", json.dumps(index, indent=1, sort_keys=True), field="index")


def _record(root: Path, rel: str, record: dict[str, Any]) -> None:
    from habjax.io.files import index_lock

    with index_lock(root):
        index = read_index(root)
        index["files"][rel] = record
        write_index(root, index)


def cached_files(
    model: str, cycle: datetime | None = None, root: Path | None = None
) -> list[dict[str, Any]]:
    """Index records of ``model`` (one cycle or all), each with its ``path`` filled in."""
    root = forecast_dir() if root is None else root
    out = []
    for rel, rec in read_index(root)["files"].items():
        if rec.get("model") != model:
            continue
        if cycle is not None and rec.get("cycle") != f"{cycle:%Y-%m-%dT%H}Z":
            continue
        out.append({**rec, "path": str(root / rel)})
    return out


# --- byte ranges (the download itself: habjax.io.download) -------------------------------


def _get_text(url: str, timeout_s: float) -> str | None:
    return get_text(url, timeout_s, error=FetchError)


def _plan(messages: list[IndexEntry], size: int | None) -> list[list[int]]:
    """Merged ``[start, end_inclusive]`` byte ranges of ``messages`` (file order)."""
    ranges: list[list[int]] = []
    for m in messages:
        if ranges and m.offset <= ranges[-1][1]:
            continue  # another field of the same (multi-field) message
        if m.length is None and size is None:
            raise FetchError("index: open-ended last message needs the file size")
        end = (size or 0) - 1 if m.length is None else m.offset + m.length - 1
        if end < m.offset:
            raise FetchError(f"index: message at byte {m.offset} has no bytes")
        if ranges and ranges[-1][1] + 1 == m.offset:
            ranges[-1][1] = end
        else:
            ranges.append([m.offset, end])
    return ranges


def _verify(path: Path, messages: list[IndexEntry], expected_size: int) -> None:
    """Size, GRIB framing and a cfgrib decode of the pressure-level fields."""
    from habjax.winds.grid import WindDataError
    from habjax.winds.gridded import check_grib_file

    size = path.stat().st_size
    if size != expected_size:
        raise FetchError(f"size {size} bytes, expected {expected_size}")
    try:
        count = check_grib_file(path)
    except WindDataError as exc:
        raise FetchError(str(exc).split(": ", 1)[-1]) from None
    n_msgs = len({m.offset for m in messages})
    if count != n_msgs:
        raise FetchError(f"{count} GRIB messages, expected {n_msgs} (index/file mismatch)")
    import numpy as np
    import xarray as xr

    try:
        with xr.open_dataset(
            path,
            engine="cfgrib",
            backend_kwargs={"filter_by_keys": {"typeOfLevel": "isobaricInhPa"}, "indexpath": ""},
        ) as ds:
            levels = {float(p) for p in np.atleast_1d(ds["isobaricInhPa"].values)}
            want = {m.pressure_hpa for m in messages if m.pressure_hpa is not None}
            for var in ("gh", "t", "u", "v"):
                if var not in ds:
                    raise FetchError(f"cfgrib finds no {var!r} on pressure levels")
                values = ds[var].values
                if not np.all(np.isfinite(values)):
                    raise FetchError(f"{var!r} decodes to non-finite values")
            if levels != want:
                raise FetchError(f"levels {sorted(levels)} hPa, expected {sorted(want)}")
    except FetchError:
        raise
    except Exception as exc:  # cfgrib/eccodes raise many kinds
        raise FetchError(f"cfgrib cannot decode it ({type(exc).__name__}: {exc})") from None


def _fetch_file(
    url: str,
    messages: list[IndexEntry],
    dest: Path,
    timeout_s: float,
    retries: int,
    advance: Callable[[int], None],
) -> int:
    """Download, verify and atomically place one subset file; returns bytes read."""
    size = None
    if any(m.length is None for m in messages):  # an open-ended last message
        info = head(url, timeout_s, error=FetchError)
        assert info is not None  # (missing_ok is off: a missing file raised)
        size = info[0]
    ranges = _plan(messages, size)
    expected = sum(e - s + 1 for s, e in ranges)
    got, _ = download(
        url,
        dest,
        ranges,
        lambda part: _verify(part, messages, expected),
        identity={"size": size},
        timeout_s=timeout_s,
        retries=retries,
        advance=advance,
        error=FetchError,
        gone=CycleNotPublished,
    )
    return got


def _candidates(model: Model, now: datetime, back: int) -> list[datetime]:
    t = now.astimezone(UTC).replace(minute=0, second=0, microsecond=0)
    while t.hour not in model.cycles_h:
        t -= timedelta(hours=1)
    step = 24 // len(model.cycles_h)
    return [t - timedelta(hours=step * i) for i in range(back + 1)]


def _not_published(model: Model, cycle: datetime, url: str, now: datetime) -> CycleNotPublished:
    expected = cycle + timedelta(hours=model.publish_delay_h)
    when = (
        f"expected from about {expected:%Y-%m-%d %H:%M} UTC"
        if expected > now
        else "it may have been removed (GFS keeps about 10 days on NOMADS, AWS longer)"
    )
    return CycleNotPublished(
        f"{model.name} cycle {cycle:%Y-%m-%d %H}Z is not published at {url} ({when}); "
        "use --cycle latest or an older cycle"
    )


def fetch_forecast(
    model: str | Model,
    cycle: str | datetime = "latest",
    hours: Sequence[int] = (0,),
    *,
    members: Sequence[int] | None = None,
    base_url: str | None = None,
    min_pressure_hpa: float = 1.0,
    root: Path | None = None,
    now: datetime | None = None,
    max_back_cycles: int = 8,
    retries: int = 3,
    timeout_s: float = 60.0,
    progress: Progress | None = None,
    bbox: Sequence[float] | None = None,
) -> FetchResult:
    """Fetch the predictor's fields of ``model`` for ``cycle`` and forecast ``hours``.

    ``bbox`` (lat_min, lat_max, lon_west, lon_east) [deg]: store only that region
    (:mod:`habjax.winds.crop`: each downloaded file is cropped to it, as NetCDF, and the
    global file dropped); a cached file whose region covers the box (or a global one)
    is used as it is.

    ``cycle``: ``"latest"`` (the newest cycle, at most ``max_back_cycles`` before
    ``now``, whose files for all ``hours`` are listed) or a time. ``members``: GEFS
    members (0 the control, 1-30 perturbed; default all 31). Files already in the cache
    are not fetched again. Raises :class:`CycleNotPublished` when the cycle (or, for
    ``latest``, every candidate) has no index yet, :class:`FetchError` for network and
    verification failures (after ``retries`` resumed attempts). ``progress(done, total)``
    [bytes] is called as the bytes arrive (``total`` counts the open-ended last messages
    of an index as 0, so it is a lower bound there).
    """
    if isinstance(model, str) and model not in MODELS:
        raise ValueError(f"model: unknown {model!r}; allowed: {', '.join(MODELS)}")
    m = MODELS[model] if isinstance(model, str) else model
    hours = sorted({int(h) for h in hours})
    bad = [h for h in hours if h < 0 or h > m.max_hour]
    if not hours or bad:
        raise ValueError(f"hours: {m.name} forecast hours run 0..{m.max_hour}, got {bad or hours}")
    if m.members:
        mem: list[int | None] = list(range(m.members + 1)) if members is None else list(members)
        if any(x is None or not 0 <= x <= m.members for x in mem):
            raise ValueError(f"members: {m.name} members are 0..{m.members}, got {members}")
    else:
        if members:
            raise ValueError(f"members: {m.name} is not an ensemble")
        mem = [None]
    default_root = root is None
    root = forecast_dir() if root is None else root
    now = datetime.now(UTC) if now is None else now
    base = base_url_for(m, base_url)
    if isinstance(cycle, str) and cycle.strip().lower() == "latest":
        tried = []
        for c in _candidates(m, now, max_back_cycles):
            url = m.index_url(m.url(base, c, hours[-1], mem[-1]))
            if _get_text(url, timeout_s) is not None:
                cycle_t = c
                break
            tried.append(f"{c:%Y-%m-%d %H}Z")
        else:
            raise CycleNotPublished(
                f"{m.name}: no cycle with forecast hour {hours[-1]} published at {base} "
                f"(tried {', '.join(tried)})"
            )
    else:
        cycle_t = parse_cycle(cycle, m)
    out_dir = root / m.name / f"{cycle_t:%Y%m%d%H}"
    jobs = []
    for member in mem:
        for h in hours:
            url = m.url(base, cycle_t, h, member)
            dest = out_dir / (m.file_name(cycle_t, h, member) + ".grib2")
            jobs.append((h, member, url, dest))
    result = FetchResult(m.name, cycle_t, [], hours=hours, members=mem)
    todo = []
    crops: list[tuple[int, int | None, str, Path, Path, bool]] = []
    listed = read_index(root)["files"]
    bx: list[float] | None = None
    if bbox is not None:
        from habjax.winds.crop import box_tag
        from habjax.winds.select import as_bbox

        as_bbox(bbox)  # validates
        bx = [float(x) for x in bbox]
    for h, member, url, dest in jobs:
        unlisted = dest.is_file() and str(dest.relative_to(root)) not in listed
        if bx is not None:
            have = _covering(listed, root, m, cycle_t, h, member, bx)
            if have is not None:
                result.files.append(have)
                continue
            final = dest.with_name(dest.name.removesuffix(".grib2") + f".{box_tag(bx)}.nc")
            result.files.append(final)
            crops.append((h, member, url, dest, final, dest.is_file() and not unlisted))
            if dest.is_file():
                continue
        else:
            result.files.append(dest)
        if unlisted:
            # Placed (verified) by a run killed before it updated the index.
            _record(root, str(dest.relative_to(root)), _entry(m, cycle_t, h, member, url, dest))
        if not dest.is_file():
            text = _get_text(m.index_url(url), timeout_s)
            if text is None:
                raise _not_published(m, cycle_t, m.index_url(url), now)
            try:
                messages = select_messages(parse_index(text, m.index_kind), min_pressure_hpa)
            except ValueError as exc:
                raise FetchError(f"{m.index_url(url)}: {exc}") from None
            todo.append((h, member, url, dest, messages))
    if not todo and not crops:
        return result
    out_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
    total = sum(
        sum((x.length or 0) for x in msgs) for *_, msgs in todo
    )  # open-ended last messages make it a lower bound
    advance = byte_counter(progress, total)
    for h, member, url, dest, messages in todo:
        got = _fetch_file(url, messages, dest, timeout_s, retries, advance)
        result.downloaded.append(dest)
        result.bytes_downloaded += got
        if bx is not None:
            continue  # cropped below; the global file is not kept
        entry = _entry(m, cycle_t, h, member, url, dest)
        entry["messages"] = len({x.offset for x in messages})
        _record(root, str(dest.relative_to(root)), entry)
    for h, member, url, grib, final, keep_grib in crops:
        from habjax.winds.crop import crop_grib_to_box

        assert bx is not None
        try:
            crop_grib_to_box(grib, final, bx)
        except ValueError as exc:
            raise FetchError(f"{grib}: cannot crop to the box {bx}: {exc}") from None
        entry = _entry(m, cycle_t, h, member, url, final)
        entry["bbox"] = bx
        entry["global_bytes"] = grib.stat().st_size
        _record(root, str(final.relative_to(root)), entry)
        if not keep_grib:
            grib.unlink(missing_ok=True)
    if default_root:  # the user cache: keep it within its bound
        from habjax.winds.evict import auto_prune

        auto_prune(keep=result.files)
    return result


def _covering(
    listed: dict[str, Any],
    root: Path,
    m: Model,
    cycle: datetime,
    hour: int,
    member: int | None,
    bbox: Sequence[float],
) -> Path | None:
    """A listed file of (cycle, hour, member) whose region covers ``bbox`` (global
    files cover every box), or None."""
    from habjax.winds.crop import box_covers

    label = f"{cycle:%Y-%m-%dT%H}Z"
    for rel, rec in sorted(listed.items(), key=lambda kv: kv[1].get("size", 0)):
        if (rec.get("model"), rec.get("cycle"), rec.get("hour"), rec.get("member")) != (
            m.name,
            label,
            hour,
            member,
        ):
            continue
        if box_covers(rec.get("bbox"), bbox):
            return root / rel
    return None


def _entry(
    m: Model, cycle: datetime, hour: int, member: int | None, url: str, dest: Path
) -> dict[str, Any]:
    return {
        "model": m.name,
        "cycle": f"{cycle:%Y-%m-%dT%H}Z",
        "hour": hour,
        "member": member,
        "valid_time": f"{cycle + timedelta(hours=hour):%Y-%m-%dT%H}Z",
        "url": url,
        "size": dest.stat().st_size,
        "fetched": f"{datetime.now(UTC):%Y-%m-%dT%H:%M:%S}Z",
    }
