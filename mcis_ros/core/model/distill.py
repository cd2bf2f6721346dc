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
Distillation of the deterministic DDIM sampler into a one- or two-step student.

Knowledge distillation of an iterative sampler (Luhman & Luhman, 2021): the teacher's
``teacher_steps``-step DDIM run (eta 0, unguided, prefix inpainted as the live sampler does)
maps start noise x_T and the observed prefix to a clip y; the student, a copy of the
teacher's weights, learns to predict y from x_T at the first timestep of its own run. With
two student steps it also learns to predict y at the second timestep from the point of the
ideal DDIM path, x_t2 = ddim_step(x_T, y, t1, t2). Targets are computed in chunks and kept
in a pool whose oldest chunk is replaced every ``refresh_every`` iterations
(:class:`~mcis_ros.core.config.DistillConfig`).

Seeded and resumable like :mod:`mcis_ros.core.model.train` (``<run>/state.safetensors`` +
``state.json``: weights, EMA, AdamW moments, RNG states, the target pool and the held-out
targets; no pickle), with ``<run>/log.csv`` (training MSE and the held-out MSE of the
student's own run against the teacher's) and ``<run>/loss.png``. The result is a normal
checkpoint bundle ``<run>/model`` whose diffusion settings sample ``student_steps`` steps
of ``spacing`` and whose ``distilled`` block names the teacher (file SHA-256) and timesteps.
"""

import copy
import csv
import dataclasses
import json
from pathlib import Path
import time
from typing import Callable, Dict, List, NamedTuple, Optional

from mcis_ros.core.config import DistillConfig, LossConfig, to_dict
from mcis_ros.core.model.checkpoint import file_sha256, ModelBundle, save_bundle
from mcis_ros.core.model.losses import training_loss
from mcis_ros.core.model.train import (
    ema_update, lr_at, observation_mask, optimizer_state, restore_optimizer, run_iterations)
from mcis_ros.core.motion.dataset import MotionSet, WindowSampler
from mcis_ros.core.sampler.ddim import sample
from mcis_ros.core.sampler.schedule import ddim_step, NoiseSchedule
import numpy as np
from safetensors.torch import load_file, save_file
import torch

LOG_FIELDS = ('iteration', 'seconds', 'teacher_seconds', 'lr', 'loss', 'mse', 'velocity',
              'bone_length', 'foot_contact', 'distance_map', 'joint_affinity',
              'relative_orientation', 'val_mse', 'targets_made')
_TRAIN_STREAM, _VAL_STREAM = 1, 2  # seed streams of the training chunks and held-out set


class Targets(NamedTuple):
    """Teacher runs: start noise, observed-frame mask and the teacher's x0 (normalised)."""

    noise: torch.Tensor   # (N, T, 2, F) x_T
    mask: torch.Tensor    # (N, T) bool, observed prefix frames
    target: torch.Tensor  # (N, T, 2, F) the teacher's output; observed frames: the data's


def generated_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Return the MSE of (B, T, 2, F) clips over the generated (not observed) frames."""
    free = (~mask).to(pred.dtype)[:, :, None, None].expand_as(pred)  # (B, T, 2, F)
    return ((pred - target) ** 2 * free).sum() / free.sum().clamp_min(1.0)


def run_sampler(model: torch.nn.Module, schedule: NoiseSchedule, steps: int, spacing: str,
                noise: torch.Tensor, observed: torch.Tensor, mask: torch.Tensor,
                batch: int) -> torch.Tensor:
    """
    Return the deterministic DDIM output (N, T, 2, F) of ``model`` from ``noise``, unguided.

    Observed frames (``mask`` (N, T)) are inpainted from ``observed`` as the live sampler
    does (:func:`mcis_ros.core.sampler.ddim.sample`, eta 0); ``batch`` runs per forward.
    """
    was_training = model.training
    model.eval()
    outs = []
    with torch.no_grad():
        for i in range(0, noise.shape[0], batch):
            sl = slice(i, i + batch)
            outs.append(sample(model, schedule, tuple(noise[sl].shape), steps, spacing, 0.0,
                               None, observed[sl], mask[sl], None, None, noise[sl]))
    model.train(was_training)
    return torch.cat(outs)


def student_inputs(schedule: NoiseSchedule, timesteps: List[int], noise: torch.Tensor,
                   mask: torch.Tensor, target: torch.Tensor):
    """
    Return the student's inputs at each of its timesteps, stacked: x (S*B, T, 2, F), t (S*B,).

    Step i sees the point of the ideal DDIM path from x_T to the target y at t_i (x_T
    itself at the first; x_{t_{i+1}} = ddim_step(x_{t_i}, y, t_i, t_{i+1}), DDIM eq. 12),
    its observed frames set to the data's as in the sampler.
    """
    obs = mask[:, :, None, None]
    b = noise.shape[0]
    xs, ts = [], []
    x = noise
    for i, t in enumerate(timesteps):
        xs.append(torch.where(obs, target, x))
        ts.append(torch.full((b,), int(t), dtype=torch.long))
        if i + 1 < len(timesteps):
            x = ddim_step(schedule, x, target, int(t), int(timesteps[i + 1]))
    return torch.cat(xs), torch.cat(ts)


class Distiller:
    """One distillation run of a teacher bundle; call :meth:`run`."""

    def __init__(self, teacher: ModelBundle, cfg: DistillConfig, train_set: MotionSet,
                 val_set: Optional[MotionSet], out_dir, teacher_file=None):
        self.teacher_bundle = teacher
        self.cfg = cfg
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        tcfg = cfg.train
        torch.set_num_threads(tcfg.threads)
        torch.manual_seed(tcfg.seed)
        self.rng = np.random.default_rng(tcfg.seed)  # batch draws from the pool
        self.teacher = teacher.model.eval()
        self.model = copy.deepcopy(teacher.model).train()  # the student: the teacher's weights
        self.ema = copy.deepcopy(self.model).eval() if tcfg.ema_decay > 0 else None
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=tcfg.lr,
                                     weight_decay=tcfg.weight_decay)
        dcfg = teacher.diffusion_cfg
        self.schedule = NoiseSchedule(dcfg.train_steps, dcfg.schedule)
        # The sampler's own timesteps (schedule.timesteps): a student run visits exactly these.
        self.timesteps = self.schedule.timesteps(cfg.student_steps, cfg.spacing)
        self.window = teacher.clip_cfg.window
        self.windows = WindowSampler(train_set, self.window, seed=tcfg.seed)
        rows = cfg.pool_chunks * cfg.chunk_size
        shape = (rows, self.window, 2, teacher.model_cfg.feature_dim)
        self.pool = Targets(torch.zeros(shape), torch.zeros(rows, self.window, dtype=torch.bool),
                            torch.zeros(shape))
        self.chunks_made = 0
        self.iteration = 0
        self.elapsed_s = 0.0
        self.teacher_s = 0.0
        self.data_version = train_set.data_version
        self.teacher_sha256 = file_sha256(teacher_file) if teacher_file else ''
        self.teacher_name = Path(teacher_file).name if teacher_file else ''
        self.val: Optional[Targets] = None
        self.val_mse_start = float('nan')
        self.val_mse_last = float('nan')
        if val_set is not None and val_set.takes:
            vs = WindowSampler(val_set, self.window, seed=tcfg.seed)
            self.val = self._make_targets(vs, cfg.val_windows, _VAL_STREAM, 0)
            self.teacher_s = 0.0  # the teacher's time on training targets only

    # -- targets -----------------------------------------------------------------------------
    def _make_targets(self, windows: WindowSampler, count: int, stream: int,
                      index: int) -> Targets:
        """Draw ``count`` windows, masks and noise (seeded by stream, index); run the teacher."""
        t0 = time.perf_counter()
        s = self.teacher_bundle
        rng = np.random.default_rng((self.cfg.train.seed, stream, index))
        windows.rng = rng  # train.py's window sampling (mirroring, person swap), this seed
        x0 = s.normalizer.normalize(torch.from_numpy(windows.sample(count)))  # (N, T, 2, F)
        mask = observation_mask(count, self.window, s.clip_cfg.prefix_frames,
                                self.cfg.train.obs_prob, rng)
        gen = torch.Generator().manual_seed(int(rng.integers(2 ** 62)))
        noise = torch.randn(x0.shape, generator=gen)
        target = run_sampler(self.teacher, self.schedule, self.cfg.teacher_steps,
                             self.cfg.spacing, noise, x0, mask, self.cfg.teacher_batch)
        self.teacher_s += time.perf_counter() - t0
        return Targets(noise, mask, target)

    def _refresh(self) -> None:
        """Add chunks until there is one per ``refresh_every`` iterations begun (oldest out)."""
        cfg = self.cfg
        while self.chunks_made < self.iteration // cfg.refresh_every + 1:
            chunk = self._make_targets(self.windows, cfg.chunk_size, _TRAIN_STREAM,
                                       self.chunks_made)
            slot = self.chunks_made % cfg.pool_chunks
            rows = slice(slot * cfg.chunk_size, (slot + 1) * cfg.chunk_size)
            for dst, src in zip(self.pool, chunk):
                dst[rows] = src
            self.chunks_made += 1

    def _filled(self) -> int:
        return min(self.chunks_made, self.cfg.pool_chunks) * self.cfg.chunk_size

    # -- state -------------------------------------------------------------------------------
    def save_state(self) -> None:
        """Write the resumable state (weights, EMA, optimiser, RNG, targets) without pickle."""
        tensors = {f'model.{k}': v for k, v in self.model.state_dict().items()}
        if self.ema is not None:
            tensors.update({f'ema.{k}': v for k, v in self.ema.state_dict().items()})
        opt_tensors, opt_meta = optimizer_state(self.opt)
        tensors.update(opt_tensors)
        tensors['rng.torch'] = torch.get_rng_state()
        filled = self._filled()
        for name, value in zip(Targets._fields, self.pool):
            tensors[f'pool.{name}'] = value[:filled]
        if self.val is not None:
            tensors.update({f'val.{name}': v for name, v in zip(Targets._fields, self.val)})
        save_file({k: (v.to(torch.uint8) if v.dtype == torch.bool else v).contiguous()
                   for k, v in tensors.items()}, str(self.out_dir / 'state.safetensors'))
        meta = {'iteration': self.iteration, 'elapsed_s': self.elapsed_s,
                'teacher_s': self.teacher_s, 'chunks_made': self.chunks_made, **opt_meta,
                'rng_numpy': self.rng.bit_generator.state,
                'val_mse_start': self.val_mse_start, 'val_mse_last': self.val_mse_last,
                'teacher_sha256': self.teacher_sha256, 'config': _resumable(self.cfg),
                'model': to_dict(self.teacher_bundle.model_cfg)}
        tmp = self.out_dir / 'state.json.tmp'
        tmp.write_text(json.dumps(meta))
        tmp.replace(self.out_dir / 'state.json')

    def load_state(self) -> bool:
        """Resume from ``state.*`` in the run folder if present; return whether it did."""
        jpath = self.out_dir / 'state.json'
        if not jpath.is_file():
            return False
        meta = json.loads(jpath.read_text())
        if meta.get('model') != to_dict(self.teacher_bundle.model_cfg):
            raise ValueError(f'{jpath}: the run was started with another architecture')
        if meta.get('config') != _resumable(self.cfg):
            raise ValueError(f'{jpath}: the run was started with other distillation settings '
                             '(start over with --no-resume or another --out)')
        if meta.get('teacher_sha256') != self.teacher_sha256:
            raise ValueError(f'{jpath}: the run was started with another teacher')
        tensors = load_file(str(self.out_dir / 'state.safetensors'))
        self.model.load_state_dict({k[6:]: v for k, v in tensors.items()
                                    if k.startswith('model.')}, strict=True)
        if self.ema is not None:
            self.ema.load_state_dict({k[4:]: v for k, v in tensors.items()
                                      if k.startswith('ema.')}, strict=True)
        restore_optimizer(self.opt, tensors, meta)
        torch.set_rng_state(tensors['rng.torch'])
        self.rng.bit_generator.state = meta['rng_numpy']
        self.chunks_made = int(meta['chunks_made'])
        filled = self._filled()
        for name, dst in zip(Targets._fields, self.pool):
            dst[:filled] = tensors[f'pool.{name}'].to(dst.dtype)
        if self.val is not None:
            self.val = Targets(*(tensors[f'val.{name}'].to(v.dtype)
                                 for name, v in zip(Targets._fields, self.val)))
        self.iteration = int(meta['iteration'])
        self.elapsed_s = float(meta['elapsed_s'])
        self.teacher_s = float(meta['teacher_s'])
        self.val_mse_start = float(meta['val_mse_start'])
        self.val_mse_last = float(meta['val_mse_last'])
        return True

    # -- steps -------------------------------------------------------------------------------
    def _loss(self, pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor):
        if self.cfg.loss == 'simple':
            mse = generated_mse(pred, target, mask)
            return mse, {'mse': float(mse.detach())}
        # InterGen's terms against the teacher's clip; t = 0 so that none is damped (the
        # student's t = 999 is above t_bar, where training leaves the geometric terms out).
        zeros = torch.zeros(pred.shape[0], dtype=torch.long)
        total, terms = training_loss(pred, target, mask, zeros, self.teacher_bundle.normalizer,
                                     LossConfig())
        terms['mse'] = terms.pop('simple')
        return total, terms

    def step(self) -> Dict[str, float]:
        """Run one optimisation step; return the logged terms."""
        self._refresh()
        tcfg = self.cfg.train
        self.model.train()
        idx = torch.from_numpy(self.rng.integers(0, self._filled(), tcfg.batch_size))
        noise, mask, target = (v[idx] for v in self.pool)
        x_in, t = student_inputs(self.schedule, self.timesteps, noise, mask, target)
        k = len(self.timesteps)
        mask_k = mask.repeat(k, 1)  # (k B, T)
        target_k = target.repeat(k, 1, 1, 1)  # (k B, T, 2, F)
        lr = lr_at(self.iteration, tcfg)
        for g in self.opt.param_groups:
            g['lr'] = lr
        pred = self.model(x_in, t, None, mask_k)
        loss, terms = self._loss(pred, target_k, mask_k)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), tcfg.grad_clip)
        self.opt.step()
        if self.ema is not None:
            ema_update(self.ema, self.model, tcfg.ema_decay)
        self.iteration += 1
        terms.update(loss=float(loss.detach()), lr=lr)
        return terms

    def validate(self, model: Optional[torch.nn.Module] = None) -> float:
        """Return the held-out MSE of a student run (default: the EMA) vs the teacher's."""
        if self.val is None:
            return float('nan')
        if model is None:
            model = self.ema if self.ema is not None else self.model
        v = self.val
        out = run_sampler(model, self.schedule, self.cfg.student_steps, self.cfg.spacing,
                          v.noise, v.target, v.mask, self.cfg.teacher_batch)
        return float(generated_mse(out, v.target, v.mask))

    def bundle(self) -> ModelBundle:
        """Return the student (EMA weights when enabled) as an inference bundle."""
        cfg, t = self.cfg, self.teacher_bundle
        model = copy.deepcopy(self.ema if self.ema is not None else self.model).eval()
        diffusion = dataclasses.replace(t.diffusion_cfg, sample_steps=cfg.student_steps,
                                        sample_spacing=cfg.spacing, eta=0.0)
        distilled = {
            'teacher': self.teacher_name, 'teacher_sha256': self.teacher_sha256,
            'teacher_steps': cfg.teacher_steps, 'spacing': cfg.spacing,
            'student_steps': cfg.student_steps, 'timesteps': [int(s) for s in self.timesteps],
            'iterations': self.iteration, 'seconds': round(self.elapsed_s, 1),
            'teacher_seconds': round(self.teacher_s, 1), 'loss': cfg.loss,
            'targets': self.chunks_made * cfg.chunk_size,
            'val_mse': _rounded(self.val_mse_last),
            'val_mse_teacher_at_student_steps': _rounded(self.val_mse_start)}
        info = {'iterations': self.iteration, 'train_seconds': round(self.elapsed_s, 1),
                'seed': cfg.train.seed, 'distill_config': to_dict(cfg),
                'ema': self.ema is not None, 'teacher_train': t.train_info}
        return ModelBundle(model, t.model_cfg, diffusion, t.clip_cfg, t.normalizer,
                           t.data_version, info, distilled)

    def _validate_row(self) -> Dict[str, float]:
        self.val_mse_last = self.validate()
        return {'val_mse': self.val_mse_last}

    def _extra_row(self) -> Dict[str, float]:
        return {'teacher_seconds': round(self.teacher_s, 1),
                'targets_made': self.chunks_made * self.cfg.chunk_size}

    def run(self, resume: bool = True, progress: bool = True,
            on_log: Optional[Callable[[Dict[str, float]], None]] = None) -> ModelBundle:
        """Distil to ``train.iterations`` (resuming if asked) and write ``<run>/model``."""
        tcfg = self.cfg.train
        log_path = self.out_dir / 'log.csv'
        if resume and self.load_state() and log_path.is_file():
            # A killed run logged past its last checkpoint: keep the rows up to it.
            with open(log_path, newline='') as fh:
                kept = [r for r in csv.DictReader(fh) if int(r['iteration']) <= self.iteration]
            with open(log_path, 'w', newline='') as fh:
                writer = csv.DictWriter(fh, fieldnames=LOG_FIELDS)
                writer.writeheader()
                writer.writerows(kept)
        new_log = not log_path.is_file() or self.iteration == 0
        with open(log_path, 'w' if new_log else 'a', newline='') as fh:
            writer = csv.DictWriter(fh, fieldnames=LOG_FIELDS, extrasaction='ignore')
            if new_log:
                writer.writeheader()
            if self.iteration == 0:
                # Iteration 0: the student is the teacher run with the student's steps.
                self.val_mse_start = self.val_mse_last = self.validate(self.model)
                writer.writerow({'iteration': 0, 'seconds': 0.0, 'teacher_seconds': 0.0,
                                 'val_mse': self.val_mse_start, 'targets_made': 0})
                fh.flush()
            run_iterations(self, tcfg, writer, fh, 'mse', self._validate_row, self._extra_row,
                           progress=progress, on_log=on_log)
        bundle = self.bundle()
        save_bundle(bundle, self.out_dir / 'model')
        plot_distill_log(log_path, self.out_dir / 'loss.png')
        return bundle


def _resumable(cfg: DistillConfig) -> Dict[str, object]:
    """Return the settings a resumed run must share with its start (threads may change)."""
    out = to_dict(cfg)
    out['train'].pop('threads')
    return out


def _rounded(value: float) -> Optional[float]:
    return None if not np.isfinite(value) else float(f'{value:.6g}')


def plot_distill_log(log_csv, out_png) -> None:
    """Draw the training MSE and the held-out MSE of a distillation log to a small PNG."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    rows = list(csv.DictReader(open(log_csv)))
    train = [(float(r['iteration']), float(r['mse'])) for r in rows if r.get('mse')]
    val = [(float(r['iteration']), float(r['val_mse'])) for r in rows if r.get('val_mse')]
    if not train and not val:
        return
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if train:
        ax.plot(*zip(*train), label='train MSE (pool targets)', lw=1)
    if val:
        ax.plot(*zip(*val), 'o-', label='held-out MSE of the student run', ms=3)
        ax.axhline(val[0][1], color='grey', ls='--', lw=1,
                   label="teacher with the student's steps")
    ax.set_yscale('log')
    ax.set_xlabel('iteration')
    ax.set_ylabel('MSE vs the teacher')
    ax.set_title('normalised features, generated frames', fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_png, dpi=80)
    plt.close(fig)
