"""ASF/AMC reading on real CMU excerpts: shapes, known values from the raw text, skeleton lookup, errors."""
from __future__ import annotations

import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from actseg.client.readers import CMU_FPS, RecordingError, load_recording
from actseg.client.readers.amc import read_asf
from tests.helpers import DATA

CMU_DATA = DATA / "cmu"
AMC86 = CMU_DATA / "86_01_excerpt.amc"
AMC13 = CMU_DATA / "13_29_excerpt.amc"
ASF86 = CMU_DATA / "86.asf"

CMU_CHANNELS_HEAD = ["root.tx", "root.ty", "root.tz", "root.rx", "root.ry", "root.rz",
                     "lowerback.rx", "lowerback.ry", "lowerback.rz"]


def test_cmu_excerpt_shape_rate_and_names():
    rec = load_recording(AMC86)
    assert rec.X.shape == (360, 62)
    assert rec.X.dtype == np.float64
    assert rec.dt == pytest.approx(1 / 120) and CMU_FPS == 120
    assert rec.duration == pytest.approx(3.0)
    assert rec.channels[:9] == CMU_CHANNELS_HEAD
    # AMC line order (not ASF bone order), each bone's dofs from the ASF
    assert rec.channels[24:30] == ["rclavicle.ry", "rclavicle.rz", "rhumerus.rx", "rhumerus.ry", "rhumerus.rz",
                                   "rradius.rx"]
    assert rec.channels[-1] == "ltoes.rx"
    assert rec.source == str(AMC86)
    assert rec.timestamps is None
    assert np.isfinite(rec.X).all()


def test_known_values_from_raw_text():
    # frame 57 (index 56), lines 1685/1694 of 86_01.amc:
    #   root 17.2391 17.9908 1.26277 4.27789 -87.7608 5.96293 ; rradius 36.1894
    rec = load_recording(AMC86)
    c = rec.channels.index
    assert rec.X[56, c("rradius.rx")] == pytest.approx(np.deg2rad(36.1894), abs=1e-12)
    # root translation is a length: not converted, not unwrapped
    assert rec.X[56, c("root.tx")] == pytest.approx(17.2391, abs=1e-12)
    assert rec.X[56, c("root.tz")] == pytest.approx(1.26277, abs=1e-12)
    # frame 1: rhumerus -34.8715 -13.608 -82.0038
    np.testing.assert_allclose(rec.X[0, c("rhumerus.rx"):c("rhumerus.rz") + 1],
                               np.deg2rad([-34.8715, -13.608, -82.0038]), atol=1e-12)
    # without unwrapping root.rx is the raw angle; unwrapping only adds whole turns
    raw = load_recording(AMC86, unwrap=False)
    assert raw.X[56, c("root.rx")] == pytest.approx(np.deg2rad(4.27789), abs=1e-12)
    turns = (rec.X[:, c("root.rx")] - raw.X[:, c("root.rx")]) / (2 * np.pi)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)


def test_degrees_false_keeps_file_values():
    rec = load_recording(AMC86, degrees=False, unwrap=False)
    assert rec.X[56, rec.channels.index("rradius.rx")] == pytest.approx(36.1894)


def test_fps_override():
    rec = load_recording(AMC86, fps=60)
    assert rec.dt == pytest.approx(1 / 60)
    assert rec.duration == pytest.approx(6.0)


def test_skeleton_key_names_subject13():
    # no 13.asf: names come from SkeletonJoints.key beside the file
    rec = load_recording(AMC13)
    assert rec.X.shape == (360, 62)
    assert rec.channels[:9] == CMU_CHANNELS_HEAD
    c = rec.channels.index
    # frame 360 (last), lines 10775..10801: root -0.668388 19.0906 3.103 ... ; lhumerus -2.68226 27.8174 18.0272
    assert rec.X[359, c("root.tx")] == pytest.approx(-0.668388)
    np.testing.assert_allclose(rec.X[359, c("lhumerus.rx"):c("lhumerus.rz") + 1],
                               np.deg2rad([-2.68226, 27.8174, 18.0272]), atol=1e-12)
    assert rec.X[359, c("ltibia.rx")] == pytest.approx(np.deg2rad(37.6693), abs=1e-12)


def test_explicit_asf_argument(tmp_path):
    amc = tmp_path / "walk.amc"
    shutil.copy(AMC86, amc)
    rec = load_recording(amc, asf=ASF86)
    assert rec.channels == load_recording(AMC86).channels


def test_positional_names_without_skeleton(tmp_path):
    amc = tmp_path / "13_29.amc"
    shutil.copy(AMC13, amc)
    rec = load_recording(amc)
    assert rec.channels[:6] == ["root.tx", "root.ty", "root.tz", "root.rx", "root.ry", "root.rz"]
    assert rec.channels[6:9] == ["lowerback.0", "lowerback.1", "lowerback.2"]
    assert "rradius.0" in rec.channels and "rclavicle.1" in rec.channels
    np.testing.assert_array_equal(rec.X, load_recording(AMC13).X)


def test_read_asf_units_and_dofs():
    sk = read_asf(ASF86)
    assert sk.degrees is True
    assert sk.dofs["root"] == ["tx", "ty", "tz", "rx", "ry", "rz"]
    assert sk.dofs["rradius"] == ["rx"]
    assert sk.dofs["lhand"] == ["rx", "rz"]
    assert "lhipjoint" not in sk.dofs         # no dof line: not in the AMC
    assert sum(len(d) for d in sk.dofs.values()) == 62


def test_radian_asf_is_not_converted(tmp_path):
    asf = tmp_path / "86.asf"
    asf.write_text(ASF86.read_text(encoding="latin-1").replace("angle deg", "angle rad"))
    shutil.copy(AMC86, tmp_path / "86_01.amc")
    rec = load_recording(tmp_path / "86_01.amc", unwrap=False)
    assert rec.X[56, rec.channels.index("rradius.rx")] == pytest.approx(36.1894)


def _renumbered_copy(src: Path, dst: Path, repeats: int) -> int:
    """An AMC made of `repeats` copies of src's frames, renumbered 1..T (the file's own text otherwise)."""
    lines = src.read_text(encoding="latin-1").split("\n")
    header, body = lines[:3], [s for s in lines[3:] if s.strip()]
    per = 30
    blocks = [body[i:i + per] for i in range(0, len(body), per)]
    out, n = list(header), 0
    for _ in range(repeats):
        for b in blocks:
            n += 1
            out.append(f"{n}\r")
            out.extend(b[1:])
    dst.write_text("\n".join(out) + "\n", encoding="latin-1")
    return n


def test_full_size_file_is_fast(tmp_path):
    amc = tmp_path / "86_99.amc"
    shutil.copy(ASF86, tmp_path / "86.asf")
    T = _renumbered_copy(AMC86, amc, 14)          # 5040 frames x 62 channels, like a full CMU trial
    t0 = time.perf_counter()
    rec = load_recording(amc)
    elapsed = time.perf_counter() - t0
    assert rec.X.shape == (T, 62) == (5040, 62)
    assert elapsed < 1.0, f"{elapsed:.2f} s for a {T}-frame AMC"
    np.testing.assert_allclose(rec.X[360 + 56, rec.channels.index("rradius.rx")], np.deg2rad(36.1894))


# ---- malformed files: the error names the file, the line, the frame and what was expected ----

def _lines86() -> list[str]:
    return AMC86.read_text(encoding="latin-1").split("\n")


def _write(tmp_path, lines, name="86_01.amc") -> Path:
    shutil.copy(ASF86, tmp_path / "86.asf")
    p = tmp_path / name
    p.write_text("\n".join(lines), encoding="latin-1")
    return p


def test_error_wrong_dof_count_names_line_and_frame(tmp_path):
    lines = _lines86()
    assert lines[1693].startswith("rradius")          # line 1694, frame 57
    lines[1693] = "rradius 36.1894 1.0\r"
    p = _write(tmp_path, lines)
    with pytest.raises(RecordingError) as e:
        load_recording(p)
    msg = str(e.value)
    assert "86_01.amc line 1694 (frame 57)" in msg
    assert "bone 'rradius' has 2 values, ASF says 1 DOF" in msg
    assert isinstance(e.value, ValueError)


def test_error_wrong_dof_count_in_first_frame(tmp_path):
    lines = _lines86()
    assert lines[4].startswith("root")
    lines[4] = "root 1 2 3 4 5\r"
    with pytest.raises(RecordingError, match=r"line 5 \(frame 1\): bone 'root' has 5 values, ASF says 6 DOF"):
        load_recording(_write(tmp_path, lines))


def test_error_not_a_number(tmp_path):
    lines = _lines86()
    lines[1693] = "rradius 36.1x94\r"
    with pytest.raises(RecordingError, match=r"line 1694 \(frame 57\): value 1 of bone 'rradius' is '36.1x94', "
                                             r"expected a number"):
        load_recording(_write(tmp_path, lines))


def test_error_truncated_last_frame(tmp_path):
    lines = _lines86()[:-5]        # '' after the final newline, then ltoes lfoot ltibia lfemur
    with pytest.raises(RecordingError, match=r"line 10774 \(frame 360\): frame lists 25 of 29 bones; "
                                             r"missing 'lfemur'"):
        load_recording(_write(tmp_path, lines))


def test_error_unknown_bone(tmp_path):
    lines = _lines86()
    lines[1693] = "rradiuz 36.1894\r"
    with pytest.raises(RecordingError, match=r"line 1694 \(frame 57\): bone 'rradiuz' is not in the ASF 86.asf"):
        load_recording(_write(tmp_path, lines))


def test_error_frame_numbers_must_increase(tmp_path):
    lines = _lines86()
    assert lines[1713].strip() == "58"
    lines[1713] = "56\r"
    with pytest.raises(RecordingError, match=r"line 1714: frame number 56 after frame 57"):
        load_recording(_write(tmp_path, lines))


def test_error_garbage_before_first_frame(tmp_path):
    lines = _lines86()
    lines.insert(3, "hello world")
    with pytest.raises(RecordingError, match=r"line 4: expected a frame number"):
        load_recording(_write(tmp_path, lines))


def test_frame_number_gap_gives_nan_rows(tmp_path):
    lines = _lines86()
    # renumber frames 58.. as 60.. : frames 58 and 59 are missing
    out = []
    for s in lines:
        if re.fullmatch(r"\d+\r?", s) and int(s) >= 58:
            s = f"{int(s) + 2}\r"
        out.append(s)
    rec = load_recording(_write(tmp_path, out))
    assert rec.X.shape == (362, 62)
    assert np.isnan(rec.X[57:59]).all()
    assert np.isfinite(rec.X[59]).all()
    np.testing.assert_allclose(rec.X[59], load_recording(AMC86).X[57])


def test_bones_in_another_order_and_blank_lines(tmp_path):
    lines = _lines86()
    # frame 57's rradius and rwrist lines swapped, blank lines added: same values
    lines[1693], lines[1694] = lines[1694], lines[1693]
    lines.insert(1000, "")
    lines.insert(3, "")
    rec = load_recording(_write(tmp_path, lines))
    np.testing.assert_array_equal(rec.X, load_recording(AMC86).X)


def test_asf_argument_may_be_a_skeleton_key(tmp_path):
    amc = tmp_path / "trial.amc"
    shutil.copy(AMC13, amc)
    rec = load_recording(amc, asf=CMU_DATA / "SkeletonJoints.key")
    assert rec.channels == load_recording(AMC13).channels
