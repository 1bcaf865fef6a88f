"""``--winds gfs|gefs|ecmwf``: the newest forecast cycle that covers a flight.

:func:`resolve_forecast` walks the model's cycles from the newest that can exist (at or
before both now and the launch) backwards. For each it needs the forecast hours that
bracket the flight; it takes the cycle when the cache index lists them all, else
fetches them when allowed (:func:`habjax.winds.fetch.fetch_forecast`), else moves on to
an older cycle with the reason noted. Using an older cycle than the newest candidate is
reported as a warning; every result names its cycle, and :meth:`ForecastWinds.age_h`
gives its age at launch.

:class:`WindsProvider` holds the current forecast for a long-running server:
``current()`` is a lock-free read of an immutable value, ``refresh()`` resolves again
(fetching a new cycle when one is published) and swaps the value in one assignment,
so requests in flight keep the winds they started with and none is dropped.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from habjax.winds.fetch import (
    CycleNotPublished,
    FetchError,
    cached_files,
    fetch_forecast,
    forecast_dir,
)
from habjax.winds.sources import MODELS, Model

__all__ = [
    "FORECAST_NAMES",
    "ForecastWinds",
    "WindsProvider",
    "forecast_model",
    "hours_for",
    "load_fetched",
    "resolve_forecast",
]

FORECAST_NAMES = {
    "gfs": "gfs-0p25",
    "gfs-0p25": "gfs-0p25",
    "gfs-0p50": "gfs-0p50",
    "gefs": "gefs",
    "ecmwf": "ecmwf-ifs",
    "ecmwf-ifs": "ecmwf-ifs",
    "ecmwf-aifs": "ecmwf-aifs",
    "aifs": "ecmwf-aifs",
}


def forecast_model(name: str) -> Model | None:
    """The model of a ``--winds`` value such as ``gfs`` (None for a path)."""
    key = FORECAST_NAMES.get(str(name).strip().lower())
    return MODELS[key] if key else None


@dataclass(frozen=True)
class ForecastWinds:
    """A loaded forecast: the wind field, which cycle it is, and how it was chosen."""

    wind: Any
    model: str
    cycle: datetime
    files: tuple[Path, ...]
    warnings: tuple[str, ...] = ()
    loaded_at: datetime = field(default_factory=lambda: datetime.now(UTC))

    def age_h(self, t_posix_s: float) -> float:
        """Hours from the cycle time to ``t_posix_s`` (the forecast's lead at launch)."""
        return (t_posix_s - self.cycle.timestamp()) / 3600.0

    def describe(self, t_posix_s: float | None = None) -> str:
        title = MODELS[self.model].title
        s = f"{title} cycle {self.cycle:%Y-%m-%d %H}Z"
        if t_posix_s is not None:
            s += f", {self.age_h(t_posix_s):.1f} h old at launch"
        return s


def hours_for(model: Model, cycle: datetime, t_first: float, t_last: float) -> list[int]:
    """Forecast hours of ``cycle`` bracketing ``t_first .. t_last`` [POSIX s].

    Raises ValueError when the window starts before the cycle or ends past the model's
    last forecast hour.
    """
    c = cycle.timestamp()
    if t_first < c:
        raise ValueError(f"the flight starts before cycle {cycle:%Y-%m-%d %H}Z")
    step = model.step_h
    h0 = int(math.floor((t_first - c) / 3600.0 / step)) * step
    h1 = int(math.ceil((t_last - c) / 3600.0 / step)) * step
    if h1 > model.max_hour:
        raise ValueError(f"the flight ends past the last forecast hour ({model.max_hour} h)")
    return list(range(h0, max(h1, h0) + 1, step))


def _cached(
    model: Model,
    cycle: datetime,
    hours: list[int],
    members: list[int | None],
    bbox: Sequence[float] | None = None,
):
    """The cached files of every (member, hour), each covering ``bbox`` (a cropped
    file of a box that holds it, or a global file), or None when one is missing."""
    from habjax.winds.crop import box_covers

    recs: dict[tuple[int, int | None], dict] = {}
    for r in sorted(cached_files(model.name, cycle), key=lambda r: r.get("size", 0)):
        if box_covers(r.get("bbox"), bbox):
            recs.setdefault((r["hour"], r["member"]), r)  # the smallest that covers
    paths = []
    for member in members:
        for h in hours:
            rec = recs.get((h, member))
            if rec is None:
                return None
            paths.append(Path(rec["path"]))
    return paths


def load_fetched(
    model: str, cycle: datetime, files: Sequence[Path], *, bbox: Sequence[float] | None = None
) -> Any:
    """The wind field of fetched files (through the memory-mapped grid cache), its
    source named after the model and cycle."""
    from habjax.winds.evict import holding, touch
    from habjax.winds.load import load_winds

    paths = [Path(f) for f in files]
    with holding(paths):  # not pruned while being read
        grid = load_winds(paths, cache=True, bbox=bbox)
    for p in paths:
        touch(p)  # last use, for the cache bound
    title = MODELS[model].title
    return dataclasses.replace(grid, source=f"{title} cycle {cycle:%Y-%m-%d %H}Z")


def resolve_forecast(
    name: str,
    t_first_posix_s: float,
    t_last_posix_s: float,
    *,
    bbox: Sequence[float] | None = None,
    fetch: bool = True,
    members: Sequence[int] | None = None,
    base_url: str | None = None,
    now: datetime | None = None,
    max_back_cycles: int = 8,
    progress: Callable[[int, int], None] | None = None,
    warn: Callable[[str], None] | None = None,
) -> ForecastWinds:
    """Newest cycle of ``name`` (``gfs``, ``gefs``, ``ecmwf``, ...) covering the window.

    ``fetch``: download a missing cycle (else only the cache is used), reporting
    ``progress(done, total)`` [bytes]. ``members``: GEFS members (default: all). Raises
    ValueError naming every cycle tried and why when none can be used.
    """
    model = forecast_model(name)
    if model is None:
        raise ValueError(f"winds: unknown forecast {name!r}; allowed: {', '.join(FORECAST_NAMES)}")
    if not (math.isfinite(t_first_posix_s) and t_last_posix_s >= t_first_posix_s):
        raise ValueError("winds: the flight's time window is not finite and increasing")
    now = datetime.now(UTC) if now is None else now
    mem: list[int | None]
    if model.members:
        mem = list(range(model.members + 1)) if members is None else list(members)
    else:
        mem = [None]
    start = min(now, datetime.fromtimestamp(t_first_posix_s, UTC))
    t = start.replace(minute=0, second=0, microsecond=0)
    while t.hour not in model.cycles_h:
        t -= timedelta(hours=1)
    step = 24 // len(model.cycles_h)
    reasons: list[str] = []
    for i in range(max_back_cycles + 1):
        cycle = t - timedelta(hours=step * i)
        label = f"{cycle:%Y-%m-%d %H}Z"
        try:
            hours = hours_for(model, cycle, t_first_posix_s, t_last_posix_s)
        except ValueError as exc:
            reasons.append(f"{label}: {exc}")
            continue
        paths = _cached(model, cycle, hours, mem, bbox)
        if paths is None and fetch:
            try:
                res = fetch_forecast(
                    model,
                    cycle,
                    hours,
                    members=[m for m in mem if m is not None] if model.members else None,
                    base_url=base_url,
                    now=now,
                    progress=progress,
                    bbox=bbox,
                )
                paths = res.files
            except CycleNotPublished:
                reasons.append(f"{label}: not published")
            except FetchError as exc:
                reasons.append(f"{label}: {exc}")
        elif paths is None:
            reasons.append(f"{label}: not in the cache {forecast_dir()} (fetching is off)")
        if paths is None:
            continue
        warnings = []
        if reasons:
            warnings.append(
                f"winds: using {model.name} cycle {label}, {i * step} h older than the "
                f"newest candidate, because: " + "; ".join(reasons)
            )
            for w in warnings:
                (warn or (lambda s: None))(w)
        wind = load_fetched(model.name, cycle, paths, bbox=bbox)
        return ForecastWinds(wind, model.name, cycle, tuple(paths), tuple(warnings))
    t0, t1 = (datetime.fromtimestamp(x, UTC) for x in (t_first_posix_s, t_last_posix_s))
    raise ValueError(
        f"winds: no {model.name} cycle covers {t0:%Y-%m-%d %H:%M} to {t1:%Y-%m-%d %H:%M} UTC: "
        + "; ".join(reasons)
    )


class WindsProvider:
    """The current forecast of a server, refreshed without stopping it.

    ``current()`` returns the :class:`ForecastWinds` in use (an immutable value: a
    request keeps the one it read even if a refresh swaps in a newer cycle meanwhile).
    ``refresh()`` resolves the forecast again for the next ``horizon_h`` hours (fetching
    a newly published cycle when allowed) and swaps it in when its cycle is newer;
    returns True when it changed. Refreshes are serialised; reads never wait.
    ``start(interval_s)`` refreshes on a daemon thread every ``interval_s`` seconds.
    """

    def __init__(
        self,
        name: str,
        *,
        horizon_h: float = 24.0,
        bbox: Sequence[float] | None = None,
        fetch: bool = True,
        now: Callable[[], datetime] | None = None,
        **resolve_kw: Any,
    ) -> None:
        self.name = name
        self.horizon_h = horizon_h
        self.bbox = bbox
        self.fetch = fetch
        self._now = now or (lambda: datetime.now(UTC))
        self._kw = resolve_kw
        self._lock = threading.Lock()
        self._current: ForecastWinds | None = None
        self._stop = threading.Event()
        self.last_error: str | None = None

    def _resolve(self) -> ForecastWinds:
        now = self._now()
        t0 = now.timestamp()
        return resolve_forecast(
            self.name,
            t0,
            t0 + self.horizon_h * 3600.0,
            bbox=self.bbox,
            fetch=self.fetch,
            now=now,
            **self._kw,
        )

    def current(self) -> ForecastWinds:
        cur = self._current
        if cur is None:
            self.refresh()
            cur = self._current
            assert cur is not None
        return cur

    def refresh(self) -> bool:
        with self._lock:
            try:
                new = self._resolve()
            except ValueError as exc:
                self.last_error = str(exc)
                if self._current is None:
                    raise
                return False
            self.last_error = None
            old = self._current
            if old is not None and new.cycle <= old.cycle:
                return False
            self._current = new  # one reference swap: readers see old or new, whole
            return True

    def start(self, interval_s: float = 600.0) -> threading.Thread:
        def loop() -> None:
            while not self._stop.wait(interval_s):
                self.refresh()

        th = threading.Thread(target=loop, name="habjax-winds-refresh", daemon=True)
        th.start()
        return th

    def stop(self) -> None:
        self._stop.set()
