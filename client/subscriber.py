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

Many daemons. Given a shard set (a ShardSet or its text form with several shards, protocol/SPEC.md "Shards")
instead of one publish endpoint, the subscriber has one SUB per shard, on its publish endpoint, and one view of
every stream of every shard: sequence and incarnation tracking stays per stream (a stream is on one shard at a
time), `shard_of[stream]` is the shard its messages came from, catch_up() snapshots a stream from that shard
(or, for a stream not heard from yet, from the shard that lists it), and it is ready once every shard's daemon
heartbeat has arrived. The control endpoints are the shard set's own. `shard_heartbeats[i]` is shard i's latest
daemon heartbeat: t - uptime, when that daemon started, moves on when it restarted (and the subscription is back).
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import zmq
import zmq.asyncio

from actseg.protocol import DAEMON_TOPIC, PUBLISH, DaemonHeartbeat, ErrorCode, ProtocolError, decode
from actseg.client.control import AsyncControlClient, ControlClient
from actseg.client.connection import ConnectionWatch, uses_curve
from actseg.client.errors import DaemonError
from actseg.client.shard_target import shard_set_or_none
from actseg.client.sharded_control import AsyncShardedControlClient, ShardedControlClient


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
    def _setup(self, endpoint, control, streams, context, context_type, rcvhwm, report_gaps, include_heartbeats):
        """The SUB sockets (one per shard; one for a plain publish endpoint), connected, and the empty state."""
        self.shards = shard_set_or_none(endpoint)
        if self.shards is not None and control is not None:
            raise ValueError("a shard set names its shards' control endpoints: leave control= out")
        self.endpoints = [endpoint] if self.shards is None else [s.publish for s in self.shards]
        self.endpoint = endpoint if self.shards is None else self.shards.to_text()
        self.control_endpoint = control
        self.report_gaps, self.include_heartbeats = report_gaps, include_heartbeats
        self._own_ctx = context is None
        self.ctx = context or context_type()
        self.socks, self._watches = [], []
        for ep in self.endpoints:
            sock = self.ctx.socket(zmq.SUB)
            self.topics = _configure(sock, streams, rcvhwm)
            if context_type is zmq.Context:     # until ready: why no heartbeat comes (refused key, ...)
                self._watches.append(ConnectionWatch(sock))
            sock.connect(ep)
            self.socks.append(sock)
        self.sock = self.socks[0]
        self.tracker = SequenceTracker()
        self._pending: deque = deque()
        self.bad_messages = 0
        self.ready = False
        self.heard: set[int] = set()             # the shards whose daemon heartbeat has arrived
        self.shard_heartbeats: dict = {}         # shard -> its latest daemon heartbeat
        self.shard_of: dict[str, int] = {}       # stream -> the shard its latest message came from
        self.last_heartbeat = None
        self._control = None

    def _acceptor(self, shard: int):
        """`_accept` for the messages of one shard's socket."""
        if len(self.socks) == 1:
            return self._accept
        return lambda frames, pending: self._accept(frames, pending, shard)

    def _accept(self, frames, pending: deque, shard: int = 0) -> None:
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
            self.last_heartbeat = self.shard_heartbeats[shard] = msg
            self.heard.add(shard)
            self.ready = len(self.heard) == len(self.socks)
            if self.include_heartbeats:
                pending.append(msg)
            return
        if topic != msg.stream.encode() or (self.topics is not None and topic not in self.topics):
            return
        if self.shards is not None:
            self.shard_of[msg.stream] = shard
        verdict = self.tracker.check(msg.stream, msg.incarnation, msg.seq)
        if verdict == "stale":
            return
        if type(verdict) is SequenceGap and self.report_gaps:
            pending.append(verdict)
        pending.append(msg)

    @property
    def gaps(self) -> list[SequenceGap]:
        return self.tracker.gaps

    def _skip_covered(self, stream: str, snap) -> None:
        if self.tracker.covered_by(stream, snap.incarnation, snap.seq):
            self._pending = deque(m for m in self._pending if not self.tracker.covers(m, snap))

    def _missing_shards(self) -> list[int]:
        return [i for i in range(len(self.socks)) if i not in self.heard]

    def _close_sockets(self) -> None:
        if self._control is not None:
            self._control.close()
        for watch in self._watches:
            watch.close()
        self._watches = []
        for sock in self.socks:
            sock.close(linger=0)
        if self._own_ctx:
            self.ctx.term()


class Subscriber(_Base):
    def __init__(self, endpoint, streams=None, *, control: str | None = None,
                 context: zmq.Context | None = None, rcvhwm: int = 100_000, report_gaps: bool = False,
                 include_heartbeats: bool = False):
        self._setup(endpoint, control, streams, context, zmq.Context, rcvhwm, report_gaps, include_heartbeats)
        # for zmq_poll (Socket.poll builds a Poller per call): all sockets, then each one's own
        self._pollin = [(sock, _POLLIN) for sock in self.socks]
        self._drains = [(sock, [(sock, _POLLIN)], self._acceptor(i)) for i, sock in enumerate(self.socks)]

    def _drain_all(self) -> None:
        for sock, pollset, accept in self._drains:
            _drain(sock, pollset, accept, self._pending)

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
            self._drain_all()
        return self._pending.popleft()

    def __iter__(self):
        while True:
            yield self.recv()

    def wait_ready(self, timeout: float = 10.0) -> bool:
        """Wait until a daemon heartbeat arrives (from every shard): from then on nothing published is missed
        (slow joiner). Messages that come meanwhile are kept for recv()."""
        deadline = time.monotonic() + timeout
        while not self.ready and time.monotonic() < deadline:
            if zmq.zmq_poll(self._pollin, 50):
                self._drain_all()
        if self.ready:
            for watch in self._watches:
                watch.close()
            self._watches = []
        return self.ready

    def not_ready_reason(self, waited: float) -> str:
        """Why no daemon heartbeat came in `waited` seconds, from the connection's handshake events: nothing
        listens, the daemon refused this Curve key (ZAP status 400), the security mechanisms differ, the server
        key is wrong, or the handshake worked and still nothing came (see actseg.client.connection). With a
        shard set: the same for each shard not heard from, named by its index."""
        if self.ready:
            return f"{self.endpoint} is live"
        reasons = []
        for i in self._missing_shards():
            ep = self.endpoints[i]
            if not self._watches:
                why = f"no daemon heartbeat from {ep} within {waited:g} s"
            else:
                why = self._watches[i].explain(ep, waited, uses_curve(self.socks[i]), wants="publish")
            reasons.append(why if self.shards is None else f"shard {i}: {why}")
        return "; ".join(reasons)

    def _control_client(self):
        if self._control is None:
            if self.shards is not None:
                self._control = ShardedControlClient(self.shards, context=self.ctx)
            elif self.control_endpoint is None:
                raise ValueError("catch-up needs the daemon's control endpoint (control=...)")
            else:
                self._control = ControlClient(self.control_endpoint, context=self.ctx)
        return self._control

    def snapshot(self, stream: str):
        """The stream's snapshot from its daemon (with a shard set: the shard its messages come from, else the
        one that lists it)."""
        control = self._control_client()
        shard = self.shard_of.get(stream)
        if self.shards is None or shard is None:
            return control.snapshot(stream)
        try:
            return control.clients[shard].snapshot(stream)
        except DaemonError as exc:
            if exc.code != ErrorCode.UNKNOWN_STREAM:
                raise
            return control.snapshot(stream)     # closed there since, perhaps open on another shard now

    def catch_up(self, stream: str):
        """Snapshot `stream` and skip published messages it already covers (Clone pattern). A snapshot older
        than the incarnation already followed (the stream was re-opened meanwhile) changes nothing."""
        snap = self.snapshot(stream)
        self._skip_covered(stream, snap)
        return snap

    def close(self) -> None:
        self._close_sockets()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class AsyncSubscriber(_Base):
    """`async for msg in AsyncSubscriber(...)`: the same as Subscriber for asyncio."""

    def __init__(self, endpoint, streams=None, *, control: str | None = None,
                 context: zmq.asyncio.Context | None = None, rcvhwm: int = 100_000, report_gaps: bool = False,
                 include_heartbeats: bool = False):
        self._setup(endpoint, control, streams, context, zmq.asyncio.Context, rcvhwm, report_gaps,
                    include_heartbeats)
        raws = [zmq.Socket.shadow(sock.underlying) for sock in self.socks]   # NOBLOCK drains without futures
        self._drains = [(raw, [(raw, _POLLIN)], self._acceptor(i)) for i, raw in enumerate(raws)]
        self._poller = None
        if len(self.socks) > 1:
            self._poller = zmq.asyncio.Poller()
            for sock in self.socks:
                self._poller.register(sock, zmq.POLLIN)

    def _drain(self) -> None:
        for raw, pollset, accept in self._drains:
            _drain(raw, pollset, accept, self._pending)

    async def _poll(self, timeout_ms: int | None) -> None:
        """Wait until a socket has something (or the timeout passes)."""
        if self._poller is None:
            await self.sock.poll(timeout=timeout_ms, flags=zmq.POLLIN)
        else:
            await self._poller.poll(timeout_ms)

    async def recv(self, timeout: float | None = None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._pending:
            self._drain()
            if self._pending:
                break
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return None
            await self._poll(None if left is None else max(1, int(left * 1000)))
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
                await self._poll(50)
        return self.ready

    async def snapshot(self, stream: str):
        if self._control is None:
            if self.shards is not None:
                self._control = AsyncShardedControlClient(self.shards, context=self.ctx)
            elif self.control_endpoint is None:
                raise ValueError("catch-up needs the daemon's control endpoint (control=...)")
            else:
                self._control = AsyncControlClient(self.control_endpoint, context=self.ctx)
        shard = self.shard_of.get(stream)
        if self.shards is None or shard is None:
            return await self._control.snapshot(stream)
        try:
            return await self._control.clients[shard].snapshot(stream)
        except DaemonError as exc:
            if exc.code != ErrorCode.UNKNOWN_STREAM:
                raise
            return await self._control.snapshot(stream)

    async def catch_up(self, stream: str):
        snap = await self.snapshot(stream)
        self._skip_covered(stream, snap)
        return snap

    def close(self) -> None:
        self._close_sockets()
