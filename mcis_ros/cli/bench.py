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
``mcis bench``: measured speed of the model, the scene and the live graph (JSON).

The measuring is :mod:`mcis_ros.bench` (``timing``, ``messages``, ``live``, ``report``); its
modules load torch or rclpy, so each command imports the one it runs.
"""

import json
from pathlib import Path
import time
from typing import Dict, Optional

from mcis_ros.bench import STEPS_TABLE
from mcis_ros.cli.common import (
    CliError, fifo_priority, non_negative_int, positive_float, positive_int, print_json,
    ros_domain, scene_config, scene_setting, unit_fraction)
from mcis_ros.core import paths
from mcis_ros.core.config import MODEL_BACKENDS, PLANNER_POLICIES, SPACINGS
from mcis_ros.ros.sched_trace import perf_missing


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
    lv.add_argument('--policy', choices=PLANNER_POLICIES, default=None,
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
    cp = bsub.add_parser(
        'capacity', help='the most characters the live graph keeps in real time, per GFLOP/s',
        description='Find the largest N whose live run (as mcis bench live) keeps realtime '
                    'factor >= 1.0 with 0 underruns over --duration seconds after --warmup: '
                    'N doubles from --min until a size fails, then bisects to --resolution. '
                    "Reports it with the host's 2-thread fp32 1024 x 1024 matmul GFLOP/s "
                    'measured in the same run and characters_per_gflops, the figure that '
                    'carries over between hosts of different speed.')
    cp.add_argument('--duration', type=positive_int, default=60, help='seconds streamed')
    cp.add_argument('--warmup', type=non_negative_int, default=10, help='seconds not measured')
    cp.add_argument('--min', type=positive_int, default=4, dest='lowest',
                    help='first N tried (default 4)')
    cp.add_argument('--max', type=positive_int, default=512, dest='highest',
                    help='largest N tried (default 512)')
    cp.add_argument('--resolution', type=unit_fraction, default=0.1,
                    help='bisect until the gap is this fraction of N (default 0.1)')
    cp.add_argument('--param', action='append', default=[], metavar='[NODE:]NAME=VALUE',
                    help='parameter override of every run, as mcis scene --param')
    cp.add_argument('--json', action='store_true')
    cp.set_defaults(func=_bench_capacity)
    rb = bsub.add_parser(
        'robustness', help='a seeded fuzz run of bad inputs against the live graph',
        description='Run the real node graph (as mcis bench live) with --characters '
                    'characters for --duration seconds and, after --warmup seconds, send bad '
                    'inputs at --rate per second until 8 s before the end: add_character and '
                    'remove_character requests with bad ids and spawn poses, set_parameters '
                    'with invalid types and values on every writable float and integer '
                    'parameter of the four nodes, and fuzzed texts on every JSON topic the '
                    'nodes take (mcis_ros/bench/bad_inputs.py), with a valid join and leave '
                    'every 20 s (docs/reliability.md). '
                    'Report crashes, restarts, unrefused inputs (bad requests answered as '
                    'successful, bad messages not counted as dropped on /diagnostics), the '
                    'valid requests that failed, and the minimum joint-state rate (messages '
                    'per 1 s window at a subscriber after the warm-up); targets_met: 0, 0, 0 '
                    'and >= 29 Hz. The same --seed sends the same inputs per channel.')
    rb.add_argument('--seed', type=non_negative_int, default=15, help='seed (default 15)')
    rb.add_argument('--duration', type=positive_int, default=120,
                    help='seconds streamed (default 120)')
    rb.add_argument('--warmup', type=non_negative_int, default=10,
                    help='seconds before the first input (default 10)')
    rb.add_argument('--characters', type=positive_int, default=7,
                    help='real characters (default 7: an odd count keeps a virtual one)')
    rb.add_argument('--rate', type=positive_float, default=25.0,
                    help='bad inputs per second, at most (default 25)')
    rb.add_argument('--source', choices=('clip_motion', 'trajectory', 'joint_states'),
                    default='clip_motion',
                    help='the source of the visualizer (default clip_motion); trajectory '
                         'or joint_states: also bad messages on that topic of c1')
    rb.add_argument('--json', action='store_true')
    rb.set_defaults(func=_bench_robustness)
    fa = bsub.add_parser(
        'faults', help='kill each part of the live graph in turn; gaps and resumes',
        description='Run the real node graph (as mcis scene) with --characters characters '
                    'and, after --warmup seconds, SIGKILL one part every --period seconds in '
                    'turn: the clustering, planner and visualizer nodes, the synthesis '
                    "node's stream and generation children and the synthesis node itself, "
                    '--rounds times (mcis_ros/bench/faults.py). Report per kill the longest '
                    "wait between c0's joint states at a subscriber, the time until they came "
                    'back, how far c0 moved across the gap, and whether the same characters, '
                    'partners and clip counter went on; targets_met: a dead node beside the '
                    'synthesis node never holds the stream more than 0.1 s, a dead child or '
                    'synthesis node goes on with the same scene, the stream pausing 3 s at '
                    'most (docs/reliability.md).')
    fa.add_argument('--seed', type=non_negative_int, default=15, help='seed (default 15)')
    fa.add_argument('--characters', type=positive_int, default=8,
                    help='real characters (default 8)')
    fa.add_argument('--rounds', type=positive_int, default=2,
                    help='kills of each part (default 2)')
    fa.add_argument('--period', type=positive_float, default=15.0,
                    help='seconds between two kills (default 15, at least 10)')
    fa.add_argument('--warmup', type=positive_float, default=15.0,
                    help='seconds streamed before the first kill (default 15)')
    fa.add_argument('--policy', choices=PLANNER_POLICIES, default='keep',
                    help="the planner node's policy (default keep: then a partner change "
                         "across a restart is the restart's, not a re-grouping the planner "
                         'decided; learned: the live default)')
    fa.add_argument('--param', action='append', default=[], metavar='[NODE:]NAME=VALUE',
                    help='parameter override, as mcis scene --param')
    fa.add_argument('--cpu-hog', type=non_negative_int, default=0, metavar='N',
                    help='N busy processes beside the graph for the whole run, a slower or '
                         'shared machine made on this one (default 0; at most 16; the '
                         "record's cpu_hog has the 2-thread matmul beside them)")
    fa.add_argument('--json', action='store_true')
    fa.set_defaults(func=_bench_faults)
    ch = bsub.add_parser(
        'churn', help='join/leave pairs against the live graph; underruns and leaks',
        description='Run the real node graph (as mcis scene) with --characters characters '
                    'and, after --warmup seconds, send --rate join/leave pairs per second '
                    'for --duration seconds through add_character and remove_character '
                    '(joins with a spawn pose, with an id only and with no id in turn; each '
                    'joined id leaves two joins later), then let it settle for --settle '
                    'seconds (mcis_ros/bench/churn.py). Report the pairs sent, answered and '
                    "taken, the underruns, c0's longest gap and lowest rate at a subscriber, "
                    "every process's resident memory (baseline, end of the churn, after the "
                    'settle, and every 10 s) and the graph (topics, per-node publishers and '
                    'subscriptions) at the baseline and after the settle; targets_met: 0 '
                    'underruns, the graph and memory back to the baseline, and in a run of '
                    '1800 s or more memory growth under 5 % (docs/reliability.md).')
    ch.add_argument('--seed', type=non_negative_int, default=15, help='seed (default 15)')
    ch.add_argument('--characters', type=positive_int, default=8,
                    help='real characters (default 8)')
    ch.add_argument('--rate', type=positive_float, default=2.0,
                    help='join/leave pairs per second (default 2)')
    ch.add_argument('--duration', type=positive_float, default=120.0,
                    help='seconds of churn (default 120; 1800 for the memory run)')
    ch.add_argument('--warmup', type=positive_float, default=20.0,
                    help='seconds streamed before the baseline (default 20)')
    ch.add_argument('--settle', type=positive_float, default=30.0,
                    help='seconds after the last leave (default 30)')
    ch.add_argument('--json', action='store_true')
    ch.set_defaults(func=_bench_churn)
    di = bsub.add_parser(
        'discovery', help="how soon a new process's publisher reaches a running subscriber",
        description='Start a subscriber process, then --trials publisher processes one after '
                    "the other; per trial the seconds from the publisher's creation to the "
                    'first message at the subscriber. Then a publisher at 30 Hz with a '
                    'subscriber, and --joins processes that subscribe to it one after the '
                    "other; per join the subscriber's longest wait and the publisher's "
                    "longest publish() call. Both with Fast DDS's default participant "
                    "profile and with the graph's (config/fastdds.xml), in ROS domain "
                    '--domain (mcis_ros/bench/discovery.py; docs/reliability.md).')
    di.add_argument('--trials', type=non_negative_int, default=10,
                    help='publishers (default 10)')
    di.add_argument('--joins', type=non_negative_int, default=10,
                    help='processes that join a running publisher, for the stall they cause '
                         'it (default 10; 0: not measured)')
    _domain_and_json(di, 77, _bench_discovery)
    en = bsub.add_parser(
        'endpoints', help='resident memory kept per endpoint made and destroyed',
        description="In a fresh process (the graph's participant profile, ROS domain "
                    '--domain), make and destroy --count subscriptions on one topic, on new '
                    'topics and publishers on new topics, and report the resident memory '
                    'kept per endpoint (KiB; mcis_ros/bench/endpoints.py; docs/reliability.md).')
    en.add_argument('--count', type=positive_int, default=5000,
                    help='endpoints of each kind (default 5000)')
    _domain_and_json(en, 76, _bench_endpoints)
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
    sc.add_argument('--model', type=Path, default=None, metavar='STEM',
                    help='model stem (default: shipped; e.g. the distilled '
                         'mcis_ros/assets/weights/model_fast)')
    sc.add_argument('--steps', type=positive_int, default=None,
                    help="DDIM steps (default: the model's)")
    sc.add_argument('--spacing', choices=SPACINGS, default=None,
                    help="DDIM timestep spacing (default: the model's)")
    sc.add_argument('--set', dest='settings', action='append', default=[],
                    metavar='KEY=VALUE', type=scene_setting,
                    help='a scene setting for every run (as mcis generate --set)')
    sc.add_argument('--versus', action='append', default=[], metavar='KEY=VALUE',
                    type=scene_setting,
                    help='time the batched steps also with this setting (on top of --set), '
                         'interleaved with the runs without it repeat by repeat, and report '
                         'versus_over_base (repeatable; no sequential rows then)')
    _backend_arg(sc)
    sc.add_argument('--json', action='store_true')
    sc.set_defaults(func=_bench_scene)
    qu = bsub.add_parser(
        'quality', help='scene quality of a model and step setting against the reference',
        description='Generate --seeds scenes of --characters characters (--clips clips, '
                    "random re-grouping, as docs/performance.md's quality table) with the "
                    'given model, steps and generation, and report the mean and std over '
                    'seeds of TS, HD, pelvis penetration, capsule overlaps deeper than the '
                    "data's partner p95 (partners, non-partners), partner pelvises < 0.3 m "
                    'and the distance of settled partners; with --reference also the '
                    'sequential 50-step reference of the shipped model and each difference. '
                    "Deterministic for a seed; the timing is only the run's length.")
    qu.add_argument('--characters', type=positive_int, default=64)
    qu.add_argument('--clips', type=positive_int, default=6)
    qu.add_argument('--seeds', type=positive_int, default=3)
    qu.add_argument('--model', type=Path, default=None, metavar='STEM',
                    help='model stem (default: shipped)')
    qu.add_argument('--steps', type=positive_int, default=4,
                    help='DDIM steps (default 4, the live floor)')
    qu.add_argument('--spacing', choices=SPACINGS, default='quadratic',
                    help='DDIM timestep spacing (default quadratic, the live one)')
    qu.add_argument('--generation', choices=('batched', 'sequential'), default='batched')
    qu.add_argument('--set', dest='settings', action='append', default=[],
                    metavar='KEY=VALUE', type=scene_setting,
                    help='a scene setting of the scenes measured, not of the reference (as '
                         'mcis generate --set)')
    qu.add_argument('--reference', action='store_true',
                    help='also run the sequential 50-step reference (slow: about 12x)')
    qu.add_argument('--threads', type=positive_int, default=2)
    qu.add_argument('--json', action='store_true')
    qu.set_defaults(func=_bench_quality)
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


def _domain_and_json(parser, domain: int, func) -> None:
    """Add --domain (a ROS domain of the measurement's own) and --json; run ``func``."""
    parser.add_argument('--domain', type=ros_domain, default=domain,
                        help=f'ROS domain of the measurement (default {domain}; keep it free)')
    parser.add_argument('--json', action='store_true')
    parser.set_defaults(func=func)


def _emit(out: Dict[str, object], pretty: bool) -> int:
    """Print a benchmark's record with the machine it ran on (its speed included)."""
    from mcis_ros.bench.timing import machine
    out.setdefault('machine', machine())
    if pretty:
        print_json(out)
    else:
        print(json.dumps(out))
    return 0


def _bench_model(args) -> int:
    import torch
    from mcis_ros.bench import timing
    torch.set_num_threads(args.threads)
    bundle, stem = timing.load_model(args.model)
    if not args.table:
        out = timing.model_timing(bundle, args.steps, args.clips, args.warmup, args.spacing,
                                  timing.concrete_backend(args.backend))
        out['model'] = stem
        return _emit(out, args.json)
    rows = timing.model_table(bundle, args.clips, args.warmup, args.threads, args.spacing)
    out = {'model': stem, 'machine': timing.machine(), 'rows': rows}
    if args.json:
        print_json(out)
    return 0


def _bench_train(args) -> int:
    from mcis_ros.bench import timing
    return _emit(timing.train_timing(args.iterations, args.threads), args.json)


def _bench_live(args) -> int:
    if args.sched_trace and args.sched_trace > args.duration - args.warmup:
        raise CliError(f'--sched-trace {args.sched_trace}: longer than the measured window '
                       f'({args.duration - args.warmup} s = --duration - --warmup)')
    if args.sched_trace:
        why = perf_missing()
        if why:
            raise CliError(f'--sched-trace: {why}')
    from mcis_ros.bench.live import live_bench, with_stream_priority
    return _emit(live_bench(args.characters, args.duration, args.warmup, args.policy,
                            args.model, with_stream_priority(args.param, args.stream_priority),
                            args.rt_probe_priority, args.sched_trace), args.json)


def _bench_capacity(args) -> int:
    if args.warmup >= args.duration:
        raise CliError(f'--warmup {args.warmup} leaves nothing of --duration {args.duration}')
    if args.lowest > args.highest:
        raise CliError(f'--min {args.lowest} is above --max {args.highest}')
    from mcis_ros.bench.capacity import capacity_bench
    return _emit(capacity_bench(args.duration, args.warmup, args.lowest, args.highest,
                                args.resolution, args.param), args.json)


def _bench_robustness(args) -> int:
    if args.duration > 3600:
        raise CliError(f'--duration {args.duration}: at most 3600 s')
    from mcis_ros.bench.robustness import robustness_bench
    return _emit(robustness_bench(args.seed, args.duration, args.warmup, args.characters,
                                  args.rate, args.source), args.json)


def _bench_faults(args) -> int:
    if args.rounds > 20:
        raise CliError(f'--rounds {args.rounds}: at most 20')
    from mcis_ros.bench.hog import MAX_PROCESSES
    if args.cpu_hog > MAX_PROCESSES:
        raise CliError(f'--cpu-hog {args.cpu_hog}: at most {MAX_PROCESSES}')
    from mcis_ros.bench.faults import faults_bench
    return _emit(faults_bench(args.seed, args.characters, args.rounds, args.period,
                              args.warmup, args.policy, args.cpu_hog, args.param), args.json)


def _bench_discovery(args) -> int:
    if args.trials > 100 or args.joins > 100:
        raise CliError(f'--trials {args.trials}, --joins {args.joins}: at most 100 each')
    if not args.trials and not args.joins:
        raise CliError('--trials 0 --joins 0: nothing to measure')
    from mcis_ros.bench.discovery import discovery_bench
    return _emit(discovery_bench(args.trials, args.domain, args.joins), args.json)


def _bench_endpoints(args) -> int:
    if args.count > 100_000:
        raise CliError(f'--count {args.count}: at most 100000')
    from mcis_ros.bench.endpoints import endpoints_bench
    return _emit(endpoints_bench(args.count, args.domain), args.json)


def _bench_churn(args) -> int:
    if args.duration > 7200:
        raise CliError(f'--duration {args.duration:g}: at most 7200 s')
    if args.rate > 20:
        raise CliError(f'--rate {args.rate:g}: at most 20 pairs per second')
    from mcis_ros.bench.churn import churn_bench
    return _emit(churn_bench(args.seed, args.characters, args.rate, args.duration,
                             args.warmup, args.settle), args.json)


def _bench_messages(args) -> int:
    from mcis_ros.bench.messages import message_timing
    return _emit(message_timing(args.repeats), args.json)


def _bench_backends(args) -> int:
    from mcis_ros.bench import BACKEND_PAIRS, timing
    bundle, stem = timing.load_model(None)
    out = timing.backend_timing(bundle, tuple(args.pairs or BACKEND_PAIRS),
                                tuple(args.threads or (1, 2)), args.repeats)
    out['model'] = stem
    return _emit(out, args.json)


def _bench_planner(args) -> int:
    from mcis_ros.bench import timing
    return _emit(timing.planner_timing(args.planner, args.repeats), args.json)


def _bench_scene(args) -> int:
    import torch
    from mcis_ros.bench import SIZES, timing
    torch.set_num_threads(2)
    backend = timing.concrete_backend(args.backend)
    cfg = scene_config(args.settings)
    rows = []
    if args.versus:
        other = scene_config(list(args.settings) + list(args.versus))
        for n in args.characters or SIZES:
            rows.append(timing.scene_timing_versus(n, 'batched', args.clips, args.repeats, cfg,
                                                   other, args.steps, backend, args.spacing,
                                                   args.model))
            rows[-1]['versus'].update(settings=dict(args.versus))
            print(json.dumps(rows[-1]), flush=True)
        if args.json:
            print_json({'rows': rows, 'settings': dict(args.settings),
                        'machine': timing.machine()})
        return 0
    for n in args.characters or SIZES:
        for generation in ('batched', 'sequential'):
            if generation == 'sequential' and n > args.sequential_max:
                continue
            rows.append(timing.scene_timing(n, generation, args.clips, args.repeats,
                                            steps=args.steps, backend=backend,
                                            spacing=args.spacing, scene_cfg=cfg,
                                            model=args.model))
            print(json.dumps(rows[-1]), flush=True)
    if args.json:
        print_json({'rows': rows, 'model': str(args.model or paths.find(paths.DEFAULT_MODEL)),
                    'machine': timing.machine()})
    return 0


def _bench_quality(args) -> int:
    import torch
    from mcis_ros.bench import timing
    torch.set_num_threads(args.threads)
    t0 = time.monotonic()
    deep_m = timing.contact_threshold_m()
    from mcis_ros.core.interaction.factory import FactoryError
    try:
        setting = timing.quality_at(args.characters, args.clips, args.seeds, args.generation,
                                    args.steps, args.spacing, args.model, deep_m,
                                    scene_cfg=scene_config(args.settings))
    except FactoryError as exc:
        raise CliError(str(exc)) from exc
    out = {'characters': args.characters, 'clips': args.clips, 'seeds': args.seeds,
           'model': str(args.model or paths.find(paths.DEFAULT_MODEL)), 'steps': args.steps,
           'spacing': args.spacing, 'generation': args.generation, 'deep_threshold_m': deep_m,
           'settings': dict(args.settings), 'quality': setting}
    if args.reference:
        ref = timing.quality_at(args.characters, args.clips, args.seeds, 'sequential', 50,
                                None, None, deep_m)
        out['reference'] = ref
        out['difference'] = {k: (None if setting[k] is None or not ref[k]
                                 else round((setting[k] - ref[k]) / ref[k], 4))
                             for k in timing.QUALITY_KEYS}
    out['seconds'] = round(time.monotonic() - t0, 1)
    return _emit(out, args.json)


def _bench_all(args) -> int:
    from mcis_ros.bench.report import run_all
    run_all(args.out, live_seconds=args.live_seconds, long_seconds=args.long_seconds,
            repeats=args.repeats, stream_priority=args.stream_priority,
            rt_probe_priority=args.rt_probe_priority)
    return 0
