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
``mcis bench churn``: join/leave pairs against the live graph; underruns, gaps and leaks.

The scene runner (:mod:`mcis_ros.ros.runner`) starts and supervises the four nodes as ``mcis
scene`` does (its graph recorder subscribes to every topic of the namespace but the joint
states, which the latency probe, :mod:`mcis_ros.ros.probe`, takes for c0). After the warm-up
a client (a node of its own, in a private context) sends join/leave pairs through
``add_character`` and ``remove_character`` at ``--rate`` pairs per second for ``--duration``
seconds, one request at a time: joins in turn with an id and a spawn pose (``x``, ``y``,
``yaw``), with an id only and with neither (the node names it), and the leave of each joined id
``OUTSTANDING`` joins later; at the end the joined ids still there leave, then the graph
settles for ``--settle`` seconds.

The record has the pairs sent, answered and taken (and how long the answers took); the
synthesis node's underruns over the churn and the settle; c0's joint states at the probe:
the longest gap and the messages per whole 1 s window (minimum, windows below 29); every
process's resident memory (the four nodes, the synthesis node's generation and stream
children, the probe and this process) at the baseline (after the warm-up, before the churn),
at the end of the churn and after the settle, and every ``RSS_EVERY_S`` seconds; the graph
at the baseline and after the settle: the namespace's topics, the ``characters/<id>/...``
topics, and each node's publishers and subscriptions. ``targets_met``: 0 underruns, the graph
back to the baseline, every process's memory after the settle within ``RSS_TOLERANCE`` of the
baseline (and, in a run of ``LONG_RUN_S`` or more, the growth of every process of the graph
from the first minute of the churn to its last minute under ``LONG_GROWTH``; the
:data:`MEASURERS` are reported, not held to it: the probe keeps every message's times and
this process its records, and its graph recorder a subscription per topic name).
"""

import os
from pathlib import Path
import random
import tempfile
import threading
import time
from typing import Dict, List, Optional, Tuple

from mcis_ros.bench import BenchError
from mcis_ros.bench.live import probe_rows, run_probed, start_probes
from mcis_ros.bench.robustness import MIN_RATE_HZ, rate_windows
from mcis_ros.ros import runner as scene_runner
from mcis_ros.ros import topics
from mcis_ros.ros.spin import background_node
import numpy as np
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters

NAMESPACE = 'mcis'
OUTSTANDING = 2            # a joined id leaves after this many more joins
ANSWER_TIMEOUT_S = 20.0    # a request unanswered this long counts as unanswered
RSS_EVERY_S = 10.0         # resident memory samples
GRAPH_EVERY_S = 1.0        # graph counts during the settle
GRAPH_WAIT_S = 30.0        # for the whole graph (and steady counts) before the baseline
SPAWN_RING_M = (4.0, 9.0)  # spawn poses this far from the origin
LONG_RUN_S = 1800.0        # a run this long has the long-run memory target
LONG_GROWTH = 0.05         # its growth, last minute against first minute of the churn
# After the settle, a process's resident memory may stay above its baseline by this much:
# a short run's first joins are the first of their kind (the first spawned pair's model
# batch, the first DDS endpoints of a new topic name), whose buffers stay in the process's
# allocators (pymalloc arenas, glibc heaps, the middleware's pools) once freed. 8 % or
# 16 MiB, whichever is larger; leaks show in the long run, where the first minute is past them.
RSS_TOLERANCE = (0.08, 16 * 2 ** 20)
OWN_NODES = ('mcis_churn', 'mcis_latency_probe')
# The processes that measure (not the graph): their memory grows with what they record.
MEASURERS = ('probe', 'bench (runner + client)')


def _param(name: str, value) -> Parameter:
    if isinstance(value, str):
        v = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    else:
        v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))
    return Parameter(name=name, value=v)


def graph_counts(node, namespace: str = NAMESPACE,
                 skip: Tuple[str, ...] = OWN_NODES) -> Dict[str, object]:
    """
    Return the graph of ``namespace`` as ``node`` sees it: topics, per-node endpoint counts.

    ``topics``: the namespace's topics; ``character_topics``: those under ``characters/<id>/``
    (not ``characters/tracked``); ``nodes``: {name: {publishers, subscriptions}} of every node
    in the namespace but those in ``skip``.
    """
    ns = '/' + namespace.strip('/')
    names = [t for t, _ in node.get_topic_names_and_types() if t.startswith(ns + '/')]
    tracked = f'{ns}/{topics.TRACKED}'
    chars = [t for t in names if t.startswith(f'{ns}/characters/') and t != tracked]
    nodes = {}
    for name, node_ns in sorted(node.get_node_names_and_namespaces()):
        if node_ns != ns or name in skip:
            continue
        try:
            pubs = node.get_publisher_names_and_types_by_node(name, node_ns)
            subs = node.get_subscriber_names_and_types_by_node(name, node_ns)
        except Exception:  # noqa: B902 - a node that went between the two calls
            continue
        nodes[name] = {'publishers': len(pubs), 'subscriptions': len(subs)}
    return {'topics': len(names), 'character_topics': len(chars), 'nodes': nodes}


def rss_bytes(pids: Dict[str, int]) -> Dict[str, Optional[int]]:
    """Return each named process's resident memory in bytes (None: gone)."""
    import psutil
    out = {}
    for name, pid in pids.items():
        try:
            out[name] = int(psutil.Process(pid).memory_info().rss)
        except (psutil.Error, ValueError):
            out[name] = None
    return out


class _Churn:
    """The client that sends the pairs and takes the measures (a thread of the bench)."""

    def __init__(self, runner: scene_runner.SceneRunner, seed: int, rate_hz: float,
                 warmup_s: float, duration_s: float, settle_s: float, probe_pid: int):
        self.runner, self.rate_hz = runner, rate_hz
        self.warmup_s, self.duration_s, self.settle_s = warmup_s, duration_s, settle_s
        self.rng = random.Random(f'{seed}:churn')
        self.probe_pid = probe_pid
        self.counts = {k: dict.fromkeys(('sent', 'answered', 'taken'), 0)
                       for k in ('join_pose', 'join_id', 'join_new', 'leave')}
        self.failures: List[str] = []
        self.answer_ms: Dict[str, List[float]] = {k: [] for k in self.counts}
        self.unanswered = 0
        self.marks: Dict[str, Dict[str, object]] = {}   # baseline, churn_end, settled
        self.rss_series: List[Tuple[float, Dict[str, Optional[int]]]] = []
        self.graph_back_s: Optional[float] = None
        self.window: Tuple[float, float] = (0.0, 0.0)   # churn start, end (runner seconds)
        self.error: Optional[str] = None

    def pids(self) -> Dict[str, int]:
        """Return the pids to watch: nodes, synthesis children, the probe and this process."""
        pids = dict(self.runner.node_pids())
        status = self.runner.synthesis_status()
        for key, name in (('generation_pid', 'synthesis/generation'),
                          ('stream_pid', 'synthesis/stream'),
                          ('forkserver_pid', 'synthesis/forkserver')):
            try:
                pid = int(status.get(key, 0) or 0)
            except ValueError:
                pid = 0
            if pid:
                pids[name] = pid
        pids['probe'] = self.probe_pid
        pids['bench (runner + client)'] = os.getpid()
        return pids

    def run(self) -> None:
        """Wait for the warm-up, churn, settle; any failure stops the run."""
        try:
            while self.runner.t0 is None or self.runner.elapsed() < self.warmup_s:
                if self.runner.stop_event.wait(0.1):
                    return
            with background_node('mcis_churn', f'/{NAMESPACE}') as node:
                self._session(node)
        except Exception as exc:  # noqa: B902 - a bench that cannot go on says why and stops
            self.error = f'{type(exc).__name__}: {exc}'
        finally:
            self.runner.stop('churn done' if self.error is None else 'churn failed')

    def _mark(self, name: str, node) -> None:
        self.marks[name] = {'at_s': round(self.runner.elapsed(), 1),
                            'rss_bytes': rss_bytes(self.pids()), 'graph': graph_counts(node),
                            'synthesis': self.runner.synthesis_status()}

    def _call(self, client, params, kind: str) -> Tuple[Optional[bool], str]:
        future = client.call_async(SetParameters.Request(parameters=params))
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        t0 = time.monotonic()
        if not done.wait(ANSWER_TIMEOUT_S):
            client.remove_pending_request(future)
            self.unanswered += 1
            return None, 'unanswered'
        self.answer_ms[kind].append((time.monotonic() - t0) * 1000.0)
        results = future.result().results
        if not results:
            return False, 'empty answer'
        return bool(results[0].successful), str(results[0].reason)

    def _send(self, kind: str, client, params, joined: List[str]) -> None:
        row = self.counts[kind]
        row['sent'] += 1
        ok, reason = self._call(client, params, kind)
        if ok is None:
            return
        row['answered'] += 1
        if ok:
            row['taken'] += 1
            if kind != 'leave':
                joined.append(reason[3:] if reason.startswith('id=') else '')
        elif len(self.failures) < 20:
            self.failures.append(f'{kind}: {reason}')

    def _join(self, k: int, add, joined: List[str]) -> None:
        kind = ('join_pose', 'join_id', 'join_new')[k % 3]
        params = [] if kind == 'join_new' else [_param('id', f'churn_{k}')]
        if kind == 'join_pose':
            r = self.rng.uniform(*SPAWN_RING_M)
            a = self.rng.uniform(-np.pi, np.pi)
            params += [_param('x', r * np.cos(a)), _param('y', r * np.sin(a)),
                       _param('yaw', self.rng.uniform(-np.pi, np.pi))]
        self._send(kind, add, params, joined)

    def _wait_for_graph(self, node) -> None:
        """Wait until this node sees every node of the graph and the counts stay put."""
        names = set(scene_runner.NODES) | {'synthesis_stream', 'mcis_scene_runner'}
        deadline = time.monotonic() + GRAPH_WAIT_S
        last = None
        while time.monotonic() < deadline and not self.runner.stop_event.is_set():
            now = graph_counts(node)
            if names <= set(now['nodes']) and now == last:
                return
            last = now
            time.sleep(GRAPH_EVERY_S)
        raise BenchError(f'the graph did not settle before the churn: {last}')

    def _session(self, node) -> None:
        add = node.create_client(SetParameters, topics.ADD_CHARACTER)
        remove = node.create_client(SetParameters, topics.REMOVE_CHARACTER)
        for client in (add, remove):
            if not client.wait_for_service(timeout_sec=30.0):
                raise BenchError(f'service {client.srv_name} not available')
        self._wait_for_graph(node)
        self._mark('baseline', node)
        start = self.runner.elapsed()
        self.window = (start, start)
        next_rss = time.monotonic()
        joined: List[str] = []
        k = 0
        tick = time.monotonic()
        while self.runner.elapsed() < start + self.duration_s:
            if self.runner.stop_event.is_set():
                return
            now = time.monotonic()
            if now >= next_rss:
                self.rss_series.append((round(self.runner.elapsed(), 1), rss_bytes(self.pids())))
                next_rss += RSS_EVERY_S
            if now < tick:
                time.sleep(min(tick - now, 0.05))
                continue
            tick = max(tick + 1.0 / self.rate_hz, now - 1.0)
            self._join(k, add, joined)
            k += 1
            if len(joined) > OUTSTANDING:
                self._send('leave', remove, [_param('id', joined.pop(0))], joined)
        while joined:
            self._send('leave', remove, [_param('id', joined.pop(0))], joined)
        self.window = (start, self.runner.elapsed())
        self._mark('churn_end', node)
        base = self.marks['baseline']['graph']
        settle_end = time.monotonic() + self.settle_s
        while time.monotonic() < settle_end and not self.runner.stop_event.is_set():
            if self.graph_back_s is None and graph_counts(node) == base:
                self.graph_back_s = round(self.runner.elapsed() - self.window[1], 1)
            if time.monotonic() >= next_rss:
                self.rss_series.append((round(self.runner.elapsed(), 1), rss_bytes(self.pids())))
                next_rss += RSS_EVERY_S
            time.sleep(GRAPH_EVERY_S)
        self._mark('settled', node)


def churn_bench(seed: int, characters: int, rate_hz: float, duration_s: float,
                warmup_s: float, settle_s: float) -> Dict[str, object]:
    """Run the graph, churn it (see the module docstring) and return the record."""
    params_file, overrides, resolved = scene_runner.configure(
        namespace=NAMESPACE, characters=characters, seed=seed)
    fps = float(resolved['synthesis']['fps'])
    # the runner's duration is an upper bound: the client stops the run when it is done
    total_s = warmup_s + duration_s + settle_s + 120.0
    load_start = os.getloadavg()
    holder: Dict[str, scene_runner.SceneRunner] = {}

    def accept(topic: str) -> bool:
        if topic.endswith('/joint_states'):  # the probe takes them; c0's until the first
            return topic.split('/')[-2] == 'c0'
        return True

    def on_message(topic: str, type_name: str, data: bytes, t_ns: int) -> None:
        if topic.endswith('/joint_states') and 'runner' in holder:
            holder['runner'].drop_topic(topic)

    with tempfile.TemporaryDirectory(prefix='mcis_churn_') as tmp:
        overrides_file = scene_runner.write_overrides(overrides, NAMESPACE, Path(tmp), resolved)
        runner = scene_runner.SceneRunner(
            params_file, overrides_file, NAMESPACE, scene_runner.NODES, total_s, [], None,
            300.0, 3, fps, on_message=on_message, topic_filter=accept)
        holder['runner'] = runner
        probes = start_probes(NAMESPACE, ['c0'], Path(tmp), int(total_s), 0)
        churn = _Churn(runner, seed, rate_hz, warmup_s, duration_s, settle_s,
                       probes['normal'][1].pid)
        thread = threading.Thread(target=churn.run, name='mcis-churn', daemon=True)
        thread.start()
        summary = run_probed(runner, probes)
        thread.join(timeout=ANSWER_TIMEOUT_S + 10.0)
        rows = probe_rows(probes, 'normal', None, (0.0, 0.0))
    if churn.error:
        raise BenchError(f'the churn failed: {churn.error}')
    if runner.t0 is None:
        raise BenchError(f'the graph did not stream: {summary.get("error")}')
    if 'settled' not in churn.marks:
        raise BenchError(f'the run ended before the settle: {summary.get("stop_reason")}')
    rows = rows if rows is not None else np.zeros((0, 3), np.int64)
    return _record(seed, characters, rate_hz, duration_s, warmup_s, settle_s, runner, churn,
                   summary, rows, (load_start, os.getloadavg()))


def _int(values: Dict[str, object], key: str) -> Optional[int]:
    try:
        return int(values.get(key))
    except (TypeError, ValueError):
        return None


def long_growth_met(growth: Dict[str, Optional[float]]) -> bool:
    """Return whether every process of the graph (not the MEASURERS) grew under LONG_GROWTH."""
    graph = {n: g for n, g in growth.items() if n not in MEASURERS}
    return bool(graph) and all(g is not None and g < LONG_GROWTH for g in graph.values())


def _growth(series: List[Tuple[float, Dict[str, Optional[int]]]], start_s: float,
            end_s: float) -> Dict[str, Optional[float]]:
    """Return each process's median memory of the churn's last minute over its first minute."""
    first = [s for t, s in series if start_s <= t < start_s + 60.0]
    last = [s for t, s in series if end_s - 60.0 <= t <= end_s]
    out = {}
    for name in (series[0][1] if series else {}):
        a = [s[name] for s in first if s.get(name)]
        b = [s[name] for s in last if s.get(name)]
        out[name] = round(float(np.median(b)) / float(np.median(a)) - 1.0, 4) \
            if a and b else None
    return out


def _record(seed, characters, rate_hz, duration_s, warmup_s, settle_s, runner, churn: _Churn,
            summary, rows: np.ndarray, loads) -> Dict[str, object]:
    """Return the bench record from what the run kept."""
    start, end = churn.window
    settled_s = float(churn.marks['settled']['at_s'])
    probe_ns = np.sort(rows[:, 2]) if len(rows) else np.zeros(0, np.int64)
    epoch_offset_ns = time.time_ns() - time.monotonic_ns()
    t0_ns = int(runner.t0 * 1e9) + epoch_offset_ns
    inside = probe_ns[(probe_ns >= t0_ns + int(start * 1e9)) &
                      (probe_ns <= t0_ns + int(settled_s * 1e9))]
    gaps = np.diff(inside) / 1e9 if len(inside) > 1 else np.zeros(0)
    windows = rate_windows(rows, runner.t0, (start, settled_s))
    marks = churn.marks
    under = {m: _int(marks[m]['synthesis'], 'underruns') for m in marks}
    underruns = None if None in under.values() else under['settled'] - under['baseline']
    rss = {m: marks[m]['rss_bytes'] for m in marks}
    base_rss = rss['baseline']
    rss_ok = {}
    for name, before in base_rss.items():
        after = rss['settled'].get(name)
        if before is None or after is None:
            rss_ok[name] = False  # a process that went (a restart) is not back to baseline
            continue
        allowed = max(RSS_TOLERANCE[0] * before, RSS_TOLERANCE[1])
        rss_ok[name] = bool(after - before <= allowed)
    growth = _growth(churn.rss_series, start, end)
    pairs = churn.counts
    joins = {k: v for k, v in pairs.items() if k != 'leave'}
    sent = sum(v['sent'] for v in pairs.values())
    answered = sum(v['answered'] for v in pairs.values())
    taken = sum(v['taken'] for v in pairs.values())
    restarts = {n: v['restarts'] for n, v in summary['nodes'].items()}
    targets = {
        'underruns': underruns == 0,
        'all_answered': answered == sent and churn.unanswered == 0,
        'graph_back': marks['settled']['graph'] == marks['baseline']['graph'],
        'rss_back': all(rss_ok.values()),
        'restarts': sum(restarts.values()) == 0,
    }
    if end - start >= LONG_RUN_S:
        targets['long_rss_growth'] = long_growth_met(growth)
    targets['all'] = all(targets.values())

    def q(ms, p):
        return round(float(np.percentile(ms, p)), 1) if len(ms) else None

    def answer(ms):
        return {'p50': q(ms, 50), 'p99': q(ms, 99), 'max': q(ms, 100)}
    every = [v for ms in churn.answer_ms.values() for v in ms]
    mib = {m: {n: None if v is None else round(v / 2 ** 20, 1) for n, v in r.items()}
           for m, r in rss.items()}
    return {
        'seed': seed, 'characters': characters, 'rate_pairs_per_s': rate_hz,
        'duration_s': duration_s, 'warmup_s': warmup_s, 'settle_s': settle_s,
        'churn_s': round(end - start, 1),
        'pairs': {'joins': int(sum(v['sent'] for v in joins.values())),
                  'leaves': int(pairs['leave']['sent']), 'sent': int(sent),
                  'answered': int(answered), 'taken': int(taken),
                  'unanswered': int(churn.unanswered), 'by_kind': pairs,
                  'failures': churn.failures},
        # from the request to its answer, all requests and by kind
        'answer_ms': dict(answer(every), by_kind={k: answer(ms) for k, ms in
                                                  churn.answer_ms.items()}),
        'underruns': underruns, 'underruns_at': under,
        'late_frames': None if _int(marks['settled']['synthesis'], 'late_frames') is None else
        _int(marks['settled']['synthesis'], 'late_frames') -
        (_int(marks['baseline']['synthesis'], 'late_frames') or 0),
        'sample_steps_at': {m: _int(marks[m]['synthesis'], 'sample_steps') for m in marks},
        'joint_state_gap_s_max': round(float(gaps.max()), 3) if len(gaps) else None,
        'joint_state_rate_hz_min': int(windows.min()) if len(windows) else None,
        'joint_state_rate_hz_median': float(np.median(windows)) if len(windows) else None,
        'rate_windows': int(len(windows)),
        'rate_windows_below_29': int((windows < MIN_RATE_HZ).sum()),
        'rss_mib': mib, 'rss_back': rss_ok,
        'rss_tolerance': {'fraction': RSS_TOLERANCE[0],
                          'mib': round(RSS_TOLERANCE[1] / 2 ** 20, 1)},
        'rss_growth_last_vs_first_minute': growth,
        'rss_series_mib': [[t, {n: None if v is None else round(v / 2 ** 20, 1)
                                for n, v in s.items()}] for t, s in churn.rss_series],
        'graph': {m: marks[m]['graph'] for m in marks},
        'graph_back_after_s': churn.graph_back_s,
        'restarts_by_node': restarts,
        'load_average_1m': [round(loads[0][0], 2), round(loads[1][0], 2)],
        'targets': {'underruns': 0, 'rss_tolerance': 'max(8 %, 16 MiB) after the settle',
                    'long_rss_growth': LONG_GROWTH,
                    'long_rss_growth_of': sorted(n for n in growth if n not in MEASURERS)},
        'targets_met': targets,
        'graph_ok': bool(summary['ok']), 'graph_error': summary.get('error'),
    }
