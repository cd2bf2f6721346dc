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
Rigid decoding (issue 16, item 2): projection onto bone lengths, and rigid scene outputs.

The model decodes joint positions whose bones stretch from frame to frame (bone_length_cv
0.06 for the shipped model); every output of a scene (history, step results, the recorded
sequence and what is exported from it) must keep each character's bone lengths.
"""

from mcis_ros.core import metrics
from mcis_ros.core.config import SceneConfig
from mcis_ros.core.evaluation import scene_metrics
from mcis_ros.core.interaction.scene import InteractionScene, plan_random
from mcis_ros.core.motion.kinematics import (
    forward_kinematics, inverse_kinematics, project_bone_lengths)
from mcis_ros.core.motion.representation import (
    CONTACT_SLICE, feature_positions, POS_SLICE, rigid_features, ROT_SLICE, VEL_SLICE)
from mcis_ros.core.motion.rotations import axis_angle_to_matrix
from mcis_ros.core.motion.sequence import MotionSequence
from mcis_ros.core.motion.skeleton import default_offsets_m, NUM_JOINTS, PARENTS, Skeleton
from mcis_ros.core.sampler.clips import chain_pair_clips, PairClipSampler
import numpy as np
import pytest

# The target for every published, exported or evaluated skeleton.
MAX_CV = 0.005


def _bones(pos):
    return pos[..., 1:, :] - pos[..., list(PARENTS[1:]), :]  # (..., 21, 3)


def _random_pose(rng, shape):
    """Stretchy poses: the default T-pose with every joint jittered by up to 5 cm."""
    rest = Skeleton(default_offsets_m()).rest_positions()
    return rest + rng.uniform(-0.05, 0.05, shape + (NUM_JOINTS, 3)) + rng.normal(
        0.0, 1.0, shape + (1, 3))


def test_projection_keeps_root_and_directions_and_gives_the_lengths():
    rng = np.random.default_rng(0)
    raw = _random_pose(rng, (3, 40))  # (C, T, 22, 3)
    lengths = rng.uniform(0.05, 0.5, (3, 1, 21))  # per character, over all frames
    assert metrics.bone_length_cv(raw) > 0.05  # the input does stretch
    walk = project_bone_lengths(raw, lengths, sweeps=0)
    out = project_bone_lengths(raw, lengths)  # the default: sweeps, then the walk
    for p in (walk, out):
        assert p.shape == raw.shape
        np.testing.assert_array_equal(p[..., 0, :], raw[..., 0, :])
        np.testing.assert_allclose(metrics.bone_lengths(p),
                                   np.broadcast_to(lengths, (3, 40, 21)), atol=1e-12)
        assert metrics.bone_length_cv(p) < 1e-12
    # The walk alone keeps every decoded direction.
    unit = _bones(raw) / np.linalg.norm(_bones(raw), axis=-1, keepdims=True)
    np.testing.assert_allclose(_bones(walk) / lengths[..., None], unit, atol=1e-12)
    # The sweeps share each error between a bone's ends: the joints move less.
    moved = {n: np.linalg.norm(p - raw, axis=-1).mean()
             for n, p in (('walk', walk), ('swept', out))}
    assert moved['swept'] < 0.8 * moved['walk'], moved


def test_projection_of_a_rigid_skeleton_changes_nothing():
    rng = np.random.default_rng(1)
    skel = Skeleton(default_offsets_m() * 1.1)
    rot = axis_angle_to_matrix(rng.normal(0.0, 0.4, (25, NUM_JOINTS, 3)))
    pos = forward_kinematics(skel, rng.normal(0.0, 1.0, (25, 3)), rot)
    np.testing.assert_allclose(project_bone_lengths(pos, skel.bone_lengths_m), pos, atol=1e-12)


def test_the_sweeps_do_not_hand_joint_noise_down_the_chains():
    """Rigid motion plus 5 mm of noise per joint (as decoded): the hands stay near the truth."""
    rng = np.random.default_rng(3)
    skel = Skeleton(default_offsets_m())
    t = np.linspace(0.0, 2.0, 60)[:, None, None]
    rot = axis_angle_to_matrix(0.5 * np.sin(t + rng.uniform(0, 6, (1, NUM_JOINTS, 3))))
    truth = forward_kinematics(skel, np.zeros((60, 3)), rot)  # (T, 22, 3)
    noisy = truth + rng.normal(0.0, 0.005, truth.shape)
    noisy[:, 0] = truth[:, 0]
    error = {n: np.linalg.norm(project_bone_lengths(noisy, skel.bone_lengths_m, sweeps=n)
                               - truth, axis=-1)[:, [20, 21, 10, 11]].mean() for n in (0, 4)}
    raw = np.linalg.norm(noisy - truth, axis=-1)[:, [20, 21, 10, 11]].mean()
    # The walk alone adds every bone's direction noise up to the wrists and feet (measured:
    # 10.7 mm off vs 7.1 mm with the sweeps; the noise itself moves them 7.9 mm).
    assert error[4] < 0.8 * error[0] and error[4] < 1.2 * raw, (error, raw)


def test_a_zero_length_bone_takes_the_rest_direction():
    pos = Skeleton(default_offsets_m()).rest_positions()
    pos[18] = pos[16]  # left elbow on the shoulder: the upper arm has no direction
    lengths = np.full(21, 0.3)
    assert np.all(np.isfinite(project_bone_lengths(pos, lengths)))
    out = project_bone_lengths(pos, lengths, sweeps=0)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[18] - out[16], [0.3, 0.0, 0.0], atol=1e-12)  # +X: left
    np.testing.assert_allclose(np.linalg.norm(_bones(out), axis=-1), lengths, atol=1e-12)


def test_projection_rejects_bad_shapes():
    with pytest.raises(ValueError):
        project_bone_lengths(np.zeros((4, 21, 3)), np.ones(21))
    with pytest.raises(ValueError):
        project_bone_lengths(np.zeros((4, 22, 3)), np.ones(22))


def test_rigid_features_project_positions_and_recompute_velocities():
    rng = np.random.default_rng(2)
    feats = rng.normal(0.0, 1.0, (2, 12, 262))
    feats[..., POS_SLICE] = _random_pose(rng, (2, 12)).reshape(2, 12, 66)
    lengths = rng.uniform(0.05, 0.5, (2, 21))
    out = rigid_features(feats, lengths)
    pos = feature_positions(out)  # (2, 12, 22, 3)
    np.testing.assert_allclose(pos, project_bone_lengths(feature_positions(feats),
                                                         lengths[:, None]), atol=1e-12)
    vel = out[..., VEL_SLICE].reshape(pos.shape)
    np.testing.assert_allclose(vel[:, :-1], pos[:, 1:] - pos[:, :-1], atol=1e-12)
    last_next = feature_positions(feats)[:, -1] + feats[:, -1, VEL_SLICE].reshape(2, 22, 3)
    np.testing.assert_allclose(pos[:, -1] + vel[:, -1],
                               project_bone_lengths(last_next, lengths), atol=1e-12)
    for part in (ROT_SLICE, CONTACT_SLICE):
        np.testing.assert_array_equal(out[..., part], feats[..., part])


@pytest.fixture(scope='module')
def sampler(shipped_bundle):
    return PairClipSampler(shipped_bundle, steps=2)


@pytest.fixture(scope='module')
def scene_run(sampler):
    """Run a small scene: 4 real characters (and a spawned pair), 3 clips, random plans."""
    scene = InteractionScene(sampler, SceneConfig(), seed=5)
    steps = [scene.reset(4)]
    rng = np.random.default_rng(5)
    scene.add_character('guest', pose=(3.0, -2.0, 0.5))
    for _ in range(2):
        steps.append(scene.step(plan_random(scene, rng)))
    return scene, steps


def test_scene_outputs_are_rigid(scene_run):
    scene, steps = scene_run
    seq = scene.to_sequence()
    assert scene_metrics(seq)['bone_length_cv'] <= MAX_CV
    assert metrics.bone_length_cv(seq.positions) <= MAX_CV  # virtual characters as well
    for cid, ch in scene.characters.items():
        # The history (the next clip's prefix) has the character's own bone lengths.
        lengths = metrics.bone_lengths(feature_positions(ch.history))
        np.testing.assert_allclose(lengths, np.broadcast_to(ch.skeleton.bone_lengths_m,
                                                            lengths.shape), atol=1e-5)
    for result in steps:
        for cid, pos in result.positions.items():
            assert metrics.bone_length_cv(pos) <= MAX_CV, cid


def test_scene_sequence_round_trip_and_ik_export_keep_the_bone_lengths(scene_run, tmp_path):
    """
    The npz keeps each character's skeleton; IK on it (what BVH export writes) keeps lengths.

    Only the lengths: IK fits the pelvis and spine3 to their three children by Kabsch on the
    T-pose's directions, so the BVH's hips and collars sit a few cm off the positions.
    """
    scene, _ = scene_run
    path = tmp_path / 'scene.npz'
    scene.to_sequence().save(path)
    seq = MotionSequence.load(path)
    assert metrics.bone_length_cv(seq.positions) <= MAX_CV
    for c in range(seq.num_characters):
        skel = Skeleton(seq.skeleton_offsets[c].astype(np.float64))
        pos = seq.positions[c].astype(np.float64)
        root, rot = inverse_kinematics(skel, pos)
        exported = metrics.bone_lengths(forward_kinematics(skel, root, rot))
        np.testing.assert_allclose(exported, metrics.bone_lengths(pos), atol=1e-5)


def test_chained_pairs_are_rigid_and_keep_the_raw_decoding(sampler):
    out = chain_pair_clips(sampler, num_pairs=2, num_clips=3, seed=1, rigid=True)
    persons = np.swapaxes(feature_positions(out.features), 1, 2)  # (B, 2, T, 22, 3)
    raw = np.swapaxes(feature_positions(out.raw_features), 1, 2)
    assert out.features.shape == out.raw_features.shape
    assert metrics.bone_length_cv(persons) < 1e-9
    assert metrics.bone_length_cv(raw) > MAX_CV
    np.testing.assert_allclose(metrics.bone_lengths(persons),
                               np.broadcast_to(out.bone_lengths_m[:, :, None],
                                               persons.shape[:3] + (21,)), atol=1e-9)
