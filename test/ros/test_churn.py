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
Join/leave churn over real DDS: every request answered, nothing left behind in the graph.

The synthesis, planner and visualizer nodes run (their per-character publishers and
subscriptions are what churn could leak). A burst of join/leave pairs (joins with a spawn pose,
with an id only and with no id, each joined id leaving two joins later) is answered request
by request; joins that stay reach the tracked list and stream, and after every leave the
namespace's topics and each node's publishers and subscriptions are those of before the burst
(graph API, ``mcis_ros.bench.churn.graph_counts``).
"""

from mcis_ros.bench.churn import graph_counts
from mcis_ros.ros import qos, topics
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from test_loop import loop_model
from test_synthesis_node import Client

pytestmark = pytest.mark.ros

PAIRS = 24
NODES = ('synthesis', 'synthesis_stream', 'planner', 'visualizer')


def _tracked(msgs):
    return sorted(msgs[-1].data.split()) if msgs else []


def test_a_burst_of_joins_and_leaves_leaves_the_graph_as_it_was(start_node, probe):
    model = loop_model()
    tracked = probe.collect(String, topics.TRACKED, qos.latched())
    planner = start_node('planner', {'policy': 'random', 'seed': 1})
    visualizer = start_node('visualizer')
    synthesis = start_node('synthesis', {'model': model, 'characters': 4, 'threads': 1,
                                         'scene.max_characters': 16})
    base_ids = ['c0', 'c1', 'c2', 'c3']
    report = lambda: '\n'.join(n.output(1500) for n in (synthesis, planner, visualizer))  # noqa
    assert probe.spin_until(lambda: _tracked(tracked) == base_ids, 90.0), report()

    def graph():
        return graph_counts(probe.node, skip=('probe',))

    def settled():
        g = graph()
        return all(n in g['nodes'] for n in NODES) and \
            g['character_topics'] == len(base_ids) * 3 and g == graph()
    assert probe.spin_until(settled, 30.0), (graph(), report())
    probe.spin_for(2.0)
    base = graph()
    # Per-character endpoints to tear down: the visualizer's subscriptions (the planner has
    # the same few whatever the scene: clip_roots carries every character).
    assert base['nodes']['visualizer']['subscriptions'] >= len(base_ids), base

    add = Client(probe, topics.ADD_CHARACTER)
    remove = Client(probe, topics.REMOVE_CHARACTER)
    joined, answers = [], []
    for k in range(PAIRS):
        params = ({'id': f'churn_{k}', 'x': 3.0 + k % 5, 'y': -2.0, 'yaw': 0.1 * k},
                  {'id': f'churn_{k}'}, {})[k % 3]
        ok, reason = add(**params)
        answers.append((ok, reason))
        assert ok and reason.startswith('id='), (params, reason)
        joined.append(reason[3:])
        if len(joined) > 2:
            cid = joined.pop(0)
            ok, reason = remove(id=cid)
            assert ok and reason == f'id={cid}', reason
    # the two still in the scene stream (tracked list and joint states)...
    states = {cid: [] for cid in joined}
    subs = [probe.node.create_subscription(JointState, topics.character(cid, 'joint_states'),
                                           states[cid].append, qos.stream())
            for cid in joined]
    assert probe.spin_until(lambda: set(joined) <= set(_tracked(tracked)), 30.0), \
        (_tracked(tracked), report())
    assert probe.spin_until(lambda: all(states.values()), 30.0), report()
    for sub in subs:  # the probe's own endpoints would keep these topics in the graph
        probe.node.destroy_subscription(sub)
    for cid in joined:
        ok, reason = remove(id=cid)
        assert ok and reason == f'id={cid}', reason
    # ...and then leave; every other joined id had gone already
    assert probe.spin_until(lambda: _tracked(tracked) == base_ids, 30.0), _tracked(tracked)
    for cid in joined:
        ok, reason = remove(id=cid)
        assert not ok and 'unknown id' in reason, reason
    assert probe.spin_until(lambda: graph() == base, 60.0), (base, graph(), report())
    assert synthesis.running and planner.running and visualizer.running
