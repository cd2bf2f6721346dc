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


"""The planner MDP: check_env, features, rewards, the safetensors actor."""

import json

from mcis_ros.core.config import ConfigError, PlannerConfig
from mcis_ros.core.planner import features
from mcis_ros.core.planner.env import ClusterEnv
from mcis_ros.core.planner.policy import (
    load_planner, MlpActor, PlannerLoadError, save_planner)
from mcis_ros.core.sampler.clips import PairClipSampler
import numpy as np
import pytest


@pytest.fixture(scope='module')
def env(shipped_bundle):
    return ClusterEnv(PairClipSampler(shipped_bundle, steps=2), PlannerConfig(episode_clips=3),
                      seed=3)


def test_env_passes_stable_baselines3_check_env(env):
    from stable_baselines3.common.env_checker import check_env
    check_env(env, warn=True)


def test_episode_rewards_are_the_sum_of_the_two_terms(env):
    obs, info = env.reset(seed=11)
    assert obs.shape == env.observation_space.shape and np.isfinite(obs).all()
    current = env.scene.current_pairing(env.cluster_id)
    total, done, steps = 0.0, False, 0
    actions = [current, (current + 1) % 3, (current + 2) % 3]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        assert r == pytest.approx(info['r_smooth'] + info['r_div'])
        assert 0.0 < info['r_smooth'] <= 1.0 and info['r_div'] in (0.0, 1.0)
        total += r
        steps += 1
        done = term or trunc
    assert done and steps == 3
    # Keeping is never novel; the two others were new against the last two decisions.
    env.reset(seed=11)
    _, _, _, _, keep_info = env.step(env.scene.current_pairing(env.cluster_id))
    assert keep_info['r_div'] == 0.0
    with pytest.raises(ValueError):
        env.step(3)


def test_the_smoothness_weight_scales_only_the_smoothness_term(shipped_bundle):
    rewards = {}
    for weight in (1.0, 3.0, 0.0):
        env = ClusterEnv(PairClipSampler(shipped_bundle, steps=2),
                         PlannerConfig(episode_clips=2, smooth_weight=weight), seed=3)
        env.reset(seed=5)
        _, r, _, _, info = env.step((env.scene.current_pairing(env.cluster_id) + 1) % 3)
        assert r == pytest.approx(weight * info['r_smooth'] + info['r_div'])
        rewards[weight] = (r, info['r_smooth'], info['r_div'])
    assert rewards[1.0][1:] == rewards[3.0][1:] == rewards[0.0][1:]  # the same clip, seeded
    assert rewards[0.0][0] == rewards[0.0][2] == 1.0  # a change: novel; smoothness weighed 0
    for bad in (-1.0, float('nan'), float('inf')):
        with pytest.raises(ConfigError, match='smooth_weight'):
            PlannerConfig(smooth_weight=bad)


def test_novelty_is_against_the_last_k_decisions():
    assert features.is_novel(2, [0, 1], memory=2)
    assert not features.is_novel(1, [0, 1], memory=2)
    assert not features.is_novel(2, [0, 1, 2], memory=2)
    assert features.is_novel(0, [0, 1, 2], memory=2)  # older than the last two
    assert features.is_novel(0, [0, 2, 1], memory=2)


def _cluster(seed=0, frames=30):
    rng = np.random.default_rng(seed)
    xz = np.cumsum(rng.normal(0, 0.02, (4, frames, 2)), axis=1) + rng.normal(0, 1, (4, 1, 2))
    hd = np.cumsum(rng.normal(0, 0.05, (4, frames)), axis=1)
    return xz, hd


def test_observation_ignores_where_the_cluster_is_and_how_it_is_turned():
    xz, hd = _cluster()
    base = features.cluster_observation(xz, hd, 30.0, 1, [1, 0])
    a = 0.7
    rot = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
    # Rotating x/z positions by R turns headings (angle from +Z towards +X) by +a.
    moved = features.cluster_observation(xz @ rot.T + np.array([5.0, -3.0]), hd + a, 30.0, 1,
                                         [1, 0])
    np.testing.assert_allclose(moved, base, atol=1e-9)
    assert base.shape == (features.observation_size(),)
    other = features.cluster_observation(xz, hd, 30.0, 2, [1, 0])
    assert not np.allclose(other, base)  # the current pairing is part of the state


def test_acceleration_change_by_hand():
    # One character, one joint moving with constant acceleration then another: the change
    # of the mean acceleration across the boundary is known exactly.
    t = np.arange(12, dtype=float)
    pos = np.zeros((1, 12, 22, 3))
    a1, a2 = 0.001, 0.004  # m/frame^2 before / after frame 6
    x = np.where(t < 6, 0.5 * a1 * t ** 2, 0.5 * a1 * 36 + a1 * 6 * (t - 6) +
                 0.5 * a2 * (t - 6) ** 2)
    pos[0, :, :, 0] = x[:, None]
    change = features.transition_acceleration_change(pos, 6, 30.0, half_window=5)
    # Frames 1..5 have a1; frame 6 straddles (a_6 = x7 - 2 x6 + x5); 7..10 have a2.
    acc = (x[2:] - 2 * x[1:-1] + x[:-2])[:10]
    want = ((acc[:5].mean() - acc[5:].mean()) * 900.0) ** 2
    assert change == pytest.approx(want)
    assert features.smooth_reward(0.0, 6.0) == 1.0
    assert features.smooth_reward(36.0, 6.0) == pytest.approx(np.exp(-1.0))


def test_planner_files_round_trip_and_are_checked(tmp_path):
    cfg = PlannerConfig(hidden=(8,))
    n = features.observation_size(cfg.obs_frames, cfg.memory)
    rng = np.random.default_rng(0)
    actor = MlpActor([rng.normal(size=(8, n)), rng.normal(size=(3, 8))],
                     [rng.normal(size=8), rng.normal(size=3)])
    stem = save_planner(actor, cfg, tmp_path / 'p')
    loaded = load_planner(stem)
    obs = rng.normal(size=(5, n)).astype(np.float32)
    np.testing.assert_array_equal(loaded.actor.act(obs), actor.act(obs))
    doc = json.loads(stem.with_suffix('.json').read_text())
    doc['planner']['hidden'] = [16]
    stem.with_suffix('.json').write_text(json.dumps(doc))
    with pytest.raises(PlannerLoadError, match='shapes'):
        load_planner(stem)
    with pytest.raises(PlannerLoadError, match='cannot read'):
        load_planner(tmp_path / 'missing')


def test_a_cluster_with_a_character_that_just_joined_keeps_its_pairing(shipped_bundle):
    # The character has no motion before the next step generates its first window: the
    # learned plan leaves its cluster out (it keeps its pairing, as the planner node does)
    # instead of failing on its missing motion (mcis eval paper's adding-characters row).
    from mcis_ros.core.interaction.factory import build_scene, make_policy
    scene = build_scene(steps=2, seed=0)
    plan = make_policy('learned', 0)
    scene.reset(4)
    scene.step(plan(scene))
    joined = scene.add_character()
    assert scene.pending_ids
    decided = plan(scene)
    waiting = {k for k, members in scene.clusters.items() if joined in members}
    assert waiting and not waiting & set(decided)
    assert set(decided) == set(scene.clusters) - waiting
    scene.step(decided)
    assert not scene.pending_ids and set(plan(scene)) == set(scene.clusters)
