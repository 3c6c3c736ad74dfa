"""Property-based fuzz of a real daemon's message handling: 10,000 generated ingest messages (mutated golden
vectors, random msgpack maps with ingest types, frames with random counters and timestamps for an open stream)
from one peer, while another peer streams known frames. The daemon keeps answering, its memory stays bounded, and
the undisturbed stream's numbers are bit for bit those of the engine alone."""
import json
import os
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from actseg.client.control import ControlClient
from actseg.client.rig import RigPublisher
from actseg.client.subscriber import Subscriber
from actseg.protocol import INGEST, REPLY, ErrorCode, ErrorMessage, StreamClosed, Update, decode
from actseg.protocol.codec import encode_frames
from actseg.service import GaussWishartPoly, OnlineSegmenter
from tests.helpers import VECTORS

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

SEEDS = [(VECTORS / e["file"]).read_bytes() for e in json.loads((VECTORS / "index.json").read_text())["valid"]
         if e["type"] in INGEST]
DIMS, DT, LAG, R = 3, 1 / 120, 6, 16
BATCH, ROUNDS = 50, 200            # 10,000 messages
CONFIG = {"model": {"order": 3, "noise_sd": 0.05, "coef_var": 160.0, "hazard": 1 / 120, "lag": 30, "analysis_fps": 0.0}, "limits": {"max_streams": 16, "max_stream_bytes": 4 * 2**20, "stream_idle_timeout": 0.0}}
DAEMON = {"config": CONFIG, "metrics": False}     # the conftest's daemon fixture


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


@pytest.fixture(scope="module")
def world(daemon):
    d = daemon
    ctx = zmq.Context()
    evil = ctx.socket(zmq.DEALER)
    evil.setsockopt(zmq.LINGER, 0)
    evil.setsockopt(zmq.RCVHWM, 0)
    evil.connect(d.ingest)
    sub = Subscriber(d.publish, ["good"], report_gaps=True)
    assert sub.wait_ready(10)
    rig = RigPublisher(d.ingest)
    rig.open("good", DIMS, DT, lag=LAG, max_hypotheses=R)
    target = RigPublisher(d.ingest)
    target.open("target", DIMS, DT, lag=LAG, max_hypotheses=R)    # the fuzzer's frames go here too
    state = {"d": d, "evil": evil, "sub": sub, "rig": rig, "sent": 0, "replies": 0, "good": [],
             "rss0": rss_kb(d.pid), "kinds": {}}
    yield state
    rig.close()
    target.close()
    sub.close()
    evil.close()
    ctx.term()


def mutated(seed: bytes, flips, cut: int, splice: bytes) -> bytes:
    data = bytearray(seed)
    for pos, val in flips:
        data[pos % len(data)] = val
    cut %= len(data) + 1
    return bytes(data[:cut]) + splice + bytes(data[cut:])


values = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(), st.text(max_size=20),
                   st.binary(max_size=40), st.lists(st.integers(-5, 600), max_size=3))
messages = st.one_of(
    st.builds(mutated, st.sampled_from(SEEDS), st.lists(st.tuples(st.integers(0, 400), st.integers(0, 255)),
                                                       max_size=3), st.integers(0, 400), st.binary(max_size=8)),
    st.builds(lambda t, fields: msgpack.packb({"v": 1, "type": t, **fields}),
              st.sampled_from(sorted(INGEST)),
              st.dictionaries(st.sampled_from(["stream", "counter", "ts", "x", "dims", "dt", "lag", "t", "order",
                                               "max_hypotheses", "channels"]), values, max_size=5)),
    st.builds(lambda c, n, t, scale: encode_frames("target", c, np.sort(np.full(n, t)),
                                                   np.full((n, DIMS), scale)),
              st.integers(0, 3000), st.integers(1, 4), st.floats(-1e3, 1e3), st.floats(-1e6, 1e6)),
    st.binary(max_size=64),
)


@settings(max_examples=ROUNDS, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(st.lists(messages, min_size=BATCH, max_size=BATCH))
def test_daemon_survives_generated_messages(world, batch):
    evil, rig = world["evil"], world["rig"]
    for data in batch:
        evil.send(data)
    world["sent"] += len(batch)
    # the undisturbed stream keeps going, one frame per round, interleaved with the fuzz
    i = len(world["good"])
    x = np.sin(np.arange(DIMS) + 0.05 * i) + (0.5 if i > 100 else 0.0)
    world["good"].append(x)
    rig.send("good", x, ts=i * DT)
    while evil.poll(0):
        reply = decode(evil.recv(), REPLY)
        world["replies"] += 1
        key = reply.TYPE if not isinstance(reply, ErrorMessage) else ErrorCode(reply.code).name
        world["kinds"][key] = world["kinds"].get(key, 0) + 1


def test_after_the_fuzz_the_daemon_is_healthy_and_the_other_stream_exact(world):
    d, sub, rig = world["d"], world["sub"], world["rig"]
    assert world["sent"] >= BATCH * ROUNDS
    assert d.proc.poll() is None, "the daemon died"
    with ControlClient(d.control) as ctl:
        status = ctl.status()
    assert status.errors > 0 and world["replies"] > 0
    kinds = world["kinds"]
    print(kinds)
    # the fuzz reached far into the handling: many kinds of refusal, and accepted frames/opens/closes too
    assert len([k for k in kinds if k.isupper()]) >= 10, kinds
    assert kinds.get("ack", 0) + kinds.get("opened", 0) + kinds.get("closed", 0) > 0, kinds
    rig.close_stream("good", timeout=30)
    got = []
    while True:
        m = sub.recv(timeout=30)
        assert m is not None
        if isinstance(m, Update):
            got.extend(m.p.tolist())
        if isinstance(m, StreamClosed):
            break
    X = np.array(world["good"])
    ref = OnlineSegmenter(GaussWishartPoly(dims=DIMS, order=3, dt=DT), lag=LAG, max_hypotheses=R).run(X)[:, LAG]
    assert got == ref.tolist() and not sub.gaps
    growth_mb = (rss_kb(d.pid) - world["rss0"]) / 1024
    assert growth_mb < 100, f"daemon memory grew by {growth_mb:.0f} MB"
    assert not [r for r in d.logs() if r["level"] in ("error", "critical")], "the daemon logged errors"
