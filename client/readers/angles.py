"""Angle conventions: degrees -> radians, unwrapping along time, Euler triples -> continuous rotation vectors.

The segmentation model sees angles as real-valued signals, so a joint crossing +-180 degrees must not jump by
360 degrees (unwrap), and a 3-DOF joint may be given as a rotation vector (axis * angle) instead of Euler angles,
which avoids gimbal-lock artefacts. A rotation vector is only defined up to 2*pi along its axis; we pick, frame by
frame, the representative nearest to the previous frame's so the signal stays continuous.

Euler orders follow scipy.spatial.transform.Rotation: upper-case letters are intrinsic (rotating axes, BVH:
'Zrotation Xrotation Yrotation' -> 'ZXY', R = Rz @ Rx @ Ry), lower-case extrinsic (fixed axes). Acclaim ASF/AMC
applies a bone's dofs 'rx ry rz' about fixed axes in the listed order (CMU's viewer builds M = Rz @ Ry @ Rx),
which is extrinsic 'xyz' (the same as intrinsic 'ZYX').
"""
from __future__ import annotations

import re

import numpy as np
from scipy.spatial.transform import Rotation

TWO_PI = 2.0 * np.pi


def degrees_to_radians(X: np.ndarray, angle_mask: np.ndarray) -> np.ndarray:
    """Copy of X with the angle columns converted from degrees to radians (length columns untouched)."""
    X = np.array(X, dtype=np.float64)
    X[:, angle_mask] = np.deg2rad(X[:, angle_mask])
    return X


def unwrap_angles(X: np.ndarray, angle_mask: np.ndarray | None = None) -> np.ndarray:
    """np.unwrap along time (axis 0) per angle column, skipping NaN rows (missing frames).

    A missing frame must neither break the unwrapping (np.unwrap would spread NaN to all later frames) nor hide
    a wrap: the frames on both sides of a gap are unwrapped against each other.
    """
    X = np.array(X, dtype=np.float64)
    columns = range(X.shape[1]) if angle_mask is None else np.flatnonzero(angle_mask)
    for j in columns:
        col = X[:, j]
        ok = np.isfinite(col)
        if ok.all():
            X[:, j] = np.unwrap(col)
        elif ok.any():
            col[ok] = np.unwrap(col[ok])
    return X


def unwrap_jumps(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """Per column, how many times unwrapping changed the number of whole turns added (the 2*pi jumps removed)."""
    with np.errstate(invalid="ignore"):
        turns = np.rint((np.asarray(after) - np.asarray(before)) / TWO_PI)
    counts = np.zeros(turns.shape[1], dtype=np.int64)
    for j in range(turns.shape[1]):
        k = turns[:, j][np.isfinite(turns[:, j])]
        counts[j] = int(np.count_nonzero(np.diff(k))) + (1 if k.size and k[0] != 0 else 0)
    return counts


def continuous_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Make a sequence of rotation vectors (T, ..., 3) continuous along axis 0 without changing the rotations.

    The rotation vectors (theta + 2*pi*k) * u, k integer, all describe the same rotation. Given the previous
    frame's vector p, the nearest one has theta + 2*pi*k closest to p.u, i.e. k = round((p.u - theta) / 2pi);
    k = -1 is the familiar flip to (theta - 2pi) * u when theta passes pi. Frames with NaN are skipped (left NaN)
    and the next valid frame continues from the last valid one.
    """
    r = np.array(rotvec, dtype=np.float64)
    shape = r.shape
    r = r.reshape(shape[0], -1, 3)
    # Everything that does not depend on the previous frame is computed up front; the loop over frames (which
    # is inherently sequential) does a handful of small vector operations per frame, all joints at once.
    theta = np.linalg.norm(r, axis=-1)                        # NaN where the frame is missing
    valid = np.isfinite(theta)
    tiny = valid & (theta < 1e-9)                             # identity: the axis is undefined
    with np.errstate(invalid="ignore", divide="ignore"):
        axis = r / theta[..., None]
    theta = np.where(tiny, 0.0, theta)
    out = np.full_like(r, np.nan)
    prev = np.zeros(r.shape[1:])                              # zero before any valid frame: k = 0
    for t in range(r.shape[0]):
        ax, th = axis[t], theta[t]
        if tiny[t].any():
            # the identity's representatives are 2*pi*k along any axis: continue along the previous direction
            norm = np.linalg.norm(prev, axis=-1, keepdims=True)
            prev_dir = np.divide(prev, norm, out=np.zeros_like(prev), where=norm > 0)
            ax = np.where(tiny[t][:, None], prev_dir, ax)
        k = np.rint((np.einsum("ij,ij->i", prev, ax) - th) / TWO_PI)
        best = (th + TWO_PI * k)[:, None] * ax
        v = valid[t]
        if v.all():
            out[t] = prev = best
        else:
            out[t][v] = best[v]
            prev = np.where(v[:, None], best, prev)
    return out.reshape(shape)


def _euler_to_rotvec(angles: np.ndarray, order: str) -> np.ndarray:
    """Per-frame rotation vectors (|r| <= pi, not yet continuous); NaN rows stay NaN."""
    ok = np.all(np.isfinite(angles), axis=1)
    rotvec = np.full(angles.shape, np.nan)
    if ok.any():
        rotvec[ok] = Rotation.from_euler(order, angles[ok]).as_rotvec()
    return rotvec


def euler_to_axis_angle(angles: np.ndarray, order: str) -> np.ndarray:
    """Euler angles (T, 3) in radians, in the given order, -> rotation vectors (T, 3) continuous across frames.

    order: scipy convention, e.g. 'ZXY' (intrinsic, BVH) or 'xyz' (extrinsic, Acclaim 'rx ry rz').
    Rows with NaN (missing frames) stay NaN. The rotations equal Rotation.from_euler(order, angles) exactly.
    """
    angles = np.asarray(angles, dtype=np.float64)
    if angles.ndim != 2 or angles.shape[1] != 3:
        raise ValueError(f"euler_to_axis_angle expects (T, 3) angles, got shape {angles.shape}")
    return continuous_rotvec(_euler_to_rotvec(angles, order))


# Rotation channels recognised by name, and the Euler convention each naming implies.
_ACCLAIM_ROTATION = re.compile(r"^r([xyz])$")          # joint.rx  (ASF/AMC): extrinsic, in listed order
_BVH_ROTATION = re.compile(r"^([XYZ])rotation$", re.I)  # joint.Zrotation (BVH): intrinsic, in listed order


def rotation_groups(channels: list[str]) -> list[tuple[str, list[int], str]]:
    """Joints with exactly three rotation channels: [(joint, [i, j, k], euler_order), ...] in file order.

    Recognises Acclaim names ('rhumerus.rx') -> extrinsic order ('xyz') and BVH names ('Hips.Zrotation') ->
    intrinsic order ('ZXY'); joints with 1 or 2 rotation DOFs are left out (they are already minimal).
    """
    found: dict[str, list[tuple[int, str, str]]] = {}
    for i, name in enumerate(channels):
        if "." not in name:
            continue
        joint, suffix = name.rsplit(".", 1)
        m = _ACCLAIM_ROTATION.match(suffix)
        if m:
            found.setdefault(joint, []).append((i, m.group(1).lower(), "acclaim"))
            continue
        m = _BVH_ROTATION.match(suffix)
        if m:
            found.setdefault(joint, []).append((i, m.group(1).upper(), "bvh"))
    groups = []
    for joint, items in found.items():
        axes = "".join(a for _, a, _ in items)
        kinds = {k for _, _, k in items}
        if len(items) == 3 and len(kinds) == 1 and sorted(axes.lower()) == ["x", "y", "z"]:
            groups.append((joint, [i for i, _, _ in items], axes))
    return groups


def to_axis_angle_channels(X: np.ndarray, channels: list[str], angle_mask: np.ndarray):
    """Replace each 3-rotation joint's Euler channels (radians) by rotation-vector channels joint.ax/.ay/.az.

    The new channels take the place of the joint's first rotation channel; all other channels keep their order.
    Returns (X, channels, angle_mask). Raises ValueError if no joint has three rotation channels.
    """
    groups = rotation_groups(channels)
    if not groups:
        raise ValueError("axis_angle=True but no joint has three rotation channels "
                         "(expected names like 'joint.rx/.ry/.rz' or 'Joint.Zrotation/.Xrotation/.Yrotation')")
    # All joints go through the (sequential, per-frame) continuity pass together: one loop over T, not one per joint.
    rotvecs = np.stack([_euler_to_rotvec(np.asarray(X[:, idx], dtype=np.float64), order)
                        for _, idx, order in groups], axis=1)
    rotvecs = continuous_rotvec(rotvecs)
    replaced = {}
    for g, (joint, idx, _) in enumerate(groups):
        replaced[idx[0]] = (joint, rotvecs[:, g, :])
        for i in idx[1:]:
            replaced[i] = None
    columns, names, mask = [], [], []
    for i, name in enumerate(channels):
        if i not in replaced:
            columns.append(X[:, i:i + 1])
            names.append(name)
            mask.append(bool(angle_mask[i]))
        elif replaced[i] is not None:
            joint, rv = replaced[i]
            columns.append(rv)
            names.extend([f"{joint}.ax", f"{joint}.ay", f"{joint}.az"])
            mask.extend([True, True, True])
    X_new = np.concatenate(columns, axis=1) if columns else np.empty((X.shape[0], 0))
    return X_new, names, np.array(mask, dtype=bool)
