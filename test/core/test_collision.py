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

"""The partners' body-collision guidance: capsule energy, its gradient, its effect."""

import dataclasses

from mcis_ros.core.config import GuidanceConfig, SceneConfig
from mcis_ros.core.evaluation import scene_metrics
from mcis_ros.core.interaction.collision import collision_energy, collision_push
from mcis_ros.core.interaction.guidance import (
    InteractionGuidance, interpolation_weights, neighbour_push, NEIGHBOUR_REACH_M)
from mcis_ros.core.interaction.scene import InteractionScene, plan_keep
from mcis_ros.core.metrics.contact import capsule_depth
from mcis_ros.core.motion.representation import Normalizer, POS_SLICE
from mcis_ros.core.motion.skeleton import NUM_JOINTS, PARENTS
from mcis_ros.core.sampler.clips import PairClipSampler
import numpy as np
import pytest
import torch


def _pose(rng) -> np.ndarray:
    """Return a random stick figure (22, 3): each joint 0.1-0.3 m from its parent, pelvis at 0."""
    pos = np.zeros((NUM_JOINTS, 3))
    for j in range(1, NUM_JOINTS):
        step = rng.normal(size=3)
        pos[j] = pos[PARENTS[j]] + step / np.linalg.norm(step) * rng.uniform(0.1, 0.3)
    pos[:, 1] += 0.9
    return pos


def _pairs(rng, rows=64, spread=0.6) -> np.ndarray:
    """Return (rows, 2, 22, 3) pairs of random figures, pelvises up to ``spread`` m apart."""
    out = np.zeros((rows, 2, NUM_JOINTS, 3))
    for r in range(rows):
        out[r, 0] = _pose(rng)
        out[r, 1] = _pose(rng) + np.array([rng.uniform(0.0, spread), 0.0,
                                           rng.uniform(-0.2, 0.2)])
    return out


@pytest.mark.parametrize('tolerance', [0.0, 0.02])
def test_the_push_is_the_negative_gradient_of_the_energy(tolerance):
    pos = torch.tensor(_pairs(np.random.default_rng(0)), dtype=torch.float64)
    x = pos.clone().requires_grad_(True)
    energy = collision_energy(x, tolerance)
    energy.sum().backward()
    energy = energy.detach()
    push = collision_push(pos, tolerance)
    assert float(energy.sum()) > 0.1  # the pairs overlap: the test is not vacuous
    np.testing.assert_allclose(push.numpy(), -x.grad.numpy(), atol=1e-10)


def test_the_energy_is_positive_exactly_where_the_measured_depth_exceeds_the_tolerance():
    # The guidance's capsules are those of mcis eval (metrics.contact): an overlap the metric
    # counts is one the guidance sees, and nothing else.
    pairs = _pairs(np.random.default_rng(1), rows=200, spread=1.5)
    depth = capsule_depth(pairs[:, 0], pairs[:, 1])
    for tol in (0.0, 0.03):
        energy = collision_energy(torch.tensor(pairs), tol).numpy()
        sure = np.abs(depth - tol) > 1e-9
        np.testing.assert_array_equal((energy > 0)[sure], (depth > tol)[sure])
        # at the deepest bone pair, E >= (depth - tol)^2 / 2
        assert np.all(energy >= 0.5 * np.clip(depth - tol, 0, None) ** 2 * (1 - 1e-5))
    assert 0.2 < np.mean(depth > 0) < 0.9  # both cases occur


def test_steps_along_the_push_separate_the_bodies_and_apart_means_no_push():
    pairs = torch.tensor(_pairs(np.random.default_rng(2)), dtype=torch.float64)
    before = capsule_depth(pairs[:, 0].numpy(), pairs[:, 1].numpy())
    x = pairs.clone()
    for _ in range(30):
        x = x + 0.3 * collision_push(x)
    after = capsule_depth(x[:, 0].numpy(), x[:, 1].numpy())
    assert before.mean() > 0.05
    assert after.mean() < 0.1 * before.mean()
    far = pairs.clone()
    far[:, 1, :, 0] += 5.0
    assert not collision_push(far).any()


def test_interpolation_weights_hit_the_samples_and_blend_between_them():
    frames, w = interpolation_weights(10, 3, 3)
    assert frames.tolist() == [3, 6, 9]
    values = torch.tensor([1.0, 4.0, 7.0])  # a linear ramp sampled at 3, 6, 9
    np.testing.assert_allclose((w @ values).numpy(), [0, 0, 0, 1, 2, 3, 4, 5, 6, 7], atol=1e-6)
    frames, w = interpolation_weights(9, 2, 4)
    assert frames.tolist() == [2, 6, 8]  # the last frame is always a sample
    np.testing.assert_allclose(w.sum(1).numpy(), [0, 0] + [1] * 7, atol=1e-6)


def _pair_x0(pos: np.ndarray) -> torch.Tensor:
    """Normalised (unit normaliser) x0 (1, T, 2, 262) of pair positions (T, 2, 22, 3)."""
    x0 = torch.zeros((1,) + pos.shape[:2] + (262,))
    x0[0, ..., POS_SLICE] = torch.tensor(pos.reshape(pos.shape[:2] + (66,)), dtype=torch.float32)
    return x0


def test_the_guidance_moves_overlapping_partners_apart_in_generated_frames_only():
    rng = np.random.default_rng(3)
    prefix, frames = 4, 16
    a, b = _pose(rng), _pose(rng) + np.array([0.15, 0.0, 0.0])
    drift = np.linspace(0, 0.02, frames)[:, None, None]
    pos = np.stack([np.broadcast_to(a, (frames, 22, 3)) + drift,
                    np.broadcast_to(b, (frames, 22, 3)) + drift], axis=1)
    x0 = _pair_x0(pos)
    free = torch.ones(1, frames, 2)
    free[:, :prefix] = 0.0
    base = dataclasses.replace(GuidanceConfig(), social_scale=0.0, partner_min_m=0.0,
                               continuity_frames=0, smooth_scale=0.0)
    unit = Normalizer(np.zeros(262), np.ones(262))
    on = InteractionGuidance(base, unit, prefix)
    off = InteractionGuidance(dataclasses.replace(base, collision_scale=0.0), unit, prefix)
    assert torch.equal(off.apply(x0, None, None, free, 8), x0)
    out = x0
    for _ in range(8):  # eight denoising steps' worth, without the model in between
        out = on.apply(out, None, None, free, 8)
    moved = on.channels.positions(out)[0].numpy()
    np.testing.assert_allclose(moved[:prefix], pos[:prefix], atol=1e-6)  # observed: untouched
    depth_before = capsule_depth(pos[prefix:, 0], pos[prefix:, 1])
    depth_after = capsule_depth(moved[prefix:, 0], moved[prefix:, 1])
    assert depth_before.min() > 0.05
    assert np.all(depth_after < 0.5 * depth_before)


def test_scenes_with_the_collision_term_overlap_less(shipped_bundle):
    # The shipped model at few steps, 4 characters for 4 clips, seeds 0 and 1: partners'
    # capsules go deep less often with the term than without (everything else equal).
    sampler = PairClipSampler(shipped_bundle, steps=4, spacing='quadratic')
    deep = {}
    for scale in (0.0, 0.3):
        shares = []
        for seed in (0, 1):
            guidance = dataclasses.replace(GuidanceConfig(), collision_scale=scale)
            scene = InteractionScene(sampler, dataclasses.replace(SceneConfig(),
                                                                  guidance=guidance),
                                     seed=seed)
            scene.reset(4)
            for _ in range(4):
                scene.step(plan_keep(scene))
            m = scene_metrics(scene.to_sequence(), deep_threshold_m=0.042)
            shares.append(m['partner_deep_share'])
        deep[scale] = float(np.mean(shares))
    assert deep[0.0] > 0.02, deep  # the model alone does overlap here
    assert deep[0.3] < 0.75 * deep[0.0], deep


def test_neighbour_pushes_move_only_the_group_away_from_those_it_overlaps():
    rng = np.random.default_rng(4)
    k = 3
    own = torch.tensor(np.stack([np.stack([_pose(rng), _pose(rng) + [0.8, 0, 0]])] * k),
                       dtype=torch.float64)[None]  # (1, K, 2, 22, 3), partners 0.8 m apart
    other = own[:, :, 0].clone()  # (1, K, 22, 3): a copy of person 0 0.1 m away
    other[..., 2] += 0.1
    far = own[:, :, 0].clone()
    far[..., 0] += 3.0  # 3 m away: beyond NEIGHBOUR_REACH_M
    others = torch.stack([other, far, other], dim=1)  # (1, M=3, K, 22, 3)
    valid = torch.tensor([[True, True, False]])  # the third is padding
    push = neighbour_push(own, others, valid)
    assert push.shape == own.shape
    # person 0 moves away from the overlapping copy (-z), person 1 (0.8 m off) is not pushed
    assert float(push[0, :, 0, :, 2].sum()) < -0.1
    alone = neighbour_push(own, others[:, :1], valid[:, :1])
    np.testing.assert_allclose(push.numpy(), alone.numpy(), atol=1e-12)  # far, pad: nothing
    expect = collision_push(torch.stack([own[0, :, 0], other[0]], dim=1))[:, 0]
    np.testing.assert_allclose(push[0, :, 0].numpy(), expect.numpy(), atol=1e-12)
    assert NEIGHBOUR_REACH_M < 3.0


def test_joints_in_group_frames_agree_with_the_hips_of_the_social_term():
    from mcis_ros.core.interaction.social import (
        hips_world, joints_in_frames, joints_world, others_in_frames)
    from mcis_ros.core.motion.representation import CanonicalFrame
    rng = np.random.default_rng(5)
    g, t = 3, 6
    unit = Normalizer(np.zeros(262), np.ones(262))
    guidance = InteractionGuidance(GuidanceConfig(), unit, 2)
    x0 = torch.tensor(rng.normal(size=(g, t, 2, 262)), dtype=torch.float32)
    yaw = rng.uniform(-3, 3, size=g)
    rot = np.stack([[[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]]
                    for a in yaw])
    frame = CanonicalFrame(rotation=rot, origin_m=rng.normal(size=(g, 3)) * [1, 0, 1])
    world = joints_world(guidance, x0, frame)
    np.testing.assert_allclose(world[..., 0, :][..., [0, 2]].numpy(),
                               hips_world(guidance, x0, frame).numpy(), atol=1e-5)
    cand = torch.tensor([[2, 3], [0, -1], [1, 2]])
    joints = joints_in_frames(world, frame, cand)
    hips, valid = others_in_frames(hips_world(guidance, x0, frame), frame, cand)
    np.testing.assert_allclose(joints[..., 0, :][..., [0, 2]].numpy(), hips.numpy(), atol=1e-5)
    # character 0 seen from group 0's own frame is where group 0's x0 has it
    own = joints_in_frames(world, frame, torch.tensor([[0, 1], [0, 1], [0, 1]]))
    np.testing.assert_allclose(own[0, 0].numpy(), guidance.channels.positions(x0)[0, :, 0]
                               .numpy(), atol=1e-4)


def test_the_term_acts_from_its_share_of_the_denoising_steps_on():
    unit = Normalizer(np.zeros(262), np.ones(262))
    g = InteractionGuidance(dataclasses.replace(GuidanceConfig(), collision_start=0.5), unit, 4)
    assert [g.collision_acts(i, 4) for i in range(4)] == [False, False, True, True]
    assert [g.collision_acts(i, 8) for i in range(8)] == [False] * 4 + [True] * 4
    assert g.collision_acts(0, 1) and g.collision_acts(None, 4) and g.collision_acts(0, 0)
    every = InteractionGuidance(dataclasses.replace(GuidanceConfig(), collision_start=0.0),
                                unit, 4)
    assert all(every.collision_acts(i, 4) for i in range(4))
