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

"""CMU ASF/AMC to the 22-joint skeleton (the mapping table is in ``skeleton.py``)."""

from dataclasses import dataclass
from typing import Dict

from mcis_ros.core.motion import asf_amc
from mcis_ros.core.motion.kinematics import forward_kinematics, local_from_global
from mcis_ros.core.motion.skeleton import (
    CMU_DRIVER_BONES, COLLAR_FRACTION, NUM_JOINTS, PARENTS, Skeleton)
import numpy as np


@dataclass
class RetargetedMotion:
    """A CMU take on the 22-joint skeleton, world frame, Y up, metres."""

    skeleton: Skeleton
    root_pos: np.ndarray   # (T, 3)
    local_rot: np.ndarray  # (T, 22, 3, 3)
    cmu_joints: np.ndarray  # (T, 22, 3) the CMU points each joint is meant to match
    fps: float

    @property
    def positions(self) -> np.ndarray:
        """Compute the (T, 22, 3) joint positions by FK of the retargeted pose."""
        return forward_kinematics(self.skeleton, self.root_pos, self.local_rot)


def _joint_points(rest: Dict[str, np.ndarray], rot: Dict[str, np.ndarray],
                  start: Dict[str, np.ndarray], end: Dict[str, np.ndarray],
                  rigid: bool) -> np.ndarray:
    """
    Our 22 joints placed in CMU's FK result.

    With ``rigid`` the approximate joints (spine1, spine2/3, collars, head) are built rigidly
    in their driver frames exactly as the retargeted skeleton places them; otherwise the
    nearest true CMU points are used (for measuring the retargeting error).
    """
    t = rot['root'].shape[:-2]
    p = np.zeros(t + (NUM_JOINTS, 3))

    def vec(frame_bone, bone, scale=1.0):
        return rot[frame_bone] @ (rest[bone] * scale)

    p[..., 0, :] = start['root']
    p[..., 1, :] = end['lhipjoint']
    p[..., 2, :] = end['rhipjoint']
    p[..., 4, :] = end['lfemur']
    p[..., 5, :] = end['rfemur']
    p[..., 7, :] = end['ltibia']
    p[..., 8, :] = end['rtibia']
    p[..., 10, :] = end['lfoot']
    p[..., 11, :] = end['rfoot']
    p[..., 16, :] = end['lclavicle']
    p[..., 17, :] = end['rclavicle']
    p[..., 18, :] = end['lhumerus']
    p[..., 19, :] = end['rhumerus']
    p[..., 20, :] = end['lradius']
    p[..., 21, :] = end['rradius']
    if rigid:
        p[..., 3, :] = p[..., 0, :] + vec('root', 'lowerback')
        p[..., 6, :] = p[..., 3, :] + vec('upperback', 'upperback')
        p[..., 9, :] = p[..., 6, :] + vec('thorax', 'thorax', 0.5)
        p[..., 12, :] = p[..., 9, :] + vec('thorax', 'thorax', 0.5)
        p[..., 13, :] = p[..., 12, :] + vec('thorax', 'lclavicle', COLLAR_FRACTION)
        p[..., 14, :] = p[..., 12, :] + vec('thorax', 'rclavicle', COLLAR_FRACTION)
        p[..., 15, :] = p[..., 12, :] + rot['lowerneck'] @ (rest['lowerneck'] + rest['upperneck'])
    else:
        p[..., 3, :] = end['lowerback']
        p[..., 6, :] = end['upperback']
        p[..., 9, :] = end['upperback'] + vec('thorax', 'thorax', 0.5)
        p[..., 12, :] = end['thorax']
        p[..., 13, :] = end['thorax'] + vec('lclavicle', 'lclavicle', COLLAR_FRACTION)
        p[..., 14, :] = end['thorax'] + vec('rclavicle', 'rclavicle', COLLAR_FRACTION)
        p[..., 15, :] = end['upperneck']
    return p


def retarget(asf: asf_amc.AsfSkeleton, motion: Dict[str, np.ndarray], fps: float,
             name: str = 'cmu') -> RetargetedMotion:
    """Map a parsed CMU take onto the 22-joint skeleton (see the table in skeleton.py)."""
    rot, start, end = asf_amc.forward_kinematics(asf, motion)
    rest = asf_amc.rest_vectors(asf)
    # Rest pose: all rotations identity, root at the origin.
    _, rest_start, rest_end = _rest_fk(asf)
    eye = {b: np.eye(3) for b in rot}
    rest_pts = _joint_points(rest, eye, rest_start, rest_end, rigid=True)
    offsets = np.zeros((NUM_JOINTS, 3))
    for j in range(1, NUM_JOINTS):
        offsets[j] = rest_pts[j] - rest_pts[PARENTS[j]]
    # Hinge axes of knees and elbows: the x axis of the tibia / radius frame (their one DOF).
    hinge_bones = ('ltibia', 'rtibia', 'lradius', 'rradius')
    hinge = np.stack([asf.bones[b].c_matrix[:, 0] for b in hinge_bones])
    skeleton = Skeleton(offsets, name=name, hinge_axes=hinge)
    glob = np.stack([rot[b] for b in CMU_DRIVER_BONES], axis=-3)  # (T, 22, 3, 3)
    cmu_pts = _joint_points(rest, rot, start, end, rigid=False)
    return RetargetedMotion(skeleton=skeleton, root_pos=start['root'].copy(),
                            local_rot=local_from_global(glob), cmu_joints=cmu_pts, fps=fps)


def _rest_fk(asf: asf_amc.AsfSkeleton):
    """CMU FK of the rest pose (one frame, all DOFs zero, root at the origin)."""
    motion = {'root': np.zeros((1, len(asf.root_order)))}
    for name, bone in asf.bones.items():
        if name != 'root' and bone.dofs:
            motion[name] = np.zeros((1, len(bone.dofs)))
    rot, start, end = asf_amc.forward_kinematics(asf, motion)
    return ({k: v[0] for k, v in rot.items()}, {k: v[0] for k, v in start.items()},
            {k: v[0] for k, v in end.items()})


def load_take(asf_path, amc_path, fps: float = 60.0, name: str = 'cmu') -> RetargetedMotion:
    """Read one CMU take (ASF + AMC) and retarget it; raises MocapFormatError on bad files."""
    asf = asf_amc.read_asf(asf_path)
    motion = asf_amc.read_amc(amc_path, asf)
    return retarget(asf, motion, fps=fps, name=name)


def resample(motion: RetargetedMotion, factor: int) -> RetargetedMotion:
    """Keep every ``factor``-th frame (60 -> 30 fps with factor 2)."""
    if factor < 1:
        raise ValueError(f'resample factor must be >= 1, got {factor}')
    return RetargetedMotion(motion.skeleton, motion.root_pos[::factor].copy(),
                            motion.local_rot[::factor].copy(), motion.cmu_joints[::factor].copy(),
                            motion.fps / factor)
