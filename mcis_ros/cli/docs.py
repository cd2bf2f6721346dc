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

"""``mcis docs``: regenerate the measured documents (the writers: :mod:`mcis_ros.bench.docs`)."""

from pathlib import Path

from mcis_ros.cli.common import positive_int


def register(sub) -> None:
    """Add ``mcis docs``."""
    p = sub.add_parser('docs', help='regenerate measured documents (docs/*.md)',
                       description='Re-measure and rewrite the documents under docs/.')
    dsub = p.add_subparsers(dest='docs_command', metavar='DOCUMENT')
    dsub.required = True
    m = dsub.add_parser('model', help='docs/model.md: architecture, training, speed, quality',
                        description='Measure the shipped model (bench model --table, eval '
                                    'model) and render 4 generated 10 s pairs next to 4 real '
                                    'ones; write docs/model.md and docs/img/model_*.')
    m.add_argument('--run', type=Path, default=Path('runs/model_v1'),
                   help='training run folder with log.csv / loss.png (default runs/model_v1)')
    m.add_argument('--model', type=Path, default=None, help='model stem (default: shipped)')
    m.add_argument('--out', type=Path, default=Path('docs/model.md'))
    m.add_argument('--threads', type=positive_int, default=2)
    m.set_defaults(func=_docs_model)
    i = dsub.add_parser('interaction', help='docs/interaction.md: space vs. baselines',
                        description='Generate scenes of 8 and 32 characters over --seeds seeds '
                                    'in three modes (intergen; space + random re-grouping; '
                                    'space + keep), batched vs. sequential generation, and an '
                                    '8-character GIF; write docs/interaction.md.')
    i.add_argument('--seeds', type=positive_int, default=5)
    i.add_argument('--clips', type=positive_int, default=10)
    i.add_argument('--out', type=Path, default=Path('docs/interaction.md'))
    i.add_argument('--threads', type=positive_int, default=2)
    i.set_defaults(func=_docs_interaction)


def _docs_model(args) -> int:
    # the measuring loads torch and matplotlib (seconds): imported when it runs
    from mcis_ros.bench.docs import write_model_doc
    write_model_doc(args.out, run=args.run, model=args.model, threads=args.threads)
    return 0


def _docs_interaction(args) -> int:
    from mcis_ros.bench.docs import write_interaction_doc
    write_interaction_doc(args.out, seeds=args.seeds, clips=args.clips, threads=args.threads)
    return 0
