"""The scoring helpers of bench/bench_live_labels.py on small synthetic inputs (no daemon, no shared data)."""
from __future__ import annotations

import importlib.util
import math
import sys

import numpy as np
import pytest

from tests.helpers import REPO

BENCH = REPO / "bench" / "bench_live_labels.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("_bench_live_labels", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod            # dataclasses look their module up here
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop(spec.name, None)


DT = 0.01   # 100 Hz keeps the frame arithmetic readable: frame f is at f / 100 s


def pub(id_, frame, recv, revision=0, final=True, confirmed=True):
    return {"id": id_, "frame": frame, "recv": recv, "revision": revision, "final": final, "confirmed": confirmed}


def test_frames_and_seconds(bench):
    assert bench.event_seconds(250, DT) == pytest.approx(2.5)
    np.testing.assert_allclose(bench.event_seconds([0, 12, 120], 1 / 120), [0.0, 0.1, 1.0])
    assert bench.frame_at(2.5, DT) == 250
    assert bench.frame_at(12 * 7 / 120, 1 / 120) == 84      # label block 7 starts at frame 84


def test_chance_line(bench):
    assert bench.chance_hit_rate(0.0) == 0.0
    assert bench.chance_hit_rate(1.0) == pytest.approx(1 - math.exp(-0.5))        # 0.3935
    assert bench.chance_hit_rate(0.2) == pytest.approx(0.09516258, abs=1e-8)
    assert bench.chance_hit_rate(1.0, window=0.5) == pytest.approx(1 - math.exp(-1.0))


def test_standing_events_keep_latest_final_confirmed(bench):
    pubs = [pub("s:a", 100, 1.0, 0, final=False), pub("s:a", 104, 1.2, 1),      # moved, then final
            pub("s:b", 300, 3.0, 0, final=False), pub("s:b", 300, 3.3, 1, final=True, confirmed=False),  # retracted
            pub("s:c", 500, 5.0, 0, final=False)]                              # never finalised
    stand = bench.standing_events(pubs)
    assert [(e["id"], e["frame"]) for e in stand] == [("s:a", 104)]


def test_score_times_hits_fp_and_chance(bench):
    labels = [1.0, 3.0, 6.0]
    s = bench.score_times([0.8, 1.1, 3.3, 5.9, 8.0], labels, duration=10.0)
    # 0.8 hits 1.0, 1.1 finds it taken (FP), 3.3 is 0.3 s off (FP), 5.9 hits 6.0, 8.0 FP
    assert (s["hits"], s["misses"], s["false_positives"]) == (2, 1, 3)
    assert s["hit_rate"] == pytest.approx(2 / 3)
    assert s["fp_per_s"] == pytest.approx(0.3)
    assert s["chance"] == pytest.approx(1 - math.exp(-0.15))
    assert s["above_chance"] == pytest.approx(2 / 3 - (1 - math.exp(-0.15)))
    assert s["pairs"] == [(0.8, 1.0), (5.9, 6.0)]


def test_score_live_delays(bench):
    labels = np.array([1.0, 3.0, 6.0])
    send = 100.0 + np.arange(1000) * DT       # the rig sent frame i at 100 + i/100 s (real time)
    pubs = [
        pub("s:90", 90, 101.20, 0, final=False),          # first seen at 101.20 (frame 90 = 0.9 s)
        pub("s:90", 95, 101.45, 1, final=False),          # moved to 0.95 s
        pub("s:90", 95, 101.70, 2),                       # final and confirmed at 101.70
        pub("s:320", 320, 103.50, 0),                     # 0.2 s from 3.0: a hit, final at once
        pub("s:700", 700, 107.30, 0),                     # hits nothing
        pub("s:610", 610, 106.40, 0, final=False),        # provisional, then retracted: not standing
        pub("s:610", 610, 106.60, 1, final=True, confirmed=False),
    ]
    s = bench.score_live(pubs, labels, DT, duration=10.0, send_time=send)
    assert (s["hits"], s["misses"], s["false_positives"], s["n_events"]) == (2, 1, 1, 3)
    assert s["fp_per_s"] == pytest.approx(0.1)
    # label 1.0 s = frame 100, sent at 101.00: first publication 0.20 s later, confirmation 0.70 s later
    # label 3.0 s = frame 300, sent at 103.00: both 0.50 s later
    assert s["first_delay_s"] == pytest.approx([0.20, 0.50])
    assert s["confirm_delay_s"] == pytest.approx([0.70, 0.50])
    assert [m["id"] for m in s["matched"]] == ["s:90", "s:320"]
    assert [m["event_s"] for m in s["matched"]] == pytest.approx([0.95, 3.2])

    fast = bench.score_live(pubs, labels, DT, duration=10.0, send_time=send, speed=4.0)
    assert fast["first_delay_s"] == pytest.approx([0.80, 2.00])    # wall-clock delays in stream seconds


def test_score_live_early_announcement_and_no_events(bench):
    send = np.arange(500) * DT
    # an event 0.25 s before the change at 2.0 s, announced 0.1 s before the labelled frame was sent
    s = bench.score_live([pub("s:175", 175, 1.90)], [2.0], DT, duration=5.0, send_time=send)
    assert s["hits"] == 1 and s["first_delay_s"] == pytest.approx([-0.10])
    empty = bench.score_live([], [2.0], DT, duration=5.0, send_time=send)
    assert (empty["hits"], empty["misses"], empty["fp_per_s"], empty["chance"]) == (0, 1, 0.0, 0.0)
    assert empty["first_delay_s"] == [] and bench.delay_text(empty["first_delay_s"]) == "—"


def test_pool_and_delay_text(bench):
    a = bench.score_times([1.0, 2.0], [1.0], duration=10.0)         # 1 hit, 1 FP
    b = bench.score_times([5.0], [3.0, 5.1], duration=30.0)         # 1 hit, 0 FP, 1 miss
    a["first_delay_s"], b["first_delay_s"] = [0.3], [0.1, 0.5]
    a["confirm_delay_s"], b["confirm_delay_s"] = [0.6], [0.9]
    p = bench.pool([a, b])
    assert (p["hits"], p["n_labels"], p["false_positives"]) == (2, 3, 1)
    assert p["hit_rate"] == pytest.approx(2 / 3)
    assert p["fp_per_s"] == pytest.approx(1 / 40)
    assert p["chance"] == pytest.approx(1 - math.exp(-1 / 80))
    assert p["min_trial_hit_rate"] == pytest.approx(0.5)
    assert bench.delay_text(p["first_delay_s"]) == "0.30 (0.50)"
    assert bench.delay_text(p["confirm_delay_s"]) == "0.75 (0.90)"


class FakeSubscriber:
    """What Recorder needs of a Subscriber: recv(timeout) until the messages run out, then None."""

    def __init__(self, messages):
        self.messages = list(messages)
        self.bad_messages, self.gaps, self.closed = 0, [], False

    def recv(self, timeout=None):
        return self.messages.pop(0) if self.messages else None

    def close(self):
        self.closed = True


def test_recorder_skips_types_it_does_not_know(bench):
    from dataclasses import dataclass

    from actseg.protocol import Boundary, StreamClosed, Update

    @dataclass
    class StreamProfile:          # stands for a message type added to the protocol after this script
        stream: str
        seq: int
        profile: str

    msgs = [Update("a", 1, 1, 0, 30, np.zeros(2), np.zeros(2)), StreamProfile("a", 2, "calibrated"),
            Boundary("a", 1, 3, "a:40", 40, 0.4, 0.9, 0, True, True), StreamClosed("a", 1, 4, 120, "close")]
    rec = bench.Recorder("unused", ["a"], subscriber=FakeSubscriber(msgs))
    rec._run()                    # returns once every stream is closed
    counters = rec.stop()
    assert counters["unknown_types"] == {"StreamProfile": 1}
    assert counters["types"] == {"Update": 1, "StreamProfile": 1, "Boundary": 1, "StreamClosed": 1}
    assert [(b["id"], b["frame"]) for b in rec.boundaries["a"]] == [("a:40", 40)]
    assert [(f, n) for _, f, n in rec.updates["a"]] == [(0, 2)]
    assert rec.closed["a"]["frames"] == 120 and rec.sub.closed


def test_subscriber_drops_undecodable_types_rather_than_raising():
    """Recorder relies on this: today's protocol refuses a type it does not know with ProtocolError, which the
    Subscriber counts in bad_messages instead of raising."""
    import msgpack

    from actseg.client.subscriber import Subscriber
    from actseg.protocol import PUBLISH, ProtocolError, decode

    payload = msgpack.packb({"type": "from_the_future", "stream": "a", "seq": 2})
    with pytest.raises(ProtocolError):
        decode(payload, PUBLISH)
    sub = Subscriber("inproc://test-bench-live-labels", ["a"])
    try:
        pending = []
        sub._accept([b"a", payload], pending)
        assert pending == [] and sub.bad_messages == 1
    finally:
        sub.close()
