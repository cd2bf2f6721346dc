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
``mcis render``: draw a motion sequence or a shipped data take as GIF, MP4 or PNG.

The input is dispatched on its suffix (``INPUT_READERS``): ``.npz`` is a ``MotionSequence``;
``.mcap`` is a recording of the visualizer's ``/mcis/markers`` (``viz.mcap_reader``).
``--take NAME`` renders a take of the processed data set instead (first
``TAKE_DEFAULT_DURATION_S`` seconds unless ``--duration-s``). The output suffix picks the
format (see ``mcis_ros.viz.render``).
"""

import argparse
from pathlib import Path

from mcis_ros.cli.common import CliError, positive_float, positive_int
from mcis_ros.core import paths
from mcis_ros.core.config import ConfigError
from mcis_ros.core.motion.dataset import DatasetError, load_motion_set
from mcis_ros.core.motion.sequence import from_take, MotionSequence, SequenceError
from mcis_ros.viz.mcap_reader import McapReadError, read_marker_mcap
from mcis_ros.viz.render import render, RenderConfig, RenderError

TAKE_DEFAULT_DURATION_S = 15.0
OUTPUT_FORMATS = ('.gif', '.mp4', '.png')


def register(sub) -> None:
    """Add ``mcis render``."""
    p = sub.add_parser(
        'render', help='render a motion sequence to GIF, MP4 or PNG',
        description='Render a multi-character motion sequence (.npz) or a take of the '
                    'processed data set to an animated GIF, an MP4 or a PNG contact sheet. '
                    'The output suffix picks the format.')
    p.add_argument('input', nargs='?', type=Path, default=None, metavar='SEQ',
                   help='sequence file (.npz) or a recording of /mcis/markers (.mcap)')
    p.add_argument('--take', default=None, metavar='NAME',
                   help='render a take of the processed data set instead, e.g. 60_01+61_01 '
                        f'(default length {TAKE_DEFAULT_DURATION_S:g} s)')
    p.add_argument('--data', type=Path, default=None,
                   help='processed data set for --take (default: the shipped one)')
    p.add_argument('--out', type=Path, required=True,
                   help='output file: .gif (animation), .mp4 (video) or .png (contact sheet)')
    p.add_argument('--fps', type=positive_float, default=None,
                   help='frames per second drawn (default 15)')
    p.add_argument('--colour', '--color', dest='colour', default=None,
                   choices=('by_character', 'by_group'),
                   help='one colour per character (default) or per partner group of the clip')
    p.add_argument('--virtual', default=None, choices=('ghost', 'hide', 'show'),
                   help='virtual characters: grey and transparent (default), hidden, or drawn '
                        'like the others')
    p.add_argument('--trail-s', type=_non_negative_float, default=None,
                   help='seconds of pelvis ground track behind each character, 0: none '
                        '(default 1.5)')
    p.add_argument('--start-s', type=_non_negative_float, default=0.0,
                   help='first second to draw (default 0)')
    p.add_argument('--duration-s', type=positive_float, default=None,
                   help='seconds to draw (default: to the end; '
                        f'{TAKE_DEFAULT_DURATION_S:g} s for --take)')
    p.add_argument('--partner-lines', action='store_true',
                   help='draw a thin line between the pelvises of partners')
    p.add_argument('--sheet-frames', type=positive_int, default=None,
                   help='frames on a PNG contact sheet, 1: a single frame (default 6)')
    p.add_argument('--title', default=None,
                   help='title line text (default: the take or sequence name)')
    p.set_defaults(func=_render)


def _non_negative_float(value: str) -> float:
    """Argparse type: a finite number >= 0."""
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {value!r}') from None
    if not 0 <= v < float('inf'):
        raise argparse.ArgumentTypeError(f'must be a finite number >= 0, got {value}')
    return v


def _read_sequence(path: Path):
    try:
        seq = MotionSequence.load(path)
    except SequenceError as exc:
        raise CliError(str(exc)) from exc
    return seq, str(seq.meta.get('take') or seq.meta.get('name') or path.stem)


def _read_mcap(path: Path):
    try:
        seq = read_marker_mcap(path)
    except McapReadError as exc:
        raise CliError(str(exc)) from exc
    return seq, path.stem


# Input suffix -> reader(path) returning (MotionSequence, title).
INPUT_READERS = {'.npz': _read_sequence, '.mcap': _read_mcap}


def _read_take(name: str, data):
    try:
        motion_set = load_motion_set(data or paths.find(paths.DEFAULT_DATA))
        take = motion_set.subset([name]).takes[0]
    except (DatasetError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from exc
    return from_take(take, motion_set.fps), name


def _load(args):
    if (args.input is None) == (args.take is None):
        raise CliError('give either a sequence file or --take NAME')
    if args.take is not None:
        return _read_take(args.take, args.data)
    path = args.input
    reader = INPUT_READERS.get(path.suffix.lower())
    if reader is None:
        raise CliError(f'{path}: unknown input type {path.suffix or "(no suffix)"!r} '
                       f'(use {", ".join(INPUT_READERS)})')
    if not path.is_file():
        raise CliError(f'no such file: {path}')
    return reader(path)


def _render(args) -> int:
    out = args.out
    if out.suffix.lower() not in OUTPUT_FORMATS:
        raise CliError(f'{out}: unknown output format {out.suffix or "(no suffix)"!r} '
                       f'(use {", ".join(OUTPUT_FORMATS)})')
    seq, title = _load(args)
    options = {'render_fps': args.fps, 'colour': args.colour, 'virtual': args.virtual,
               'trail_s': args.trail_s, 'sheet_frames': args.sheet_frames}
    options = {k: v for k, v in options.items() if v is not None}
    duration = args.duration_s
    if duration is None and args.take is not None:
        duration = TAKE_DEFAULT_DURATION_S
    try:
        config = RenderConfig(start_s=args.start_s, duration_s=duration,
                              partner_lines=args.partner_lines, **options)
        out.parent.mkdir(parents=True, exist_ok=True)
        result = render(seq, out, config, title=args.title if args.title is not None
                        else title)
    except (ConfigError, RenderError, OSError) as exc:
        raise CliError(str(exc)) from exc
    w, h = result.size
    print(f'wrote {result.path} ({result.frames} frames, {w}x{h}, '
          f'{result.size_bytes / 1e6:.2f} MB, {result.seconds:.1f} s)')
    return 0
