"""Issue 16 items 10 and 11 with a real `actseg serve` on 127.0.0.1.

Log floods: the daemon's log is limited per event kind, not per stream name: heartbeats for thousands of
ever-new unknown names, and open/close churn, write a bounded number of lines (the rest are counted in one
"similar messages suppressed" line per kind and window), and every message is still answered.

Counters: a stream opened at first_counter 2^63-3 takes frames up to counter 2^63-2 (its next counter is then
2^63-1, the protocol's maximum); a frame that would move it past is refused with OUT_OF_RANGE, an open at 2^63-1
too, and list_streams keeps answering with numbers in range for every control client."""
from __future__ import annotations

import time

import numpy as np
import pytest
import zmq

from actseg.client.control import ControlClient
from actseg.client.errors import DaemonError
from actseg.client.rig import RigPublisher
from actseg.protocol import ErrorCode, Heartbeat, encode
from actseg.protocol.limits import MAX_COUNTER

# The conftest's daemon, one for the module, with the default configuration. The tests share it: each closes the
# streams it opens; the churn test counts its own kinds of log lines and errors (the counter test writes a few
# lines of other kinds, far from the churn test's bound on all lines).
DAEMON = {"config": {}}


def _lines(d, msg):
    return [r for r in d.logs() if r.get("msg") == msg]


def test_unknown_names_and_open_close_churn_do_not_flood_the_log(daemon):
    d = daemon
    ctx = zmq.Context()
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(d.ingest)
    names = 3000
    for k in range(names):
        sock.send(encode(Heartbeat(f"ghost-{k}")))
    answered = 0
    deadline = time.monotonic() + 60
    while answered < names and time.monotonic() < deadline:
        if sock.poll(1000):
            sock.recv()
            answered += 1
    sock.close()
    ctx.term()
    assert answered == names                                          # every one is still answered
    with RigPublisher(d.ingest, timeout=30) as rig:
        for k in range(60):
            rig.open(f"churn-{k}", 2, 0.01, order=1, noise_sd=0.1, coef_var=10.0, hazard=0.01, lag=3,
                     max_hypotheses=4, calibrate=False)
            rig.close_stream(f"churn-{k}")
    time.sleep(0.3)
    assert len(_lines(d, "heartbeat for a stream that is not open")) <= 10
    assert len(_lines(d, "stream opened")) <= 10 and len(_lines(d, "stream closed")) <= 10
    assert len(d.lines) < 100, len(d.lines)
    assert d.metric("actseg_errors_sent_total", 'code="UNKNOWN_STREAM"') == names


def test_counters_stay_in_the_protocol_s_range(daemon):
    d = daemon
    with RigPublisher(d.ingest, timeout=30) as rig:
        settings = dict(order=1, noise_sd=0.1, coef_var=10.0, hazard=0.01, lag=3, max_hypotheses=4,
                        calibrate=False)
        with pytest.raises(DaemonError) as info:
            rig.open("top", 2, 0.01, first_counter=MAX_COUNTER, **settings)
        assert info.value.code == ErrorCode.OUT_OF_RANGE
        rig.open("edge", 2, 0.01, first_counter=MAX_COUNTER - 2, **settings)
        rig.send_batch("edge", np.zeros((2, 2)), np.arange(2) * 0.01)         # ends at counter 2^63-2
        rig.flush("edge", timeout=10)
        rig.send_batch("edge", np.zeros((1, 2)), [0.02])                      # counter 2^63-1: no room after
        with pytest.raises(DaemonError) as info:
            rig.flush("edge", timeout=10)
        assert info.value.code == ErrorCode.OUT_OF_RANGE and info.value.counter == MAX_COUNTER
        for _ in range(2):                                                   # every client, every time
            with ControlClient(d.control) as ctl:
                (row,) = ctl.list_streams()
            assert row["stream"] == "edge" and row["next_counter"] == MAX_COUNTER
        assert rig.close_stream("edge").next_counter == MAX_COUNTER
