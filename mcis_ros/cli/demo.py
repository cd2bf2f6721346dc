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
``mcis demo``: the project's main job, run by ``make demo``: the live scene, headless.

Eight characters for 20 s through the real node graph (``mcis scene``: synthesis,
clustering, planner, visualizer over DDS), one character joining at 7 s and ``c2`` leaving
at 13 s; every topic recorded to ``out/demo.mcap``, rendered to ``out/demo.gif``. The planner
uses the learned policy when the shipped planner exists, else the random one (said so).
Prints the underrun count and where the files are.
"""

import json
from pathlib import Path
import sys

from mcis_ros.cli.common import CliError, positive_float, positive_int
from mcis_ros.core import paths

JOIN_AT_S = 7.0
LEAVE_AT_S = 13.0
LEAVES = 'c2'


def register(sub) -> None:
    """Add ``mcis demo``."""
    p = sub.add_parser(
        'demo', help='run the live 8-character scene for 20 s, record and render it',
        description='Run the live scene headless (the four nodes over DDS): 8 characters for '
                    f'20 s, a join at {JOIN_AT_S:g} s and a leave at {LEAVE_AT_S:g} s; record '
                    'out/demo.mcap, render out/demo.gif, print the underruns and the files.')
    p.add_argument('--out-dir', type=Path, default=Path('out'),
                   help='folder of demo.mcap, demo.gif and demo.json (default out)')
    p.add_argument('--model', default=None, metavar='STEM',
                   help='model checkpoint stem (default: the shipped model)')
    p.add_argument('--characters', type=positive_int, default=8,
                   help='characters at start (default 8)')
    p.add_argument('--duration', type=positive_float, default=20.0, metavar='S',
                   help='seconds to stream (default 20)')
    p.add_argument('--param', '-p', action='append', default=[], metavar='[NODE:]NAME=VALUE',
                   help='parameter override passed to `mcis scene` (repeatable)')
    p.set_defaults(func=_demo)


def _policy() -> list:
    try:
        paths.find(paths.DEFAULT_PLANNER)
        return []
    except FileNotFoundError:
        print('demo: no shipped planner (weights/planner.*): using the random policy',
              flush=True)
        return ['--policy', 'random']


def _demo(args) -> int:
    from mcis_ros.cli.main import main  # in the function: main imports this module
    if args.duration <= LEAVE_AT_S:
        raise CliError(f'--duration must be longer than {LEAVE_AT_S:g} s (the leave)')
    out = args.out_dir
    mcap, gif, summary_path = out / 'demo.mcap', out / 'demo.gif', out / 'demo.json'
    for stale in (mcap, gif, summary_path):
        stale.unlink(missing_ok=True)
    cmd = ['scene', '--characters', str(args.characters), '--duration', f'{args.duration:g}',
           '--join-at', f'{JOIN_AT_S:g}', '--leave-at', f'{LEAVE_AT_S:g}:{LEAVES}',
           '--record', str(mcap), '--render', str(gif), '--summary-json', str(summary_path)]
    cmd += ['--model', args.model] if args.model is not None else []
    for spec in args.param:
        cmd += ['--param', spec]
    rc = main(cmd + _policy())
    if not summary_path.is_file():
        return rc or 1
    summary = json.loads(summary_path.read_text())
    files = [Path(p) for p in (summary['files'].get('mcap', {}).get('path'),
                               summary['files'].get('render')) if p]
    print(f'demo: {summary["synthesis"]["underruns"]} underruns in {summary["streamed_s"]:g} s '
          f'of {args.characters} characters (+1 joined, -1 left)')
    for path in files + [summary_path]:
        print(f'demo: {path.resolve()}')
    if rc != 0:
        print('demo: the scene did not finish cleanly (see above)', file=sys.stderr)
    return rc
