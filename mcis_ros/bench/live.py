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
``mcis bench live``: the real node graph under the scene runner, measured.

The scene runner (:mod:`mcis_ros.ros.runner`) starts and supervises the four nodes; a
:class:`_Watch` on its ``on_message`` hook keeps the synthesis node's diagnostics at the
start and the end of the measured window and samples CPU and memory of every node process
once a second; latency probes (:mod:`mcis_ros.ros.probe`, processes of their own) time the
joint states; optionally the kernel's scheduler is traced (:mod:`mcis_ros.ros.sched_trace`).
"""

import contextlib
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Dict, List, Optional, Sequence, Tuple

from mcis_ros.bench import BenchError
from mcis_ros.ros import runner as scene_runner
from mcis_ros.ros import sched_trace
from mcis_ros.ros.qos import transport_environment
import numpy as np
import psutil

PROBE_EVERY = 8  # the latency probe subscribes to every 8th character (c0, c8, ...)


def pct(values: np.ndarray, q: float) -> Optional[float]:
    """Return the q-th percentile rounded to µs, or None for no values (unknown, not 0)."""
    return round(float(np.percentile(values, q)), 3) if len(values) else None


def with_stream_priority(params: Sequence[str], value: Optional[int]) -> List[str]:
    """Return ``params`` with synthesis:stream_priority unless None (a --param given wins)."""
    if value is not None and \
            not any(p.split('=')[0].endswith('stream_priority') for p in params):
        return list(params) + [f'synthesis:stream_priority={value}']
    return list(params)


class _Watch:
    """What the benchmark keeps of a run: diagnostics at the window's ends, process samples."""

    def __init__(self, window: Tuple[float, float]):
        self.window = window
        self.runner: Optional[scene_runner.SceneRunner] = None
        self.samples: List[Dict[str, object]] = []
        self.marks: Dict[str, Dict[str, str]] = {}
        self.steps_seen: List[int] = []  # DDIM steps of the synthesis node, once a diagnostic
        self.pid_names: Dict[int, str] = {}  # the graph's processes by pid (for the sched trace)

    def on_message(self, topic: str, type_name: str, data: bytes, t_ns: int) -> None:
        """Take one message after the runner (the runner's ``on_message`` hook)."""
        runner = self.runner
        if runner is None or runner.t0 is None:
            return
        if topic.endswith('/joint_states'):
            # The first joint state starts the clock; after it the runner takes none:
            # every subscriber of a frame adds to the wait of the probe for a core.
            runner.drop_topic(topic)
        if topic == '/diagnostics':
            el = runner.elapsed()
            status = runner.synthesis_status()
            if status:
                key = 'start' if el < self.window[0] else 'end'
                if key == 'start' or el <= self.window[1] + 1.5:
                    self.marks[key] = dict(status, t=str(el))
                if key == 'end' and el <= self.window[1] and 'sample_steps' in status:
                    self.steps_seen.append(int(status['sample_steps']))

    def sample(self, stop: threading.Event) -> None:
        """Sample CPU and memory of every node process once a second until ``stop``."""
        procs: Dict[int, psutil.Process] = {}
        while not stop.wait(1.0):
            runner = self.runner
            if runner is None or runner.t0 is None:
                continue
            el = runner.elapsed()
            cpu = rss = 0.0
            pids = []
            by_node: Dict[str, float] = {}
            mem_by_node: Dict[str, float] = {}
            # the synthesis node's children by the pids in its diagnostics
            status = runner.synthesis_status()
            roles = {int(status.get(k, 0) or 0): role for k, role in
                     (('generation_pid', 'synthesis/generation'),
                      ('stream_pid', 'synthesis/stream'),
                      ('forkserver_pid', 'synthesis/forkserver'))}
            for name, pid in runner.node_pids().items():
                # A node and the processes it started (the synthesis node's scene and stream
                # processes).
                try:
                    top = psutil.Process(pid)
                    pids += [(name, p.pid) for p in [top] + top.children(recursive=True)]
                except psutil.Error:
                    continue
            for name, pid in pids:
                if pid not in procs:
                    try:
                        procs[pid] = psutil.Process(pid)
                        procs[pid].cpu_percent(None)
                    except psutil.Error:
                        pass
                    continue
                try:
                    share = procs[pid].cpu_percent(None)
                    mem = procs[pid].memory_info().rss / 2 ** 20
                except psutil.Error:
                    continue
                cpu += share
                rss += mem
                role = roles.get(pid, name)
                self.pid_names[pid] = role
                by_node[role] = by_node.get(role, 0.0) + share
                mem_by_node[role] = mem_by_node.get(role, 0.0) + mem
            self.samples.append({'t': el, 'cpu': cpu, 'rss_mb': rss, 'by_node': by_node,
                                 'mem_by_node': mem_by_node})


def _sched_trace(watch: _Watch, stop: threading.Event, seconds: float, tmp: str,
                 into: Dict[str, object]) -> None:
    """Record the scheduler in the middle of the measured window (a thread of live_bench)."""
    window = watch.window
    start = window[0] + max(0.0, (window[1] - window[0] - seconds) / 2)
    while not stop.wait(0.2):
        runner = watch.runner
        if runner is not None and runner.t0 is not None and runner.elapsed() >= start:
            break
    else:
        return
    data = str(Path(tmp) / 'sched.data')
    proc, why = sched_trace.record(seconds, data)
    if proc is None:
        into['error'] = why
        return
    into['text'], err = sched_trace.finish(proc, data, seconds + 90.0)
    if err:
        into['error'] = err


def live_bench(characters: int, duration_s: int, warmup_s: int, policy=None, model=None,
               params: Optional[List[str]] = None, rt_priority: int = 0,
               sched_trace_s: float = 0.0) -> Dict[str, object]:
    """
    Run the graph via the scene runner and return the ``mcis bench live`` record.

    ``params`` are ``[NODE:]NAME=VALUE`` overrides as ``mcis scene --param`` takes them.
    ``sched_trace_s`` > 0 also records the kernel's scheduler for that many seconds in the
    middle of the measured window and adds ``probe_waits`` (:mod:`mcis_ros.ros.sched_trace`).
    """
    try:
        parsed = [scene_runner.parse_param(p) for p in params or []]
    except ValueError as exc:
        raise BenchError(f'--param: {exc}') from exc
    namespace = 'mcis'
    params_file, overrides, resolved = scene_runner.configure(
        namespace=namespace, characters=characters, policy=policy,
        model=str(model) if model else None, parameters=parsed)
    fps = float(resolved['synthesis']['fps'])
    window = (float(warmup_s), float(duration_s))
    watch = _Watch(window)
    # The probe times the joint states of every 8th character (c0, c8, ...) and reads the
    # rest from the synthesis node's diagnostics: subscribing to all 1920 messages a second
    # of 64 characters would load the machine that is being measured.
    sampled = {f'c{i}' for i in range(0, characters, PROBE_EVERY)}

    def accept(topic: str) -> bool:
        # The runner itself takes one character's joint states, until the first (the start
        # of streaming; the watch drops it then).
        if topic.endswith('/joint_states'):
            return topic.split('/')[-2] == 'c0'
        return not topic.endswith(('/trajectory', '/markers', '/robot_description',
                                   '/clip_roots', '/clip_motion'))

    with tempfile.TemporaryDirectory(prefix='mcis_bench_') as tmp:
        overrides_file = scene_runner.write_overrides(overrides, namespace, Path(tmp), resolved)
        runner = scene_runner.SceneRunner(
            params_file, overrides_file, namespace, scene_runner.NODES, float(duration_s), [],
            None, 300.0, 0, fps, on_message=watch.on_message, topic_filter=accept)
        watch.runner = runner
        stop = threading.Event()
        sampler = threading.Thread(target=watch.sample, args=(stop,), daemon=True)
        sampler.start()
        probes = start_probes(namespace, sorted(sampled), Path(tmp), duration_s, rt_priority)
        trace: Dict[str, object] = {}
        tracer = None
        if sched_trace_s > 0:
            tracer = threading.Thread(target=_sched_trace, daemon=True,
                                      args=(watch, stop, sched_trace_s, tmp, trace))
            tracer.start()
        summary = run_probed(runner, probes)
        stop.set()
        sampler.join(timeout=3.0)
        probe_waits = None
        if tracer is not None:
            tracer.join(timeout=sched_trace_s + 120.0)
            probe_waits = _probe_waits(trace, watch, probes, sched_trace_s)
        probed = probe_rows(probes, 'normal', runner.t0, window)
        if probed is None:
            probed = np.zeros((0, 3), np.int64)
        probed_rt = probe_rows(probes, 'rt', runner.t0, window)
    if not summary['ok'] and summary.get('error'):
        raise BenchError(f'live run failed: {summary["error"]}')
    record = {'characters': characters, 'duration_s': duration_s, 'warmup_s': warmup_s}
    record.update(_measures(watch, summary, resolved, fps, probed, probed_rt, rt_priority))
    if sched_trace_s > 0:
        record['probe_waits'] = probe_waits
    return record


def _measures(watch: _Watch, summary: Dict[str, object], resolved, fps: float,
              probed: np.ndarray, probed_rt: Optional[np.ndarray],
              rt_priority: int) -> Dict[str, object]:
    """Return the measured fields of the live record (window, probes, samples, summary)."""
    window = watch.window
    start, end = watch.marks.get('start', {}), watch.marks.get('end', {})

    def delta(key):
        """Return the growth of a synthesis counter over the window; None if not seen twice."""
        if key not in start or key not in end:
            return None  # a diagnostics message missed at one end: unknown, not 0
        try:
            return int(end[key]) - int(start[key])
        except ValueError:
            return None

    t_start, t_end = float(start.get('t', window[0])), float(end.get('t', window[1]))
    frames = delta('next_frame')
    rtf = (frames / fps) / (t_end - t_start) if frames is not None and t_end > t_start else None
    inside = [x for x in watch.samples if window[0] <= x['t'] <= window[1]]
    callback_ms = (probed[:, 2] - probed[:, 0]) / 1e6
    delivery_ms = (probed[:, 1] - probed[:, 0]) / 1e6
    if not len(probed):
        # A latency of no messages is unknown, not 0 ms: say so, and report null.
        print('mcis bench live: the latency probe received no joint state in the measured '
              'window; its latencies are null', file=sys.stderr, flush=True)
    if probed_rt is not None and len(probed_rt):
        rt_ms = (probed_rt[:, 2] - probed_rt[:, 0]) / 1e6
        rt = {'joint_state_latency_rt_ms_p50': pct(rt_ms, 50),
              'joint_state_latency_rt_ms_p99': pct(rt_ms, 99),
              'joint_state_delivery_rt_ms_p99': pct((probed_rt[:, 1] - probed_rt[:, 0]) / 1e6,
                                                    99)}
    else:
        rt = dict.fromkeys(('joint_state_latency_rt_ms_p50', 'joint_state_latency_rt_ms_p99',
                            'joint_state_delivery_rt_ms_p99'))
    rss = [x['rss_mb'] for x in inside] or [0.0]
    return {
        'measured_s': round(t_end - t_start, 1),
        'realtime_factor': None if rtf is None else round(rtf, 3),
        'underruns': delta('underruns'),
        'clip_compute_ms_p50': float(end.get('clip_compute_ms_p50', 'nan')),
        'clip_compute_ms_p99': float(end.get('clip_compute_ms_p99', 'nan')),
        # the synthesis node's per-clip protocol besides the step, median ms per clip (its
        # last 200 clips): the clustering plan, room in the stream buffer, the planner's
        # decisions, the clip's root tracks going out (clip_roots, the planner's input; after
        # the resume file is written)
        'clip_wait_ms_p50': {k: float(end.get(f'wait_{k}_ms_p50', 'nan'))
                             for k in ('plan', 'room', 'decisions', 'roots')},
        'joint_state_latency_ms_p50': pct(callback_ms, 50),
        'joint_state_latency_ms_p99': pct(callback_ms, 99),
        'joint_state_delivery_ms_p99': pct(delivery_ms, 99),
        'joint_states_timed': int(len(probed)),
        **rt, 'rt_probe_priority': rt_priority if probed_rt is not None else 0,
        # the synthesis node's own view (its diagnostics at the end of the window): how late
        # the stream process woke for a frame, how long publishing one frame took, and its
        # SCHED_FIFO priority (0: normal scheduling, asked for or not)
        'stream_wake_ms_p99': float(end.get('publish_delay_ms_p99', 'nan')),
        'stream_publish_ms_p99': float(end.get('stream_publish_ms_p99', 'nan')),
        'stream_fifo_priority': int(end.get('stream_fifo_priority', 0) or 0),
        'cpu_percent': round(float(np.median([x['cpu'] for x in inside] or [0.0])), 1),
        # per node; the synthesis node's generation (scene) and stream processes on their own
        'cpu_percent_by_node': {
            name: round(float(np.median([x['by_node'].get(name, 0.0) for x in inside])), 1)
            for name in sorted({n for x in inside for n in x['by_node']})},
        'rss_mb': round(float(np.median(rss)), 1),
        'rss_mb_first': round(float(rss[0]), 1), 'rss_mb_last': round(float(rss[-1]), 1),
        # where memory grows: each process's resident MB at the first, the middle and the last
        # sample of the measured window
        'rss_mb_by_node': {
            name: [round(float(x['mem_by_node'].get(name, 0.0)), 1)
                   for x in (inside[0], inside[len(inside) // 2], inside[-1])]
            for name in sorted({n for x in inside for n in x['mem_by_node']})}
        if inside else {},
        'cluster_fallbacks': delta('cluster_fallbacks'), 'undecided': delta('undecided'),
        # frames at which the stream stopped generation for the subscribers (yielding)
        'generation_yields': delta('generation_yields'),
        # trajectory bursts the synthesis node held back from a due frame (trajectory_quiet_ms)
        'trajectory_holds': delta('trajectory_holds'),
        'restarts': sum(n['restarts'] for n in summary['nodes'].values()),
        'policy': resolved['planner']['policy'],
        'sample_steps': resolved['synthesis']['sample_steps'],
        'sample_spacing': resolved['synthesis']['sample_spacing'],
        'adaptive_steps': resolved['synthesis']['adaptive_steps'],
        'steps_min': min(watch.steps_seen) if watch.steps_seen else None,
        'steps_median': (float(np.median(watch.steps_seen)) if watch.steps_seen else None),
        # clips the fast model (synthesis:fast_model, a distilled student) generated in the
        # window, and its DDIM steps (0: none loaded)
        'fast_clips': delta('fast_clips'), 'clips': delta('clips'),
        'fast_model_steps': int(end.get('fast_model_steps', 0) or 0),
    }


def start_probes(namespace: str, ids: List[str], tmp: Path, duration_s: int,
                 rt_priority: int) -> Dict[str, Tuple[Path, subprocess.Popen]]:
    """
    Start the latency probes: {'normal' | 'rt': (their output file, process)}.

    The probe is a subscriber process of its own, as an avatar controller is; a second one
    on SCHED_FIFO (``rt_priority`` > 0), as a real-time controller runs, takes the same
    messages without the subscriber's own wait for a core.
    """
    env = dict(os.environ)
    env.update({k: v for k, v in transport_environment(env).items() if k not in env})
    probes = {}
    for key, priority in (('normal', 0), ('rt', rt_priority)):
        if key == 'rt' and not priority:
            continue
        out = tmp / f'latency_{key}.npy'
        probes[key] = (out, subprocess.Popen(
            [sys.executable, '-m', 'mcis_ros.ros.probe', '--namespace', namespace,
             '--ids', ','.join(ids), '--out', str(out),
             '--max-seconds', str(duration_s + 600), '--priority', str(priority)],
            env=env))
    return probes


def _probe_waits(trace: Dict[str, object], watch: _Watch, probes, seconds: float):
    """Return the scheduler trace's summary for the normal probe, or None (said why)."""
    if not trace.get('text'):
        print(f'mcis bench live: no scheduler trace: '
              f'{trace.get("error", "the run ended before it")}', file=sys.stderr, flush=True)
        return None
    names = dict(watch.pid_names)
    names[os.getpid()] = 'bench runner'
    if 'rt' in probes:
        names[probes['rt'][1].pid] = 'real-time probe'
    waits = sched_trace.summarize(sched_trace.parse_timehist(trace['text']),
                                  probes['normal'][1].pid, names)
    waits['trace_s'] = seconds
    return waits


def run_probed(runner, probes: Dict[str, Tuple[Path, subprocess.Popen]]) -> Dict[str, object]:
    """Run the scene runner (its progress lines to stderr), then stop the probes."""
    try:
        # stdout carries only the JSON record
        with contextlib.redirect_stdout(sys.stderr):
            return runner.run()
    finally:
        stop_probes(probes)


def stop_probes(probes: Dict[str, Tuple[Path, subprocess.Popen]]) -> None:
    """Stop the probes of :func:`start_probes` (SIGINT: each writes its file), kill a hung one."""
    for _, proc in probes.values():
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            proc.kill()


def probe_rows(probes, key: str, t0: Optional[float],
               window: Tuple[float, float]) -> Optional[np.ndarray]:
    """Return the probe's rows inside the window; None when it did not run."""
    if key not in probes or probes[key][1].returncode == 3:
        return None  # not asked for, or SCHED_FIFO refused (the probe said so)
    path = probes[key][0]
    got = np.load(path) if path.is_file() else np.zeros((0, 3), np.int64)
    if t0 is not None and len(got):
        epoch_offset_ns = time.time_ns() - time.monotonic_ns()
        t0_ns = int(t0 * 1e9) + epoch_offset_ns
        inside = ((got[:, 0] >= t0_ns + int(window[0] * 1e9))
                  & (got[:, 0] <= t0_ns + int(window[1] * 1e9)))
        got = got[inside]
    return got
