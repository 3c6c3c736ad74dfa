#!/usr/bin/env python3
"""Lean load for the streaming benchmark (bench/bench_streams.py): the processes around a daemon must cost little
next to it, or the figure measures them.

    python bench/loadgen.py generator --shards SHARDSET --streams 100 --seconds 20 --out DIR/gen
    python bench/loadgen.py subscriber --publish EP[,EP...] --streams 100 --daemons 1 --out DIR/sub
    python bench/loadgen.py null-sink --ingest EP --publish EP

generator   S rig streams from one process: one DEALER per shard carries every stream placed on that shard
            (ShardSet.shard_for, as a sharded rig places them). Each stream opens with the normal `open`, then
            sends one frame per message at its rate, stream k's phase k/S of the frame period, from one timer loop.
            Messages are joined from pieces packed once (FrameEncoder): only the counter and the timestamp are
            packed per message. Flow control as a rig: a send the socket refuses (high-water mark, EAGAIN) waits
            in order and is retried; at most `max_unacked` frames per stream are in flight; frames refused with
            OVERLOADED are re-sent from the refused counter after a pause; every refusal and error is counted.
            It records the send time of each frame that completes an analysis step (frame j·m + m − 1 completes
            step j, whose update row names input frame j·m: SPEC, "Analysis rate").
subscriber  one SUB socket on every shard's publish endpoint; of each message it reads the topic, incarnation
            and seq (gaps per stream) and, of updates, the frame and row count, and records the receipt time.
null-sink   a stand-in daemon that only counts, acknowledges and publishes one minimal update per analysis step:
            the generator's and the subscriber's own ceiling.

Latency = receipt of the update row for step j − send of the frame completing step j, both on CLOCK_MONOTONIC,
which is one clock for every process on a Linux host. The data are real joint angles: 30 rotation channels of the
bundled CMU excerpt (tests/data/cmu), played forwards and backwards so that the motion never jumps, each stream
from its own offset.

Each role prints one JSON line `{"ready": ...}` when set up; the generator waits for a line on stdin before it
sends, prints `{"sent": ...}` when its last frame is out and writes its results to OUT.json (and OUT.npy: the
send times); the subscriber stops once every stream has closed (or after --idle seconds without a message) and
writes OUT.json and OUT.npz.
"""
from __future__ import annotations

import argparse
import json
import struct
import sys
import time
from collections import deque
from pathlib import Path

import msgpack
import numpy as np
import zmq

from actseg.client.readers import load_recording
from actseg.protocol import (Ack, Close, Closed, DaemonHeartbeat, ErrorCode, Heartbeat, Open, Opened,
                             StreamClosed, StreamSettings, encode)
from actseg.protocol.codec import encode_frames, encode_update
from actseg.protocol.shards import ShardSet

REPO = Path(__file__).resolve().parents[1]
CMU_EXCERPT = REPO / "tests" / "data" / "cmu" / "86_01_excerpt.amc"
DIMS, FPS = 30, 120.0
ANALYSIS_HZ = 30.0                 # the daemon's default analysis rate (SPEC, `open`: decimation)
OFFSET_STRIDE = 97                 # frames between the starting points of consecutive streams in the loop
# The loop sleeps at least this long: every wake-up costs a system call, and frames due within one tick go out
# together (far below the 5 ms latency target, and the daemon's own loop turns take longer).
TICK_NS = 500_000
MONOTONIC = time.CLOCK_MONOTONIC
clock_ns = time.clock_gettime_ns   # clock_ns(MONOTONIC): system-wide on Linux, so comparable across processes
_unpackb = msgpack.unpackb


def default_decimation(fps: float) -> int:
    """m for a stream that does not name one: round(1 / (dt · 30 Hz)), at least 1 (SPEC, `open`)."""
    return max(1, round(fps / ANALYSIS_HZ))


def cmu_loop(dims: int = DIMS) -> tuple[np.ndarray, list[str]]:
    """The `dims` joint angles of the CMU excerpt that move most (radians; not the root), in file order, as one loop:
    the frames forwards, then backwards without repeating either end, so the loop's seam is as smooth as motion."""
    rec = load_recording(str(CMU_EXCERPT))
    rotations = [i for i, name in enumerate(rec.channels) if not name.startswith("root.")]   # joints only
    spread = np.nanstd(rec.X[:, rotations], axis=0)
    chosen = sorted(np.asarray(rotations)[np.argsort(-spread, kind="stable")[:dims]].tolist())
    X = np.ascontiguousarray(rec.X[:, chosen], dtype=np.float64)
    return np.concatenate([X, X[-2:0:-1]]), [rec.channels[i] for i in chosen]


# ------------------------------------------------------------------------------------------------ encoding
_pack = msgpack.Packer(use_bin_type=True, use_single_float=False, autoreset=True).pack
_pack_f8 = struct.Struct("<d").pack
_TS_PROBE = 1234.5678              # any value: only the position of its bytes is looked for


class FrameEncoder:
    """The canonical bytes of one stream's one-frame `frames` messages, for any counter, timestamp and row of a
    fixed set of rows: codec.encode_frames's own bytes cut into the parts that never change (packed once here)
    and the three that do. The cut is checked against encode_frames at construction."""

    def __init__(self, stream: str, rows: list[bytes], dims: int):
        self.rows = rows
        x0 = np.frombuffer(rows[0], np.float64).reshape(1, dims)
        a = encode_frames(stream, 0, np.zeros(1), x0)
        b = encode_frames(stream, 1, np.full(1, _TS_PROBE), x0)
        at_counter = next(i for i, (p, q) in enumerate(zip(a, b)) if p != q)   # counters 0 and 1: one byte each
        at_ts = b.index(_pack_f8(_TS_PROBE))
        x_bytes = len(rows[0])
        self.head = a[:at_counter]
        self.ts_head = a[at_counter + 1:at_ts]
        self.x_head = a[at_ts + 8:len(a) - x_bytes]
        for counter, ts, k in ((0, 0.0, 0), (127, 1.5, 1), (128, 2.5, -1), (70_000, 3.5, 2), (2 ** 40, 4.5, 3)):
            row = np.frombuffer(rows[k], np.float64).reshape(1, dims)
            if self.encode(counter, ts, k % len(rows)) != encode_frames(stream, counter, np.full(1, ts), row):
                raise AssertionError(f"FrameEncoder disagrees with codec.encode_frames at counter {counter}")

    def encode(self, counter: int, ts: float, row: int) -> bytes:
        return b"".join((self.head, _pack(counter), self.ts_head, _pack_f8(ts), self.x_head, self.rows[row]))


# ------------------------------------------------------------------------------------------------ generator
class Generator:
    """S streams over the shards' ingest sockets, paced from one loop; see the module docstring."""

    def __init__(self, shards: ShardSet, streams: list[str], seconds: float, fps: float = FPS,
                 settings: dict | None = None, max_unacked: int = 100_000, sndhwm: int = 10_000,
                 overload_pause: float = 0.05, tick_ns: int = TICK_NS):
        loop, channels = cmu_loop()
        self.names = streams
        self.S = len(streams)
        self.fps = fps
        self.frames = int(round(seconds * fps))
        self.m = int((settings or {}).get("decimation") or default_decimation(fps))
        self.max_unacked = max_unacked
        self.overload_pause_ns = int(overload_pause * 1e9)
        self.tick_ns = tick_ns
        rows = [r.tobytes() for r in loop]
        self.cycle = len(rows)
        self.encoders = [FrameEncoder(name, rows, loop.shape[1]) for name in streams]
        self.offsets = [(k * OFFSET_STRIDE) % self.cycle for k in range(self.S)]
        self.ctx = zmq.Context()
        self.socks = []
        for shard in shards:
            s = self.ctx.socket(zmq.DEALER)
            s.setsockopt(zmq.SNDHWM, sndhwm)
            s.setsockopt(zmq.LINGER, 2000)
            s.connect(shard.ingest)
            self.socks.append(s)
        self.shard_of = [shards.shard_for(name) for name in streams]
        self.index = {name: k for k, name in enumerate(streams)}
        open_settings = StreamSettings(loop.shape[1], 1.0 / fps, tuple(channels), **(settings or {}))
        self.open_bytes = [encode(Open.of(name, open_settings)) for name in streams]
        # per stream
        self.next_counter = [0] * self.S             # the next new frame
        self.acked = [-1] * self.S
        self.opened = [False] * self.S
        self.closed = [False] * self.S
        self.step_sent_ns = np.zeros((self.S, self.frames // self.m), np.int64)
        # per socket: messages the socket would not take yet, in order: (stream, counter, due_ns)
        self.backlog = [deque() for _ in self.socks]
        self.resends = []                            # (not before ns, stream, counter): OVERLOADED refusals
        self.errors: dict[str, int] = {}
        self.refused = 0
        self.resent = 0
        self.blocked = 0                             # send attempts the socket refused (EAGAIN: its HWM is full)
        self.held = 0                                # send attempts deferred: max_unacked frames were in flight
        self.acks = 0
        self.profiles = 0
        self.lateness_ns: list[int] = []

    # -- replies ---------------------------------------------------------------------------------------------
    def drain(self) -> None:
        for sock in self.socks:
            while sock.getsockopt(zmq.EVENTS) & zmq.POLLIN:
                self.on_reply(sock.recv(zmq.NOBLOCK))

    def on_reply(self, payload: bytes) -> None:
        msg = _unpackb(payload, raw=False)
        kind = msg.get("type")
        k = self.index.get(msg.get("stream"))
        if kind == "ack":
            self.acks += 1
            if msg["counter"] > self.acked[k]:
                self.acked[k] = msg["counter"]
        elif kind == "stream_profile":
            self.profiles += 1
        elif kind == "opened":
            self.opened[k] = True
        elif kind == "closed":
            # the daemon handles a stream's messages in order, so its `closed` covers every frame sent before the
            # close: the final acknowledgement when the acks asked for have not all come back in time
            self.closed[k] = True
            self.acked[k] = max(self.acked[k], msg["next_counter"] - 1)
        elif kind == "error":
            code = msg.get("code")
            try:
                name = ErrorCode(code).name
            except ValueError:
                name = str(code)
            self.errors[name] = self.errors.get(name, 0) + 1
            if msg.get("ref_type") == "frames" and code != ErrorCode.DUPLICATE_FRAMES and k is not None:
                self.refused += 1
                if code == ErrorCode.OVERLOADED and msg.get("counter") is not None:
                    self.resends.append((clock_ns(MONOTONIC) + self.overload_pause_ns, k, msg["counter"]))
            elif msg.get("ref_type") == "open" and k is not None:
                self.closed[k] = True                   # never opened: nothing to wait for at the end

    def wait_until(self, done, timeout: float) -> bool:
        poller = zmq.Poller()
        for s in self.socks:
            poller.register(s, zmq.POLLIN)
        end = time.monotonic() + timeout
        while not done():
            left = end - time.monotonic()
            if left <= 0:
                return False
            poller.poll(min(100, max(1, int(left * 1000))))
            self.drain()
            self.pump_backlog(clock_ns(MONOTONIC))
        return True

    # -- sending ---------------------------------------------------------------------------------------------
    def open_all(self, timeout: float = 60.0) -> int:
        for k in range(self.S):
            self.socks[self.shard_of[k]].send(self.open_bytes[k])
        self.wait_until(lambda: all(o or c for o, c in zip(self.opened, self.closed)), timeout)
        return sum(self.opened)

    def _send(self, k: int, counter: int, due_ns: int) -> bool:
        """Send frame `counter` of stream k now if its socket and its window take it; False: not yet."""
        if counter - self.acked[k] > self.max_unacked:
            self.held += 1
            return False
        now = clock_ns(MONOTONIC)
        data = self.encoders[k].encode(counter, now * 1e-9, (self.offsets[k] + counter) % self.cycle)
        try:
            self.socks[self.shard_of[k]].send(data, zmq.NOBLOCK)
        except zmq.Again:
            self.blocked += 1
            return False
        if counter % self.m == self.m - 1 and counter // self.m < self.step_sent_ns.shape[1]:
            self.step_sent_ns[k, counter // self.m] = now
        self.lateness_ns.append(now - due_ns)
        return True

    def pump_backlog(self, now_ns: int) -> None:
        if self.resends:
            due = [r for r in self.resends if r[0] <= now_ns]
            self.resends = [r for r in self.resends if r[0] > now_ns]
            for _, k, counter in due:
                backlog = self.backlog[self.shard_of[k]]
                for c in range(counter, self.next_counter[k]):
                    backlog.append((k, c, now_ns))
                    self.resent += 1
        for backlog in self.backlog:
            while backlog:
                k, counter, due = backlog[0]
                if not self._send(k, counter, due):
                    break
                backlog.popleft()

    def run(self, start_ns: int) -> dict:
        """Send every stream's frames on schedule: slot i (stream i mod S, frame i div S) is due at
        start + i · period / S. Sleeps to the next due slot (at least tick_ns); sends whatever is due when it
        wakes."""
        S, total = self.S, self.S * self.frames
        gap_ns = 1e9 / self.fps / S
        i = 0
        cpu0, wall0 = time.process_time(), clock_ns(MONOTONIC)
        next_drain = 0
        while i < total:
            now = clock_ns(MONOTONIC)
            if now >= next_drain:
                self.drain()
                self.pump_backlog(now)
                next_drain = now + 1_000_000
            due = start_ns + int(i * gap_ns)
            if due > now:
                time.sleep(max(due - now, self.tick_ns) * 1e-9)
                continue
            while i < total:
                due = start_ns + int(i * gap_ns)
                if due > now:
                    break
                k, counter = i % S, i // S
                self.next_counter[k] = counter + 1
                backlog = self.backlog[self.shard_of[k]]
                if backlog or not self._send(k, counter, due):
                    backlog.append((k, counter, due))
                i += 1
        self.wait_until(lambda: not any(self.backlog), 60.0)
        send_wall = (clock_ns(MONOTONIC) - wall0) * 1e-9
        send_cpu = time.process_time() - cpu0
        return {"send_wall_s": send_wall, "send_cpu_s": send_cpu}

    def finish(self, timeout: float = 60.0) -> dict:
        """Ask every stream for its ack (a heartbeat naming it), wait until all frames are acknowledged, close."""
        for k in range(self.S):
            if self.opened[k]:
                self.socks[self.shard_of[k]].send(encode(Heartbeat(self.names[k], time.time())))
        last = self.frames - 1
        all_acked = self.wait_until(
            lambda: all(a >= last for a, o in zip(self.acked, self.opened) if o) and not self.resends, timeout)
        for k in range(self.S):
            if self.opened[k]:
                self.socks[self.shard_of[k]].send(encode(Close(self.names[k])))
        all_closed = self.wait_until(lambda: all(self.closed), timeout)
        return {"all_acked": all_acked, "all_closed": all_closed}

    def results(self) -> dict:
        late = np.asarray(self.lateness_ns, np.float64) * 1e-6
        return {"streams": self.S, "opened": sum(self.opened), "frames_per_stream": self.frames,
                "decimation": self.m, "sent": int(sum(self.next_counter)),
                "acked": int(sum(a + 1 for a in self.acked)), "acks": self.acks, "refused": self.refused,
                "resent": self.resent, "errors": self.errors, "blocked_sends": self.blocked,
                "held_by_window": self.held, "profiles": self.profiles,
                "lateness_ms": {"p50": float(np.percentile(late, 50)) if late.size else None,
                                "p99": float(np.percentile(late, 99)) if late.size else None,
                                "max": float(late.max()) if late.size else None}}

    def close(self) -> None:
        for s in self.socks:
            s.close()
        self.ctx.term()


def stream_names(count: int, prefix: str = "load") -> list[str]:
    return [f"{prefix}{k}" for k in range(count)]


def role_generator(args) -> None:
    settings = json.loads(args.settings) if args.settings else None
    gen = Generator(ShardSet.parse(args.shards), stream_names(args.streams), args.seconds, args.fps, settings,
                    max_unacked=args.max_unacked, tick_ns=int(args.tick_ms * 1e6))
    opened = gen.open_all()
    print(json.dumps({"ready": True, "opened": opened}), flush=True)
    sys.stdin.readline()
    timing = gen.run(clock_ns(MONOTONIC) + 20_000_000)
    print(json.dumps({"sent": True, **timing}), flush=True)
    ending = gen.finish()
    out = {**gen.results(), **timing, **ending}
    np.save(args.out + ".npy", gen.step_sent_ns)
    Path(args.out + ".json").write_text(json.dumps(out))
    gen.close()
    print(json.dumps({"done": True}), flush=True)


# ------------------------------------------------------------------------------------------------ subscriber
class LeanSubscriber:
    """One SUB socket on every publish endpoint; per stream the incarnation and next seq expected (gaps), and per
    update (stream, first row's frame, rows, step, receipt ns)."""

    def __init__(self, endpoints: list[str], streams: list[str]):
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.SUB)
        self.sock.setsockopt(zmq.RCVHWM, 0)
        self.sock.setsockopt(zmq.SUBSCRIBE, b"")
        for ep in endpoints:
            self.sock.connect(ep)
        self.topics = {name.encode(): k for k, name in enumerate(streams)}
        self.S = len(streams)
        self.incarnation = [0] * self.S
        self.expect = [0] * self.S
        self.gaps = [0] * self.S
        self.closed = [False] * self.S
        self.messages = 0
        self.u_stream: list[int] = []
        self.u_frame: list[int] = []
        self.u_rows: list[int] = []
        self.u_step: list[int] = []
        self.u_recv: list[int] = []

    def wait_ready(self, daemons: int, timeout: float = 30.0) -> bool:
        """Until heartbeats came from `daemons` different daemons (told apart by their start time, t − uptime:
        shards start one after another), so every subscription is live."""
        starts: list[float] = []
        end = time.monotonic() + timeout
        while len(starts) < daemons and time.monotonic() < end:
            if not self.sock.poll(100):
                continue
            topic, payload = self.sock.recv_multipart()
            if topic == b"$daemon":
                beat = _unpackb(payload, raw=False)
                start = beat["t"] - beat["uptime"]
                if all(abs(start - s) > 0.1 for s in starts):
                    starts.append(start)
        return len(starts) >= daemons

    def run(self, idle: float) -> dict:
        sock, topics = self.sock, self.topics
        cpu0, wall0 = time.process_time(), time.monotonic()
        left = self.S
        while left:
            if not sock.poll(int(idle * 1000)):
                break
            topic, payload = sock.recv_multipart()
            now = clock_ns(MONOTONIC)
            k = topics.get(topic)
            if k is None:
                continue
            self.messages += 1
            msg = _unpackb(payload, raw=False)
            inc, seq = msg["incarnation"], msg["seq"]
            if inc != self.incarnation[k]:
                if inc < self.incarnation[k]:
                    continue                      # a late message of an incarnation that is over
                self.incarnation[k], self.expect[k] = inc, 0
            if seq > self.expect[k]:
                self.gaps[k] += seq - self.expect[k]
            if seq >= self.expect[k]:
                self.expect[k] = seq + 1
            kind = msg["type"]
            if kind == "update":
                self.u_stream.append(k)
                self.u_frame.append(msg["frame"])
                self.u_rows.append(msg["p"]["shape"][0])
                self.u_step.append(msg.get("step") or 1)
                self.u_recv.append(now)
            elif kind == "stream_closed" and not self.closed[k]:
                self.closed[k] = True
                left -= 1
        return {"cpu_s": time.process_time() - cpu0, "wall_s": time.monotonic() - wall0,
                "messages": self.messages, "gaps": int(sum(self.gaps)), "closed": int(sum(self.closed)),
                "update_rows": int(sum(self.u_rows))}

    def save(self, path: str) -> None:
        np.savez(path, stream=np.asarray(self.u_stream, np.int32), frame=np.asarray(self.u_frame, np.int64),
                 rows=np.asarray(self.u_rows, np.int32), step=np.asarray(self.u_step, np.int32),
                 recv_ns=np.asarray(self.u_recv, np.int64))

    def close(self) -> None:
        self.sock.close(linger=0)
        self.ctx.term()


def role_subscriber(args) -> None:
    sub = LeanSubscriber(args.publish.split(","), stream_names(args.streams))
    ready = sub.wait_ready(args.daemons)
    print(json.dumps({"ready": ready}), flush=True)
    out = sub.run(args.idle)
    sub.save(args.out + ".npz")
    Path(args.out + ".json").write_text(json.dumps(out))
    sub.close()


def step_latencies_ms(step_sent_ns: np.ndarray, updates, warmup_frames: int) -> np.ndarray:
    """Receipt − send of the frame completing the step, per update row of a step the generator recorded (rows of
    input frame < warmup_frames are left out: the first half second warms the daemon's caches)."""
    rows = updates["rows"].astype(np.int64)
    stream = np.repeat(updates["stream"], rows)
    step = np.repeat(updates["step"], rows)
    first = np.repeat(updates["frame"] // updates["step"], rows)
    within = np.arange(rows.sum()) - np.repeat(np.cumsum(rows) - rows, rows)
    j = first + within
    recv = np.repeat(updates["recv_ns"], rows)
    keep = (j < step_sent_ns.shape[1]) & (j * step >= warmup_frames)
    sent = step_sent_ns[stream[keep], j[keep]]
    recorded = sent > 0
    return (recv[keep][recorded] - sent[recorded]) * 1e-6


# ------------------------------------------------------------------------------------------------ null sink
class NullSink:
    """A ROUTER that answers `open`, `frames`, `heartbeat` and `close` as a daemon does, with no engine: acks every
    `ack_interval` per stream, and publishes one update (a zero row) per completed analysis step."""

    def __init__(self, ingest: str, publish: str, ack_interval: float = 0.05, heartbeat: float = 0.2):
        self.ctx = zmq.Context()
        self.router = self.ctx.socket(zmq.ROUTER)
        self.router.setsockopt(zmq.RCVHWM, 10_000)
        self.router.bind(ingest)
        self.pub = self.ctx.socket(zmq.PUB)
        self.pub.setsockopt(zmq.SNDHWM, 0)
        self.pub.bind(publish)
        self.ack_ns, self.beat_s = int(ack_interval * 1e9), heartbeat
        self.streams: dict[str, list] = {}   # stream -> [peer, next counter, incarnation, seq, last ack ns, m]
        self.p, self.lag = np.zeros(1), 45
        self.started = time.monotonic()
        self.frames = 0

    def reply(self, peer: bytes, msg) -> None:
        self.router.send_multipart([peer, encode(msg, validate=False)])

    def publish(self, stream: str, data: bytes) -> None:
        self.pub.send_multipart([stream.encode(), data])

    def on_message(self, peer: bytes, payload: bytes) -> None:
        msg = _unpackb(payload, raw=False)
        kind, stream = msg.get("type"), msg.get("stream")
        st = self.streams.get(stream)
        if kind == "frames" and st is not None:
            counter, n = msg["counter"], msg["ts"]["shape"][0]
            ts = np.frombuffer(msg["ts"]["data"], np.float64)
            m = st[5]
            for c in range(counter, counter + n):
                if c % m == m - 1:
                    self.publish(stream, encode_update(stream, st[2], st[3], c - m + 1, self.lag, self.p,
                                                       ts[c - counter:c - counter + 1], m))
                    st[3] += 1
            st[0], st[1] = peer, counter + n
            self.frames += n
        elif kind == "open":
            fps = 1.0 / msg["dt"]
            m = msg.get("decimation") or default_decimation(fps)
            inc = int(time.time() * 1000) * 2048 + len(self.streams) % 2048
            self.streams[stream] = [peer, 0, inc, 0, 0, m]
            self.reply(peer, Opened(stream, inc, False, 0, 0, False))
        elif kind == "heartbeat" and st is not None and st[1] > 0:
            self.reply(peer, Ack(stream, st[1] - 1, False))
            st[4] = clock_ns(MONOTONIC)
        elif kind == "close" and st is not None:
            self.publish(stream, encode(StreamClosed(stream, st[2], st[3], st[1], "close"), validate=False))
            self.reply(peer, Closed(stream, st[1], st[1]))
            del self.streams[stream]

    def serve(self) -> None:
        next_beat = 0.0
        while True:
            if self.router.poll(10):
                for _ in range(1000):
                    try:
                        peer, payload = self.router.recv_multipart(zmq.NOBLOCK)
                    except zmq.Again:
                        break
                    self.on_message(peer, payload)
            now = clock_ns(MONOTONIC)
            for stream, st in self.streams.items():
                if st[1] > 0 and now - st[4] >= self.ack_ns:
                    self.reply(st[0], Ack(stream, st[1] - 1, False))
                    st[4] = now
            if time.monotonic() >= next_beat:
                self.pub.send_multipart([b"$daemon", encode(DaemonHeartbeat(
                    time.time(), time.monotonic() - self.started, len(self.streams)), validate=False)])
                next_beat = time.monotonic() + self.beat_s


def role_null_sink(args) -> None:
    sink = NullSink(args.ingest, args.publish)
    print(json.dumps({"ready": True}), flush=True)
    sink.serve()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="role", required=True)
    g = sub.add_parser("generator")
    g.add_argument("--shards", required=True, help="the shard set, text form (protocol/shards.py)")
    g.add_argument("--streams", type=int, required=True)
    g.add_argument("--seconds", type=float, required=True)
    g.add_argument("--fps", type=float, default=FPS)
    g.add_argument("--settings", default="", help="JSON: settings the `open` names (default: none)")
    g.add_argument("--max-unacked", type=int, default=100_000)
    g.add_argument("--tick-ms", type=float, default=TICK_NS / 1e6, help="shortest sleep of the timer loop")
    g.add_argument("--out", required=True)
    s = sub.add_parser("subscriber")
    s.add_argument("--publish", required=True, help="publish endpoints, comma-separated")
    s.add_argument("--streams", type=int, required=True)
    s.add_argument("--daemons", type=int, default=1)
    s.add_argument("--idle", type=float, default=30.0)
    s.add_argument("--out", required=True)
    n = sub.add_parser("null-sink")
    n.add_argument("--ingest", required=True)
    n.add_argument("--publish", required=True)
    args = ap.parse_args()
    {"generator": role_generator, "subscriber": role_subscriber, "null-sink": role_null_sink}[args.role](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
