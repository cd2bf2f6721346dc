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
``mcis eval``: measure generated motion against the held-out test takes.

``mcis eval model`` generates chained two-person sequences with the diffusion model and
computes the same metrics (``mcis_ros.core.metrics``) on them and on the test takes of the
processed data set; see ``MODEL_DESCRIPTION`` for exactly which windows each side uses.
"""

import argparse
import json
import math
from pathlib import Path
import shutil
import time
from typing import Dict, List, Sequence

from mcis_ros.cli.common import (
    CliError, non_negative_int, positive_float, positive_int, print_json)
from mcis_ros.core import metrics, paths
from mcis_ros.core.config import SPACINGS
from mcis_ros.core.metrics.kinematic import JERK_STENCIL
import numpy as np

DEFAULT_PAIRS = 16
DEFAULT_SECONDS = 10.0
DEFAULT_FD_SECONDS = 2.0

MODEL_DESCRIPTION = """\
Generate --pairs chained two-person sequences of --seconds each with the diffusion model
(first clip from noise at the origin, then each clip inpainted from the last prefix frames)
and compare them with the held-out TEST takes of the processed data set.

Per-sequence metrics ("model": the generated sequences; "data": the test takes cut into
windows of the same number of frames, ceil(L / frames) evenly spaced windows per take of L
frames, so every frame is covered):
  foot_skate               mean horizontal foot speed in contact (m/s)
  bone_length_cv           coefficient of variation of bone lengths over a sequence
  penetration_rate         fraction of frames with the two pelvises < 0.3 m apart
  partner_distance_mean_m  mean horizontal pelvis distance (m)
  hip_distance_m2          the paper's HD for a pair: mean squared pelvis distance (m^2)
  transition_smoothness    peak jerk (m/frame^3) around the model's clip boundaries; data:
                           the same frames of each window (no cut there: the natural level)
frechet_distance: kinematic features (metrics.KINEMATIC_FEATURE_NAMES) of sliding windows
of --fd-seconds (stride half a window), z-scored with the test windows' statistics. Model:
generated windows vs test windows. Data: as many train-take windows as the model has
(random, --seed; all if fewer) vs test windows, i.e. what held-out real motion scores.
"""


def register(sub) -> None:
    """Add ``mcis eval`` and its subcommands."""
    p = sub.add_parser('eval', help='evaluate the model against held-out data',
                       description='Evaluate generated motion against held-out data.')
    esub = p.add_subparsers(dest='eval_command', metavar='SUBCOMMAND')
    esub.required = True
    m = esub.add_parser('model', help='metrics of the two-person model vs the test takes',
                        description=MODEL_DESCRIPTION,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    m.add_argument('--model', type=Path, default=None, metavar='STEM',
                   help=f'model checkpoint stem (default: the shipped {paths.DEFAULT_MODEL})')
    m.add_argument('--data', type=Path, default=None,
                   help='processed data set (default: the shipped one)')
    m.add_argument('--split', type=Path, default=None,
                   help='split JSON naming the test and train takes (default: shipped)')
    m.add_argument('--pairs', type=positive_int, default=DEFAULT_PAIRS,
                   help=f'generated sequences (default {DEFAULT_PAIRS})')
    m.add_argument('--seconds', type=positive_float, default=DEFAULT_SECONDS,
                   help=f'length of each sequence and data window (default {DEFAULT_SECONDS:g})')
    m.add_argument('--fd-seconds', type=positive_float, default=DEFAULT_FD_SECONDS,
                   help='window length of the Frechet-distance features '
                        f'(default {DEFAULT_FD_SECONDS:g})')
    m.add_argument('--seed', type=non_negative_int, default=0,
                   help='seed of the generation and of the train-window draw (default 0)')
    m.add_argument('--steps', type=positive_int, default=None,
                   help="DDIM sampler steps (default: the model's own)")
    m.add_argument('--spacing', choices=SPACINGS, default=None,
                   help="DDIM timestep spacing (default: the model's own)")
    m.add_argument('--threads', type=non_negative_int, default=0,
                   help='torch CPU threads, 0: leave as is (default)')
    m.add_argument('--json', action='store_true', help='print one JSON document')
    m.set_defaults(func=_eval_model)

    sc = esub.add_parser('scene', help='TS, HD, penetration and foot skating of a scene',
                         description=SCENE_DESCRIPTION,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    sc.add_argument('sequence', type=Path, help='sequence file written by mcis generate')
    sc.add_argument('--json', action='store_true', help='print one JSON document')
    sc.set_defaults(func=_eval_scene)

    pp = esub.add_parser(
        'paper', help="reproduce the seed's Tables 1-2 and HD density; write docs/results.md",
        description='Table 1 (4 characters): intergen, intergen_dagger (space + random), ours '
                    '(space + learned planner): TS, HD, penetration, mean +- std over --seeds '
                    'seeds of --clips clips. Table 2: adding characters (4 -> 12, one per '
                    'clip), a large scene (--large characters, planner per cluster), transfer '
                    'to another motion type. HD density figure and renders of a 4- and a '
                    '16-character scene. Writes docs/results.md and docs/img/results_*.')
    pp.add_argument('--seeds', type=positive_int, default=5)
    pp.add_argument('--clips', type=positive_int, default=20)
    pp.add_argument('--large', type=positive_int, default=32)
    pp.add_argument('--planner', type=Path, default=None, help='planner stem (default shipped)')
    pp.add_argument('--planner-run', type=Path, default=None,
                    help='training run folder of that planner (mcis train planner --out): '
                         'its learning curve and held-out returns go into the report')
    pp.add_argument('--out', type=Path, default=Path('docs/results.md'))
    pp.add_argument('--threads', type=positive_int, default=2)
    pp.add_argument('--json', action='store_true', help='print one JSON object per row')
    pp.set_defaults(func=_eval_paper)


SCENE_DESCRIPTION = """\
Metrics of a multi-character sequence (real characters only; virtual ones are never
reported):
  ts            the seed's transition smoothness: per clip boundary, the peak over a window
                of +-5 frames of the per-frame jerk (FlowMDM: third difference, m/frame^3,
                L1 over xyz, max over joints) averaged over the characters present on both
                sides; mean over boundaries
  ts_regroup    the same, counting only characters whose partner changed at that boundary
  hd            the seed's hip distance HD = 2/(N(N-1)F) sum_f sum_i<j |h_i - h_j|^2 (m^2)
  penetration_rate  fraction of (frame, pair in different groups) with pelvises < 0.3 m
  foot_skate    mean horizontal foot speed in contact (m/s)
  transitions   number of clip boundaries; regroupings: boundaries with a partner change
"""


def scene_metrics(seq) -> Dict[str, object]:
    """Return the ``mcis eval scene`` metrics of a MotionSequence (real characters only)."""
    real = ~np.asarray(seq.virtual, dtype=bool)
    pos = seq.positions[real]
    active_clip = seq.active[:, real]
    frames = seq.num_frames
    active = metrics.per_frame(active_clip.astype(np.int64), seq.clip_starts,
                               frames).astype(bool)  # (C, T)
    bounds = [int(b) for b in seq.clip_starts[1:]]
    both = active_clip[1:] & active_clip[:-1]  # present on both sides of each boundary
    changed = metrics.changed_partners(seq.partners, seq.active)[:, real] & both
    ts = metrics.transition_smoothness(pos, bounds, characters=both) if bounds else None
    ts_r = (metrics.transition_smoothness(pos, bounds, characters=changed)
            if bounds and changed.any() else None)
    groups = metrics.per_frame(metrics.groups_from_partners(seq.partners), seq.clip_starts,
                               frames)[real]
    return {
        'ts': _finite(ts.mean) if ts else None,
        'ts_regroup': _finite(ts_r.mean) if ts_r else None,
        'hd': _finite(metrics.hip_distance(pos, active)),
        'penetration_rate': _finite(metrics.penetration_rate(pos, groups, active=active)),
        'foot_skate': _finite(metrics.foot_skate(pos, seq.fps)),
        'transitions': len(bounds),
        'regroupings': int(changed.any(axis=1).sum()) if bounds else 0,
        'characters': int(real.sum()),
        'frames': frames,
    }


def _eval_scene(args) -> int:
    from mcis_ros.core.motion.sequence import MotionSequence, SequenceError
    try:
        seq = MotionSequence.load(args.sequence)
    except SequenceError as exc:
        raise CliError(str(exc)) from exc
    out = scene_metrics(seq)
    out['meta'] = seq.meta
    if args.json:
        print_json(out)
    else:
        for k, v in out.items():
            if k != 'meta':
                print(f'{k:18s} {v}')
    return 0


def spread_starts(length: int, frames: int) -> List[int]:
    """Return ceil(length / frames) window starts evenly spread over [0, length - frames]."""
    if length < frames:
        return []
    n = max(1, math.ceil(length / frames))
    return [int(s) for s in np.round(np.linspace(0, length - frames, n))]


def sliding_windows(sequences: Sequence, frames: int, stride: int):
    """Cut sequences of pair positions (T, 2, 22, 3) into windows (N, frames, 2, 22, 3)."""
    out = [seq[s:s + frames] for seq in sequences
           for s in range(0, seq.shape[0] - frames + 1, stride)]
    return np.stack(out) if out else np.zeros((0, frames, 2, 22, 3))


def sequence_metrics(pos, fps: float, boundaries: Sequence[int]) -> Dict[str, float]:
    """Compute the per-sequence metrics of pair positions (B, T, 2, 22, 3)."""
    persons = np.swapaxes(pos, 1, 2)  # (B, 2, T, 22, 3)
    peaks = [metrics.transition_smoothness(p, boundaries).per_transition for p in persons] \
        if len(boundaries) else []
    return {
        'foot_skate': metrics.foot_skate(persons, fps),
        'bone_length_cv': metrics.bone_length_cv(persons),
        'penetration_rate': metrics.pair_penetration_rate(pos),
        'partner_distance_mean_m': metrics.partner_distance(pos),
        'hip_distance_m2': float(np.mean([metrics.hip_distance(p) for p in persons])),
        'transition_smoothness': float(np.mean(np.concatenate(peaks))) if peaks else math.nan,
    }


def _finite(x):
    return float(x) if x is not None and math.isfinite(x) else None


def _eval_model(args) -> int:
    from mcis_ros.core.model.checkpoint import CheckpointError, load_bundle
    from mcis_ros.core.motion.dataset import DatasetError, load_motion_set, load_split
    try:
        stem = args.model if args.model is not None else paths.find(paths.DEFAULT_MODEL)
        bundle = load_bundle(stem)
        data_path = args.data or paths.find(paths.DEFAULT_DATA)
        split_path = args.split or paths.find(paths.DEFAULT_SPLIT)
        data = load_motion_set(data_path)
        split = load_split(split_path)
    except (CheckpointError, DatasetError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from exc
    report, _ = model_report(bundle, data, split, pairs=args.pairs, seconds=args.seconds,
                             fd_seconds=args.fd_seconds, seed=args.seed, steps=args.steps,
                             spacing=args.spacing, threads=args.threads)
    report['meta'].update(model=str(stem), data=str(data_path), split=str(split_path))
    if args.json:
        print_json(report)
    else:
        _print_table(report)
    return 0


def model_report(bundle, data, split, pairs: int = DEFAULT_PAIRS,
                 seconds: float = DEFAULT_SECONDS, fd_seconds: float = DEFAULT_FD_SECONDS,
                 seed: int = 0, steps=None, threads: int = 0, spacing=None):
    """
    Return the report of ``mcis eval model`` and the generated positions (B, T, 2, 22, 3).

    Raises CliError on bad input.
    """
    from mcis_ros.core.motion.representation import feature_positions
    from mcis_ros.core.sampler.clips import generate_pair_sequences, PairClipSampler

    try:
        test_set = data.subset(split['test'])
        train_set = data.subset(split['train'])
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    clip = bundle.clip_cfg
    fps = float(clip.fps)
    if abs(fps - data.fps) > 1e-6:
        raise CliError(f'the model runs at {fps:g} fps but the data set at {data.fps:g} fps')
    frames = int(round(seconds * fps))
    fd_frames = int(round(fd_seconds * fps))
    if frames < JERK_STENCIL:
        raise CliError(f'--seconds {seconds:g} is {frames} frames; need at least 4')
    if not 2 <= fd_frames <= frames:
        raise CliError(f'--fd-seconds {fd_seconds:g} is {fd_frames} frames; need 2 to '
                       f'{frames} (--seconds)')
    if not test_set.takes or not train_set.takes:
        raise CliError('the split needs test and train takes')
    longest = max(t.num_frames for t in test_set.takes)
    if longest < frames:
        raise CliError(f'--seconds {seconds:g} ({frames} frames) is longer than every '
                       f'test take (longest {longest} frames)')
    num_clips = 1 + max(0, math.ceil((frames - clip.window) / clip.clip_frames))
    if num_clips > 1 and clip.prefix_frames < 1:
        raise CliError(f'a model without prefix frames cannot chain clips; '
                       f'--seconds must be at most {clip.window / fps:g}')
    boundaries = [clip.window + k * clip.clip_frames for k in range(num_clips - 1)]

    # Model side: chained sequences, trimmed to the requested length.
    t0 = time.monotonic()
    try:
        sampler = PairClipSampler(bundle, steps=steps, spacing=spacing, threads=threads)
        feats = generate_pair_sequences(sampler, pairs, num_clips, seed=seed)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    gen_s = time.monotonic() - t0
    model_pos = feature_positions(feats[:, :frames])  # (B, T, 2, 22, 3)

    # Data side: the test takes as windows of the same length.
    takes = [np.swapaxes(t.positions, 0, 1) for t in test_set.takes]  # (L, 2, 22, 3) each
    starts = {t.name: spread_starts(t.num_frames, frames) for t in test_set.takes}
    data_pos = np.stack([seq[s:s + frames] for seq, t in zip(takes, test_set.takes)
                         for s in starts[t.name]])

    model_m = sequence_metrics(model_pos, fps, boundaries)
    data_m = sequence_metrics(data_pos, fps, boundaries)

    # Frechet distance on kinematic features of shorter sliding windows.
    stride = max(1, fd_frames // 2)
    win_model = sliding_windows(list(model_pos), fd_frames, stride)
    win_test = sliding_windows(takes, fd_frames, stride)
    win_train = sliding_windows([np.swapaxes(t.positions, 0, 1) for t in train_set.takes],
                                fd_frames, stride)
    rng = np.random.default_rng(seed)
    if win_train.shape[0] > win_model.shape[0]:
        pick = np.sort(rng.choice(win_train.shape[0], win_model.shape[0], replace=False))
        win_train = win_train[pick]
    counts = {'model_windows': int(win_model.shape[0]), 'test_windows': int(win_test.shape[0]),
              'train_windows': int(win_train.shape[0])}
    if min(counts.values()) < 2:
        raise CliError(f'the Frechet distance needs at least 2 windows per side, got {counts}; '
                       'use more --pairs or a shorter --fd-seconds')
    f_test = metrics.kinematic_features(win_test, fps)
    f_model = metrics.standardize(metrics.kinematic_features(win_model, fps), f_test)
    f_train = metrics.standardize(metrics.kinematic_features(win_train, fps), f_test)
    f_test = metrics.standardize(f_test, f_test)
    model_m['frechet_distance'] = metrics.frechet_distance(f_model, f_test)
    data_m['frechet_distance'] = metrics.frechet_distance(f_train, f_test)

    report = {name: {'model': _finite(model_m[name]), 'data': _finite(data_m[name])}
              for name in model_m}
    report['meta'] = {
        'model_data_version': bundle.data_version,
        'model_parameters': int(bundle.model.num_parameters()),
        'data_version': data.data_version,
        'test_takes': [t.name for t in test_set.takes],
        'fps': fps,
        'pairs': int(pairs),
        'seconds': frames / fps,
        'frames': frames,
        'clips': num_clips,
        'clip_frames': clip.clip_frames,
        'prefix_frames': clip.prefix_frames,
        'clip_boundaries': boundaries,
        'steps': int(sampler.steps), 'spacing': sampler.spacing,
        'eta': float(sampler.eta),
        'seeds': {'generation': int(seed), 'train_windows': int(seed)},
        'generation_s': round(gen_s, 3),
        'data_windows': int(data_pos.shape[0]),
        'data_window_starts': starts,
        'transition_window': metrics.DEFAULT_TS_WINDOW,
        'frechet': dict(counts, window_frames=fd_frames, stride_frames=stride,
                        features=list(metrics.KINEMATIC_FEATURE_NAMES),
                        standardized_by='test windows',
                        data_side='train windows (as many as the model has) vs test windows'),
    }
    return report, model_pos


def _print_table(report) -> None:
    meta = report['meta']
    print(f'model {meta["model"]} ({meta["steps"]} steps, seed {meta["seeds"]["generation"]}),'
          f' {meta["pairs"]} x {meta["frames"]} frames vs {meta["data_windows"]} windows of '
          f'the test takes of {meta["data_version"]}')
    print(f'{"metric":<26}{"model":>12}{"data":>12}')
    for name, vals in report.items():
        if name == 'meta':
            continue
        cells = ''.join(f'{"-" if v is None else format(v, ".4g"):>12}'
                        for v in (vals['model'], vals['data']))
        print(f'{name:<26}{cells}')


def _paper_row(name: str, runs: List[Dict[str, object]], seeds: List[int],
               note: str = '') -> Dict[str, object]:
    def ms(key):
        v = np.array([r[key] for r in runs if r.get(key) is not None], dtype=np.float64)
        return (float(v.mean()), float(v.std())) if v.size else (None, None)
    row = {'row': name, 'seeds': seeds, 'note': note}
    for key, out in (('ts', 'ts'), ('hd', 'hd'), ('penetration_rate', 'penetration_rate'),
                     ('ts_regroup', 'ts_regroup'), ('foot_skate', 'foot_skate')):
        mean, std = ms(key)
        row[out] = mean
        row[f'{out}_std'] = std
    row['regroupings_per_run'] = float(np.mean([r['regroupings'] for r in runs]))
    return row


def _eval_paper(args) -> int:
    import torch
    from mcis_ros.cli.bench import machine
    from mcis_ros.cli.generate import build_scene, make_policy, run_scene
    from mcis_ros.core.metrics import pairwise_hip_distances
    from mcis_ros.core.interaction.scene import SceneError
    from mcis_ros.viz.render import render, RenderConfig
    torch.set_num_threads(args.threads)
    t_start = time.time()
    training = planner_training(args.planner_run) if args.planner_run else None
    seeds = list(range(args.seeds))
    methods = {'intergen': ('intergen', 'keep'), 'intergen_dagger': ('space', 'random'),
               'ours': ('space', 'learned')}
    rows, densities = [], {}
    for name, (mode, policy) in methods.items():
        runs, hd_vals = [], []
        for seed in seeds:
            scene = build_scene(mode=mode, seed=seed, threads=args.threads)
            run_scene(scene, 4, args.clips, make_policy(policy, seed, args.planner))
            seq = scene.to_sequence()
            runs.append(scene_metrics(seq))
            real = ~seq.virtual
            d2, _ = pairwise_hip_distances(seq.positions[real])
            hd_vals.append(np.asarray(d2).ravel())
        densities[name] = np.concatenate(hd_vals)
        rows.append(_paper_row(name, runs, seeds, f'4 characters, {args.clips} clips'))
        print(json.dumps(rows[-1]), flush=True)

    # Table 2: adding characters while running (4 -> 12, one per clip, learned planner).
    runs = []
    for seed in seeds:
        scene = build_scene(seed=seed, threads=args.threads)
        plan = make_policy('learned', seed, args.planner)
        try:
            scene.reset(4)
            for clip in range(args.clips):
                if len(scene.real_ids) < 12:
                    scene.add_character()
                scene.step(plan(scene))
        except SceneError as exc:
            raise CliError(str(exc)) from exc
        runs.append(scene_metrics(scene.to_sequence()))
    rows.append(_paper_row('adding_characters', runs, seeds,
                           f'start with 4, one more per clip up to 12, {args.clips} clips'))
    print(json.dumps(rows[-1]), flush=True)
    runs = []
    for seed in seeds:
        scene = build_scene(seed=seed, threads=args.threads)
        run_scene(scene, args.large, args.clips, make_policy('learned', seed, args.planner))
        runs.append(scene_metrics(scene.to_sequence()))
    rows.append(_paper_row('large_scene', runs, seeds,
                           f'{args.large} characters at once, planner per cluster'))
    print(json.dumps(rows[-1]), flush=True)
    rows.append({'row': 'other_motion_type', 'seeds': [], 'ts': None, 'hd': None,
                 'penetration_rate': None,
                 'note': 'not run: no open two-person data of another motion type is available '
                         'here (CMU pairs 18-23 are not in ../shared; InterHuman is CC BY-NC-SA '
                         'and not shipped). `mcis data import-interhuman --captions` + '
                         '`mcis train model` would give such a model.'})

    img = args.out.parent / 'img'
    img.mkdir(parents=True, exist_ok=True)
    _plot_density(densities, img / 'results_hd_density.png')
    for n, clips in ((4, 16), (16, 16)):
        scene = build_scene(seed=0, threads=args.threads)
        run_scene(scene, n, clips, make_policy('learned', 0, args.planner))
        render(scene.to_sequence({'name': f'{n} characters, learned planner, seed 0'}),
               img / f'results_{n}.gif',
               RenderConfig(render_fps=10.0, colour='by_group', partner_lines=True,
                            trail_s=1.0, virtual='hide'))
    if training:
        shutil.copyfile(args.planner_run / 'learning.png', img / 'planner_learning.png')
    _write_results(args, rows, machine(), time.time() - t_start, training)
    if args.json:
        for row in rows:
            print(json.dumps(row))
    return 0


def planner_training(run: Path) -> Dict[str, float]:
    """Return first/final held-out returns of a planner run (its eval.csv); checks files."""
    import csv
    for name in ('eval.csv', 'learning.png'):
        if not (run / name).is_file():
            raise CliError(f'--planner-run {run}: no {name} (a mcis train planner --out folder?)')
    with open(run / 'eval.csv', newline='') as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise CliError(f'--planner-run {run}: eval.csv has no rows')
    try:
        first, last = rows[0], rows[-1]
        return {'first_return': float(first['return_mean']),
                'final_return': float(last['return_mean']),
                'final_r_smooth': float(last['r_smooth']), 'final_r_div': float(last['r_div']),
                'random_return': float(last['random_return_mean']),
                'timesteps': int(float(last['timesteps'])), 'seconds': float(last['seconds'])}
    except (KeyError, ValueError) as exc:
        raise CliError(f'--planner-run {run}: eval.csv: bad column or value ({exc})') from exc


def _plot_density(densities: Dict[str, np.ndarray], out: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    hi = max(float(np.percentile(v, 99)) for v in densities.values())
    bins = np.linspace(0.0, hi, 80)
    for name, values in densities.items():
        hist, edges = np.histogram(values, bins=bins, density=True)
        centres = (edges[1:] + edges[:-1]) / 2
        kernel = np.exp(-0.5 * np.linspace(-2, 2, 9) ** 2)
        ax.plot(centres, np.convolve(hist, kernel / kernel.sum(), mode='same'), label=name)
    ax.set_xlabel('squared hip distance between two characters (m^2)')
    ax.set_ylabel('density')
    ax.set_title('HD density, 4 characters (all pairs, all frames, all seeds)')
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def _fmt(row, key):
    v, s = row.get(key), row.get(f'{key}_std')
    if v is None:
        return 'n/a'
    return f'{v:.4g} ± {s:.2g}' if s is not None else f'{v:.4g}'


def _write_results(args, rows, m, seconds, training=None) -> None:
    from mcis_ros.cli.docs import preserved_section
    t1 = ['| method | TS (m/frame^3) ↓ | HD (m^2) | penetration rate | TS at re-groupings |',
          '|---|---|---|---|---|']
    for r in rows[:3]:
        t1.append(f"| {r['row']} | {_fmt(r, 'ts')} | {_fmt(r, 'hd')} | "
                  f"{_fmt(r, 'penetration_rate')} | {_fmt(r, 'ts_regroup')} |")
    t2 = ['| application | TS (m/frame^3) | HD (m^2) | penetration rate | setting |',
          '|---|---|---|---|---|']
    for r in rows[3:]:
        t2.append(f"| {r['row']} | {_fmt(r, 'ts')} | {_fmt(r, 'hd')} | "
                  f"{_fmt(r, 'penetration_rate')} | {r['note']} |")
    t1_s, t2_s = '\n'.join(t1), '\n'.join(t2)
    if training:
        planner_s = (
            f'From `{args.planner_run}/eval.csv` (`mcis train planner`): PPO over '
            f"{training['timesteps']} clips in {training['seconds'] / 60:.0f} min. Held-out "
            'return per 12-clip episode (deterministic policy, 4 held-out seeds): '
            f"{training['first_return']:.2f} untrained, {training['final_return']:.2f} "
            f"trained (r_smooth {training['final_r_smooth']:.2f} + r_div "
            f"{training['final_r_div']:.2f}); a uniformly random choice gets "
            f"{training['random_return']:.2f}.\n\n"
            '![planner learning curve](img/planner_learning.png)\n')
    else:
        planner_s = '(not reported: run with `--planner-run` to include the learning curve)\n'
    md = f"""# The seed's evaluation, reproduced on our model

Written by `mcis eval paper --seeds {args.seeds} --clips {args.clips} --large {args.large}`
on {m.get('cpu')}, {m['cpus']} cores, {time.strftime('%Y-%m-%d')}, in {seconds / 60:.0f} min;
shipped diffusion model and planner, seeds {', '.join(map(str, range(args.seeds)))}. Each run
is `mcis generate` + `mcis eval scene` (definitions: `mcis eval scene --help`): TS is the
peak jerk around each clip boundary (per-frame units), HD the seed's squared hip distance,
penetration the fraction of (frame, pair in different groups) with pelvises < 0.3 m.

## Table 1 (4 characters, {args.clips} clips, mean ± std over seeds)

{t1_s}

## Table 2: extended applications

{t2_s}

## The planner's training

{planner_s}
## HD density

![HD density](img/results_hd_density.png)

## Renders

![4 characters](img/results_4.gif) ![16 characters](img/results_16.gif)

Partners share a colour and are joined by a thin line; colours change when the planner
re-groups a cluster.
"""
    args.out.write_text(md + preserved_section(args.out, '## Discussion'))
