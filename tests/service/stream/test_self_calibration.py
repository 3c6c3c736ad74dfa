"""Self-calibrating streams: the switch at a fixed analysis frame, checkpoints during a calibration, failures."""
import numpy as np

from actseg.protocol import Boundary, Frames, Open, StreamProfile, Update
from actseg.service.stream import self_calibration as selfcal
from actseg.service.daemon.config import Limits, ModelDefaults
from actseg.service.stream.session import StreamSession
from actseg.service.stream.settings import resolve_settings

DT = 1 / 30          # an analysis-rate stream (decimation 1): 16 s is 480 frames


def motion(T=480, dims=3, seed=3):
    """Smooth strokes of 0.5-1.5 s with noise: what the movement level segments."""
    rng = np.random.default_rng(seed)
    X = np.zeros((T, dims))
    i = 0
    level = np.zeros(dims)
    while i < T:
        n = int(rng.integers(15, 45))
        t = np.arange(min(n, T - i))[:, None] * DT
        X[i:i + n] = level + rng.normal(size=dims) * 0.8 * t + rng.normal(size=dims) * 0.6 * t ** 2
        level = X[min(i + n, T) - 1]
        i += n
    return X + rng.normal(scale=0.003, size=X.shape)


def session(dims=3, **kw) -> StreamSession:
    limits = Limits()
    msg = Open("s", dims, DT, channels=[f"c{i}" for i in range(dims)], **kw)
    return StreamSession("s", resolve_settings(msg.settings(), ModelDefaults(), limits), limits)


def run(s, X, batch=7, start=0):
    out = []
    for i in range(start, X.shape[0], batch):
        out.extend(s.process(Frames("s", i, np.arange(i, min(i + batch, X.shape[0])) * DT, X[i:i + batch])).published)
    return out


def test_open_without_model_settings_starts_on_the_preset_and_calibrates():
    s = session()
    assert s.settings.calibrate and s.settings.granularity == "movements"
    assert s.model_settings["order"] == 3 and s.model_settings["noise_sd"] == 0.0032
    assert s.lag == 45                                   # 1.5 s at 30 Hz
    out = s.open_messages()[1:] + run(s, motion())
    profiles = [m for m in out if isinstance(m, StreamProfile)]
    assert [p.status for p in profiles] == ["preset", "calibrated"]
    assert profiles[1].frame == (300 + 90) and profiles[1].revision == 1 and profiles[1].seconds == 10.0
    assert profiles[1].order == 3 and 1e-4 < float(np.mean(profiles[1].noise_sd)) < 0.03
    # every analysis frame is published exactly once, in order, across the switch
    frames = np.concatenate([u.frame + np.arange(u.p.shape[0]) for u in out if isinstance(u, Update)])
    np.testing.assert_array_equal(frames, np.arange(480))
    # no event published after the switch names a frame before it
    switch_seq = profiles[1].seq
    assert all(b.frame >= 390 for b in out if isinstance(b, Boundary) and b.seq > switch_seq and b.revision == 0)


def test_a_checkpoint_taken_while_a_calibration_is_under_way_resumes_to_the_same_output():
    X = motion()
    ref = session()
    expected = run(ref, X) + ref.close()
    s = session()
    out = []
    # as the daemon does: admit and run, but the fit "under way" (asked for, not returned) when the state is taken
    for i in range(0, 350, 7):
        o = s.admit(Frames("s", i, np.arange(i, i + 7) * DT, X[i:i + 7]))
        if o.work is not None:
            s.finish(o, s.seg.run_finite(o.work.X))
        out.extend(o.published)
    assert s.calibration_request() is not None and s.calib_outcome is None
    restored = StreamSession.from_state(s.get_state(), Limits())
    out += run(restored, X, start=350) + restored.close()
    assert len(out) == len(expected)
    for a, b in zip(out, expected):
        assert type(a) is type(b) and a.seq == b.seq
        if isinstance(a, Update):
            np.testing.assert_array_equal(a.p, b.p)
        elif isinstance(a, (Boundary, StreamProfile)):
            assert a.to_dict().keys() == b.to_dict().keys()
            assert all(np.array_equal(a.to_dict()[k], b.to_dict()[k]) for k in a.to_dict() if k != "incarnation")


def test_a_constant_channel_is_named_and_takes_the_median_noise_scale():
    X = motion()
    X[:, 1] = 0.25                                       # a locked joint
    s = session()
    out = run(s, X) + s.close()
    profiles = [m for m in out if isinstance(m, StreamProfile)]
    assert [p.status for p in profiles] == ["calibrated"]
    assert "c1" in profiles[0].message and "constant" in profiles[0].message
    noise = np.asarray(profiles[0].noise_sd)
    assert noise[1] == np.median(noise[[0, 2]])


def test_a_calibration_that_cannot_succeed_is_an_event_and_the_stream_goes_on():
    X = np.zeros((480, 3)) + [0.1, 0.2, 0.3]             # nothing moves
    s = session()
    out = run(s, X) + s.close()
    profiles = [m for m in out if isinstance(m, StreamProfile)]
    assert [p.status for p in profiles] == ["failed"]
    assert "every channel is constant" in profiles[0].message
    assert (profiles[0].order, profiles[0].noise_sd) == (3, 0.0032)   # still the preset
    assert sum(u.p.shape[0] for u in out if isinstance(u, Update)) == 480


def test_too_few_observed_frames_fail_with_a_reason():
    X = np.full((60, 2), np.nan)
    X[::3] = 0.1
    outcome = selfcal.run_calibration("movements", X, DT, ["a", "b"])
    assert outcome.status == "failed" and "20 of 60 frames" in outcome.message


def test_fixed_settings_never_calibrate():
    s = session(order=3, noise_sd=0.01)
    assert not s.settings.calibrate and s.schedule is None
    assert s.open_messages()[1].status == "fixed"


def test_the_activity_level_takes_its_scales_from_every_frame_seen_so_far():
    X = motion(T=750, seed=5)                            # 25 s: the first activity calibration is due at 20 s
    s = session(granularity="activities")
    assert s.settings.calibrate and s.model_settings["order"] == 0
    out = run(s, X) + s.close()
    (p,) = [m for m in out if isinstance(m, StreamProfile) and m.revision == 1]
    assert p.status == "calibrated" and p.order == 0 and p.frame == 600 + 90      # at 20 s + the 3-s grace
    np.testing.assert_allclose(p.noise_sd, X[:600].std(axis=0), rtol=1e-12)     # the s.d. of frames 0..599


def test_a_released_hold_publishes_its_frames_in_few_updates_with_the_rows_of_the_settings_in_use():
    """A fit late at its switch frame (390): the daemon holds the later frames, then releases them after
    max_hold_s. They run on the preset, as one block: the same rows as a stream that never calibrates, in as few
    updates as a slice allows (many streams released at once must not flood their subscribers)."""
    X = motion()
    s, ref = session(), session(calibrate=False)
    assert ref.schedule is None and ref.model_settings == s.model_settings
    out, want = [], []
    for i in range(0, 434, 7):
        f = Frames("s", i, np.arange(i, i + 7) * DT, X[i:i + 7])
        o = s.admit(f)
        if o.work is not None:
            s.finish(o, s.seg.run_finite(o.work.X))
        out.extend(o.published)
        want.extend(ref.process(f).published)
        if i == 301:
            assert s.calibration_request() is not None       # asked for; it never returns in this test
    assert s.held == 434 - 390
    released = s.release_hold()
    updates = [m for m in released if isinstance(m, Update)]
    assert len(updates) == 1 and (updates[0].frame, updates[0].p.shape[0]) == (390, 44) and s.held == 0
    got = np.concatenate([u.p for u in out + released if isinstance(u, Update)])
    np.testing.assert_array_equal(got, np.concatenate([u.p for u in want if isinstance(u, Update)]))
