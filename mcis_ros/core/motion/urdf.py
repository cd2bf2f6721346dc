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
URDF of one 22-joint character, driven by a ``sensor_msgs/JointState`` alone.

The model is in REP-103 (x forward, y left, z up, metres): every offset goes through
``frames.to_rep103`` and every rotation through ``frames.rotation_to_rep103``.

Structure (``P`` is the name prefix, e.g. ``a/``; no prefix is fine for one character):

- ``parent_frame`` (default ``world``, a link of the URDF) -> floating root chain: prismatic
  joints ``Ppelvis_tx``, ``Ppelvis_ty``, ``Ppelvis_tz`` along the parent's x, y, z (the pelvis
  position), then the rotary joints ``Ppelvis_z``, ``Ppelvis_x``, ``Ppelvis_y`` (yaw, roll,
  pitch of the pelvis orientation: ``R = Rz @ Rx @ Ry``, ``ROOT_ORDER``). The root pose lives
  in the JointState because tf2 is not available as a wheel; robot_state_publisher turns it
  into TF.
- Every other skeleton joint ``J`` (21 of them) is a ball joint made of three rotary joints
  ``PJ_<a>``, ``PJ_<b>``, ``PJ_<c>`` about the REP-103 axes of its *parent link* frame, parent
  first, with ``R_local = R_a @ R_b @ R_c`` (intrinsic order ``abc``; see ``BALL_ORDERS``).
  The first of the three carries the rest offset of ``J`` from its parent as its origin.
- Joint types and limits (every value :func:`pose_to_joint_positions` and
  :func:`unwrap_continuous` give lies within them): the prismatic joints are limited to
  +-1000 m; of each three rotary joints the first and the last are ``continuous`` (their
  angles cover the whole turn and are unwrapped over time, so a character that keeps turning
  has a root yaw beyond +-pi: :func:`continuous_joints`) and the middle one is ``revolute``
  with limits +-pi/2 (the range of the middle Euler angle).
- Links: ``PJ`` for each of the 22 skeleton joints, with its origin at the joint and its
  orientation the joint's global rotation (so a link frame is exactly the joint's posed
  frame); the massless links between the revolute joints of one chain are named after the
  joint above them, ``PJ_<a>_link`` and ``PJ_<b>_link`` (``Ppelvis_tx_link`` ... for the root).
- Visuals: a sphere at every joint, a cylinder along every bone (in the parent's link), and
  a sphere past each leaf (head, hands, toes), so RViz's RobotModel shows a stick figure.

Axis orders (REP-103 axes, parent first). The middle angle is the one that locks at +/-90
degrees, so each order puts there the axis that the joint turns least about; chosen on the
shipped salsa set (data rotations and IK of its positions), the largest middle angle per
joint is given in brackets:

- ``zxy`` pelvis: yaw, roll, pitch (61 deg);
- ``xzy`` hips: abduction, twist, flexion (67);
- ``yzx`` knees and spine1: flexion first (knees 20, spine1 64);
- ``yxz`` spine2, spine3, neck, head: flexion, side bend, twist (head 58); also feet (15);
- ``yzx`` ankles (68);
- ``zyx`` collars and shoulders: horizontal swing, twist, raise / lower (83: the shoulder is
  near lock in every order);
- ``zxy`` elbows and wrists: flexion (z) first, twist (y) last (CMU wrists twist by up to 90
  degrees, which would lock a y-middle order) (30).

At gimbal lock ``rotations.matrix_to_euler`` gives the first angle the whole rotation about
the shared axis and the last angle zero; the pose is still reproduced exactly.
"""

import math
from typing import Dict, List, Optional, Sequence, Tuple
import xml.etree.ElementTree as ET

from mcis_ros.core.motion.frames import (
    from_rep103, rotation_from_rep103, rotation_to_rep103, to_rep103)
from mcis_ros.core.motion.kinematics import CHILDREN, inverse_kinematics
from mcis_ros.core.motion.rotations import euler_to_matrix, matrix_to_euler, rotation_between
from mcis_ros.core.motion.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS, Skeleton
import numpy as np

ROOT_ORDER = 'zxy'
BALL_ORDERS: Dict[str, str] = {
    'left_hip': 'xzy', 'right_hip': 'xzy', 'spine1': 'yzx',
    'left_knee': 'yzx', 'right_knee': 'yzx', 'spine2': 'yxz',
    'left_ankle': 'yzx', 'right_ankle': 'yzx', 'spine3': 'yxz',
    'left_foot': 'yxz', 'right_foot': 'yxz', 'neck': 'yxz',
    'left_collar': 'zyx', 'right_collar': 'zyx', 'head': 'yxz',
    'left_shoulder': 'zyx', 'right_shoulder': 'zyx', 'left_elbow': 'zxy',
    'right_elbow': 'zxy', 'left_wrist': 'zxy', 'right_wrist': 'zxy',
}
NUM_JOINT_STATES = 6 + 3 * (NUM_JOINTS - 1)
_AXES = {'x': (1.0, 0.0, 0.0), 'y': (0.0, 1.0, 0.0), 'z': (0.0, 0.0, 1.0)}
# Visual sizes (m): joint spheres, bone cylinders, and the sphere past each leaf
# (distance along the leaf's bone, radius).
JOINT_RADIUS_M = 0.035
BONE_RADIUS_M = 0.022
LEAF_VISUALS_M: Dict[str, Tuple[float, float]] = {
    'head': (0.09, 0.09), 'left_wrist': (0.06, 0.04), 'right_wrist': (0.06, 0.04),
    'left_foot': (0.04, 0.03), 'right_foot': (0.04, 0.03),
}
_LIMIT_MIDDLE_RAD = '1.5708'  # just above pi/2, the largest middle Euler angle
_LIMIT_M = '1000'


def _check_prefix(prefix: str) -> str:
    prefix = str(prefix)
    if any(ch.isspace() for ch in prefix) or any(ch in prefix for ch in '<>&"\''):
        raise ValueError(f'name prefix may not contain spaces or XML characters: {prefix!r}')
    return prefix


def _chain(joint: int) -> List[Tuple[str, str]]:
    """(joint suffix, axis) of the joints that move link ``joint``, parent first."""
    if joint == 0:
        return [('pelvis_tx', 'x'), ('pelvis_ty', 'y'), ('pelvis_tz', 'z')] + [
            (f'pelvis_{a}', a) for a in ROOT_ORDER]
    name = JOINT_NAMES[joint]
    return [(f'{name}_{a}', a) for a in BALL_ORDERS[name]]


def joint_state_names(prefix: str = '') -> List[str]:
    """
    Return the 69 movable URDF joint names in JointState order.

    Root chain first (``pelvis_tx``, ``pelvis_ty``, ``pelvis_tz``, then ``pelvis_<axis>`` in
    ``ROOT_ORDER``: ``pelvis_z``, ``pelvis_x``, ``pelvis_y``), then the three revolute joints
    of skeleton joints 1..21 in joint-index order, each in its ``BALL_ORDERS`` order; every
    name starts with ``prefix``.
    """
    prefix = _check_prefix(prefix)
    return [prefix + suffix for j in range(NUM_JOINTS) for suffix, _ in _chain(j)]


def continuous_joints() -> np.ndarray:
    """
    Return the mask (69,) of the ``continuous`` joints, in JointState order.

    The first and the last rotary joint of every three (root and ball joints): their values
    are unwrapped over time (:func:`unwrap_continuous`), so they have no position limits.
    The prismatic joints and the middle rotary joints (within +-pi/2) are False.
    """
    mask = np.zeros(NUM_JOINT_STATES, dtype=bool)
    for start in range(3, NUM_JOINT_STATES, 3):  # each three rotary joints: first and last
        mask[start] = mask[start + 2] = True
    return mask


def pose_to_joint_positions(skeleton: Skeleton, root_pos: np.ndarray,
                            local_rot: np.ndarray) -> np.ndarray:
    """
    Return the joint values (..., 69) that pose the URDF like (root_pos, local_rot).

    ``root_pos`` (..., 3) and ``local_rot`` (..., 22, 3, 3) are in the data's Y-up frame as
    in ``kinematics.py``. Prismatic values are metres in REP-103, revolute values radians
    (Euler angles of the REP-103 local rotations in each joint's axis order). The values do
    not depend on ``skeleton`` (it fixes the URDF's offsets); it is checked for consistency
    of the call with :func:`character_urdf`.
    """
    if not isinstance(skeleton, Skeleton):
        raise TypeError('skeleton must be a Skeleton')
    root = np.asarray(root_pos, dtype=np.float64)
    rot = np.asarray(local_rot, dtype=np.float64)
    if root.shape[-1:] != (3,) or rot.shape != root.shape[:-1] + (NUM_JOINTS, 3, 3):
        raise ValueError(f'need root_pos (..., 3) and local_rot (..., {NUM_JOINTS}, 3, 3), '
                         f'got {root.shape} and {rot.shape}')
    rot = rotation_to_rep103(rot)
    values = [to_rep103(root), matrix_to_euler(rot[..., 0, :, :], ROOT_ORDER)]
    for j in range(1, NUM_JOINTS):
        values.append(matrix_to_euler(rot[..., j, :, :], BALL_ORDERS[JOINT_NAMES[j]]))
    return np.concatenate(values, axis=-1)


def unwrap_continuous(values: np.ndarray, previous: Optional[np.ndarray]) -> np.ndarray:
    """
    Unwrap the continuous joints' values (F, 69) over time (and from ``previous``, the last row).

    Only the joints of :func:`continuous_joints`; the others stay as they are (the prismatic
    ones, and the middle angles, which lie within +-pi/2 and never wrap).
    """
    v = np.asarray(values, dtype=np.float64).copy()
    cont = continuous_joints()
    if previous is not None:
        v = np.concatenate([np.asarray(previous, dtype=np.float64)[None], v])
    v[:, cont] = np.unwrap(v[:, cont], axis=0)
    return v[1:] if previous is not None else v


def positions_to_joint_positions(skeleton: Skeleton, positions: np.ndarray) -> np.ndarray:
    """Return joint values (..., 69) for joint positions (..., 22, 3) via inverse kinematics."""
    root, rot = inverse_kinematics(skeleton, positions)
    return pose_to_joint_positions(skeleton, root, rot)


def joint_positions_to_pose(values: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (root_pos (..., 3), local_rot (..., 22, 3, 3)) in the data frame from joint values.

    The inverse of :func:`pose_to_joint_positions`; feed the result to
    ``kinematics.forward_kinematics`` with the character's skeleton to get joint positions.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.shape[-1] != NUM_JOINT_STATES:
        raise ValueError(f'need (..., {NUM_JOINT_STATES}) joint values, got {v.shape}')
    rot = np.empty(v.shape[:-1] + (NUM_JOINTS, 3, 3))
    rot[..., 0, :, :] = euler_to_matrix(v[..., 3:6], ROOT_ORDER)
    for j in range(1, NUM_JOINTS):
        a = 6 + 3 * (j - 1)
        rot[..., j, :, :] = euler_to_matrix(v[..., a:a + 3], BALL_ORDERS[JOINT_NAMES[j]])
    return from_rep103(v[..., :3]), rotation_from_rep103(rot)


def root_transform(values: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the root's translation (..., 3) and rotation (..., 3, 3) from joint values (..., 69).

    Both in the URDF's (REP-103) frame: the pose of the pelvis link in the parent frame.
    Only the first 6 values (the root joint) are read, so (..., 6) is enough.
    """
    v = np.asarray(values, dtype=np.float64)
    return v[..., :3], euler_to_matrix(v[..., 3:6], ROOT_ORDER)


def root_track(translation: np.ndarray, rotation: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return pelvis x/z (..., 2) and headings (...,) in the motion frame from root transforms.

    ``translation`` (..., 3) and ``rotation`` (..., 3, 3) are the root's pose in the REP-103
    frame (:func:`root_transform`). Heading is the facing of the hips, from the root
    rotation's lateral axis: for a skeleton whose hips lie along its x axis, as every
    skeleton here, this equals ``representation.heading_of`` of the posed joints.
    """
    lateral = rotation_from_rep103(np.asarray(rotation, dtype=np.float64))[..., :, 0]
    heading = np.arctan2(-lateral[..., 2], lateral[..., 0])
    return from_rep103(np.asarray(translation, dtype=np.float64))[..., [0, 2]], heading


def pelvis_track(values: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Return pelvis x/z (F, 2) and headings (F,) in the motion frame from joint values (F, 69)."""
    return root_track(*root_transform(values))


MAX_OFFSET_M = 10.0   # a bone offset in a character URDF is at most this long per axis


def _xyz(text: str, link: str) -> List[float]:
    """Return a joint origin's ``xyz``: three finite numbers of at most MAX_OFFSET_M."""
    try:
        xyz = [float(x) for x in text.split()]
    except ValueError:
        xyz = []
    if len(xyz) != 3 or not all(math.isfinite(x) and abs(x) <= MAX_OFFSET_M for x in xyz):
        raise ValueError(f'URDF joint origin of {link!r}: xyz must be three finite numbers of '
                         f'at most {MAX_OFFSET_M:g} m, got {text[:60]!r}')
    return xyz


def skeleton_from_urdf(text: str, prefix: str = '') -> Skeleton:
    """
    Return the skeleton whose offsets a character URDF (``character_urdf``) encodes.

    Raises ValueError naming the problem: not XML, a link of the skeleton missing, an
    origin that is not three finite numbers of at most :data:`MAX_OFFSET_M`.
    """
    try:
        robot = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ValueError(f'not a URDF document: {exc}') from exc
    origins = {}
    for joint in robot.iter('joint'):
        child = joint.find('child')
        origin = joint.find('origin')
        if child is None or origin is None:
            continue
        origins[child.get('link')] = origin.get('xyz', '0 0 0')
    offsets = np.zeros((NUM_JOINTS, 3))
    for j in range(1, NUM_JOINTS):
        first = _chain(j)[0][0]
        link = f'{prefix}{first}_link'
        if link not in origins:
            raise ValueError(f'URDF has no link {link!r} (wrong prefix {prefix!r}?)')
        offsets[j] = from_rep103(np.asarray(_xyz(origins[link], link)))
    return Skeleton(offsets, name=prefix.strip('/') or 'urdf')


def _num(v: Sequence[float]) -> str:
    return ' '.join(f'{float(x):.6f}' for x in v)


def _rpy_z_to(direction: np.ndarray) -> np.ndarray:
    """URDF roll, pitch, yaw of the rotation taking +z onto ``direction``."""
    rot = rotation_between(np.array([0.0, 0.0, 1.0]), direction)
    yaw, pitch, roll = matrix_to_euler(rot, 'zyx')
    return np.array([roll, pitch, yaw])


def _visual(link: ET.Element, geometry: str, attrs: Dict[str, str], xyz, rpy,
            material: str) -> None:
    vis = ET.SubElement(link, 'visual')
    ET.SubElement(vis, 'origin', xyz=_num(xyz), rpy=_num(rpy))
    geo = ET.SubElement(vis, 'geometry')
    ET.SubElement(geo, geometry, attrs)
    ET.SubElement(vis, 'material', name=material)


def _body_visuals(link: ET.Element, skeleton: Skeleton, joint: int, materials) -> None:
    bone_mat, joint_mat = materials
    zero = (0.0, 0.0, 0.0)
    _visual(link, 'sphere', {'radius': f'{JOINT_RADIUS_M:g}'}, zero, zero, joint_mat)
    for c in CHILDREN[joint]:
        vec = to_rep103(skeleton.offsets_m[c])
        length = float(np.linalg.norm(vec))
        if length < 1e-6:
            continue
        _visual(link, 'cylinder', {'radius': f'{BONE_RADIUS_M:g}', 'length': f'{length:.6f}'},
                vec / 2.0, _rpy_z_to(vec), bone_mat)
    name = JOINT_NAMES[joint]
    if name in LEAF_VISUALS_M:
        dist, radius = LEAF_VISUALS_M[name]
        vec = to_rep103(skeleton.offsets_m[joint])
        n = float(np.linalg.norm(vec))
        direction = vec / n if n > 1e-6 else np.array([0.0, 0.0, 1.0])
        _visual(link, 'sphere', {'radius': f'{radius:g}'}, direction * dist, zero, bone_mat)


def _joint_type(joint: int, k: int) -> str:
    """Return the URDF type of the ``k``-th joint of the chain of skeleton joint ``joint``."""
    index = k if joint == 0 else 6 + 3 * (joint - 1) + k  # in JointState order
    if index < 3:
        return 'prismatic'
    return 'continuous' if continuous_joints()[index] else 'revolute'


def character_urdf(name_prefix: str, skeleton: Skeleton, parent_frame: str = 'world',
                   color: Sequence[float] = (0.25, 0.55, 0.9, 1.0)) -> str:
    """
    Build the URDF (XML text) of one character; see the module docstring for the layout.

    ``name_prefix`` starts every link, joint and material name (e.g. ``a/``), ``parent_frame``
    is the fixed frame the root chain hangs from (a link of the URDF, not prefixed) and
    ``color`` the RGBA colour of the bones (joints are drawn darker).
    """
    prefix = _check_prefix(name_prefix)
    parent_frame = _check_prefix(parent_frame)
    if not parent_frame:
        raise ValueError('parent_frame must be a non-empty frame name')
    rgba = [float(v) for v in color]
    if len(rgba) != 4 or not all(0.0 <= v <= 1.0 for v in rgba):
        raise ValueError(f'color must be RGBA in [0, 1], got {color!r}')
    robot = ET.Element('robot', name=(prefix.strip('/').replace('/', '_') or 'character'))
    bone_mat, joint_mat = f'{prefix}bone', f'{prefix}joint'
    for mat, c in ((bone_mat, rgba), (joint_mat, [0.6 * v for v in rgba[:3]] + rgba[3:])):
        ET.SubElement(ET.SubElement(robot, 'material', name=mat), 'color', rgba=_num(c))
    ET.SubElement(robot, 'link', name=parent_frame)
    zero = (0.0, 0.0, 0.0)
    for j in range(NUM_JOINTS):
        parent = parent_frame if j == 0 else prefix + JOINT_NAMES[PARENTS[j]]
        offset = zero if j == 0 else to_rep103(skeleton.offsets_m[j])
        chain = _chain(j)
        for k, (suffix, axis) in enumerate(chain):
            last = k == len(chain) - 1
            child = prefix + (JOINT_NAMES[j] if last else f'{suffix}_link')
            link = ET.SubElement(robot, 'link', name=child)
            if last:
                _body_visuals(link, skeleton, j, (bone_mat, joint_mat))
            kind = _joint_type(j, k)
            joint = ET.SubElement(robot, 'joint', name=prefix + suffix, type=kind)
            ET.SubElement(joint, 'parent', link=parent)
            ET.SubElement(joint, 'child', link=child)
            ET.SubElement(joint, 'origin', xyz=_num(offset if k == 0 else zero),
                          rpy=_num(zero))
            ET.SubElement(joint, 'axis', xyz=_num(_AXES[axis]))
            bounds = {} if kind == 'continuous' else {
                'lower': f'-{_LIMIT_M if kind == "prismatic" else _LIMIT_MIDDLE_RAD}',
                'upper': _LIMIT_M if kind == 'prismatic' else _LIMIT_MIDDLE_RAD}
            ET.SubElement(joint, 'limit', bounds, effort='1000', velocity='100')
            parent = child
    ET.indent(robot, space='  ')
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding='unicode') + '\n'
