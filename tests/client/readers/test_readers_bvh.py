"""BVH: hierarchy parsing, Euler channel orders, Frame Time, round trip, malformed files."""
from __future__ import annotations

import numpy as np
import pytest

from actseg.client.readers import Recording, RecordingError, load_recording, write_bvh

# A small hand-written BVH in the common layout: root with 6 channels, Zrotation Xrotation Yrotation order,
# an End Site, a joint with another order.
BVH = """HIERARCHY
ROOT Hips
{
\tOFFSET 0.00 0.00 0.00
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT RightArm
\t{
\t\tOFFSET -5.0 0.0 0.0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT RightForeArm
\t\t{
\t\t\tOFFSET -10.0 0.0 0.0
\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET -8.0 0.0 0.0
\t\t\t}
\t\t}
\t}
\tJOINT LeftArm
\t{
\t\tOFFSET 5.0 0.0 0.0
\t\tCHANNELS 3 Yrotation Xrotation Zrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 8.0 0.0 0.0
\t\t}
\t}
}
MOTION
Frames: 4
Frame Time: 0.008333
1.0 90.0 -2.5 10.0 20.0 30.0 -45.0 5.0 170.0 90.0 0.0 0.0 1.0 2.0 3.0
1.1 90.5 -2.4 11.0 21.0 31.0 -46.0 5.5 179.0 91.0 0.0 0.0 1.5 2.5 3.5
1.2 91.0 -2.3 12.0 22.0 32.0 -47.0 6.0 -172.0 92.0 0.0 0.0 2.0 3.0 4.0
1.3 91.5 -2.2 13.0 23.0 33.0 -48.0 6.5 -163.0 93.0 0.0 0.0 2.5 3.5 4.5
"""


@pytest.fixture
def bvh_path(tmp_path):
    p = tmp_path / "walk.bvh"
    p.write_text(BVH)
    return p


def test_bvh_channels_dt_and_values(bvh_path):
    rec = load_recording(bvh_path)
    assert rec.channels == ["Hips.Xposition", "Hips.Yposition", "Hips.Zposition",
                            "Hips.Zrotation", "Hips.Xrotation", "Hips.Yrotation",
                            "RightArm.Zrotation", "RightArm.Xrotation", "RightArm.Yrotation",
                            "RightForeArm.Zrotation", "RightForeArm.Xrotation", "RightForeArm.Yrotation",
                            "LeftArm.Yrotation", "LeftArm.Xrotation", "LeftArm.Zrotation"]
    assert rec.X.shape == (4, 15)
    assert rec.dt == pytest.approx(0.008333)
    # positions are lengths: as in the file
    np.testing.assert_allclose(rec.X[:, 1], [90.0, 90.5, 91.0, 91.5])
    np.testing.assert_allclose(rec.X[0, 3:6], np.deg2rad([10, 20, 30]))
    # RightArm.Yrotation crosses 180 degrees (170, 179, -172, -163) and is unwrapped
    np.testing.assert_allclose(rec.X[:, 8], np.deg2rad([170, 179, 188, 197]), atol=1e-12)
    raw = load_recording(bvh_path, unwrap=False)
    assert raw.X[2, 8] == pytest.approx(np.deg2rad(-172))


def test_bvh_presets(bvh_path):
    assert load_recording(bvh_path, channels="shoulders").channels == [
        "RightArm.Zrotation", "RightArm.Xrotation", "RightArm.Yrotation",
        "LeftArm.Yrotation", "LeftArm.Xrotation", "LeftArm.Zrotation"]
    assert load_recording(bvh_path, channels="elbows").channels == [
        "RightForeArm.Zrotation", "RightForeArm.Xrotation", "RightForeArm.Yrotation"]


def test_bvh_round_trip(tmp_path, bvh_path):
    rec = load_recording(bvh_path)
    write_bvh(tmp_path / "copy.bvh", rec)
    back = load_recording(tmp_path / "copy.bvh")
    assert back.channels == rec.channels
    assert back.dt == rec.dt
    np.testing.assert_allclose(back.X, rec.X, rtol=0, atol=1e-12)


def test_bvh_round_trip_random(tmp_path):
    rng = np.random.default_rng(1)
    X = np.cumsum(rng.normal(0, 0.05, size=(200, 7)), axis=0)
    rec = Recording(X=X, dt=1 / 60, channels=["Root.Xposition", "Root.Zrotation", "Root.Yrotation",
                                              "Root.Xrotation", "Knee.Xrotation", "Elbow.Yrotation",
                                              "Elbow.Xrotation"])
    write_bvh(tmp_path / "r.bvh", rec)
    back = load_recording(tmp_path / "r.bvh")
    np.testing.assert_allclose(back.X, X, atol=1e-12)
    assert back.dt == pytest.approx(1 / 60, rel=1e-9)


def test_write_bvh_rejects_non_bvh_names(tmp_path):
    with pytest.raises(ValueError, match="not a BVH channel"):
        write_bvh(tmp_path / "x.bvh", Recording(X=np.zeros((2, 1)), dt=0.1, channels=["knee.rx"]))
    with pytest.raises(ValueError, match="not adjacent"):
        write_bvh(tmp_path / "x.bvh", Recording(X=np.zeros((2, 3)), dt=0.1,
                                                channels=["A.Xrotation", "B.Xrotation", "A.Yrotation"]))


def _broken(tmp_path, old, new):
    assert old in BVH
    p = tmp_path / "bad.bvh"
    p.write_text(BVH.replace(old, new, 1))
    return p


def test_error_short_motion_line(tmp_path):
    p = _broken(tmp_path, "1.2 91.0 -2.3 12.0", "1.2 91.0 12.0")
    with pytest.raises(RecordingError, match=r"bad.bvh line 35 \(frame 2\): 14 values, the hierarchy has 15 channels"):
        load_recording(p)


def test_error_fewer_frames_than_declared(tmp_path):
    p = _broken(tmp_path, "Frames: 4", "Frames: 6")
    with pytest.raises(RecordingError, match=r"line 37: file ends after 4 frames, 'Frames:' says 6"):
        load_recording(p)


def test_error_not_a_number(tmp_path):
    p = _broken(tmp_path, "1.1 90.5", "1.1 abc")
    with pytest.raises(RecordingError, match=r"line 34 \(frame 1\): value 'abc' is not a number"):
        load_recording(p)


def test_error_channels_count(tmp_path):
    p = _broken(tmp_path, "CHANNELS 3 Yrotation Xrotation Zrotation", "CHANNELS 3 Yrotation Xrotation")
    with pytest.raises(RecordingError, match=r"line 23: CHANNELS says 3 channels but lists 2"):
        load_recording(p)


def test_error_unbalanced_braces(tmp_path):
    p = _broken(tmp_path, "\t}\n}\nMOTION", "\t}\nMOTION")
    with pytest.raises(RecordingError, match=r"MOTION before the hierarchy's blocks are closed"):
        load_recording(p)


def test_error_missing_frame_time(tmp_path):
    p = _broken(tmp_path, "Frame Time: 0.008333", "FrameTime 0.008333")
    with pytest.raises(RecordingError, match=r"line 32: expected 'Frame Time: \.\.\.'"):
        load_recording(p)


def test_error_not_a_bvh(tmp_path):
    p = tmp_path / "x.bvh"
    p.write_text("hello\n")
    with pytest.raises(RecordingError, match=r"x.bvh line 1: expected 'HIERARCHY'"):
        load_recording(p)
