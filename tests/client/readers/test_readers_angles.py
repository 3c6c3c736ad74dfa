"""Unwrapping across +-180 degrees, Euler -> continuous rotation vectors, and the per-format Euler conventions."""
from __future__ import annotations


import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from actseg.client.readers import Recording, euler_to_axis_angle, load_recording, unwrap_angles, write_bvh
from actseg.client.readers.angles import continuous_rotvec, rotation_groups
from tests.helpers import DATA

CMU_DATA = DATA / "cmu"


def test_unwrap_across_180_degrees():
    # a joint turning steadily from 170 to 190 degrees, stored wrapped into (-180, 180]
    true_deg = np.linspace(170, 190, 21)
    wrapped = (true_deg + 180) % 360 - 180
    assert wrapped.max() - wrapped.min() > 300          # the raw signal jumps
    X = np.deg2rad(np.column_stack([wrapped, wrapped]))
    out = unwrap_angles(X, np.array([True, False]))
    np.testing.assert_allclose(out[:, 0], np.deg2rad(true_deg), atol=1e-12)
    np.testing.assert_array_equal(out[:, 1], X[:, 1])   # not an angle channel: untouched


def test_unwrap_skips_missing_frames():
    true_deg = np.linspace(160, 200, 9)
    x = np.deg2rad((true_deg + 180) % 360 - 180)
    x[4] = np.nan                                       # the frame at exactly 180 is missing
    out = unwrap_angles(x[:, None])[:, 0]
    assert np.isnan(out[4])
    np.testing.assert_allclose(np.delete(out, 4), np.deg2rad(np.delete(true_deg, 4)), atol=1e-12)


@pytest.mark.parametrize("order", ["ZXY", "XYZ", "ZYX", "xyz", "zxy"])
def test_axis_angle_is_equivalent_and_continuous(order):
    T = 400
    t = np.linspace(0, 1, T)
    # ground truth: a rotation vector r(t) = theta(t) u(t) turning 1.5 revolutions (theta passes pi and 2 pi)
    # about a slowly moving axis; files store it as wrapped Euler angles
    u = np.column_stack([0.3 + 0.2 * np.sin(3 * t), -0.5 + 0.1 * t, 0.8 + 0 * t])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    truth = (3 * np.pi * t + 0.05)[:, None] * u
    euler = Rotation.from_rotvec(truth).as_euler(order)
    rv = euler_to_axis_angle(euler, order)
    # same rotations, frame by frame
    np.testing.assert_allclose(Rotation.from_rotvec(rv).as_matrix(), Rotation.from_euler(order, euler).as_matrix(),
                               atol=1e-10)
    # continuous: it recovers the continuous rotation vector itself, past theta = pi and 2 pi
    np.testing.assert_allclose(rv, truth, atol=1e-8)
    step = np.linalg.norm(np.diff(rv, axis=0), axis=1)
    assert step.max() < 0.05
    raw = Rotation.from_euler(order, euler).as_rotvec()
    assert np.linalg.norm(np.diff(raw, axis=0), axis=1).max() > 3    # scipy's own |r| <= pi representation flips


def test_axis_angle_flip_near_pi_is_theta_minus_2pi():
    # rotation about z from 170 to 190 degrees: scipy gives +170deg*z, then 170deg*(-z); continuity keeps +z
    ang = np.deg2rad(np.linspace(170, 190, 21))
    euler = np.column_stack([np.zeros_like(ang), np.zeros_like(ang), ang])
    rv = euler_to_axis_angle(euler, "xyz")
    np.testing.assert_allclose(rv[:, 2], ang, atol=1e-12)
    np.testing.assert_allclose(rv[:, :2], 0, atol=1e-12)


def test_continuous_rotvec_keeps_nan_frames_and_continues():
    ang = np.deg2rad(np.linspace(170, 190, 21))
    rv = Rotation.from_euler("z", ang[:, None]).as_rotvec()
    rv[10] = np.nan
    out = continuous_rotvec(rv)
    assert np.isnan(out[10]).all()
    np.testing.assert_allclose(np.delete(out[:, 2], 10), np.delete(ang, 10), atol=1e-12)


def test_rotation_groups_by_naming_convention():
    names = ["root.tx", "root.ty", "root.tz", "root.rx", "root.ry", "root.rz", "rradius.rx",
             "Hips.Xposition", "Hips.Zrotation", "Hips.Xrotation", "Hips.Yrotation", "lhand.rx", "lhand.rz"]
    assert rotation_groups(names) == [("root", [3, 4, 5], "xyz"), ("Hips", [8, 9, 10], "ZXY")]


def test_amc_axis_angle_matches_acclaim_convention():
    # Acclaim applies dofs rx ry rz about fixed axes in that order: M = Rz @ Ry @ Rx
    euler = load_recording(CMU_DATA / "86_01_excerpt.amc", channels="rhumerus")
    aa = load_recording(CMU_DATA / "86_01_excerpt.amc", channels="rhumerus", axis_angle=True)
    assert aa.channels == ["rhumerus.ax", "rhumerus.ay", "rhumerus.az"]
    rx, ry, rz = euler.X.T
    def rot(axis, a):
        return Rotation.from_rotvec(np.outer(a, np.eye(3)[axis])).as_matrix()
    M = rot(2, rz) @ rot(1, ry) @ rot(0, rx)
    np.testing.assert_allclose(Rotation.from_rotvec(aa.X).as_matrix(), M, atol=1e-10)


def test_amc_axis_angle_replaces_only_3dof_joints():
    rec = load_recording(CMU_DATA / "86_01_excerpt.amc", axis_angle=True)
    assert rec.channels[:9] == ["root.tx", "root.ty", "root.tz", "root.ax", "root.ay", "root.az",
                                "lowerback.ax", "lowerback.ay", "lowerback.az"]
    assert "rradius.rx" in rec.channels and "lhand.rz" in rec.channels
    assert len(rec.channels) == 62
    # the root's Euler angles jump by ~90 degrees near gimbal lock (ry ~ -88 deg); its rotation vector does not
    c = rec.channels.index
    euler = load_recording(CMU_DATA / "86_01_excerpt.amc")
    assert np.abs(np.diff(euler.X[:, euler.channels.index("root.rx")])).max() > 0.4      # 26 deg in 1/120 s
    assert np.abs(np.diff(rec.X[:, c("root.ax"):c("root.az") + 1], axis=0)).max() < 0.02


def test_bvh_axis_angle_uses_intrinsic_channel_order(tmp_path):
    rng = np.random.default_rng(0)
    T = 50
    euler_deg = np.cumsum(rng.normal(0, 3, size=(T, 3)), axis=0) + [0, 40, -20]
    rec = Recording(X=np.deg2rad(euler_deg), dt=0.01,
                    channels=["Hips.Zrotation", "Hips.Xrotation", "Hips.Yrotation"])
    write_bvh(tmp_path / "a.bvh", rec)
    aa = load_recording(tmp_path / "a.bvh", axis_angle=True)
    assert aa.channels == ["Hips.ax", "Hips.ay", "Hips.az"]
    np.testing.assert_allclose(Rotation.from_rotvec(aa.X).as_matrix(),
                               Rotation.from_euler("ZXY", euler_deg, degrees=True).as_matrix(), atol=1e-10)


def test_axis_angle_without_3dof_joint_is_an_error(tmp_path):
    rec = Recording(X=np.zeros((3, 2)), dt=0.1, channels=["knee", "elbow"])
    from actseg.client.readers import write_npz
    write_npz(tmp_path / "a.npz", rec)
    with pytest.raises(ValueError, match="no joint has three rotation channels"):
        load_recording(tmp_path / "a.npz", axis_angle=True)
