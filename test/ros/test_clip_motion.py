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

"""clip_motion: the stream's bytes are the message, and the visualizer reads back what was sent."""

import itertools
import random

from mcis_ros.bench.bad_inputs import motion_inputs
from mcis_ros.core.interaction.wire import MessageError
from mcis_ros.core.motion.urdf import joint_state_names
from mcis_ros.ros import clip_motion as cm
from mcis_ros.ros.cdr import ChunkCache
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from trajectory_msgs.msg import JointTrajectory

FPS = 30.0
START_NS = 1_765_432_109_876_543_210
IDS = ['c0', 'c1', 'virtual_3_0', 'someone_with_a_long_name']


def _values(n: int, frames: int = 30, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(frames, n, 69))


def test_bytes_are_rclpys_and_read_back_exactly():
    values = _values(len(IDS))
    data = cm.clip_motion_bytes(IDS, values, START_NS, FPS, 'world')
    plain = cm.clip_motion_message(IDS, values, START_NS, FPS, 'world')
    # (not byte for byte: rclpy's serializer leaves padding as it finds it, and its buffer
    # here ends with bytes past the message)
    assert deserialize_message(data, JointTrajectory) == plain
    assert plain.joint_names[69:72] == joint_state_names('c1/')[:3]
    assert list(plain.points[2].velocities) == []
    for got in (cm.clip_motion_from_cdr(data), cm.clip_motion_from_cdr(serialize_message(plain))):
        assert got.ids == IDS and got.stamp_ns == START_NS and got.frame_id == 'world'
        assert got.times_ns.tolist() == [int(round(i * 1e9 / FPS)) for i in range(30)]
        np.testing.assert_array_equal(got.values, values.transpose(1, 0, 2))
        assert got.index['virtual_3_0'] == 2


def test_names_are_cached_by_their_bytes_and_read_again_when_they_change():
    cache, reader = ChunkCache(4), cm.ClipMotionReader()
    first = reader.read(cm.clip_motion_bytes(IDS, _values(4), START_NS, FPS, 'world', cache))
    again = reader.read(cm.clip_motion_bytes(IDS, _values(4, seed=1), START_NS + 10 ** 9, FPS,
                                             'world', cache))
    assert again.ids is first.ids                       # the names were not parsed again
    np.testing.assert_array_equal(again.values, _values(4, seed=1).transpose(1, 0, 2))
    other = ['c0', 'c1', 'c7', 'someone_with_a_long_name']   # same lengths, one id changed
    changed = reader.read(cm.clip_motion_bytes(other, _values(4), START_NS, FPS, 'world', cache))
    assert changed.ids == other
    fewer = reader.read(cm.clip_motion_bytes(IDS[:2], _values(2, 5), START_NS, FPS, 'x', cache))
    assert fewer.ids == IDS[:2] and fewer.values.shape == (2, 5, 69) and fewer.frame_id == 'x'
    # names are kept for the next clip only: two clips without them, and they are read anew
    for k in (2, 3):
        reader.read(cm.clip_motion_bytes(other, _values(4), START_NS + k, FPS, 'world'))
    later = reader.read(cm.clip_motion_bytes(IDS, _values(4), START_NS + 4, FPS, 'world'))
    assert later.ids == IDS and later.ids is not first.ids
    with pytest.raises(ValueError, match=r'need \(F, 2, 69\)'):
        cm.clip_motion_bytes(IDS[:2], _values(3), START_NS, FPS, 'world')


def test_a_clip_goes_in_messages_of_eight_characters_each_read_with_its_own_names():
    ids = [f'c{i}' for i in range(20)]
    groups = cm.split(ids)
    assert [len(g) for g in groups] == [8, 8, 4] and sum(groups, []) == ids
    values = _values(20)
    cache, reader = ChunkCache(64), cm.ClipMotionReader()
    seen = []
    for clip in range(2):   # the second clip's messages find their names in the cache
        got = [reader.read(cm.clip_motion_bytes(
            g, values[:, [ids.index(c) for c in g]], START_NS + clip, FPS, 'world', cache))
            for g in groups]
        seen.append([m.ids for m in got])
        assert seen[-1] == groups
        np.testing.assert_array_equal(np.concatenate([m.values for m in got]),
                                      values.transpose(1, 0, 2))
    assert all(a is b for a, b in zip(*seen))


def test_bad_messages_are_refused_with_the_reason():
    built = list(itertools.islice(motion_inputs(random.Random(3)), 12))
    reasons = []
    for data in built:
        with pytest.raises(MessageError) as info:
            cm.clip_motion_from_cdr(data)
        assert info.value.kind == 'clip_motion'
        reasons.append(info.value.reason)
    assert reasons == [
        'need 1 to 4096 characters of 69 joint names',
        'need 1 to 4096 characters of 69 joint names',
        'joint names must start with a valid character id',
        'joint names must start with a valid character id',
        'the joint names of c0 are not its 69 joints in order',
        'a character id twice',
        'every point needs one position per joint name',
        'joint values must be finite',
        'joint values must be finite',
        'points must be increasing in time_from_start',
        'need 1 to 600 points',
        'need 1 to 4096 characters of 69 joint names']
    # and the mutated bytes that follow: refused, never another exception
    for data in itertools.islice(motion_inputs(random.Random(3)), 12, 400):
        with pytest.raises(MessageError):
            cm.clip_motion_from_cdr(data)
