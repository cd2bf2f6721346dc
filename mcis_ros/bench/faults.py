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
``mcis bench faults``: kill every part of the live graph in turn and measure what it costs.

The scene runner (:mod:`mcis_ros.ros.runner`) starts and supervises the four nodes as ``mcis
scene`` does. After the warm-up, every ``--period`` seconds one part gets SIGKILL, in turn:
the clustering, planner and visualizer nodes (the runner restarts them), the synthesis node's
stream and generation children (the node restarts both and resumes the scene from its resume
file) and the synthesis node itself (the runner restarts it; it resumes from the run's resume
file), ``--rounds`` times. A subscriber (a node of this process, in a private context) takes
c0's joint states and the scene states. Per kill the record has:

- ``gap_s``: the longest wait between two of c0's joint states from the kill to the next kill,
  at a subscriber process of its own (the latency probe, :mod:`mcis_ros.ros.probe`; the
  stream runs at 1/fps: 0.033 s at 30 Hz): after a dead child or synthesis node, the pause
  the subscriber sees; ``back_s``: from the kill to the first joint state after that gap (a
  stream that drains, docs/ros_interfaces.md "Faults", goes on after the kill, so the gap
  comes later than the kill);
- ``jump_m``: how far c0's pelvis moved across that gap (``step_m_p99``: its frame-to-frame
  step outside the faults, for scale);
- after a dead child or synthesis node, ``ids_kept``: the real characters of the first scene
  state after the kill against the last one of an earlier clip from before it;
  ``partners_kept``: its pairs against those of the clip just before it, when that one was
  seen before the kill (else None: the planner may re-group at any clip);
  ``clip_before``, ``clip_after``: the clip counter on both sides;
- where a gap was made: ``gap_stamps_s``, the frames' own stamps (their due times) across
  it (the gap itself: no frame was due or published in it, the stream was held or dry;
  1/fps: the frames were published on time and arrived late), ``late_s``, the delivery
  latency (receive - stamp) of the frame after it, and ``underruns`` / ``late_frames``, what
  the stream's counters (the synthesis node's ``/diagnostics``) grew by from the kill to the
  next one (None across a restart of the node or of its stream process); ``gap_at_s``: when
  the gap began, seconds after the kill.

Targets (issue 15): a dead clustering, planner or visualizer node never disturbs the stream
(``gap_s`` <= 0.1 s); after a dead child or synthesis node the same characters and partners go
on from the resume file, the stream pausing 3 s at most (``pause_s_max``: the longest
``gap_s`` of those kills).
"""

import json
import os
from pathlib import Path
import signal
import tempfile
import threading
import time
from typing import Dict, List, Optional, Tuple

from mcis_ros.bench import BenchError
from mcis_ros.bench.hog import cpu_hog
from mcis_ros.bench.live import probe_rows, run_probed, start_probes
from mcis_ros.core.processes import parent_pid
from mcis_ros.ros import qos, topics
from mcis_ros.ros import runner as scene_runner
from mcis_ros.ros.spin import background_node
import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import String

NAMESPACE = 'mcis'
NODE_TARGETS = ('clustering', 'planner', 'visualizer')
SYNTHESIS_TARGETS = ('stream', 'generation', 'synthesis')
TARGETS = NODE_TARGETS + SYNTHESIS_TARGETS
CHILD_PID = {'stream': 'stream_pid', 'generation': 'generation_pid'}
MAX_GAP_S = 0.1      # a dead node beside the synthesis node: the stream's longest wait
MAX_PAUSE_S = 3.0    # a dead child or synthesis node: the stream pauses this long at most
HEALTHY_S = 0.2      # a part is killed only while c0's joint states flow this recently
SETTLE_S = 15.0      # after the last kill
LATE_S = 0.5         # scene states this soon after a kill may still be the dead node's


class _Watch:
    """c0's joint states (time, pelvis) and the scene states, taken by ``node``."""

    def __init__(self, node):
        self.lock = threading.Lock()
        self.joint: List[Tuple[float, float, float, float]] = []  # t, pelvis x, y, z
        self.states: List[Tuple[float, int, List[str], List[Tuple[str, ...]]]] = []
        node.create_subscription(JointState, topics.character('c0', 'joint_states'),
                                 self._on_joint, qos.stream(50))
        node.create_subscription(String, topics.SCENE_STATE, self._on_state, qos.events())

    def _on_joint(self, msg: JointState) -> None:
        now = time.monotonic()
        p = msg.position
        with self.lock:
            self.joint.append((now, p[0], p[1], p[2]))

    def _on_state(self, msg: String) -> None:
        now = time.monotonic()
        try:
            d = json.loads(msg.data)
            real = sorted(c for c, s in d['characters'].items() if not s['virtual'])
            pairs = sorted(tuple(sorted(g)) for g in d['groups'])
            clip = int(d['clip'])
        except (ValueError, KeyError, TypeError, AttributeError):
            return
        with self.lock:
            self.states.append((now, clip, real, pairs))

    def healthy(self) -> bool:
        with self.lock:
            return bool(self.joint) and time.monotonic() - self.joint[-1][0] < HEALTHY_S


class _Killer:
    """Kill one part every period after the warm-up, in turn; remember when and what."""

    def __init__(self, runner: scene_runner.SceneRunner, watch: _Watch, warmup_s: float,
                 period_s: float, rounds: int):
        self.runner, self.watch, self.period_s = runner, watch, period_s
        self.schedule = [(warmup_s + i * period_s, t) for i, t in
                         enumerate(list(TARGETS) * rounds)]
        self.kills: List[Dict[str, object]] = []
        self.final: Optional[Dict[str, Optional[int]]] = None  # the counters at the end
        self.error: Optional[str] = None

    def _pid(self, target: str) -> Optional[int]:
        nodes = self.runner.node_pids()
        if target in nodes or target == 'synthesis':
            return nodes.get(target)
        status, parent = self.runner.synthesis_status(), nodes.get('synthesis')
        pid = int(status.get(CHILD_PID[target], 0) or 0)
        if not (pid and parent):
            return None
        # the node's child, or its fork server's (synthesis:fork_server)
        up = parent_pid(pid)
        return pid if up is not None and parent in (up, parent_pid(up)) else None

    def run(self) -> None:
        try:
            while self.runner.t0 is None:
                if self.runner.stop_event.wait(0.1):
                    return
            for at, target in self.schedule:
                while self.runner.elapsed() < at or not self.watch.healthy() or \
                        self._pid(target) is None:
                    if self.runner.stop_event.wait(0.02):
                        return
                pid = self._pid(target)
                t, t_ns = time.monotonic(), time.time_ns()
                os.kill(pid, signal.SIGKILL)
                self.kills.append({'target': target, 'pid': pid, 't': t, 't_ns': t_ns,
                                   'at_s': round(self.runner.elapsed(), 2),
                                   'counters': self._counters()})
            # the counters one period after the last kill, as the next kill would read them
            end = self.schedule[-1][0] + min(self.period_s, SETTLE_S - 1.0) \
                if self.schedule else 0.0
            while self.runner.elapsed() < end:
                if self.runner.stop_event.wait(0.1):
                    return
            self.final = self._counters()
        except Exception as exc:  # noqa: B902 - a bench that cannot go on says why and stops
            self.error = f'{type(exc).__name__}: {exc}'
            self.runner.stop('fault injection failed')

    def _counters(self) -> Dict[str, Optional[int]]:
        """Return the stream's underruns and late frames now, and whose they are (pids)."""
        status = self.runner.synthesis_status()
        out: Dict[str, Optional[int]] = {'pid': self.runner.node_pids().get('synthesis')}
        for key in ('stream_pid', 'underruns', 'late_frames'):
            try:
                out[key] = int(status[key])
            except (KeyError, TypeError, ValueError):
                out[key] = None
        return out


def _biggest_gap(times: np.ndarray, t: float, until: float) -> Optional[Tuple[int, int]]:
    """Return the indices around the longest wait from ``t`` to ``until`` (None: no data)."""
    before = np.nonzero(times < t)[0]
    after = np.nonzero((times >= t) & (times < until))[0]
    if not len(before) or not len(after):
        return None
    idx = np.concatenate([before[-1:], after])
    g = int(np.argmax(np.diff(times[idx])))
    return int(idx[g]), int(idx[g + 1])


def _grown(before: Dict[str, Optional[int]], after: Optional[Dict[str, Optional[int]]]
           ) -> Dict[str, Optional[int]]:
    """Return how much each counter grew (None: unknown, or another node or stream)."""
    same = after is not None and all(
        before.get(k) is not None and before.get(k) == after.get(k) for k in ('pid', 'stream_pid'))
    return {key: after[key] - before[key] if same and before.get(key) is not None and
            after.get(key) is not None else None for key in ('underruns', 'late_frames')}


def _analyse(kill: Dict[str, object], until_ns: int, probe: np.ndarray, joint: np.ndarray,
             states: List[Tuple[float, int, List[str], List[Tuple[str, ...]]]],
             counters_after: Optional[Dict[str, Optional[int]]] = None
             ) -> Dict[str, object]:
    """
    Return the measures of one kill (see the module docstring).

    ``probe``: the probe's rows (stamp, receive, callback; ns), in callback order.
    """
    out = {k: kill[k] for k in ('target', 'at_s')}
    probe_ns = probe[:, 2]
    gap = _biggest_gap(probe_ns, int(kill['t_ns']), until_ns)
    if gap is None:
        return dict(out, gap_s=None, back_s=None, jump_m=None)
    a, b = gap
    out['gap_s'] = round(float(probe_ns[b] - probe_ns[a]) / 1e9, 3)
    out['gap_at_s'] = round(float(probe_ns[a] - int(kill['t_ns'])) / 1e9, 3)
    out['gap_stamps_s'] = round(float(probe[b, 0] - probe[a, 0]) / 1e9, 3)
    out['late_s'] = round(float(probe[b, 1] - probe[b, 0]) / 1e9, 3)
    out.update(_grown(kill.get('counters') or {}, counters_after))
    if kill['target'] in SYNTHESIS_TARGETS:
        out['back_s'] = round(float(probe_ns[b] - int(kill['t_ns'])) / 1e9, 3)
    t = float(kill['t'])
    moved = _biggest_gap(joint[:, 0], t, t + (until_ns - int(kill['t_ns'])) / 1e9)
    out['jump_m'] = None if moved is None else round(float(np.linalg.norm(
        joint[moved[1], 1:] - joint[moved[0], 1:])), 3)
    if kill['target'] in SYNTHESIS_TARGETS:
        old = {clip: (real, pairs) for at, clip, real, pairs in states if at < t}
        # From LATE_S on: a message the killed node sent just before it died may still arrive
        # after the kill, and the restart takes longer than that.
        new = [st for st in states if st[0] >= t + LATE_S]
        if old and new:
            _, clip, real, pairs = new[0]
            earlier = [c for c in old if c < clip]
            ref = old[max(earlier)] if earlier else None
            # Partners are compared with the clip just before only: the planner may re-group
            # at any clip, so a first state seen later (a new publisher not yet discovered
            # when it sent the first ones) says nothing about them.
            exact = old.get(clip - 1)
            out.update(clip_before=max(old), clip_after=clip,
                       ids_kept=ref is not None and ref[0] == real,
                       partners_kept=None if exact is None else exact[1] == pairs)
        else:
            out.update(ids_kept=False, partners_kept=False)
    return out


def faults_bench(seed: int, characters: int, rounds: int, period_s: float,
                 warmup_s: float, policy: str = 'keep', hog: int = 0,
                 params: Optional[List[str]] = None) -> Dict[str, object]:
    """
    Run the graph, kill its parts in turn (see the module docstring), return the record.

    ``policy``: the planner node's; with 'keep' (default) the planner never re-groups, so
    ``partners_kept`` measures the restart alone. ``hog``: busy processes beside the graph
    for the whole run (``mcis_ros/bench/hog.py``; 0: none). ``params``: ``[NODE:]NAME=VALUE``
    overrides as ``mcis scene --param`` takes them (in the record as ``params``).
    """
    if period_s < 10.0:
        raise BenchError(f'--period {period_s:g}: at least 10 s (a restart must settle)')
    try:
        parsed = [scene_runner.parse_param(p) for p in params or []]
    except ValueError as exc:
        raise BenchError(f'--param: {exc}') from exc
    with cpu_hog(hog) as beside:
        record = _faults(seed, characters, rounds, period_s, warmup_s, policy, parsed)
    record['cpu_hog'] = {'processes': hog, 'matmul_gflop_per_s_2threads_beside_it': beside}
    record['params'] = list(params or [])
    return record


def _faults(seed: int, characters: int, rounds: int, period_s: float, warmup_s: float,
            policy: str, parameters=()) -> Dict[str, object]:
    params_file, overrides, resolved = scene_runner.configure(
        namespace=NAMESPACE, characters=characters, seed=seed, policy=policy,
        parameters=parameters)
    fps = float(resolved['synthesis']['fps'])
    duration_s = warmup_s + rounds * len(TARGETS) * period_s + SETTLE_S
    with background_node('mcis_faults', f'/{NAMESPACE}') as node, \
            tempfile.TemporaryDirectory(prefix='mcis_faults_') as tmp:
        watch = _Watch(node)
        overrides_file = scene_runner.write_overrides(overrides, NAMESPACE, Path(tmp),
                                                      resolved)
        holder: Dict[str, scene_runner.SceneRunner] = {}

        def accept(topic: str) -> bool:
            if topic.endswith('/joint_states'):  # until the first: the start of streaming
                return topic.split('/')[-2] == 'c0'
            return topic == topics.DIAGNOSTICS

        def on_message(topic: str, type_name: str, data: bytes, t_ns: int) -> None:
            if topic.endswith('/joint_states') and 'runner' in holder:
                holder['runner'].drop_topic(topic)  # this bench's subscriber takes them
        runner = scene_runner.SceneRunner(
            params_file, overrides_file, NAMESPACE, scene_runner.NODES, duration_s, [],
            None, 300.0, rounds + 2, fps, on_message=on_message, topic_filter=accept)
        holder['runner'] = runner
        killer = _Killer(runner, watch, warmup_s, period_s, rounds)
        thread = threading.Thread(target=killer.run, name='mcis-faults', daemon=True)
        # c0's joint states at a subscriber process of its own (mcis_ros/ros/probe.py)
        probes = start_probes(NAMESPACE, ['c0'], Path(tmp), int(duration_s), 0)
        thread.start()
        summary = run_probed(runner, probes)
        thread.join(timeout=10.0)
        rows = probe_rows(probes, 'normal', None, (0.0, 0.0))
    if killer.error:
        raise BenchError(f'the fault injection failed: {killer.error}')
    if runner.t0 is None:
        raise BenchError(f'the graph did not stream: {summary.get("error")}')
    probe = rows[np.argsort(rows[:, 2], kind='stable')] if rows is not None and len(rows) \
        else np.zeros((0, 3), np.int64)
    record = _record(seed, characters, rounds, period_s, warmup_s, fps, killer, watch, summary,
                     probe)
    record['policy'] = policy
    return record


def _record(seed, characters, rounds, period_s, warmup_s, fps, killer: _Killer, watch: _Watch,
            summary, probe: np.ndarray) -> Dict[str, object]:
    joint = np.array(watch.joint, dtype=np.float64).reshape(-1, 4)
    ends = [int(k['t_ns']) for k in killer.kills[1:]] + [2 ** 62]
    after = [k.get('counters') for k in killer.kills[1:]] + [killer.final]
    kills = [_analyse(k, until, probe, joint, watch.states, counters)
             for k, until, counters in zip(killer.kills, ends, after)]
    # c0's frame-to-frame pelvis step away from the faults (5 s after each kill left out)
    steps = np.linalg.norm(np.diff(joint[:, 1:], axis=0), axis=-1) if len(joint) > 1 else []
    calm = np.ones(len(steps), bool)
    for k in killer.kills:
        calm &= ~((joint[1:, 0] >= float(k['t'])) & (joint[1:, 0] < float(k['t']) + 5.0))
    by_target = {}
    for target in TARGETS:
        rows = [k for k in kills if k['target'] == target]
        gaps = [k['gap_s'] for k in rows if k['gap_s'] is not None]
        backs = [k['back_s'] for k in rows if k.get('back_s') is not None]
        jumps = [k['jump_m'] for k in rows if k['jump_m'] is not None]
        by_target[target] = {
            'kills': len(rows), 'gap_s_max': max(gaps) if gaps else None,
            'back_s_max': max(backs) if backs else None,
            'jump_m_max': max(jumps) if jumps else None,
            'ids_kept': sum(bool(k.get('ids_kept')) for k in rows),
            'partners_kept': sum(k.get('partners_kept') is True for k in rows),
            'partners_compared': sum(k.get('partners_kept') is not None for k in rows)}

    def all_kept(names):
        return all(by_target[n]['ids_kept'] == by_target[n]['kills'] and
                   by_target[n]['partners_kept'] == by_target[n]['partners_compared']
                   for n in names)
    for n in NODE_TARGETS:  # their death never touches the scene
        for key in ('back_s_max', 'ids_kept', 'partners_kept', 'partners_compared'):
            del by_target[n][key]
    node_gap = max((by_target[n]['gap_s_max'] or float('inf') for n in NODE_TARGETS),
                   default=None)
    back = max((by_target[n]['back_s_max'] or float('inf') for n in SYNTHESIS_TARGETS),
               default=None)
    pause = max((by_target[n]['gap_s_max'] or float('inf') for n in SYNTHESIS_TARGETS),
                default=None)
    targets = {'node_gap_s': bool(node_gap <= MAX_GAP_S), 'pause_s': bool(pause <= MAX_PAUSE_S),
               'kept': bool(all_kept(SYNTHESIS_TARGETS))}
    targets['all'] = all(targets.values())
    status = summary.get('synthesis') or {}
    return {
        'seed': seed, 'characters': characters, 'rounds': rounds, 'period_s': period_s,
        'warmup_s': warmup_s, 'fps': fps, 'kills': kills, 'by_target': by_target,
        'node_gap_s_max': node_gap, 'pause_s_max': pause, 'back_s_max': back,
        'step_m_p99': round(float(np.percentile(np.asarray(steps)[calm], 99)), 4)
        if len(steps) and calm.any() else None,
        'restarts_by_node': {n: v['restarts'] for n, v in summary['nodes'].items()},
        'child_restarts': status.get('child_restarts'),
        'underruns': status.get('underruns'),
        'targets': {'gap_s_max': MAX_GAP_S, 'pause_s_max': MAX_PAUSE_S},
        'targets_met': targets, 'error': summary.get('error'),
    }
