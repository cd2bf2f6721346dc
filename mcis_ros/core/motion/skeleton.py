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
The 22-joint SMPL body skeleton that InterGen uses, and where it sits in CMU's ASF.

Joint order, parents, kinematic chains, mirror pairs and foot joints follow the InterGen
specification (``shared/research/intergen.md`` section 3). Names are SMPL's in snake_case so
that they can be used as URDF link and joint names (REP-144 style).

The rest pose is a T-pose facing +Z with the character's left side on +X and Y up, as in both
the SMPL rest frame and the CMU ASF rest pose.
"""

from dataclasses import dataclass
from typing import Dict, Tuple

import numpy as np

JOINT_NAMES: Tuple[str, ...] = (
    'pelvis', 'left_hip', 'right_hip', 'spine1', 'left_knee', 'right_knee', 'spine2',
    'left_ankle', 'right_ankle', 'spine3', 'left_foot', 'right_foot', 'neck', 'left_collar',
    'right_collar', 'head', 'left_shoulder', 'right_shoulder', 'left_elbow', 'right_elbow',
    'left_wrist', 'right_wrist',
)
NUM_JOINTS = len(JOINT_NAMES)
JOINT_INDEX: Dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}

PARENTS: Tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
)

# InterGen / HumanML3D t2m_kinematic_chain: defines the 21 bones.
KINEMATIC_CHAINS: Tuple[Tuple[int, ...], ...] = (
    (0, 2, 5, 8, 11), (0, 1, 4, 7, 10), (0, 3, 6, 9, 12, 15), (9, 14, 17, 19, 21),
    (9, 13, 16, 18, 20),
)
# Bones as (parent, child) pairs, one per non-root joint, in joint order.
BONES: Tuple[Tuple[int, int], ...] = tuple((PARENTS[j], j) for j in range(1, NUM_JOINTS))

# Left/right pairs swapped by mirroring (InterGen spec section 2.4).
MIRROR_PAIRS: Tuple[Tuple[int, int], ...] = (
    (1, 2), (4, 5), (7, 8), (10, 11), (13, 14), (16, 17), (18, 19), (20, 21),
)
MIRROR_PERMUTATION: Tuple[int, ...] = tuple(
    next((b if a == j else a for a, b in MIRROR_PAIRS if j in (a, b)), j)
    for j in range(NUM_JOINTS)
)

PELVIS = 0
L_HIP, R_HIP = 1, 2
L_SHOULDER, R_SHOULDER = 16, 17
# Foot-contact joints in the 262-d feature order: L_ankle, L_foot, R_ankle, R_foot.
FOOT_JOINTS: Tuple[int, ...] = (7, 10, 8, 11)
# Height thresholds (m) below which the matching foot joint may be in contact.
FOOT_HEIGHT_THRESHOLDS_M: Tuple[float, ...] = (0.12, 0.05, 0.12, 0.05)
# Squared per-frame displacement (m^2) below which a foot joint is considered still.
FOOT_VELOCITY_THRESHOLD = 0.001

# Hinge joints whose bend plane fixes the twist of the parent in inverse kinematics:
# joint -> default hinge axis in the rest frame (positive flexion turns the child bone about
# it). A skeleton retargeted from mocap carries its own axes (``Skeleton.hinge_axes``).
HINGE_JOINTS: Tuple[int, ...] = (4, 5, 18, 19)
DEFAULT_HINGE_AXES: Tuple[Tuple[float, float, float], ...] = (
    (1.0, 0.0, 0.0),   # left knee: shin swings back
    (1.0, 0.0, 0.0),   # right knee
    (0.0, -1.0, 0.0),  # left elbow: forearm swings forward
    (0.0, 1.0, 0.0),   # right elbow
)
# Single-child spine joints whose twist is interpolated between two fully fitted joints:
# joint -> (lower joint, upper joint, fraction of the way up).
SPINE_TWIST: Dict[int, Tuple[int, int, float]] = {3: (0, 9, 1.0 / 3.0), 6: (0, 9, 2.0 / 3.0)}


@dataclass(frozen=True)
class Skeleton:
    """A 22-joint skeleton: rest offsets (metres) from each joint's parent, Y-up."""

    offsets_m: np.ndarray  # (22, 3), row 0 is zero
    name: str = 'skeleton'
    hinge_axes: np.ndarray = None  # (4, 3) rest-frame axes of HINGE_JOINTS

    def __post_init__(self):
        offsets = np.asarray(self.offsets_m, dtype=np.float64)
        if offsets.shape != (NUM_JOINTS, 3) or not np.all(np.isfinite(offsets)):
            raise ValueError(
                f'skeleton offsets must be a finite ({NUM_JOINTS}, 3) array, got '
                f'{offsets.shape}')
        axes = np.asarray(DEFAULT_HINGE_AXES if self.hinge_axes is None else self.hinge_axes,
                          dtype=np.float64)
        if axes.shape != (len(HINGE_JOINTS), 3) or not np.all(np.isfinite(axes)):
            raise ValueError(f'hinge axes must be a finite ({len(HINGE_JOINTS)}, 3) array')
        object.__setattr__(self, 'offsets_m', offsets)
        object.__setattr__(self, 'hinge_axes', axes / np.linalg.norm(axes, axis=-1,
                                                                     keepdims=True))

    def hinge_axis(self, joint: int) -> np.ndarray:
        """Rest-frame hinge axis of a knee or elbow joint."""
        return self.hinge_axes[HINGE_JOINTS.index(joint)]

    @property
    def bone_lengths_m(self) -> np.ndarray:
        """Length of each of the 21 bones, in joint order 1..21."""
        return np.linalg.norm(self.offsets_m[1:], axis=-1)

    def rest_positions(self) -> np.ndarray:
        """Joint positions (22, 3) of the rest pose with the pelvis at the origin."""
        pos = np.zeros((NUM_JOINTS, 3))
        for j in range(1, NUM_JOINTS):
            pos[j] = pos[PARENTS[j]] + self.offsets_m[j]
        return pos

    def mirrored(self) -> 'Skeleton':
        """Skeleton reflected in x with left and right swapped."""
        off = self.offsets_m[list(MIRROR_PERMUTATION)].copy()
        off[:, 0] *= -1.0
        # An axis is a pseudo-vector: under the x reflection its y and z flip.
        axes = self.hinge_axes[[1, 0, 3, 2]] * np.array([1.0, -1.0, -1.0])
        return Skeleton(off, name=f'{self.name}_mirror', hinge_axes=axes)

    @staticmethod
    def from_positions(positions: np.ndarray, name: str = 'skeleton') -> 'Skeleton':
        """
        Skeleton whose bones have the median lengths of a (T, 22, 3) sequence.

        Bone directions are those of a default T-pose; only lengths come from the data.
        """
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, NUM_JOINTS, 3)
        lengths = np.median(
            np.linalg.norm(pos[:, 1:] - pos[:, list(PARENTS[1:])], axis=-1), axis=0)
        directions = default_offsets_m()[1:]
        directions = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
        off = np.zeros((NUM_JOINTS, 3))
        off[1:] = directions * lengths[:, None]
        return Skeleton(off, name=name)


def default_offsets_m() -> np.ndarray:
    """Rest offsets (22, 3) of an average adult T-pose, used where no subject is known."""
    return np.array([
        [0.0, 0.0, 0.0],        # pelvis
        [0.09, -0.08, 0.0],     # left_hip
        [-0.09, -0.08, 0.0],    # right_hip
        [0.0, 0.12, 0.0],       # spine1
        [0.0, -0.40, 0.0],      # left_knee
        [0.0, -0.40, 0.0],      # right_knee
        [0.0, 0.12, 0.0],       # spine2
        [0.0, -0.41, 0.0],      # left_ankle
        [0.0, -0.41, 0.0],      # right_ankle
        [0.0, 0.06, 0.0],       # spine3
        [0.0, -0.06, 0.12],     # left_foot
        [0.0, -0.06, 0.12],     # right_foot
        [0.0, 0.06, 0.0],       # neck
        [0.08, 0.01, 0.0],      # left_collar
        [-0.08, 0.01, 0.0],     # right_collar
        [0.0, 0.19, 0.0],       # head
        [0.12, 0.02, 0.0],      # left_shoulder
        [-0.12, 0.02, 0.0],     # right_shoulder
        [0.28, 0.0, 0.0],       # left_elbow
        [-0.28, 0.0, 0.0],      # right_elbow
        [0.25, 0.0, 0.0],       # left_wrist
        [-0.25, 0.0, 0.0],      # right_wrist
    ])


# Where each of the 22 joints sits in CMU's 31-bone ASF hierarchy (subjects 60/61).
#
# An ASF bone runs from its parent's end to its own end; "X end" below is that end point.
# Each of our joints also has a *driver* bone whose global rotation is the joint's global
# rotation, i.e. the CMU bone that carries the joint's child offsets. Where one of our
# bones spans CMU bones with a joint between them, or a joint's children hang off two
# CMU bones, the child is placed rigidly in the driver's frame: that is the retargeting
# approximation, measured in the tests (test/core/test_cmu.py) and in docs.
#
# joint:           position                                   driver bone
# pelvis           root position                              root
# left_hip         lhipjoint end (lhipjoint has no DOF)       lfemur
# spine1           root + R(root) * lowerback vector           upperback   (approx.)
# left_knee        lfemur end                                 ltibia
# spine2           spine1 + R(upperback) * upperback vector    thorax
# left_ankle       ltibia end                                 lfoot
# spine3           spine2 + R(thorax) * thorax vector / 2      thorax
# left_foot        lfoot end (ball of the foot)                ltoes
# neck             thorax end                                 lowerneck
# left_collar      thorax end + R(thorax) * 0.4 * clavicle     lclavicle   (approx.)
# head             neck + R(lowerneck) * (lower + upper neck)  head        (approx.)
# left_shoulder    lclavicle end                              lhumerus
# left_elbow       lhumerus end                               lradius
# left_wrist       lradius end                                lwrist
# (right side likewise). CMU's hands, fingers, thumbs and toes are not represented.
COLLAR_FRACTION = 0.4

CMU_DRIVER_BONES: Tuple[str, ...] = (
    'root', 'lfemur', 'rfemur', 'upperback', 'ltibia', 'rtibia', 'thorax', 'lfoot', 'rfoot',
    'thorax', 'ltoes', 'rtoes', 'lowerneck', 'lclavicle', 'rclavicle', 'head', 'lhumerus',
    'rhumerus', 'lradius', 'rradius', 'lwrist', 'rwrist',
)
