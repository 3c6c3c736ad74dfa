"""What the readers take as what, and say so: degrees vs radians, which channels are angles and unwrapped,
CSV frame and time columns, an AMC without its skeleton (issue 18, items 2, 3 and 5)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from actseg.client.cli.main import build_parser, main
from actseg.client.readers import Recording, RecordingError, load_recording, write_npz
from tests.helpers import DATA

CMU_DATA = DATA / "cmu"
AMC86 = CMU_DATA / "86_01_excerpt.amc"


def arms():
    return load_recording(AMC86, channels="arms")


def write_degrees_csv(path: Path, rec, decimals: int = 4) -> Path:
    """The excerpt's arm angles as a CSV in degrees, with a frame number and a time in milliseconds."""
    with open(path, "w") as f:
        f.write("Frame,Time (ms)," + ",".join(rec.channels) + "\n")
        for i, row in enumerate(np.rad2deg(rec.X)):
            f.write(f"{i + 1},{1000 * i / 120:.3f}," + ",".join(f"{v:.{decimals}f}" for v in row) + "\n")
    return path


def collect():
    notes = []
    return notes, lambda level, text: notes.append((level, text))


# -- item 2: degrees read as radians ---------------------------------------------------------------------------
def test_csv_in_degrees_is_refused_unless_the_unit_is_given(tmp_path):
    rec = arms()
    csv = write_degrees_csv(tmp_path / "deg.csv", rec)
    with pytest.raises(RecordingError, match=r"7 of 8 angle channels are beyond \+-2\*pi .* in most frames "
                                             r"\(rhumerus.rx 100%, rhumerus.ry 84%.*look like degrees; pass --degrees"):
        load_recording(csv)
    back = load_recording(csv, degrees=True)
    assert back.channels == rec.channels and back.dt == 1 / 120
    assert np.abs(back.X - rec.X).max() < np.deg2rad(0.5e-4) + 1e-12          # printed to 1e-4 degrees
    as_radians = load_recording(csv, degrees=False)                            # the user's word wins
    np.testing.assert_allclose(as_radians.X, np.rad2deg(rec.X), rtol=0, atol=0.5e-4 + 1e-9)


def test_segment_of_a_degrees_csv(tmp_path, capsys):
    csv = write_degrees_csv(tmp_path / "deg.csv", arms())
    assert main(["segment", str(csv), "--quiet", "--json", str(tmp_path / "a.json")]) == 1
    assert "look like degrees; pass --degrees" in capsys.readouterr().err
    assert main(["segment", str(csv), "--degrees", "--priors", "paper", "--quiet", "--json", str(tmp_path / "d.json")]) == 0
    assert main(["segment", str(AMC86), "--channels", "arms", "--priors", "paper", "--quiet", "--json", str(tmp_path / "amc.json")]) == 0
    assert main(["segment", str(csv), "--radians", "--priors", "paper", "--quiet", "--json", str(tmp_path / "r.json")]) == 0
    boundaries = {k: json.loads((tmp_path / f"{k}.json").read_text())["map_boundaries"] for k in ("d", "amc", "r")}
    assert boundaries["d"] == boundaries["amc"] == [73, 192, 282]
    assert len(boundaries["r"]) == 16                                          # degrees taken as radians


def test_declared_units_and_every_reading_command_has_the_options(tmp_path):
    # AMC (':DEGREES'), BVH and write_npz (angle_unit 'rad') declare their unit: no check, no flag needed
    rec = load_recording(AMC86)
    assert rec.X[:, rec.channels.index("rhumerus.rx")].max() < np.pi
    big = Recording(X=np.full((4, 1), 20.0), dt=0.1, channels=["spin.rz"])    # three turns and more, in radians
    write_npz(tmp_path / "spin.npz", big)
    assert load_recording(tmp_path / "spin.npz").X[0, 0] == 20.0
    np.savez(tmp_path / "bare.npz", X=np.full((4, 1), 20.0), dt=0.1, channels=np.array(["spin.rz"]))
    with pytest.raises(RecordingError, match="look like degrees"):
        load_recording(tmp_path / "bare.npz")
    assert load_recording(tmp_path / "bare.npz", degrees=False).X[0, 0] == 20.0
    (tmp_path / "u.csv").write_text("t,elbow (deg)\n0,90\n0.5,180\n")         # a unit in the column name
    np.testing.assert_allclose(load_recording(tmp_path / "u.csv").X[:, 0], [np.pi / 2, np.pi])

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices
    readers = {"channels": sub["channels"], "segment": sub["segment"], "calibrate": sub["calibrate"],
               "hypotheses": sub["hypotheses"], "replay": sub["replay"]}
    readers["plot segmentation"] = next(a for a in sub["plot"]._actions if a.dest == "figure").choices["segmentation"]
    for name, p in readers.items():
        flags = {s for a in p._actions for s in a.option_strings}
        assert {"--degrees", "--radians", "--angles", "--unwrap", "--no-unwrap"} <= flags, name


# -- item 3: unwrapping only what is known to be an angle, and saying so ---------------------------------------
def test_only_angle_channels_are_unwrapped_and_the_jumps_are_reported(tmp_path, capsys):
    knee = np.array([3.0, -3.1, 3.05, 2.9, -3.0])                     # crosses +-pi three times
    force = np.array([0.0, 5.0, 10.0, 5.0, 0.0])                      # not an angle: must stay as it is
    p = tmp_path / "m.csv"
    p.write_text("time,knee.rx,force\n" + "".join(f"{i / 100},{k},{f}\n" for i, (k, f) in enumerate(zip(knee, force))))
    notes, report = collect()
    rec = load_recording(p, report=report)
    np.testing.assert_array_equal(rec.X[:, 1], force)
    np.testing.assert_allclose(rec.X[:, 0], np.unwrap(knee))
    assert rec.X[1, 0] == pytest.approx(-3.1 + 2 * np.pi) and rec.angle_mask.tolist() == [True, False]
    texts = [t for _, t in notes]
    assert any("unwrapped 1 of 1 angle channels (3 jumps of 2*pi removed): knee.rx (3)" in t for t in texts)
    assert any("1 channels not named as angles taken as they are (not converted, not unwrapped): force" in t
               for t in texts)

    np.testing.assert_array_equal(load_recording(p, unwrap=False).X, np.column_stack([knee, force]))
    np.testing.assert_allclose(load_recording(p, unwrap=True).X[:, 1], np.unwrap(force))   # asked: all unwrapped
    np.testing.assert_allclose(load_recording(p, angles="force").X[:, 1], np.unwrap(force))

    assert main(["channels", str(p)]) == 0
    err = capsys.readouterr().err
    assert "actseg channels: note: " in err and "knee.rx (3); --no-unwrap keeps the file's values" in err
    assert main(["channels", str(p), "--no-unwrap"]) == 0
    assert "jumps of 2*pi" not in capsys.readouterr().err


def test_npz_channels_not_named_as_angles_are_left_alone(tmp_path):
    X = np.column_stack([np.linspace(0, 40, 9), np.linspace(0, 1, 9)])    # steps of 5: np.unwrap would fold them
    np.savez(tmp_path / "m.npz", X=X, dt=0.01)
    rec = load_recording(tmp_path / "m.npz")
    np.testing.assert_array_equal(rec.X, X)
    assert rec.angle_mask.tolist() == [False, False]


# -- item 5: CSV frame and time columns; AMC without its skeleton ----------------------------------------------
def test_frame_and_time_ms_columns_are_not_channels(tmp_path):
    rec = arms()
    csv = write_degrees_csv(tmp_path / "deg.csv", rec)
    notes, report = collect()
    back = load_recording(csv, degrees=True, report=report)
    assert back.channels == rec.channels                      # no 'Frame', no 'Time (ms)'
    assert back.dt == 1 / 120 and back.fps == 120.0
    np.testing.assert_allclose(back.timestamps, np.round(np.arange(360) * 1000 / 120, 3) / 1000, rtol=0, atol=1e-15)
    texts = [t for _, t in notes]
    assert any("column 'Frame' taken as the frame number, not a channel" in t for t in texts)
    assert any("column 'Time (ms)' taken as the time in milliseconds: 120 Hz, a uniform grid" in t for t in texts)
    assert any("8 angle channels, in degrees as asked: rhumerus.rx, rhumerus.ry" in t for t in texts)


def test_five_decimal_time_column_gives_exactly_120_hz(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("time,knee.rx\n" + "".join(f"{i / 120:.5f},{0.001 * i}\n" for i in range(600)))
    rec = load_recording(p)
    assert rec.fps == 120.0 and rec.dt == 1 / 120              # the median step would give 120.048 Hz
    assert float(np.median(np.diff(rec.timestamps))) == pytest.approx(0.00833)
    p.write_text("Frame,Time (us),knee.rx\n" + "".join(f"{i},{i * 4000},0\n" for i in range(50)))
    rec = load_recording(p)
    assert rec.dt == 1 / 250 and rec.channels == ["knee.rx"] and rec.timestamps[1] == 0.004


def test_frame_number_gaps_are_missing_frames(tmp_path):
    p = tmp_path / "g.csv"
    p.write_text("frame,knee.rx\n10,0.1\n11,0.2\n14,0.5\n15,0.6\n")
    rec = load_recording(p, fps=100)
    assert rec.n_frames == 6 and rec.channels == ["knee.rx"]
    np.testing.assert_allclose(rec.X[:, 0], [0.1, 0.2, np.nan, np.nan, 0.5, 0.6])
    p.write_text("frame,knee.rx\n1,0.1\n1.5,0.2\n")
    with pytest.raises(RecordingError, match="line 3: frame column 'frame' is '1.5', expected a whole frame"):
        load_recording(p, fps=100)


def test_amc_without_skeleton_says_where_asf_goes(tmp_path, capsys):
    lone = tmp_path / "86_01.amc"
    shutil.copy(AMC86, lone)
    notes, report = collect()
    rec = load_recording(lone, report=report)
    assert rec.channels[:7] == ["root.tx", "root.ty", "root.tz", "root.rx", "root.ry", "root.rz", "lowerback.0"]
    ((level, text),) = notes
    assert level == "warning" and "no skeleton beside it (looked for 86.asf, 86_01.asf, SkeletonJoints.key" in text
    assert "pass --asf SKELETON.asf" in text
    assert load_recording(lone, asf=CMU_DATA / "86.asf").channels[6] == "lowerback.rx"
    assert main(["channels", str(lone)]) == 0
    assert "actseg channels: warning: " in capsys.readouterr().err
