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
``mcis model``: model files.

``import-intergen`` converts InterGen's released checkpoint; ``planners`` lists the shipped
transition planners.
"""

import dataclasses
import json
from pathlib import Path

from mcis_ros.cli.common import CliError, existing_file, non_negative_int, positive_int
from mcis_ros.core.config import ConfigError

OUTPUTS = ('model.json', 'model.safetensors', 'text_encoder.json', 'text_encoder.safetensors')


def register(sub) -> None:
    """Add ``mcis model`` and its subcommands."""
    p = sub.add_parser('model', help='import and inspect model files',
                       description='Model file tools.')
    msub = p.add_subparsers(dest='model_command', metavar='SUBCOMMAND')
    msub.required = True
    m = msub.add_parser(
        'import-intergen', help="convert InterGen's intergen.ckpt into an mcis model bundle",
        description='Convert the official InterGen checkpoint (PyTorch Lightning, keys under '
                    '"model.") into OUT/model.{json,safetensors} (the denoiser, loadable with '
                    'checkpoint.load_bundle) and OUT/text_encoder.{json,safetensors} (the CLIP '
                    'text pieces, for the optional text path). The key mapping is strict: '
                    'unknown, missing or misshaped tensors are an error. The file is read '
                    'with torch.load(weights_only=True) or a tensors-only restricted '
                    'unpickler; pickled code is never run. See docs/intergen_import.md.')
    m.add_argument('checkpoint', type=existing_file, help='intergen.ckpt')
    m.add_argument('out', type=Path, help='output folder')
    m.add_argument('--mean', type=existing_file, required=True,
                   help="InterGen's data/global_mean.npy (262 floats)")
    m.add_argument('--std', type=existing_file, required=True,
                   help="InterGen's data/global_std.npy (262 floats)")
    m.add_argument('--num-heads', type=positive_int, default=8,
                   help='attention heads of the denoiser (not stored in the file; default 8)')
    m.add_argument('--clip-frames', type=positive_int, default=None,
                   help='new frames per live clip (default 90)')
    m.add_argument('--prefix-frames', type=non_negative_int, default=None,
                   help='inpainted prefix frames per live clip (default 30)')
    m.add_argument('--force', action='store_true', help='overwrite existing output files')
    m.set_defaults(func=_import_intergen)
    pl = msub.add_parser(
        'planners', help='list the shipped transition planners',
        description='List the planners shipped with the package: the name that the planner '
                    "node's planner parameter and mcis generate --planner take, the smoothness "
                    'weight each was trained with, and its files (docs/results.md, '
                    '"Smoothness against partner-change rate", gives their measured re-grouping '
                    'rate and TS).')
    pl.add_argument('--json', action='store_true', help='one JSON document')
    pl.set_defaults(func=_planners)


def _planners(args) -> int:
    from mcis_ros.core.planner.policy import load_planner, shipped_planners
    rows = []
    shipped = shipped_planners()
    weights = {name: stem.with_suffix('.safetensors').read_bytes()
               for name, stem in shipped.items()}
    for name, stem in shipped.items():
        planner = load_planner(stem)
        same = [n for n in shipped if n != name and weights[n] == weights[name]]
        rows.append({'name': name, 'same_as': same, 'smooth_weight': planner.cfg.smooth_weight,
                     'timesteps': planner.meta.get('timesteps'),
                     'final_return_mean': planner.meta.get('final_return_mean'),
                     'stem': str(stem)})
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    if not rows:
        print('no planner is shipped (mcis train planner --ship)')
    for r in rows:
        same = f" (= {', '.join(r['same_as'])})" if r['same_as'] else ''
        print(f"{r['name'] + same:<24} smooth_weight {r['smooth_weight']:<6g} "
              f"trained {r['timesteps']} clips  {r['stem']}")
    return 0


def _import_intergen(args) -> int:
    from mcis_ros.core.model.intergen_import import (  # torch: only when importing
        import_intergen, INTERGEN_CLIP, IntergenImportError)
    try:
        clip = dataclasses.replace(
            INTERGEN_CLIP,
            clip_frames=args.clip_frames or INTERGEN_CLIP.clip_frames,
            prefix_frames=(INTERGEN_CLIP.prefix_frames if args.prefix_frames is None
                           else args.prefix_frames))
    except ConfigError as exc:
        raise CliError(str(exc)) from exc
    existing = [name for name in OUTPUTS if (args.out / name).exists()]
    if existing and not args.force:
        raise CliError(f'{args.out} already holds {", ".join(existing)} (use --force)')
    if args.out.exists() and not args.out.is_dir():
        raise CliError(f'{args.out} is not a folder')
    try:
        result, loaded = import_intergen(args.checkpoint, args.out, args.mean, args.std,
                                         args.num_heads, clip)
    except IntergenImportError as exc:
        raise CliError(str(exc)) from exc
    except OSError as exc:
        raise CliError(f'{args.out}: cannot write ({exc.strerror})') from exc
    cfg = result.bundle.model_cfg
    if loaded.ignored_globals:
        print(f'note: torch.load(weights_only=True) refused the non-tensor entries of '
              f'{args.checkpoint.name}; state_dict read with the restricted unpickler '
              f'(ignored, never imported: {", ".join(loaded.ignored_globals)})')
    if not result.official:
        print("note: the sizes differ from InterGen's release (latent 1024, 8 layers, "
              'ff 2048, CLIP-L text)')
    print(f'wrote {args.out}/model.{{json,safetensors}}: {result.bundle.model.num_parameters()} '
          f'parameters (latent {cfg.latent_dim}, {cfg.num_layers} layers, {cfg.num_heads} '
          f'heads, ff {cfg.ff_dim}); {len(result.mapped)} tensors mapped, {len(result.dropped)} '
          f'pe buffers checked (max |diff| {result.pe_max_abs_diff:.2g}) and dropped; clip '
          f'{clip.prefix_frames}+{clip.clip_frames} frames; DDIM 50 with leading spacing')
    print(f'wrote {args.out}/text_encoder.{{json,safetensors}}: {len(result.text_tensors)} '
          'CLIP text tensors (optional text path, see docs/intergen_import.md)')
    return 0
