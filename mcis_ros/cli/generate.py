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

"""``mcis generate``: offline multi-character scenes from the interaction space."""

from pathlib import Path

from mcis_ros.cli.common import (
    CliError, non_negative_int, positive_int, scene_config, scene_setting, unit_float)
from mcis_ros.core.config import PLANNER_POLICIES, SPACINGS

MODES = ('space', 'intergen')


def register(sub) -> None:
    """Add ``mcis generate``."""
    p = sub.add_parser(
        'generate', help='generate a multi-character scene offline',
        description='Generate N characters for T clips with the interaction space and write a '
                    'sequence file (positions, groups per clip, clusters, virtual flags, '
                    'metadata). --mode intergen is the "InterGen" baseline of the seed: every '
                    'pair in its own canonical frame, no guidance, no re-grouping; --mode space '
                    'with --policy random is its "InterGen-dagger" row.')
    p.add_argument('--characters', type=positive_int, required=True, help='real characters')
    p.add_argument('--clips', type=positive_int, required=True,
                   help='clips after the first (each clip_frames long)')
    p.add_argument('--policy', choices=PLANNER_POLICIES, default='random',
                   help='re-grouping policy per cluster (default: random)')
    p.add_argument('--regroup-rate', type=unit_float, default=None, metavar='R',
                   help='with --policy random: each cluster changes its pairing with '
                        'probability R per clip, to one of the other two uniformly '
                        '(default: a uniform pairing among the three, R = 2/3 in effect)')
    p.add_argument('--mode', choices=MODES, default='space')
    p.add_argument('--seed', type=non_negative_int, default=0)
    p.add_argument('--generation', choices=('batched', 'sequential'), default=None,
                   help='group generation order (default: SceneConfig)')
    p.add_argument('--steps', type=positive_int, default=None, help='DDIM steps')
    p.add_argument('--spacing', choices=SPACINGS, default=None,
                   help="DDIM timestep spacing (default: the model's)")
    p.add_argument('--no-guidance', action='store_true', help='switch classifier guidance off')
    p.add_argument('--model', type=Path, default=None, help='model stem (default: shipped)')
    p.add_argument('--planner', type=Path, default=None,
                   help='planner weights for --policy learned (default: shipped)')
    p.add_argument('--set', dest='settings', action='append', default=[], metavar='KEY=VALUE',
                   type=scene_setting,
                   help='a scene setting (SceneConfig, dotted: guidance.collision_scale=0, '
                        'cluster_spacing_m=5; a YAML value; repeatable; the scene.* '
                        'parameters of the synthesis node, config/scene.yaml)')
    p.add_argument('--out', type=Path, required=True, help='output sequence .npz')
    p.set_defaults(func=_generate)


def _generate(args) -> int:
    # the factory loads torch (seconds): imported when a scene is generated, not for --help
    from mcis_ros.core.interaction.factory import build_scene, make_policy, run_scene
    if args.mode == 'intergen' and args.policy != 'keep':
        print('note: --mode intergen has no re-grouping; using --policy keep')
        args.policy = 'keep'
    if args.regroup_rate is not None and args.policy != 'random':
        raise CliError(f'--regroup-rate is for --policy random, not {args.policy}')
    if args.out.suffix != '.npz':
        raise CliError(f'{args.out}: the output must be a .npz sequence file')
    cfg = scene_config(args.settings)
    scene = build_scene(args.model, steps=args.steps, spacing=args.spacing,
                        generation=args.generation, guidance=not args.no_guidance,
                        mode=args.mode, seed=args.seed, scene_cfg=cfg)
    plan_fn = make_policy(args.policy, args.seed, args.planner, args.regroup_rate)
    seconds = run_scene(scene, args.characters, args.clips, plan_fn)
    meta = {'generator': 'mcis generate', 'characters': args.characters, 'clips': args.clips,
            'policy': args.policy, 'regroup_rate': args.regroup_rate,
            'mode': args.mode, 'seed': args.seed,
            'generation': scene.cfg.generation, 'guidance': scene.cfg.guidance.enabled,
            'steps': scene.sampler.steps, 'spacing': scene.sampler.spacing,
            'settings': dict(args.settings),
            'wall_seconds': round(seconds, 2),
            'name': f'{args.mode} {args.policy} N={args.characters} seed={args.seed}'}
    seq = scene.to_sequence(meta)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    seq.save(args.out)
    print(f'wrote {args.out}: {seq.num_characters} characters ({int(seq.virtual.sum())} virtual),'
          f' {seq.num_frames} frames, {len(seq.clip_starts)} clips in {seconds:.1f} s')
    return 0
