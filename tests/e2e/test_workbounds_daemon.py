"""Bounded work per message and per loop turn, bounded output and bounded publish queues, with a real daemon.

A hostile rig opens a stream whose frames cost the most the protocol allows (all_lags, lag 1024, dims 64) and
sends 2 MiB `frames` messages. The daemon must go on answering control requests and publishing an honest
stream's updates meanwhile, publish no message beyond SPEC's limit (an unsliced update would be 33.6 MB), publish
the hostile stream exactly as `replay --local` computes it, and keep a subscriber that never reads from growing
its memory beyond [limits] publish_buffer_bytes.
"""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import zmq

from actseg.client.control import ControlClient
from actseg.client.daemon_process import DaemonProcess
from actseg.client.rig import RigPublisher
from actseg.client.subscriber import Subscriber
from actseg.protocol import PUBLISH, REPLY, Close, Frames, Open, StreamClosed, Update, decode, encode
from actseg.protocol.limits import MAX_MESSAGE_BYTES, MAX_UPDATE_BYTES
from actseg.service.daemon.config import Limits, ModelDefaults
from actseg.service.stream.session import StreamSession
from actseg.service.stream.settings import resolve_settings

DT = 1 / 120
HUGE = dict(order=3, noise_sd=0.05, coef_var=160.0, hazard=0.01, lag=1024, max_hypotheses=192, all_lags=True,
            decimation=1)


def huge_messages(stream: str, dims: int, n: int, seed: int = 0) -> list[Frames]:
    """`n` messages of the most frames a message may hold (262144 values: 2 MiB of float64)."""
    rows = min(4096, 262_144 // dims)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        X = np.cumsum(rng.normal(scale=0.02, size=(rows, dims)), axis=0)
        out.append(Frames(stream, k * rows, (k * rows + np.arange(rows)) * DT, X))
    return out


def open_huge(ctx, daemon, stream: str, dims: int) -> zmq.Socket:
    rig = ctx.socket(zmq.DEALER)
    rig.setsockopt(zmq.LINGER, 0)
    rig.connect(daemon.ingest)
    rig.send(encode(Open(stream, dims, DT, **HUGE)))
    assert rig.poll(10_000)
    assert decode(rig.recv(), REPLY).TYPE == "opened"
    return rig


def rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise AssertionError("no VmRSS")


@pytest.fixture(scope="module")
def daemon():
    with DaemonProcess({"limits": {"stream_idle_timeout": 0.0}, "heartbeat": {"interval": 0.1}}) as d:
        yield d


def test_a_huge_all_lags_message_stalls_neither_control_nor_an_honest_stream(daemon):
    """Two 2 MiB messages of the costliest stream (seconds of engine time each) run in slices: control round
    trips and the gaps between an honest stream's updates stay far below that."""
    ctx = zmq.Context()
    raw = zmq.Context()          # the raw SUB: every published message's size
    spy = raw.socket(zmq.SUB)
    spy.setsockopt(zmq.SUBSCRIBE, b"")
    spy.setsockopt(zmq.RCVHWM, 0)
    spy.connect(daemon.publish)
    sub = Subscriber(daemon.publish, ["honest", "huge64"], control=daemon.control)
    assert sub.wait_ready(10)
    rig = open_huge(ctx, daemon, "huge64", dims=64)
    messages = huge_messages("huge64", 64, 2)
    honest = RigPublisher(daemon.ingest, timeout=30)
    honest.open("honest", 3, DT, order=3, noise_sd=0.05, coef_var=160.0, hazard=0.01, lag=30, max_hypotheses=32,
                decimation=1)
    control = ControlClient(daemon.control)
    round_trips: list[float] = []
    stop = threading.Event()

    def ping():
        while not stop.is_set():
            t0 = time.monotonic()
            control.status(timeout=60)
            round_trips.append(time.monotonic() - t0)
            stop.wait(0.05)

    pinger = threading.Thread(target=ping, daemon=True)
    pinger.start()
    sizes: list[int] = []
    arrivals: list[float] = []
    got: dict[str, list] = {"honest": [], "huge64": []}
    T = 600
    rng = np.random.default_rng(1)
    X = np.cumsum(rng.normal(scale=0.02, size=(T, 3)), axis=0)
    for m in messages:
        rig.send(encode(m, validate=False))
    t_start = time.monotonic()
    for i in range(T):                # 5 s of an honest rig at 120 Hz, one frame per message
        honest.send("honest", X[i], ts=i * DT)
        delay = t_start + (i + 1) * DT - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        while spy.poll(0):
            sizes.append(len(spy.recv_multipart()[1]))
        while (msg := sub.recv(timeout=0.001)) is not None:
            got[msg.stream].append(msg)
            if msg.stream == "honest" and isinstance(msg, Update):
                arrivals.append(time.monotonic())
    honest.close_stream("honest", timeout=60)
    deadline = time.monotonic() + 120
    closed = set()
    while len(closed) < 1 and time.monotonic() < deadline:
        msg = sub.recv(timeout=0.5)
        if msg is not None:
            got[msg.stream].append(msg)
            if isinstance(msg, StreamClosed):
                closed.add(msg.stream)
        while spy.poll(0):
            sizes.append(len(spy.recv_multipart()[1]))
    stop.set()
    pinger.join(70)
    updates = [m for m in got["honest"] if isinstance(m, Update)]
    assert sum(m.p.shape[0] for m in updates) == T
    assert len(arrivals) > T // 2, f"the honest stream got {len(arrivals)} updates while it sent {T} frames"
    gaps = np.diff(arrivals)
    assert gaps.max() < 1.0, f"an honest stream waited {gaps.max():.2f} s between updates"
    assert max(round_trips) < 1.0, f"a control round trip took {max(round_trips):.2f} s"
    huge_rows = sum(m.p.shape[0] for m in got["huge64"] if isinstance(m, Update))
    assert huge_rows > 0                      # the huge stream was being processed meanwhile
    assert max(sizes) <= MAX_UPDATE_BYTES < MAX_MESSAGE_BYTES
    for s in (rig, spy):
        s.close()
    sub.close()
    control.close()
    honest.close()
    ctx.term()
    raw.term()


def test_the_sliced_stream_publishes_what_replay_local_computes_and_no_message_beyond_the_limit(daemon):
    ctx = zmq.Context()
    spy = ctx.socket(zmq.SUB)
    spy.setsockopt(zmq.SUBSCRIBE, b"huge1")
    spy.setsockopt(zmq.RCVHWM, 0)
    spy.setsockopt(zmq.LINGER, 0)
    spy.connect(daemon.publish)
    time.sleep(0.5)                              # the subscription reaches the daemon
    messages = huge_messages("huge1", 1, 1, seed=3)       # dims 1: 4096 frames, one update would be 33.6 MB
    rig = open_huge(ctx, daemon, "huge1", dims=1)
    rig.send(encode(messages[0], validate=False))
    payloads = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if spy.poll(500):
            topic, payload = spy.recv_multipart()
            payloads.append(payload)
            msg = decode(payload, PUBLISH)
            if isinstance(msg, Update) and msg.frame + msg.p.shape[0] >= 4096:
                break
    rig.send(encode(Close("huge1")))
    assert rig.poll(30_000)
    assert max(len(p) for p in payloads) <= MAX_UPDATE_BYTES
    session = StreamSession("huge1", resolve_settings(Open("huge1", 1, DT, **HUGE).settings(), ModelDefaults(),
                                                     Limits()),
                            Limits())
    session.open_messages()
    want = [m for m in session.process(messages[0]).published]
    have = [decode(p, PUBLISH) for p in payloads]
    have = [m for m in have if m.TYPE in ("update", "boundary")]
    assert len(have) == len(want) and len(want) > 100
    for a, b in zip(have, want):
        assert a.TYPE == b.TYPE and a.seq == b.seq
        if isinstance(a, Update):
            assert a.frame == b.frame and np.array_equal(a.p, b.p) and np.array_equal(a.ts, b.ts)
    rig.close()
    spy.close()
    ctx.term()


def test_a_subscriber_that_never_reads_costs_bounded_memory():
    """All_lags updates of lag 1024 pour out; one subscriber reads nothing. The daemon's RSS grows by at most
    [limits] publish_buffer_bytes (plus slack for allocator and kernel buffers), however long it goes on: the
    stream publishes 200 MB of updates, over twelve times the buffer, and the RSS is sampled until the last of
    them is out (the stream's close is answered once its carried slices have run)."""
    budget = 16 * 2**20
    with DaemonProcess({"limits": {"stream_idle_timeout": 0.0, "publish_buffer_bytes": budget}}) as d:
        ctx = zmq.Context()
        stuck = ctx.socket(zmq.SUB)
        stuck.setsockopt(zmq.SUBSCRIBE, b"")
        stuck.setsockopt(zmq.RCVHWM, 1)
        stuck.setsockopt(zmq.RCVBUF, 4096)
        stuck.setsockopt(zmq.LINGER, 0)
        stuck.connect(d.publish)
        time.sleep(0.5)
        rig = open_huge(ctx, d, "huge", dims=1)
        messages = huge_messages("huge", 1, 6, seed=5)       # 6 x 4096 rows of 1025 lags: 33.6 MB of updates each
        base = rss_kib(d.pid)
        peak = base
        t0 = time.monotonic()
        sent = 0
        closed = False
        while not closed:
            assert time.monotonic() < t0 + 180, f"the close was not answered; {sent} messages sent"
            if sent < len(messages) and time.monotonic() > t0 + 1.5 * sent:    # about as fast as they run
                rig.send(encode(messages[sent], validate=False))
                sent += 1
                if sent == len(messages):
                    rig.send(encode(Close("huge")))       # behind the stream's carried slices
            while rig.poll(0):
                closed = closed or decode(rig.recv(), REPLY).TYPE == "closed"
            peak = max(peak, rss_kib(d.pid))
            time.sleep(0.2)
        growth = (peak - base) * 1024
        assert growth < budget + 48 * 2**20, f"RSS grew by {growth / 2**20:.0f} MiB"
        published = d.metric("actseg_published_messages_total", 'type="update"')
        assert published > 100                         # updates kept coming for the stuck subscriber
        rig.close()
        stuck.close()
        ctx.term()
