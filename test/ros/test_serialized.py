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

"""The pre-serialized stream messages decode to exactly what the plain path builds."""

import xml.etree.ElementTree as ET

from mcis_ros.core.motion.skeleton import default_offsets_m, Skeleton
from mcis_ros.core.motion.urdf import character_urdf, joint_state_names
from mcis_ros.ros import conversions as conv
from mcis_ros.ros.serialized import CharacterMessages, JointStateBytes, TrajectoryBytes
import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

NAMES = joint_state_names('c7/')
STAMPS = (0, 999_999_999, 1_797_165_251_427_699_837, 2 ** 31 * conv.NS_PER_S - 1)


@pytest.mark.parametrize('stamp', STAMPS)
def test_joint_state_bytes_decode_to_the_plain_message(stamp):
    rng = np.random.default_rng(stamp % 1000)
    fast = JointStateBytes(NAMES, 'world')
    for _ in range(3):  # the template is reused: nothing of the last frame stays
        values = rng.normal(size=len(NAMES)) * 3.0
        got = deserialize_message(fast.serialize(values, stamp), JointState)
        assert got == conv.joint_state(NAMES, values, stamp, 'world')
        np.testing.assert_array_equal(np.asarray(got.position), values)


def test_trajectory_bytes_decode_to_the_plain_message():
    rng = np.random.default_rng(1)
    fast = TrajectoryBytes(NAMES, 30, 30.0, 'map')
    for stamp in STAMPS:
        values = rng.normal(size=(30, len(NAMES)))
        got = deserialize_message(fast.serialize(values, stamp), JointTrajectory)
        want = conv.joint_trajectory(NAMES, values, stamp, 30.0, 'map')
        assert got == want
        assert got.points[29].time_from_start == want.points[29].time_from_start


def test_special_values_and_other_shapes():
    fast = JointStateBytes(NAMES[:3], 'a_frame_id_of_odd_length')
    values = np.array([np.inf, -0.0, 1e-310])
    got = deserialize_message(fast.serialize(values, 5), JointState)
    assert list(got.position) == [np.inf, -0.0, 1e-310]
    assert got.header.frame_id == 'a_frame_id_of_odd_length' and got.name == NAMES[:3]
    one = TrajectoryBytes(NAMES, 1, 30.0, 'world')  # one point: zero velocities
    got = deserialize_message(one.serialize(np.ones((1, len(NAMES))), 7), JointTrajectory)
    assert list(got.points[0].velocities) == [0.0] * len(NAMES)


def test_wrong_shapes_are_refused_by_name():
    with pytest.raises(ValueError, match=f'expected {len(NAMES)} joint values'):
        JointStateBytes(NAMES, 'world').serialize(np.zeros(5), 0)
    with pytest.raises(ValueError, match=r'expected \(30, '):
        TrajectoryBytes(NAMES, 30, 30.0, 'world').serialize(np.zeros((29, len(NAMES))), 0)


def test_character_messages_follow_the_frame_id_and_fall_back_to_plain_messages():
    rng = np.random.default_rng(3)
    values, clip = rng.normal(size=len(NAMES)), rng.normal(size=(30, len(NAMES)))
    reasons = []
    msgs = CharacterMessages(NAMES, reasons.append)
    for frame_id in ('world', 'map'):  # a new frame id: a new template
        got = deserialize_message(msgs.joint_state(values, 5, frame_id), JointState)
        assert got == conv.joint_state(NAMES, values, 5, frame_id)
        got = deserialize_message(msgs.joint_trajectory(clip, 7, 30.0, frame_id),
                                  JointTrajectory)
        assert got == conv.joint_trajectory(NAMES, clip, 7, 30.0, frame_id)
    # No joints: no float64 block to find, the template is refused (a real refusal), and the
    # messages are the plain ones from then on, reported once.
    empty = CharacterMessages([], reasons.append)
    state = empty.joint_state(np.zeros(0), 5, 'world')
    assert isinstance(state, JointState) and state == conv.joint_state([], np.zeros(0), 5, 'world')
    assert empty.joint_trajectory(np.zeros((30, 0)), 7, 30.0, 'world') == \
        conv.joint_trajectory([], np.zeros((30, 0)), 7, 30.0, 'world')
    assert len(reasons) == 1 and 'not found once' in reasons[0]


def test_stream_messages_name_exactly_the_urdf_joints_in_order():
    # As the synthesis node describes a character (character_urdf) and its stream process
    # publishes it (CharacterMessages of joint_state_names), for an id of the scene.
    urdf = ET.fromstring(character_urdf('c3/', Skeleton(default_offsets_m())))
    movable = [j.get('name') for j in urdf.findall('joint') if j.get('type') != 'fixed']
    msgs = CharacterMessages(joint_state_names('c3/'))
    state = deserialize_message(msgs.joint_state(np.zeros(len(movable)), 5, 'world'),
                                JointState)
    clip = deserialize_message(msgs.joint_trajectory(np.zeros((30, len(movable))), 7, 30.0,
                                                     'world'), JointTrajectory)
    assert list(state.name) == movable and list(clip.joint_names) == movable
    assert len(movable) == conv.NUM_JOINT_STATES
