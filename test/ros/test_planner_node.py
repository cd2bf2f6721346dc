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
The planner node over real DDS: plans and clip roots in, one decision message per plan out.

Clips are hand-made from the shipped salsa data: data positions -> 69 joint values
(``urdf.positions_to_joint_positions``) -> root poses -> one ``clip_roots`` message
(``roots.clip_roots_bytes``, as the stream process publishes it) of 30 frames per clip.
"""

import dataclasses
import json

from mcis_ros.core import paths
from mcis_ros.core.config import PlannerConfig, SceneConfig
from mcis_ros.core.interaction.balance import (
    CharacterState, plan_rebalance, RebalancePlan, SceneSnapshot)
from mcis_ros.core.interaction.clustering import pairing_index
from mcis_ros.core.motion.dataset import load_motion_set
from mcis_ros.core.motion.urdf import pelvis_track, positions_to_joint_positions
from mcis_ros.core.planner import features
from mcis_ros.core.planner.policy import load_planner, MlpActor, save_planner
from mcis_ros.ros import conversions as conv
from mcis_ros.ros import qos, topics
from mcis_ros.ros.roots import clip_roots_bytes, clip_roots_message, root_poses
import numpy as np
import pytest
from std_msgs.msg import String
from trajectory_msgs.msg import MultiDOFJointTrajectory

pytestmark = pytest.mark.ros

TIMEOUT_S = 10.0
FPS = 30.0
CLIP = 30
PLANNER = '/mcis/planner'


@pytest.fixture(scope='module')
def clips():
    """Return ``clip(character index, clip number) -> (30, 69)`` joint values from data."""
    take = next(t for t in load_motion_set(paths.find(paths.DEFAULT_DATA)).takes
                if t.name == '60_02+61_02')
    cache = {}

    def clip(i: int, k: int) -> np.ndarray:
        if (i, k) not in cache:
            p, start = i % 2, 40 * (i // 2) + 15 * k
            cache[i, k] = positions_to_joint_positions(take.skeletons[p],
                                                       take.positions[p, start:start + CLIP])
        return cache[i, k]
    return clip


def first_plan(clip: int = 5) -> RebalancePlan:
    """Return the plan of six real characters: two clusters, one with a spawned virtual group."""
    chars = {f'c{i}': CharacterState(False, i, (1.5 * i, 0.3 * (i % 2)), 0.0) for i in range(6)}
    snap = SceneSnapshot(clip, chars, [('c0', 'c1'), ('c2', 'c3'), ('c4', 'c5')], {}, 0)
    plan = plan_rebalance(snap, SceneConfig())
    assert len(plan.clusters) == 2 and len(plan.spawn) == 1
    return plan


class Feeder:
    """
    Publish plans and clip roots from the probe, as synthesis, its stream and clustering would.

    The first plan comes before any clip (as in the live loop, it goes undecided): ``prime``
    publishes a plan and waits for its (empty) decisions.
    """

    def __init__(self, probe, clips):
        self.probe = probe
        self.clips = clips
        self.plan_pub = probe.node.create_publisher(String, topics.CLUSTERS, qos.latched())
        self.roots_pub = probe.node.create_publisher(MultiDOFJointTrajectory, topics.CLIP_ROOTS,
                                                     qos.events(2))
        self.decisions = probe.collect(String, topics.DECISIONS, qos.events())
        self.virtual = set()

    def plan(self, plan: RebalancePlan) -> None:
        self.virtual |= {c for g, _ in plan.spawn for c in g}
        self.plan_pub.publish(String(data=plan.to_json()))

    def prime(self, plan: RebalancePlan) -> None:
        """Publish ``plan``; wait until it timed out undecided (its members hold no new clip)."""
        self.plan(plan)
        assert self.decision(plan.clip)['decisions'] == {}

    def publish(self, data) -> None:
        """Publish one clip_roots message (bytes or a message) once the planner is matched."""
        assert self.probe.spin_until(lambda: self.roots_pub.get_subscription_count() >= 1,
                                     TIMEOUT_S)
        self.roots_pub.publish(data)
        self.probe.spin_for(0.2)

    def trajectories(self, members, k: int, stamp_ns: int) -> None:
        """Publish clip ``k`` of ``members`` in one clip_roots message, let it land."""
        poses = np.stack([root_poses(self.clips(data_index(c), k)) for c in members])
        self.publish(clip_roots_bytes(list(members), poses, stamp_ns, FPS, 'world'))

    def decision(self, clip: int, timeout: float = TIMEOUT_S) -> dict:
        """Return the (only) decisions message for ``clip``."""
        def mine():
            return [json.loads(m.data) for m in self.decisions
                    if json.loads(m.data)['clip'] == clip]
        assert self.probe.spin_until(lambda: mine(), timeout), f'no decisions for clip {clip}'
        self.probe.spin_for(0.3)
        found = mine()
        assert len(found) == 1, found
        return found[0]


def data_index(cid: str) -> int:
    """Return which data clip a character plays: c<i> -> i, virtual_<n>_<j> -> 6 + j."""
    return int(cid[1:]) if cid.startswith('c') else 6 + int(cid.rsplit('_', 1)[1])


def members_of(plan: RebalancePlan):
    return sorted({c for m in plan.clusters.values() for c in m})


def next_clip(plan: RebalancePlan) -> RebalancePlan:
    """Return the plan of the next clip with the same groups and clusters."""
    return dataclasses.replace(plan, clip=plan.clip + 1, spawn=[], drop=[])


def test_random_policy_follows_cluster_membership(start_node, probe, clips):
    node = start_node('planner', {'policy': 'random', 'seed': 3})
    feed = Feeder(probe, clips)
    diags = probe.watch_diagnostics()
    plan = first_plan(4)
    virtual = sorted(c for g, _ in plan.spawn for c in g)
    feed.prime(plan)
    # One subscription for every member's clips, real or virtual: none per character.
    assert probe.subscribers(topics.CLIP_ROOTS) == [PLANNER]
    assert all(probe.subscribers(topics.character(c, 'trajectory', c in virtual)) == []
               for c in members_of(plan))

    t1 = 10 ** 18
    feed.trajectories(members_of(plan), 0, t1)
    feed.plan(next_clip(plan))
    got = feed.decision(5)
    assert got['policy'] == 'random'
    assert set(got['decisions']) == {str(k) for k in plan.clusters}
    assert all(v in (0, 1, 2) for v in got['decisions'].values())

    # c4, c5 leave the scene and the virtual group is dropped: one cluster of c0..c3 remains.
    # A malformed plan and a malformed clip_roots message on the way are ignored and counted.
    feed.plan_pub.publish(String(data='{"clip": 6, "groups": 7}'))
    # (depth 1: wait until it is taken, or the next plan may replace it in the queue)
    assert probe.spin_until(
        lambda: diags.get('mcis: planner', {}).get('bad_messages') == '1', 3.0)
    second = RebalancePlan(6, [('c0', 'c1'), ('c2', 'c3')], drop=virtual,
                           clusters={1: ('c0', 'c1', 'c2', 'c3')}, next_cluster_id=2)
    feed.prime(second)  # c0..c3 hold only clip 0, already used for clip 5
    bad = np.stack([root_poses(clips(i, 1)) for i in range(4)])
    bad[2, 7, 0] = np.nan
    feed.publish(clip_roots_message(['c0', 'c1', 'c2', 'c3'], bad, t1 + 10 ** 9, FPS, 'world'))
    feed.trajectories(members_of(second), 1, t1 + 10 ** 9)
    feed.plan(next_clip(second))
    assert set(feed.decision(7)['decisions']) == {'1'}

    # A member's clip missing: after the short wait, the decisions come without that cluster.
    feed.trajectories(['c0', 'c1', 'c2'], 2, t1 + 2 * 10 ** 9)
    feed.plan(next_clip(next_clip(second)))
    assert feed.decision(8)['decisions'] == {}
    assert probe.spin_until(lambda: diags.get('mcis: planner', {}).get('clip') == '8', 3.0)
    d = diags['mcis: planner']
    assert (d['plans'], d['published'], d['decisions'], d['timeouts']) == ('5', '5', '3', '3')
    assert (d['missing_last'], d['missing_members']) == ('1', str(8 + 4 + 1))
    assert d['bad_messages'] == '2'
    assert d['dropped: clip_roots: root poses must be finite'] == '1', d
    assert node.stop() == 0
    # Teardown is complete: no subscription of the planner is left in the graph.
    assert probe.spin_until(
        lambda: probe.node.count_subscribers(f'/mcis/{topics.CLIP_ROOTS}') == 0, TIMEOUT_S)


def test_keep_policy_keeps_the_current_pairing(start_node, probe, clips):
    node = start_node('planner', {'policy': 'keep'})
    feed = Feeder(probe, clips)
    plan = first_plan(4)
    feed.prime(plan)
    feed.trajectories(members_of(plan), 0, 10 ** 18)
    feed.plan(next_clip(plan))
    got = feed.decision(5)
    assert got == {'clip': 5, 'policy': 'keep',
                   'decisions': {str(k): pairing_index(m, plan.groups)
                                 for k, m in plan.clusters.items()}}
    assert node.stop() == 0


def test_a_plan_from_far_ahead_does_not_leave_the_planner_deaf(start_node, probe, clips):
    """Issue 15: one plan with clip 1e9 made every later plan stale until a restart."""
    node = start_node('planner', {'policy': 'keep'})
    diags = probe.watch_diagnostics()
    feed = Feeder(probe, clips)
    plan = first_plan(4)
    feed.prime(plan)
    feed.plan(dataclasses.replace(plan, clip=10 ** 9, spawn=[], drop=[]))
    feed.trajectories(members_of(plan), 0, 10 ** 18)
    feed.plan(next_clip(plan))  # far behind the spoofed one: taken, and decided
    assert feed.decision(5)['decisions'] == {str(k): pairing_index(m, plan.groups)
                                             for k, m in plan.clusters.items()}
    # A plan a few clips behind the current one is still stale.
    feed.plan(dataclasses.replace(plan, clip=3, spawn=[], drop=[]))
    assert probe.spin_until(lambda: diags.get('mcis: planner', {}).get('stale_plans') == '1',
                            TIMEOUT_S), diags
    # With a scene state at clip 6, a plan far ahead of it is refused and counted.
    states = probe.node.create_publisher(String, topics.SCENE_STATE, qos.events())
    assert probe.spin_until(lambda: states.get_subscription_count() >= 1, TIMEOUT_S)
    snap = SceneSnapshot(6, {c: CharacterState(c in feed.virtual, i, (float(i), 0.0))
                             for i, c in enumerate(members_of(plan))}, list(plan.groups),
                         dict(plan.clusters), plan.next_cluster_id)
    states.publish(String(data=snap.to_json()))
    assert probe.spin_until(lambda: diags.get('mcis: planner', {}).get('scene_clip') == '6',
                            TIMEOUT_S), diags
    feed.plan(dataclasses.replace(plan, clip=10 ** 9, spawn=[], drop=[]))
    key = 'dropped: clusters: clip far ahead of the scene state'
    assert probe.spin_until(lambda: diags.get('mcis: planner', {}).get(key) == '1',
                            TIMEOUT_S), diags
    assert node.stop() == 0


def test_learned_policy_decides_as_the_planner(start_node, probe, clips, tmp_path):
    cfg = PlannerConfig()
    rng = np.random.default_rng(0)
    dims = [features.observation_size(cfg.obs_frames, cfg.memory), *cfg.hidden, 3]
    actor = MlpActor([rng.normal(0, 1.0, (dims[i + 1], dims[i])) for i in range(len(dims) - 1)],
                     [rng.normal(0, 0.5, dims[i + 1]) for i in range(len(dims) - 1)])
    stem = save_planner(actor, cfg, tmp_path / 'planner')
    node = start_node('planner', {'policy': 'learned', 'planner': str(stem)})
    feed = Feeder(probe, clips)
    diags = probe.watch_diagnostics()
    plan = first_plan(4)
    feed.prime(plan)
    reference = load_planner(stem)
    # as the points' time_from_start say (their mean step)
    fps = conv.NS_PER_S * (CLIP - 1) / round((CLIP - 1) * conv.NS_PER_S / FPS)
    for k in range(2):  # the second clip's observation includes the first decision
        feed.trajectories(members_of(plan), k, 10 ** 18 + k * 10 ** 9)
        feed.plan(dataclasses.replace(plan, clip=5 + k, spawn=[]))
        got = feed.decision(5 + k)
        expected = {}
        for cluster, members in plan.clusters.items():
            xz, hd = zip(*(pelvis_track(clips(data_index(c), k)) for c in members))
            expected[str(cluster)] = reference.decide(
                frozenset(members), np.stack(xz), np.stack(hd), fps,
                pairing_index(members, plan.groups))
        assert got == {'clip': 5 + k, 'policy': 'learned', 'decisions': expected}
    assert probe.spin_until(lambda: diags.get('mcis: planner', {}).get('decisions') == '4',
                            3.0)
    assert float(diags['mcis: planner']['act_ms_max']) > 0.0
    assert node.stop() == 0


def test_learned_policy_without_planner_fails_at_start(start_node, tmp_path):
    node = start_node('planner', {'policy': 'learned', 'planner': str(tmp_path / 'none')})
    assert node.wait(timeout=TIMEOUT_S) == 2


def test_shipped_planners_are_chosen_by_name(start_node, probe):
    node = start_node('planner', {'policy': 'learned', 'planner': 'default'})
    assert probe.spin_until(lambda: probe.has_node('planner'), TIMEOUT_S), node.output()
    assert node.stop() == 0
    missing = start_node('planner', {'policy': 'learned', 'planner': 'no_such_planner'})
    assert missing.wait(timeout=TIMEOUT_S) == 2
    assert "no shipped planner named 'no_such_planner'" in missing.output()
    assert 'default' in missing.output()
