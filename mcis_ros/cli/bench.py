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

"""``mcis bench``: measured speed of the model, the scene and the live graph (JSON)."""

import json
from pathlib import Path
import platform
import statistics
import sys
import time
from typing import Dict, List, Optional

from mcis_ros.cli.common import (
    CliError, display_path, fifo_priority, non_negative_int, positive_int, print_json)
from mcis_ros.core import paths
from mcis_ros.core.config import MODEL_BACKENDS, SPACINGS
import numpy as np

STEPS_TABLE = (2, 4, 6, 8, 10, 16, 25, 50)


def register(sub) -> None:
    """Add ``mcis bench`` and its subcommands."""
    p = sub.add_parser('bench', help='measure speed (JSON)',
                       description='Benchmarks. Timings are medians after warm-up; say which '
                                   'machine they come from.')
    bsub = p.add_subparsers(dest='bench_command', metavar='SUBCOMMAND')
    bsub.required = True
    m = bsub.add_parser(
        'model', help='one pair, one clip: ms per clip and real-time factor',
        description='Time the generation of the next clip of ONE pair (batch 1) through the '
                    'live clip protocol (inpainted prefix, smoothness guidance), chaining '
                    'clips; report the median over --clips clips after --warmup clips. '
                    'realtime_factor_pair = clip seconds / compute seconds. With --table, '
                    'repeat for several DDIM step counts and add quality metrics of '
                    '`mcis eval model` (16 pairs x 10 s vs the test takes).')
    m.add_argument('--model', type=Path, default=None, help='model stem (default: shipped)')
    m.add_argument('--steps', type=positive_int, default=None, help='DDIM steps')
    m.add_argument('--spacing', choices=SPACINGS, default=None,
                   help="DDIM timestep spacing (default: the model's own)")
    m.add_argument('--clips', type=positive_int, default=20, help='timed clips (default 20)')
    m.add_argument('--warmup', type=non_negative_int, default=3, help='untimed clips first')
    m.add_argument('--threads', type=positive_int, default=2, help='torch threads (default 2)')
    _backend_arg(m)
    m.add_argument('--table', action='store_true',
                   help=f'steps/quality table over steps {", ".join(map(str, STEPS_TABLE))}')
    m.add_argument('--json', action='store_true', help='print JSON')
    m.set_defaults(func=_bench_model)
    t = bsub.add_parser(
        'train', help='seconds per training iteration of the shipped configuration',
        description='Run --iterations optimisation steps of the default training setup (no '
                    'files written) and report the median seconds per iteration and the '
                    'projected wall time of the default run.')
    t.add_argument('--iterations', type=positive_int, default=100)
    t.add_argument('--threads', type=positive_int, default=2)
    t.add_argument('--json', action='store_true')
    t.set_defaults(func=_bench_train)
    lv = bsub.add_parser(
        'live', help='the real graph: real-time factor, underruns, latency, CPU, memory',
        description='Run the real node graph (synthesis, clustering, planner, visualizer over '
                    'real DDS, as `mcis scene`) with N characters for --duration seconds of '
                    'streaming and measure, after --warmup seconds: realtime_factor (seconds '
                    'of motion streamed per wall second), underruns (frames due but not '
                    'generated), clip compute time p50/p99, joint-state latency p50/p99 '
                    '(callback time in a subscriber process of its own, mcis_ros.ros.probe, '
                    'minus the due time of the frame in header.stamp, every 8th character; '
                    'delivery: the middleware receive time instead), '
                    'CPU percent and resident memory summed over the four node processes and '
                    'the processes they start (the scene process of the synthesis node).')
    lv.add_argument('--characters', type=positive_int, required=True)
    lv.add_argument('--duration', type=positive_int, default=60, help='seconds streamed')
    lv.add_argument('--warmup', type=non_negative_int, default=10, help='seconds not measured')
    lv.add_argument('--policy', choices=('learned', 'random', 'keep'), default=None,
                    help='planner policy (default: as in the YAML, learned)')
    lv.add_argument('--model', default=None, help='model stem (default: shipped)')
    lv.add_argument('--param', action='append', default=[], metavar='[NODE:]NAME=VALUE',
                    help='parameter override, as mcis scene --param')
    _priority_args(lv, None, 0)
    lv.add_argument('--sched-trace', type=non_negative_int, default=0, metavar='S',
                    help='also record the kernel scheduler (perf sched record -a; root or '
                         'kernel.perf_event_paranoid <= -1) for S seconds in the middle of '
                         'the measured window and add probe_waits: how long the latency '
                         "probe's threads waited for a CPU and what ran meanwhile "
                         '(mcis_ros.ros.sched_trace; default 0: no trace)')
    lv.add_argument('--json', action='store_true')
    lv.set_defaults(func=_bench_live)
    pl = bsub.add_parser(
        'planner', help='time of one planner decision per cluster',
        description='Time LearnedPlanner.decide (observation + MLP) for one 4-cluster, '
                    'median and p99 over --repeats calls.')
    pl.add_argument('--planner', type=Path, default=None, help='planner stem (default shipped)')
    pl.add_argument('--repeats', type=positive_int, default=2000)
    pl.add_argument('--json', action='store_true')
    pl.set_defaults(func=_bench_planner)
    ms = bsub.add_parser(
        'messages', help='building + serializing the stream messages: plain vs. pre-serialized',
        description='Time one JointState (69 joints) and one 30-point JointTrajectory from '
                    'joint values to serialized bytes, the plain way (build the message, '
                    'rclpy serializes it) and with the pre-serialized templates the synthesis '
                    'node publishes (mcis_ros/ros/serialized.py); median microseconds over '
                    '--repeats.')
    ms.add_argument('--repeats', type=positive_int, default=2000)
    ms.add_argument('--json', action='store_true')
    ms.set_defaults(func=_bench_messages)
    be = bsub.add_parser(
        'backends', help="the denoiser's forward: torch vs. ONNX Runtime, by batch and threads",
        description='Time one denoiser forward (the live window, 40 frames per person) for '
                    'batches of pairs on each installed backend and thread count, in the same '
                    'run; median ms of --repeats timings; count its FLOPs '
                    '(torch.utils.flop_counter) and report the rate achieved.')
    be.add_argument('--pairs', type=positive_int, action='append', default=None,
                    help='batch of pairs (repeatable; default 2 8 32 64 128)')
    be.add_argument('--threads', type=positive_int, action='append', default=None,
                    help='threads (repeatable; default 1 2)')
    be.add_argument('--repeats', type=positive_int, default=5)
    be.add_argument('--json', action='store_true')
    be.set_defaults(func=_bench_backends)
    sc = bsub.add_parser(
        'scene', help='offline scene steps: ms per clip, batched vs. sequential',
        description='Time InteractionScene.step (the work of the live synthesis worker: '
                    'generation and the batched IK that turns a clip into joint values) for N '
                    'characters, batched and sequential; median of --repeats runs.')
    sc.add_argument('--characters', type=positive_int, action='append', default=None,
                    help='N (repeatable; default 4 8 16 32 64 128 256)')
    sc.add_argument('--clips', type=positive_int, default=3)
    sc.add_argument('--repeats', type=positive_int, default=3)
    sc.add_argument('--sequential-max', type=positive_int, default=64,
                    help='largest N also timed sequentially (default 64)')
    _backend_arg(sc)
    sc.add_argument('--json', action='store_true')
    sc.set_defaults(func=_bench_scene)
    al = bsub.add_parser(
        'all', help='model, scene and live benchmarks -> docs/performance.md (make bench)',
        description='Run the model, scene and live benchmarks for N in 4..256, a 600 s live run '
                    'at 64 characters, the quality check at 64 characters against the '
                    'sequential full-step reference, and a profile; write docs/performance.md '
                    'with a table and a plot of per-character cost against N.')
    al.add_argument('--out', type=Path, default=Path('docs/performance.md'))
    al.add_argument('--live-seconds', type=positive_int, default=30,
                    help='streamed seconds per live run (default 30)')
    al.add_argument('--long-seconds', type=positive_int, default=600,
                    help='length of the 64-character run (default 600; 0 skips it)')
    al.add_argument('--repeats', type=positive_int, default=3)
    _priority_args(al, None, 50)
    al.set_defaults(func=_bench_all)


def _backend_arg(parser) -> None:
    parser.add_argument('--backend', choices=MODEL_BACKENDS, default='torch',
                        help="the denoiser's inference backend (default torch; onnxruntime "
                             'needs pip install mcis_ros[onnx]; auto: ONNX Runtime if there)')


def _backend(name: str) -> str:
    """Return the concrete backend for ``name``; a missing package is a CLI error."""
    from mcis_ros.core.model.onnx_backend import BackendError, resolve_backend
    try:
        return resolve_backend(name)
    except BackendError as exc:
        raise CliError(str(exc)) from exc


def _priority_args(parser, stream: Optional[int], probe: int) -> None:
    """Add --stream-priority and --rt-probe-priority (SCHED_FIFO, 0: normal scheduling)."""
    parser.add_argument('--stream-priority', type=fifo_priority, default=stream,
                        help='synthesis:stream_priority of the runs (SCHED_FIFO priority of '
                             'the stream process; default: as configured, 50; refused '
                             'without CAP_SYS_NICE or an rtprio limit, then normal '
                             'scheduling)')
    parser.add_argument('--rt-probe-priority', type=fifo_priority, default=probe,
                        help='also time the joint states in a second probe on SCHED_FIFO at '
                             f'this priority, as a real-time controller runs (default '
                             f'{probe}; 0: no second probe)')


def _emit(out: Dict[str, object], pretty: bool) -> None:
    if pretty:
        print_json(out)
    else:
        print(json.dumps(out))


def machine() -> Dict[str, object]:
    """Return a description of this machine for benchmark reports."""
    import os
    import torch
    info = {'cpus': os.cpu_count(), 'platform': platform.platform(),
            'python': platform.python_version(), 'torch': torch.__version__,
            'torch_threads': torch.get_num_threads()}
    try:
        with open('/proc/cpuinfo') as fh:
            for line in fh:
                if line.startswith('model name'):
                    info['cpu'] = line.split(':', 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        import psutil
        info['memory_gb'] = round(psutil.virtual_memory().total / 2 ** 30, 1)
    except ImportError:
        pass
    return info


def time_pair_clips(bundle, steps: Optional[int], clips: int, warmup: int,
                    seed: int = 0, spacing: Optional[str] = None,
                    backend: str = 'torch') -> List[float]:
    """Return the wall ms of each timed next-clip call for one pair (live protocol)."""
    import torch
    from mcis_ros.core.config import GuidanceConfig
    from mcis_ros.core.interaction.guidance import InteractionGuidance
    from mcis_ros.core.motion.representation import heading_frame
    from mcis_ros.core.sampler.clips import PairClipSampler
    sampler = PairClipSampler(bundle, steps=steps, spacing=spacing, backend=backend)
    k = sampler.clip.prefix_frames
    guide = InteractionGuidance(GuidanceConfig(), bundle.normalizer, k)

    def guidance(x0, i, t, ctx):
        free = torch.from_numpy((~ctx.observed_mask).astype(np.float32))
        return guide.apply(x0, None, None, free)

    gen = torch.Generator().manual_seed(seed)
    feats = sampler.first_clip(heading_frame(np.zeros((1, 3)), np.zeros(1)), gen)
    times = []
    for n in range(warmup + clips):
        hist = feats[:, -k:]
        t0 = time.perf_counter()
        feats = sampler.next_clip(hist[:, :, 0], hist[:, :, 1], gen, guidance)
        dt = (time.perf_counter() - t0) * 1000.0
        if n >= warmup:
            times.append(dt)
    return times


def _load(stem):
    from mcis_ros.core.model.checkpoint import CheckpointError, load_bundle
    try:
        return load_bundle(stem or paths.find(paths.DEFAULT_MODEL)), str(
            stem or paths.find(paths.DEFAULT_MODEL))
    except (CheckpointError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from exc


def model_timing(bundle, steps, clips, warmup, spacing=None,
                 backend='torch') -> Dict[str, object]:
    """Return the ``mcis bench model`` record for one step count."""
    times = time_pair_clips(bundle, steps, clips, warmup, spacing=spacing, backend=backend)
    clip = bundle.clip_cfg
    ms = statistics.median(times)
    return {'clip_frames': clip.clip_frames, 'prefix_frames': clip.prefix_frames,
            'steps': int(steps or bundle.diffusion_cfg.sample_steps),
            'spacing': spacing or bundle.diffusion_cfg.sample_spacing,
            'ms_per_pair_clip': round(ms, 3),
            'ms_per_pair_clip_p90': round(float(np.percentile(times, 90)), 3),
            'realtime_factor_pair': round((clip.clip_frames / clip.fps) / (ms / 1000.0), 2),
            'clips_timed': len(times), 'backend': backend}


def _bench_model(args) -> int:
    import torch
    torch.set_num_threads(args.threads)
    bundle, stem = _load(args.model)
    if not args.table:
        out = model_timing(bundle, args.steps, args.clips, args.warmup, args.spacing,
                           _backend(args.backend))
        out.update(model=stem, machine=machine())
        _emit(out, args.json)
        return 0
    from mcis_ros.cli.eval import model_report
    from mcis_ros.core.motion.dataset import load_motion_set, load_split
    data = load_motion_set(paths.find(paths.DEFAULT_DATA))
    split = load_split(paths.find(paths.DEFAULT_SPLIT))
    rows = []
    for steps in STEPS_TABLE:
        row = model_timing(bundle, steps, max(5, args.clips // 2), args.warmup, args.spacing)
        report, _ = model_report(bundle, data, split, pairs=16, seconds=10.0, steps=steps,
                                 threads=args.threads, spacing=args.spacing)
        for key in ('frechet_distance', 'foot_skate', 'transition_smoothness',
                    'penetration_rate', 'partner_distance_mean_m', 'bone_length_cv'):
            row[key] = report[key]['model']
            row[f'{key}_data'] = report[key]['data']
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = {'model': stem, 'machine': machine(), 'rows': rows}
    if args.json:
        print_json(out)
    return 0


def train_timing(iterations: int, threads: int) -> Dict[str, object]:
    """Return the median seconds per training iteration of the default setup, and projection."""
    import tempfile

    import torch
    from mcis_ros.core.config import (
        ClipConfig, DiffusionConfig, LossConfig, ModelConfig, TrainConfig)
    from mcis_ros.core.model.train import Trainer, TrainSetup
    from mcis_ros.core.motion.dataset import load_motion_set, load_split
    torch.set_num_threads(threads)
    data = load_motion_set(paths.find(paths.DEFAULT_DATA))
    split = load_split(paths.find(paths.DEFAULT_SPLIT))
    train_cfg = TrainConfig(threads=threads)
    setup = TrainSetup(ModelConfig(), DiffusionConfig(), ClipConfig(), LossConfig(), train_cfg)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(setup, data.subset(split['train'][:2]), None, tmp)
        for _ in range(5):
            trainer.step()
        times = []
        for _ in range(iterations):
            t0 = time.perf_counter()
            trainer.step()
            times.append(time.perf_counter() - t0)
    s = statistics.median(times)
    return {'seconds_per_iteration': round(s, 4), 'iterations_timed': len(times),
            'default_iterations': train_cfg.iterations,
            'projected_minutes': round(s * train_cfg.iterations / 60.0, 1),
            'batch_size': train_cfg.batch_size, 'threads': threads}


def _bench_train(args) -> int:
    out = train_timing(args.iterations, args.threads)
    out['machine'] = machine()
    _emit(out, args.json)
    return 0


def live_bench(characters: int, duration_s: int, warmup_s: int, policy=None, model=None,
               params: Optional[List[str]] = None, rt_priority: int = 0,
               sched_trace_s: float = 0.0) -> Dict[str, object]:
    """
    Run the graph via the scene runner and return the ``mcis bench live`` record.

    ``sched_trace_s`` > 0 also records the kernel's scheduler for that many seconds in the
    middle of the measured window and adds ``probe_waits`` (:mod:`mcis_ros.ros.sched_trace`).
    """
    import contextlib
    import os
    import signal
    import subprocess
    import tempfile
    import threading

    import psutil
    from mcis_ros.cli import scene as scene_cli
    from mcis_ros.cli.main import build_parser

    argv = ['scene', '--characters', str(characters), '--duration', str(duration_s)]
    if policy:
        argv += ['--policy', policy]
    if model:
        argv += ['--model', str(model)]
    for p in params or []:
        argv += ['--param', p]
    ns = build_parser().parse_args(argv)
    params_file, overrides, resolved = scene_cli.configure(ns)
    fps = float(resolved['synthesis']['fps'])
    window = (float(warmup_s), float(duration_s))

    class Runner(scene_cli.SceneRunner):
        """The scene runner, also timing every joint state and sampling the processes."""

        samples: List[Dict[str, float]] = []
        marks: Dict[str, Dict[str, str]] = {}
        steps_seen: List[int] = []  # DDIM steps of the synthesis node, once a diagnostic
        pid_names: Dict[int, str] = {}  # the graph's processes by pid (for the sched trace)

        def _on_message(self, topic, type_name, data, t_ns):
            super()._on_message(topic, type_name, data, t_ns)
            if topic.endswith('/joint_states') and self.t0 is not None:
                # The first joint state starts the clock; after it the runner takes none:
                # every subscriber of a frame adds to the wait of the probe for a core.
                self.graph.drop(topic)
            if topic == '/diagnostics' and self.t0 is not None:
                el = time.monotonic() - self.t0
                status = self.statuses.get(scene_cli.SYNTHESIS_STATUS)
                if status:
                    key = 'start' if el < window[0] else 'end'
                    if key == 'start' or el <= window[1] + 1.5:
                        self.marks[key] = dict(status, t=str(el))
                    if key == 'end' and el <= window[1] and 'sample_steps' in status:
                        self.steps_seen.append(int(status['sample_steps']))

    def sample(runner, stop):
        procs = {}
        while not stop.wait(1.0):
            if runner.t0 is None:
                continue
            el = time.monotonic() - runner.t0
            cpu = rss = 0.0
            pids = []
            by_node: Dict[str, float] = {}
            mem_by_node: Dict[str, float] = {}
            # the synthesis node's children by the pids in its diagnostics
            status = runner.statuses.get(scene_cli.SYNTHESIS_STATUS) or {}
            roles = {int(status.get(k, 0) or 0): role for k, role in
                     (('generation_pid', 'synthesis/generation'),
                      ('stream_pid', 'synthesis/stream'))}
            for name, child in runner.children.items():
                if not child.running:
                    continue
                # A node and the processes it started (the synthesis node's scene and stream
                # processes).
                try:
                    top = psutil.Process(child.proc.pid)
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
                runner.pid_names[pid] = role
                by_node[role] = by_node.get(role, 0.0) + share
                mem_by_node[role] = mem_by_node.get(role, 0.0) + mem
            runner.samples.append({'t': el, 'cpu': cpu, 'rss_mb': rss, 'by_node': by_node,
                                   'mem_by_node': mem_by_node})

    with tempfile.TemporaryDirectory(prefix='mcis_bench_') as tmp:
        overrides_file = scene_cli.write_overrides(overrides, ns.namespace, Path(tmp))
        runner = Runner(params_file, overrides_file, ns.namespace, scene_cli.NODES,
                        float(duration_s), [], None, 300.0, 0, fps)
        # The probe times the joint states of every 8th character (c0, c8, ...) and reads
        # the rest from the synthesis node's diagnostics: subscribing to all 1920 messages
        # a second of 64 characters would load the machine that is being measured.
        sampled = {f'c{i}' for i in range(0, characters, 8)}

        def accept(topic: str) -> bool:
            # The runner itself takes one character's joint states, until the first (the
            # start of streaming; _on_message drops it then).
            if topic.endswith('/joint_states'):
                return topic.split('/')[-2] == 'c0'
            return not topic.endswith(('/trajectory', '/markers', '/robot_description'))

        runner.topic_filter = accept
        stop = threading.Event()
        sampler = threading.Thread(target=sample, args=(runner, stop), daemon=True)
        sampler.start()
        # The latency probe: a subscriber process of its own, as an avatar controller is.
        from mcis_ros.ros.qos import transport_environment
        env = dict(os.environ)
        env.update({k: v for k, v in transport_environment(env).items() if k not in env})
        # A second one on SCHED_FIFO (rt_priority > 0), as a real-time controller runs: the
        # same messages, without the subscriber's own wait for a core.
        probes = {}
        for key, priority in (('normal', 0), ('rt', rt_priority)):
            if key == 'rt' and not priority:
                continue
            out = Path(tmp) / f'latency_{key}.npy'
            probes[key] = (out, subprocess.Popen(
                [sys.executable, '-m', 'mcis_ros.ros.probe', '--namespace', ns.namespace,
                 '--ids', ','.join(sorted(sampled)), '--out', str(out),
                 '--max-seconds', str(duration_s + 600), '--priority', str(priority)],
                env=env))
        trace: Dict[str, object] = {}
        tracer = None
        if sched_trace_s > 0:
            tracer = threading.Thread(target=_sched_trace, daemon=True,
                                      args=(runner, stop, window, sched_trace_s, tmp, trace))
            tracer.start()
        try:
            # the runner's progress lines go to stderr: stdout carries only the JSON record
            with contextlib.redirect_stdout(sys.stderr):
                summary = runner.run()
        finally:
            for _, proc in probes.values():
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=10.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
        stop.set()
        sampler.join(timeout=3.0)
        if tracer is not None:
            tracer.join(timeout=sched_trace_s + 120.0)
            probe_waits = None
            if trace.get('text'):
                from mcis_ros.ros import sched_trace
                names = dict(runner.pid_names)
                names[os.getpid()] = 'bench runner'
                if 'rt' in probes:
                    names[probes['rt'][1].pid] = 'real-time probe'
                probe_waits = sched_trace.summarize(sched_trace.parse_timehist(trace['text']),
                                                    probes['normal'][1].pid, names)
                probe_waits['trace_s'] = sched_trace_s
            else:
                print(f'mcis bench live: no scheduler trace: '
                      f'{trace.get("error", "the run ended before it")}',
                      file=sys.stderr, flush=True)
        epoch_offset_ns = time.time_ns() - time.monotonic_ns()

        def rows(key):
            """Return the probe's rows inside the window; None when it did not run."""
            if key not in probes or probes[key][1].returncode == 3:
                return None  # not asked for, or SCHED_FIFO refused (the probe said so)
            path = probes[key][0]
            got = np.load(path) if path.is_file() else np.zeros((0, 3), np.int64)
            if runner.t0 is not None and len(got):
                t0_ns = int(runner.t0 * 1e9) + epoch_offset_ns
                inside = ((got[:, 0] >= t0_ns + int(window[0] * 1e9))
                          & (got[:, 0] <= t0_ns + int(window[1] * 1e9)))
                got = got[inside]
            return got

        probed = rows('normal')
        if probed is None:
            probed = np.zeros((0, 3), np.int64)
        probed_rt = rows('rt')
    if not summary['ok'] and summary.get('error'):
        raise CliError(f'live run failed: {summary["error"]}')
    start, end = runner.marks.get('start', {}), runner.marks.get('end', {})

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
    inside = [x for x in runner.samples if window[0] <= x['t'] <= window[1]]
    callback_ms = (probed[:, 2] - probed[:, 0]) / 1e6
    delivery_ms = (probed[:, 1] - probed[:, 0]) / 1e6
    if not len(probed):
        # A latency of no messages is unknown, not 0 ms: say so, and report null.
        print('mcis bench live: the latency probe received no joint state in the measured '
              'window; its latencies are null', file=sys.stderr, flush=True)
    if probed_rt is not None and len(probed_rt):
        rt_ms = (probed_rt[:, 2] - probed_rt[:, 0]) / 1e6
        rt = {'joint_state_latency_rt_ms_p50': _pct(rt_ms, 50),
              'joint_state_latency_rt_ms_p99': _pct(rt_ms, 99),
              'joint_state_delivery_rt_ms_p99': _pct((probed_rt[:, 1] - probed_rt[:, 0]) / 1e6,
                                                     99)}
    else:
        rt = dict.fromkeys(('joint_state_latency_rt_ms_p50', 'joint_state_latency_rt_ms_p99',
                            'joint_state_delivery_rt_ms_p99'))
    rss = [x['rss_mb'] for x in inside] or [0.0]
    return {
        'characters': characters, 'duration_s': duration_s, 'warmup_s': warmup_s,
        'measured_s': round(t_end - t_start, 1),
        'realtime_factor': None if rtf is None else round(rtf, 3),
        'underruns': delta('underruns'),
        'clip_compute_ms_p50': float(end.get('clip_compute_ms_p50', 'nan')),
        'clip_compute_ms_p99': float(end.get('clip_compute_ms_p99', 'nan')),
        'joint_state_latency_ms_p50': _pct(callback_ms, 50),
        'joint_state_latency_ms_p99': _pct(callback_ms, 99),
        'joint_state_delivery_ms_p99': _pct(delivery_ms, 99),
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
        'steps_min': min(runner.steps_seen) if runner.steps_seen else None,
        'steps_median': (float(np.median(runner.steps_seen)) if runner.steps_seen else None),
        **({'probe_waits': probe_waits} if sched_trace_s > 0 else {}),
    }


def _sched_trace(runner, stop, window, seconds: float, tmp: str, into: Dict[str, object]):
    """Record the scheduler in the middle of the measured window (a thread of live_bench)."""
    from mcis_ros.ros import sched_trace
    start = window[0] + max(0.0, (window[1] - window[0] - seconds) / 2)
    while not stop.wait(0.2):
        if runner.t0 is not None and time.monotonic() - runner.t0 >= start:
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


def _with_stream_priority(params: List[str], value: Optional[int]) -> List[str]:
    """Return ``params`` with synthesis:stream_priority unless None (a --param given wins)."""
    if value is not None and \
            not any(p.split('=')[0].endswith('stream_priority') for p in params):
        return list(params) + [f'synthesis:stream_priority={value}']
    return list(params)


def _pct(values: np.ndarray, q: float) -> Optional[float]:
    """Return the q-th percentile rounded to µs, or None for no values (unknown, not 0)."""
    return round(float(np.percentile(values, q)), 3) if len(values) else None


def _bench_live(args) -> int:
    if args.sched_trace and args.sched_trace > args.duration - args.warmup:
        raise CliError(f'--sched-trace {args.sched_trace}: longer than the measured window '
                       f'({args.duration - args.warmup} s = --duration - --warmup)')
    if args.sched_trace:
        from mcis_ros.ros.sched_trace import perf_missing
        why = perf_missing()
        if why:
            raise CliError(f'--sched-trace: {why}')
    out = live_bench(args.characters, args.duration, args.warmup, args.policy, args.model,
                     _with_stream_priority(args.param, args.stream_priority),
                     args.rt_probe_priority, args.sched_trace)
    out['machine'] = machine()
    _emit(out, args.json)
    return 0


SIZES = (4, 8, 16, 32, 64, 128, 256)


def scene_timing(n: int, generation: str, clips: int, repeats: int, steps=None,
                 guidance: bool = True, backend: str = 'torch') -> Dict[str, object]:
    """Return the median ms per clip (and per character) of scene steps + batched IK."""
    from mcis_ros.cli.generate import build_scene
    from mcis_ros.core.motion.kinematics import inverse_kinematics_batch
    from mcis_ros.core.motion.urdf import pose_to_joint_positions
    per_clip = []
    for r in range(repeats):
        scene = build_scene(steps=steps, generation=generation, guidance=guidance, seed=r,
                            backend=backend)
        scene.reset(n)
        scene.step()
        for _ in range(clips):
            t0 = time.perf_counter()
            result = scene.step()
            ids = list(result.positions)
            root, rot = inverse_kinematics_batch([scene.characters[c].skeleton for c in ids],
                                                 np.stack([result.positions[c] for c in ids]))
            pose_to_joint_positions(scene.characters[ids[0]].skeleton, root, rot)
            per_clip.append((time.perf_counter() - t0) * 1000.0)
    ms = statistics.median(per_clip)
    clip_s = scene.sampler.clip.clip_frames / scene.sampler.clip.fps
    return {'characters': n, 'generation': generation, 'steps': scene.sampler.steps,
            'ms_per_clip': round(ms, 1), 'ms_per_character_clip': round(ms / n, 3),
            'capacity_realtime_factor': round(clip_s / (ms / 1000.0), 2),
            'groups': len(scene.groups), 'repeats': repeats, 'clips': clips,
            'backend': scene.sampler.backend}


def _bench_scene(args) -> int:
    import torch
    torch.set_num_threads(2)
    backend = _backend(args.backend)
    rows = []
    for n in args.characters or SIZES:
        for generation in ('batched', 'sequential'):
            if generation == 'sequential' and n > args.sequential_max:
                continue
            rows.append(scene_timing(n, generation, args.clips, args.repeats,
                                     backend=backend))
            print(json.dumps(rows[-1]), flush=True)
    if args.json:
        print_json({'rows': rows, 'machine': machine()})
    return 0


def profile_step(n: int = 64, clips: int = 2) -> str:
    """Return a cProfile summary (top functions by cumulative time) of scene steps."""
    import cProfile
    import io
    import pstats
    from mcis_ros.cli.generate import build_scene
    scene = build_scene(seed=0)
    scene.reset(n)
    scene.step()
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(clips):
        scene.step()
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats('cumulative').print_stats(18)
    lines = [ln for ln in out.getvalue().splitlines() if ln.strip()]
    start = next(i for i, ln in enumerate(lines) if ln.strip().startswith('ncalls'))
    keep = []
    for ln in lines[start:start + 19]:
        keep.append(ln.replace(str(Path.cwd()) + '/', '').rstrip())
    return '\n'.join(keep)


def quality_at(n: int, clips: int, seeds: int, generation: str, steps,
               spacing: Optional[str] = None) -> Dict[str, float]:
    """Return mean (and std) TS, HD and penetration over seeds of an n-character scene."""
    from mcis_ros.cli.eval import scene_metrics
    from mcis_ros.cli.generate import build_scene, make_policy, run_scene
    vals = {'ts': [], 'hd': [], 'penetration_rate': []}
    for seed in range(seeds):
        scene = build_scene(steps=steps, generation=generation, seed=seed, spacing=spacing)
        run_scene(scene, n, clips, make_policy('random', seed))
        m = scene_metrics(scene.to_sequence())
        for k in vals:
            vals[k].append(m[k])
    out = {k: float(np.mean(v)) for k, v in vals.items()}
    out.update({f'{k}_std': float(np.std(v)) for k, v in vals.items()})
    return out


def _plot_costs(scene_rows, live_rows, out: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    for gen, style in (('batched', 'o-'), ('sequential', 's--')):
        pts = [(r['characters'], r['ms_per_character_clip']) for r in scene_rows
               if r['generation'] == gen]
        if pts:
            ax.plot(*zip(*pts), style, label=f'scene step + IK, {gen}')
    pts = [(r['characters'], r['clip_compute_ms_p50'] / r['characters']) for r in live_rows
           if r.get('clip_compute_ms_p50') == r.get('clip_compute_ms_p50')]
    if pts:
        ax.plot(*zip(*pts), '^-', label='live graph: clip compute p50')
    ax.set_xscale('log', base=2)
    ax.set_yscale('log')
    ax.set_xlabel('characters N')
    ax.set_ylabel('ms per character per 1 s clip')
    ax.legend()
    ax.set_title('per-character cost vs. N')
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def _bench_all(args) -> int:
    import torch
    torch.set_num_threads(2)
    t_start = time.time()
    bundle, stem = _load(None)
    model_row = model_timing(bundle, None, 20, 3)
    model_row.update(planner_timing(None, 2000))
    print(json.dumps(model_row), flush=True)
    message_row = message_timing(2000)
    print(json.dumps(message_row), flush=True)
    backend_rows = backend_timing(bundle, repeats=args.repeats)
    scene_rows = []
    for n in SIZES:
        for generation in ('batched', 'sequential'):
            if generation == 'sequential' and n > 64:
                continue
            scene_rows.append(scene_timing(n, generation, 2, args.repeats))
            print(json.dumps(scene_rows[-1]), flush=True)
    from mcis_ros.ros.sched_trace import perf_missing
    live_rows = []
    params = _with_stream_priority([], args.stream_priority)
    # The normally scheduled probe alone in these runs: a real-time probe of the same
    # messages preempts it (docs/performance.md, Notes), so it has a run of its own below.
    for n in SIZES:
        live_rows.append(live_bench(n, args.live_seconds, min(10, args.live_seconds // 3),
                                    params=params))
        print(json.dumps(live_rows[-1]), flush=True)
    rt_row = None
    if args.rt_probe_priority:
        rt_row = live_bench(64, args.live_seconds, min(10, args.live_seconds // 3),
                            params=params, rt_priority=args.rt_probe_priority)
        print(json.dumps(rt_row), flush=True)
    long_row = None
    if args.long_seconds:
        trace_s = 10 if args.long_seconds >= 30 and perf_missing() is None else 0
        long_row = live_bench(64, args.long_seconds, 10, params=params,
                              sched_trace_s=trace_s)
        print(json.dumps(long_row), flush=True)
    # Quality at the fewest DDIM steps the 64-character graph used (adaptive steps), so the
    # comparison covers the worst clips the live graph streamed.
    row64 = long_row or next(r for r in live_rows if r['characters'] == 64)
    live_cfg_steps = row64['steps_min'] or row64['sample_steps']
    live_spacing = row64['sample_spacing']
    q_live = quality_at(64, 6, 3, 'batched', live_cfg_steps,
                        None if live_spacing == 'model' else live_spacing)
    q_ref = quality_at(64, 6, 3, 'sequential', 50)
    profile = profile_step(64)
    img = args.out.parent / 'img'
    img.mkdir(parents=True, exist_ok=True)
    _plot_costs(scene_rows, live_rows, img / 'performance_cost.png')
    _write_performance(args, model_row, scene_rows, live_rows, long_row, q_live, q_ref,
                       profile, time.time() - t_start, stem, live_cfg_steps, message_row,
                       backend_rows, rt_row)
    print(f'wrote {args.out}')
    return 0


def _table(rows, cols) -> str:
    def fmt(v):
        return f'{v:.4g}' if isinstance(v, float) else str(v)
    out = ['| ' + ' | '.join(cols) + ' |', '|' + '---|' * len(cols)]
    out += ['| ' + ' | '.join(fmt(r.get(c)) for c in cols) + ' |' for r in rows]
    return '\n'.join(out)


def _write_performance(args, model_row, scene_rows, live_rows, long_row, q_live, q_ref,
                       profile, seconds, stem, steps, message_row, backends,
                       rt_row=None) -> None:
    from mcis_ros.core.config import LiveConfig
    m = machine()
    ratio = []
    for n in SIZES:
        b = [r for r in scene_rows if r['characters'] == n and r['generation'] == 'batched']
        q = [r for r in scene_rows if r['characters'] == n and r['generation'] == 'sequential']
        if b and q:
            ratio.append({'characters': n, 'sequential_over_batched':
                          round(q[0]['ms_per_clip'] / b[0]['ms_per_clip'], 2)})

    def rel(a, b):
        return f'{(a - b) / b * 100:+.1f} %' if b else 'n/a'

    spacing = (long_row or live_rows[-1])['sample_spacing']
    fifo = 'as configured (50)' if args.stream_priority is None else args.stream_priority
    quality = [{'metric': k, f'live (batched, {steps} steps, {spacing})': q_live[k],
                'live std over seeds': q_live[f'{k}_std'],
                "reference (sequential, 50 steps, the model's spacing)": q_ref[k],
                'reference std': q_ref[f'{k}_std'],
                'difference': rel(q_live[k], q_ref[k])}
               for k in q_live if not k.endswith('_std')]
    long_txt = '(skipped)' if long_row is None else _table(
        [long_row], ['characters', 'duration_s', 'realtime_factor', 'underruns',
                     'joint_state_latency_ms_p50', 'joint_state_latency_ms_p99',
                     'joint_state_delivery_ms_p99',
                     'stream_wake_ms_p99', 'stream_publish_ms_p99', 'clip_compute_ms_p99',
                     'cpu_percent', 'rss_mb_first', 'rss_mb_last', 'steps_min',
                     'steps_median'])
    rt_txt = '(skipped: --rt-probe-priority 0)' if rt_row is None else _table(
        [rt_row], ['characters', 'duration_s', 'rt_probe_priority',
                   'joint_state_latency_rt_ms_p50', 'joint_state_latency_rt_ms_p99',
                   'joint_state_delivery_rt_ms_p99', 'joint_state_latency_ms_p99',
                   'realtime_factor', 'underruns'])
    waits = (long_row or {}).get('probe_waits')
    if waits:
        shares = [{'while the probe waited': k, 'share': v}
                  for k, v in waits['share_of_long_waits'].items() if v >= 0.01]
        waits_txt = (_table([waits], ['trace_s', 'wakeups', 'delay_ms_p50', 'delay_ms_p99',
                                      'delay_ms_max', 'long_waits', 'long_wait_ms'])
                     + '\n\n' + _table(shares, ['while the probe waited', 'share']))
    else:
        waits_txt = '(no trace: perf missing or not permitted, or a run shorter than 30 s)'
    by_node = [dict(characters=r['characters'], **r.get('cpu_percent_by_node', {}))
               for r in live_rows + ([long_row] if long_row else [])]
    by_node_cols = ['characters'] + sorted({k for r in by_node for k in r} - {'characters'})
    md = f"""# Performance

Written by `make bench` (`mcis bench all`) on {m.get('cpu')}, {m['cpus']} cores,
{m.get('memory_gb')} GB, torch {m['torch']} (CPU), {time.strftime('%Y-%m-%d')}, in
{seconds / 60:.0f} min. Model `{display_path(stem)}`. Timings are medians (scene:
{args.repeats} repeats); this is a shared 2-core machine, so read ratios rather than
absolute milliseconds.

## One pair (`mcis bench model`)

{_table([model_row], ['clip_frames', 'prefix_frames', 'steps', 'ms_per_pair_clip',
                      'realtime_factor_pair', 'act_ms_p50', 'act_ms_p99'])}

(`act_ms`: one learned-planner decision for one 4-cluster, `mcis bench planner`.)

## Stream messages (`mcis bench messages`): joint values to serialized bytes, µs

{_table([message_row], ['joint_state_plain_us', 'joint_state_preserialized_us',
                        'trajectory_plain_us', 'trajectory_preserialized_us',
                        'markers64_plain_us', 'markers64_cdr_us'])}

Plain: build the message and let rclpy serialize it; pre-serialized: what the synthesis node
publishes (`mcis_ros/ros/serialized.py`). `markers64`: one visualizer update of 64 characters
(bones, joints, labels, partner lines, 16 cluster outlines), plain MarkerArray vs. the CDR
bytes the visualizer writes with numpy (`MarkerBuilder.serialize`, `mcis_ros/ros/cdr.py`).

## The denoiser's forward (`mcis bench backends`): torch vs. ONNX Runtime

One forward of the live window (40 frames per person) for a batch of pairs, ms, both
backends interleaved in the same run ({backends['repeats']} timings each);
{backends['gflop_per_pair_forward']} GFLOP per pair (torch's FLOP counter), so
`gflop_per_s` is the rate the forward achieves, against `matmul_gflop_per_s`, a 1024 x 1024
fp32 matmul on the same threads. The generation process of the live graph runs one thread
(`synthesis:threads`) with `model_backend` {LiveConfig().model_backend!r} (backends here:
{', '.join(backends['backends'])}).

{_table(backends['rows'], ['pairs', 'threads', 'torch_ms', 'onnxruntime_ms',
                           'torch_over_onnxruntime', 'torch_gflop_per_s',
                           'onnxruntime_gflop_per_s', 'matmul_gflop_per_s'])}

## Scene steps (`mcis bench scene`): the synthesis worker's work per 1 s clip

Generation of every group plus the batched IK that turns the clip into joint values
(torch backend, 2 threads; the live graph's own clip times are in its table below).

{_table(scene_rows, ['characters', 'generation', 'steps', 'ms_per_clip',
                     'ms_per_character_clip', 'capacity_realtime_factor'])}

Sequential / batched time, same run:

{_table(ratio, ['characters', 'sequential_over_batched'])}

## The live graph (`mcis bench live`): all four nodes over real DDS, planner and markers on

{args.live_seconds} s streamed per N (the first seconds are not measured);
realtime_factor = seconds of motion streamed per wall second (1.0 = keeping up). Stream
process on `SCHED_FIFO` priority {fifo}
(`synthesis:stream_priority`; 0: normal scheduling; `stream_fifo_priority` in the JSON says
what the node got).

{_table(live_rows, ['characters', 'realtime_factor', 'underruns', 'clip_compute_ms_p50',
                    'clip_compute_ms_p99', 'joint_state_latency_ms_p99',
                    'joint_state_delivery_ms_p99', 'stream_wake_ms_p99',
                    'stream_publish_ms_p99', 'cpu_percent', 'rss_mb', 'steps_min',
                    'steps_median', 'undecided'])}

`joint_state_latency`: the callback time in a subscriber process of its own
(`mcis_ros.ros.probe`, subscribed like an avatar controller to every 8th character) minus
`header.stamp`, which the synthesis node sets to the frame's due time; `delivery`: the
middleware's receive time instead of the callback's. The probe runs with normal scheduling,
alone (the real-time subscriber has a run of its own, below). `stream_wake` / `stream_publish`:
the stream process's own view, how late it woke for a frame and how long publishing every
character's frame took.

`steps_min` / `steps_median`: DDIM steps per clip the synthesis node used (at most
`sample_steps`; `adaptive_steps` lowers them while clips take longer than `step_budget` of
their duration). `undecided`: cluster decisions the planner did not deliver in time within
the measured window (such a cluster keeps its pairing for that clip). The visualizer draws
markers at up to `rate_hz` within its `cpu_budget`.

CPU per process (`cpu_percent_by_node`, median % of one core over the measured window; the
synthesis node's generation and stream processes on their own; last row: the
{args.long_seconds} s run):

{_table(by_node, by_node_cols)}

![per-character cost](img/performance_cost.png)

## A real-time subscriber (`mcis bench live --characters 64 --duration {args.live_seconds}
--rt-probe-priority {args.rt_probe_priority}`)

A second probe on `SCHED_FIFO` priority {args.rt_probe_priority} timing the same messages
in the same run, as a real-time controller runs (empty where refused);
`joint_state_latency_ms_p99`: the normally scheduled probe beside it.

{rt_txt}

## 64 characters for {args.long_seconds} s (`mcis bench live --characters 64 --duration
{args.long_seconds}`)

{long_txt}

Where the normally scheduled probe waited for a CPU in that run (`--sched-trace 10`: `perf
sched record -a` for 10 s in the middle of it, `mcis_ros/ros/sched_trace.py`): its threads'
scheduling delays, and for the delays over 1 ms, the share of that waiting time during which
each process ran on a CPU (or a CPU was idle; shares add up to more than 1 on 2 CPUs).

{waits_txt}

## Quality at 64 characters: live settings vs. the unbatched, full-step reference

`mcis generate --characters 64 --clips 6 --policy random`, seeds 0-2, metrics of
`mcis eval scene`, mean over seeds.

{_table(quality, list(quality[0]))}

## Where the time goes (cProfile of two 64-character scene steps)

```
{profile}
```
"""
    args.out.write_text(md + _preserved(args.out))


def _preserved(path: Path) -> str:
    from mcis_ros.cli.docs import preserved_section
    return preserved_section(path, '## Notes')


def message_timing(repeats: int) -> Dict[str, object]:
    """Return median microseconds of plain vs. pre-serialized stream messages."""
    from mcis_ros.core.motion.urdf import joint_state_names
    from mcis_ros.ros import conversions as conv
    from mcis_ros.ros.serialized import JointStateBytes, TrajectoryBytes
    from rclpy.serialization import serialize_message
    names = joint_state_names('c0/')
    rng = np.random.default_rng(0)
    row, clip = rng.normal(size=len(names)), rng.normal(size=(30, len(names)))
    state = conv.joint_state(names, row, 0, 'world')
    fast_state, fast_clip = JointStateBytes(names, 'world'), TrajectoryBytes(
        names, 30, 30.0, 'world')
    cases = {
        'joint_state_plain_us': lambda: serialize_message(
            conv.update_joint_state(state, row, 123, 'world')),
        'joint_state_preserialized_us': lambda: fast_state.serialize(row, 123),
        'trajectory_plain_us': lambda: serialize_message(
            conv.joint_trajectory(names, clip, 123, 30.0, 'world')),
        'trajectory_preserialized_us': lambda: fast_clip.serialize(clip, 123),
    }
    # One marker update of 64 characters in 16 clusters, labels, partner lines and outlines
    # on (the visualizer's defaults): plain MarkerArray vs. the CDR writer.
    from mcis_ros.core.config import VisualizerConfig
    from mcis_ros.ros import markers
    ids = [f'c{i}' for i in range(64)]
    view = markers.SceneView(ids, rng.normal(size=(64, 22, 3)), [False] * 64,
                             {c: i for i, c in enumerate(ids)},
                             {ids[i]: ids[i ^ 1] for i in range(64)},
                             {k: ids[4 * k:4 * k + 4] for k in range(16)})
    cfg = VisualizerConfig()
    plain_builder, fast_builder = markers.MarkerBuilder(1.0), markers.MarkerBuilder(1.0)
    for _ in range(2):
        fast_builder.serialize(view, cfg, 123)
    if fast_builder.fallback:
        raise CliError(f'marker CDR writer refused: {fast_builder.fallback}')
    cases['markers64_plain_us'] = lambda: serialize_message(
        plain_builder.build(view, cfg, 123))
    cases['markers64_cdr_us'] = lambda: fast_builder.serialize(view, cfg, 123)
    out: Dict[str, object] = {}
    for key, fn in cases.items():
        n = repeats if 'joint_state' in key else max(1, repeats // 20)
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            fn()
            times.append((time.perf_counter() - t0) * 1e6)
        out[key] = round(statistics.median(times), 2)
    out['repeats'] = repeats
    return out


def _bench_messages(args) -> int:
    out = message_timing(args.repeats)
    out['machine'] = machine()
    _emit(out, args.json)
    return 0


BACKEND_PAIRS = (2, 8, 32, 64, 128)


def forward_flops(model, pairs: int = 1, frames: int = 40) -> int:
    """Return the FLOPs torch counts in one denoiser forward of ``pairs`` pairs."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode
    x = torch.zeros(pairs, frames, 2, model.cfg.feature_dim)
    mask = torch.zeros(pairs, frames, 2)
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(x, torch.full((pairs,), 500), None, mask)
    return int(counter.get_total_flops())


def matmul_rate(repeats: int = 5, n: int = 1024) -> float:
    """Return the GFLOP/s of an n x n fp32 matmul on torch's current threads (the roof)."""
    import torch
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(5):
            torch.mm(a, b)
        times.append((time.perf_counter() - t0) / 5)
    return round(2 * n ** 3 / statistics.median(times) / 1e9, 1)


def backend_timing(bundle, pairs=BACKEND_PAIRS, threads=(1, 2), repeats: int = 5,
                   frames: int = 40) -> Dict[str, object]:
    """Return ``mcis bench backends``: forward ms per backend, threads and batch."""
    import torch
    from mcis_ros.core.model.onnx_backend import inference_model, onnxruntime_available
    backends = ['torch'] + (['onnxruntime'] if onnxruntime_available() else [])
    flops = forward_flops(bundle.model, 1, frames)
    rows = []
    before = torch.get_num_threads()
    try:
        for n_threads in threads:
            torch.set_num_threads(n_threads)
            models = {b: inference_model(bundle.model, b, n_threads) for b in backends}
            roof = matmul_rate(repeats)
            for b in pairs:
                g = torch.Generator().manual_seed(b)
                x = torch.randn(b, frames, 2, bundle.model.cfg.feature_dim, generator=g)
                t = torch.full((b,), 500)
                mask = torch.zeros(b, frames, 2)
                mask[:, :frames // 4] = 1.0
                calls = max(3, 200 // b)
                row = {'pairs': b, 'threads': n_threads, 'matmul_gflop_per_s': roof}
                with torch.no_grad():
                    times = {name: [] for name in backends}
                    for name, model in models.items():
                        model(x, t, None, mask)  # warm-up
                    for _ in range(repeats):  # interleaved, so drift hits both alike
                        for name, model in models.items():
                            t0 = time.perf_counter()
                            for _ in range(calls):
                                model(x, t, None, mask)
                            times[name].append((time.perf_counter() - t0) * 1e3 / calls)
                for name in backends:
                    ms = statistics.median(times[name])
                    row[f'{name}_ms'] = round(ms, 2)
                    row[f'{name}_gflop_per_s'] = round(flops * b / ms / 1e6, 1)
                if 'onnxruntime' in backends:
                    row['torch_over_onnxruntime'] = round(row['torch_ms'] /
                                                          row['onnxruntime_ms'], 2)
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)  # progress
    finally:
        torch.set_num_threads(before)
    return {'gflop_per_pair_forward': round(flops / 1e9, 4), 'frames': frames,
            'backends': backends, 'repeats': repeats, 'rows': rows}


def _bench_backends(args) -> int:
    bundle, stem = _load(None)
    out = backend_timing(bundle, tuple(args.pairs or BACKEND_PAIRS),
                         tuple(args.threads or (1, 2)), args.repeats)
    out.update(model=stem, machine=machine())
    _emit(out, args.json)
    return 0


def _bench_planner(args) -> int:
    out = planner_timing(args.planner, args.repeats)
    out['machine'] = machine()
    _emit(out, args.json)
    return 0


def planner_timing(stem, repeats: int) -> Dict[str, object]:
    """Return the act-time record of ``mcis bench planner``."""
    from mcis_ros.core.planner.policy import load_planner, PlannerLoadError
    try:
        planner = load_planner(stem or paths.find(paths.DEFAULT_PLANNER))
    except (PlannerLoadError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from exc
    rng = np.random.default_rng(0)
    xz = np.cumsum(rng.normal(0, 0.02, (4, 30, 2)), axis=1)
    hd = np.cumsum(rng.normal(0, 0.05, (4, 30)), axis=1)
    times = []
    for n in range(repeats + 50):
        t0 = time.perf_counter()
        planner.decide('bench', xz, hd, 30.0, n % 3)
        if n >= 50:
            times.append((time.perf_counter() - t0) * 1000.0)
    return {'act_ms_p50': round(statistics.median(times), 4),
            'act_ms_p99': round(float(np.percentile(times, 99)), 4), 'repeats': len(times)}
