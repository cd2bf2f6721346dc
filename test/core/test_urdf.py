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
URDF of a character, checked by forward kinematics written here from the URDF spec.

The XML is walked with ``xml.etree`` from the fixed frame: each joint applies its origin
(xyz, then fixed-axis roll-pitch-yaw) and then its motion about / along its axis.
"""

import re
import xml.etree.ElementTree as ET

from mcis_ros.core import paths
from mcis_ros.core.config import leaves, SceneConfig
from mcis_ros.core.motion.dataset import load_motion_set
from mcis_ros.core.motion.frames import rotation_from_rep103, rotation_to_rep103, to_rep103
from mcis_ros.core.motion.kinematics import global_from_local
from mcis_ros.core.motion.rotations import euler_to_matrix
from mcis_ros.core.motion.skeleton import default_offsets_m, JOINT_NAMES, NUM_JOINTS, Skeleton
from mcis_ros.core.motion.urdf import (
    BALL_ORDERS, character_urdf, joint_state_names, NUM_JOINT_STATES, pose_to_joint_positions,
    positions_to_joint_positions, skeleton_from_urdf, unwrap_continuous)
import numpy as np
import pytest


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues rotation about a unit axis, batched over angles (test's own)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                  [-axis[1], axis[0], 0.0]])
    a = np.asarray(angle, dtype=np.float64)[..., None, None]
    return np.eye(3) + np.sin(a) * k + (1.0 - np.cos(a)) * (k @ k)


def _rpy(rpy) -> np.ndarray:
    r, p, y = rpy
    return (_axis_angle([0, 0, 1], y) @ _axis_angle([0, 1, 0], p)
            @ _axis_angle([1, 0, 0], r))


def _floats(text) -> np.ndarray:
    return np.array([float(v) for v in text.split()])


def parse(text):
    """Return (root link, links, {child link: joint dict}) of a URDF."""
    robot = ET.fromstring(text)
    links = [link.get('name') for link in robot.findall('link')]
    joints = {}
    for j in robot.findall('joint'):
        origin = j.find('origin')
        axis = j.find('axis')
        joints[j.find('child').get('link')] = {
            'name': j.get('name'), 'type': j.get('type'), 'parent': j.find('parent').get('link'),
            'xyz': _floats(origin.get('xyz')) if origin is not None else np.zeros(3),
            'rpy': _floats(origin.get('rpy')) if origin is not None else np.zeros(3),
            'axis': _floats(axis.get('xyz')) if axis is not None else np.array([1.0, 0, 0]),
        }
    roots = [link for link in links if link not in joints]
    assert len(roots) == 1
    return roots[0], links, joints


def urdf_fk(text, values: dict, batch: int):
    """Return {link: (pos (B, 3), rot (B, 3, 3))} for joint values {name: (B,)}."""
    root, links, joints = parse(text)
    frames = {root: (np.zeros((batch, 3)), np.broadcast_to(np.eye(3), (batch, 3, 3)))}
    pending = list(joints)
    while pending:
        ready = [c for c in pending if joints[c]['parent'] in frames]
        assert ready, 'URDF tree is not connected'
        for child in ready:
            j = joints[child]
            p_pos, p_rot = frames[j['parent']]
            pos = p_pos + p_rot @ j['xyz']
            rot = p_rot @ _rpy(j['rpy'])
            q = values.get(j['name'], np.zeros(batch))
            if j['type'] == 'prismatic':
                pos = pos + np.einsum('bij,j->bi', rot, j['axis']) * q[:, None]
            elif j['type'] in ('revolute', 'continuous'):
                rot = rot @ _axis_angle(j['axis'], q)
            else:
                assert j['type'] == 'fixed'
            frames[child] = (pos, rot)
            pending.remove(child)
    return frames


@pytest.fixture(scope='module')
def take():
    motion_set = load_motion_set(paths.find(paths.DEFAULT_DATA))
    return next(t for t in motion_set.takes if t.name == '60_02+61_02')


def test_tree_structure_and_names():
    text = character_urdf('a/', Skeleton(default_offsets_m()))
    root, links, joints = parse(text)
    assert root == 'world'
    assert len(set(links)) == len(links)
    names = [j['name'] for j in joints.values()]
    assert len(set(names)) == len(names)
    movable = [j for j in joints.values() if j['type'] != 'fixed']
    assert len(movable) == NUM_JOINT_STATES == 6 + 21 * 3
    assert sorted(j['name'] for j in movable) == sorted(joint_state_names('a/'))
    assert sum(j['type'] == 'prismatic' for j in movable) == 3
    assert all(set(links) >= {j['parent'], c} for c, j in joints.items())
    assert all(n.startswith('a/') for n in names + [lk for lk in links if lk != 'world'])
    for name in JOINT_NAMES:
        assert f'a/{name}' in links
    # Every link is reachable from the root (urdf_fk asserts it while walking).
    assert set(urdf_fk(text, {}, 1)) == set(links)
    names_in_order = joint_state_names('a/')
    assert names_in_order[:6] == ['a/pelvis_tx', 'a/pelvis_ty', 'a/pelvis_tz', 'a/pelvis_z',
                                  'a/pelvis_x', 'a/pelvis_y']
    assert names_in_order[6:9] == [f'a/left_hip_{a}' for a in BALL_ORDERS['left_hip']]
    assert names_in_order[-3:] == ['a/right_wrist_z', 'a/right_wrist_x', 'a/right_wrist_y']
    assert 'a/left_knee_y' in names_in_order


def test_visual_geometry_draws_a_stick_figure():
    robot = ET.fromstring(character_urdf('', Skeleton(default_offsets_m())))
    cylinders = robot.findall('.//visual/geometry/cylinder')
    spheres = robot.findall('.//visual/geometry/sphere')
    assert len(cylinders) == NUM_JOINTS - 1
    assert len(spheres) == NUM_JOINTS + 5  # joints plus head, hands, toes
    assert {m.get('name') for m in robot.findall('material')} == {'bone', 'joint'}


@pytest.mark.parametrize('person', [0, 1])
def test_fk_of_joint_values_matches_data_within_1mm(take, person):
    frames = np.arange(0, take.num_frames, 7)
    sk = take.skeletons[person]
    root = take.positions[person, frames, 0]
    rot = take.local_rot[person, frames]
    prefix = f'p{person}/'
    values = pose_to_joint_positions(sk, root, rot)
    assert values.shape == (frames.size, NUM_JOINT_STATES)
    named = dict(zip(joint_state_names(prefix), values.T))
    fk = urdf_fk(character_urdf(prefix, sk), named, frames.size)
    want_pos = to_rep103(take.positions[person, frames])
    want_rot = rotation_to_rep103(global_from_local(rot))
    pos_err = np.stack([np.linalg.norm(fk[prefix + n][0] - want_pos[:, j], axis=-1)
                        for j, n in enumerate(JOINT_NAMES)], -1)
    rot_err = max(np.abs(fk[prefix + n][1] - want_rot[:, j]).max()
                  for j, n in enumerate(JOINT_NAMES))
    assert pos_err.max() < 1e-3
    assert pos_err.max() < 1e-5  # measured ~1e-6 m (6-decimal offsets in the XML)
    assert rot_err < 1e-5


def test_positions_through_ik_and_gimbal_lock(take):
    sk = take.skeletons[0]
    pos = take.positions[0, 100:110]
    values = positions_to_joint_positions(sk, pos)
    fk = urdf_fk(character_urdf('', sk, parent_frame='map'),
                 dict(zip(joint_state_names(), values.T)), 10)
    err = max(np.linalg.norm(fk[n][0] - to_rep103(pos[:, j]), axis=-1).max()
              for j, n in enumerate(JOINT_NAMES))
    assert err < 1e-3
    # A pose at gimbal lock of every chain (middle angle 90 degrees) is still exact.
    rot = np.broadcast_to(np.eye(3), (1, NUM_JOINTS, 3, 3)).copy()
    for j, name in enumerate(JOINT_NAMES[1:], start=1):
        order = BALL_ORDERS[name]
        # Local rotation whose REP-103 Euler middle angle is +90 degrees.
        ros = euler_to_matrix(np.array([0.3, np.pi / 2, -0.2]), order)
        rot[0, j] = rotation_from_rep103(ros)
    values = pose_to_joint_positions(sk, np.zeros((1, 3)), rot)
    fk = urdf_fk(character_urdf('', sk), dict(zip(joint_state_names(), values.T)), 1)
    want = rotation_to_rep103(global_from_local(rot))
    assert max(np.abs(fk[n][1][0] - want[0, j]).max() for j, n in enumerate(JOINT_NAMES)) < 1e-9


def test_bad_arguments_raise():
    sk = Skeleton(default_offsets_m())
    with pytest.raises(ValueError):
        character_urdf('a b', sk)
    with pytest.raises(ValueError):
        character_urdf('a/', sk, parent_frame='')
    with pytest.raises(ValueError):
        character_urdf('a/', sk, color=(1.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        pose_to_joint_positions(sk, np.zeros((2, 3)), np.zeros((3, NUM_JOINTS, 3, 3)))


def test_a_robot_description_that_is_no_character_urdf_is_refused_naming_the_problem():
    # What the visualizer reads from each character's latched robot_description: a text
    # that is no skeleton of the id raises ValueError (dropped and counted), never another
    # error (which would end the callback) and never offsets that are not finite.
    good = character_urdf('c1/', Skeleton(default_offsets_m()))
    skeleton_from_urdf(good, prefix='c1/')
    # the origin of the joint into the left hip's first link: a bone offset that is read
    block = re.search(r'<child link="c1/left_hip_x_link" />\s*<origin xyz="[^"]*"', good).group(0)

    def with_origin(xyz: str) -> str:
        return good.replace(block, re.sub(r'xyz="[^"]*"', f'xyz="{xyz}"', block))
    for text, why in (
            ('', 'not a URDF document'), ('<robot', 'not a URDF document'),
            ('{"json": 1}', 'not a URDF document'), ('<robot name="x"/>', 'has no link'),
            (good.replace('c1/', 'c2/'), 'has no link'),
            (with_origin('0.1 0.2'), 'three finite numbers'),
            (with_origin('0.1 0.2 0.3 0.4'), 'three finite numbers'),
            (with_origin('nan 0 0'), 'three finite numbers'),
            (with_origin('0 inf 0'), 'three finite numbers'),
            (with_origin('0 0 1e308'), 'three finite numbers'),
            (with_origin('a b c'), 'three finite numbers')):
        with pytest.raises(ValueError, match=why):
            skeleton_from_urdf(text, prefix='c1/')
    assert skeleton_from_urdf(with_origin('0.1 0.2 0.3'), prefix='c1/').offsets_m[1] == \
        pytest.approx([0.2, 0.3, 0.1])  # REP-103 (x, y, z) -> the motion frame (y, z, x)


def test_pelvis_track_is_the_pelvis_and_heading_of_the_posed_joints(take):
    from mcis_ros.core.motion.representation import heading_of
    from mcis_ros.core.motion.urdf import pelvis_track
    pos = take.positions[1, ::9]
    xz, heading = pelvis_track(positions_to_joint_positions(take.skeletons[1], pos))
    np.testing.assert_allclose(xz, pos[:, 0, [0, 2]], atol=1e-9)
    turn = np.angle(np.exp(1j * (heading - heading_of(pos))))
    assert np.abs(turn).max() < 1e-6


def urdf_limits(text):
    """Return {joint name: (type, lower or None, upper or None)} of the movable joints."""
    out = {}
    for j in ET.fromstring(text).findall('joint'):
        if j.get('type') == 'fixed':
            continue
        limit = j.find('limit')
        bounds = [None if limit is None or limit.get(b) is None else float(limit.get(b))
                  for b in ('lower', 'upper')]
        out[j.get('name')] = (j.get('type'), *bounds)
    return out


def test_every_joint_value_of_a_long_turn_lies_within_its_urdf_limits(take):
    # A data take turned about the vertical by four whole turns over its length, as the
    # scene process makes joint values: IK, joint values and unwrapping clip by clip.
    sk = take.skeletons[0]
    pos = take.positions[0, :600]
    yaw = np.linspace(0.0, 8.0 * np.pi, len(pos))
    c, s = np.cos(yaw), np.sin(yaw)
    turn = np.zeros((len(pos), 3, 3))  # about +Y (the data frame's up)
    turn[:, 0, 0], turn[:, 0, 2], turn[:, 1, 1], turn[:, 2, 0], turn[:, 2, 2] = c, s, 1, -s, c
    pos = pos @ np.swapaxes(turn, -1, -2)
    clips, last = [], None
    for start in range(0, len(pos), 30):
        clip = unwrap_continuous(positions_to_joint_positions(sk, pos[start:start + 30]), last)
        last = clip[-1]
        clips.append(clip)
    values = np.concatenate(clips)                                  # (F, 69)
    names = joint_state_names('c0/')
    assert np.abs(values[:, names.index('c0/pelvis_z')]).max() > 6.0 * np.pi  # unwrapped
    limits = urdf_limits(character_urdf('c0/', sk))
    assert sorted(limits) == sorted(names)
    outside = []
    for n, name in enumerate(names):
        kind, lower, upper = limits[name]
        if kind == 'continuous':
            assert lower is None and upper is None, name  # no position limits
            continue
        assert lower is not None and upper is not None, name
        bad = int(np.sum((values[:, n] < lower) | (values[:, n] > upper)))
        if bad:
            outside.append(f'{name} ({kind} [{lower}, {upper}]): {bad} of {len(values)} '
                           f'values outside, up to {np.abs(values[:, n]).max():.2f}')
    assert not outside, outside
    # The whole-turn angles (first and last of every three rotary joints) are continuous,
    # the middle one (within +-pi/2) keeps its limits.
    types = [limits[name][0] for name in names]
    assert types == ['prismatic'] * 3 + ['continuous', 'revolute', 'continuous'] * 22
    # The URDF still poses the character like the values it was given (the last frame).
    fk = urdf_fk(character_urdf('c0/', sk), dict(zip(names, values[-1:].T)), 1)
    err = max(np.linalg.norm(fk['c0/' + n][0][0] - to_rep103(pos[-1, j]))
              for j, n in enumerate(JOINT_NAMES))
    assert err < 1e-3, err


def test_no_spawn_pose_the_config_accepts_lies_beyond_the_urdf_root_limits():
    bound, _ = leaves(SceneConfig)['spawn_radius_m'].spec.upper(SceneConfig())
    limits = [float(j.find('limit').get('upper')) for j in ET.fromstring(character_urdf(
        'c0/', Skeleton(default_offsets_m()))).iter('joint') if j.get('type') == 'prismatic']
    assert limits and bound + 100.0 <= min(limits), (bound, limits)  # 100 m left to walk
