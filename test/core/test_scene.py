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


"""The interaction space with the shipped model: continuity, guidance, join/leave, errors."""

import dataclasses
import re

from mcis_ros.core import metrics
from mcis_ros.core.config import GuidanceConfig, SceneConfig
from mcis_ros.core.evaluation import scene_metrics
from mcis_ros.core.interaction.balance import plan_rebalance
from mcis_ros.core.interaction.guidance import InteractionGuidance
from mcis_ros.core.interaction.scene import (
    InteractionScene, plan_keep, plan_random, SceneError)
from mcis_ros.core.interaction.social import neighbours
from mcis_ros.core.motion.representation import feature_positions, heading_of, Normalizer
from mcis_ros.core.motion.urdf import pelvis_track, positions_to_joint_positions
from mcis_ros.core.sampler.clips import PairClipSampler
import numpy as np
import pytest

STEPS = 4  # cheap sampler settings for tests; the same code path as the default

# A generated frame may move a joint at most this far from the character's own last frame
# (the prefix is inpainted, so the model continues it). Data: the 99.9th percentile of the
# per-frame joint displacement of the salsa set is 0.12 m (fast hand motion).
MAX_BOUNDARY_JUMP_M = 0.25


@pytest.fixture(scope='module')
def sampler(shipped_bundle):
    return PairClipSampler(shipped_bundle, steps=STEPS)


def _scene(sampler, seed=0, **cfg):
    return InteractionScene(sampler, dataclasses.replace(SceneConfig(), **cfg), seed=seed)


def _check_invariants(scene):
    ids = list(scene.characters)
    assert len(ids) == len(set(ids))
    grouped = [c for g in scene.groups for c in g]
    assert sorted(grouped) == sorted(ids), 'every character in exactly one group'
    clustered = [c for m in scene.clusters.values() for c in m]
    assert sorted(clustered) == sorted(ids), 'every character in exactly one cluster'
    assert all(len(m) == 4 for m in scene.clusters.values())
    for k in scene.clusters:
        assert scene.current_pairing(k) in (0, 1, 2)


def test_each_character_continues_its_own_prefix(sampler):
    scene = _scene(sampler, seed=1)
    scene.reset(8)
    rng = np.random.default_rng(0)
    for _ in range(3):
        last = {c: feature_positions(ch.history[-1]) for c, ch in scene.characters.items()}
        result = scene.step(plan_random(scene, rng))
        jumps = [np.linalg.norm(result.positions[c][0] - last[c], axis=-1).max()
                 for c in last if c in result.positions]
        assert max(jumps) < MAX_BOUNDARY_JUMP_M, max(jumps)
        assert all(np.isfinite(p).all() for p in result.positions.values())
        _check_invariants(scene)


def test_regrouping_keeps_each_character_continuous(sampler):
    scene = _scene(sampler, seed=2)
    scene.reset(4)
    k = next(iter(scene.clusters))
    other = (scene.current_pairing(k) + 1) % 3
    last = {c: feature_positions(ch.history[-1]) for c, ch in scene.characters.items()}
    result = scene.step({k: other})
    assert sorted(result.regrouped) == sorted(scene.characters)  # all four changed partner
    for c, p in result.positions.items():
        assert np.linalg.norm(p[0] - last[c], axis=-1).max() < MAX_BOUNDARY_JUMP_M


def _tight_layout_mean(sampler, guidance: GuidanceConfig, metric,
                       cluster_spacing_m=1.6, group_offset_m=0.4) -> float:
    """Mean of ``metric(sequence)`` over seeds 0-2: 8 characters, tight layout, 4 clips kept."""
    values = []
    for seed in range(3):
        scene = _scene(sampler, seed=seed, cluster_spacing_m=cluster_spacing_m,
                       group_offset_m=group_offset_m, guidance=guidance)
        scene.reset(8)
        for _ in range(4):
            scene.step(plan_keep(scene))
        values.append(metric(scene.to_sequence()))
    return float(np.mean(values))


def _penetration(seq) -> float:
    return scene_metrics(seq)['penetration_rate']


def test_guidance_lowers_penetration(sampler):
    """Tighter layout, 8 characters, seeds 0-2: guidance must cut penetration by a third."""
    # Clusters 1.2 m apart, groups 0.6 m: unguided groups meet in every seed (penetration
    # 0.02, 0.002, 0.01; guided 0). At 1.6 / 0.8 m one seed met in a few frames only (0.005)
    # before rigid decoding and none after it, which left nothing to cut.
    rates = {guided: _tight_layout_mean(sampler, GuidanceConfig(enabled=guided), _penetration,
                                        cluster_spacing_m=1.2, group_offset_m=0.3)
             for guided in (True, False)}
    assert rates[True] < 0.67 * rates[False], rates


def test_join_and_leave_keep_ids_consistent(sampler):
    scene = _scene(sampler, seed=3)
    scene.reset(4)
    added = [scene.add_character() for _ in range(3)]
    assert len(set(added)) == 3 and len(scene.real_ids) == 7
    assert len(scene.virtual_ids) == 1
    _check_invariants(scene)
    scene.step()
    scene.remove_character(added[0])
    scene.remove_character('c1')
    assert len(scene.real_ids) == 5 and added[0] not in scene.characters
    _check_invariants(scene)
    scene.step()
    new = scene.add_character('guest', pose=(3.0, -2.0, 1.0))
    assert new == 'guest' and len(scene.real_ids) == 6
    _check_invariants(scene)
    result = scene.step()
    assert set(scene.real_ids) <= set(result.positions)
    seq = scene.to_sequence()
    assert 'guest' in seq.character_ids and np.isfinite(seq.positions).all()


# Seeds whose spawned characters turn fast as they join (up to 0.14 rad a frame at the join;
# before the fix their first frames faced 2.2 to 2.6 rad away from the requested yaw). The
# spawned window's own last frame is up to 0.22 rad off (seed 4), and the guidance of the
# next clip (smoothing across the boundary, the partners' collision term) moves the first
# streamed frame by a few hundredths more: 0.25 rad, a tenth of the bug.
@pytest.mark.parametrize('seed, yaw', [(0, 1.571), (4, -2.6), (7, 0.5)])
def test_a_spawn_pose_places_and_turns_the_newcomer(sampler, seed, yaw):
    scene = _scene(sampler, seed=seed)
    scene.reset(2)
    scene.add_character('guest', pose=(3.0, -2.0, yaw))
    assert scene.pending_ids == ['guest', scene.partner_of('guest')]
    assert scene.spawn_pending() == ['guest', scene.partner_of('guest')]  # as step does first
    last = feature_positions(scene.characters['guest'].history[-1])  # what it continues
    np.testing.assert_allclose(last[0, [0, 2]], (3.0, -2.0), atol=1e-6)
    first = scene.step().positions['guest'][0]  # the newcomer's first streamed frame
    assert np.linalg.norm(first[0, [0, 2]] - (3.0, -2.0)) < MAX_BOUNDARY_JUMP_M
    # Heading from the hips, as the scene measures it and as the joint states carry it.
    _, track = pelvis_track(positions_to_joint_positions(
        scene.characters['guest'].skeleton, first[None]))
    for heading in (float(heading_of(first)), float(track[0])):
        assert abs(np.angle(np.exp(1j * (heading - yaw)))) < 0.25, (heading, yaw)


def _count_first_clips(scene, monkeypatch):
    """Record (pairs, steps) of every first clip the scene's sampler generates."""
    calls = []
    first_clip = scene.sampler.first_clip

    def spy(frame, generator, guidance=None, steps=None):
        calls.append((frame.origin_m.shape[0], steps))
        return first_clip(frame, generator, guidance, steps)
    monkeypatch.setattr(scene.sampler, 'first_clip', spy)
    return calls


def test_a_join_generates_nothing_and_the_next_step_spawns_all_at_once(sampler, monkeypatch):
    """Issue 15: a join with a pose generated its first clip in the service call."""
    scene = _scene(sampler, seed=2)
    scene.reset(4)
    calls = _count_first_clips(scene, monkeypatch)
    assert scene.add_character('guest', pose=(3.0, -2.0, 1.0)) == 'guest'
    assert scene.add_character('host', pose=(-3.0, 2.0, 0.0)) == 'host'
    assert scene.add_character() in scene.real_ids  # takes over a pending virtual one
    assert calls == []  # nothing generated while joining
    assert {'guest', 'host'} <= set(scene.pending_ids)
    assert len(scene.real_ids) == 7
    _check_invariants(scene)
    snap = scene.snapshot()  # what clustering and the planner get: the spawn pose
    assert snap.characters['guest'].pelvis_xz == (3.0, -2.0)
    assert snap.characters['guest'].heading == 1.0
    with pytest.raises(SceneError, match="duplicate id: 'guest' already exists"):
        scene.add_character('guest')
    with pytest.raises(SceneError, match='no motion until the next clip'):
        scene.recent_positions('guest', 2)
    pending = scene.pending_ids
    result = scene.step(steps=3)
    # every pending pair in one first clip, at the clip's own step count
    assert calls == [(len(pending) // 2, 3)] and result.steps == 3
    assert scene.pending_ids == []
    assert set(scene.real_ids) <= set(result.positions)
    assert all(np.isfinite(p).all() for p in result.positions.values())
    first = result.positions['guest'][0]
    assert np.linalg.norm(first[0, [0, 2]] - (3.0, -2.0)) < MAX_BOUNDARY_JUMP_M
    _check_invariants(scene)


def test_a_pending_join_can_leave_before_its_first_clip(sampler, monkeypatch):
    scene = _scene(sampler, seed=5)
    scene.reset(4)
    calls = _count_first_clips(scene, monkeypatch)
    scene.add_character('guest', pose=(2.0, 2.0, 0.0))
    scene.remove_character('guest')
    assert 'guest' not in scene.characters and len(scene.real_ids) == 4
    with pytest.raises(SceneError, match='unknown id'):
        scene.remove_character('guest')
    assert scene.add_character('guest', pose=(2.0, 2.0, 0.0)) == 'guest'  # the id is free
    _check_invariants(scene)
    result = scene.step()
    assert len(calls) <= 1 and scene.pending_ids == []
    assert 'guest' in result.positions
    _check_invariants(scene)


def test_a_plan_that_drops_a_pending_pair_generates_nothing_for_it(sampler, monkeypatch):
    scene = _scene(sampler, seed=1)
    scene.reset(4)
    calls = _count_first_clips(scene, monkeypatch)
    scene.add_character('guest', pose=(2.0, 2.0, 0.0))
    scene.remove_character('guest')  # now a pending virtual pair, or dropped already
    plan = plan_rebalance(scene.snapshot(), scene.cfg)
    scene.apply_rebalance(plan)
    scene.step()
    # the scene is back at 4 real characters in one cluster: no virtual pair kept
    assert len(scene.characters) == 4 and calls == []


def test_bad_requests_raise_and_change_nothing(sampler):
    scene = _scene(sampler, seed=4, max_characters=5)
    scene.reset(4)

    def state():
        return (sorted(scene.characters), list(scene.groups), dict(scene.clusters))

    before = state()
    with pytest.raises(SceneError, match='unknown id'):
        scene.remove_character('nobody')
    with pytest.raises(SceneError, match='duplicate'):
        scene.add_character('c0')
    with pytest.raises(SceneError, match='finite'):
        scene.add_character(pose=(float('nan'), 0.0, 0.0))
    with pytest.raises(SceneError, match='three'):
        scene.add_character(pose=(1.0, 2.0))
    assert state() == before
    scene.add_character()  # 5 real characters, 3 virtual ones fill the second cluster
    assert len(scene.real_ids) == 5 and len(scene.virtual_ids) == 3
    before = state()
    with pytest.raises(SceneError, match='virtual'):
        scene.remove_character(scene.virtual_ids[0])
    with pytest.raises(SceneError, match='full'):
        scene.add_character()
    with pytest.raises(SceneError, match='pairing'):
        scene.step({next(iter(scene.clusters)): 7})
    assert state() == before


def test_ids_and_spawn_poses_are_checked_before_the_scene_changes(sampler):
    """Issue 15: ids that make no ROS topic name, and a pose at 1e308 m, stopped the worker."""
    scene = _scene(sampler, seed=6)
    scene.reset(6)  # three groups: a virtual group fills the second cluster

    def state():
        return (sorted(scene.characters), list(scene.groups), dict(scene.clusters))

    before = state()
    for cid, reason in (('7', "id '7' must start with a letter"),
                        ('a-b', 'only ASCII letters, digits and underscores'),
                        ('\u00e9', 'only ASCII letters'), ('{x}', 'only ASCII letters'),
                        ('x' * 300, 'id must be at most 64 characters, got 300'),
                        (7, 'id must be a string, got integer 7'),
                        ('a__b', 'repeated or trailing underscore')):
        with pytest.raises(SceneError, match=re.escape(reason)):
            scene.add_character(cid)
    virtual = scene.virtual_ids[0]
    with pytest.raises(SceneError, match=f"duplicate id: '{virtual}' already exists "
                                         r'\(a virtual character\)'):
        scene.add_character(virtual)
    for pose, distance in (((1e308, 0.0, 0.0), '1e\\+308'), ((60.0, 80.1, 0.0), '100.1')):
        with pytest.raises(SceneError, match=f'spawn pose is {distance} m from the origin, '
                                             'beyond spawn_radius_m = 100 m'):
            scene.add_character('far', pose=pose)
    with pytest.raises(SceneError, match='three finite numbers'):
        scene.add_character('far', pose=('x', 0.0, 0.0))
    assert state() == before
    with pytest.raises(SceneError, match='must start with a letter'):
        _scene(sampler).reset(2, ids=['c0', '1x'])

    # Within the radius: taken, and the next clip is finite.
    assert scene.add_character('near', pose=(60.0, 79.9, 0.5)) == 'near'
    result = scene.step()
    assert 'near' in result.positions
    assert all(np.isfinite(p).all() for p in result.positions.values())
    assert np.hypot(*scene.characters['near'].pelvis_xz) < 101.0


def test_stale_or_inconsistent_plans_are_refused(sampler):
    scene = _scene(sampler, seed=5)
    scene.reset(6)
    plan = plan_rebalance(scene.snapshot(), scene.cfg)
    state = (dict(scene.clusters), list(scene.groups))
    stale = dataclasses.replace(plan, clip=plan.clip + 1)
    with pytest.raises(SceneError, match='clip'):
        scene.apply_rebalance(stale)
    broken = dataclasses.replace(plan, groups=plan.groups[1:])
    with pytest.raises(SceneError, match='exactly once'):
        scene.apply_rebalance(broken)
    assert (dict(scene.clusters), list(scene.groups)) == state
    scene.apply_rebalance(plan)
    _check_invariants(scene)


def test_sequential_and_batched_generation_agree_in_shape(sampler):
    for generation in ('sequential', 'batched'):
        scene = _scene(sampler, seed=6, generation=generation)
        scene.reset(6)
        result = scene.step(plan_keep(scene))
        assert len(result.positions) == 8
        assert all(p.shape == (scene.w, 22, 3) for p in result.positions.values())


def _spy_guidance_steps(scene):
    """Record the step count every guidance call of ``scene`` is scaled for."""
    calls = []
    real = scene.guidance.apply

    def apply(x0, others, valid, free, steps=0, *args, **kwargs):
        calls.append(steps)
        return real(x0, others, valid, free, steps, *args, **kwargs)

    scene.guidance.apply = apply
    return calls


@pytest.mark.parametrize('generation', ['batched', 'sequential'])
def test_the_step_count_is_an_argument_of_the_step(shipped_bundle, generation):
    # The sampler's own count is a default that no step changes; each step says which count
    # it used, and its guidance is scaled for that count, once per denoising step and group.
    sampler = PairClipSampler(shipped_bundle)
    default = shipped_bundle.diffusion_cfg.sample_steps
    assert default != STEPS
    with pytest.raises(AttributeError):
        sampler.steps = STEPS
    scene = _scene(sampler, seed=8, generation=generation)
    calls = _spy_guidance_steps(scene)
    assert scene.reset(4).steps == default
    assert set(calls) == {default}  # the first clip: every step but the first is guided
    groups = len(scene.groups)
    for asked, used in ((STEPS, STEPS), (None, default)):
        calls.clear()
        result = scene.step(plan_keep(scene), steps=asked)
        assert result.steps == used and sampler.steps == default
        assert calls == [used] * used * (1 if generation == 'batched' else groups)
    clip = scene.clip_index
    with pytest.raises(SceneError, match='at least 1'):
        scene.step(plan_keep(scene), steps=0)
    assert scene.clip_index == clip


def test_intergen_layout_overlaps_and_space_does_not(sampler):
    out = {}
    for layout, guided in (('origin', False), ('grid', True)):
        scene = InteractionScene(
            sampler, dataclasses.replace(SceneConfig(),
                                         guidance=GuidanceConfig(enabled=guided)),
            seed=7, layout=layout)
        scene.reset(8)
        for _ in range(2):
            scene.step(plan_keep(scene))
        out[layout] = scene_metrics(scene.to_sequence())
    assert out['origin']['hd'] < 0.5 * out['grid']['hd']
    assert out['origin']['penetration_rate'] > out['grid']['penetration_rate']


def test_set_config_takes_effect_in_the_guidance_too(sampler):
    # A live parameter change (synthesis node -> scene process) must reach the guidance,
    # which is built from the config, not only the scene's own settings.
    scene = InteractionScene(sampler, SceneConfig(), seed=0, record=False)
    off = dataclasses.replace(SceneConfig(), guidance=GuidanceConfig(enabled=False))
    scene.set_config(off)
    assert scene.cfg is off
    assert scene.guidance.cfg.enabled is False


def test_neighbours_leave_out_only_characters_out_of_reach():
    # Groups 0 and 1 close together, group 2 far away (x = 50 m).
    hips = np.array([[[0.0, 0.0], [0.5, 0.0]],
                     [[2.0, 0.0], [2.5, 0.0]],
                     [[50.0, 0.0], [50.5, 0.0]]])
    near = neighbours(hips, radius_m=6.0).numpy()
    assert sorted(near[0][near[0] >= 0]) == [2, 3]     # group 1's characters, not its own
    assert sorted(near[1][near[1] >= 0]) == [0, 1]
    assert (near[2] < 0).all()                          # nobody within reach
    assert near.shape == (3, 2)


def test_neighbourhood_guidance_generates_what_guidance_over_everyone_does(sampler):
    # 16 characters, clusters 2 m apart: the social term acts between groups, and several
    # characters are beyond 2 sqrt(tau) + 4 m of a group; leaving those out must not change
    # a single generated frame.
    runs = {}
    for name, margin, social in (('near', 4.0, 0.15), ('all', 1e4, 0.15), ('off', 4.0, 0.0)):
        guidance = dataclasses.replace(GuidanceConfig(), neighbour_margin_m=margin,
                                       social_scale=social, partner_min_m=0.0)
        scene = _scene(sampler, seed=3, guidance=guidance, cluster_spacing_m=2.0)
        scene.reset(16)
        for _ in range(2):
            scene.step(plan_keep(scene))
        runs[name] = np.stack([scene.characters[c].history for c in sorted(scene.characters)])
    assert np.abs(runs['near'] - runs['off']).max() > 0.05  # the social term matters here
    np.testing.assert_allclose(runs['near'], runs['all'], atol=1e-4)


def _unit_normalizer():
    return Normalizer(np.zeros(262), np.ones(262))


def test_social_step_is_calibrated_to_the_step_count():
    g = InteractionGuidance(GuidanceConfig(social_scale=0.15, calibration_steps=8),
                            _unit_normalizer(), 10)
    assert g.social_step(4) == pytest.approx(0.15 * 2 ** 0.5)
    assert g.social_step(8) == g.social_step(50) == g.social_step(0) == pytest.approx(0.15)
    off = InteractionGuidance(GuidanceConfig(social_scale=0.15, calibration_steps=0),
                              _unit_normalizer(), 10)
    assert off.social_step(2) == pytest.approx(0.15)


def _intrusion(seq) -> float:
    """Return sum over frames and pairs in different groups of max(0, tau - d^2), per frame."""
    groups = metrics.per_frame(metrics.groups_from_partners(seq.partners), seq.clip_starts,
                               seq.num_frames)
    hip = seq.positions[:, :, 0][..., [0, 2]]
    i, j = np.triu_indices(hip.shape[0], 1)
    d2 = ((hip[i] - hip[j]) ** 2).sum(-1)
    return float((np.clip(1.0 - d2, 0.0, None) * (groups[i] != groups[j])).sum() / hip.shape[1])


def test_calibrated_few_step_guidance_keeps_groups_further_apart(sampler):
    """Tight layout at 4 steps (the live floor): calibrated pushes cut the intrusion."""
    # The social term alone: the partner floor (0.5 m by default) pushes partners 0.8 m
    # apart in this layout into the next group, which is not what calibration is about.
    means = {cal: _tight_layout_mean(sampler, GuidanceConfig(calibration_steps=cal,
                                                             partner_min_m=0.0), _intrusion)
             for cal in (8, 0)}
    # measured: 0.28 vs 0.40 (0.38 vs 0.49 with the 0.4 m floor, 0.54 vs 0.62 with 0.5 m)
    assert means[8] < 0.85 * means[0], means


def test_random_plans_change_pairings_at_the_asked_rate(sampler):
    """plan_random(rate=R): a cluster changes with probability R, to the other two alike."""
    scene = _scene(sampler, seed=3)
    scene.reset(16)
    now = {k: scene.current_pairing(k) for k in scene.clusters}
    for rate in (0.0, 0.25, 1.0):
        rng = np.random.default_rng(11)
        draws = [plan_random(scene, rng, rate) for _ in range(1000)]
        changes = [(k, p[k]) for p in draws for k in p if p[k] != now[k]]
        assert len(changes) / (1000 * len(now)) == pytest.approx(rate, abs=0.03), rate
        if rate:
            to_next = sum(p == (now[k] + 1) % 3 for k, p in changes) / len(changes)
            assert to_next == pytest.approx(0.5, abs=0.05), to_next
    with pytest.raises(ValueError, match='regroup rate'):
        plan_random(scene, np.random.default_rng(0), 1.5)


def test_regroup_rate_counts_partner_changes_per_character_and_boundary(sampler):
    """Keep: no partner ever changes (0); rate 1 with four real characters: all, always (1)."""
    rates, split = {}, {}
    for rate in (None, 1.0):
        scene = _scene(sampler, seed=4)
        scene.reset(4)
        rng = np.random.default_rng(5)
        for _ in range(3):
            scene.step(plan_keep(scene) if rate is None else plan_random(scene, rng, rate))
        m = scene_metrics(scene.to_sequence())
        rates[rate] = m['regroup_rate']
        split[rate] = (m['ts'], m['ts_regroup'], m['ts_keep'])
    assert rates == {None: 0.0, 1.0: 1.0}, rates
    # TS splits by what the boundary did: keeping only -> ts_keep is ts and no ts_regroup;
    # re-grouping at every boundary -> the reverse.
    ts, ts_r, ts_k = split[None]
    assert ts_r is None and ts_k == pytest.approx(ts), split
    ts, ts_r, ts_k = split[1.0]
    assert ts_k is None and ts_r == pytest.approx(ts), split
