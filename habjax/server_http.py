"""uvicorn's HTTP protocol with habjax serve's connection limits (issue 9 item 12).

uvicorn alone holds a connection that never sends a complete request head, or whose
body stops arriving, forever; :class:`IdleClosingProtocol` closes it after the idle
timeout, and :func:`uvicorn_kwargs` gives the settings :mod:`habjax.server` runs under.
It also writes each response in one piece (:class:`CoalescingTransport`): uvicorn
writes the status line and headers, then the body, as two socket writes.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["uvicorn_kwargs", "CoalescingTransport"]


class CoalescingTransport:
    """An asyncio transport whose writes made in one event-loop step leave as one
    socket write, at the end of the step (or before a ``close``): a response's head and
    body, which uvicorn writes separately, become one segment and one wake-up of the
    client instead of two. On loopback under load the head's write cost the server's
    event loop 38 % of its time (py-spy, the engine-less server of
    ``benchmarks/server_ceiling.py``): each write wakes the client, which then takes
    the core while the loop's thread, holding the GIL, waits. Everything else is the
    wrapped transport's."""

    __slots__ = ("_transport", "_loop", "_pending")

    def __init__(self, transport: Any, loop: Any):
        self._transport = transport
        self._loop = loop
        self._pending: list[bytes] = []

    def write(self, data: bytes) -> None:
        if not self._pending:
            self._loop.call_soon(self._flush)
        self._pending.append(data)

    def writelines(self, lines: Any) -> None:
        for data in lines:
            self.write(data)

    def _flush(self) -> None:
        pending, self._pending = self._pending, []
        if pending and not self._transport.is_closing():
            self._transport.write(pending[0] if len(pending) == 1 else b"".join(pending))

    def close(self) -> None:
        self._flush()
        self._transport.close()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._transport, name)


_HttpTools: Any
try:
    from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol as _HttpTools
except ImportError:  # pragma: no cover - httptools is a dependency
    _HttpTools = None

if _HttpTools is not None:

    class IdleClosingProtocol(_HttpTools):  # type: ignore[misc, valid-type]
        """uvicorn's httptools protocol that also closes a connection which has not sent
        a complete request head within ``timeout_keep_alive`` seconds of opening or of
        its last response (uvicorn's own keep-alive timer is cancelled by any byte, and
        a new connection has none, so idle or slow senders were held forever), or whose
        request body stops arriving for that long (a ``Content-Length`` never sent held
        the connection and its handler forever). The app's own work is not timed here
        (the request budget is the server's)."""

        _head_timer: Any = None

        def _arm(self) -> None:
            self._disarm()
            self._head_timer = self.loop.call_later(self.timeout_keep_alive, self._expire)

        def _disarm(self) -> None:
            if self._head_timer is not None:
                self._head_timer.cancel()
                self._head_timer = None

        def _expire(self) -> None:
            if self.flow.read_paused:  # uvicorn paused reading: the app is behind, not us
                self._arm()
            elif not self.transport.is_closing():
                self.transport.close()

        def connection_made(self, transport: Any) -> None:  # type: ignore[override]
            super().connection_made(transport)
            # The flow control keeps the socket's own transport (pause/resume reading).
            self.transport = CoalescingTransport(transport, self.loop)  # type: ignore[assignment]
            self._arm()

        def on_headers_complete(self) -> None:
            super().on_headers_complete()
            self._arm()  # the body, if any, must keep coming

        def on_body(self, body: bytes) -> None:
            super().on_body(body)
            self._arm()

        def on_message_complete(self) -> None:
            self._disarm()
            super().on_message_complete()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing():
                self._arm()

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            super().connection_lost(exc)


def uvicorn_kwargs(idle_timeout_s: float = 10.0) -> dict[str, Any]:
    """uvicorn settings for habjax's connection limits: idle / half-sent connections and
    keep-alive connections closed after ``idle_timeout_s`` [s]."""
    return {
        "http": IdleClosingProtocol if _HttpTools is not None else "h11",
        "timeout_keep_alive": max(1, int(math.ceil(idle_timeout_s))),
        "lifespan": "on",
        "access_log": False,  # a line per request costs more than the request
    }
