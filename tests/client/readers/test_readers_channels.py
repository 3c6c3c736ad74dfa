"""Channel selection: exact names, joints, globs, Endres et al. presets for CMU, BVH and Vicon names."""
from __future__ import annotations


import numpy as np
import pytest

from actseg.client.readers import load_recording, select_channel_indices, select_channels
from tests.helpers import DATA

CMU_DATA = DATA / "cmu"
CMU = load_recording(CMU_DATA / "86_01_excerpt.amc", unwrap=False).channels

# the joints of a typical BVH (CMU conversions, Mixamo-like): RightShoulder is the clavicle, RightArm the humerus
BVH = [f"{j}.{c}" for j, cs in [
    ("Hips", ["Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"]),
    ("LeftUpLeg", ["Zrotation", "Yrotation", "Xrotation"]), ("LeftLeg", ["Zrotation", "Yrotation", "Xrotation"]),
    ("RightUpLeg", ["Zrotation", "Yrotation", "Xrotation"]), ("RightLeg", ["Zrotation", "Yrotation", "Xrotation"]),
    ("Spine", ["Zrotation", "Yrotation", "Xrotation"]),
    ("LeftShoulder", ["Zrotation", "Yrotation", "Xrotation"]), ("LeftArm", ["Zrotation", "Yrotation", "Xrotation"]),
    ("LeftForeArm", ["Zrotation", "Yrotation", "Xrotation"]),
    ("RightShoulder", ["Zrotation", "Yrotation", "Xrotation"]),
    ("RightArm", ["Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"]),
    ("RightForeArm", ["Zrotation", "Yrotation", "Xrotation"]),
] for c in cs]

VICON = [f"{p}.{c}" for p in ["LPelvisAngles", "LHipAngles", "LKneeAngles", "LShoulderAngles", "LElbowAngles",
                              "RHipAngles", "RKneeAngles", "RShoulderAngles", "RElbowAngles", "LASI"]
         for c in "xyz"]


def test_cmu_presets():
    assert select_channels(CMU, "shoulders") == ["rhumerus.rx", "rhumerus.ry", "rhumerus.rz",
                                                 "lhumerus.rx", "lhumerus.ry", "lhumerus.rz"]
    assert select_channels(CMU, "elbows") == ["rradius.rx", "lradius.rx"]
    assert select_channels(CMU, "knees") == ["rtibia.rx", "ltibia.rx"]
    assert select_channels(CMU, "hips") == ["rfemur.rx", "rfemur.ry", "rfemur.rz",
                                            "lfemur.rx", "lfemur.ry", "lfemur.rz"]
    # arms = shoulders + elbows, in the file's order
    assert select_channels(CMU, "arms") == ["rhumerus.rx", "rhumerus.ry", "rhumerus.rz", "rradius.rx",
                                            "lhumerus.rx", "lhumerus.ry", "lhumerus.rz", "lradius.rx"]
    assert len(select_channels(CMU, "arms,knees")) == 10


def test_bvh_presets_prefer_arm_over_clavicle_and_skip_positions():
    assert select_channels(BVH, "shoulders") == [f"{j}.{c}" for j in ["LeftArm", "RightArm"]
                                                 for c in ["Zrotation", "Yrotation", "Xrotation"]]
    assert select_channels(BVH, "elbows") == [f"{j}.{c}" for j in ["LeftForeArm", "RightForeArm"]
                                              for c in ["Zrotation", "Yrotation", "Xrotation"]]
    assert [n.split(".")[0] for n in select_channels(BVH, "knees")] == ["LeftLeg"] * 3 + ["RightLeg"] * 3
    assert [n.split(".")[0] for n in select_channels(BVH, "hips")] == ["LeftUpLeg"] * 3 + ["RightUpLeg"] * 3


def test_bvh_presets_fall_back_to_shoulder_elbow_names_and_prefixes():
    names = [f"{j}.{c}" for j in ["Hips", "RightShoulder", "RightElbow", "mixamorig:LeftArm", "mixamorig:LeftForeArm"]
             for c in ["Zrotation", "Xrotation", "Yrotation"]]
    assert [n.split(".")[0] for n in select_channels(names, "arms")] == (
        ["RightShoulder"] * 3 + ["RightElbow"] * 3 + ["mixamorig:LeftArm"] * 3 + ["mixamorig:LeftForeArm"] * 3)


def test_vicon_presets():
    assert select_channels(VICON, "shoulders") == [f"{p}.{c}" for p in ["LShoulderAngles", "RShoulderAngles"]
                                                   for c in "xyz"]
    assert select_channels(VICON, "elbows") == [f"{p}.{c}" for p in ["LElbowAngles", "RElbowAngles"] for c in "xyz"]
    assert select_channels(VICON, "knees") == [f"{p}.{c}" for p in ["LKneeAngles", "RKneeAngles"] for c in "xyz"]
    assert select_channels(VICON, "hips") == [f"{p}.{c}" for p in ["LHipAngles", "RHipAngles"] for c in "xyz"]
    assert len(select_channels(VICON, "arms")) == 12


def test_globs_exact_names_and_joints_keep_file_order():
    assert select_channels(CMU, "*humerus.rx") == ["rhumerus.rx", "lhumerus.rx"]
    # order of the spec does not matter, the file's order is kept; duplicates are dropped
    assert select_channels(CMU, "ltibia.rx, root.tz, rtibia.rx, root.tz") == ["root.tz", "rtibia.rx", "ltibia.rx"]
    assert select_channels(CMU, "root") == ["root.tx", "root.ty", "root.tz", "root.rx", "root.ry", "root.rz"]
    assert select_channels(CMU, "root.t?") == ["root.tx", "root.ty", "root.tz"]
    assert select_channels(CMU, "[rl]femur.r[xz]") == ["rfemur.rx", "rfemur.rz", "lfemur.rx", "lfemur.rz"]
    assert select_channels(CMU, ["knees", "root.tx"]) == ["root.tx", "rtibia.rx", "ltibia.rx"]
    assert select_channels(CMU, None) == CMU and select_channels(CMU, "") == CMU
    np.testing.assert_array_equal(select_channel_indices(CMU, "elbows"), [CMU.index("rradius.rx"),
                                                                          CMU.index("lradius.rx")])


def test_nothing_matched_lists_available_channels():
    with pytest.raises(ValueError) as e:
        select_channels(CMU, "rhumerus.rx,nosuch,zz*")
    msg = str(e.value)
    assert "unknown channel 'nosuch'" in msg and "pattern 'zz*' matches no channel" in msg
    assert "available channels: root.tx, root.ty" in msg and "ltoes.rx" in msg
    with pytest.raises(ValueError, match="preset 'knees' found none of its joints"):
        select_channels(["a", "b"], "knees")


def test_load_recording_selects_columns():
    full = load_recording(CMU_DATA / "86_01_excerpt.amc")
    arms = load_recording(CMU_DATA / "86_01_excerpt.amc", channels="arms")
    idx = [full.channels.index(n) for n in arms.channels]
    np.testing.assert_array_equal(arms.X, full.X[:, idx])
    assert arms.X.shape == (360, 8)
    aa = load_recording(CMU_DATA / "86_01_excerpt.amc", channels="arms", axis_angle=True)
    assert aa.channels == ["rhumerus.ax", "rhumerus.ay", "rhumerus.az", "rradius.rx",
                           "lhumerus.ax", "lhumerus.ay", "lhumerus.az", "lradius.rx"]
