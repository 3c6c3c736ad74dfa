"""Control client: status, list of streams, snapshot of a stream (for subscribers that join late), closing a
stream (an operator's close, for a stream whose rig is gone).

Uses a DEALER with an empty delimiter frame (the REQ envelope) rather than REQ itself, so that a timed-out
request does not leave the socket stuck in REQ's send/receive lock-step.
"""
from __future__ import annotations

import time

import zmq
import zmq.asyncio

from actseg.protocol import (CONTROL_REPLY, CloseStreamRequest, ErrorMessage, ListStreamsRequest, SnapshotRequest,
                             StatusRequest, decode, encode)
from actseg.client.errors import DaemonError, DaemonTimeout
from actseg.client.connection import ConnectionWatch, uses_curve


def _answer(payload: bytes):
    msg = decode(payload, CONTROL_REPLY)
    if isinstance(msg, ErrorMessage):
        raise DaemonError.from_message(msg)
    return msg


class _ControlBase:
    """What the sync and asyncio clients share: the DEALER, re-made after a timeout, and closing."""

    def __init__(self, endpoint: str, context, context_type, timeout: float):
        self.endpoint, self.timeout = endpoint, timeout
        self._own_ctx = context is None
        self.ctx = context or context_type()
        self.sock = None
        self._connect()

    def _connect(self) -> None:
        if getattr(self, "_watch", None) is not None:      # first: it unbinds the monitor from the live socket
            self._watch.close()
        if self.sock is not None:
            self.sock.close(linger=0)
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self._watch = None
        if not isinstance(self.sock, zmq.asyncio.Socket):     # sync: a timeout says why (connection.py)
            self._watch = ConnectionWatch(self.sock)
        self.sock.connect(self.endpoint)

    def _no_answer(self, what: str, wait: float) -> str:
        if self._watch is None:
            return f"no answer to {what} from {self.endpoint} within {wait:g} s"
        return self._watch.explain(self.endpoint, wait, uses_curve(self.sock), wants="control").replace(
            "no answer from", f"no answer to {what} from", 1)

    def close(self) -> None:
        if getattr(self, "_watch", None) is not None:
            self._watch.close()
            self._watch = None
        self.sock.close(linger=0)
        if self._own_ctx:
            self.ctx.term()


class ControlClient(_ControlBase):
    def __init__(self, endpoint: str, *, context: zmq.Context | None = None, timeout: float = 5.0):
        super().__init__(endpoint, context, zmq.Context, timeout)

    def request(self, msg, timeout: float | None = None):
        self.send(msg)
        wait = self.timeout if timeout is None else timeout
        return self.receive(msg, wait, time.monotonic() + wait)

    def send(self, msg) -> None:
        """The first half of `request`: a shard set's client sends to every shard before it waits for any."""
        self.sock.send_multipart([b"", encode(msg)])

    def receive(self, msg, wait: float, deadline: float):
        """The answer to `msg` sent by `send`, by `deadline` (DaemonTimeout after it, saying `wait` seconds);
        an answer already queued is taken even when the deadline has passed."""
        while True:
            left = deadline - time.monotonic()
            if not self.sock.poll(timeout=max(1, int(left * 1000)), flags=zmq.POLLIN):
                why = self._no_answer(msg.TYPE, wait)
                self._connect()    # a late answer must not be taken for the next request's
                raise DaemonTimeout(why)
            frames = self.sock.recv_multipart()
            if frames and frames[0] == b"":
                return _answer(frames[-1])

    def status(self, timeout: float | None = None):
        return self.request(StatusRequest(), timeout)

    def list_streams(self, timeout: float | None = None) -> list[dict]:
        return self.request(ListStreamsRequest(), timeout).streams

    def snapshot(self, stream: str, timeout: float | None = None):
        return self.request(SnapshotRequest(stream), timeout)

    def close_stream(self, stream: str, timeout: float | None = None):
        """Close the stream as its rig's close would (subscribers see stream_closed, reason
        "closed_by_control"); returns the daemon's `closed` (frames absorbed, next_counter)."""
        return self.request(CloseStreamRequest(stream), timeout)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class AsyncControlClient(_ControlBase):
    def __init__(self, endpoint: str, *, context: zmq.asyncio.Context | None = None, timeout: float = 5.0):
        super().__init__(endpoint, context, zmq.asyncio.Context, timeout)

    async def request(self, msg, timeout: float | None = None):
        await self.sock.send_multipart([b"", encode(msg)])
        wait = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + wait
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not await self.sock.poll(timeout=max(1, int(left * 1000)), flags=zmq.POLLIN):
                self._connect()
                raise DaemonTimeout(f"no answer to {msg.TYPE} from {self.endpoint} within {wait:g} s")
            frames = await self.sock.recv_multipart()
            if frames and frames[0] == b"":
                return _answer(frames[-1])

    async def status(self, timeout: float | None = None):
        return await self.request(StatusRequest(), timeout)

    async def list_streams(self, timeout: float | None = None) -> list[dict]:
        return (await self.request(ListStreamsRequest(), timeout)).streams

    async def snapshot(self, stream: str, timeout: float | None = None):
        return await self.request(SnapshotRequest(stream), timeout)

    async def close_stream(self, stream: str, timeout: float | None = None):
        return await self.request(CloseStreamRequest(stream), timeout)
