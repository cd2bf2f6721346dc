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

"""``mcis bench churn``: the memory growth measure, and a short run of the real graph."""

import json

from conftest import run_bench
from mcis_ros.bench.churn import _growth, long_growth_met, MEASURERS
import pytest

pytestmark = pytest.mark.ros


def test_growth_is_the_last_minutes_median_over_the_first_minutes():
    series = [(float(t), {'a': 100 + t // 100, 'b': 50, 'gone': None if t > 30 else 10})
              for t in range(20, 520, 10)]
    growth = _growth(series, 20.0, 500.0)
    # first minute (20-70 s): a = 100; last minute (440-500 s): six 104s and a 105
    assert growth['a'] == pytest.approx(0.04)
    assert growth['b'] == 0.0
    assert growth['gone'] is None  # a process that went has no growth, not a made-up one
    json.dumps(growth)


def test_the_long_run_target_holds_the_graph_and_reports_the_measurers():
    graph = {'synthesis': 0.043, 'visualizer': 0.008, 'synthesis/stream': 0.039}
    assert long_growth_met(dict(graph, **dict.fromkeys(MEASURERS, 0.15)))
    assert not long_growth_met(dict(graph, visualizer=0.058))
    assert not long_growth_met(dict(graph, planner=None))  # a node that went: not met
    assert not long_growth_met(dict.fromkeys(MEASURERS, 0.0))  # no graph process: not met


def test_a_short_churn_answers_every_pair_and_leaves_the_graph_as_it_was(ros_domain):
    out = run_bench('churn', '--characters', '4', '--rate', '2', '--duration', '10',
                    '--warmup', '8', '--settle', '10', '--json', timeout=300.0)
    assert out.returncode == 0, out.stderr[-3000:]
    record = json.loads(out.stdout)
    pairs = record['pairs']
    # How many pairs fit in the 10 s depends on the host (each join waits for its answer):
    # at least one of each kind, every one left again.
    assert pairs['joins'] >= 3 and pairs['leaves'] == pairs['joins'], pairs
    assert pairs['sent'] == pairs['answered'] == pairs['taken'], pairs
    assert all(pairs['by_kind'][k]['taken'] > 0 for k in ('join_pose', 'join_id', 'join_new'))
    graph = record['graph']
    assert graph['settled'] == graph['baseline'], graph
    assert graph['baseline']['character_topics'] == 4 * 3, graph
    assert set(record['rss_mib']['baseline']) >= {
        'synthesis', 'clustering', 'planner', 'visualizer', 'synthesis/generation',
        'synthesis/stream', 'probe', 'bench (runner + client)'}, record['rss_mib']
    targets = record['targets_met']
    assert targets['all_answered'] and targets['graph_back'] and targets['restarts'], targets
    assert 'long_rss_growth' not in targets  # a short run has no long-run target
    assert record['machine']['matmul_gflop_per_s_2threads'] > 0
