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

"""The 262-d InterGen representation: layout, canonical frame, contacts, mirroring, stats."""

from mcis_ros.core import paths
from mcis_ros.core.config import ClipConfig
from mcis_ros.core.motion import representation as rep
from mcis_ros.core.motion.dataset import (
    compute_normalizer, load_motion_set, load_split, WindowSampler)
from mcis_ros.core.motion.kinematics import forward_kinematics, inverse_kinematics
from mcis_ros.core.motion.rotations import matrix_to_6d, yaw_matrix
from mcis_ros.core.motion.skeleton import (
    default_offsets_m, FOOT_JOINTS, JOINT_INDEX, MIRROR_PAIRS, MIRROR_PERMUTATION, NUM_JOINTS,
    Skeleton)
import numpy as np
import pytest

CENTRE = [j for j in range(NUM_JOINTS) if MIRROR_PERMUTATION[j] == j]
LEFT = [a for a, _ in MIRROR_PAIRS]
RIGHT = [b for _, b in MIRROR_PAIRS]
SIGNS_6D = np.array([1.0, -1.0, -1.0, 1.0, -1.0, 1.0])


@pytest.fixture(scope='module')
def motion_set():
    return load_motion_set(paths.find(paths.DEFAULT_DATA))


@pytest.fixture(scope='module')
def take(motion_set):
    return motion_set.subset(['60_10+61_10']).takes[0]


@pytest.fixture(scope='module')
def window(take):
    """Return 41 pose frames of both persons (world positions, local rotations)."""
    sl = slice(200, 241)
    return (take.positions[0, sl], take.local_rot[0, sl], take.positions[1, sl],
            take.local_rot[1, sl])


def test_layout_slices():
    assert rep.FEATURE_DIM == 262
    sizes = [(s.start, s.stop) for s in (rep.POS_SLICE, rep.VEL_SLICE, rep.ROT_SLICE,
                                         rep.CONTACT_SLICE)]
    assert sizes == [(0, 66), (66, 132), (132, 258), (258, 262)]
    assert len(FOOT_JOINTS) == 4 and FOOT_JOINTS == (7, 10, 8, 11)


def test_person_features_fill_every_slice(window):
    pos, rot, _, _ = window
    f = rep.person_features(pos, rot)
    assert f.shape == (40, 262)
    assert np.array_equal(f[:, rep.POS_SLICE], pos[:-1].reshape(40, 66))
    assert np.allclose(rep.feature_positions(f), pos[:-1])
    # Velocities: forward differences, metres per frame.
    assert np.allclose(f[:, rep.VEL_SLICE].reshape(40, 22, 3), pos[1:] - pos[:-1])
    assert np.allclose(f[:, rep.ROT_SLICE], matrix_to_6d(rot[:-1, 1:]).reshape(40, 126))
    assert np.allclose(rep.feature_rotations(f), rot[:-1, 1:], atol=1e-12)
    assert set(np.unique(f[:, rep.CONTACT_SLICE])) <= {0.0, 1.0}
    with pytest.raises(ValueError, match='two pose frames'):
        rep.person_features(pos[:1], rot[:1])


def test_canonical_frame_of_the_pair(window):
    pos_a, rot_a, pos_b, rot_b = window
    feats, frame = rep.pair_features(pos_a, rot_a, pos_b, rot_b)
    assert feats.shape == (40, 2, 262)
    ca = rep.feature_positions(feats[:, 0])
    cb = rep.feature_positions(feats[:, 1])
    # A's pelvis at x = z = 0 at frame 0, facing +Z; heights unchanged (the floor is y = 0).
    assert np.allclose(ca[0, 0, [0, 2]], 0.0, atol=1e-12)
    assert np.allclose(rep.facing_direction(ca[0]), [0.0, 0.0, 1.0], atol=1e-12)
    assert np.isclose(rep.heading_of(ca[0]), 0.0, atol=1e-12)
    assert np.allclose(ca[..., 1], pos_a[:-1, :, 1]) and np.allclose(cb[..., 1], pos_b[:-1, :, 1])
    # B goes through the same rigid transform: every A-B distance is preserved.
    world = np.linalg.norm(pos_a[:-1, :, None] - pos_b[:-1, None], axis=-1)
    canon = np.linalg.norm(ca[:, :, None] - cb[:, None], axis=-1)
    assert np.allclose(world, canon, atol=1e-12)
    assert np.allclose(frame.to_world(cb.reshape(-1, 3)).reshape(cb.shape), pos_b[:-1])
    # The frame is a yaw about +Y with its origin on the floor.
    assert np.allclose(frame.rotation, yaw_matrix(-rep.heading_of(pos_a[0])))
    assert frame.origin_m[1] == 0.0
    # The root rotation turns with the frame; the other local rotations do not.
    assert np.allclose(rep.feature_rotations(feats[:, 0]), rot_a[:-1, 1:], atol=1e-12)


def test_heading_golden_values():
    pose = Skeleton(default_offsets_m()).rest_positions()  # faces +Z
    assert np.isclose(rep.heading_of(pose), 0.0)
    turned = pose @ yaw_matrix(np.pi / 2).T + [2.0, 0.9, -1.0]  # now faces +X
    assert np.allclose(rep.facing_direction(turned), [1.0, 0.0, 0.0])
    assert np.isclose(rep.heading_of(turned), np.pi / 2)
    frame = rep.canonical_frame(turned)
    canon = frame.to_canonical(turned[None])[0]
    assert np.allclose(canon, pose + [0.0, 0.9, 0.0])
    # Batched frames.
    batch = np.stack([pose, turned])
    assert rep.canonical_frame(batch).rotation.shape == (2, 3, 3)


def test_foot_contacts_follow_the_thresholds():
    """Contact: height below 0.12 m (ankles) / 0.05 m (feet) and squared step below 0.001."""
    la, lf, ra, rf = FOOT_JOINTS
    pos = np.zeros((4, NUM_JOINTS, 3))
    pos[:, :, 1] = 1.0  # everything else high up
    pos[:, la, 1] = [0.11, 0.11, 0.13, 0.11]   # below, below, above the 0.12 m limit
    pos[:, lf, 1] = [0.04, 0.06, 0.04, 0.04]   # below, above the 0.05 m limit
    pos[:, ra, 1] = 0.05
    pos[:, ra, 2] = [0.0, 0.03, 0.07, 0.07]    # steps 0.03 (0.0009 m^2), 0.04, 0
    pos[:, rf, 1] = 0.01
    pos[:, rf, 0] = [0.0, 0.0316, 0.0632, 0.0950]  # steps just below / at / above sqrt(0.001)
    c = rep.foot_contacts(pos)
    assert c.shape == (3, 4)
    assert c[:, 0].tolist() == [1.0, 1.0, 0.0]  # height at frame t, not t + 1
    assert c[:, 1].tolist() == [1.0, 0.0, 1.0]
    assert c[:, 2].tolist() == [1.0, 0.0, 1.0]
    assert c[:, 3].tolist() == [1.0, 1.0, 0.0]
    # Batch dims and the feature slot.
    assert rep.foot_contacts(np.stack([pos, pos])).shape == (2, 3, 4)
    rot = np.broadcast_to(np.eye(3), (4, NUM_JOINTS, 3, 3))
    assert np.array_equal(rep.person_features(pos, rot)[:, rep.CONTACT_SLICE], c)


def test_velocities_in_pair_features_are_forward_differences(window):
    pos_a, rot_a, pos_b, rot_b = window
    feats, frame = rep.pair_features(pos_a, rot_a, pos_b, rot_b)
    for p, world in enumerate((pos_a, pos_b)):
        canon = frame.to_canonical(world.reshape(-1, 3)).reshape(world.shape)
        vel = feats[:, p, rep.VEL_SLICE].reshape(40, 22, 3)
        assert np.allclose(vel, canon[1:] - canon[:-1], atol=1e-12)
        pos = rep.feature_positions(feats[:, p])
        assert np.allclose(vel[:-1], pos[1:] - pos[:-1], atol=1e-12)


def test_mirroring_is_an_involution_and_consistent_with_fk(take):
    pos, rot, sk = take.positions[0, :60], take.local_rot[0, :60], take.skeletons[0]
    mp, mr = rep.mirror_positions(pos), rep.mirror_rotations(rot)
    assert np.array_equal(rep.mirror_positions(mp), pos)
    assert np.allclose(rep.mirror_rotations(mr), rot, atol=1e-15)
    assert np.allclose(mp[:, JOINT_INDEX['left_wrist']],
                       pos[:, JOINT_INDEX['right_wrist']] * [-1, 1, 1])
    assert np.allclose(np.linalg.det(mr), 1.0)
    # FK of the mirrored rotations on the mirrored skeleton gives the mirrored positions.
    msk = sk.mirrored()
    assert np.allclose(forward_kinematics(msk, mp[:, 0], mr), mp, atol=1e-12)
    assert np.allclose(msk.mirrored().offsets_m, sk.offsets_m)
    assert np.allclose(msk.mirrored().hinge_axes, sk.hinge_axes)
    # And IK commutes with the mirror (hinge axes are mirrored as pseudo-vectors).
    _, local = inverse_kinematics(sk, pos)
    _, local_m = inverse_kinematics(msk, mp)
    assert np.allclose(local_m, rep.mirror_rotations(local), atol=1e-9)
    # In 6D: L/R swapped, components 1, 2 and 4 negated.
    d6, md6 = matrix_to_6d(rot), matrix_to_6d(mr)
    assert np.allclose(md6, d6[:, list(MIRROR_PERMUTATION)] * SIGNS_6D)


def test_pair_features_of_a_mirrored_pair_are_mirrored_features(window):
    pos_a, rot_a, pos_b, rot_b = window
    feats, _ = rep.pair_features(pos_a, rot_a, pos_b, rot_b)
    mfeats, _ = rep.pair_features(rep.mirror_positions(pos_a), rep.mirror_rotations(rot_a),
                                  rep.mirror_positions(pos_b), rep.mirror_rotations(rot_b))
    perm = list(MIRROR_PERMUTATION)
    for sl in (rep.POS_SLICE, rep.VEL_SLICE):
        x = feats[..., sl].reshape(40, 2, 22, 3)[:, :, perm] * [-1, 1, 1]
        assert np.allclose(mfeats[..., sl].reshape(40, 2, 22, 3), x, atol=1e-12)
    r6 = feats[..., rep.ROT_SLICE].reshape(40, 2, 21, 6)
    expect = r6[:, :, [p - 1 for p in perm[1:]]] * SIGNS_6D
    assert np.allclose(mfeats[..., rep.ROT_SLICE].reshape(40, 2, 21, 6), expect, atol=1e-12)
    assert np.array_equal(mfeats[..., rep.CONTACT_SLICE], feats[..., rep.CONTACT_SLICE][
        ..., [2, 3, 0, 1]])


def test_transform_features_round_trip(window):
    pos_a, rot_a, pos_b, rot_b = window
    feats, frame = rep.pair_features(pos_a, rot_a, pos_b, rot_b)
    # Canonical -> world gives the world positions and displacements back.
    for p, world in enumerate((pos_a, pos_b)):
        w = rep.transform_features(feats[:, p], frame, to_world=True)
        assert np.allclose(rep.feature_positions(w), world[:-1], atol=1e-12)
        assert np.allclose(w[:, rep.VEL_SLICE].reshape(40, 22, 3), world[1:] - world[:-1],
                           atol=1e-12)
        assert np.array_equal(w[:, rep.ROT_SLICE], feats[:, p, rep.ROT_SLICE])
        assert np.array_equal(w[:, rep.CONTACT_SLICE], feats[:, p, rep.CONTACT_SLICE])
        back = rep.transform_features(w, frame, to_world=False)
        assert np.allclose(back, feats[:, p], atol=1e-12)
    # Batched: a random frame per batch element; the input is not modified.
    rng = np.random.default_rng(0)
    batch = np.stack([feats[:, 0], feats[:, 1], feats[::-1, 0]])  # (3, 40, 262)
    frames = rep.heading_frame(rng.normal(size=(3, 3)), rng.uniform(-np.pi, np.pi, 3))
    keep = batch.copy()
    there = rep.transform_features(batch, frames, to_world=True)
    assert np.array_equal(batch, keep)
    assert not np.allclose(there, batch)
    assert np.allclose(rep.transform_features(there, frames, to_world=False), batch,
                       atol=1e-12)


def test_normalizer_round_trip_and_validation():
    rng = np.random.default_rng(1)
    mean, std = rng.normal(size=262), rng.uniform(0.5, 2.0, 262)
    norm = rep.Normalizer(mean, std)
    x = rng.normal(size=(4, 262)).astype(np.float32)
    assert np.allclose(norm.denormalize(norm.normalize(x)), x, atol=1e-5)
    assert np.allclose(norm.normalize(x), (x - mean) / std, atol=1e-5)
    torch = pytest.importorskip('torch')
    t = torch.from_numpy(x)
    assert torch.allclose(norm.normalize(t), torch.from_numpy(norm.normalize(x)))
    with pytest.raises(ValueError, match='262'):
        rep.Normalizer(np.zeros(10), np.ones(10))
    with pytest.raises(ValueError, match='std > 0'):
        rep.Normalizer(np.zeros(262), np.zeros(262))


def test_normalizer_statistics_are_mirror_symmetric(motion_set):
    """
    Stats of the train split with mirrored copies, both persons pooled, as InterGen's.

    InterGen's shipped mean/std are mirror-symmetric to 1e-7 (spec section 2.5): centre-line
    joints have x mean 0, left/right pairs opposite x means and equal y/z, and L/R rotation
    means differ only in the sign of 6D components 1, 2 and 4. A large stride keeps this
    fast; the subsampling must pick the same windows in the mirrored half.
    """
    split = load_split(paths.find(paths.DEFAULT_SPLIT))
    sampler = WindowSampler(motion_set.subset(split['train']), ClipConfig().window, seed=0)
    norm = compute_normalizer(sampler, stride=64)
    for stats in (norm.mean, norm.std):
        for sl in (rep.POS_SLICE, rep.VEL_SLICE):
            x = stats[sl].reshape(22, 3).astype(np.float64)
            if stats is norm.mean:
                assert np.abs(x[CENTRE, 0]).max() < 1e-5
                assert np.abs(x[LEFT, 0] + x[RIGHT, 0]).max() < 1e-5
            else:
                assert np.abs(x[LEFT, 0] - x[RIGHT, 0]).max() < 1e-5
            assert np.abs(x[LEFT, 1:] - x[RIGHT, 1:]).max() < 1e-5
        r6 = stats[rep.ROT_SLICE].reshape(21, 6).astype(np.float64)
        left, right = [j - 1 for j in LEFT], [j - 1 for j in RIGHT]
        centre = [j - 1 for j in CENTRE if j]
        if stats is norm.mean:
            assert np.abs(r6[centre][:, [1, 2, 4]]).max() < 1e-5
            assert np.abs(r6[left] - r6[right] * SIGNS_6D).max() < 1e-5
        else:
            assert np.abs(r6[left] - r6[right]).max() < 1e-5
        c = stats[rep.CONTACT_SLICE]
        assert abs(c[0] - c[2]) < 1e-5 and abs(c[1] - c[3]) < 1e-5
    # Plausible values (InterGen: pelvis y mean 0.883 m, contact means 0.68 / 0.64).
    assert norm.mean[1] == pytest.approx(0.893, abs=0.01)
    assert 0.5 < norm.mean[258] < 0.8 and 0.5 < norm.mean[259] < 0.8
    assert np.all(norm.std > 0)
