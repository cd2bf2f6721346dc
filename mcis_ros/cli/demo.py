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


"""``mcis demo``: the project's main job, run by ``make demo``."""

from pathlib import Path

DEMO_TAKE = '60_01+61_01'


def register(sub) -> None:
    """Add ``mcis demo``."""
    p = sub.add_parser(
        'demo', help='render the demo animation to out/demo.gif',
        description='Render a processed CMU salsa pair (take 60_01+61_01, 15 s) to '
                    'out/demo.gif and print where it is.')
    p.add_argument('--out', type=Path, default=Path('out') / 'demo.gif',
                   help='output file (.gif, .mp4 or .png)')
    p.set_defaults(func=_demo)


def _demo(args) -> int:
    from mcis_ros.cli.main import main
    rc = main(['render', '--take', DEMO_TAKE, '--out', str(args.out), '--duration-s', '15'])
    if rc == 0:
        print(f'demo: {args.out.resolve()}')
    return rc
