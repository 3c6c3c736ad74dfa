"""C3D via the `c3d` package: Vicon model outputs stored as POINTS, written with the library and read back."""
from __future__ import annotations

import builtins

import numpy as np
import pytest

c3d = pytest.importorskip("c3d")
# the library's writer warns that our test files have no analog channels
pytestmark = pytest.mark.filterwarnings("ignore:No analog data found")

from actseg.client.readers import RecordingError, load_recording  # noqa: E402
from actseg.client.readers.c3dfile import INSTALL_HINT  # noqa: E402

LABELS = ["LShoulderAngles", "LElbowAngles", "LKneeAngles", "RKneeAngles", "LASI"]


def _angles(T: int) -> np.ndarray:
    """(T, 4, 3) joint angles in degrees; LElbowAngles.x crosses 180 degrees (stored wrapped)."""
    t = np.arange(T) / 100.0
    a = np.empty((T, 4, 3))
    for j in range(4):
        for c in range(3):
            a[:, j, c] = 10 * (j + 1) * np.sin(2 * np.pi * (0.5 + 0.1 * c) * t) + 5 * c
    a[:, 1, 0] = 150 + 60 * t / t[-1]                     # 150 -> 210 degrees
    return a


def _write_c3d(path, T=50, rate=100.0, angle_param=True, invalid=()):
    w = c3d.Writer(point_rate=rate)
    w.set_point_labels(LABELS)
    if angle_param:
        label_str, size = c3d.Writer.pack_labels(LABELS[:4])
        w.point_group.add_str("ANGLES", "Angle outputs", label_str, size, 4)
        w.point_group.add_str("ANGLE_UNITS", "Angle unit", "deg", 3)
    ang = _angles(T)
    wrapped = (ang + 180) % 360 - 180
    for t in range(T):
        pts = np.zeros((len(LABELS), 5), np.float32)
        pts[:4, :3] = wrapped[t]
        pts[4, :3] = [100.0 + t, 250.0, 900.0]          # a marker in mm
        if t in invalid:
            pts[4, 3] = -1                                # the file marks this sample invalid
        w.add_frames([(pts, np.zeros((0, 0), np.float32))])
    with open(path, "wb") as f:
        w.write(f)
    return ang


def test_c3d_points_to_channels(tmp_path):
    ang = _write_c3d(tmp_path / "trial.c3d", invalid=(7,))
    rec = load_recording(tmp_path / "trial.c3d")
    assert rec.channels == [f"{label}.{c}" for label in LABELS for c in "xyz"]
    assert rec.X.shape == (50, 15)
    assert rec.dt == pytest.approx(0.01)
    # angles: degrees -> radians, unwrapped (LElbowAngles.x goes 150 -> 210 degrees without a jump)
    np.testing.assert_allclose(rec.X[:, :12], np.deg2rad(ang.reshape(50, 12)), atol=1e-6)
    assert np.rad2deg(rec.X[-1, 3]) == pytest.approx(210, abs=1e-4)
    # the marker is a length (mm): not converted, invalid sample -> NaN
    np.testing.assert_allclose(rec.X[:7, 12], 100.0 + np.arange(7))
    assert np.isnan(rec.X[7, 12:]).all()
    assert list(rec.angle_mask) == [True] * 12 + [False] * 3


def test_c3d_angle_labels_without_parameter(tmp_path):
    # without POINT:ANGLES, labels ending in 'Angles' are taken as angles
    ang = _write_c3d(tmp_path / "trial.c3d", angle_param=False, T=20)
    rec = load_recording(tmp_path / "trial.c3d")
    np.testing.assert_allclose(rec.X[:, :12], np.deg2rad(ang.reshape(20, 12)), atol=1e-6)
    np.testing.assert_allclose(rec.X[:, 13], 250.0)


def test_c3d_presets_and_rate_override(tmp_path):
    _write_c3d(tmp_path / "trial.c3d", rate=200.0)
    rec = load_recording(tmp_path / "trial.c3d", channels="knees,elbows")
    assert rec.channels == ["LElbowAngles.x", "LElbowAngles.y", "LElbowAngles.z",
                            "LKneeAngles.x", "LKneeAngles.y", "LKneeAngles.z",
                            "RKneeAngles.x", "RKneeAngles.y", "RKneeAngles.z"]
    assert rec.dt == pytest.approx(1 / 200)
    assert load_recording(tmp_path / "trial.c3d", fps=50).dt == pytest.approx(0.02)


def test_c3d_malformed(tmp_path):
    p = tmp_path / "bad.c3d"
    p.write_bytes(b"\x02\x50" + b"\x00" * 100)
    with pytest.raises(RecordingError, match="bad.c3d: not a readable C3D file"):
        load_recording(p)


def test_c3d_missing_library_says_how_to_install(tmp_path, monkeypatch):
    _write_c3d(tmp_path / "trial.c3d", T=3)
    real_import = builtins.__import__

    def no_c3d(name, *args, **kwargs):
        if name == "c3d":
            raise ImportError("No module named 'c3d'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_c3d)
    with pytest.raises(ImportError, match="pip install c3d"):
        load_recording(tmp_path / "trial.c3d")
    assert "pip install c3d" in INSTALL_HINT
