"""Property-based fuzz of the daemon's message handling (hypothesis), in-process and over a real socket.

In-process: the daemon's real ingest path (`Pipeline.drain`: decode, validate, session, engine, acks,
publish queue) is fed from a fake ROUTER socket with sequences of messages that are mostly *nearly* right
(opens, frames, closes, heartbeats for a few streams, with wrong widths, counters that jump or go back,
timestamps that decrease, NaN and inf values) plus byte-level mutations and random msgpack. Properties: nothing
escapes the handler, every reply and every published message is a valid protocol message, each message is
handled in bounded time, and a stream's state only moves forward. At least 10,000 messages are generated.

Memory: the same handler is driven through many rounds of hostile input that names ever new streams (the
cheapest way to make a server keep per-name state); traced allocations after the warm-up must stay flat.

Real socket: a few thousand generated messages go to an `actseg serve` process while an honest rig streams; the
daemon stays up, its RSS stays bounded, and the honest stream gets exactly the engine's numbers.
"""
import logging
import time
import tracemalloc
from collections import deque

import msgpack
import numpy as np
import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from actseg.protocol import PUBLISH, REPLY, Close, Heartbeat, Open, StreamClosed, Update, decode, encode
from actseg.protocol.codec import encode_frames
from actseg.service.daemon.config import config_from_dict
from actseg.service.daemon.pipeline import Pipeline
from tests.helpers import VECTORS

pytestmark = [pytest.mark.filterwarnings("ignore::RuntimeWarning"), pytest.mark.timeout(300)]

STREAMS = ["s0", "s1", "s2", "rig-10"]
MESSAGES = {"count": 0}
CONFIG = {"model": {"max_hypotheses": 16, "order": 3, "noise_sd": 0.05, "coef_var": 160.0, "hazard": 1 / 120,
                    "lag": 30, "analysis_fps": 0.0},
          "limits": {"max_streams": 8, "max_gap_frames": 40, "max_hypotheses": 64, "ack_interval": 0.0,
                     "stream_idle_timeout": 0.0}}


class FakeRouter:
    """Stands in for the ingest ROUTER: recv_multipart pops queued [identity, payload]; sends are recorded."""

    def __init__(self):
        self.inbox: deque = deque()
        self.sent: list = []

    def recv_multipart(self, flags=0):
        if not self.inbox:
            raise zmq.Again()
        return self.inbox.popleft()

    def send_multipart(self, frames, flags=0, copy=True):
        self.sent.append(frames)


class FakePub:
    """Stands in for the PUB socket: publications are recorded as (topic, payload)."""

    def __init__(self):
        self.sent: list = []
        self._parts: list = []

    def send(self, data, flags=0, copy=True):
        self._parts.append(bytes(data))
        if not flags & zmq.SNDMORE:
            self.sent.append(tuple(self._parts))
            self._parts = []


def make_daemon(workers: int = 1):
    """The daemon's pipeline on its own, with stand-in sockets."""
    from actseg.service.daemon.engine_pool import EnginePool
    d = Pipeline(config_from_dict(CONFIG))
    d.ingest_raw = FakeRouter()
    d.pub_raw = FakePub()
    d.pool = EnginePool(workers)
    return d


def pump(d, messages, check=True):
    """Hand `messages` ([identity, payload] lists) to the daemon's drain; check every reply and publication."""
    raw = d.ingest_raw
    raw.inbox.extend(messages)
    while raw.inbox or d.backlog:   # (backlog: received, not yet handled)
        started = time.perf_counter()
        handled = d.drain(raw)
        assert handled > 0
        assert time.perf_counter() - started < 5.0 * handled, "a message took seconds to handle"
    d.flush_outbox()
    if check:
        for frames in raw.sent:
            assert len(frames) == 2 and frames[0] in (b"A", b"B")
            decode(frames[1], REPLY)
        for topic, payload in d.pub_raw.sent:
            msg = decode(payload, PUBLISH)
            assert topic == msg.stream.encode()
    raw.sent.clear()
    d.pub_raw.sent.clear()


# -- strategies ----------------------------------------------------------------------------------------------
stream_names = st.sampled_from(STREAMS)
floats = st.one_of(st.floats(-5, 5), st.just(float("nan")), st.just(float("inf")), st.floats(allow_nan=True))


@st.composite
def open_messages(draw):
    dims = draw(st.integers(1, 4))
    return encode(Open(draw(stream_names), dims, draw(st.sampled_from([1 / 120, 0.01, 1.0])),
                       lag=draw(st.integers(0, 8)), max_hypotheses=draw(st.integers(1, 16)),
                       first_counter=draw(st.integers(0, 5)), all_lags=draw(st.booleans()),
                       order=draw(st.none() | st.integers(0, 3)), noise_sd=draw(st.none() | st.floats(0.01, 1))))


@st.composite
def frames_messages(draw):
    n = draw(st.integers(1, 6))
    dims = draw(st.integers(1, 4))
    counter = draw(st.integers(0, 60))
    values = draw(st.lists(floats, min_size=1, max_size=8))
    x = np.resize(np.array(values), n * dims).reshape(n, dims)
    ts0 = draw(st.floats(-1, 10))
    step = draw(st.sampled_from([1 / 120, 0.0, -0.01]))
    ts = ts0 + step * np.arange(n)
    if draw(st.booleans()):
        x = x.astype(np.float32)
    return encode_frames(draw(stream_names), counter, ts, np.ascontiguousarray(x))


control = st.one_of(stream_names.map(lambda s: encode(Close(s))),
                    st.builds(lambda s: encode(Heartbeat(s, 0.0)), st.none() | stream_names))
valid_ish = st.one_of(open_messages(), frames_messages(), frames_messages(), frames_messages(), control)


@st.composite
def mutated(draw):
    data = bytearray(draw(valid_ish))
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.integers(0, 2))
        pos = draw(st.integers(0, max(0, len(data) - 1)))
        if kind == 0 and data:
            data[pos] = draw(st.integers(0, 255))
        elif kind == 1:
            data = data[:pos]
        else:
            data[pos:pos] = draw(st.binary(min_size=1, max_size=8))
    return bytes(data)


scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(allow_nan=True),
                    st.text(max_size=20), st.binary(max_size=40), stream_names)
structures = st.recursive(scalars, lambda kids: st.one_of(
    st.lists(kids, max_size=4),
    st.dictionaries(st.sampled_from(["v", "type", "stream", "counter", "ts", "x", "dims", "dt", "dtype", "shape",
                                     "data", "lag"]), kids, max_size=7)), max_leaves=20)
random_msgpack = st.builds(lambda obj, t: msgpack.packb({"v": 1, "type": t, **obj} if isinstance(obj, dict) else obj,
                                                         use_bin_type=True),
                           structures, st.sampled_from(["open", "frames", "close", "heartbeat", "update", "x"]))

any_message = st.one_of(valid_ish, valid_ish, valid_ish, mutated(), random_msgpack, st.binary(max_size=64))
peers = st.sampled_from([b"A", b"B"])


def fuzz(n):
    return settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True,
                    database=None)


@fuzz(800)
@given(st.lists(st.tuples(peers, any_message), min_size=10, max_size=40))
def test_daemon_handles_any_message_sequence(sequence):
    d = make_daemon()
    previous = {}
    for peer, payload in sequence:
        pump(d, [[peer, payload]])
        for name, session in d.sessions.items():       # a stream's state only moves forward
            before = previous.get(name)
            if before is not None and before[0] is session:
                assert session.next_counter >= before[1] and session.seq >= before[2] and session.t >= before[3]
            previous[name] = (session, session.next_counter, session.seq, session.t)
    assert len(d.sessions) <= CONFIG["limits"]["max_streams"]
    MESSAGES["count"] += len(sequence)


def test_at_least_ten_thousand_messages_were_generated():
    if MESSAGES["count"] == 0:       # run on its own (or the fuzz test was deselected): generate them here
        test_daemon_handles_any_message_sequence()
    assert MESSAGES["count"] >= 10_000, MESSAGES["count"]


def _hostile_round(rng, round_no):
    """~400 messages: frames/heartbeats/closes naming fresh streams, opens and closes of real ones, garbage."""
    msgs = []
    for i in range(100):
        ghost = f"ghost-{round_no}-{i}"
        msgs.append([b"A", encode_frames(ghost, i, np.zeros(1), np.zeros((1, 2)))])
        msgs.append([b"B", encode(Heartbeat(ghost))])
        msgs.append([b"A", rng.bytes(int(rng.integers(1, 60)))])
        msgs.append([b"B", msgpack.packb({"v": 1, "type": f"t{round_no}x{i}", "stream": ghost})])
    for j in range(4):
        s = f"real-{round_no}-{j}"
        msgs.append([b"A", encode(Open(s, 2, 0.01, lag=4, max_hypotheses=8))])
        msgs.append([b"A", encode_frames(s, 0, np.arange(20) * 0.01, rng.normal(size=(20, 2)))])
        msgs.append([b"A", encode(Close(s))])
    return msgs


@pytest.fixture
def quiet_daemon_logs():
    """The daemon's log records go nowhere (pytest would keep every captured record: memory we'd measure)."""
    logger = logging.getLogger("actseg.daemon")
    logger.disabled = True
    yield
    logger.disabled = False


def test_hostile_input_does_not_grow_memory(quiet_daemon_logs):
    d = make_daemon()
    rng = np.random.default_rng(0)
    for r in range(10):      # warm-up: caches, metric children, the (bounded) rate-limit table fills up
        pump(d, _hostile_round(rng, r), check=False)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        sizes = []
        for r in range(10, 30):
            pump(d, _hostile_round(rng, r), check=False)
            sizes.append(tracemalloc.get_traced_memory()[0] - base)
    finally:
        tracemalloc.stop()
    assert not d.sessions
    # 8,000+ hostile messages naming 2,000 streams that never existed: what stays must not scale with them
    assert sizes[-1] < 256 * 1024, sizes
    assert sizes[-1] - sizes[len(sizes) // 2] < 64 * 1024, sizes


def _rss_kib(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0




def generated_messages(n, seed=7):
    """n messages for the socket test, from a seeded generator (hypothesis cannot draw lists this long):
    nearly valid messages for a few streams, byte mutations of them and of the golden vectors, random msgpack,
    random bytes."""
    rng = np.random.default_rng(seed)
    seeds = [p.read_bytes() for p in sorted(VECTORS.glob("*.msgpack"))]
    out = []
    for _ in range(n):
        stream = STREAMS[int(rng.integers(len(STREAMS)))]
        kind = rng.random()
        if kind < 0.15:
            data = encode(Open(stream, int(rng.integers(1, 5)), float(rng.choice([1 / 120, 0.01])),
                               lag=int(rng.integers(0, 8)), max_hypotheses=int(rng.integers(1, 16))))
        elif kind < 0.6:
            k, dims = int(rng.integers(1, 7)), int(rng.integers(1, 5))
            x = rng.normal(size=(k, dims))
            x[rng.random(x.shape) < 0.05] = rng.choice([np.nan, np.inf])
            ts = rng.normal() + rng.choice([1 / 120, 0.0, -0.01]) * np.arange(k)
            data = encode_frames(stream, int(rng.integers(0, 60)), ts, x)
        elif kind < 0.7:
            data = encode(Close(stream)) if rng.random() < 0.5 else encode(Heartbeat(stream))
        elif kind < 0.85:
            data = seeds[int(rng.integers(len(seeds)))]
        elif kind < 0.93:
            data = msgpack.packb({"v": int(rng.integers(0, 3)), "type": str(rng.choice(["open", "frames", "x"])),
                                  "stream": stream, "counter": int(rng.integers(-5, 5))})
        else:
            data = rng.bytes(int(rng.integers(0, 80)))
        if rng.random() < 0.35 and data:
            buf = bytearray(data)
            for _ in range(int(rng.integers(1, 4))):
                pos = int(rng.integers(len(buf))) if buf else 0
                op = rng.integers(3)
                if op == 0 and buf:
                    buf[pos] = int(rng.integers(256))
                elif op == 1:
                    del buf[pos:]
                else:
                    buf[pos:pos] = rng.bytes(int(rng.integers(1, 8)))
            data = bytes(buf)
        out.append((b"A" if rng.random() < 0.5 else b"B", data))
    return out


def test_real_daemon_survives_generated_messages():
    sequence = generated_messages(3000)
    from actseg.client.daemon_process import DaemonProcess
    from actseg.client.rig import RigPublisher
    from actseg.client.subscriber import Subscriber
    from actseg.service import GaussWishartPoly, OnlineSegmenter

    rng = np.random.default_rng(3)
    X = np.cumsum(rng.normal(scale=0.02, size=(200, 3)), axis=0)
    X[100:] += 1.0
    with DaemonProcess({**CONFIG, "heartbeat": {"interval": 0.1}}) as d:
        ctx = zmq.Context()
        socks = {p: ctx.socket(zmq.DEALER) for p in (b"A", b"B")}
        for s in socks.values():
            s.setsockopt(zmq.LINGER, 0)
            s.setsockopt(zmq.RCVHWM, 0)
            s.connect(d.ingest)
        rss = []
        with Subscriber(d.publish, ["honest"]) as sub, RigPublisher(d.ingest) as rig:
            assert sub.wait_ready(10)
            rig.open("honest", 3, 1 / 120, lag=6, max_hypotheses=32)
            chunk = len(sequence) // 20
            for k in range(20):
                for peer, payload in sequence[k * chunk:(k + 1) * chunk]:
                    socks[peer].send(payload)
                rig.send_batch("honest", X[k * 10:(k + 1) * 10], np.arange(k * 10, (k + 1) * 10) / 120)
                for s in socks.values():                       # read replies so they do not pile up here
                    while s.poll(0):
                        decode(s.recv(), REPLY)
                if k in (2, 19):
                    rig.flush("honest", timeout=30)
                    rss.append(_rss_kib(d.pid))
            rig.close_stream("honest", timeout=30)
            msgs = []
            while not (msgs and isinstance(msgs[-1], StreamClosed)):
                m = sub.recv(timeout=10)
                assert m is not None
                if getattr(m, "stream", None) == "honest":
                    msgs.append(m)
        for s in socks.values():
            s.close()
        ctx.term()
        assert d.proc.poll() is None
        status_errors = d.metric("actseg_errors_sent_total", 'code="MALFORMED"')
    Q = OnlineSegmenter(GaussWishartPoly(dims=3, order=3, dt=1 / 120), hazard=1 / 120, lag=6,
                        max_hypotheses=32).run(X)
    assert np.array_equal(np.concatenate([m.p for m in msgs if isinstance(m, Update)]), Q[:, 6])
    assert rss[1] - rss[0] < 20 * 1024, rss        # KiB: bounded while ~2,700 more hostile messages came in
    assert status_errors > 0
    MESSAGES["count"] += len(sequence)
