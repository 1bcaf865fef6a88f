"""The server's transport writes a response in one piece (:class:`habjax.server_http.
CoalescingTransport`), on a real socket pair and a real asyncio transport: writes made in
one event-loop step reach the peer together at the end of the step, in order; a close
sends what is pending first."""

from __future__ import annotations

import asyncio
import socket

from habjax.server_http import CoalescingTransport


def _recv_now(sock: socket.socket) -> bytes:
    try:
        return sock.recv(1 << 16)
    except BlockingIOError:
        return b""


def _run(steps) -> None:
    async def main() -> None:
        ours, peer = socket.socketpair()
        peer.setblocking(False)
        loop = asyncio.get_running_loop()
        transport, _ = await loop.connect_accepted_socket(asyncio.Protocol, ours)
        try:
            await steps(CoalescingTransport(transport, loop), peer)
        finally:
            transport.close()
            peer.close()

    asyncio.run(main())


def test_writes_of_one_step_leave_together_at_its_end():
    async def steps(t: CoalescingTransport, peer: socket.socket) -> None:
        t.write(b"HTTP/1.1 200 OK\r\ncontent-length: 4\r\n\r\n")
        t.write(b"body")
        assert _recv_now(peer) == b""  # nothing written yet: a plain transport sends now
        await asyncio.sleep(0.05)  # the step ended: one write of both
        assert _recv_now(peer) == b"HTTP/1.1 200 OK\r\ncontent-length: 4\r\n\r\nbody"
        t.writelines([b"a", b"b"])
        t.write(b"c")
        await asyncio.sleep(0.05)
        assert _recv_now(peer) == b"abc"
        assert t.is_closing() is False and t.get_extra_info("socket") is not None

    _run(steps)


def test_close_sends_what_is_pending_first():
    async def steps(t: CoalescingTransport, peer: socket.socket) -> None:
        t.write(b"last words")
        t.close()
        await asyncio.sleep(0.05)
        assert _recv_now(peer) == b"last words"
        assert t.is_closing()

    _run(steps)
