# Copyright 2026 The mcis_ros authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
Forward and inverse kinematics of the 22-joint skeleton, and rigid projection of positions.

A pose is (root position (3,), local rotations (22, 3, 3)); local rotation j is relative to
joint j's parent, and joint 0's local rotation is its global orientation. Rotations map rest
pose vectors (skeleton offsets) to the posed frame: p_c = p_j + G_j @ offset_c.

:func:`project_bone_lengths` makes joint positions that a model decoded (whose bones stretch
from frame to frame) rigid: every bone set to a given length along its decoded direction.
"""

from typing import Sequence, Tuple

from mcis_ros.core.motion.rotations import kabsch, normalize, rotation_between
from mcis_ros.core.motion.skeleton import (
    default_offsets_m, HINGE_JOINTS, L_HIP, NUM_JOINTS, PARENTS, PELVIS, R_HIP, Skeleton,
    SPINE_TWIST)
import numpy as np

CHILDREN = tuple(tuple(c for c in range(NUM_JOINTS) if PARENTS[c] == j) for j in range(NUM_JOINTS))


def global_from_local(local_rot: np.ndarray) -> np.ndarray:
    """Global joint rotations (..., 22, 3, 3) from local ones."""
    glob = np.empty_like(np.asarray(local_rot, dtype=np.float64))
    glob[..., 0, :, :] = local_rot[..., 0, :, :]
    for j in range(1, NUM_JOINTS):
        glob[..., j, :, :] = glob[..., PARENTS[j], :, :] @ local_rot[..., j, :, :]
    return glob


def local_from_global(global_rot: np.ndarray) -> np.ndarray:
    """Local joint rotations (..., 22, 3, 3) from global ones."""
    g = np.asarray(global_rot, dtype=np.float64)
    local = np.empty_like(g)
    local[..., 0, :, :] = g[..., 0, :, :]
    parents = list(PARENTS[1:])
    local[..., 1:, :, :] = np.swapaxes(g[..., parents, :, :], -1, -2) @ g[..., 1:, :, :]
    return local


def forward_kinematics(skeleton: Skeleton, root_pos: np.ndarray,
                       local_rot: np.ndarray) -> np.ndarray:
    """Joint positions (..., 22, 3) from root positions (..., 3) and local rotations."""
    return _fk(skeleton.offsets_m, root_pos, local_rot)


def forward_kinematics_batch(offsets_m: np.ndarray, root_pos: np.ndarray,
                             local_rot: np.ndarray) -> np.ndarray:
    """
    Run :func:`forward_kinematics` for C characters at once, each with its own rest offsets.

    ``offsets_m`` (C, 22, 3) (the characters' ``Skeleton.offsets_m``), ``root_pos``
    (C, ..., 3), ``local_rot`` (C, ..., 22, 3, 3); returns joint positions (C, ..., 22, 3),
    equal to calling the single version per character.
    """
    off = np.asarray(offsets_m, dtype=np.float64)
    root = np.asarray(root_pos, dtype=np.float64)
    if off.shape != (root.shape[0], NUM_JOINTS, 3):
        raise ValueError(f'need offsets ({root.shape[0]}, {NUM_JOINTS}, 3) for '
                         f'{root.shape[0]} characters, got {off.shape}')
    extra = (1,) * (root.ndim - 2)
    return _fk(off.reshape(off.shape[:1] + extra + (NUM_JOINTS, 3)), root, local_rot)


def _fk(off: np.ndarray, root_pos: np.ndarray, local_rot: np.ndarray) -> np.ndarray:
    """FK with rest offsets (..., 22, 3) broadcastable to the poses (the one FK loop)."""
    glob = global_from_local(local_rot)
    pos = np.empty(glob.shape[:-2] + (3,))
    pos[..., 0, :] = root_pos
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        pos[..., j, :] = pos[..., p, :] + (glob[..., p, :, :] @ off[..., j, :, None])[..., 0]
    return pos


# Gauss-Seidel sweeps of project_bone_lengths before its exact walk: at 4, the scenes' jerk
# is below the decoded motion's (docs/model.md, "Rigid skeletons"); more change little.
PROJECTION_SWEEPS = 4
# Joints the sweeps never move for their children: the pelvis, and the hips, whose line is a
# character's heading (``representation.facing_direction``), so that it stays as decoded.
_SWEEP_PINNED = (PELVIS, L_HIP, R_HIP)


def project_bone_lengths(positions: np.ndarray, lengths_m: np.ndarray,
                         sweeps: int = PROJECTION_SWEEPS) -> np.ndarray:
    """
    Return positions (..., 22, 3) with bone j (parent -> j) exactly ``lengths_m[..., j - 1]``.

    ``lengths_m`` (..., 21), metres in joint order 1..21 (``Skeleton.bone_lengths_m``),
    broadcasts against the leading dimensions of ``positions``. The pelvis stays where it is.

    First ``sweeps`` Gauss-Seidel sweeps over the bones, root first, of the distance
    constraint of position-based dynamics (Mueller et al. 2007; unit masses): each bone's
    error is split between its two ends, so that the joints move little and an error is not
    handed down the chain to the hands and feet (whose jerk that would raise, frame by
    frame). The pelvis and the hips take none of their children's errors: the hips only
    slide along their bones from the pelvis, so that the heading (the hip line) stays as
    decoded. Then the exact walk, root first: p'_j = p'_parent + L_j *
    unit(p_j - p_parent) on the swept positions, so every bone has its length to float
    precision. With ``sweeps=0`` only the walk runs, and every bone keeps its decoded
    direction. A bone of (near) zero length takes the default T-pose's direction.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.shape[-2:] != (NUM_JOINTS, 3):
        raise ValueError(f'positions must be (..., {NUM_JOINTS}, 3), got {pos.shape}')
    lengths = np.asarray(lengths_m, dtype=np.float64)
    if lengths.shape[-1:] != (NUM_JOINTS - 1,):
        raise ValueError(f'need {NUM_JOINTS - 1} bone lengths, got shape {lengths.shape}')
    shape = np.broadcast_shapes(pos.shape, lengths.shape[:-1] + (NUM_JOINTS, 3))
    # Joints first, so that each joint's slice is contiguous: x (22, ..., 3), bone (21, ..., 1).
    x = np.moveaxis(np.broadcast_to(pos, shape), -2, 0).copy()
    bone_m = np.moveaxis(np.broadcast_to(lengths, shape[:-2] + (NUM_JOINTS - 1,)), -1, 0)
    bone_m = bone_m[..., None].copy()
    for _ in range(int(sweeps)):
        for j in range(1, NUM_JOINTS):
            p = PARENTS[j]
            d = x[j] - x[p]
            r = np.sqrt(np.einsum('...i,...i->...', d, d))[..., None]
            corr = d * (1.0 - bone_m[j - 1] / np.maximum(r, 1e-9))
            if p in _SWEEP_PINNED:  # the child takes the whole correction
                x[j] -= corr
            else:
                corr *= 0.5
                x[p] += corr
                x[j] -= corr
    rest = default_offsets_m()[1:]
    rest = rest / np.linalg.norm(rest, axis=-1, keepdims=True)
    out = np.empty_like(x)
    out[0] = x[0]
    for j in range(1, NUM_JOINTS):  # parents precede children in the joint order
        p = PARENTS[j]
        bone = x[j] - x[p]
        norm = np.sqrt(np.einsum('...i,...i->...', bone, bone))[..., None]
        unit = np.where(norm > 1e-9, bone / np.maximum(norm, 1e-9), rest[j - 1])
        np.add(out[p], unit * bone_m[j - 1], out=out[j])
    return np.moveaxis(out, 0, -2)


def _mv(mat: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """Return mat @ vec for stacks of matrices (..., 3, 3) and vectors (..., 3)."""
    return np.einsum('...ij,...j->...i', mat, vec)


def _fit_multi_child(off: np.ndarray, pos: np.ndarray, j: int) -> np.ndarray:
    """Global rotation of a branching joint: Kabsch of its child offsets onto the data."""
    kids = list(CHILDREN[j])
    src = np.broadcast_to(off[..., kids, :], pos.shape[:-2] + (len(kids), 3))
    dst = pos[..., kids, :] - pos[..., j:j + 1, :]
    # Children at similar distances; add the cross product of the first two as a third,
    # well-conditioned direction so that planar child sets still fix the rotation.
    src_n = normalize(src)
    dst_n = normalize(dst)
    src_x = normalize(np.cross(src_n[..., 0, :], src_n[..., 1, :]))[..., None, :]
    dst_x = normalize(np.cross(dst_n[..., 0, :], dst_n[..., 1, :]))[..., None, :]
    return kabsch(np.concatenate([src_n, src_x], -2), np.concatenate([dst_n, dst_x], -2))


def _hinge_secondary(pos: np.ndarray, swing_rot: np.ndarray, j: int, c: int,
                     rest_axis: np.ndarray, bone_dir: np.ndarray) -> np.ndarray:
    """Direction fixing the twist of joint j: the bend axis of its hinge child c."""
    g = CHILDREN[c][0]
    upper = pos[..., c, :] - pos[..., j, :]
    lower = pos[..., g, :] - pos[..., c, :]
    axis_now = np.cross(upper, lower)
    sin_bend = np.linalg.norm(axis_now, axis=-1) / np.maximum(
        np.linalg.norm(upper, axis=-1) * np.linalg.norm(lower, axis=-1), 1e-9)
    # Blend to the swing-only solution when the limb is nearly straight (bend < ~15 deg).
    w = np.clip(sin_bend / 0.26, 0.0, 1.0)[..., None]
    swing_axis = _mv(swing_rot, rest_axis)
    return _orthogonal_unit(w * normalize(axis_now) + (1.0 - w) * swing_axis, bone_dir,
                            swing_axis)


def _orthogonal_unit(v: np.ndarray, bone_dir: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """``v`` made orthogonal to ``bone_dir`` and unit length (``fallback`` if degenerate)."""
    v = v - np.sum(v * bone_dir, -1, keepdims=True) * bone_dir
    degenerate = np.linalg.norm(v, axis=-1, keepdims=True) < 1e-6
    fb = fallback - np.sum(fallback * bone_dir, -1, keepdims=True) * bone_dir
    return normalize(np.where(degenerate, fb, v))


def _triad(rest_bone: np.ndarray, rest_second: np.ndarray, bone_dir: np.ndarray,
           second: np.ndarray) -> np.ndarray:
    """Rotation taking the rest bone exactly onto ``bone_dir`` and rest_second towards second."""
    rest_bone = normalize(rest_bone)
    rest_second = normalize(rest_second - np.sum(rest_second * rest_bone, -1, keepdims=True)
                            * rest_bone)
    third = np.cross(rest_bone, rest_second)
    src = np.stack(np.broadcast_arrays(rest_bone, rest_second, third), -2)
    dst = np.stack([bone_dir, second, np.cross(bone_dir, second)], -2)
    return dst.swapaxes(-1, -2) @ src


def inverse_kinematics(skeleton: Skeleton,
                       positions: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Root positions and local rotations whose FK best reproduces ``positions`` (..., 22, 3).

    Branching joints (pelvis, spine3) are fitted by Kabsch over their children; single-child
    joints point their bone exactly at the child. Twist about a bone comes from the bend
    plane of knees and elbows where they are bent (the skeleton's hinge axes), is spread
    evenly along the spine between pelvis and spine3, and is otherwise inherited from the
    parent (minimal swing). Leaves (feet, head, wrists) keep their parent's orientation.
    FK(IK(p)) == p up to float error when p has this skeleton's bone lengths.
    """
    return _ik(skeleton.offsets_m, skeleton.hinge_axes, positions)


def inverse_kinematics_batch(skeletons: Sequence[Skeleton],
                             positions: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Run :func:`inverse_kinematics` for C characters at once, each with its own skeleton.

    ``positions`` (C, ..., 22, 3); returns root positions (C, ..., 3) and local rotations
    (C, ..., 22, 3, 3), equal to calling the single version per character.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.shape[0] != len(skeletons):
        raise ValueError(f'{len(skeletons)} skeletons for {pos.shape[0]} characters')
    extra = (1,) * (pos.ndim - 3)
    off = np.stack([s.offsets_m for s in skeletons]).reshape((len(skeletons),) + extra
                                                             + (NUM_JOINTS, 3))
    hinge = np.stack([s.hinge_axes for s in skeletons]).reshape(
        (len(skeletons),) + extra + (len(HINGE_JOINTS), 3))
    return _ik(off, hinge, pos)


def _ik(off: np.ndarray, hinge: np.ndarray,
        positions: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """IK with offsets (..., 22, 3) and hinge axes (..., 4, 3) broadcastable to positions."""
    pos = np.asarray(positions, dtype=np.float64)
    if pos.shape[-2:] != (NUM_JOINTS, 3):
        raise ValueError(f'positions must be (..., {NUM_JOINTS}, 3), got {pos.shape}')
    batch = pos.shape[:-2]
    glob = np.empty(batch + (NUM_JOINTS, 3, 3))
    branching = {j: _fit_multi_child(off, pos, j)
                 for j in range(NUM_JOINTS) if len(CHILDREN[j]) > 1}
    lateral = np.array([1.0, 0.0, 0.0])
    for j in range(NUM_JOINTS):
        kids = CHILDREN[j]
        parent_rot = glob[..., PARENTS[j], :, :] if j > 0 else np.broadcast_to(
            np.eye(3), batch + (3, 3))
        if j in branching:
            glob[..., j, :, :] = branching[j]
            continue
        if not kids:
            glob[..., j, :, :] = parent_rot
            continue
        c = kids[0]
        want = pos[..., c, :] - pos[..., j, :]
        bone_dir = normalize(want)
        rest = off[..., c, :]
        # Minimal swing from the parent's frame (the rest offset as the parent carries it).
        swing = rotation_between(_mv(parent_rot, rest), want) @ parent_rot
        if c in HINGE_JOINTS:
            rest_axis = hinge[..., HINGE_JOINTS.index(c), :]
            second = _hinge_secondary(pos, swing, j, c, rest_axis, bone_dir)
            glob[..., j, :, :] = _triad(rest, rest_axis, bone_dir, second)
        elif j in SPINE_TWIST:
            lo, hi, frac = SPINE_TWIST[j]
            side = (1.0 - frac) * (branching[lo] @ lateral) + frac * (branching[hi] @ lateral)
            second = _orthogonal_unit(side, bone_dir, swing @ lateral)
            glob[..., j, :, :] = _triad(rest, lateral, bone_dir, second)
        else:
            glob[..., j, :, :] = swing
    return pos[..., 0, :].copy(), local_from_global(glob)
