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

"""``mcis bench faults``: the measures of one kill, on made-up streams with known answers."""

import json

from mcis_ros.bench import BenchError
from mcis_ros.bench.faults import _analyse, faults_bench
import numpy as np
import pytest

pytestmark = pytest.mark.ros

NS = 1_000_000_000


def _stream(t0: float, t1: float, gap: tuple = None):
    """Return joint-state times at 30 Hz from t0 to t1 (s) without those inside ``gap``."""
    t = np.arange(t0, t1, 1 / 30)
    if gap:
        t = t[(t < gap[0]) | (t >= gap[1])]
    return t


def _rows(callback_ns: np.ndarray, stamp_ns: np.ndarray = None) -> np.ndarray:
    """Return probe rows (stamp, receive, callback) for callbacks at ``callback_ns``."""
    stamp = callback_ns - 2_000_000 if stamp_ns is None else stamp_ns
    return np.stack([stamp, callback_ns - 1_000_000, callback_ns], axis=1).astype(np.int64)


def test_a_resume_is_measured_from_the_kill_with_the_scene_on_both_sides():
    t = _stream(0.0, 20.0, gap=(10.02, 12.5))
    probe_ns = _rows((t * NS).astype(np.int64) + 5 * NS)  # the probe's epoch clock
    joint = np.stack([t, t * 0.1, np.zeros_like(t), np.zeros_like(t)], axis=1)
    joint[t >= 12.5, 1] += 0.3  # the resumed stream starts 0.3 m on
    pairs = [('c0', 'c1'), ('c2', 'c3')]
    # Scene states at 1 Hz: clips 0-9 before the kill, 10 on from the resumed node at 12 s.
    states = [(float(s), s if s < 10 else s - 2, ['c0', 'c1', 'c2'], pairs)
              for s in range(0, 20) if not 10 <= s < 12]
    kill = {'target': 'synthesis', 'at_s': 10.0, 't': 10.0, 't_ns': 15 * NS}
    out = _analyse(kill, 2 ** 62, probe_ns, joint, states)
    assert out['gap_s'] == pytest.approx(12.5 - 10.0, abs=0.04)
    assert out['back_s'] == pytest.approx(2.5, abs=0.04)
    assert out['jump_m'] == pytest.approx(0.3 + 0.1 * (12.5 - 10.0), abs=0.01)
    assert out['clip_before'] == 9 and out['clip_after'] == 10
    assert out['ids_kept'] and out['partners_kept']
    json.dumps(out)  # the record is JSON (numpy scalars are not)
    # Other partners or characters after the kill are seen.
    moved = [s if s[0] < 10 else (s[0], s[1], ['c0', 'c1'], pairs[::-1][:1]) for s in states]
    out = _analyse(kill, 2 ** 62, probe_ns, joint, moved)
    assert out['ids_kept'] is False and out['partners_kept'] is False
    # A first state seen two clips on: the partners are not compared (a re-grouping may lie
    # between), the characters are.
    # A state of the dead node that arrives just after the kill is not the resumed scene's.
    out = _analyse(kill, 2 ** 62, probe_ns, joint, states + [(10.1, 10, ['c9'], [])])
    assert out['clip_after'] == 10 and out['ids_kept'] and out['partners_kept']
    late = [s for s in states if s[1] != 10]
    out = _analyse(kill, 2 ** 62, probe_ns, joint, late)
    assert out['clip_after'] == 11 and out['ids_kept'] and out['partners_kept'] is None


def test_a_dead_node_beside_the_synthesis_node_is_measured_by_the_stream_gap_only():
    t = _stream(0.0, 20.0, gap=(10.5, 10.7))
    probe_ns = _rows((t * NS).astype(np.int64))
    joint = np.stack([t, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)], axis=1)
    kill = {'target': 'planner', 'at_s': 10.0, 't': 10.0, 't_ns': 10 * NS,
            'counters': {'pid': 7, 'stream_pid': 9, 'underruns': 3, 'late_frames': 10}}
    out = _analyse(kill, 15 * NS, probe_ns, joint, [],
                   {'pid': 7, 'stream_pid': 9, 'underruns': 9, 'late_frames': 10})
    assert out['gap_s'] == pytest.approx(0.2 + 1 / 30, abs=0.035)
    assert 'back_s' not in out and 'ids_kept' not in out
    # No frame was due in the gap (the stream was dry: 6 underruns), none arrived late.
    assert out['gap_stamps_s'] == pytest.approx(out['gap_s'], abs=1e-3)
    assert out['late_s'] == pytest.approx(0.001)
    assert out['underruns'] == 6 and out['late_frames'] == 0
    assert out['gap_at_s'] == pytest.approx(0.5, abs=0.035)
    # Counters of another synthesis node or stream process (restarted in between, counting
    # from 0 again) are not compared.
    for other in ({'pid': 8, 'stream_pid': 9}, {'pid': 7, 'stream_pid': 10}):
        out = _analyse(kill, 15 * NS, probe_ns, joint, [],
                       dict(other, underruns=0, late_frames=0))
        assert out['underruns'] is None and out['late_frames'] is None
    # Nothing after the kill (the window ends first): no measure rather than a wrong one.
    out = _analyse(kill, 10 * NS, probe_ns, joint, [])
    assert out['gap_s'] is None


def test_a_gap_in_delivery_is_told_from_a_gap_in_publishing():
    # Frames published on time (stamps every 1/30 s) and held 0.3 s on the way at 10.5 s.
    stamp = (_stream(0.0, 20.0) * NS).astype(np.int64)
    callback = stamp + 2_000_000
    held = (stamp >= int(10.5 * NS)) & (stamp < int(10.8 * NS))
    callback[held] = int(10.8 * NS) + np.arange(held.sum()) * 100_000
    t = callback / NS
    joint = np.stack([t, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)], axis=1)
    kill = {'target': 'visualizer', 'at_s': 10.0, 't': 10.0, 't_ns': 10 * NS}
    out = _analyse(kill, 15 * NS, _rows(callback, stamp), joint, [])
    assert out['gap_s'] == pytest.approx(0.3 + 1 / 30, abs=0.035)
    assert out['gap_stamps_s'] == pytest.approx(1 / 30, abs=1e-3)
    assert out['late_s'] == pytest.approx(0.3 - 1 / 30, abs=0.035)
    assert out['underruns'] is None  # no counters read at that kill


def test_a_period_too_short_for_a_restart_is_refused():
    with pytest.raises(BenchError, match='--period 5: at least 10 s'):
        faults_bench(15, 4, 1, 5.0, 10.0)


def test_the_planner_policy_is_a_choice_of_the_command(capsys):
    from mcis_ros.cli.main import main
    with pytest.raises(SystemExit) as exc:
        main(['bench', 'faults', '--policy', 'sometimes'])
    assert exc.value.code == 2
    assert "invalid choice: 'sometimes'" in capsys.readouterr().err


def test_a_malformed_parameter_override_is_refused_before_anything_runs():
    for bad, why in (('lookahead_clips', 'expected \\[NODE:\\]NAME=VALUE'),
                     ('nobody:lookahead_clips=3', "unknown node 'nobody'")):
        with pytest.raises(BenchError, match=why):
            faults_bench(15, 4, 1, 12.0, 10.0, params=[bad])
