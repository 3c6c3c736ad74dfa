"""Subscribers: updates and boundary events for chosen streams, with sequence-gap detection and catch-up.

    with Subscriber("tcp://127.0.0.1:5556", streams=["rig-1"], control="tcp://127.0.0.1:5557") as sub:
        sub.wait_ready()                  # the subscription is live (a daemon heartbeat arrived)
        snap = sub.catch_up("rig-1")      # current probabilities + recent events, for a late joiner
        for msg in sub:                   # Update, Boundary, StreamOpened, StreamClosed (and SequenceGap)
            ...

Every published message carries its stream's incarnation (which opening of the stream id) and sequence number
(counted within the incarnation). A jump means messages were lost (the PUB high-water mark dropped them for a
slow reader, or we joined late): it is counted in `gaps` and, with report_gaps=True, yielded as a SequenceGap.
A stream closed and opened again (even with other dims, even by another daemon) is a new, higher incarnation:
the subscriber follows it, counting its sequence numbers afresh (its first message should have seq 0), and drops
any late message of an incarnation older than the one it follows. catch_up() is the ZeroMQ Guide's Clone
pattern: subscribe first, then take a snapshot; published messages of the snapshot's incarnation with
seq <= snapshot.seq are already in it, and those of older incarnations are over: both are skipped.
The topic is the stream id; ZeroMQ filters by prefix, so frames of other streams with a longer id ("rig-10"
for "rig-1") are dropped here by exact comparison.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import zmq
import zmq.asyncio

from actseg.protocol import DAEMON_TOPIC, PUBLISH, DaemonHeartbeat, ProtocolError, decode
from actseg.client.control import AsyncControlClient, ControlClient
from actseg.client.connection import ConnectionWatch, uses_curve


@dataclass(frozen=True)
class SequenceGap:
    stream: str
    expected: int      # the seq that should have come next
    received: int      # the seq that came
    incarnation: int | None = None   # the incarnation both belong to

    TYPE = "gap"

    @property
    def lost(self) -> int:
        return self.received - self.expected


class SequenceTracker:
    """Per-stream incarnation and expected sequence number (shared by the sync and async subscribers)."""

    def __init__(self):
        self.incarnation: dict[str, int] = {}   # the incarnation followed
        self.expected: dict[str, int] = {}
        self.gaps: list[SequenceGap] = []
        self.stale = 0                       # messages already covered by a snapshot, or of an older incarnation
        self.incarnations = 0                # times a stream's new incarnation was followed

    def check(self, stream: str, incarnation: int, seq: int):
        """'ok', 'stale' (skip it) or a SequenceGap (deliver the message after reporting it)."""
        current = self.incarnation.get(stream)
        if current is not None and incarnation != current:
            if incarnation < current:            # a late message of an incarnation that is over
                self.stale += 1
                return "stale"
            self.incarnations += 1               # re-opened: its sequence numbers start again at 0
            self.expected[stream] = 0
        self.incarnation[stream] = incarnation
        exp = self.expected.get(stream)
        if exp is not None and seq < exp:
            self.stale += 1
            return "stale"
        self.expected[stream] = seq + 1
        if exp is not None and seq > exp:
            gap = SequenceGap(stream, exp, seq, incarnation)
            self.gaps.append(gap)
            del self.gaps[:-1000]
            return gap
        return "ok"

    def covered_by(self, stream: str, incarnation: int, seq: int) -> bool:
        """A snapshot covers everything of `incarnation` up to seq (and everything of older incarnations).
        False when it is older than the incarnation already followed (the stream was re-opened since)."""
        current = self.incarnation.get(stream)
        if current is not None and incarnation < current:
            return False
        if current != incarnation:
            self.incarnation[stream], self.expected[stream] = incarnation, seq + 1
        else:
            self.expected[stream] = max(self.expected.get(stream, 0), seq + 1)
        return True

    def covers(self, msg, snap) -> bool:
        """Whether a message received before the snapshot `snap` is already in it, or of an older incarnation."""
        if getattr(msg, "stream", None) != snap.stream:
            return False
        incarnation = getattr(msg, "incarnation", None)
        if incarnation is None:
            return False
        if isinstance(msg, SequenceGap):
            return incarnation < snap.incarnation
        return incarnation < snap.incarnation or (incarnation == snap.incarnation and msg.seq <= snap.seq)


_NOBLOCK, _POLLIN = zmq.NOBLOCK, zmq.POLLIN
_DRAIN_MAX = 4096               # messages taken per wake-up before the caller gets the first one


def recv_parts(sock: zmq.Socket, flags: int = 0) -> list[bytes]:
    """sock.recv_multipart(flags), cheaper for the publisher's two-part messages (topic, payload).

    pyzmq's recv_multipart asks ZMQ_RCVMORE with getsockopt after every part, about 1 us a call (the option is
    looked up in an enum); a Frame knows it for free. Parts after the second are rare (not ours) and go the
    ordinary way. The remaining parts of a message are already queued, so `flags` (NOBLOCK) applies to the first."""
    first = sock.recv(flags, copy=False)
    if not first.more:
        return [first.bytes]
    second = sock.recv(flags, copy=False)
    if not second.more:
        return [first.bytes, second.bytes]
    return [first.bytes, second.bytes, *sock.recv_multipart(flags)]


def _drain(sock: zmq.Socket, pollset: list, accept, pending: deque) -> None:
    """Take what is queued (up to _DRAIN_MAX) without waiting. A zero-timeout poll says when the queue is empty:
    a NOBLOCK receive would raise zmq.Again instead, which costs ~4x more than the poll."""
    for _ in range(_DRAIN_MAX):
        if not zmq.zmq_poll(pollset, 0):
            return
        try:
            parts = recv_parts(sock, _NOBLOCK)
        except zmq.Again:
            return
        accept(parts, pending)


def _configure(sock, streams, rcvhwm: int) -> set[bytes] | None:
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RCVHWM, rcvhwm)
    if streams is None:
        sock.setsockopt(zmq.SUBSCRIBE, b"")
        return None
    topics = {s.encode() for s in streams}
    for t in topics | {DAEMON_TOPIC}:
        sock.setsockopt(zmq.SUBSCRIBE, t)
    return topics


class _Base:
    def _accept(self, frames, pending: deque) -> None:
        """Decode one multipart message and queue what it delivers on `pending` (nothing to skip it)."""
        if len(frames) != 2:
            self.bad_messages += 1
            return
        topic, payload = frames
        try:
            msg = decode(payload, PUBLISH)
        except ProtocolError:
            self.bad_messages += 1
            return
        if isinstance(msg, DaemonHeartbeat):
            self.last_heartbeat = msg
            self.ready = True
            if self.include_heartbeats:
                pending.append(msg)
            return
        if topic != msg.stream.encode() or (self.topics is not None and topic not in self.topics):
            return
        verdict = self.tracker.check(msg.stream, msg.incarnation, msg.seq)
        if verdict == "stale":
            return
        if type(verdict) is SequenceGap and self.report_gaps:
            pending.append(verdict)
        pending.append(msg)

    @property
    def gaps(self) -> list[SequenceGap]:
        return self.tracker.gaps


class Subscriber(_Base):
    def __init__(self, endpoint: str, streams=None, *, control: str | None = None,
                 context: zmq.Context | None = None, rcvhwm: int = 100_000, report_gaps: bool = False,
                 include_heartbeats: bool = False):
        self.endpoint, self.control_endpoint = endpoint, control
        self.report_gaps, self.include_heartbeats = report_gaps, include_heartbeats
        self._own_ctx = context is None
        self.ctx = context or zmq.Context()
        self.sock = self.ctx.socket(zmq.SUB)
        self.topics = _configure(self.sock, streams, rcvhwm)
        self._watch = ConnectionWatch(self.sock)     # until ready: why no heartbeat comes (refused key, ...)
        self.sock.connect(endpoint)
        self._pollin = [(self.sock, _POLLIN)]    # for zmq_poll: Socket.poll builds a Poller per call
        self.tracker = SequenceTracker()
        self._pending: deque = deque()
        self.bad_messages = 0
        self.ready = False
        self.last_heartbeat = None
        self._control = None

    def recv(self, timeout: float | None = None):
        """The next message (Update, Boundary, StreamOpened, StreamClosed, SequenceGap), or None on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._pending:
            if deadline is None:
                zmq.zmq_poll(self._pollin, -1)
            else:
                left = deadline - time.monotonic()
                if left <= 0 or not zmq.zmq_poll(self._pollin, max(1, int(left * 1000))):
                    return None
            _drain(self.sock, self._pollin, self._accept, self._pending)
        return self._pending.popleft()

    def __iter__(self):
        while True:
            yield self.recv()

    def wait_ready(self, timeout: float = 10.0) -> bool:
        """Wait until a daemon heartbeat arrives: from then on nothing published is missed (slow joiner)."""
        deadline = time.monotonic() + timeout
        while not self.ready and time.monotonic() < deadline:
            if self.sock.poll(timeout=50, flags=zmq.POLLIN):
                try:
                    self._accept(recv_parts(self.sock, zmq.NOBLOCK), self._pending)
                except zmq.Again:
                    pass
        if self.ready and self._watch is not None:
            self._watch.close()
            self._watch = None
        return self.ready

    def not_ready_reason(self, waited: float) -> str:
        """Why no daemon heartbeat came in `waited` seconds, from the connection's handshake events: nothing
        listens, the daemon refused this Curve key (ZAP status 400), the security mechanisms differ, the server
        key is wrong, or the handshake worked and still nothing came (see actseg.client.connection)."""
        if self.ready:
            return f"{self.endpoint} is live"
        if self._watch is None:
            return f"no daemon heartbeat from {self.endpoint} within {waited:g} s"
        return self._watch.explain(self.endpoint, waited, uses_curve(self.sock), wants="publish")

    def _control_client(self) -> ControlClient:
        if self.control_endpoint is None:
            raise ValueError("catch-up needs the daemon's control endpoint (control=...)")
        if self._control is None:
            self._control = ControlClient(self.control_endpoint, context=self.ctx)
        return self._control

    def snapshot(self, stream: str):
        return self._control_client().snapshot(stream)

    def catch_up(self, stream: str):
        """Snapshot `stream` and skip published messages it already covers (Clone pattern). A snapshot older
        than the incarnation already followed (the stream was re-opened meanwhile) changes nothing."""
        snap = self.snapshot(stream)
        if self.tracker.covered_by(stream, snap.incarnation, snap.seq):
            self._pending = deque(m for m in self._pending if not self.tracker.covers(m, snap))
        return snap

    def close(self) -> None:
        if self._control is not None:
            self._control.close()
        if self._watch is not None:
            self._watch.close()
            self._watch = None
        self.sock.close(linger=0)
        if self._own_ctx:
            self.ctx.term()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class AsyncSubscriber(_Base):
    """`async for msg in AsyncSubscriber(...)`: the same as Subscriber for asyncio."""

    def __init__(self, endpoint: str, streams=None, *, control: str | None = None,
                 context: zmq.asyncio.Context | None = None, rcvhwm: int = 100_000, report_gaps: bool = False,
                 include_heartbeats: bool = False):
        self.endpoint, self.control_endpoint = endpoint, control
        self.report_gaps, self.include_heartbeats = report_gaps, include_heartbeats
        self._own_ctx = context is None
        self.ctx = context or zmq.asyncio.Context()
        self.sock = self.ctx.socket(zmq.SUB)
        self.topics = _configure(self.sock, streams, rcvhwm)
        self.sock.connect(endpoint)
        self._raw = zmq.Socket.shadow(self.sock.underlying)
        self._pollin = [(self._raw, _POLLIN)]
        self.tracker = SequenceTracker()
        self._pending: deque = deque()
        self.bad_messages = 0
        self.ready = False
        self.last_heartbeat = None
        self._control = None

    def _drain(self) -> None:
        _drain(self._raw, self._pollin, self._accept, self._pending)

    async def recv(self, timeout: float | None = None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._pending:
            self._drain()
            if self._pending:
                break
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return None
            await self.sock.poll(timeout=None if left is None else max(1, int(left * 1000)), flags=zmq.POLLIN)
        return self._pending.popleft()

    def __aiter__(self):
        return self

    async def __anext__(self):
        return await self.recv()

    async def wait_ready(self, timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while not self.ready and time.monotonic() < deadline:
            self._drain()
            if not self.ready:
                await self.sock.poll(timeout=50, flags=zmq.POLLIN)
        return self.ready

    async def snapshot(self, stream: str):
        if self.control_endpoint is None:
            raise ValueError("catch-up needs the daemon's control endpoint (control=...)")
        if self._control is None:
            self._control = AsyncControlClient(self.control_endpoint, context=self.ctx)
        return await self._control.snapshot(stream)

    async def catch_up(self, stream: str):
        snap = await self.snapshot(stream)
        if self.tracker.covered_by(stream, snap.incarnation, snap.seq):
            self._pending = deque(m for m in self._pending if not self.tracker.covers(m, snap))
        return snap

    def close(self) -> None:
        if self._control is not None:
            self._control.close()
        self.sock.close(linger=0)
        if self._own_ctx:
            self.ctx.term()
