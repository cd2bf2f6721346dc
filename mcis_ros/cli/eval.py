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
processed data set; see ``MODEL_DESCRIPTION`` for exactly which windows each side uses. The
measuring is :mod:`mcis_ros.core.evaluation`; ``mcis eval paper`` is
:mod:`mcis_ros.bench.paper`.
"""

import argparse
import json
from pathlib import Path

from mcis_ros.cli.common import (
    CliError, non_negative_int, positive_float, positive_int, print_json)
from mcis_ros.core import paths
from mcis_ros.core.config import SPACINGS
from mcis_ros.core.evaluation import (
    data_contact_reference, DEFAULT_FD_SECONDS, DEFAULT_PAIRS, DEFAULT_SECONDS,
    EvaluationError, model_report, scene_metrics)
from mcis_ros.core.motion.dataset import DatasetError, load_motion_set, load_split
from mcis_ros.core.motion.sequence import MotionSequence, SequenceError

MODEL_DESCRIPTION = """\
Generate --pairs chained two-person sequences of --seconds each with the diffusion model
(first clip from noise at the origin, then each clip inpainted from the last prefix frames)
and compare them with the held-out TEST takes of the processed data set.

Per-sequence metrics ("model": the generated sequences; "data": the test takes cut into
windows of the same number of frames, ceil(L / frames) evenly spaced windows per take of L
frames, so every frame is covered):
  foot_skate               mean horizontal foot speed in contact (m/s)
  bone_length_cv           coefficient of variation of bone lengths over a sequence, of
                           the output: rigid decoding projects each person's positions
                           onto the median bone lengths of its first window, clip by clip
                           (as the interaction scene does); data: rigid (FK)
  bone_length_cv_raw       the same of the clips as the model decoded them
  penetration_rate         fraction of frames with the two pelvises < 0.3 m apart
  partner_distance_mean_m  mean horizontal pelvis distance (m)
  partner_distance_p5_m    its 5th percentile over frames (m): how close partners come
  partner_capsule_depth_mean_m  body-volume interpenetration: per frame the deepest overlap
                           of any bone capsule of one person with any of the other,
                           max(r1 + r2 - segment distance, 0) (m; radii per body part,
                           metrics.BODY_PART_RADII_M, in meta.capsules); mean over frames
  partner_capsule_depth_p95_m   its 95th percentile over frames (m)
  partner_contact_share    fraction of frames with any capsule overlap (depth > 0)
  partner_deep_share       fraction of frames deeper than the DATA side's
                           partner_capsule_depth_p95_m (the same threshold on both sides;
                           data: about 0.05 by construction, less when its p95 is 0)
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

    sc = esub.add_parser('scene', help='TS, HD, penetration, body contact and foot skating '
                                       'of a scene',
                         description=SCENE_DESCRIPTION,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    sc.add_argument('sequence', type=Path, help='sequence file written by mcis generate')
    sc.add_argument('--data', type=Path, default=None,
                    help='processed data set of the "data" reference (default: the shipped one)')
    sc.add_argument('--split', type=Path, default=None,
                    help='split JSON naming its test takes (default: shipped)')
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

    fr = esub.add_parser(
        'frontier', help='TS against partner-change rate: planners vs random at matched rates',
        description="The test of the seed's claim that the learned planner picks smoother "
                    'transitions (mcis_ros.bench.frontier): four characters, --clips clips, '
                    '--seeds held-out seeds per point; keep, random re-grouping at each --rates '
                    "probability, every --planner, and random at each planner's measured rate "
                    "(paired by seed); with the default guidance and with the seed's "
                    '(boundary continuity off). Writes the plot, replaces the section "Smoothness '
                    'against partner-change rate" of --out and prints the record with --json.')
    fr.add_argument('--planner', action='append', default=None, metavar='LABEL=PLANNER',
                    type=_labelled_planner,
                    help='a planner to place (a shipped name or a stem; repeatable; default: '
                         'every shipped planner, labelled by name)')
    fr.add_argument('--default', default='default', metavar='LABEL',
                    help="the label whose issue-17 target the report checks (default 'default')")
    fr.add_argument('--seeds', type=positive_int, default=5)
    fr.add_argument('--clips', type=positive_int, default=20)
    fr.add_argument('--rates', type=_rates, default=None,
                    help='random re-grouping probabilities, comma separated '
                         '(default 0,0.25,0.5,0.67,1)')
    fr.add_argument('--settings', type=_settings, default=('continuity', 'seed'),
                    help='guidance settings, comma separated: continuity, seed (default both)')
    fr.add_argument('--out', type=Path, default=Path('docs/results.md'))
    fr.add_argument('--png', type=Path, default=Path('docs/img/planner_frontier.png'))
    fr.add_argument('--record', type=Path, default=None, help='also write the JSON record here')
    fr.add_argument('--threads', type=positive_int, default=2)
    fr.add_argument('--json', action='store_true', help='print the record (one JSON document)')
    fr.set_defaults(func=_eval_frontier)


def _labelled_planner(text: str):
    label, sep, stem = text.partition('=')
    if not sep or not label or not stem:
        raise argparse.ArgumentTypeError(f'{text!r}: expected LABEL=PLANNER, e.g. l10=runs/l10/'
                                         'planner')
    return label, stem


def _rates(text: str):
    try:
        rates = [float(v) for v in text.split(',')]
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r}: expected numbers separated by commas')
    if not rates or any(not 0.0 <= r <= 1.0 for r in rates):
        raise argparse.ArgumentTypeError(f'{text!r}: every rate must be in [0, 1]')
    return tuple(rates)


def _settings(text: str):
    names = tuple(v.strip() for v in text.split(','))
    bad = [n for n in names if n not in ('continuity', 'seed')]
    if bad or not names:
        raise argparse.ArgumentTypeError(f'{text!r}: settings are continuity and seed')
    return names


SCENE_DESCRIPTION = """\
Metrics of a multi-character sequence (real characters only; virtual ones are never
reported):
  ts            the seed's transition smoothness: per clip boundary, the peak over a window
                of +-5 frames of the per-frame jerk (FlowMDM: third difference, m/frame^3,
                L1 over xyz, max over joints) averaged over the characters present on both
                sides; mean over boundaries
  ts_regroup    the same, counting only characters whose partner changed at that boundary
  ts_keep       the same, counting only characters who kept their partner there
  hd            the seed's hip distance HD = 2/(N(N-1)F) sum_f sum_i<j |h_i - h_j|^2 (m^2)
  penetration_rate  fraction of (frame, pair in different groups) with pelvises < 0.3 m
  foot_skate    mean horizontal foot speed in contact (m/s)
  bone_length_cv  mean over bones of each bone length's coefficient of variation over the
                frames, per character (0: rigid; scenes decode rigidly since issue 16)
  transitions   number of clip boundaries; regroupings: boundaries with a partner change
  regroup_rate  partner changes per real character per clip boundary (of the characters
                present on both sides)
Body contact, per (frame, pair of active characters); partners: the same group at that
frame, non-partners: different groups. Depth: the deepest overlap of any bone capsule of
one character with any of the other, max(r1 + r2 - segment distance, 0) in m (radii per
body part: mcis_ros.core.metrics.contact.BODY_PART_RADII_M):
  partner_capsule_depth_mean_m, partner_capsule_depth_p95_m   mean, 95th percentile
  partner_contact_share   fraction with any overlap (depth > 0)
  partner_deep_share      fraction deeper than the data's partner 95th percentile
  partner_distance_mean_m, partner_distance_p5_m   horizontal pelvis distance of partners
  partner_close_share     fraction of partner entries with pelvises < 0.3 m (what
                penetration_rate counts for non-partners and mcis eval model for pairs)
  settled_partner_distance_mean_m, settled_partner_distance_p5_m, settled_partner_close_share
                the same over the frames of pairs that have been partners for more than
                1 s in a row (partners that stay together, past the approach after a
                re-grouping)
  nonpartner_capsule_depth_mean_m, nonpartner_capsule_depth_p95_m, nonpartner_contact_share,
  nonpartner_deep_share   the same for non-partners (the data has none: ideally 0)
data: the same partner keys on every frame of the held-out test takes of --data/--split
(salsa partners touch: the reference for what is normal), its p95 being the threshold of
the *_deep_share keys.
"""


def _eval_scene(args) -> int:
    try:
        seq = MotionSequence.load(args.sequence)
    except SequenceError as exc:
        raise CliError(str(exc)) from exc
    try:
        data_path = args.data or paths.find(paths.DEFAULT_DATA)
        split_path = args.split or paths.find(paths.DEFAULT_SPLIT)
        reference = data_contact_reference(load_motion_set(data_path), load_split(split_path))
    except (DatasetError, EvaluationError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from exc
    out = scene_metrics(seq, deep_threshold_m=reference['partner_capsule_depth_p95_m'])
    out['data'] = reference
    out['meta'] = seq.meta
    if args.json:
        print_json(out)
    else:
        for k, v in out.items():
            if k == 'data':
                for name, val in v.items():
                    print(f'data.{name:26s} {val}')
            elif k != 'meta':
                print(f'{k:31s} {v}')
    return 0


def _eval_model(args) -> int:
    # the model loads torch (seconds): imported when it runs, not for --help
    from mcis_ros.core.model.checkpoint import CheckpointError, load_bundle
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


def _eval_frontier(args) -> int:
    import sys
    from mcis_ros.bench import frontier
    from mcis_ros.core.planner.policy import PlannerLoadError, shipped_planners
    planners = dict(args.planner) if args.planner else {
        name: name for name in shipped_planners()}
    if not planners:
        raise CliError('no planner to place: none is shipped; pass --planner LABEL=STEM')
    if args.default not in planners:
        raise CliError(f'--default {args.default!r} is not among the planners '
                       f'({", ".join(planners)})')
    kw = {'rates': args.rates} if args.rates else {}
    try:
        record = frontier.run_frontier(planners, seeds=args.seeds, clips=args.clips,
                                       settings=args.settings, threads=args.threads,
                                       default=args.default,
                                       log=lambda m: print(m, file=sys.stderr), **kw)
    except PlannerLoadError as exc:
        raise CliError(str(exc)) from exc
    frontier.write_frontier(record, args.out, args.png, _frontier_command(args))
    if args.record:
        args.record.write_text(frontier.dump(record))
    if args.json:
        print(frontier.dump(record))
    return 0


def _frontier_command(args) -> str:
    """Return the command line that measured the record (not where it wrote it)."""
    parts = ['mcis eval frontier'] + [f'--planner {k}={v}' for k, v in args.planner or []]
    for flag, value, default in (('--default', args.default, 'default'),
                                 ('--seeds', args.seeds, 5), ('--clips', args.clips, 20)):
        if value != default:
            parts.append(f'{flag} {value}')
    if args.rates:
        parts.append('--rates ' + ','.join(f'{r:g}' for r in args.rates))
    if tuple(args.settings) != ('continuity', 'seed'):
        parts.append('--settings ' + ','.join(args.settings))
    return ' '.join(parts)


def _eval_paper(args) -> int:
    # the paper's runs load torch and matplotlib (seconds): imported when they run
    from mcis_ros.bench.paper import run_paper
    rows = run_paper(args.out, seeds=args.seeds, clips=args.clips, large=args.large,
                     planner=args.planner, planner_run=args.planner_run, threads=args.threads)
    if args.json:
        for row in rows:
            print(json.dumps(row))
    return 0
