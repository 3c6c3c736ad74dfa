"""Boundary-event policy on constructed q sequences: every publication checked by hand.

``q_rows(T, D, marg)`` builds q_t(0..D) from a table of "marginal of frame f as seen at time t": marg[(t, f)]
(missing entries are 0; frame 0 is 1 at every lag, as the engine reports).
"""
from __future__ import annotations

import numpy as np
import pytest

from actseg.service.online.boundary_detector import (DEFAULT_LAG_S, DEFAULT_WINDOW_S, BoundaryEvent, BoundaryEventDetector,
                                          EventSettings)


def q_rows(T: int, D: int, marg: dict) -> np.ndarray:
    Q = np.zeros((T, D + 1))
    for t in range(T):
        for d in range(min(D, t) + 1):
            f = t - d
            Q[t, d] = 1.0 if f == 0 else marg.get((t, f), 0.0)
    return Q


def as_tuples(pubs):
    return [(e.id, e.frame, round(e.p, 12), e.revision, e.final, e.confirmed, e.emitted_at) for e in pubs]


def one_boundary_at_5():
    """Frame 5's marginal grows with the lag; frames 4 and 6 hold a little of the mass."""
    m = {(5, 5): 0.2,
         (6, 5): 0.45, (6, 6): 0.1,
         (7, 4): 0.05, (7, 5): 0.7, (7, 6): 0.05,
         (8, 4): 0.05, (8, 5): 0.75, (8, 6): 0.05,
         (9, 5): 0.8, (9, 6): 0.1,
         (10, 6): 0.1, (11, 6): 0.3}
    return m


def test_settings_are_checked_and_converted_from_seconds():
    with pytest.raises(ValueError, match="window must be in 1..lag"):
        EventSettings(lag=3, window=5)
    with pytest.raises(ValueError, match="off_threshold"):
        EventSettings(lag=3, window=2, on_threshold=0.4, off_threshold=0.5)
    with pytest.raises(ValueError, match="trigger"):
        EventSettings(lag=3, window=2, trigger="peak")
    s = EventSettings.from_seconds(1 / 30)
    assert (s.lag, s.window, s.revise_shift) == (round(DEFAULT_LAG_S * 30), round(DEFAULT_WINDOW_S * 30), 2)
    assert EventSettings.from_seconds(1 / 120, lag_s=0.1, window_s=0.5).window == 13   # capped at lag + 1
    assert EventSettings.from_seconds(1 / 30, lag_s=0.0).window == 1
    s = EventSettings.for_stream(30, 1 / 120, t0=1.5)
    assert (s.lag, s.window, s.revise_shift, s.dt, s.t0) == (30, 31, 6, 1 / 120, 1.5)
    assert EventSettings.for_stream(180, 1 / 120).window == 60


def test_scan_opens_revises_and_finalises_one_event():
    D, W = 4, 3
    Q = q_rows(12, D, one_boundary_at_5())
    det = BoundaryEventDetector(EventSettings(lag=D, window=W, dt=0.1, t0=2.0))
    pubs = det.feed_block(0, Q)
    # t=6: window [4,6] around 5 holds 0.45 + 0.1 = 0.55 (centre 6, window [5,6], ties: frame 5 is heavier)
    # t=7: p = 0.05 + 0.7 + 0.05 = 0.8, confirmed now; t=8: 0.85, less than 0.1 from 0.8, not published;
    # t=9: frame 4 kept its lag-4 value 0.05, p = 0.95; t=10: frame 6 reaches lag 4, final p = 0.05 + 0.8 + 0.1
    assert as_tuples(pubs) == [(0, 5, 0.55, 0, False, True, 6), (0, 5, 0.8, 1, False, True, 7),
                               (0, 5, 0.95, 2, False, True, 9), (0, 5, 0.95, 3, True, True, 10)]
    assert pubs[0].time == pytest.approx(2.5)
    assert det.open == [] and det.flush() == []
    # frame 6's later marginal (0.3 at t=11) is owned by event 0: nothing is announced twice


def test_single_frame_threshold_would_miss_what_the_event_finds():
    """Spread mass: no single frame reaches 0.5 at lag D, the span does (the reason for spans)."""
    D = 3
    m = {}
    for t in range(10, 15):
        m[(t, 10)] = m[(t, 11)] = 0.3   # 0.6 on two frames, 0.3 each
    Q = q_rows(16, D, m)
    assert Q[D + 1:, D].max() == 0.3     # (q_3(3) = 1 is frame 0)
    pubs = BoundaryEventDetector(EventSettings(lag=D, window=2)).feed_block(0, Q)
    final = [e for e in pubs if e.final]
    assert [(e.frame, round(e.p, 12), e.confirmed, e.emitted_at) for e in final] == [(10, 0.6, True, 14)]


def test_an_event_whose_mass_fades_is_retracted():
    D, W = 3, 3
    m = {(t, 5): v for t, v in zip(range(5, 9), (0.3, 0.6, 0.4, 0.2))}
    pubs = BoundaryEventDetector(EventSettings(lag=D, window=W)).feed_block(0, q_rows(12, D, m))
    # opens at t=6 (span [4,6] centred on frame 5: 0.6), drops below confirm at t=7 (published: confirmed
    # flips), moves by 0.2 at t=8, final at t = 6 + 3 with frame 5's lag-3 value
    assert as_tuples(pubs) == [(0, 5, 0.6, 0, False, True, 6), (0, 5, 0.4, 1, False, False, 7),
                               (0, 5, 0.2, 2, False, False, 8), (0, 5, 0.2, 3, True, False, 9)]


def test_mass_moving_next_door_moves_the_event_keeping_its_id():
    D, W = 6, 3
    m = {(6, 5): 0.6, (7, 5): 0.3, (8, 5): 0.1, (9, 5): 0.1, (10, 5): 0.1, (11, 5): 0.1}
    m.update({(7, 7): 0.1, (8, 7): 0.7, (9, 7): 0.8, (10, 7): 0.8, (11, 7): 0.8, (12, 7): 0.8, (13, 7): 0.8})
    pubs = BoundaryEventDetector(EventSettings(lag=D, window=W)).feed_block(0, q_rows(16, D, m))
    ids = {e.id for e in pubs}
    assert ids == {0}
    # t=6 opens [4,6] at 5; t=7: p = 0.3, frame 5 -> published (confirmed flips); t=8: window [7,8] around 7
    # reaches 0.7 while event 0 holds 0.1 < on_threshold and lies within W of it: the event moves to [7,8]
    assert [(e.frame, e.revision, e.emitted_at) for e in pubs[:3]] == [(5, 0, 6), (5, 1, 7), (7, 2, 8)]
    last = pubs[-1]
    assert last.final and last.confirmed and last.frame == 7 and last.emitted_at == 8 + D
    assert last.p == pytest.approx(0.8)


def test_two_boundaries_two_events_in_order():
    D, W = 4, 3
    m = one_boundary_at_5()
    m.update({(t + 20, f + 20): v for (t, f), v in one_boundary_at_5().items()})
    pubs = BoundaryEventDetector(EventSettings(lag=D, window=W)).feed_block(0, q_rows(34, D, m))
    finals = [(e.id, e.frame, e.emitted_at) for e in pubs if e.final]
    assert finals == [(0, 5, 10), (1, 25, 30)]
    for i in (0, 1):
        revs = [e.revision for e in pubs if e.id == i]
        assert revs == list(range(len(revs)))


def test_lag_zero_publishes_final_events_at_once():
    Q = q_rows(6, 0, {(3, 3): 0.7, (4, 4): 0.2})
    pubs = BoundaryEventDetector(EventSettings(lag=0, window=1)).feed_block(0, Q)
    assert as_tuples(pubs) == [(0, 3, 0.7, 0, True, True, 3)]


def test_frame_zero_is_never_announced_and_frames_must_come_in_order():
    det = BoundaryEventDetector(EventSettings(lag=2, window=2))
    assert det.feed(0, np.array([1.0, 0.0, 0.0])) == []
    assert det.feed(1, np.array([0.0, 1.0, 0.0])) == []       # frame 0's mass at lag 1
    with pytest.raises(ValueError, match="expected frame 2"):
        det.feed(3, np.zeros(3))
    with pytest.raises(ValueError, match="q_t"):
        det.feed(2, np.zeros(2))


def test_flush_finalises_open_events_with_current_values():
    D, W = 4, 3
    m = {k: v for k, v in one_boundary_at_5().items() if k[0] <= 8}
    det = BoundaryEventDetector(EventSettings(lag=D, window=W))
    det.feed_block(0, q_rows(9, D, m))
    (e,) = det.flush()
    assert (e.id, e.frame, e.final, e.emitted_at) == (0, 5, True, 8) and e.p == pytest.approx(0.85)


def test_recent_trigger_with_hysteresis():
    """trigger="recent": P(r_t < W) given directly; one crossing of on_threshold is one event."""
    D, W = 3, 2
    s = EventSettings(lag=D, window=W, trigger="recent", on_threshold=0.5, off_threshold=0.2)
    det = BoundaryEventDetector(s)
    mass = [1.0, 1.0, 0.1, 0.6, 0.4, 0.6, 0.1, 0.1, 0.7, 0.0, 0.0, 0.0, 0.0]
    q = np.zeros(D + 1)
    q[0] = 0.6
    opened = []
    for t, mt in enumerate(mass):
        rl = np.array([mt, 0.0, 1.0 - mt])     # P(r_t = 0) = m_t, so P(r_t < 2) = m_t
        for e in det.feed(t, q, rl):
            if e.revision == 0:
                opened.append((t, e.id))
    # frames 0, 1: disarmed (frame 0's boundary); t=3 opens; 0.6 at t=5 does not (not re-armed: 0.4 >= 0.2);
    # 0.1 at t=6 re-arms; t=8 opens the second
    assert opened == [(3, 0), (8, 1)]


def test_events_are_plain_values():
    e = BoundaryEvent(3, 10, 0.5, 0.7, 1, False, True, 12)
    assert e == BoundaryEvent(3, 10, 0.5, 0.7, 1, False, True, 12)
    with pytest.raises(AttributeError):
        e.frame = 11
