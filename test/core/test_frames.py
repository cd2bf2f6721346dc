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

from mcis_ros.core.motion.frames import (
    DATA_FROM_REP103, from_rep103, REP103_FROM_DATA, rotation_from_rep103, rotation_to_rep103,
    to_rep103)
from mcis_ros.core.motion.rotations import axis_angle_to_matrix, yaw_matrix
import numpy as np
import pytest


def test_matrix_is_the_proper_axis_permutation():
    m = REP103_FROM_DATA
    assert np.allclose(m, [[0, 0, 1], [1, 0, 0], [0, 1, 0]])
    assert np.allclose(m @ m.T, np.eye(3))
    assert np.isclose(np.linalg.det(m), 1.0)
    assert np.allclose(DATA_FROM_REP103, m.T)


def test_named_directions_map_to_rep103():
    left, up, forward = np.eye(3)  # data: x left, y up, z forward (at rest)
    assert np.allclose(to_rep103(forward), [1, 0, 0])  # REP-103 x forward
    assert np.allclose(to_rep103(left), [0, 1, 0])     # y left
    assert np.allclose(to_rep103(up), [0, 0, 1])       # z up
    assert np.allclose(to_rep103([1.0, 2.0, 3.0]), [3.0, 1.0, 2.0])


def test_round_trips_and_batch_shapes():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(4, 5, 22, 3))
    assert to_rep103(p).shape == p.shape
    assert np.allclose(from_rep103(to_rep103(p)), p)
    r = axis_angle_to_matrix(rng.normal(size=(4, 22, 3)))
    assert rotation_to_rep103(r).shape == r.shape
    assert np.allclose(rotation_from_rep103(rotation_to_rep103(r)), r)


def test_rotation_conversion_commutes_with_points():
    rng = np.random.default_rng(1)
    r = axis_angle_to_matrix(rng.normal(size=(10, 3)))
    v = rng.normal(size=(10, 3))
    rotated = np.einsum('nij,nj->ni', r, v)
    assert np.allclose(to_rep103(rotated),
                       np.einsum('nij,nj->ni', rotation_to_rep103(r), to_rep103(v)))
    # Still proper rotations.
    assert np.allclose(np.linalg.det(rotation_to_rep103(r)), 1.0)


def test_yaw_about_data_up_is_yaw_about_ros_z():
    angle = 0.7
    ros = rotation_to_rep103(yaw_matrix(angle))
    c, s = np.cos(angle), np.sin(angle)
    assert np.allclose(ros, [[c, -s, 0], [s, c, 0], [0, 0, 1]])


@pytest.mark.parametrize('bad', [np.zeros(2), np.zeros((4, 2)), 1.0])
def test_bad_point_shapes_raise(bad):
    with pytest.raises(ValueError):
        to_rep103(bad)


def test_bad_rotation_shapes_raise():
    with pytest.raises(ValueError):
        rotation_to_rep103(np.zeros((3,)))
    with pytest.raises(ValueError):
        rotation_from_rep103(np.zeros((2, 3, 2)))
