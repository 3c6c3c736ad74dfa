"""Rig clients: open a stream on the daemon, send frames or batches, get refusals back as exceptions.

    with RigPublisher("tcp://127.0.0.1:5555") as rig:
        rig.open("rig-1", dims=30, dt=1/120, lag=30)
        for x in frames:                      # x: (30,) joint angles in radians
            rig.send("rig-1", x)              # or rig.send_batch("rig-1", X) with X (n, 30)
        rig.close_stream("rig-1")             # waits for every frame to be acknowledged, then closes

Errors about frames arrive asynchronously (the daemon answers while we keep sending): they are raised as
DaemonError from the next call. `open`/`close_stream`/`flush` wait for the daemon and raise DaemonTimeout when
it does not answer. AsyncRigPublisher is the same API with `await`.

Many daemons. Given a shard set (a ShardSet or its text form, "tcp://a:5555,tcp://b:5555") instead of one
endpoint, the rig keeps one DEALER per shard, made when a stream first opens there, and sends each stream to its
shard (protocol/SPEC.md, "Shards"): at `open` of a stream it does not hold, it first asks every shard's control
socket which streams are open, and goes where the stream already is; only a stream open nowhere goes to its
hashed shard. A shard that does not answer raises ShardUnavailable naming it (if the stream could be there),
rather than risk a second copy of the stream. A stream stays on its shard until it closes. One endpoint, or a
one-shard set, is one daemon: no control round trip.
"""
from __future__ import annotations

import time

import zmq
import zmq.asyncio

from actseg.protocol import StreamSettings
from actseg.client.errors import DaemonError, DaemonTimeout
from actseg.client.rig_core import RigCore, requested_settings
from actseg.client.shard_target import shard_set_or_none
from actseg.client.sharded_control import AsyncShardedControlClient, ShardedControlClient

DEFAULT_TIMEOUT = 10.0
POKE_INTERVAL = 0.2     # seconds between ack requests while waiting for acknowledgements
# Messages from this size on are sent without copying (pyzmq hands the bytes to libzmq and releases them from a
# background thread when sent); smaller ones are copied, which is cheaper than that hand-over.
ZERO_COPY_MIN_BYTES = 65536


def _configure(sock, linger_ms: int, sndhwm: int, identity: bytes | None, timeout: float) -> None:
    sock.setsockopt(zmq.LINGER, linger_ms)
    # a send blocks only while the queue to the daemon is full (it is down or overloaded): not forever
    sock.setsockopt(zmq.SNDTIMEO, max(1, int(timeout * 1000)))
    sock.setsockopt(zmq.SNDHWM, sndhwm)
    sock.setsockopt(zmq.RCVHWM, 0)      # replies are small; never drop an ack or an error
    if identity:
        sock.setsockopt(zmq.IDENTITY, identity)


def _drain_replies(pollset: list, core: RigCore) -> None:
    """Hand every queued reply (of every shard's socket) to the core, without waiting. Runs before every send, and
    there is usually no reply: a zero-timeout poll says so in ~1 us, where a NOBLOCK receive raising zmq.Again
    costs ~4 us."""
    while True:
        ready = zmq.zmq_poll(pollset, 0)
        if not ready:
            return
        for sock, _event in ready:
            try:
                payload = sock.recv(zmq.NOBLOCK)
            except zmq.Again:
                continue
            core.on_reply(payload)


class _RigBase:
    """What the sync and asyncio rigs share: the sockets (one per shard, made on first use), which stream is on
    which shard, and the parts without I/O."""

    def _connect(self, target, context, context_type, timeout, max_unacked, linger_ms, sndhwm, identity):
        self.shards = shard_set_or_none(target)       # None: one daemon's ingest endpoint
        self.endpoints = [target] if self.shards is None else [s.ingest for s in self.shards]
        self.endpoint = target if self.shards is None else self.shards.to_text()
        self.timeout = timeout
        self.core = RigCore(max_unacked)
        self._own_ctx = context is None
        self.ctx = context or context_type()
        self._options = (linger_ms, sndhwm, identity)
        self.socks: dict[int, zmq.Socket] = {}
        self._pollin: list = []          # (socket, POLLIN) of every shard's socket, for zmq_poll
        self.shard_of: dict[str, int] = {}          # stream -> the shard it is open on
        self._locator = None                          # the sharded control client, made at the first look-up
        if len(self.endpoints) == 1:                  # one daemon: connect now, as a rig always has
            self._socket(0)

    def _socket(self, shard: int) -> zmq.Socket:
        sock = self.socks.get(shard)
        if sock is None:
            sock = self.socks[shard] = self.ctx.socket(zmq.DEALER)
            _configure(sock, *self._options, self.timeout)
            sock.connect(self.endpoints[shard])
            self._pollin.append((self._pollable(sock), zmq.POLLIN))
        return sock

    def _pollable(self, sock):
        return sock

    @property
    def sock(self) -> zmq.Socket:
        """The socket of a rig with one daemon (a sharded rig has `socks`, one per shard)."""
        return self.socks[0]

    def _where(self, shard: int) -> str:
        """The daemon a message names: its endpoint, and its index in a shard set."""
        if self.shards is None:
            return f"the daemon at {self.endpoints[0]}"
        return f"shard {shard} at {self.endpoints[shard]}"

    def _hashed(self, stream: str) -> int | None:
        """The shard of a stream without asking anyone, or None when the shards must be asked: a stream held
        here stays where it is; one daemon is the only place."""
        if stream in self.shard_of:
            return self.shard_of[stream]
        if len(self.endpoints) == 1:
            return 0
        return None

    def _forget_failed_open(self, stream: str, known: bool) -> None:
        """An open that failed leaves nothing behind, unless it was a re-open of a stream held here."""
        if not known:
            self.core.streams.pop(stream, None)
            self.shard_of.pop(stream, None)

    def _placed(self, stream: str, location) -> int:
        shard = location.shard(len(self.shards), self.shards.grown_from)
        return self.shards.shard_for(stream) if shard is None else shard

    def unacked_frames(self, stream: str) -> int:
        return self.core.streams[stream].unacked_frames

    @property
    def warnings(self) -> list:
        return self.core.warnings

    def close(self) -> None:
        if self._locator is not None:
            self._locator.close()
        for sock in self.socks.values():
            if not sock.closed:
                sock.close()
        if self._own_ctx:
            self.ctx.term()


class RigPublisher(_RigBase):
    def __init__(self, endpoint, *, context: zmq.Context | None = None, timeout: float = DEFAULT_TIMEOUT,
                 max_unacked: int = 100_000, linger_ms: int = 2000, sndhwm: int = 10_000,
                 identity: bytes | None = None):
        self._connect(endpoint, context, zmq.Context, timeout, max_unacked, linger_ms, sndhwm, identity)

    # -- I/O helpers ---------------------------------------------------------------------------------------
    def _send(self, stream: str | None, data: bytes) -> None:
        self._send_to(self.shard_of.get(stream, 0), data)

    def _send_to(self, shard: int, data: bytes) -> None:
        try:
            self._socket(shard).send(data, copy=len(data) < ZERO_COPY_MIN_BYTES)
        except zmq.Again:
            raise DaemonTimeout(f"{self._where(shard)} takes no more messages (down or overloaded) "
                                f"for {self.timeout:g} s") from None

    def _shard_for_open(self, stream: str, timeout: float | None) -> int:
        shard = self._hashed(stream)
        if shard is not None:
            return shard
        if self._locator is None:
            self._locator = ShardedControlClient(self.shards, context=self.ctx, timeout=self.timeout)
        return self._placed(stream, self._locator.locate(stream, timeout))

    def _resume(self, stream: str) -> None:
        """The daemon restarted from a checkpoint (RESUME_REQUIRED): re-open the stream and re-send what it
        lacks from our unacknowledged frames."""
        if self.core.take_resume(stream) is None:
            return
        st = self.core.streams[stream]
        self.core.take_answer("open", stream)
        self._send(stream, st.open_bytes)
        answer = self._wait(stream, lambda: self.core.take_answer("open", stream), "answer to a resuming open",
                            None)
        if isinstance(answer, DaemonError):
            raise answer
        self.core.check_resume(stream, answer)
        st.opened = answer
        self.resend_unacked(stream, answer.next_counter)

    def _drain(self) -> None:
        _drain_replies(self._pollin, self.core)

    def _wait(self, stream: str, ready, what: str, timeout: float | None, poke: bool = False):
        """Process replies until ready() returns something truthy; DaemonTimeout after `timeout` seconds.
        With `poke`, a heartbeat of `stream` asks the daemon for an ack now and every POKE_INTERVAL (the daemon
        throttles acks, so a rig that waits for one asks)."""
        poke = stream if poke else None
        sock = self._socket(self.shard_of.get(stream, 0))
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        next_poke = time.monotonic()
        while True:
            self._drain()
            if poke is not None:
                self._resume(poke)
            result = ready()
            if result:
                return result
            if poke is not None and time.monotonic() >= next_poke:
                self._send(poke, self.core.heartbeat_message(poke))
                next_poke = time.monotonic() + POKE_INTERVAL
            left = deadline - time.monotonic()
            if left <= 0:
                raise DaemonTimeout(f"no {what} from {self._where(self.shard_of.get(stream, 0))} within "
                                    f"{self.timeout if timeout is None else timeout:g} s")
            sock.poll(timeout=max(1, int(min(left, 0.1) * 1000)), flags=zmq.POLLIN)

    # -- API -----------------------------------------------------------------------------------------------
    def last_profile(self, stream: str):
        """The latest `stream_profile` for this stream: which settings it uses, preset or calibrated."""
        return self.core.last_profile(stream)

    def open(self, stream: str, dims: int | None = None, dt: float | None = None, channels=(), *,
             settings: StreamSettings | None = None, timeout: float | None = None, **changes):
        """Open (or resume) a stream; returns the daemon's `opened` (next_counter, resumed, seq). The settings
        are dims, dt, channels and keyword settings named as in `open` (protocol/settings.py; another name is a
        TypeError), or ``settings=StreamSettings(...)`` (keywords then change it). Settings left None take the
        daemon's defaults (protocol/SPEC.md, `open`): with no model setting the stream is analysed at about 30 Hz
        and calibrates itself; ``last_profile(stream)`` is the latest `stream_profile`."""
        s = requested_settings(dims, dt, channels, settings, **changes)
        data = self.core.open_message(stream, s)
        known = stream in self.core.streams     # a re-open (resume) must not lose what we hold on failure
        shard = self._shard_for_open(stream, timeout)
        self.core.register_open(stream, s.dims, s.first_counter, data)
        self.shard_of[stream] = shard
        self.core.take_answer("open", stream)
        try:
            self._send(stream, data)
            answer = self._wait(stream, lambda: self.core.take_answer("open", stream), "answer to open", timeout)
        except DaemonTimeout:
            self._forget_failed_open(stream, known)
            raise
        if isinstance(answer, DaemonError):
            self._forget_failed_open(stream, known)
            raise answer
        self.core.after_open(stream, answer)
        return answer

    def send(self, stream: str, x, ts: float | None = None) -> int:
        """One frame (L values); returns its counter."""
        return self.send_batch(stream, x, None if ts is None else [ts])

    def send_batch(self, stream: str, X, ts=None) -> int:
        """n frames (n, L) with n timestamps (default: now); returns the first counter."""
        self._drain()
        self._resume(stream)
        self.core.raise_pending()
        if self.core.needs_room(stream):
            self._wait(stream, lambda: not self.core.needs_room(stream) or self.core.pending_errors,
                       "acknowledgement", None, poke=True)
            self.core.raise_pending()
        data, counter, _ts, _X = self.core.frames_message(stream, X, ts)
        self._send(stream, data)
        return counter

    def heartbeat(self, stream: str | None = None) -> None:
        """A heartbeat of `stream` to its shard (with None: to every shard the rig has a socket to)."""
        message = self.core.heartbeat_message(stream)
        if stream is None and self.shards is not None:
            for shard in sorted(self.socks):
                self._send_to(shard, message)
        else:
            self._send(stream, message)
        self._drain()

    def flush(self, stream: str, timeout: float | None = None) -> None:
        """Wait until every frame sent on `stream` is acknowledged (or a refusal is raised)."""
        if self.core.streams[stream].frames_sent == 0:
            return
        self._wait(stream, lambda: self.core.all_acked(stream) or self.core.pending_errors, "acknowledgement",
                   timeout, poke=True)
        self.core.raise_pending()

    def resend_unacked(self, stream: str, from_counter: int | None = None) -> int:
        """Re-send every unacknowledged batch (e.g. after the daemon restarted); returns how many batches."""
        count = 0
        for data in self.core.resend_batches(stream, from_counter):
            self._send(stream, data)
            count += 1
        return count

    def close_stream(self, stream: str, timeout: float | None = None, flush: bool = True):
        """Flush, close the stream on the daemon, and return its `closed` (frames absorbed). With flush=False
        the close goes at once (the daemon still handles every frame sent before it first, in order)."""
        if flush:
            self.flush(stream, timeout)
        self.core.take_answer("close", stream)
        self._send(stream, self.core.close_message(stream))
        answer = self._wait(stream, lambda: self.core.take_answer("close", stream), "answer to close", timeout)
        self.core.streams.pop(stream, None)
        self.shard_of.pop(stream, None)
        if isinstance(answer, DaemonError):
            raise answer
        return answer

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class AsyncRigPublisher(_RigBase):
    """RigPublisher for asyncio: the same methods, as coroutines (send/send_batch too, since they may wait for
    acknowledgements when max_unacked is reached)."""

    def __init__(self, endpoint, *, context: zmq.asyncio.Context | None = None,
                 timeout: float = DEFAULT_TIMEOUT, max_unacked: int = 100_000, linger_ms: int = 2000,
                 sndhwm: int = 10_000, identity: bytes | None = None):
        self._raws: dict[int, zmq.Socket] = {}     # shadows: NOBLOCK sends and drains without a future each
        self._connect(endpoint, context, zmq.asyncio.Context, timeout, max_unacked, linger_ms, sndhwm, identity)

    def _pollable(self, sock):
        return zmq.Socket.shadow(sock.underlying)

    def _socket(self, shard: int) -> zmq.Socket:
        if shard not in self.socks:
            super()._socket(shard)
            self._raws[shard] = self._pollin[-1][0]
        return self.socks[shard]

    def _drain(self) -> None:
        _drain_replies(self._pollin, self.core)

    async def _shard_for_open(self, stream: str, timeout: float | None) -> int:
        shard = self._hashed(stream)
        if shard is not None:
            return shard
        if self._locator is None:
            self._locator = AsyncShardedControlClient(self.shards, context=self.ctx, timeout=self.timeout)
        return self._placed(stream, await self._locator.locate(stream, timeout))

    async def _wait(self, stream: str, ready, what: str, timeout: float | None, poke: bool = False):
        poke = stream if poke else None
        shard = self.shard_of.get(stream, 0)
        sock = self._socket(shard)
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        next_poke = time.monotonic()
        while True:
            self._drain()
            if poke is not None:
                await self._resume(poke)
            result = ready()
            if result:
                return result
            if poke is not None and time.monotonic() >= next_poke:
                await self._send(poke, self.core.heartbeat_message(poke))
                next_poke = time.monotonic() + POKE_INTERVAL
            left = deadline - time.monotonic()
            if left <= 0:
                raise DaemonTimeout(f"no {what} from {self._where(shard)}")
            await sock.poll(timeout=max(1, int(min(left, 0.1) * 1000)), flags=zmq.POLLIN)

    async def _send(self, stream: str | None, data: bytes) -> None:
        await self._send_to(self.shard_of.get(stream, 0), data)

    async def _send_to(self, shard: int, data: bytes) -> None:
        sock = self._socket(shard)
        try:
            self._raws[shard].send(data, zmq.NOBLOCK)
        except zmq.Again:                 # high-water mark reached: wait for the socket without blocking the loop
            if not await sock.poll(timeout=max(1, int(self.timeout * 1000)), flags=zmq.POLLOUT):
                raise DaemonTimeout(f"{self._where(shard)} takes no more messages") from None
            await sock.send(data)

    async def _resume(self, stream: str) -> None:
        if self.core.take_resume(stream) is None:
            return
        st = self.core.streams[stream]
        self.core.take_answer("open", stream)
        await self._send(stream, st.open_bytes)
        answer = await self._wait(stream, lambda: self.core.take_answer("open", stream), "answer to a resuming open",
                                  None)
        if isinstance(answer, DaemonError):
            raise answer
        self.core.check_resume(stream, answer)
        st.opened = answer
        await self.resend_unacked(stream, answer.next_counter)

    def last_profile(self, stream: str):
        """The latest `stream_profile` for this stream: which settings it uses, preset or calibrated."""
        return self.core.last_profile(stream)

    async def open(self, stream: str, dims: int | None = None, dt: float | None = None, channels=(), *,
                   settings: StreamSettings | None = None, timeout: float | None = None, **changes):
        s = requested_settings(dims, dt, channels, settings, **changes)
        data = self.core.open_message(stream, s)
        known = stream in self.core.streams
        shard = await self._shard_for_open(stream, timeout)
        self.core.register_open(stream, s.dims, s.first_counter, data)
        self.shard_of[stream] = shard
        self.core.take_answer("open", stream)
        try:
            await self._send(stream, data)
            answer = await self._wait(stream, lambda: self.core.take_answer("open", stream), "answer to open",
                                      timeout)
        except DaemonTimeout:
            self._forget_failed_open(stream, known)
            raise
        if isinstance(answer, DaemonError):
            self._forget_failed_open(stream, known)
            raise answer
        self.core.after_open(stream, answer)
        return answer

    async def send(self, stream: str, x, ts: float | None = None) -> int:
        return await self.send_batch(stream, x, None if ts is None else [ts])

    async def send_batch(self, stream: str, X, ts=None) -> int:
        self._drain()
        await self._resume(stream)
        self.core.raise_pending()
        if self.core.needs_room(stream):
            await self._wait(stream, lambda: not self.core.needs_room(stream) or self.core.pending_errors,
                             "acknowledgement", None, poke=True)
            self.core.raise_pending()
        data, counter, _ts, _X = self.core.frames_message(stream, X, ts)
        await self._send(stream, data)
        return counter

    async def heartbeat(self, stream: str | None = None) -> None:
        message = self.core.heartbeat_message(stream)
        if stream is None and self.shards is not None:
            for shard in sorted(self.socks):
                await self._send_to(shard, message)
        else:
            await self._send(stream, message)
        self._drain()

    async def flush(self, stream: str, timeout: float | None = None) -> None:
        if self.core.streams[stream].frames_sent == 0:
            return
        await self._wait(stream, lambda: self.core.all_acked(stream) or self.core.pending_errors,
                         "acknowledgement", timeout, poke=True)
        self.core.raise_pending()

    async def resend_unacked(self, stream: str, from_counter: int | None = None) -> int:
        count = 0
        for data in self.core.resend_batches(stream, from_counter):
            await self._send(stream, data)
            count += 1
        return count

    async def close_stream(self, stream: str, timeout: float | None = None):
        await self.flush(stream, timeout)
        self.core.take_answer("close", stream)
        await self._send(stream, self.core.close_message(stream))
        answer = await self._wait(stream, lambda: self.core.take_answer("close", stream), "answer to close",
                                  timeout)
        self.core.streams.pop(stream, None)
        self.shard_of.pop(stream, None)
        if isinstance(answer, DaemonError):
            raise answer
        return answer

    async def __aenter__(self):
        return self

    async def __aexit__(self, *exc):
        self.close()
