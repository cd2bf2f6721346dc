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

"""The clustering node over real DDS: every snapshot is answered with plan_rebalance's plan."""

import dataclasses
import json

from mcis_ros.core.config import SceneConfig
from mcis_ros.core.interaction.balance import (
    CharacterState, plan_rebalance, RebalancePlan, SceneSnapshot)
from mcis_ros.ros import qos, topics
import pytest
from std_msgs.msg import String

pytestmark = pytest.mark.ros

TIMEOUT_S = 10.0


def six_real(clip: int) -> SceneSnapshot:
    """Return a snapshot of six real characters in three groups on a line (no clusters)."""
    chars = {f'c{i}': CharacterState(False, i, (1.5 * i, 0.3 * (i % 2)), 0.1 * i)
             for i in range(6)}
    return SceneSnapshot(clip, chars, [('c0', 'c1'), ('c2', 'c3'), ('c4', 'c5')], {}, 0)


def applied(snap: SceneSnapshot, plan: RebalancePlan) -> SceneSnapshot:
    """Return the snapshot of the next clip after ``plan`` (spawned characters added)."""
    chars = {c: s for c, s in snap.characters.items() if c not in plan.drop}
    rank = max(s.rank for s in chars.values()) + 1
    for group, (x, z, heading) in plan.spawn:
        for c in group:
            chars[c] = CharacterState(True, rank, (x, z), heading)
            rank += 1
    return SceneSnapshot(plan.clip + 1, chars, list(plan.groups), dict(plan.clusters),
                         plan.next_cluster_id)


def test_answers_snapshots_with_the_plan(start_node, probe):
    cfg = dataclasses.replace(SceneConfig(), spawn_distance_m=3.0, cluster_hysteresis_m=0.5)
    node = start_node('clustering', {'scene.spawn_distance_m': 3.0,
                                     'scene.cluster_hysteresis_m': 0.5})
    plans = probe.collect(String, topics.CLUSTERS, qos.latched())
    diags = probe.watch_diagnostics()
    pub = probe.node.create_publisher(String, topics.SCENE_STATE, qos.events())
    assert probe.spin_until(lambda: pub.get_subscription_count() >= 1, TIMEOUT_S), node.output()

    # Malformed messages first: not JSON, then groups that do not partition the characters.
    first = six_real(4)
    broken = json.loads(first.to_json())
    broken['groups'] = [['c0', 'c1'], ['c2', 'c3']]
    pub.publish(String(data='{not json'))
    pub.publish(String(data=json.dumps(broken)))
    pub.publish(String(data=first.to_json()))
    assert probe.spin_until(lambda: len(plans) >= 1, TIMEOUT_S), node.output()
    expected = plan_rebalance(first, cfg)
    assert plans[0].data == expected.to_json()
    # Six real characters: a virtual group is spawned and two clusters of four form.
    assert len(expected.spawn) == 1 and len(expected.clusters) == 2
    assert sorted(c for m in expected.clusters.values() for c in m) == \
        sorted(list(first.characters) + list(expected.spawn[0][0]))

    # The next clip (the scene after the plan): the same clusters, nothing spawned.
    second = applied(first, expected)
    pub.publish(String(data=second.to_json()))
    assert probe.spin_until(lambda: len(plans) >= 2, TIMEOUT_S), node.output()
    expected2 = plan_rebalance(second, cfg)
    assert plans[1].data == expected2.to_json()
    assert RebalancePlan.from_json(plans[1].data).clip == 5
    assert expected2.spawn == [] and expected2.clusters == expected.clusters

    assert probe.spin_until(lambda: diags.get('mcis: clustering', {}).get('plans') == '2',
                            TIMEOUT_S)
    d = diags['mcis: clustering']
    assert (d['bad_messages'], d['clusters'], d['characters'], d['virtual'], d['clip']) == \
        ('2', '2', '8', '2', '5')
    assert float(d['last_compute_ms']) > 0.0
    assert node.stop() == 0


def test_restart_is_stateless(start_node, probe):
    """A fresh node answers the same snapshot identically; late joiners get the latched plan."""
    snap = applied(six_real(7), plan_rebalance(six_real(7), SceneConfig()))
    expected = plan_rebalance(snap, SceneConfig()).to_json()
    pub = probe.node.create_publisher(String, topics.SCENE_STATE, qos.events())
    for _ in range(2):
        node = start_node('clustering')
        assert probe.spin_until(lambda: pub.get_subscription_count() >= 1, TIMEOUT_S)
        pub.publish(String(data=snap.to_json()))
        late = probe.collect(String, topics.CLUSTERS, qos.latched())
        assert probe.spin_until(lambda: len(late) >= 1, TIMEOUT_S), node.output()
        assert late[-1].data == expected
        assert node.stop() == 0
        assert probe.spin_until(lambda: pub.get_subscription_count() == 0, TIMEOUT_S)
