"""Missing data as the daemon sees it: a frame-counter gap, frames that are all NaN and frames with some NaN
values. None of them is an error; each is a missing frame for the engine (time advances, no likelihood term;
partially observed frames are missing as a whole, the documented policy), the published numbers equal the
engine's on the same frames with NaN rows (the engine's missing-frame handling is checked against brute-force
enumeration in test_online_exact.py), and the metrics count them: actseg_missing_frames (all of them),
actseg_partial_frames (the partially observed ones), actseg_sequence_gaps (the counter jumps)."""
import numpy as np

from actseg.client.daemon_process import DaemonProcess
from actseg.client.rig import RigPublisher
from actseg.client.subscriber import Subscriber
from actseg.protocol import StreamClosed, Update
from actseg.service import GaussWishartPoly, OnlineSegmenter

DIMS, LAG, DT, R = 4, 6, 1 / 120, 32


def test_gaps_nan_and_partial_frames_are_missing_frames_and_counted():
    rng = np.random.default_rng(9)
    T = 160
    X = np.cumsum(rng.normal(scale=0.02, size=(T, DIMS)), axis=0)
    X[80:] += rng.normal(size=DIMS)
    full_nan = [30, 31, 32]
    partial = {50: [0], 51: [1, 2], 90: [3], 91: [0, 1, 2]}       # some but not all channels missing
    gap = range(100, 105)                                         # counters never sent
    sent = X.copy()
    sent[full_nan] = np.nan
    for t, cols in partial.items():
        sent[t, cols] = np.nan
    with DaemonProcess({"heartbeat": {"interval": 0.1}}) as d:
        base = {name: d.metric(name) for name in ("actseg_missing_frames_total", "actseg_partial_frames_total",
                                                 "actseg_sequence_gaps_total", "actseg_errors_sent_total")}
        with Subscriber(d.publish, ["holes"], report_gaps=True) as sub, RigPublisher(d.ingest) as rig:
            assert sub.wait_ready(10)
            # the paper's priors at the input's rate: every frame is one analysis frame, compared below
            rig.open("holes", DIMS, DT, lag=LAG, max_hypotheses=R, order=3, noise_sd=0.05, coef_var=160.0,
                     hazard=1 / 120, decimation=1)
            for i in range(0, T, 10):
                rows = [t for t in range(i, i + 10) if t not in gap]
                for run in np.split(np.array(rows), np.flatnonzero(np.diff(rows) != 1) + 1):
                    rig.core.streams["holes"].next_counter = int(run[0])       # skip the gap's counters
                    rig.send_batch("holes", sent[run], run * DT)
            closed = rig.close_stream("holes")
            msgs = []
            while not (msgs and isinstance(msgs[-1], StreamClosed)):
                m = sub.recv(timeout=10)
                assert m is not None
                msgs.append(m)
            assert not sub.gaps
        counts = {name: d.metric(name) - v for name, v in base.items()}
    assert closed.frames == T and closed.next_counter == T
    expected = sent.copy()
    expected[list(gap)] = np.nan
    missing_rows = np.isnan(expected).any(axis=1)
    Q = OnlineSegmenter(GaussWishartPoly(dims=DIMS, order=3, dt=DT), lag=LAG, max_hypotheses=R,
                        on_nan="missing").run(expected)
    updates = [m for m in msgs if isinstance(m, Update)]
    assert np.array_equal(np.concatenate([m.p for m in updates]), Q[:, LAG])
    ts = np.concatenate([m.ts for m in updates])
    assert np.isnan(ts[list(gap)]).all() and not np.isnan(np.delete(ts, list(gap))).any()
    assert counts == {"actseg_missing_frames_total": missing_rows.sum(),          # 3 + 4 + 5 = 12
                      "actseg_partial_frames_total": len(partial),
                      "actseg_sequence_gaps_total": 1,
                      "actseg_errors_sent_total": 0}                             # none of it is an error
    # a partially observed frame is missing as a whole: the same numbers as if all of its values were NaN
    all_nan = expected.copy()
    all_nan[list(partial)] = np.nan
    assert np.array_equal(OnlineSegmenter(GaussWishartPoly(dims=DIMS, order=3, dt=DT), lag=LAG, max_hypotheses=R,
                                          on_nan="missing").run(all_nan), Q)
