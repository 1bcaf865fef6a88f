"""Landing ellipses for many launches: sites x times, resumable, never half-written.

A batch is a list of :class:`BatchItem` (a name, a :class:`~habjax.prediction.Launch` and
its :class:`~habjax.prediction.Flight`), built from a CSV of sites (with or without a
launch time per row) crossed with launch times, or from one site and a time range.
:func:`run_batch` runs :func:`habjax.prediction.predict_ensemble` for each and writes one
CSV row each: the deterministic landing, the ensemble mean, the 1-sigma and 95 %
covariance ellipses, CEP50 / CEP90, and the median flight time and burst altitude.
``outcome`` is the deterministic flight's (:mod:`habjax.outcome`: a flight that ended
in the air has no landing), ``landed_fraction`` and ``left_domain_fraction`` are the
members', and ``message`` carries the warnings (members outside the winds or ended in
the air are left out of the dispersion).

Durability (the two promises: a finished row is never recomputed after an
interruption, and the output file is never half-written):

* every finished row is appended to a journal ``OUT.journal`` as one complete CSV line
  and fsynced before the next row starts; a line without its final newline (the
  process died while writing it) is ignored;
* the output ``OUT`` is only ever replaced atomically (:func:`habjax.io.files.
  atomic_write`), with the finished rows in plan order: every ``checkpoint_s`` seconds
  and at the end, after which the journal is removed;
* one run at a time per output: the run holds an ``fcntl`` lock on ``OUT.lock``
  (:func:`habjax.io.files.output_lock`) and a second run on the same output is refused
  at once (the lock dies with its process, so a killed run leaves nothing stale);
* on a rerun, rows whose ``fingerprint`` (a hash of everything that determines the row:
  launch, flight, members, seed, uncertainty, engine settings, wind source) is found in
  ``OUT`` or in the journal are kept as they are, byte for byte, ``computed_at``
  included; everything else is computed.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import re
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from habjax.ensemble import Uncertainty
from habjax.inputs import CSV_COLUMNS, INPUTS, ROW_COLUMNS, InputError, iso, parse_time
from habjax.io.files import (
    atomic_write,
    check_input_path,
    check_output_path,
    excerpt,
    output_lock,
)
from habjax.prediction import Flight, Launch, predict_ensemble
from habjax.winds.base import WindField

__all__ = [
    "BATCH_COLUMNS",
    "BatchItem",
    "BatchReport",
    "parse_duration",
    "time_range",
    "plan_site",
    "plan_csv",
    "journal_path",
    "read_rows",
    "run_batch",
]

BATCH_COLUMNS = (
    "row",
    "name",
    "launch_datetime",
    "launch_latitude",
    "launch_longitude",
    "launch_altitude",
    "launch_phase",
    "status",
    "message",
    "outcome",
    "members",
    "landed_fraction",
    "left_domain_fraction",
    "deterministic_latitude",
    "deterministic_longitude",
    "mean_latitude",
    "mean_longitude",
    "ellipse_probability",
    "ellipse_semi_major_m",
    "ellipse_semi_minor_m",
    "ellipse_azimuth_deg",
    "sigma1_semi_major_m",
    "sigma1_semi_minor_m",
    "cep50_m",
    "cep90_m",
    "cep50_about_deterministic_m",
    "flight_time_p50_s",
    "burst_altitude_p50_m",
    "ground_altitude_p50_m",
    "fraction_outside_terrain",
    "water_probability",
    "vehicle",
    "fingerprint",
    "computed_at",
)
MAX_ITEMS = 1_000_000
MAX_CHECKPOINT_S = 86400.0  # [s] longest wait between rewrites of the output

_DURATION_UNITS = {"s": 1.0, "m": 60.0, "min": 60.0, "h": 3600.0, "d": 86400.0}
_ALIASES = {
    "name": ("name", "site", "id", "label"),
    "latitude": ("latitude", "lat", "launch_latitude"),
    "longitude": ("longitude", "lon", "lng", "launch_longitude"),
    "altitude": ("altitude", "alt", "launch_altitude", "elevation"),
    "datetime": ("datetime", "time", "launch_datetime", "launch_time"),
    "phase": ("launch_phase", "phase", "start_phase"),
}
_DURATION = "a positive duration: 3600, 30m, 6h, 1d"
_SITES = "a CSV of sites with latitude and longitude columns"


@dataclass(frozen=True)
class BatchItem:
    """One launch of a batch. ``vehicle``: this row's learned vehicle
    (:class:`~habjax.learned.LearnedVehicle`, the sites CSV's ``vehicle`` column); None
    flies the run's (``run_batch(vehicle=...)``, or none)."""

    name: str
    launch: Launch
    flight: Flight
    vehicle: Any = None

    @property
    def time_posix_s(self) -> float:
        assert self.launch.time is not None
        return parse_time(self.launch.time)


@dataclass
class BatchReport:
    """What :func:`run_batch` did: rows kept from an earlier run, computed now, failed."""

    out: Path
    total: int
    reused: int
    computed: int
    failed: int
    discarded: int
    seconds: float


def parse_duration(text: str | float, name: str = "every") -> float:
    """Seconds [s] of ``"90"``, ``"30s"``, ``"15m"``/``"15min"``, ``"6h"``, ``"1d"``."""
    if isinstance(text, int | float):
        value = float(text)
    else:
        m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*(s|m|min|h|d)?\s*", str(text))
        if not m:
            raise InputError(
                name, text, _DURATION, f"{text!r} is not a duration (e.g. 3600, 30m, 6h, 1d)"
            )
        value = float(m.group(1)) * _DURATION_UNITS[m.group(2) or "s"]
    if not (math.isfinite(value) and value > 0):
        raise InputError(name, text, _DURATION, f"{text!r} must be a positive duration")
    return value


def time_range(start: str | float, end: str | float, every: str | float) -> list[float]:
    """Launch times [POSIX s] from ``start`` to ``end`` (inclusive) every ``every``."""
    t0 = parse_time(start, "start")
    t1 = parse_time(end, "end")
    step = parse_duration(every)
    if t1 < t0:
        raise InputError(
            "end", end, f"at or after {iso(t0)}", f"{iso(t1)} is before the start {iso(t0)}"
        )
    n = int(math.floor((t1 - t0) / step + 1e-9)) + 1
    if n > MAX_ITEMS:
        raise InputError(
            "every",
            every,
            f"at most {MAX_ITEMS} launches",
            f"{n} launch times is more than the allowed {MAX_ITEMS}",
        )
    return [t0 + i * step for i in range(n)]


def plan_site(
    name: str,
    latitude_deg: float,
    longitude_deg: float,
    altitude_m: float,
    times_posix_s: Iterable[float],
    flight: Flight,
    phase: str = "launch",
    vehicle: Any = None,
) -> list[BatchItem]:
    """One site at each launch time. ``phase``: where the flight starts (``launch`` from
    the ground, or ``ascent``, ``float``, ``descent`` in the air at ``altitude_m``, up
    to 60 km: :class:`~habjax.prediction.Launch`); ``vehicle``: :attr:`BatchItem.vehicle`."""
    return [
        BatchItem(
            name, Launch(latitude_deg, longitude_deg, altitude_m, float(t), phase), flight, vehicle
        )
        for t in times_posix_s
    ]


def _column(fields: Sequence[str], key: str) -> str | None:
    lower = {f.strip().lower(): f for f in fields}
    for alias in _ALIASES[key]:
        if alias in lower:
            return lower[alias]
    return None


def _row_vehicle(text: str, base: Path, loaded: dict[Path, Any]) -> Any:
    """The learned vehicle a row names: a ``vehicle.json`` path (relative paths from the
    sites CSV's directory, then from the working directory) or a name (``NAME`` is
    ``NAME.json`` beside the CSV). Each file is read once per plan."""
    from habjax.learned_flight import load_vehicle

    given = Path(text).expanduser()
    candidates = [given] if given.is_absolute() else [base / given, given]
    if not given.suffix:
        candidates = [base / f"{text}.json", *candidates]
    path = next((c for c in candidates if c.is_file()), candidates[0])
    key = path.resolve()
    if key not in loaded:
        loaded[key] = load_vehicle(path)
    return loaded[key]


def plan_csv(
    path: str | os.PathLike[str],
    flight: Flight,
    times_posix_s: Sequence[float] | None = None,
    phase: str = "launch",
) -> list[BatchItem]:
    """Launches from a CSV of sites (header row; columns ``name``, ``latitude``,
    ``longitude``, optional ``altitude`` [m] and ``datetime``, Tawhiri's names accepted;
    optional ``launch_phase`` (``launch``, ``ascent``, ``float``, ``descent``: a flight
    already in the air at ``altitude``, up to 60 km; empty: ``phase``); optional per-row
    flight columns: every flight input of :mod:`habjax.inputs` by its name, e.g.
    ``ascent_rate``, ``burst_altitude``, ``balloon``, ``stop_datetime``; and the run
    inputs of :data:`~habjax.inputs.ROW_COLUMNS`: ``vehicle``, a learned vehicle file or
    name (:func:`_row_vehicle`) this row flies instead of the run's, on the physics
    profile unless the row sets ``profile``). Rows with a
    ``datetime`` launch then; rows without it (or every row, when ``times_posix_s`` is
    given) are crossed with ``times_posix_s``.
    Raises :class:`~habjax.inputs.InputError` naming ``sites``, the line and the problem."""
    p = check_input_path(path, "sites")  # a FIFO or a device would block the read
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError("sites", str(p), _SITES, f"cannot read {p}: {exc}") from None
    reader = csv.DictReader(io.StringIO(text))
    fields = reader.fieldnames or []
    cols = {k: _column(fields, k) for k in _ALIASES}
    if cols["latitude"] is None or cols["longitude"] is None:
        raise InputError(
            "sites",
            str(p),
            _SITES,
            f"{p} needs latitude and longitude columns (found {excerpt(fields, 80)})",
        )
    extra = {f.strip().lower(): f for f in fields if f.strip().lower() in CSV_COLUMNS}
    run_cols = {f.strip().lower(): f for f in fields if f.strip().lower() in ROW_COLUMNS}
    loaded: dict[Path, Any] = {}
    items: list[BatchItem] = []
    for line, row in enumerate(reader, start=2):
        if not any((v or "").strip() for v in row.values()):
            continue
        try:
            name = (row.get(cols["name"]) or "").strip() if cols["name"] else ""
            name = name or f"site{line - 1}"
            lat = float(row[cols["latitude"]])
            lon = float(row[cols["longitude"]])
            alt_text = (row.get(cols["altitude"]) or "").strip() if cols["altitude"] else ""
            alt = float(alt_text) if alt_text else 0.0
            ph_text = (row.get(cols["phase"]) or "").strip() if cols["phase"] else ""
            ph = ph_text.lower() or phase
            overrides: dict[str, Any] = {}
            for key, col in extra.items():
                v = (row.get(col) or "").strip()
                if v:
                    inp = INPUTS[key]  # every flight input of the table is a column
                    overrides[CSV_COLUMNS[key]] = float(v) if inp.kind == "float" else v
            veh_text = (row.get(run_cols["vehicle"]) or "").strip() if run_cols else ""
            veh = _row_vehicle(veh_text, p.parent, loaded) if veh_text else None
            if veh is not None and "profile" not in overrides:
                overrides["profile"] = "physics"  # a learned vehicle flies the physics profile
            fl = dataclasses.replace(flight, **overrides) if overrides else flight
            when = (row.get(cols["datetime"]) or "").strip() if cols["datetime"] else ""
            if times_posix_s is not None:
                times = list(times_posix_s)
            elif when:
                times = [parse_time(when)]
            else:
                raise ValueError("no launch time: give a datetime column or a time range")
            items += plan_site(name, lat, lon, alt, times, fl, ph, veh)
        except InputError as exc:
            if exc.field != "vehicle":
                raise InputError("sites", str(p), _SITES, f"{p} line {line}: {exc}") from None
            why = f"{p} line {line}: {exc.problem}"
            raise InputError("vehicle", exc.value, exc.allowed, why) from None
        except (TypeError, ValueError) as exc:
            raise InputError("sites", str(p), _SITES, f"{p} line {line}: {exc}") from None
        if len(items) > MAX_ITEMS:
            raise InputError("sites", str(p), _SITES, f"more than the allowed {MAX_ITEMS} launches")
    if not items:
        raise InputError("sites", str(p), _SITES, f"{p} holds no launches")
    return items


def _vehicle_digest(vehicle: Any) -> str | None:
    """SHA-256 of a learned vehicle's content (None: no vehicle): the rows of another
    vehicle are not resumed."""
    if vehicle is None:
        return None
    raw = json.dumps(vehicle.to_json(), sort_keys=True, default=str).encode()
    return hashlib.sha256(raw).hexdigest()


def _fingerprint(item: BatchItem, settings: Mapping[str, Any]) -> str:
    if item.vehicle is not None:  # the row's own vehicle replaces the run's
        settings = dict(settings, vehicle=_vehicle_digest(item.vehicle))
    doc = {
        "name": item.name,
        "launch": [
            item.launch.latitude_deg,
            item.launch.longitude_deg,
            item.launch.altitude_m,
            item.time_posix_s,
        ]
        + ([] if item.launch.phase == "launch" else [item.launch.phase]),
        "flight": {
            k: (str(v) if k == "stop_time" and v is not None else v)
            for k, v in dataclasses.asdict(item.flight).items()
        },
        "settings": settings,
    }
    raw = json.dumps(doc, sort_keys=True, default=str).encode()
    return hashlib.sha256(raw).hexdigest()[:20]


def _fmt(x: Any) -> str:
    if x is None:
        return ""
    if isinstance(x, str):
        return x
    if isinstance(x, int | np.integer) and not isinstance(x, bool):
        return str(int(x))
    v = float(x)
    return repr(round(v, 7)) if math.isfinite(v) else ""


def _row_values(i: int, item: BatchItem, fp: str, ens: Any | None, error: str | None) -> dict:
    row = {c: "" for c in BATCH_COLUMNS}
    row |= {
        "row": str(i),
        "name": item.name,
        "launch_datetime": iso(item.time_posix_s),
        "launch_latitude": _fmt(item.launch.latitude_deg),
        "launch_longitude": _fmt(item.launch.longitude_deg),
        "launch_altitude": _fmt(item.launch.altitude_m),
        "launch_phase": item.launch.phase,
        "fingerprint": fp,
        "computed_at": datetime.now(UTC).isoformat(timespec="microseconds").replace("+00:00", "Z"),
    }
    if ens is None:
        row |= {"status": "error", "message": (error or "").replace("\n", " ")}
        return row
    d = ens.dispersion
    land = ens.deterministic.landing or {}
    r = ens.run.results
    by_label = {e.label: e for e in d.ellipses}
    e95 = d.ellipses[-1]
    s1 = by_label.get("1sigma", e95)
    row |= {
        "status": "ok",
        "message": "; ".join(ens.warnings),
        "vehicle": ens.deterministic.vehicle_note,
        "outcome": ens.deterministic.outcome,
        "members": str(d.n_members),
        "landed_fraction": _fmt(float(np.mean(r.landed))),
        "left_domain_fraction": _fmt(float(np.mean(r.left_domain))),
        "deterministic_latitude": _fmt(land.get("latitude")),
        "deterministic_longitude": _fmt(land.get("longitude")),
        "mean_latitude": _fmt(d.mean_lat_deg),
        "mean_longitude": _fmt(d.mean_lon_deg),
        "ellipse_probability": _fmt(e95.probability),
        "ellipse_semi_major_m": _fmt(e95.semi_major_m),
        "ellipse_semi_minor_m": _fmt(e95.semi_minor_m),
        "ellipse_azimuth_deg": _fmt(e95.azimuth_deg),
        "sigma1_semi_major_m": _fmt(s1.semi_major_m),
        "sigma1_semi_minor_m": _fmt(s1.semi_minor_m),
        "cep50_m": _fmt(d.cep50_m),
        "cep90_m": _fmt(d.cep90_m),
        "cep50_about_deterministic_m": _fmt(d.cep50_about_deterministic_m),
        "flight_time_p50_s": _fmt(d.flight_time_percentiles_s.get("p50")),
        "burst_altitude_p50_m": _fmt(d.burst_alt_percentiles_m.get("p50")),
        "ground_altitude_p50_m": _fmt(ens.geography.get("ground_altitude_p50_m")),
        "fraction_outside_terrain": _fmt(ens.geography.get("fraction_outside_terrain")),
        "water_probability": _fmt(ens.geography.get("water_probability")),
    }
    return row


def _csv_lines(rows: Iterable[Mapping[str, str]], header: bool) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=BATCH_COLUMNS, lineterminator="\n", extrasaction="ignore")
    if header:
        w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


def journal_path(out: str | os.PathLike[str]) -> Path:
    """The journal beside an output file: ``OUT.journal``."""
    p = Path(out)
    return p.with_name(p.name + ".journal")


def read_rows(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """Complete rows of a batch CSV or journal: text after the last newline (a line
    cut short by a crash) is ignored, and so are rows without every column."""
    p = Path(path)
    if not p.is_file():
        return []
    text = p.read_text(encoding="utf-8", errors="replace")
    text = text[: text.rfind("\n") + 1]
    reader = csv.DictReader(io.StringIO(text))
    if tuple(reader.fieldnames or ()) != BATCH_COLUMNS:
        return []
    return [r for r in reader if None not in r.values() and r.get("fingerprint")]


def run_batch(
    items: Sequence[BatchItem],
    out: str | os.PathLike[str],
    *,
    winds: WindField | None = None,
    members: int = 1000,
    seed: int = 0,
    uncertainty: Uncertainty | None = None,
    dt_s: float | None = None,
    chunk_size: int | None = None,
    config: Mapping[str, Any] | None = None,
    resume: bool = True,
    checkpoint_s: float = 5.0,
    progress: Callable[[int, int], None] | None = None,
    log: Callable[[str], None] | None = None,
    vehicle: Any = None,
) -> BatchReport:
    """Run every item's ensemble and write the batch CSV ``out`` (see module docstring).

    ``vehicle``: a learned vehicle (``vehicle.json`` path or
    :class:`~habjax.learned.LearnedVehicle`) every row flies (``predict_ensemble``'s
    ``vehicle``); the ``vehicle`` column names its file and its fit's flights, and a
    resumed run keeps only rows of the same vehicle.

    ``resume``: keep rows of an earlier run of the same plan (from ``out`` and its
    journal); False starts afresh. A row whose ensemble raises ValueError (e.g. a launch
    outside the wind data) is written with ``status`` "error" and its message.
    ``progress(done, total)`` is called after each row; ``log`` gets one-line notes.
    """
    if members < 1:
        raise InputError("members", members, ">= 1", f"must be >= 1, got {members}")
    if not (math.isfinite(checkpoint_s) and 0.0 < checkpoint_s <= MAX_CHECKPOINT_S):
        raise InputError(
            "checkpoint", checkpoint_s, f"0 to {MAX_CHECKPOINT_S:g} s (exclusive of 0)"
        )
    if not items:
        raise ValueError("batch: no launches")
    out = check_output_path(out)
    with output_lock(out):
        return _run_locked(
            items,
            out,
            winds,
            members,
            seed,
            uncertainty,
            dt_s,
            chunk_size,
            config,
            resume,
            checkpoint_s,
            progress,
            log,
            vehicle,
        )


def _run_locked(
    items: Sequence[BatchItem],
    out: Path,
    winds: WindField | None,
    members: int,
    seed: int,
    uncertainty: Uncertainty | None,
    dt_s: float | None,
    chunk_size: int | None,
    config: Mapping[str, Any] | None,
    resume: bool,
    checkpoint_s: float,
    progress: Callable[[int, int], None] | None,
    log: Callable[[str], None] | None,
    vehicle: Any = None,
) -> BatchReport:
    unc = Uncertainty() if uncertainty is None else uncertainty
    cfg = dict(config or {})
    if vehicle is not None:
        from habjax.learned_flight import load_vehicle

        vehicle = load_vehicle(vehicle)
    settings = {
        "members": members,
        "seed": seed,
        "uncertainty": dataclasses.asdict(unc),
        "dt_s": dt_s,
        "config": cfg,
        "winds": winds.describe() if winds is not None else "default",
        "vehicle": _vehicle_digest(vehicle),
    }
    fps = [_fingerprint(it, settings) for it in items]
    jpath = journal_path(out)
    wanted = set(fps)
    done: dict[str, dict[str, str]] = {}
    discarded = 0
    if resume:
        for r in read_rows(out) + read_rows(jpath):
            if r["fingerprint"] in wanted:
                done.setdefault(r["fingerprint"], r)
            else:
                discarded += 1
    reused = sum(fp in done for fp in fps)
    if log is not None and resume and (reused or discarded):
        log(
            f"resuming: {reused} of {len(items)} rows already done"
            + (f", {discarded} rows of other settings dropped" if discarded else "")
        )

    def ordered() -> list[dict[str, str]]:
        return [dict(done[fp], row=str(i)) for i, fp in enumerate(fps) if fp in done]

    # A clean journal holding exactly the kept rows (drops any torn last line).
    atomic_write(jpath, _csv_lines(ordered(), header=True))
    t_start = time.monotonic()
    last_checkpoint = t_start
    computed = failed = 0
    n_done = reused
    if progress is not None:
        progress(n_done, len(items))
    with open(jpath, "a", encoding="utf-8", newline="") as journal:
        for i, (item, fp) in enumerate(zip(items, fps, strict=True)):
            if fp in done:
                continue
            try:
                ens = predict_ensemble(
                    item.launch,
                    item.flight,
                    winds,
                    members=members,
                    seed=seed,
                    uncertainty=unc,
                    dt_s=dt_s,
                    chunk_size=chunk_size,
                    vehicle=vehicle if item.vehicle is None else item.vehicle,
                    **cfg,
                )
                row = _row_values(i, item, fp, ens, None)
            except ValueError as exc:
                row = _row_values(i, item, fp, None, str(exc))
                failed += 1
            journal.write(_csv_lines([row], header=False))
            journal.flush()
            os.fsync(journal.fileno())
            done[fp] = row
            computed += 1
            n_done += 1
            if progress is not None:
                progress(n_done, len(items))
            now = time.monotonic()
            if now - last_checkpoint >= checkpoint_s:
                atomic_write(out, _csv_lines(ordered(), header=True))
                last_checkpoint = now
    atomic_write(out, _csv_lines(ordered(), header=True))
    jpath.unlink(missing_ok=True)
    return BatchReport(
        out, len(items), reused, computed, failed, discarded, time.monotonic() - t_start
    )
