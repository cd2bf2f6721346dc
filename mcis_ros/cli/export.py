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

"""``mcis export``: write motion as BVH files and characters as URDF for RViz."""

import argparse
from pathlib import Path
import sys

from mcis_ros.cli.common import CliError
from mcis_ros.core import paths
from mcis_ros.core.motion.bvh import sequence_to_bvh, UNIT_SCALE
from mcis_ros.core.motion.dataset import DatasetError, load_motion_set
from mcis_ros.core.motion.sequence import from_take, MotionSequence, SequenceError
from mcis_ros.core.motion.skeleton import default_offsets_m, Skeleton
from mcis_ros.core.motion.urdf import character_urdf, joint_state_names

BVH_DESCRIPTION = """\
Export every character of a motion sequence (mcis generate's .npz) as BVH.

Rotations come from inverse kinematics of the stored joint positions on each character's
skeleton; with --take a take of the shipped data set is exported with its exact rotations
instead, without needing a sequence file. BVH files are Y-up (the data's own frame), in
centimetres by default (--units m for metres), with ZXY Euler channels in degrees.

By default each character gets its own standard single-root file: OUT is a folder
(<character>.bvh inside), a .bvh path (<stem>_<character>.bvh per character, or OUT itself
for one character) or a pattern with {name} / {index}. With --single-file OUT is one .bvh
holding one ROOT per character; the format allows it but many readers load only the first.
"""

URDF_DESCRIPTION = """\
Write the URDF of one character for robot_state_publisher and RViz's RobotModel.

The model is in REP-103 (x forward, y left, z up). The pelvis hangs from --parent-frame by
three prismatic and three rotary joints, and every other joint is three rotary joints,
so a sensor_msgs/JointState alone (69 values, see --list-joints) poses the whole character.
Of every three rotary joints the first and the last are continuous (their values are
unwrapped over time: a character that keeps turning has a root yaw beyond +-pi) and the
middle one is revolute within +-pi/2; the prismatic joints are limited to +-1000 m.
Every link and joint name starts with --prefix, e.g. a/pelvis, a/left_knee_y.
"""


def register(sub) -> None:
    """Add ``mcis export`` and its subcommands."""
    p = sub.add_parser('export', help='export motion as BVH or a character as URDF',
                       description='Export motion as BVH files or a character as URDF.')
    esub = p.add_subparsers(dest='export_command', metavar='SUBCOMMAND')
    esub.required = True

    bvh = esub.add_parser('bvh', help='write a sequence (or a data take) as BVH files',
                          description=BVH_DESCRIPTION,
                          formatter_class=argparse.RawDescriptionHelpFormatter)
    bvh.add_argument('sequence', nargs='?', type=Path, default=None, metavar='SEQ.npz',
                     help='motion sequence file (omit with --take)')
    bvh.add_argument('out', type=str, metavar='OUT',
                     help='output folder, .bvh path or {name} pattern (see above)')
    bvh.add_argument('--take', default=None, metavar='TAKE',
                     help='export a take of the processed data set instead, e.g. 60_01+61_01')
    bvh.add_argument('--data', type=Path, default=None, metavar='PATH',
                     help=f'processed data set for --take (default: the shipped '
                          f'{paths.DEFAULT_DATA})')
    mode = bvh.add_mutually_exclusive_group()
    mode.add_argument('--per-character', dest='per_character', action='store_true',
                      default=True, help='one single-root file per character (default)')
    mode.add_argument('--single-file', dest='per_character', action='store_false',
                      help='one file with one ROOT per character (OUT must end in .bvh)')
    bvh.add_argument('--units', choices=sorted(UNIT_SCALE), default='cm',
                     help='length unit of offsets and root positions (default: cm)')
    bvh.set_defaults(func=_bvh)

    urdf = esub.add_parser('urdf', help='write the URDF of one character',
                           description=URDF_DESCRIPTION,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    urdf.add_argument('--out', required=True, metavar='PATH',
                      help="output .urdf file ('-' for standard output)")
    urdf.add_argument('--prefix', default='', metavar='NAME/',
                      help="prefix of every link and joint name, e.g. 'a/' (default: none)")
    urdf.add_argument('--skeleton', default='default', metavar='SKELETON',
                      help='bone lengths: default (an average adult), a subject of the data '
                           'set (cmu60, cmu61), or SEQ.npz[:CHARACTER] for a character of a '
                           'sequence (id or index; default the first)')
    urdf.add_argument('--data', type=Path, default=None, metavar='PATH',
                      help='processed data set for subject skeletons (default: shipped)')
    urdf.add_argument('--parent-frame', default='world', metavar='FRAME',
                      help='fixed frame the character hangs from (default: world)')
    urdf.add_argument('--list-joints', action='store_true',
                      help='also print the JointState joint names, in order '
                           '(on stderr with --out -)')
    urdf.set_defaults(func=_urdf)


def _load_sequence(path: Path) -> MotionSequence:
    if not path.is_file():
        raise CliError(f'no such sequence file: {path}')
    try:
        return MotionSequence.load(path)
    except SequenceError as exc:
        raise CliError(str(exc)) from exc


def _load_data(path):
    try:
        return load_motion_set(path or paths.find(paths.DEFAULT_DATA))
    except (DatasetError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from exc


def _bvh(args) -> int:
    if (args.sequence is None) == (args.take is None):
        raise CliError('give either a sequence file or --take TAKE (not both)')
    extra = {}
    if args.take is not None:
        motion_set = _load_data(args.data)
        try:
            take = motion_set.subset([args.take]).takes[0]
        except DatasetError as exc:
            names = ', '.join(t.name for t in motion_set.takes)
            raise CliError(f'{exc} (available: {names})') from exc
        seq = from_take(take, motion_set.fps)
        extra = {'skeletons': list(take.skeletons), 'local_rot': take.local_rot}
    else:
        seq = _load_sequence(args.sequence)
    try:
        written = sequence_to_bvh(seq, args.out, per_character_files=args.per_character,
                                  units=args.units, **extra)
    except (ValueError, KeyError, IndexError) as exc:
        raise CliError(str(exc)) from exc
    except OSError as exc:
        raise CliError(f'cannot write {args.out}: {exc}') from exc
    for path in written:
        print(f'wrote {path} ({seq.num_frames} frames at {seq.fps:g} fps)')
    return 0


def _skeleton(spec: str, data) -> Skeleton:
    if spec == 'default':
        return Skeleton(default_offsets_m(), name='default')
    path_text, char = spec, ''
    if '.npz:' in spec:
        path_text, char = spec.rsplit(':', 1)
    if path_text.endswith('.npz'):
        seq = _load_sequence(Path(path_text))
        ids = list(seq.character_ids)
        if not char:
            index = 0
        elif char in ids:
            index = ids.index(char)
        elif char.isdigit() and int(char) < len(ids):
            index = int(char)
        else:
            raise CliError(f'{path_text}: no character {char!r} (have: {", ".join(ids)})')
        return Skeleton(seq.skeleton_offsets[index].astype(float), name=ids[index])
    motion_set = _load_data(data)
    subjects = {}
    for take in motion_set.takes:
        for sk in take.skeletons:
            subjects.setdefault(sk.name, sk)
    if spec not in subjects:
        raise CliError(f'unknown skeleton {spec!r}: use default, '
                       f'{", ".join(sorted(subjects))} or SEQ.npz[:CHARACTER]')
    return subjects[spec]


def _urdf(args) -> int:
    skeleton = _skeleton(args.skeleton, args.data)
    try:
        text = character_urdf(args.prefix, skeleton, parent_frame=args.parent_frame)
        names = joint_state_names(args.prefix)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    if args.out == '-':
        sys.stdout.write(text)
    else:
        try:
            Path(args.out).write_text(text)
        except OSError as exc:
            raise CliError(f'cannot write {args.out}: {exc}') from exc
        print(f'wrote {args.out} (skeleton {skeleton.name}, {len(names)} joint states)')
    if args.list_joints:
        # With the URDF on stdout the names go to stderr, keeping stdout one document.
        print('\n'.join(names), file=sys.stderr if args.out == '-' else sys.stdout)
    return 0
