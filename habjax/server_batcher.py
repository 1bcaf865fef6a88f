"""The limits of ``habjax serve`` and its batcher thread: requests arriving within a few
milliseconds become one vmapped engine call (:class:`Batcher`); a full queue is a 503
(:func:`busy`). :mod:`habjax.server_core` holds the request path around them.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from typing import Any

from habjax.server_engine import BatchEngine, FlightOut, FlightRow
from habjax.server_tawhiri import APIError

__all__ = ["Batcher", "ServerLimits", "busy"]

log = logging.getLogger("habjax.server")


class ServerLimits:
    """The server's limits (see the module docstring); units in the names."""

    def __init__(
        self,
        *,
        window_s: float = 0.002,
        gap_s: float | None = None,
        max_pending: int = 4096,
        max_batch_items: int = 2000,
        max_body_bytes: int = 8 << 20,
        max_members: int = 10_000,
        max_ensembles_waiting: int = 2,
        request_timeout_s: float = 10.0,
        ensemble_timeout_s: float = 120.0,
        idle_timeout_s: float = 10.0,
    ):
        self.window_s = window_s
        self.gap_s = window_s if gap_s is None else gap_s
        self.max_pending = max_pending
        self.max_batch_items = max_batch_items
        self.max_body_bytes = max_body_bytes
        self.max_members = max_members
        self.max_ensembles_waiting = max_ensembles_waiting
        self.request_timeout_s = request_timeout_s
        self.ensemble_timeout_s = ensemble_timeout_s
        self.idle_timeout_s = idle_timeout_s

    def to_dict(self) -> dict[str, float]:
        return dict(vars(self))


def busy(description: str) -> APIError:
    """A 503 ``ServerBusyException`` with ``Retry-After: 1``."""
    return APIError("ServerBusyException", 503, description, {"Retry-After": "1"})


class Batcher:
    """Coalesces rows submitted from request handlers into engine batches (one thread).

    A batch is what arrived within ``window_s`` of its first row, closed early once no
    row has come for ``gap_s`` (the burst of concurrent requests is in). A submission
    is an asyncio future of the submitting event loop; the results of a
    batch go back with one ``call_soon_threadsafe`` per loop (not one wake-up per
    request). A future already done when its batch starts (its request timed out) is
    skipped."""

    def __init__(
        self, engine: BatchEngine, window_s: float, max_pending: int, gap_s: float | None = None
    ):
        self.engine = engine
        self.window_s = window_s
        self.gap_s = window_s if gap_s is None else gap_s
        self._last_s = 0.0  # time.monotonic() of the last submission
        self.max_pending = max_pending
        self.batches = 0
        self.rows = 0
        self._items: list[tuple[list[FlightRow], asyncio.Future, asyncio.AbstractEventLoop]] = []
        self._pending = 0  # rows queued or flying (the max_pending limit)
        self._queued = 0  # rows of self._items (the batch being collected)
        self._cv = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._loop, name="habjax-batcher", daemon=True)
        self._thread.start()

    def submit(self, rows: list[FlightRow]) -> asyncio.Future:
        """Queue rows from a coroutine; the future resolves to their :class:`FlightOut`
        list. Raises a 503 :class:`APIError` when the queue would exceed ``max_pending``
        rows."""
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        with self._cv:
            if self._pending + len(rows) > self.max_pending:
                raise busy(
                    f"Server busy: {self._pending} flights queued (limit {self.max_pending})."
                )
            self._items.append((rows, fut, loop))
            self._pending += len(rows)
            self._queued += len(rows)
            self._last_s = time.monotonic()
            # Wake the batcher only when it waits for a first row or its batch is full:
            # within the window it sleeps until the deadline (a wake-up per request
            # was a GIL hand-off per request between the event loop and this thread).
            if len(self._items) == 1 or self._queued >= self.engine.batch_sizes[-1]:
                self._cv.notify()
        return fut

    def _take(self) -> list[tuple[list[FlightRow], asyncio.Future, Any]] | None:
        full = self.engine.batch_sizes[-1]
        with self._cv:
            while not self._items and not self._stop:
                self._cv.wait()
            if self._stop:
                return None
            # A batch closes when the requests stop coming (none for gap_s: a burst of
            # concurrent requests has all arrived), at the latest window_s after it
            # opened, or when it fills the largest batch size.
            deadline = time.monotonic() + self.window_s
            while self._queued < full:
                left = min(deadline, self._last_s + self.gap_s) - time.monotonic()
                if left <= 0:
                    break
                self._cv.wait(left)
            items, self._items = self._items, []
            self._queued = 0
        return items

    @staticmethod
    def _deliver(done: list[tuple[asyncio.Future, Any, BaseException | None]]) -> None:
        for fut, result, exc in done:
            if fut.done():
                continue
            if exc is not None:
                fut.set_exception(exc)
            else:
                fut.set_result(result)

    def _loop(self) -> None:
        while (items := self._take()) is not None:
            live = [it for it in items if not it[1].done()]
            flat = [r for rows, _, _ in live for r in rows]
            per_loop: dict[Any, list] = {}
            try:
                outs = self._run(flat)
            except Exception as exc:  # reported to every waiting request
                log.exception("batch failed")
                for _, f, lp in live:
                    per_loop.setdefault(lp, []).append((f, None, exc))
            else:
                k = 0
                for rows, f, lp in live:
                    per_loop.setdefault(lp, []).append((f, outs[k : k + len(rows)], None))
                    k += len(rows)
                self.batches += 1
                self.rows += len(flat)
            for lp, done in per_loop.items():
                try:
                    lp.call_soon_threadsafe(self._deliver, done)
                except RuntimeError:  # that loop has closed
                    pass
            with self._cv:
                self._pending -= sum(len(r) for r, _, _ in items)

    def _run(self, flat: list[FlightRow]) -> list[FlightOut]:
        """Fly rows, each on the engine it was checked against (``row.engine``: the
        winds of its request, kept across a swap of the server's winds)."""
        groups: dict[int, tuple[BatchEngine, list[int]]] = {}
        for i, r in enumerate(flat):
            eng = r.engine if r.engine is not None else self.engine
            groups.setdefault(id(eng), (eng, []))[1].append(i)
        outs: list[Any] = [None] * len(flat)
        for eng, idx in groups.values():
            for i, o in zip(idx, eng.run([flat[i] for i in idx]), strict=True):
                outs[i] = o
        return outs

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._thread.join(timeout=30)
