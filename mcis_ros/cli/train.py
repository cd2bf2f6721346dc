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

"""``mcis train``: train the two-person diffusion model or the transition planner."""

import argparse
import dataclasses
import json
from pathlib import Path
import shutil
import time

from mcis_ros.cli.common import CliError, non_negative_int, positive_float, positive_int
from mcis_ros.core import paths
from mcis_ros.core.config import (
    ClipConfig, ConfigError, DiffusionConfig, DISTILL_LOSSES, DistillConfig, LossConfig,
    ModelConfig, PlannerConfig, SPACINGS, STUDENT_STEPS, TrainConfig)
from mcis_ros.core.motion.dataset import DatasetError, load_motion_set, load_split


def register(sub) -> None:
    """Add ``mcis train`` and its subcommands."""
    p = sub.add_parser('train', help='train the diffusion model or the planner',
                       description='Train the models that ship with mcis_ros.')
    tsub = p.add_subparsers(dest='train_command', metavar='SUBCOMMAND')
    tsub.required = True
    m = tsub.add_parser(
        'model', help='train the two-person diffusion model',
        description='Train the two-person denoiser on random windows of a processed motion '
                    'set (mirroring and person-order swap), seeded and resumable. Writes '
                    'OUT/log.csv, OUT/loss.png, OUT/state.* (resume) and OUT/model.{json,'
                    'safetensors}. Defaults are those of the shipped model (core/config.py).')
    m.add_argument('--out', type=Path, default=Path('runs/model'), help='run folder')
    m.add_argument('--data', type=Path, default=None, help='processed .npz (default: shipped)')
    m.add_argument('--split', type=Path, default=None, help='split JSON (default: shipped)')
    m.add_argument('--iterations', type=positive_int, default=None)
    m.add_argument('--batch-size', type=positive_int, default=None)
    m.add_argument('--lr', type=positive_float, default=None)
    m.add_argument('--seed', type=non_negative_int, default=None)
    m.add_argument('--threads', type=positive_int, default=None)
    m.add_argument('--latent-dim', type=positive_int, default=None)
    m.add_argument('--layers', type=positive_int, default=None)
    m.add_argument('--clip-frames', type=positive_int, default=None,
                   help='new frames per clip (w)')
    m.add_argument('--prefix-frames', type=non_negative_int, default=None,
                   help='inpainted prefix frames (k)')
    m.add_argument('--no-resume', action='store_true',
                   help='start over even if OUT holds a resumable state')
    m.add_argument('--ship', action='store_true',
                   help='copy the finished model to the package (mcis_ros/assets/weights)')
    m.add_argument('--quiet', action='store_true', help='no progress bar')
    m.set_defaults(func=_train_model)

    d = tsub.add_parser(
        'distill', help="distil the model's DDIM sampler into a 1- or 2-step student",
        description="Knowledge distillation of the teacher's deterministic DDIM sampler "
                    '(eta 0, unguided, the observed prefix inpainted as the live sampler does): '
                    "the student, a copy of the teacher's weights, learns to produce the "
                    "teacher's --teacher-steps output in --student-steps steps of --spacing, "
                    'from the same noise and prefix (random training windows, mirroring and '
                    'person swap). Seeded and resumable; writes OUT/log.csv (training MSE and '
                    "the held-out MSE of the student's run), OUT/loss.png, OUT/state.* and "
                    'OUT/model.{json,safetensors}, a normal model whose default is its '
                    'student steps. Defaults: DistillConfig in core/config.py.')
    d.add_argument('--out', type=Path, default=Path('runs/distill'), help='run folder')
    d.add_argument('--teacher', type=Path, default=None, metavar='STEM',
                   help=f'teacher model stem (default: the shipped {paths.DEFAULT_MODEL})')
    d.add_argument('--data', type=Path, default=None, help='processed .npz (default: shipped)')
    d.add_argument('--split', type=Path, default=None, help='split JSON (default: shipped)')
    d.add_argument('--student-steps', type=positive_int, default=None,
                   help=f'DDIM steps of the student: {" or ".join(map(str, STUDENT_STEPS))} '
                        '(default 2, the shipped student)')
    d.add_argument('--teacher-steps', type=positive_int, default=None,
                   help='DDIM steps of the teacher runs it imitates (default 8)')
    d.add_argument('--spacing', choices=SPACINGS, default=None,
                   help='DDIM timestep spacing of teacher and student (default quadratic, '
                        "the live graph's)")
    d.add_argument('--loss', choices=DISTILL_LOSSES, default=None,
                   help="'simple': MSE on the generated frames; 'intergen' (default): plus "
                        "InterGen's geometric and interaction terms against the target")
    d.add_argument('--iterations', type=positive_int, default=None)
    d.add_argument('--batch-size', type=positive_int, default=None)
    d.add_argument('--chunk-size', type=positive_int, default=None,
                   help='teacher targets computed per refresh of the pool')
    d.add_argument('--lr', type=positive_float, default=None)
    d.add_argument('--seed', type=non_negative_int, default=None)
    d.add_argument('--threads', type=positive_int, default=None)
    d.add_argument('--no-resume', action='store_true',
                   help='start over even if OUT holds a resumable state')
    d.add_argument('--ship', action='store_true',
                   help=f'copy the student to the package as {paths.DEFAULT_FAST_MODEL}.* '
                        f'(at most {MAX_SHIPPED_MB} MB)')
    d.add_argument('--quiet', action='store_true', help='no progress bar')
    d.set_defaults(func=_train_distill)

    pl = tsub.add_parser(
        'planner', help='train the transition planner with PPO',
        description='Train the per-cluster transition planner by reinforcement learning '
                    '(stable-baselines3 PPO) in the interaction space with four characters: '
                    'reward L * r_smooth + r_div (L: --smooth-weight, 1 as in the seed; see '
                    'mcis_ros/core/planner/features.py). Writes OUT/progress.csv, '
                    'OUT/eval.csv (held-out seeds vs. a random policy), OUT/learning.png and '
                    'OUT/planner.{json,safetensors}.')
    pl.add_argument('--out', type=Path, default=Path('runs/planner'), help='run folder')
    pl.add_argument('--model', type=Path, default=None, help='diffusion model (default: shipped)')
    pl.add_argument('--timesteps', type=positive_int, default=None,
                    help='environment steps (clips)')
    pl.add_argument('--sample-steps', type=positive_int, default=None,
                    help='DDIM steps of the environment while training')
    pl.add_argument('--seed', type=non_negative_int, default=None)
    pl.add_argument('--smooth-weight', type=float, default=None, metavar='L',
                    help="reward r = L * r_smooth + r_div (default 1, the seed's): larger L "
                         'trades partner changes for smoother transitions')
    pl.add_argument('--threads', type=positive_int, default=2,
                    help='torch threads (default 2; 1 lets two trainings share two cores)')
    pl.add_argument('--ship', action='store_true',
                    help='copy the trained planner to the package (mcis_ros/assets/weights) as '
                         'its default planner')
    pl.add_argument('--ship-as', type=_planner_name, default=None, metavar='NAME',
                    help='copy it to the package as the shipped planner NAME instead '
                         '(weights/planner_NAME.*; the planner node takes -p planner:=NAME)')
    pl.add_argument('--quiet', action='store_true', help='no progress bar')
    pl.set_defaults(func=_train_planner)


MAX_SHIPPED_MB = 25  # the most a shipped model file may weigh


def _planner_name(text: str) -> str:
    from mcis_ros.core.planner.policy import DEFAULT_PLANNER_NAME, SHIPPED_NAME
    if not SHIPPED_NAME.fullmatch(text) or text == DEFAULT_PLANNER_NAME:
        raise argparse.ArgumentTypeError(
            f'{text!r}: a planner name is 1-40 of a-z, 0-9, _ starting with a letter, and not '
            f'{DEFAULT_PLANNER_NAME!r} (use --ship for the default)')
    return text


def _override(cfg, **values):
    values = {k: v for k, v in values.items() if v is not None}
    return dataclasses.replace(cfg, **values) if values else cfg


def _train_model(args) -> int:
    t_start = time.monotonic()
    from mcis_ros.core.model.train import Trainer, TrainSetup  # torch: only when training
    try:
        setup = TrainSetup(
            model=_override(ModelConfig(), latent_dim=args.latent_dim,
                            num_layers=args.layers),
            diffusion=DiffusionConfig(),
            clip=_override(ClipConfig(), clip_frames=args.clip_frames,
                           prefix_frames=args.prefix_frames),
            loss=LossConfig(),
            train=_override(TrainConfig(), iterations=args.iterations,
                            batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                            threads=args.threads))
    except ConfigError as exc:
        raise CliError(str(exc)) from exc
    try:
        data = load_motion_set(args.data or paths.find(paths.DEFAULT_DATA))
        split = load_split(args.split or paths.find(paths.DEFAULT_SPLIT))
        train_set = data.subset(split['train'])
        val_set = data.subset(split['val'])
    except (DatasetError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from exc
    try:
        trainer = Trainer(setup, train_set, val_set, args.out)
        bundle = trainer.run(resume=not args.no_resume, progress=not args.quiet)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    stem = args.out / 'model'
    print(f'wrote {stem}.json / .safetensors ({bundle.model.num_parameters()} parameters, '
          f'{bundle.train_info["train_seconds"]:.0f} s of training, '
          f'{time.monotonic() - t_start:.0f} s wall for this command with data loading, '
          f'checkpoints and validation), log {args.out}/log.csv, curve {args.out}/loss.png')
    if args.ship:
        dest = paths.PACKAGE_DIR / 'assets' / paths.DEFAULT_MODEL
        dest.parent.mkdir(parents=True, exist_ok=True)
        for suffix in ('.json', '.safetensors'):
            shutil.copyfile(stem.with_suffix(suffix), dest.with_suffix(suffix))
        meta = json.loads(dest.with_suffix('.json').read_text())
        print(f'shipped to {dest}.* (data {meta["data_version"]})')
    return 0


def _distill_config(args) -> DistillConfig:
    base = DistillConfig()
    try:
        train = _override(base.train, iterations=args.iterations, batch_size=args.batch_size,
                          lr=args.lr, seed=args.seed, threads=args.threads)
        return _override(base, student_steps=args.student_steps,
                         teacher_steps=args.teacher_steps, spacing=args.spacing, loss=args.loss,
                         chunk_size=args.chunk_size, train=train)
    except ConfigError as exc:  # 'field: why' -> '--field VALUE: why'
        name, _, why = str(exc).partition(': ')
        value = getattr(args, name, None)
        raise CliError(f'--{name.replace("_", "-")} {value}: {why}' if value is not None
                       else str(exc)) from exc


def _train_distill(args) -> int:
    t_start = time.monotonic()
    from mcis_ros.core.model.checkpoint import CheckpointError, load_bundle
    from mcis_ros.core.model.distill import Distiller
    cfg = _distill_config(args)
    try:
        stem = args.teacher if args.teacher is not None else paths.find(paths.DEFAULT_MODEL)
        teacher = load_bundle(stem)
        data = load_motion_set(args.data or paths.find(paths.DEFAULT_DATA))
        split = load_split(args.split or paths.find(paths.DEFAULT_SPLIT))
        train_set = data.subset(split['train'])
        val_set = data.subset(split['val'])
    except (CheckpointError, DatasetError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from exc
    teacher_file = Path(stem).with_suffix('.safetensors') \
        if Path(stem).suffix in ('.json', '.safetensors') else Path(f'{stem}.safetensors')
    try:
        distiller = Distiller(teacher, cfg, train_set, val_set, args.out, teacher_file)
        bundle = distiller.run(resume=not args.no_resume, progress=not args.quiet)
    except (DatasetError, ValueError) as exc:
        raise CliError(str(exc)) from exc
    out = args.out / 'model'
    d = bundle.distilled
    print(f'wrote {out}.json / .safetensors: {d["student_steps"]}-step student of '
          f'{d["teacher_steps"]} {d["spacing"]} teacher steps, {d["iterations"]} iterations, '
          f'{d["seconds"]:.0f} s of training ({d["teacher_seconds"]:.0f} s of it teacher '
          f'runs), {time.monotonic() - t_start:.0f} s wall for this command; held-out MSE '
          f'{d["val_mse"]} (the teacher at {d["student_steps"]} steps: '
          f'{d["val_mse_teacher_at_student_steps"]}); log {args.out}/log.csv, curve '
          f'{args.out}/loss.png')
    if args.ship:
        size_mb = out.with_suffix('.safetensors').stat().st_size / 1e6
        if size_mb > MAX_SHIPPED_MB:
            raise CliError(f'{out}.safetensors is {size_mb:.1f} MB, above the '
                           f'{MAX_SHIPPED_MB} MB a shipped model may have')
        dest = paths.PACKAGE_DIR / 'assets' / paths.DEFAULT_FAST_MODEL
        dest.parent.mkdir(parents=True, exist_ok=True)
        for suffix in ('.json', '.safetensors'):
            shutil.copyfile(out.with_suffix(suffix), dest.with_suffix(suffix))
        print(f'shipped to {dest}.* ({size_mb:.1f} MB)')
    return 0


def _train_planner(args) -> int:
    import torch
    from mcis_ros.core.model.checkpoint import CheckpointError, load_bundle
    from mcis_ros.core.planner.train import train_planner
    try:
        cfg = _override(PlannerConfig(), total_timesteps=args.timesteps,
                        train_sample_steps=args.sample_steps, seed=args.seed,
                        smooth_weight=args.smooth_weight)
    except ConfigError as exc:
        raise CliError(str(exc)) from exc
    try:
        bundle = load_bundle(args.model or paths.find(paths.DEFAULT_MODEL))
    except (CheckpointError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from exc
    torch.set_num_threads(args.threads)
    stem = train_planner(bundle, cfg, args.out, progress=not args.quiet, log=print)
    meta = json.loads(stem.with_suffix('.json').read_text())['meta']
    print(f'wrote {stem}.json / .safetensors in {meta["train_seconds"]:.0f} s: held-out return '
          f'{meta["final_return_mean"]:.3f} vs random {meta["random_return_mean"]:.3f}; '
          f'curve {args.out}/learning.png')
    if args.ship or args.ship_as:
        dest = paths.PACKAGE_DIR / 'assets' / paths.DEFAULT_PLANNER
        if args.ship_as:
            dest = dest.with_name(f'{dest.name}_{args.ship_as}')
        dest.parent.mkdir(parents=True, exist_ok=True)
        for suffix in ('.json', '.safetensors'):
            shutil.copyfile(stem.with_suffix(suffix), dest.with_suffix(suffix))
        print(f'shipped to {dest}.*')
    return 0
