"""Choosing channels by name: exact names, joint names, fnmatch globs and presets after Endres et al. (2011).

Endres et al. segmented the joint angles of shoulders and elbows (arms) and of hips and knees; the presets pick
those joints' rotation channels under the names of the common skeletons:
  CMU ASF/AMC   rhumerus/lhumerus (shoulder, 3 DOF), rradius/lradius (elbow, 1 DOF), rfemur/lfemur (hip),
                rtibia/ltibia (knee)
  Vicon model   RShoulderAngles, RElbowAngles, RHipAngles, RKneeAngles (and L...) from C3D
  BVH           RightArm (the humerus; RightShoulder is then the clavicle), RightForeArm, RightUpLeg, RightLeg;
                skeletons without those names may call the joints RightShoulder/RightElbow/RightHip/RightKnee
                or RightUpperArm/RightLowerArm/RightUpperLeg/RightLowerLeg (Unity), possibly prefixed
                ('mixamorig:RightArm').
For each side the first candidate present in the file is used, so a BVH with both RightShoulder and RightArm
gets RightArm as the shoulder. Translation/position channels are never part of a preset.
"""
from __future__ import annotations

import fnmatch

import numpy as np

from actseg.client.readers.recording import is_length_channel

# Candidate joint names per side, in order of preference (compared case-insensitively, ignoring 'prefix:').
_SIDES = {
    "shoulders": [["rhumerus", "RShoulderAngles", "RightArm", "RightUpperArm", "RightShoulder"],
                  ["lhumerus", "LShoulderAngles", "LeftArm", "LeftUpperArm", "LeftShoulder"]],
    "elbows": [["rradius", "RElbowAngles", "RightForeArm", "RightLowerArm", "RightElbow"],
               ["lradius", "LElbowAngles", "LeftForeArm", "LeftLowerArm", "LeftElbow"]],
    "hips": [["rfemur", "RHipAngles", "RightUpLeg", "RightUpperLeg", "RightThigh", "RightHip"],
             ["lfemur", "LHipAngles", "LeftUpLeg", "LeftUpperLeg", "LeftThigh", "LeftHip"]],
    "knees": [["rtibia", "RKneeAngles", "RightLeg", "RightLowerLeg", "RightShin", "RightKnee"],
              ["ltibia", "LKneeAngles", "LeftLeg", "LeftLowerLeg", "LeftShin", "LeftKnee"]],
}
PRESETS = {
    "shoulders": ["shoulders"],
    "elbows": ["elbows"],
    "arms": ["shoulders", "elbows"],
    "hips": ["hips"],
    "knees": ["knees"],
    "legs": ["hips", "knees"],
}


def joint_of(name: str) -> str:
    """'rhumerus.rx' -> 'rhumerus'; a name without a dot is its own joint."""
    return name.rsplit(".", 1)[0]


def _joint_key(joint: str) -> str:
    return joint.rsplit(":", 1)[-1].lower()


def _preset_indices(names: list[str], preset: str) -> list[int]:
    keys = [_joint_key(joint_of(n)) for n in names]
    chosen: list[int] = []
    for part in PRESETS[preset]:
        for candidates in _SIDES[part]:
            for candidate in candidates:
                hits = [i for i, k in enumerate(keys)
                        if k == candidate.lower() and not is_length_channel(names[i])]
                if hits:
                    chosen.extend(hits)
                    break
    return chosen


def _format_available(names: list[str]) -> str:
    return "available channels: " + ", ".join(names) if names else "the file has no channels"


def select_channel_indices(names: list[str], spec) -> np.ndarray:
    """Indices (in file order) of the channels chosen by spec; see select_channels."""
    names = list(names)
    if spec is None:
        return np.arange(len(names))
    items = [s.strip() for s in spec.split(",")] if isinstance(spec, str) else [str(s).strip() for s in spec]
    items = [s for s in items if s]
    if not items:
        return np.arange(len(names))
    joints = [joint_of(n) for n in names]
    chosen: set[int] = set()
    problems: list[str] = []
    for item in items:
        if item in names:                                # an exact channel name wins over everything else
            chosen.add(names.index(item))
        elif item.lower() in PRESETS:
            hits = _preset_indices(names, item.lower())
            if not hits:
                wanted = sorted({c for part in PRESETS[item.lower()] for side in _SIDES[part] for c in side})
                problems.append(f"preset '{item}' found none of its joints ({', '.join(wanted)})")
            chosen.update(hits)
        elif any(ch in item for ch in "*?["):
            hits = [i for i, n in enumerate(names) if fnmatch.fnmatchcase(n, item)]
            if not hits:
                problems.append(f"pattern '{item}' matches no channel")
            chosen.update(hits)
        elif item in joints:                             # a joint name: all of its channels
            chosen.update(i for i, j in enumerate(joints) if j == item)
        else:
            problems.append(f"unknown channel '{item}'")
    if problems:
        raise ValueError("; ".join(problems) + f" (presets: {', '.join(PRESETS)}; {_format_available(names)})")
    return np.array(sorted(chosen), dtype=int)


def select_channels(names: list[str], spec) -> list[str]:
    """The channel names chosen by spec, in the file's order.

    spec: None or '' (all channels), or a comma-separated string (or a list) of items, each an exact channel
    name ('rhumerus.rx'), a joint name ('rhumerus': all its channels), an fnmatch glob ('*humerus.*',
    'L*Angles.x') or a preset (shoulders, elbows, arms = shoulders + elbows, hips, knees, legs = hips + knees).
    Raises ValueError, listing the available channels, when an item matches nothing.
    """
    names = list(names)
    return [names[i] for i in select_channel_indices(names, spec)]
