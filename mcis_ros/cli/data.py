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

"""``mcis data``: build, inspect and import processed two-person motion sets."""

from pathlib import Path

from mcis_ros.cli.common import CliError, existing_dir, positive_int, print_json
from mcis_ros.core import paths
from mcis_ros.core.motion import interhuman, salsa
from mcis_ros.core.motion.asf_amc import MocapFormatError
from mcis_ros.core.motion.dataset import DatasetError, load_motion_set, load_split, \
    save_motion_set

DEFAULT_SOURCE = Path('..') / 'shared' / 'data' / 'cmu_mocap' / 'asfamc'


def register(sub) -> None:
    """Add ``mcis data`` and its subcommands."""
    p = sub.add_parser('data', help='build and inspect the processed motion set',
                       description='Build and inspect the processed two-person motion set.')
    dsub = p.add_subparsers(dest='data_command', metavar='SUBCOMMAND')
    dsub.required = True

    prep = dsub.add_parser(
        'prepare', help='build the processed CMU salsa set from ASF/AMC files',
        description='Parse the CMU salsa takes (subjects 60 + 61), retarget them to the '
                    '22-joint skeleton, resample to 30 fps, trim the apart phases and write '
                    'the compact float16 file that ships with the package.')
    prep.add_argument('--source', type=existing_dir, default=None,
                      help=f'folder with 60.asf, 61.asf, 60_XX.amc, 61_XX.amc '
                           f'(default: {DEFAULT_SOURCE}/ or $MCIS_CMU_DIR)')
    prep.add_argument('--out', type=Path, default=None,
                      help='output .npz (default: the shipped mcis_ros/assets/'
                           f'{paths.DEFAULT_DATA})')
    prep.set_defaults(func=_prepare)

    stats = dsub.add_parser('stats', help='print summary numbers of a processed set',
                            description='Print pairs, frames, fps, feature size and seconds.')
    stats.add_argument('path', nargs='?', type=Path, default=None,
                       help='processed .npz (default: the shipped set)')
    stats.add_argument('--split', type=Path, default=None,
                       help='split file to report per-split numbers (default: shipped)')
    stats.add_argument('--json', action='store_true', help='print JSON')
    stats.set_defaults(func=_stats)

    ih = dsub.add_parser(
        'import-interhuman', help='convert InterHuman clips into a processed set',
        description='Convert InterHuman motions_processed/person1|person2/<id>.npy and '
                    'annots/<id>.txt into a processed set (Y up, per-person floor, fitted '
                    'skeletons, IK rotations, 30 fps), with the split and captions as JSON '
                    'next to it. InterHuman is CC BY-NC-SA: keep the output local.')
    ih.add_argument('data_root', type=Path, metavar='DATA_ROOT',
                    help='InterHuman folder with motions_processed/, annots/, train.txt ...')
    ih.add_argument('--out', type=Path, required=True, help='output .npz')
    ih.add_argument('--captions', metavar='REGEX', default=None,
                    help=r'keep clips whose captions match (case-insensitive), e.g. \bdanc\w*')
    ih.add_argument('--min-caption-matches', type=positive_int, default=None, metavar='N',
                    help='caption lines that must match --captions (default: 1)')
    ih.add_argument('--min-frames', type=positive_int, default=None, metavar='N',
                    help='skip shorter clips (default: the model window + 1)')
    ih.add_argument('--limit', type=positive_int, default=None, metavar='N',
                    help='stop after N kept clips')
    ih.set_defaults(func=_import_interhuman)


def _prepare(args) -> int:
    import os
    source = args.source or Path(os.environ.get('MCIS_CMU_DIR', DEFAULT_SOURCE))
    if not source.is_dir():
        raise CliError(f'CMU source folder not found: {source} (use --source)')
    out = args.out or (paths.PACKAGE_DIR / 'assets' / paths.DEFAULT_DATA)
    try:
        motion_set = salsa.build(source, progress=lambda m: print(m, flush=True))
    except (MocapFormatError, FileNotFoundError, ValueError) as exc:
        raise CliError(str(exc)) from exc
    out.parent.mkdir(parents=True, exist_ok=True)
    save_motion_set(motion_set, out)
    size_mb = out.stat().st_size / 1e6
    print(f'wrote {out} ({size_mb:.1f} MB): {motion_set.stats()}')
    return 0


def _stats(args) -> int:
    try:
        path = args.path or paths.find(paths.DEFAULT_DATA)
        motion_set = load_motion_set(path)
        split_path = args.split or paths.find(paths.DEFAULT_SPLIT)
        split = load_split(split_path)
    except (DatasetError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from exc
    out = motion_set.stats()
    out['splits'] = {}
    for key in ('train', 'val', 'test'):
        names = [n for n in split[key] if n in {t.name for t in motion_set.takes}]
        sub = motion_set.subset(names)
        out['splits'][key] = {'pairs': len(sub.takes), 'frames': sub.num_frames,
                              'takes': names}
    if args.json:
        print_json(out)
    else:
        for k, v in out.items():
            if k != 'splits':
                print(f'{k:14s} {v}')
        for k, v in out['splits'].items():
            print(f'{k:14s} {v["pairs"]} pairs, {v["frames"]} frames')
    return 0


def _import_interhuman(args) -> int:
    if not args.data_root.is_dir():
        raise CliError(f'InterHuman folder not found: {args.data_root}')
    if args.out.suffix != '.npz' or args.out.is_dir():
        raise CliError(f'--out must be a .npz file path, got {args.out}')
    if args.min_caption_matches is not None and args.captions is None:
        raise CliError('--min-caption-matches needs --captions')
    try:
        if args.captions is not None:
            interhuman.compile_caption_filter(args.captions)
        result = interhuman.import_interhuman(
            args.data_root, captions=args.captions,
            min_caption_matches=args.min_caption_matches or 1, min_frames=args.min_frames,
            limit=args.limit, progress=lambda m: print(m, flush=True))
    except (interhuman.InterHumanError, ValueError, OSError) as exc:
        raise CliError(str(exc)) from exc
    summary = result.summary()
    skipped = ', '.join(f'{n} {r}' for r, n in summary['skipped'].items()) or 'none'
    if not result.kept:
        raise CliError(f'no clip kept of {summary["examined"]} examined; skipped: {skipped}')
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        save_motion_set(result.motion_set, args.out)
        written = interhuman.write_sidecars(result, args.out)
    except OSError as exc:
        raise CliError(f'cannot write {args.out}: {exc}') from exc
    stats = result.motion_set.stats()
    print(f'kept {summary["kept"]} of {summary["examined"]} clips examined '
          f'({summary["available"]} in person1/): {stats["frames"]} frames, '
          f'{stats["seconds"]} s at {stats["fps"]:g} fps')
    print(f'skipped: {skipped}; clips need {result.min_frames} frames')
    for reason, ids in result.skipped.items():
        more = f' (+{len(ids) - 10} more)' if len(ids) > 10 else ''
        print(f'  {reason}: {" ".join(ids[:10])}{more}')
    print(f'wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB)')
    if 'split' in written:
        sizes = ', '.join(f'{k} {v}' for k, v in summary['split'].items())
        print(f'wrote {written["split"]} ({sizes})')
    else:
        print('no train/val/test.txt under DATA_ROOT: no split file written')
    print(f'wrote {written["captions"]}')
    print('InterHuman is CC BY-NC-SA 4.0: keep these files local, do not redistribute')
    return 0
