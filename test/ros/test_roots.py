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

"""clip_roots: the stream's bytes are the message, and the planner reads back what was sent."""

from geometry_msgs.msg import Twist
from mcis_ros.core import paths
from mcis_ros.core.interaction.wire import MessageError
from mcis_ros.core.motion.dataset import load_motion_set
from mcis_ros.core.motion.urdf import pelvis_track, positions_to_joint_positions
from mcis_ros.ros import roots
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from trajectory_msgs.msg import MultiDOFJointTrajectory

FPS = 30.0
START_NS = 1_765_432_109_876_543_210


@pytest.fixture(scope='module')
def values():
    """Return (4, 30, 69) joint values of four data characters (two couples)."""
    take = load_motion_set(paths.find(paths.DEFAULT_DATA)).takes[0]
    return np.stack([positions_to_joint_positions(take.skeletons[p],
                                                  take.positions[p, s:s + 30])
                     for s in (0, 90) for p in (0, 1)])


IDS = ['c0', 'c1', 'virtual_3_0', 'someone_with_a_long_name']


def test_bytes_are_rclpys_and_read_back_exactly(values):
    poses = roots.root_poses(values)
    data = roots.clip_roots_bytes(IDS, poses, START_NS, FPS, 'world')
    # (byte for byte only up to padding, which rclpy's serializer leaves as it finds it)
    assert deserialize_message(data, MultiDOFJointTrajectory) == \
        roots.clip_roots_message(IDS, poses, START_NS, FPS, 'world')
    assert len(data) == len(serialize_message(
        roots.clip_roots_message(IDS, poses, START_NS, FPS, 'world')))
    raw = roots.clip_roots_from_cdr(data)
    # rclpy's own bytes of the plain message read back the same
    plain = roots.clip_roots_from_cdr(serialize_message(
        deserialize_message(data, MultiDOFJointTrajectory)))
    for got in (raw, plain):
        assert got.ids == IDS and got.stamp_ns == START_NS and abs(got.fps - FPS) < 1e-6
        np.testing.assert_array_equal(got.poses, poses)
    # The planner's features: the same pelvis track as from the joint values.
    for j, cid in enumerate(IDS):
        xz, heading = raw.tracks()[cid]
        ref_xz, ref_heading = pelvis_track(values[j])
        np.testing.assert_allclose(xz, ref_xz, atol=1e-12)
        np.testing.assert_allclose(np.angle(np.exp(1j * (heading - ref_heading))), 0.0,
                                   atol=1e-9)
    # A sender whose points carry velocities (Twists) is read as well.
    msg = roots.clip_roots_message(IDS, poses, START_NS, FPS, 'map')
    for point in msg.points:
        point.velocities = [Twist() for _ in IDS]
    np.testing.assert_array_equal(roots.clip_roots_from_cdr(serialize_message(msg)).poses,
                                  poses)


def test_root_poses_are_the_urdf_root_joint(values):
    poses = roots.root_poses(values)
    np.testing.assert_array_equal(poses[..., :3], values[..., :3])
    np.testing.assert_allclose(np.linalg.norm(poses[..., 3:], axis=-1), 1.0, atol=1e-12)
    assert (poses[..., 6] >= 0).all()


def _refused(data, reason):
    with pytest.raises(MessageError) as err:
        roots.clip_roots_from_cdr(data)
    assert err.value.kind == 'clip_roots' and err.value.reason == reason, str(err.value)


def test_malformed_messages_are_refused_with_the_reason(values):
    poses = roots.root_poses(values)
    good = roots.clip_roots_bytes(IDS, poses, START_NS, FPS, 'world')
    _refused(good[:200], 'message truncated')
    _refused(good[:-1], 'message truncated')
    _refused(b'', 'not plain CDR (encapsulation)')
    _refused(b'\x00\x07' + good[2:], 'not plain CDR (encapsulation)')
    nan = poses.copy()
    nan[1, 3, 2] = np.inf
    _refused(roots.clip_roots_bytes(IDS, nan, START_NS, FPS, 'world'), 'root poses must be finite')
    scaled = poses.copy()
    scaled[0, 0, 3:] *= 2.0
    _refused(roots.clip_roots_bytes(IDS, scaled, START_NS, FPS, 'world'),
             'root rotations must be unit quaternions')
    _refused(roots.clip_roots_bytes(['a', 'b', 'a', 'c'], poses, START_NS, FPS, 'world'),
             'character ids must be non-empty and unique')
    _refused(roots.clip_roots_bytes(IDS, poses[:, :1], START_NS, FPS, 'world'),
             'need 2 to 600 points')
    msg = roots.clip_roots_message(IDS, poses, START_NS, FPS, 'world')
    msg.points[5].transforms = msg.points[5].transforms[:3]
    _refused(serialize_message(msg), 'every point needs one transform per id')
    msg = roots.clip_roots_message(IDS, poses, START_NS, FPS, 'world')
    msg.points[4].time_from_start = msg.points[3].time_from_start
    _refused(serialize_message(msg), 'points must be increasing in time_from_start')
    msg = roots.clip_roots_message(IDS, poses, START_NS, FPS, 'world')
    msg.points[0].transforms = []
    with pytest.raises(MessageError, match='every point needs one transform per id'):
        roots.clip_roots_from_cdr(serialize_message(msg))
