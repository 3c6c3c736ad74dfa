"""Human annotation files: block labels (committed mocap6 label files), CSVs of times, key-press JSON."""
import json

import numpy as np
import pytest

from actseg.service.evaluation import (label_boundary_times, load_human, parse_labels, parse_times_csv,
                                       presses_to_events, read_label_file)
from actseg.service.evaluation.annotations import KeyPresses, keypresses_from_obj, write_times_csv
from tests.helpers import DATA

LABELS = DATA / "labels"


def test_label_changes_are_boundaries_at_block_starts():
    labels = parse_labels("1 1 2 2\n2 3\t3")
    # changes entering blocks 2 and 5: raw frames 24 and 60 at 120 Hz
    assert label_boundary_times(labels).tolist() == pytest.approx([0.2, 0.5])
    assert label_boundary_times(labels, block_frames=12, fps=60.0).tolist() == pytest.approx([0.4, 1.0])
    assert label_boundary_times([4, 4, 4]).size == 0


def test_committed_label_file_13_29():
    ann = read_label_file(LABELS / "13_29.txt")
    assert ann.labels.size == 383                      # floor(4592 / 12) + 1 blocks
    assert ann.boundary_times.tolist() == pytest.approx([3.9, 10.1, 16.0, 22.5, 31.7])
    segs = ann.segments()
    assert [s[2] for s in segs] == [1, 6, 5, 10, 4, 3]  # JumpJack, Twist, ArmCircle, ToeTouchOneHand, ...
    assert segs[0][:2] == pytest.approx((0.0, 3.9))
    assert segs[-1][:2] == pytest.approx((31.7, 38.3))


def test_committed_label_file_14_14_via_load_human():
    ann = load_human(LABELS / "14_14.txt")
    assert ann.labels.size == 388
    assert ann.boundary_times.tolist() == pytest.approx([3.8, 8.7, 13.4, 19.0, 29.8])
    assert [s[2] for s in ann.segments()] == [1, 2, 3, 4, 5, 6]


def test_bad_label_file():
    with pytest.raises(ValueError):
        parse_labels("1 2 x")
    with pytest.raises(ValueError):
        parse_labels("  \n")


def test_csv_of_times(tmp_path):
    assert parse_times_csv("2.5\n# comment\n\n1.25\n").tolist() == [1.25, 2.5]
    assert parse_times_csv("observer,time\na,3.0\nb,1.5\n").tolist() == [1.5, 3.0]
    assert parse_times_csv("time\n0.7\n").tolist() == [0.7]
    assert parse_times_csv("").size == 0
    with pytest.raises(ValueError):
        parse_times_csv("start,end\n1,2\n")
    path = tmp_path / "h.csv"
    write_times_csv(path, [2.0, 0.5])
    assert load_human(path).tolist() == [0.5, 2.0]


def test_keypress_shapes_and_event_series(tmp_path):
    obj = {"observers": [{"name": "A", "trials": [[0.5, 1.0], [1.02]]}, {"name": "B", "trials": [[0.0, 9.9]]}],
           "duration": 2.0}
    kp = keypresses_from_obj(obj)
    assert kp.names == ["A/1", "A/2", "B/1"]
    assert kp.duration == 2.0
    X = presses_to_events(kp, dt=0.1, T=20)
    assert X.shape == (20, 3)
    assert np.flatnonzero(X[:, 0]).tolist() == [5, 10]
    assert np.flatnonzero(X[:, 1]).tolist() == [10]     # 1.02 s rounds to frame 10
    assert np.flatnonzero(X[:, 2]).tolist() == [0]      # 9.9 s is past the end: dropped
    # two presses of one trial in one frame are one event
    assert presses_to_events([[0.50, 0.52]], dt=0.1, T=10).sum() == 1
    assert keypresses_from_obj({"presses": [[1.0], [2.0]]}).n_channels == 2
    path = tmp_path / "kp.json"
    path.write_text(json.dumps([[1.0, 2.0], [1.1]]))
    loaded = load_human(path)
    assert isinstance(loaded, KeyPresses)
    assert loaded.presses_per_channel().tolist() == [2, 1]
    with pytest.raises(ValueError):
        keypresses_from_obj({"trials": []})
