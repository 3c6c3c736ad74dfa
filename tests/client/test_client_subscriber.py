"""Subscriber: sequence gaps, exact topic filtering, snapshot catch-up bookkeeping."""
import time

import numpy as np
import zmq

from actseg.client.subscriber import SequenceGap, SequenceTracker, Subscriber
from actseg.protocol import DAEMON_TOPIC, DaemonHeartbeat, Update, encode


def test_tracker_gaps_and_stale():
    t = SequenceTracker()
    assert t.check("a", 1, 5) == "ok"                 # joined late: no gap for the first message
    assert t.check("a", 1, 6) == "ok"
    gap = t.check("a", 1, 9)
    assert isinstance(gap, SequenceGap) and (gap.expected, gap.received, gap.lost) == (7, 9, 2)
    assert t.check("a", 1, 8) == "stale"
    t.covered_by("b", 1, 20)
    assert t.check("b", 1, 20) == "stale" and t.check("b", 1, 21) == "ok"


def update(stream, seq):
    return encode(Update(stream, 1, seq, seq, 2, np.array([0.25]), np.array([0.0])))


def test_prefix_topics_are_filtered_exactly_and_gaps_reported():
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    sub = Subscriber(f"tcp://127.0.0.1:{port}", ["rig-1"], context=ctx, report_gaps=True)
    deadline = time.monotonic() + 5
    while not sub.ready and time.monotonic() < deadline:         # slow joiner: heartbeat until subscribed
        pub.send_multipart([DAEMON_TOPIC, encode(DaemonHeartbeat(time.time(), 1.0, 1))])
        sub.wait_ready(0.05)
    assert sub.ready
    for topic, seq in [("rig-1", 0), ("rig-10", 0), ("rig-1", 1), ("rig-1", 4)]:
        pub.send_multipart([topic.encode(), update(topic, seq)])
    pub.send_multipart([b"rig-1", update("rig-2", 9)])          # topic and payload disagree: dropped
    pub.send_multipart([b"rig-1", b"garbage"])
    got = [sub.recv(timeout=2) for _ in range(4)]
    assert [(type(m).__name__, getattr(m, "stream", None), getattr(m, "seq", None)) for m in got] == [
        ("Update", "rig-1", 0), ("Update", "rig-1", 1), ("SequenceGap", "rig-1", None), ("Update", "rig-1", 4)]
    assert sub.recv(timeout=0.3) is None
    assert sub.bad_messages == 1 and sub.gaps[0].lost == 2
    sub.close()
    pub.close()
    ctx.term()
