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

"""Rotation helpers: Euler orders, quaternions, InterGen 6D, mirroring, Kabsch."""

from mcis_ros.core.motion.rotations import (
    axis_angle_to_matrix, axis_rotation, euler_to_matrix, kabsch, matrix_to_6d,
    matrix_to_euler, matrix_to_quat, quat_to_matrix, rot6d_to_matrix, rotation_between,
    yaw_matrix)
import numpy as np
import pytest

ORDERS = ('xyz', 'xzy', 'yxz', 'yzx', 'zxy', 'zyx')
MIRROR = np.diag([-1.0, 1.0, 1.0])


def _random_rotations(rng, n):
    return axis_angle_to_matrix(rng.normal(size=(n, 3)) * 1.5)


def _is_rotation(m):
    eye = np.broadcast_to(np.eye(3), m.shape)
    return (np.allclose(np.swapaxes(m, -1, -2) @ m, eye, atol=1e-10)
            and np.allclose(np.linalg.det(m), 1.0, atol=1e-10))


def test_axis_rotation_golden_values():
    # A quarter turn about z takes x to y; about x takes y to z; about y takes z to x.
    q = np.pi / 2
    assert np.allclose(axis_rotation('z', q) @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(axis_rotation('x', q) @ [0, 1, 0], [0, 0, 1])
    assert np.allclose(axis_rotation('y', q) @ [0, 0, 1], [1, 0, 0])
    assert np.allclose(yaw_matrix(q), axis_rotation('y', q))
    assert axis_rotation('x', np.zeros((4, 5))).shape == (4, 5, 3, 3)
    with pytest.raises(ValueError, match='axis'):
        axis_rotation('w', 0.0)


@pytest.mark.parametrize('order', ORDERS)
def test_euler_round_trip_every_tait_bryan_order(order):
    rng = np.random.default_rng(sum(map(ord, order)))
    angles = rng.uniform(-np.pi, np.pi, size=(200, 3))
    angles[:, 1] = rng.uniform(-1.4, 1.4, size=200)  # middle angle well away from the lock
    mat = euler_to_matrix(angles, order)
    assert mat.shape == (200, 3, 3) and _is_rotation(mat)
    back = matrix_to_euler(mat, order)
    assert np.allclose(back, angles, atol=1e-9)
    assert np.allclose(euler_to_matrix(back, order), mat, atol=1e-12)


@pytest.mark.parametrize('order', ORDERS)
def test_euler_is_intrinsic_in_listed_order(order):
    angles = np.array([0.3, -0.5, 1.1])
    expect = (axis_rotation(order[0], 0.3) @ axis_rotation(order[1], -0.5)
              @ axis_rotation(order[2], 1.1))
    assert np.allclose(euler_to_matrix(angles, order), expect)


@pytest.mark.parametrize('order', ORDERS)
@pytest.mark.parametrize('middle', [np.pi / 2, -np.pi / 2])
def test_euler_gimbal_lock_still_round_trips_the_matrix(order, middle):
    first, last = 0.3, -0.7
    mat = euler_to_matrix(np.array([first, middle, last]), order)
    back = matrix_to_euler(mat, order)
    assert np.isclose(back[1], middle)
    # The whole rotation about the shared axis goes into the first angle.
    assert back[2] == 0.0
    combined = [first + last, first - last]
    assert np.min(np.abs(np.angle(np.exp(1j * (back[0] - np.array(combined)))))) < 1e-9
    assert np.allclose(euler_to_matrix(back, order), mat, atol=1e-12)


def test_euler_rejects_bad_orders_and_shapes():
    with pytest.raises(ValueError):
        euler_to_matrix(np.zeros(3), 'xxy')
    with pytest.raises(ValueError):
        euler_to_matrix(np.zeros(2), 'xyz')
    with pytest.raises(ValueError):
        matrix_to_euler(np.eye(3), 'xyx')


def test_quaternion_golden_values_and_round_trip():
    # 90 deg about +y: q = (cos 45, 0, sin 45, 0).
    h = np.sqrt(0.5)
    assert np.allclose(quat_to_matrix([h, 0.0, h, 0.0]), axis_rotation('y', np.pi / 2))
    assert np.allclose(matrix_to_quat(axis_rotation('y', np.pi / 2)), [h, 0.0, h, 0.0])
    assert np.allclose(matrix_to_quat(np.eye(3)), [1, 0, 0, 0])
    # Unnormalised input is normalised first.
    assert np.allclose(quat_to_matrix([2.0, 0.0, 0.0, 0.0]), np.eye(3))

    rng = np.random.default_rng(3)
    mats = _random_rotations(rng, 500)
    # Half turns exercise the non-trace branches of the conversion.
    mats[:3] = [axis_rotation(a, np.pi) for a in 'xyz']
    q = matrix_to_quat(mats)
    assert q.shape == (500, 4)
    assert np.allclose(np.linalg.norm(q, axis=-1), 1.0)
    assert np.all(q[:, 0] >= 0.0)
    assert np.allclose(quat_to_matrix(q), mats, atol=1e-12)
    # q and -q are the same rotation.
    assert np.allclose(quat_to_matrix(-q), mats, atol=1e-12)
    assert matrix_to_quat(mats.reshape(5, 100, 3, 3)).shape == (5, 100, 4)


def test_6d_is_intergens_layout():
    m = np.array([[0.0, 1.0, 2.0],
                  [3.0, 4.0, 5.0],
                  [6.0, 7.0, 8.0]])
    # First two columns, flattened row-major: R00, R01, R10, R11, R20, R21.
    assert matrix_to_6d(m).tolist() == [0.0, 1.0, 3.0, 4.0, 6.0, 7.0]
    r = axis_rotation('z', np.pi / 2)  # columns (0, 1, 0) and (-1, 0, 0)
    assert np.allclose(matrix_to_6d(r), [0, -1, 1, 0, 0, 0])
    assert np.allclose(rot6d_to_matrix([0, -1, 1, 0, 0, 0]), r)
    assert matrix_to_6d(np.zeros((4, 22, 3, 3))).shape == (4, 22, 6)


def test_6d_round_trip_and_gram_schmidt():
    rng = np.random.default_rng(4)
    mats = _random_rotations(rng, 300)
    d6 = matrix_to_6d(mats)
    assert np.allclose(rot6d_to_matrix(d6), mats, atol=1e-12)
    # A scaled, skewed second column decodes to the nearest frame with the same first column.
    noisy = d6.copy()
    noisy[:, 0::2] *= 3.0
    noisy[:, 1::2] += 0.2 * d6[:, 0::2]
    dec = rot6d_to_matrix(noisy)
    assert _is_rotation(dec)
    assert np.allclose(dec[:, :, 0], mats[:, :, 0], atol=1e-12)


def test_mirror_flips_6d_components_1_2_4():
    rng = np.random.default_rng(5)
    mats = _random_rotations(rng, 100)
    mirrored = MIRROR @ mats @ MIRROR
    assert _is_rotation(mirrored)
    signs = np.array([1, -1, -1, 1, -1, 1])
    assert np.allclose(matrix_to_6d(mirrored), matrix_to_6d(mats) * signs)
    # A yaw mirrors to the opposite yaw.
    assert np.allclose(MIRROR @ yaw_matrix(0.4) @ MIRROR, yaw_matrix(-0.4))


def test_kabsch_recovers_a_known_rotation():
    rng = np.random.default_rng(6)
    truth = axis_angle_to_matrix(np.array([0.4, -1.2, 2.0]))
    src = rng.normal(size=(30, 3))
    dst = src @ truth.T
    assert np.allclose(kabsch(src, dst), truth, atol=1e-12)
    # Noise: still close; weights: outliers with zero weight are ignored.
    noisy = dst + rng.normal(scale=0.01, size=dst.shape)
    est = kabsch(src, noisy)
    angle = np.arccos(np.clip((np.trace(est.T @ truth) - 1) / 2, -1, 1))
    assert _is_rotation(est) and angle < np.deg2rad(1.0)
    bad = dst.copy()
    bad[:5] = rng.normal(size=(5, 3)) * 10
    w = np.ones(30)
    w[:5] = 0.0
    assert np.allclose(kabsch(src, bad, w), truth, atol=1e-12)
    # Never a reflection, even when the best orthogonal fit is one.
    assert np.isclose(np.linalg.det(kabsch(src, src * [-1, 1, 1])), 1.0)
    # Batched.
    many = _random_rotations(rng, 7)
    dst_b = np.einsum('bij,nj->bni', many, src)
    assert np.allclose(kabsch(np.broadcast_to(src, dst_b.shape), dst_b), many, atol=1e-10)


def test_rotation_between_directions():
    rng = np.random.default_rng(7)
    a = rng.normal(size=(200, 3))
    b = rng.normal(size=(200, 3)) * 3.0
    r = rotation_between(a, b)
    assert _is_rotation(r)
    an = a / np.linalg.norm(a, axis=-1, keepdims=True)
    bn = b / np.linalg.norm(b, axis=-1, keepdims=True)
    assert np.allclose(np.einsum('nij,nj->ni', r, an), bn, atol=1e-12)
    # Smallest rotation: the angle is the angle between the directions; the axis a x b stays.
    angle = np.arccos(np.clip((np.trace(r, axis1=-2, axis2=-1) - 1) / 2, -1, 1))
    assert np.allclose(angle, np.arccos(np.clip(np.sum(an * bn, -1), -1, 1)), atol=1e-9)
    axis = np.cross(an, bn)
    assert np.allclose(np.einsum('nij,nj->ni', r, axis), axis, atol=1e-12)
    # Golden: x onto y is +90 deg about z; parallel gives identity; antiparallel a half turn.
    assert np.allclose(rotation_between([1, 0, 0], [0, 2, 0]), axis_rotation('z', np.pi / 2))
    assert np.allclose(rotation_between([0, 0, 1], [0, 0, 5]), np.eye(3))
    for v in ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.3, -0.2, 0.9]):
        half = rotation_between(v, -np.array(v))
        assert _is_rotation(half)
        assert np.allclose(half @ v, -np.array(v))
