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
``mcis bench live --json`` end to end: the real graph, the probe, one JSON record on stdout.

A short run of 4 characters: the record has the fields the benchmark promises, with values
that belong to a graph that kept up, and the per-process memory adds up to the total.
"""

import json

from conftest import run_bench
import pytest

REQUIRED = ('characters', 'duration_s', 'realtime_factor', 'underruns', 'clip_compute_ms_p50',
            'clip_compute_ms_p99', 'joint_state_latency_ms_p99', 'cpu_percent', 'rss_mb')


def test_a_short_live_bench_prints_one_complete_record(ros_domain):
    proc = run_bench('live', '--characters', '4', '--duration', '14', '--warmup', '4', '--json')
    assert proc.returncode == 0, proc.stderr[-4000:]
    d = json.loads(proc.stdout)  # stdout carries the record alone
    missing = [k for k in REQUIRED if k not in d]
    assert not missing, missing
    assert d['characters'] == 4 and d['duration_s'] == 14
    assert d['realtime_factor'] > 0, d['realtime_factor']  # its size is the host's
    assert d['machine']['matmul_gflop_per_s_2threads'] > 0  # ... read against its speed
    assert isinstance(d['underruns'], int) and d['underruns'] >= 0
    # the probe timed c0's frames of the ~10 s measured (30 Hz), each a positive latency
    assert d['joint_states_timed'] > 0, d['joint_states_timed']
    assert 0.0 < d['joint_state_latency_ms_p50'] <= d['joint_state_latency_ms_p99']
    assert d['clip_compute_ms_p50'] > 0 and d['cpu_percent'] > 0
    assert d['generation_yields'] >= 0 and d['trajectory_holds'] >= 0
    # memory: every node and the synthesis node's two children, adding up to the total
    nodes = d['rss_mb_by_node']
    assert {'clustering', 'planner', 'synthesis', 'synthesis/generation', 'synthesis/stream',
            'visualizer'} <= set(nodes), sorted(nodes)
    assert all(len(v) == 3 and min(v) > 10.0 for v in nodes.values()), nodes
    first = sum(v[0] for v in nodes.values())
    last = sum(v[-1] for v in nodes.values())
    assert abs(first - d['rss_mb_first']) < 1.0 and abs(last - d['rss_mb_last']) < 1.0, \
        (first, last, d['rss_mb_first'], d['rss_mb_last'])
    assert d['rss_mb_first'] <= d['rss_mb'] * 1.2


def test_a_capacity_run_reports_the_size_with_the_hosts_speed(ros_domain):
    proc = run_bench('capacity', '--min', '2', '--max', '2', '--duration', '8', '--warmup', '3',
                     '--json')
    assert proc.returncode == 0, proc.stderr[-4000:]
    d = json.loads(proc.stdout)
    # one real run of 2 characters; whether it held is the host's, the record says which
    assert [r['characters'] for r in d['runs']] == [2]
    assert d['capacity_characters'] == (2 if d['runs'][0]['holds'] else 0)
    assert d['matmul_gflop_per_s_2threads'] > 0
    assert d['characters_per_gflops'] == pytest.approx(
        d['capacity_characters'] / d['matmul_gflop_per_s_2threads'], abs=1e-3)
