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
Forward and inverse kinematics of the 22-joint skeleton.

Real motion comes from the raw CMU take 60_10 (retargeted, 1197 frames at 60 fps) when the
raw files are beside the repo, else from the shipped processed take 60_10+61_10 (431 frames
at 30 fps, person A); both are FK of one rigid skeleton, so either exercises the same facts.
"""

from pathlib import Path

from mcis_ros.core import paths
from mcis_ros.core.motion import cmu
from mcis_ros.core.motion.dataset import load_motion_set
from mcis_ros.core.motion.kinematics import (
    CHILDREN, forward_kinematics, global_from_local, inverse_kinematics, local_from_global)
from mcis_ros.core.motion.rotations import axis_angle_to_matrix, axis_rotation
from mcis_ros.core.motion.skeleton import (
    default_offsets_m, JOINT_INDEX, NUM_JOINTS, PARENTS, Skeleton)
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
RAW = ROOT.parent / 'shared' / 'data' / 'cmu_mocap' / 'asfamc'


@pytest.fixture(scope='module')
def real():
    """Return (skeleton, root positions, local rotations, positions) of a real take."""
    if (RAW / '60.asf').is_file():
        take = cmu.load_take(RAW / '60.asf', RAW / '60_10.amc', fps=60.0, name='cmu60')
        return take.skeleton, take.root_pos, take.local_rot, take.positions
    take = load_motion_set(paths.find(paths.DEFAULT_DATA)).subset(['60_10+61_10']).takes[0]
    return take.skeletons[0], take.positions[0, :, 0], take.local_rot[0], take.positions[0]


def _angle_deg(a, b):
    rel = np.swapaxes(a, -1, -2) @ b
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _chain_sum(per_joint):
    """Sum a per-joint quantity from the root down to every joint."""
    out = np.zeros(NUM_JOINTS)
    for j in range(1, NUM_JOINTS):
        out[j] = out[PARENTS[j]] + per_joint[j]
    return out


def test_forward_kinematics_golden_pose():
    sk = Skeleton(default_offsets_m())
    rest = forward_kinematics(sk, np.zeros(3), np.broadcast_to(np.eye(3), (22, 3, 3)))
    assert np.allclose(rest, sk.rest_positions())
    # spine1..3, collar, shoulder, elbow, wrist offsets added up.
    assert np.allclose(rest[JOINT_INDEX['left_wrist']], [0.08 + 0.12 + 0.28 + 0.25,
                                                         0.12 + 0.12 + 0.06 + 0.01 + 0.02, 0.0],
                       atol=1e-12)
    # Bend the left elbow 90 deg about its default hinge (-y) and move the root: the forearm
    # (0.25 m along +x at rest) then points along +z.
    local = np.broadcast_to(np.eye(3), (22, 3, 3)).copy()
    local[JOINT_INDEX['left_elbow']] = axis_rotation('y', -np.pi / 2)
    pos = forward_kinematics(sk, np.array([1.0, 2.0, 3.0]), local)
    elbow = pos[JOINT_INDEX['left_elbow']]
    assert np.allclose(elbow, rest[JOINT_INDEX['left_elbow']] + [1, 2, 3])
    assert np.allclose(pos[JOINT_INDEX['left_wrist']] - elbow, [0.0, 0.0, 0.25])
    # Turning the pelvis turns everything about it.
    local[0] = axis_rotation('y', np.pi)
    turned = forward_kinematics(sk, np.zeros(3), local)
    assert np.allclose(turned[JOINT_INDEX['left_hip']], [-0.09, -0.08, 0.0])


def test_global_local_round_trip():
    rng = np.random.default_rng(0)
    local = axis_angle_to_matrix(rng.normal(size=(5, 22, 3)))
    glob = global_from_local(local)
    assert np.allclose(local_from_global(glob), local, atol=1e-12)
    assert np.allclose(glob[:, 0], local[:, 0])
    j = JOINT_INDEX['left_wrist']
    chain = []
    while j >= 0:
        chain.append(j)
        j = PARENTS[j]
    expect = np.broadcast_to(np.eye(3), (5, 3, 3))
    for k in reversed(chain):
        expect = expect @ local[:, k]
    assert np.allclose(glob[:, JOINT_INDEX['left_wrist']], expect)


def test_fk_of_ik_reproduces_real_positions(real):
    """Measured on the raw 60_10 take: mean 3.7e-16 m, max 3.5e-15 m (float64 round-off)."""
    sk, _, _, pos = real
    root, local = inverse_kinematics(sk, pos)
    assert np.array_equal(root, pos[:, 0])
    err = np.linalg.norm(forward_kinematics(sk, root, local) - pos, axis=-1)
    assert err.mean() < 0.01  # the spec's 1 cm
    assert err.max() < 1e-6   # the actual bound: exact up to round-off
    assert np.allclose(np.swapaxes(local, -1, -2) @ local, np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(local), 1.0)


def test_ik_recovers_the_datas_global_rotations(real):
    """
    Compare IK's global rotations with the data's own ones, per joint (degrees).

    Measured on raw 60_10 (median / 90th percentile / max): pelvis, spine3 and collars
    0 / 0 / 0 (Kabsch over their children); shoulders and elbows 0 / 0 / 18.5 (the elbow's
    bend plane fixes the upper-arm twist); hips and knees 0 / 2.8 / 7.0 on the left and
    0 / 0.9 / 180 on the right. The 180 deg frames (4 of 1197, frames 308-311) have the right
    knee hyperextended by 24 deg in the capture; IK's hinge bends one way only, so it turns
    the thigh half a turn instead. Near-straight limbs fall back to the minimal swing (the
    90th percentiles). Leaves (feet, head, wrists) have no child to fix their twist.
    """
    sk, _, local, pos = real
    _, local_ik = inverse_kinematics(sk, pos)
    ang = _angle_deg(global_from_local(local_ik), global_from_local(local))

    def col(name):
        return ang[:, JOINT_INDEX[name]]

    for name in ('pelvis', 'spine3', 'left_collar', 'right_collar'):
        assert col(name).max() < 1e-4, name
    for name in ('left_hip', 'right_hip', 'left_knee', 'right_knee', 'left_shoulder',
                 'right_shoulder', 'left_elbow', 'right_elbow'):
        assert np.median(col(name)) < 1.0, name    # the spec: within ~1 deg
        assert np.median(col(name)) < 0.01, name   # measured: 0 (raw), 0.005 (float16 set)
        assert np.percentile(col(name), 90) < 3.0, name
        assert np.mean(col(name) > 10.0) < 0.02, name  # measured: at most 1.2 %
    # Spine twist is interpolated between pelvis and spine3, not recovered: a few degrees.
    assert np.median(ang[:, [JOINT_INDEX['spine1'], JOINT_INDEX['spine2']]]) < 5.0


def test_ik_with_bone_length_noise_stays_bounded(real):
    """
    Feed IK positions of a skeleton whose bones are 5 % off (seeded): error stays bounded.

    Each joint's error is at most the summed bone-length error along its chain (the bones
    point exactly at their targets). Measured: mean 1.1 cm, max 4.2 cm for a largest chain
    sum of 4.8 cm.
    """
    sk, root, local, _ = real
    rng = np.random.default_rng(0)
    off = sk.offsets_m * (1.0 + 0.05 * rng.standard_normal((NUM_JOINTS, 1)))
    other = Skeleton(off, hinge_axes=sk.hinge_axes)
    target = forward_kinematics(other, root, local)
    r, loc = inverse_kinematics(sk, target)
    err = np.linalg.norm(forward_kinematics(sk, r, loc) - target, axis=-1)
    length_error = np.abs(np.linalg.norm(off, axis=-1) - np.linalg.norm(sk.offsets_m, axis=-1))
    bound = _chain_sum(length_error)
    assert np.all(err <= bound + 1e-9)
    assert err.mean() < 0.02
    assert err[:, 0].max() == 0.0  # the root is placed exactly
    # Bones keep the skeleton's own lengths, whatever the input.
    got = forward_kinematics(sk, r, loc)
    lengths = np.linalg.norm(got[:, 1:] - got[:, list(PARENTS[1:])], axis=-1)
    assert np.allclose(lengths, sk.bone_lengths_m, atol=1e-12)


def test_batch_dims(real):
    sk, _, _, pos = real
    clip = pos[:40]
    root_t, local_t = inverse_kinematics(sk, clip)                       # (T, 22, 3)
    batch = np.stack([clip, clip[::-1], clip + [1.0, 0.0, -2.0]])        # (B, T, 22, 3)
    root_b, local_b = inverse_kinematics(sk, batch)
    assert root_t.shape == (40, 3) and local_t.shape == (40, 22, 3, 3)
    assert root_b.shape == (3, 40, 3) and local_b.shape == (3, 40, 22, 3, 3)
    assert np.allclose(local_b[0], local_t, atol=1e-12)
    assert np.allclose(local_b[1], local_t[::-1], atol=1e-12)
    assert np.allclose(local_b[2], local_t, atol=1e-9)  # translation does not change rotations
    assert forward_kinematics(sk, root_b, local_b).shape == (3, 40, 22, 3)
    assert np.allclose(forward_kinematics(sk, root_b, local_b), batch, atol=1e-9)
    one_root, one_local = inverse_kinematics(sk, clip[0])                # (22, 3)
    assert one_root.shape == (3,) and one_local.shape == (22, 3, 3)
    assert np.allclose(one_local, local_t[0], atol=1e-12)
    with pytest.raises(ValueError, match='positions must be'):
        inverse_kinematics(sk, clip[:, :21])


def test_children_table_matches_parents():
    for j, kids in enumerate(CHILDREN):
        assert all(PARENTS[c] == j for c in kids)
    assert CHILDREN[0] == (1, 2, 3) and CHILDREN[9] == (12, 13, 14)
    assert [j for j in range(NUM_JOINTS) if not CHILDREN[j]] == [10, 11, 15, 20, 21]


def test_batched_ik_equals_the_per_character_ik():
    """inverse_kinematics_batch with one skeleton per character == the single version."""
    from mcis_ros.core.motion.kinematics import inverse_kinematics_batch
    data = load_motion_set(paths.find(paths.DEFAULT_DATA))
    skeletons, pos = [], []
    for take in data.takes[:3]:
        for p in range(2):
            skeletons.append(take.skeletons[p])
            pos.append(take.positions[p, :20])
    root, rot = inverse_kinematics_batch(skeletons, np.stack(pos))
    for n, (sk, p) in enumerate(zip(skeletons, pos)):
        r1, l1 = inverse_kinematics(sk, p)
        np.testing.assert_allclose(root[n], r1, atol=1e-12)
        np.testing.assert_allclose(rot[n], l1, atol=1e-12)
    with pytest.raises(ValueError):
        inverse_kinematics_batch(skeletons[:2], np.stack(pos))


def test_batched_fk_equals_the_per_character_fk():
    """forward_kinematics_batch with one skeleton per character == the single version."""
    from mcis_ros.core.motion.kinematics import forward_kinematics_batch
    data = load_motion_set(paths.find(paths.DEFAULT_DATA))
    skeletons, roots, rots = [], [], []
    for take in data.takes[:3]:
        for p in range(2):
            skeletons.append(take.skeletons[p])
            roots.append(take.positions[p, :20, 0])
            rots.append(take.local_rot[p, :20])
    offsets = np.stack([sk.offsets_m for sk in skeletons])
    got = forward_kinematics_batch(offsets, np.stack(roots), np.stack(rots))  # (C, T, 22, 3)
    one = forward_kinematics_batch(offsets, np.stack(roots)[:, 0], np.stack(rots)[:, 0])
    for n, sk in enumerate(skeletons):
        want = forward_kinematics(sk, roots[n], rots[n])
        np.testing.assert_allclose(got[n], want, atol=1e-9)
        np.testing.assert_allclose(one[n], want[0], atol=1e-9)
    with pytest.raises(ValueError, match='offsets'):
        forward_kinematics_batch(offsets[:2], np.stack(roots), np.stack(rots))
