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
The whole per-clip loop: the real synthesis node with the clustering and planner nodes.

The model is ``$MCIS_TEST_MODEL`` if set, else the shipped one; without either the test is
skipped. Six real characters make three groups, so the scene holds a virtual group and two
clusters (one with virtual members, followed on ``virtual/<id>/trajectory``).
"""

import json
import os
from pathlib import Path
import time

from mcis_ros.core import paths
from mcis_ros.core.interaction.balance import RebalancePlan
from mcis_ros.core.model.onnx_backend import onnxruntime_available
from mcis_ros.ros import qos, topics
import pytest
from std_msgs.msg import String

pytestmark = pytest.mark.ros

RUN_S = 20.0
WARMUP_CLIPS = 3   # DDS discovery of the new synthesis node's endpoints can take a second
WINDOW_CLIPS = 7


def loop_model() -> str:
    """Return the model stem for the loop test, or skip saying why there is none."""
    env = os.environ.get('MCIS_TEST_MODEL')
    if env:
        if not Path(env).with_suffix('.json').exists() and not Path(env).exists():
            pytest.skip(f'MCIS_TEST_MODEL={env} does not exist')
        return env
    try:
        return str(paths.find(paths.DEFAULT_MODEL))
    except FileNotFoundError as exc:
        pytest.skip(f'no model: set MCIS_TEST_MODEL to a model stem ({exc})')


def synthesis_values(diags) -> dict:
    return diags.get('mcis: synthesis', {})


def test_loop_clusters_decides_and_regroups(start_node, probe):
    model = loop_model()
    plans = probe.collect(String, topics.CLUSTERS, qos.latched())
    decisions = probe.collect(String, topics.DECISIONS, qos.events())
    diags = probe.watch_diagnostics()
    clustering = start_node('clustering')
    planner = start_node('planner', {'policy': 'random', 'seed': 1})
    assert probe.spin_until(lambda: probe.has_node('clustering') and probe.has_node('planner'),
                            15.0), clustering.output() + planner.output()
    # The replies get longer than the live defaults (0.15 s, 0.3 s) to come: this test is
    # about the loop, and a CI machine running other work once took longer twice in 7 clips.
    synthesis = start_node('synthesis', {'model': model, 'characters': 6, 'threads': 1,
                                         'seed': 2, 'cluster_timeout_s': 0.6,
                                         'decision_timeout_s': 0.8})

    def clips():
        return int(synthesis_values(diags).get('clips', 0))

    assert probe.spin_until(lambda: clips() >= WARMUP_CLIPS, 30.0), synthesis.output()
    before = dict(synthesis_values(diags))
    t0 = time.monotonic()
    probe.spin_until(lambda: clips() >= int(before['clips']) + WINDOW_CLIPS, RUN_S)
    after = dict(synthesis_values(diags))
    report = f'{time.monotonic() - t0:.1f} s from {before}\nto {after}\n{synthesis.output(1500)}'
    rounds = int(after['clips']) - int(before['clips'])
    assert after['worker_alive'] == 'True' and rounds >= WINDOW_CLIPS - 1, report

    def grew(key: str) -> int:
        return int(after[key]) - int(before[key])

    # Without a clustering node every round falls back; without a planner every cluster of
    # every clip stays undecided: both took part. How many of their replies came within the
    # timeouts is the host's speed (`mcis bench live` counts them: `undecided`), not asserted.
    assert grew('cluster_fallbacks') < rounds, report
    assert grew('undecided') < 2 * rounds, report
    assert grew('ignored') == 0 and grew('bad_messages') == 0, report
    # model_backend 'auto' (the default): ONNX Runtime where installed
    assert after['model_backend'] == ('onnxruntime' if onnxruntime_available() else 'torch')

    by_clip = {}
    for m in plans:
        plan = RebalancePlan.from_json(m.data)
        by_clip[plan.clip] = plan
    window = [k for k in sorted(by_clip) if k > int(before['clips'])]
    assert len(window) >= WINDOW_CLIPS - 2, sorted(by_clip)
    assert all(len(by_clip[k].clusters) == 2 and len(by_clip[k].groups) == 4 for k in window)
    groups = [frozenset(frozenset(g) for g in by_clip[k].groups) for k in window]
    changes = sum(a != b for a, b in zip(groups, groups[1:]))
    assert changes >= 1, groups  # random pairings regroup the clusters (most clips)
    decided = {json.loads(m.data)['clip'] for m in decisions if json.loads(m.data)['decisions']}
    assert decided & set(window), (sorted(decided), window)
    p = diags['mcis: planner']
    assert p['policy'] == 'random' and p['bad_messages'] == '0', p
    assert float(p['roots_ms_p50']) > 0.0, p  # decided on the stream's clip_roots
    c = diags['mcis: clustering']
    assert (c['clusters'], c['characters'], c['virtual'], c['bad_messages']) == \
        ('2', '8', '2', '0'), c
    for node in (synthesis, planner, clustering):
        assert node.stop(timeout=15.0) == 0, node.output()
