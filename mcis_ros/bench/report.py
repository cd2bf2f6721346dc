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


"""``docs/performance.md``: every benchmark of ``mcis bench all``, its tables and its plot."""

import json
from pathlib import Path
import time
from typing import Dict, Optional

from mcis_ros.bench import SIZES
from mcis_ros.bench.capacity import capacity_bench
from mcis_ros.bench.live import live_bench, with_stream_priority
from mcis_ros.bench.markdown import display_path, md_table, preserved_section
from mcis_ros.bench.messages import message_timing
from mcis_ros.bench.timing import (
    backend_timing, contact_threshold_m, load_model, machine, model_timing, planner_timing,
    profile_step, quality_at, scene_timing)
from mcis_ros.core.config import LiveConfig, sampler_spacing
from mcis_ros.ros.sched_trace import perf_missing
import torch


def _roof(backends: Dict, threads: int) -> object:
    """Return the matmul GFLOP/s that ``mcis bench backends`` measured on ``threads``."""
    rates = [r['matmul_gflop_per_s'] for r in backends['rows'] if r['threads'] == threads]
    return rates[0] if rates else 'n/a'


def _capacity_text(capacity) -> str:
    """Return the capacity section: the found N, the host's speed, their ratio, the runs."""
    if not capacity:
        return '(not measured in this run)'
    head = md_table([capacity], ['capacity_characters', 'matmul_gflop_per_s_2threads',
                                 'characters_per_gflops', 'duration_s', 'first_failing'])
    return (head + '\n\nA size holds when its live run keeps realtime factor >= 1.0 with 0 '
            'underruns after the warm-up (`mcis_ros/bench/capacity.py`); the runs, in order:'
            '\n\n' + md_table(capacity['runs'], ['characters', 'realtime_factor', 'underruns',
                                                 'holds']))


def run_all(out: Path, live_seconds: int = 30, long_seconds: int = 600, repeats: int = 3,
            stream_priority: Optional[int] = None, rt_probe_priority: int = 50) -> None:
    """Run every benchmark of ``mcis bench all`` and write ``out`` (docs/performance.md)."""
    torch.set_num_threads(2)
    t_start = time.time()
    bundle, stem = load_model(None)
    model_row = model_timing(bundle, None, 20, 3)
    model_row.update(planner_timing(None, 2000))
    print(json.dumps(model_row), flush=True)
    message_row = message_timing(2000)
    print(json.dumps(message_row), flush=True)
    backend_rows = backend_timing(bundle, repeats=repeats)
    scene_rows = []
    for n in SIZES:
        for generation in ('batched', 'sequential'):
            if generation == 'sequential' and n > 64:
                continue
            scene_rows.append(scene_timing(n, generation, 2, repeats))
            print(json.dumps(scene_rows[-1]), flush=True)
    live_rows = []
    params = with_stream_priority([], stream_priority)
    # The normally scheduled probe alone in these runs: a real-time probe of the same
    # messages preempts it (docs/performance.md, Notes), so it has a run of its own below.
    for n in SIZES:
        live_rows.append(live_bench(n, live_seconds, min(10, live_seconds // 3),
                                    params=params))
        print(json.dumps(live_rows[-1]), flush=True)
    rt_row = None
    if rt_probe_priority:
        rt_row = live_bench(64, live_seconds, min(10, live_seconds // 3),
                            params=params, rt_priority=rt_probe_priority)
        print(json.dumps(rt_row), flush=True)
    long_row = None
    if long_seconds:
        trace_s = 10 if long_seconds >= 30 and perf_missing() is None else 0
        long_row = live_bench(64, long_seconds, 10, params=params,
                              sched_trace_s=trace_s)
        print(json.dumps(long_row), flush=True)
    # The capacity and the host's speed, the figure that carries over between machines.
    capacity = capacity_bench(60, 10, lowest=32, params=params)
    print(json.dumps(capacity), flush=True)
    # Quality at the fewest DDIM steps the 64-character graph used (adaptive steps), so the
    # comparison covers the worst clips the live graph streamed.
    row64 = long_row or next(r for r in live_rows if r['characters'] == 64)
    live_cfg_steps = row64['steps_min'] or row64['sample_steps']
    live_spacing = row64['sample_spacing']
    deep_m = contact_threshold_m()
    q_live = quality_at(64, 6, 3, 'batched', live_cfg_steps, sampler_spacing(live_spacing),
                        deep_threshold_m=deep_m)
    q_ref = quality_at(64, 6, 3, 'sequential', 50, deep_threshold_m=deep_m)
    profile = profile_step(64)
    img = out.parent / 'img'
    img.mkdir(parents=True, exist_ok=True)
    plot_costs(scene_rows, live_rows, img / 'performance_cost.png')
    write_performance(out, live_seconds, long_seconds, repeats, stream_priority,
                      rt_probe_priority, model_row, scene_rows, live_rows, long_row, q_live,
                      q_ref, profile, time.time() - t_start, stem, live_cfg_steps, message_row,
                      backend_rows, rt_row, capacity)
    print(f'wrote {out}')


def plot_costs(scene_rows, live_rows, out: Path) -> None:
    """Plot ms per character per clip against N (scene steps and the live graph)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # optional, heavy: only for the plot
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


def write_performance(out: Path, live_seconds: int, long_seconds: int, repeats: int,
                      stream_priority: Optional[int], rt_probe_priority: int, model_row,
                      scene_rows, live_rows, long_row, q_live, q_ref, profile, seconds, stem,
                      steps, message_row, backends, rt_row=None, capacity=None) -> None:
    """Write docs/performance.md from the records of ``run_all`` (keeps its Notes)."""
    m = machine()
    ratio = []
    for n in SIZES:
        b = [r for r in scene_rows if r['characters'] == n and r['generation'] == 'batched']
        q = [r for r in scene_rows if r['characters'] == n and r['generation'] == 'sequential']
        if b and q:
            ratio.append({'characters': n, 'sequential_over_batched':
                          round(q[0]['ms_per_clip'] / b[0]['ms_per_clip'], 2)})

    def rel(a, b):
        return f'{(a - b) / b * 100:+.1f} %' if a is not None and b else 'n/a'

    spacing = (long_row or live_rows[-1])['sample_spacing']
    fifo = 'as configured (50)' if stream_priority is None else stream_priority
    quality = [{'metric': k, f'live (batched, {steps} steps, {spacing})': q_live[k],
                'live std over seeds': q_live[f'{k}_std'],
                "reference (sequential, 50 steps, the model's spacing)": q_ref[k],
                'reference std': q_ref[f'{k}_std'],
                'difference': rel(q_live[k], q_ref[k])}
               for k in q_live if not k.endswith('_std')]
    long_txt = '(skipped)' if long_row is None else md_table(
        [long_row], ['characters', 'duration_s', 'realtime_factor', 'underruns',
                     'joint_state_latency_ms_p50', 'joint_state_latency_ms_p99',
                     'joint_state_delivery_ms_p99',
                     'stream_wake_ms_p99', 'stream_publish_ms_p99', 'clip_compute_ms_p99',
                     'cpu_percent', 'rss_mb_first', 'rss_mb_last', 'steps_min',
                     'steps_median'])
    rt_txt = '(skipped: --rt-probe-priority 0)' if rt_row is None else md_table(
        [rt_row], ['characters', 'duration_s', 'rt_probe_priority',
                   'joint_state_latency_rt_ms_p50', 'joint_state_latency_rt_ms_p99',
                   'joint_state_delivery_rt_ms_p99', 'joint_state_latency_ms_p99',
                   'realtime_factor', 'underruns'])
    waits = (long_row or {}).get('probe_waits')
    if waits:
        shares = [{'while the probe waited': k, 'share': v}
                  for k, v in waits['share_of_long_waits'].items() if v >= 0.01]
        waits_txt = (md_table([waits], ['trace_s', 'wakeups', 'delay_ms_p50', 'delay_ms_p99',
                                        'delay_ms_max', 'long_waits', 'long_wait_ms'])
                     + '\n\n' + md_table(shares, ['while the probe waited', 'share']))
    else:
        waits_txt = '(no trace: perf missing or not permitted, or a run shorter than 30 s)'
    by_node = [dict(characters=r['characters'], **r.get('cpu_percent_by_node', {}))
               for r in live_rows + ([long_row] if long_row else [])]
    by_node_cols = ['characters'] + sorted({k for r in by_node for k in r} - {'characters'})
    md = f"""# Performance

Written by `make bench` (`mcis bench all`) on {m.get('cpu')}, {m['cpus']} cores,
{m.get('memory_gb')} GB, torch {m['torch']} (CPU), {time.strftime('%Y-%m-%d')}, in
{seconds / 60:.0f} min. Model `{display_path(stem)}`. Timings are medians (scene:
{repeats} repeats); this is a shared 2-core machine, so read ratios rather than
absolute milliseconds. The host's speed, to read every timing here against: a 2-thread fp32
1024 x 1024 matmul ran at {_roof(backends, 2)} GFLOP/s in this run (1 thread:
{_roof(backends, 1)}; "The denoiser's forward" below).

## One pair (`mcis bench model`)

{md_table([model_row], ['clip_frames', 'prefix_frames', 'steps', 'ms_per_pair_clip',
                        'realtime_factor_pair', 'act_ms_p50', 'act_ms_p99'])}

(`act_ms`: one learned-planner decision for one 4-cluster, `mcis bench planner`.)

## Stream messages (`mcis bench messages`): joint values to serialized bytes, µs

{md_table([message_row], ['joint_state_plain_us', 'joint_state_preserialized_us',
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

{md_table(backends['rows'], ['pairs', 'threads', 'torch_ms', 'onnxruntime_ms',
                             'torch_over_onnxruntime', 'torch_gflop_per_s',
                             'onnxruntime_gflop_per_s', 'matmul_gflop_per_s'])}

## Scene steps (`mcis bench scene`): the synthesis worker's work per 1 s clip

Generation of every group plus the batched IK that turns the clip into joint values
(torch backend, 2 threads; the live graph's own clip times are in its table below).

{md_table(scene_rows, ['characters', 'generation', 'steps', 'ms_per_clip',
                       'ms_per_character_clip', 'capacity_realtime_factor'])}

Sequential / batched time, same run:

{md_table(ratio, ['characters', 'sequential_over_batched'])}

## The live graph (`mcis bench live`): all four nodes over real DDS, planner and markers on

{live_seconds} s streamed per N (the first seconds are not measured);
realtime_factor = seconds of motion streamed per wall second (1.0 = keeping up). Stream
process on `SCHED_FIFO` priority {fifo}
(`synthesis:stream_priority`; 0: normal scheduling; `stream_fifo_priority` in the JSON says
what the node got).

{md_table(live_rows, ['characters', 'realtime_factor', 'underruns', 'clip_compute_ms_p50',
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
{long_seconds} s run):

{md_table(by_node, by_node_cols)}

![per-character cost](img/performance_cost.png)

## Capacity (`mcis bench capacity --min 32`): the most characters in real time, per GFLOP/s

{_capacity_text(capacity)}

## A real-time subscriber (`mcis bench live --characters 64 --duration {live_seconds}
--rt-probe-priority {rt_probe_priority}`)

A second probe on `SCHED_FIFO` priority {rt_probe_priority} timing the same messages
in the same run, as a real-time controller runs (empty where refused);
`joint_state_latency_ms_p99`: the normally scheduled probe beside it.

{rt_txt}

## 64 characters for {long_seconds} s (`mcis bench live --characters 64 --duration
{long_seconds}`)

{long_txt}

Where the normally scheduled probe waited for a CPU in that run (`--sched-trace 10`: `perf
sched record -a` for 10 s in the middle of it, `mcis_ros/ros/sched_trace.py`): its threads'
scheduling delays, and for the delays over 1 ms, the share of that waiting time during which
each process ran on a CPU (or a CPU was idle; shares add up to more than 1 on 2 CPUs).

{waits_txt}

## Quality at 64 characters: live settings vs. the unbatched, full-step reference

`mcis generate --characters 64 --clips 6 --policy random`, seeds 0-2, metrics of
`mcis eval scene`, mean over seeds.

{md_table(quality, list(quality[0]))}

## Where the time goes (cProfile of two 64-character scene steps)

```
{profile}
```
"""
    out.write_text(md + preserved_section(out, '## Notes'))
