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
InterGen's per-person 262-d motion representation (spec section 2), vectorised over batches.

Feature frame t of a person covers pose frames t and t+1:

====================  ======  =====================================================
slice                 size    content
====================  ======  =====================================================
``[0:66]``            22x3    joint positions at t in the pair's canonical frame (m)
``[66:132]``          22x3    position(t+1) - position(t), metres per frame
``[132:258]``         21x6    local rotation of joints 1..21 at t, InterGen 6D layout
``[258:262]``         4       foot contacts L_ankle, L_foot, R_ankle, R_foot (0/1)
====================  ======  =====================================================

The canonical frame of a pair window is person A's at its first frame: pelvis x/z at the
origin and facing +Z (left = +X), Y up. Person B goes through the same transform. Unlike
InterGen, which lifts each person's lowest joint of each window to y = 0, heights here are
kept as they are, relative to the floor (y = 0) fixed once per take when the data set is
prepared: per-window floors would make consecutive clips of a live stream disagree.
"""

from dataclasses import dataclass
from typing import Tuple

from mcis_ros.core.motion.kinematics import project_bone_lengths
from mcis_ros.core.motion.rotations import matrix_to_6d, normalize, rot6d_to_matrix
from mcis_ros.core.motion.skeleton import (
    FOOT_HEIGHT_THRESHOLDS_M, FOOT_JOINTS, FOOT_VELOCITY_THRESHOLD, L_HIP, MIRROR_PERMUTATION,
    NUM_JOINTS, R_HIP)
import numpy as np

FEATURE_DIM = 262
POS_SLICE = slice(0, 66)
VEL_SLICE = slice(66, 132)
ROT_SLICE = slice(132, 258)
CONTACT_SLICE = slice(258, 262)
_MIRROR = np.diag([-1.0, 1.0, 1.0])


@dataclass(frozen=True)
class CanonicalFrame:
    """World -> canonical map p_c = R (p_w - o): R a yaw about +Y, o on the floor (y = 0)."""

    rotation: np.ndarray  # (..., 3, 3)
    origin_m: np.ndarray  # (..., 3)

    def to_canonical(self, points: np.ndarray) -> np.ndarray:
        """Map world points (..., N, 3) (batch dims matching the frame's) to canonical."""
        return (points - self.origin_m[..., None, :]) @ np.swapaxes(self.rotation, -1, -2)

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Map canonical points (..., N, 3) back to the world frame."""
        return points @ self.rotation + self.origin_m[..., None, :]

    def rotate_to_world(self, vectors: np.ndarray) -> np.ndarray:
        """Map canonical direction vectors (..., N, 3) to world (no translation)."""
        return vectors @ self.rotation


def facing_direction(positions: np.ndarray) -> np.ndarray:
    """Return the unit horizontal facing direction (..., 3): up x (R_hip - L_hip)."""
    across = positions[..., R_HIP, :] - positions[..., L_HIP, :]
    across = across * np.array([1.0, 0.0, 1.0])
    forward = np.cross(np.array([0.0, 1.0, 0.0]), across)
    return normalize(forward)


def heading_frame(origin_m: np.ndarray, heading_rad: np.ndarray) -> CanonicalFrame:
    """
    Build the frame that maps a pose at ``origin_m`` facing ``heading_rad`` to canonical.

    A heading of 0 faces +Z; positive angles turn towards +X. Only x/z of the origin count.
    """
    yaw = np.asarray(heading_rad, dtype=np.float64)
    c, s = np.cos(-yaw), np.sin(-yaw)
    zero, one = np.zeros_like(c), np.ones_like(c)
    rot = np.stack([np.stack([c, zero, s], -1), np.stack([zero, one, zero], -1),
                    np.stack([-s, zero, c], -1)], -2)
    origin = np.asarray(origin_m, dtype=np.float64) * np.array([1.0, 0.0, 1.0])
    return CanonicalFrame(rotation=rot, origin_m=origin)


def heading_of(pose: np.ndarray) -> np.ndarray:
    """Return the heading angle (...,) of poses (..., 22, 3): 0 faces +Z, + towards +X."""
    fwd = facing_direction(pose)
    return np.arctan2(fwd[..., 0], fwd[..., 2])


def canonical_frame(pose: np.ndarray) -> CanonicalFrame:
    """Return the canonical frame of a pose (..., 22, 3): pelvis x/z to the origin, facing +Z."""
    return heading_frame(pose[..., 0, :], heading_of(pose))


def foot_contacts(positions: np.ndarray) -> np.ndarray:
    """Binary contacts (..., T-1, 4) from positions (..., T, 22, 3) (spec section 2.2 step 5)."""
    feet = positions[..., list(FOOT_JOINTS), :]
    disp2 = np.sum((feet[..., 1:, :, :] - feet[..., :-1, :, :]) ** 2, axis=-1)
    height = feet[..., :-1, :, 1]
    return ((disp2 < FOOT_VELOCITY_THRESHOLD)
            & (height < np.asarray(FOOT_HEIGHT_THRESHOLDS_M))).astype(np.float64)


def person_features(positions: np.ndarray, local_rot: np.ndarray) -> np.ndarray:
    """
    Build the 262-d features (..., T-1, 262) of one person.

    From canonical positions (..., T, 22, 3) and local rotations (..., T, 22, 3, 3).
    """
    pos = np.asarray(positions, dtype=np.float64)
    t = pos.shape[-3]
    if t < 2:
        raise ValueError('need at least two pose frames to build features')
    vel = pos[..., 1:, :, :] - pos[..., :-1, :, :]
    rot6 = matrix_to_6d(local_rot[..., :-1, 1:, :, :])  # (..., T-1, 21, 6)
    lead = pos.shape[:-3]
    return np.concatenate([
        pos[..., :-1, :, :].reshape(lead + (t - 1, 66)),
        vel.reshape(lead + (t - 1, 66)),
        rot6.reshape(lead + (t - 1, 126)),
        foot_contacts(pos),
    ], axis=-1)


def pair_features(pos_a: np.ndarray, rot_a: np.ndarray, pos_b: np.ndarray,
                  rot_b: np.ndarray) -> Tuple[np.ndarray, CanonicalFrame]:
    """
    Features (..., T-1, 2, 262) of a pair window in A's canonical frame at frame 0.

    ``pos_*`` are world positions (..., T, 22, 3); ``rot_*`` local rotations (..., T, 22, 3, 3).
    Returns the features and the canonical frame (to map generated motion back to world).
    """
    frame = canonical_frame(pos_a[..., 0, :, :])
    out = []
    for pos, rot in ((pos_a, rot_a), (pos_b, rot_b)):
        lead = pos.shape[:-3]
        flat = pos.reshape(lead + (-1, 3))
        canon = frame.to_canonical(flat).reshape(pos.shape)
        # The root's local rotation is its global one: it turns with the frame.
        rot = rot.copy()
        rot[..., 0, :, :] = frame.rotation[..., None, :, :] @ rot[..., 0, :, :]
        out.append(person_features(canon, rot))
    return np.stack(out, axis=-2), frame


def transform_features(features: np.ndarray, frame: CanonicalFrame,
                       to_world: bool) -> np.ndarray:
    """
    Map features (..., T, 262) between a canonical frame and the world frame.

    Positions are transformed as points, velocities as vectors; local rotations (of joints
    1..21) and contacts do not depend on the frame. ``frame`` has the batch dims of
    ``features`` minus the frame axis.
    """
    f = np.array(features, dtype=np.float64, copy=True)
    lead = f.shape[:-1]
    pos = f[..., POS_SLICE].reshape(lead[:-1] + (-1, 3))  # (..., T*22, 3)
    vel = f[..., VEL_SLICE].reshape(lead[:-1] + (-1, 3))
    if to_world:
        pos = frame.to_world(pos)
        vel = frame.rotate_to_world(vel)
    else:
        pos = frame.to_canonical(pos)
        vel = vel @ np.swapaxes(frame.rotation, -1, -2)
    f[..., POS_SLICE] = pos.reshape(lead + (66,))
    f[..., VEL_SLICE] = vel.reshape(lead + (66,))
    return f


def feature_positions(features: np.ndarray) -> np.ndarray:
    """Joint positions (..., 22, 3) stored in features (..., 262)."""
    return np.asarray(features)[..., POS_SLICE].reshape(np.shape(features)[:-1] + (NUM_JOINTS, 3))


def rigid_features(features: np.ndarray, lengths_m: np.ndarray) -> np.ndarray:
    """
    Return features (..., T, 262) whose positions have the bone lengths ``lengths_m`` (..., 21).

    Positions are projected onto the lengths (``kinematics.project_bone_lengths``: pelvis
    kept, the other joints moved little) and velocities recomputed from them, frame t's as
    the projected frame t+1 minus the projected frame t; the last frame's next position is
    its own position plus its velocity, projected likewise. Rotations and contacts are kept.
    ``lengths_m`` broadcasts against the leading dimensions (those before T).
    """
    f = np.array(features, dtype=np.float64, copy=True)
    lead = f.shape[:-1]  # (..., T)
    lengths = np.asarray(lengths_m, dtype=np.float64)[..., None, :]  # (..., 1, 21) over T
    pos = feature_positions(f)  # (..., T, 22, 3)
    vel = f[..., VEL_SLICE].reshape(pos.shape)
    # One projection of the T frames and the one after the last: (..., T + 1, 22, 3).
    after = pos[..., -1:, :, :] + vel[..., -1:, :, :]  # (..., 1, 22, 3)
    both = project_bone_lengths(np.concatenate([pos, after], axis=-3), lengths)
    rigid, nxt = both[..., :-1, :, :], both[..., 1:, :, :]  # frames t and t + 1
    f[..., POS_SLICE] = rigid.reshape(lead + (66,))
    f[..., VEL_SLICE] = (nxt - rigid).reshape(lead + (66,))
    return f


def feature_rotations(features: np.ndarray) -> np.ndarray:
    """Local rotation matrices (..., 21, 3, 3) of joints 1..21 stored in features."""
    d6 = np.asarray(features)[..., ROT_SLICE].reshape(np.shape(features)[:-1] + (21, 6))
    return rot6d_to_matrix(d6)


def mirror_positions(positions: np.ndarray) -> np.ndarray:
    """Reflect positions (..., 22, 3) in x and swap left/right joints (spec section 2.4)."""
    out = np.asarray(positions)[..., list(MIRROR_PERMUTATION), :].copy()
    out[..., 0] *= -1.0
    return out


def mirror_rotations(local_rot: np.ndarray) -> np.ndarray:
    """Reflect local rotations (..., 22, 3, 3): M R M with M = diag(-1, 1, 1), L/R swapped."""
    return _MIRROR @ np.asarray(local_rot)[..., list(MIRROR_PERMUTATION), :, :] @ _MIRROR


@dataclass(frozen=True)
class Normalizer:
    """Feature normalisation x_n = (x - mean) / std, one 262-vector shared by both persons."""

    mean: np.ndarray
    std: np.ndarray

    def __post_init__(self):
        mean = np.asarray(self.mean, dtype=np.float32)
        std = np.asarray(self.std, dtype=np.float32)
        if mean.shape != (FEATURE_DIM,) or std.shape != (FEATURE_DIM,):
            raise ValueError(f'normaliser needs ({FEATURE_DIM},) mean and std')
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
            raise ValueError('normaliser mean/std must be finite and std > 0')
        object.__setattr__(self, 'mean', mean)
        object.__setattr__(self, 'std', std)

    def normalize(self, x):
        """Normalise features (..., 262); works on numpy arrays and torch tensors."""
        return (x - _like(self.mean, x)) / _like(self.std, x)

    def denormalize(self, x):
        """Undo :meth:`normalize`."""
        return x * _like(self.std, x) + _like(self.mean, x)


def _like(v: np.ndarray, x):
    if isinstance(x, np.ndarray):
        return v
    return x.new_tensor(v)  # torch tensor: same dtype and device
