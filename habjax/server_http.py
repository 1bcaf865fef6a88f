"""uvicorn's HTTP protocol with habjax serve's connection limits (issue 9 item 12).

uvicorn alone holds a connection that never sends a complete request head, or whose
body stops arriving, forever; :class:`IdleClosingProtocol` closes it after the idle
timeout, and :func:`uvicorn_kwargs` gives the settings :mod:`habjax.server` runs under.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["uvicorn_kwargs"]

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
