"""CSV and NPZ: time column -> dt, fps fallback, round trips, malformed files."""
from __future__ import annotations


import numpy as np
import pytest

from actseg.client.readers import Recording, RecordingError, load_recording, write_csv, write_npz
from tests.helpers import DATA

CMU_DATA = DATA / "cmu"


def test_csv_time_column_gives_dt_and_timestamps(tmp_path):
    p = tmp_path / "a.csv"
    # jittered timestamps at ~100 Hz: dt is the median step
    p.write_text("t,lknee,rknee\n0.000,0.1,0.2\n0.010,0.11,0.21\n0.021,0.12,0.22\n0.030,,0.23\n0.040,0.14,0.24\n")
    rec = load_recording(p)
    assert rec.channels == ["lknee", "rknee"]
    assert rec.dt == pytest.approx(0.010)
    np.testing.assert_allclose(rec.timestamps, [0, 0.01, 0.021, 0.03, 0.04])
    assert np.isnan(rec.X[3, 0]) and rec.X[3, 1] == pytest.approx(0.23)
    np.testing.assert_allclose(rec.X[[0, 1, 2, 4], 0], [0.1, 0.11, 0.12, 0.14])


def test_csv_without_time_needs_fps(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text("elbow\n10\n20\n")
    with pytest.raises(RecordingError, match="no time column.*pass fps="):
        load_recording(p)
    rec = load_recording(p, fps=50, degrees=True)
    assert rec.dt == pytest.approx(0.02) and rec.timestamps is None
    np.testing.assert_allclose(rec.X[:, 0], np.deg2rad([10, 20]))


def test_csv_degrees_leave_translations_alone(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text("time,root.tx,root.rx\n0,100,90\n0.5,101,180\n")
    rec = load_recording(p, degrees=True)
    np.testing.assert_allclose(rec.X, [[100, np.pi / 2], [101, np.pi]])


def test_csv_round_trip_real_data(tmp_path):
    rec = load_recording(CMU_DATA / "86_01_excerpt.amc")
    write_csv(tmp_path / "86.csv", rec)
    back = load_recording(tmp_path / "86.csv")
    assert back.channels == rec.channels
    np.testing.assert_array_equal(back.X, rec.X)            # repr precision: exact
    assert back.dt == pytest.approx(rec.dt, rel=1e-12)
    np.testing.assert_allclose(back.timestamps, np.arange(360) / 120)


def test_csv_round_trip_nan_and_no_time(tmp_path):
    X = np.array([[0.5, np.nan], [0.25, 1.0]])
    write_csv(tmp_path / "b.csv", Recording(X=X, dt=0.1, channels=["a", "b"]), time_column=False)
    assert (tmp_path / "b.csv").read_text().splitlines() == ["a,b", "0.5,", "0.25,1.0"]
    back = load_recording(tmp_path / "b.csv", fps=10)
    np.testing.assert_array_equal(back.X, X)


def test_csv_errors(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("time,a,b\n0,1,2\n0.1,1\n")
    with pytest.raises(RecordingError, match=r"bad.csv line 3: 2 values, the header has 3 columns"):
        load_recording(p)
    p.write_text("time,a,b\n0,1,2\n0.1,1,x2\n")
    with pytest.raises(RecordingError, match=r"bad.csv line 3: column 'b' is 'x2', expected a number"):
        load_recording(p)
    p.write_text("time,a\n0,1\n0.1,1\n0.1,2\n")
    with pytest.raises(RecordingError, match=r"bad.csv line 4: time 0.1 does not increase"):
        load_recording(p)
    p.write_text("1,2\n3,4\n")
    with pytest.raises(RecordingError, match=r"bad.csv line 1: expected a header row of channel names"):
        load_recording(p)


def test_npz_round_trip(tmp_path):
    rec = load_recording(CMU_DATA / "13_29_excerpt.amc", channels="arms,knees")
    rec.timestamps = np.arange(rec.n_frames) * rec.dt + 5.0
    write_npz(tmp_path / "r.npz", rec)
    back = load_recording(tmp_path / "r.npz")
    assert back.channels == rec.channels and back.dt == rec.dt
    np.testing.assert_array_equal(back.X, rec.X)
    np.testing.assert_array_equal(back.timestamps, rec.timestamps)
    np.testing.assert_array_equal(back.angle_mask, rec.angle_mask)


def test_npz_keeps_lengths_out_of_unwrapping(tmp_path):
    # root translation in a real file moves more than pi between frames would never be an angle: the angle
    # mask (or the names) keeps it from being unwrapped; the mask declares 'knee' an angle
    X = np.array([[0.0, 0.0], [5.0, 5.0], [10.0, 10.0]])
    write_npz(tmp_path / "m.npz", Recording(X=X, dt=0.1, channels=["root.tx", "knee"], angle_mask=[False, True]))
    back = load_recording(tmp_path / "m.npz")
    np.testing.assert_array_equal(back.X[:, 0], X[:, 0])
    np.testing.assert_allclose(back.X[:, 1], np.unwrap(X[:, 1]))


def test_npz_minimal_and_errors(tmp_path):
    np.savez(tmp_path / "m.npz", X=np.ones((4, 2)), dt=0.5)
    rec = load_recording(tmp_path / "m.npz")
    assert rec.channels == ["ch0", "ch1"] and rec.dt == 0.5
    np.savez(tmp_path / "bad.npz", Y=np.ones(3))
    with pytest.raises(RecordingError, match=r"bad.npz: no array 'X' \(found: Y\)"):
        load_recording(tmp_path / "bad.npz")
    np.savez(tmp_path / "bad.npz", X=np.ones((4, 2)), dt=0.5, channels=np.array(["a"]))
    with pytest.raises(RecordingError, match="1 channel names for 2 columns"):
        load_recording(tmp_path / "bad.npz")
    np.savez(tmp_path / "bad.npz", X=np.ones((4, 2)))
    with pytest.raises(RecordingError, match="pass fps="):
        load_recording(tmp_path / "bad.npz")
    np.savez(tmp_path / "obj.npz", X=np.array([{"a": 1}], dtype=object), dt=0.5)
    with pytest.raises(RecordingError, match="obj.npz"):                # never unpickled
        load_recording(tmp_path / "obj.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(RecordingError, match="junk.npz: not a readable .npz archive"):
        load_recording(tmp_path / "junk.npz")


def test_unknown_extension_and_missing_file(tmp_path):
    with pytest.raises(ValueError, match=r"unknown capture format '.txt'"):
        load_recording(tmp_path / "x.txt")
    with pytest.raises(FileNotFoundError):
        load_recording(tmp_path / "x.csv")
