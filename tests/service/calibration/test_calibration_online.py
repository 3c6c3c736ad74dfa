"""AutoCalibratingSegmenter: buffer, calibrate on the first N seconds, build, replay; after the switch its output
is exactly a plain OnlineSegmenter's built from the same calibrated profile, frame by frame and block by block."""

import numpy as np
import pytest

from actseg.service.calibration import Profile
from actseg.service.online import DEFAULT_MAX_HYPOTHESES, OnlineSegmenter
from actseg.service.calibration.auto_segmenter import AutoCalibratingSegmenter
from tests.helpers import DATA

EXCERPT = DATA / "evaluation" / "14_14_arms_30hz.npz"
BUDGET = {"orders": (3,), "refine_orders": 1, "max_refine_evals": 30}


@pytest.fixture(scope="module")
def excerpt():
    with np.load(EXCERPT) as d:
        return d["X"].astype(float), float(d["dt"])


@pytest.fixture(scope="module")
def calibrated(excerpt):
    X, dt = excerpt
    seg = AutoCalibratingSegmenter(8, dt, calibrate_seconds=4.0, lag=12, calibration=BUDGET)
    blocks = [seg.run(X[i:i + 7]) for i in range(0, X.shape[0], 7)]
    return seg, blocks


def test_blocks_equal_a_plain_segmenter_from_the_same_profile(excerpt, calibrated):
    X, dt = excerpt
    seg, blocks = calibrated
    # nothing is emitted until 4 s (120 frames) are buffered; the block that completes them emits all of them
    sizes = [b.shape[0] for b in blocks]
    switch = next(i for i, n in enumerate(sizes) if n)
    assert all(n == 0 for n in sizes[:switch]) and sum(sizes[:switch + 1]) == 7 * (switch + 1)
    assert 7 * (switch + 1) >= 120 > 7 * switch
    Q = np.vstack(blocks)
    assert Q.shape == (300, 13)
    plain = OnlineSegmenter(seg.profile.model(8, dt), hazard=seg.profile.hazard(dt), lag=12,
                            max_hypotheses=DEFAULT_MAX_HYPOTHESES)   # the profile leaves it to the engine
    np.testing.assert_array_equal(Q, plain.run(X))
    assert seg.calibrated and seg.profile.granularity == "movements" and seg.profile.order == 3
    assert seg.calibration.T == 120                       # calibrated on exactly the first 4 s
    assert seg.profile.fps == pytest.approx(30.0)
    assert np.all((np.asarray(seg.profile.noise_sd) > 1e-3) & (np.asarray(seg.profile.noise_sd) < 3e-2))


def test_frame_by_frame_updates(excerpt, calibrated):
    X, dt = excerpt
    ref, _ = calibrated
    seg = AutoCalibratingSegmenter(8, dt, calibrate_seconds=4.0, lag=12, calibration=BUDGET)
    counts, updates = [], []
    for x in X:
        out = seg.update(x)
        counts.append(len(out))
        updates += out
    assert counts[:119] == [0] * 119 and counts[119] == 120 and set(counts[120:]) == {1}
    assert [u.frame for u in updates] == list(range(300))
    np.testing.assert_array_equal(seg.profile.noise_sd, ref.profile.noise_sd)   # same window, same fit
    plain = ref.profile.segmenter(8, dt, lag=12)
    for u, x in zip(updates, X):
        v = plain.update(x)
        np.testing.assert_array_equal(u.lag_probs, v.lag_probs)
        assert u.log_evidence == v.log_evidence


def test_with_a_profile_there_is_no_buffering(excerpt, tmp_path):
    X, dt = excerpt
    prof = Profile(order=2, noise_sd=0.01, coef_var=1e4, fps=30.0, mean_segment_s=0.8, lag=5)
    seg = AutoCalibratingSegmenter(8, dt, profile=Profile.load(prof.save(tmp_path / "p.toml")))
    assert seg.calibrated and seg.update(X[0])[0].frame == 0
    Q = seg.run(X[1:50])
    np.testing.assert_array_equal(Q, prof.segmenter(8, dt).run(X[:50])[1:])


def test_short_stream_finish_and_nan_policy(excerpt):
    X, dt = excerpt
    seg = AutoCalibratingSegmenter(8, dt, calibrate_seconds=60.0, calibration=BUDGET, on_nan="missing")
    Y = X[:90].copy()
    Y[10, 3] = np.nan                                      # a partial frame is missing as a whole
    assert seg.run(Y).shape == (0, 31)
    Q = seg.finish(per_frame=False)
    assert Q.shape == (90, 31) and seg.segmenter.missing_frames == 1
    strict = AutoCalibratingSegmenter(8, dt, calibrate_seconds=2.0)
    with pytest.raises(ValueError, match="NaN"):
        strict.update(Y[10])
    with pytest.raises(ValueError, match="shape"):
        strict.update(np.zeros(3))
    with pytest.raises(ValueError, match="too few"):
        strict.update(X[0])
        strict.finish()
