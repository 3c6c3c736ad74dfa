"""Control over a shard set: ask every shard at once, merge the answers, and say which shards did not answer.

    with ShardedControlClient("tcp://127.0.0.1:5555,tcp://127.0.0.1:5565,tcp://127.0.0.1:5575") as control:
        listed = control.list_streams()        # every shard's streams, each row with its "shard"
        for shard, why in listed.missing.items():
            print(f"shard {shard} did not answer: {why}")
        control.close_stream("rig-1")           # goes to the shard that holds rig-1

One shard down must not hide the others, so `status` and `list_streams` never raise for a shard that does not
answer (or refuses: OVERLOADED): its index goes into `missing` with the reason, and the merged result covers the
rest. `snapshot` and `close_stream` go to the shard that lists the stream; a stream listed nowhere is
UNKNOWN_STREAM only when every shard answered (otherwise ShardUnavailable: it may be on a missing one).

`locate` is the rule rigs use before they open a stream (protocol/SPEC.md, "Shards"): a stream open on a shard
stays there until it closes, whatever the hash of a grown set says.
"""
from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

import zmq
import zmq.asyncio

from actseg.protocol import ErrorCode, ListStreamsRequest, StatusRequest
from actseg.protocol.shards import candidate_shards
from actseg.client.control import AsyncControlClient, ControlClient
from actseg.client.shard_target import as_shard_set
from actseg.client.errors import DaemonError, DaemonTimeout, ShardConflict, ShardUnavailable

STATUS_TOTALS = ("streams", "frames_in", "errors", "engine_bytes", "engine_budget", "left_on_disk")


@dataclass(frozen=True)
class MergedStreams:
    """`list_streams` over a shard set: every answering shard's rows (each with "shard": its index), in shard
    order, and the shards that did not answer, with why."""
    streams: list
    missing: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ShardedStatus:
    """`status` over a shard set: each answering shard's StatusReply, the sums over them, and the missing ones."""
    shards: dict
    totals: dict
    missing: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Location:
    """Where a stream is open: `holders` lists the shards that list it; `missing` the shards that did not answer."""
    stream: str
    holders: tuple
    missing: dict

    def shard(self, count: int, grown_from: int | None = None) -> int | None:
        """The shard to use: the one holding the stream, or None when it is open nowhere (then its hash in the
        current set is the place to open it). ShardConflict when several hold it; ShardUnavailable when it is
        open nowhere that answered but a shard it could be on (candidate_shards: its hashed shard, and while
        the set has grown from `grown_from`, its hash at every size since) did not answer."""
        if len(self.holders) > 1:
            raise ShardConflict(self.stream, self.holders)
        if self.holders:
            return self.holders[0]
        could_hold = candidate_shards(self.stream, count, grown_from)
        unknown = {i: why for i, why in self.missing.items() if i in could_hold}
        if unknown:
            raise ShardUnavailable(self.stream, unknown)
        return None


def _merge_lists(answers: dict, missing: dict) -> MergedStreams:
    rows = [dict(row, shard=i) for i in sorted(answers) for row in answers[i]]
    return MergedStreams(rows, dict(sorted(missing.items())))


def _merge_status(answers: dict, missing: dict) -> ShardedStatus:
    totals = {name: sum(getattr(answers[i], name) for i in answers) for name in STATUS_TOTALS}
    totals["shards"], totals["answered"] = len(answers) + len(missing), len(answers)
    return ShardedStatus(dict(sorted(answers.items())), totals, dict(sorted(missing.items())))


def _locate(stream: str, listed: MergedStreams) -> Location:
    holders = tuple(sorted({row["shard"] for row in listed.streams if row["stream"] == stream}))
    return Location(stream, holders, listed.missing)


def _unknown(stream: str, what: str) -> DaemonError:
    return DaemonError(ErrorCode.UNKNOWN_STREAM, f"stream {stream} is not open on any shard", what, stream)


class ShardedControlClient:
    """ControlClient over a shard set (see the module doc). `clients[i]` is shard i's own ControlClient."""

    def __init__(self, shards, *, context: zmq.Context | None = None, timeout: float = 5.0):
        self.shards = as_shard_set(shards)
        self.timeout = timeout
        self._own_ctx = context is None
        self.ctx = context or zmq.Context()
        self.clients = [ControlClient(s.control, context=self.ctx, timeout=timeout) for s in self.shards]

    def fan_out(self, msg, timeout: float | None = None) -> tuple[dict, dict]:
        """Send `msg` to every shard, then collect the answers by one deadline: ({shard: answer},
        {shard: why it is missing}). A DaemonError answer (OVERLOADED, ...) counts as missing, with its text."""
        wait = self.timeout if timeout is None else timeout
        for c in self.clients:
            c.send(msg)
        deadline = time.monotonic() + wait
        answers, missing = {}, {}
        for i, c in enumerate(self.clients):
            try:
                answers[i] = c.receive(msg, wait, deadline)
            except (DaemonTimeout, DaemonError) as exc:
                missing[i] = str(exc)
        return answers, missing

    def status(self, timeout: float | None = None) -> ShardedStatus:
        return _merge_status(*self.fan_out(StatusRequest(), timeout))

    def list_streams(self, timeout: float | None = None) -> MergedStreams:
        answers, missing = self.fan_out(ListStreamsRequest(), timeout)
        return _merge_lists({i: a.streams for i, a in answers.items()}, missing)

    def locate(self, stream: str, timeout: float | None = None) -> Location:
        return _locate(stream, self.list_streams(timeout))

    def holder(self, stream: str, what: str, timeout: float | None = None) -> int:
        """The shard that holds `stream` (for snapshot, close_stream); UNKNOWN_STREAM when every shard it could
        be on answered and none holds it."""
        shard = self.locate(stream, timeout).shard(len(self.shards), self.shards.grown_from)
        if shard is None:
            raise _unknown(stream, what)
        return shard

    def snapshot(self, stream: str, timeout: float | None = None):
        return self.clients[self.holder(stream, "snapshot", timeout)].snapshot(stream, timeout)

    def close_stream(self, stream: str, timeout: float | None = None):
        """Close the stream on the shard that holds it (as ControlClient.close_stream does on one daemon)."""
        return self.clients[self.holder(stream, "close_stream", timeout)].close_stream(stream, timeout)

    def close(self) -> None:
        for c in self.clients:
            c.close()
        if self._own_ctx:
            self.ctx.term()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class AsyncShardedControlClient:
    """ShardedControlClient for asyncio: the same methods, as coroutines."""

    def __init__(self, shards, *, context: zmq.asyncio.Context | None = None, timeout: float = 5.0):
        self.shards = as_shard_set(shards)
        self.timeout = timeout
        self._own_ctx = context is None
        self.ctx = context or zmq.asyncio.Context()
        self.clients = [AsyncControlClient(s.control, context=self.ctx, timeout=timeout) for s in self.shards]

    async def fan_out(self, msg, timeout: float | None = None) -> tuple[dict, dict]:
        results = await asyncio.gather(*(c.request(msg, timeout) for c in self.clients), return_exceptions=True)
        answers, missing = {}, {}
        for i, r in enumerate(results):
            if isinstance(r, (DaemonTimeout, DaemonError)):
                missing[i] = str(r)
            elif isinstance(r, BaseException):
                raise r
            else:
                answers[i] = r
        return answers, missing

    async def status(self, timeout: float | None = None) -> ShardedStatus:
        return _merge_status(*await self.fan_out(StatusRequest(), timeout))

    async def list_streams(self, timeout: float | None = None) -> MergedStreams:
        answers, missing = await self.fan_out(ListStreamsRequest(), timeout)
        return _merge_lists({i: a.streams for i, a in answers.items()}, missing)

    async def locate(self, stream: str, timeout: float | None = None) -> Location:
        return _locate(stream, await self.list_streams(timeout))

    async def holder(self, stream: str, what: str, timeout: float | None = None) -> int:
        shard = (await self.locate(stream, timeout)).shard(len(self.shards), self.shards.grown_from)
        if shard is None:
            raise _unknown(stream, what)
        return shard

    async def snapshot(self, stream: str, timeout: float | None = None):
        return await self.clients[await self.holder(stream, "snapshot", timeout)].snapshot(stream, timeout)

    async def close_stream(self, stream: str, timeout: float | None = None):
        return await self.clients[await self.holder(stream, "close_stream", timeout)].close_stream(stream, timeout)

    def close(self) -> None:
        for c in self.clients:
            c.close()
        if self._own_ctx:
            self.ctx.term()
