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
Training of the two-person denoiser on random windows of a processed motion set.

Seeded, resumable (``<run>/state.safetensors`` + ``state.json``: weights, EMA, AdamW moments,
RNG states; no pickle), with a CSV log (``<run>/log.csv``) and a loss-curve PNG. The
finished model (EMA weights when enabled) is written as a checkpoint bundle ``<run>/model``.
"""

import copy
import csv
from dataclasses import dataclass
import json
import math
from pathlib import Path
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

from mcis_ros.core.config import (
    ClipConfig, DiffusionConfig, LossConfig, ModelConfig, to_dict, TrainConfig)
from mcis_ros.core.model.checkpoint import ModelBundle, save_bundle
from mcis_ros.core.model.denoiser import InterDenoiser
from mcis_ros.core.model.losses import training_loss
from mcis_ros.core.motion.dataset import compute_normalizer, MotionSet, WindowSampler
from mcis_ros.core.motion.representation import Normalizer
from mcis_ros.core.sampler.schedule import NoiseSchedule
import numpy as np
from safetensors.torch import load_file, save_file
import torch

LOG_FIELDS = ('iteration', 'seconds', 'lr', 'loss', 'simple', 'velocity', 'bone_length',
              'foot_contact', 'distance_map', 'joint_affinity', 'relative_orientation',
              'val_loss')


@dataclass
class TrainSetup:
    """Everything that defines a training run."""

    model: ModelConfig
    diffusion: DiffusionConfig
    clip: ClipConfig
    loss: LossConfig
    train: TrainConfig


def lr_at(it: int, cfg: TrainConfig) -> float:
    """Return the learning rate: linear warm-up, then cosine decay to 10 % of the peak."""
    if it < cfg.warmup_iterations:
        return cfg.lr * (it + 1) / cfg.warmup_iterations
    span = max(cfg.iterations - cfg.warmup_iterations, 1)
    progress = min((it - cfg.warmup_iterations) / span, 1.0)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * progress)))


def observation_mask(batch: int, window: int, prefix: int, prob: float,
                     rng: np.random.Generator) -> torch.Tensor:
    """Return a (B, T) bool mask: the first ``prefix`` frames observed with probability prob."""
    mask = np.zeros((batch, window), dtype=bool)
    if prefix > 0:
        mask[rng.random(batch) < prob, :prefix] = True
    return torch.from_numpy(mask)


def optimizer_state(opt: torch.optim.Optimizer
                    ) -> Tuple[Dict[str, torch.Tensor], Dict[str, Any]]:
    """
    Return an optimiser's state as safetensors tensors (``opt.<param>.<name>``) and JSON.

    The JSON half holds the scalar entries (AdamW's step) and the param groups' settings.
    """
    opt_state = opt.state_dict()
    tensors: Dict[str, torch.Tensor] = {}
    scalars: Dict[str, Dict[str, float]] = {}
    for idx, st in opt_state['state'].items():
        for name, val in st.items():
            if torch.is_tensor(val) and val.dim() > 0:
                tensors[f'opt.{idx}.{name}'] = val
            else:
                scalars.setdefault(str(idx), {})[name] = float(val)
    groups = [{k: v for k, v in g.items() if k != 'params'} for g in opt_state['param_groups']]
    return tensors, {'opt_scalars': scalars, 'param_groups': groups}


def restore_optimizer(opt: torch.optim.Optimizer, tensors: Dict[str, torch.Tensor],
                      meta: Dict[str, Any]) -> None:
    """Load what :func:`optimizer_state` returned (``meta`` may hold other keys too)."""
    state: Dict[int, Dict[str, torch.Tensor]] = {}
    for k, v in tensors.items():
        if k.startswith('opt.'):
            _, idx, name = k.split('.', 2)
            state.setdefault(int(idx), {})[name] = v
    for idx, sc in meta['opt_scalars'].items():
        for name, val in sc.items():
            state.setdefault(int(idx), {})[name] = torch.tensor(val)
    groups = [dict(g, params=cur['params']) for g, cur in
              zip(meta['param_groups'], opt.state_dict()['param_groups'])]
    opt.load_state_dict({'state': state, 'param_groups': groups})


def ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    """Move the EMA weights towards the model's: ema <- decay ema + (1 - decay) model."""
    with torch.no_grad():
        for pe, pm in zip(ema.parameters(), model.parameters()):
            pe.mul_(decay).add_(pm.detach(), alpha=1.0 - decay)


def run_iterations(run, tcfg: TrainConfig, writer: csv.DictWriter, fh, postfix: str,
                   validate: Callable[[], Dict[str, float]],
                   extra: Callable[[], Dict[str, float]] = dict, progress: bool = True,
                   on_log: Optional[Callable[[Dict[str, float]], None]] = None) -> None:
    """
    Step a resumable run to ``tcfg.iterations``: log rows, validation and checkpoints.

    The loop of :class:`Trainer` and of the distillation run (``distill.Distiller``).
    ``run`` has ``iteration``, ``elapsed_s`` (training seconds), ``step()`` (returns the
    terms, ``lr`` and ``postfix`` among them) and ``save_state()``. Every ``log_every``
    iterations (and at the end) a row of the terms' means, ``iteration``, ``seconds``, ``lr``
    and ``extra()`` goes to ``writer`` (``fh`` flushed, ``on_log`` called), with
    ``validate()``'s values every ``val_every``; a checkpoint every ``checkpoint_every``.
    Neither validation nor checkpoints count as training seconds.
    """
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=tcfg.iterations, initial=run.iteration, unit='it', dynamic_ncols=True)
    acc: Dict[str, List[float]] = {}
    t_last = time.perf_counter()
    while run.iteration < tcfg.iterations:
        terms = run.step()
        for k, v in terms.items():
            acc.setdefault(k, []).append(v)
        now = time.perf_counter()
        run.elapsed_s += now - t_last
        t_last = now
        if bar is not None:
            bar.update(1)
            bar.set_postfix(**{postfix: f'{terms[postfix]:.4f}'})
        it = run.iteration
        if it % tcfg.log_every == 0 or it == tcfg.iterations:
            row = {k: float(np.mean(v)) for k, v in acc.items()}
            row.update(iteration=it, seconds=round(run.elapsed_s, 1), lr=terms['lr'],
                       **extra())
            if it % tcfg.val_every == 0 or it == tcfg.iterations:
                row.update(validate())
                t_last = time.perf_counter()
            writer.writerow(row)
            fh.flush()
            acc = {}
            if on_log:
                on_log(row)
        if it % tcfg.checkpoint_every == 0 or it == tcfg.iterations:
            run.save_state()
            t_last = time.perf_counter()
    if bar is not None:
        bar.close()


class Trainer:
    """One training run; call :meth:`run`."""

    def __init__(self, setup: TrainSetup, train_set: MotionSet, val_set: Optional[MotionSet],
                 out_dir, normalizer: Optional[Normalizer] = None):
        self.setup = setup
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        tcfg = setup.train
        torch.set_num_threads(tcfg.threads)
        torch.manual_seed(tcfg.seed)
        self.rng = np.random.default_rng(tcfg.seed)
        window = setup.clip.window
        self.sampler = WindowSampler(train_set, window, seed=tcfg.seed)
        self.normalizer = normalizer or compute_normalizer(self.sampler, stride=2)
        self.schedule = NoiseSchedule(setup.diffusion.train_steps, setup.diffusion.schedule)
        self.model = InterDenoiser(setup.model)
        self.ema = copy.deepcopy(self.model).eval() if tcfg.ema_decay > 0 else None
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=tcfg.lr,
                                     weight_decay=tcfg.weight_decay)
        self.iteration = 0
        self.elapsed_s = 0.0
        self.data_version = train_set.data_version
        self.val_batch = None
        if val_set is not None and val_set.takes:
            vs = WindowSampler(val_set, window, seed=12345)
            feats = torch.from_numpy(vs.sample(128))
            vrng = np.random.default_rng(54321)
            self.val_batch = {
                'x0': self.normalizer.normalize(feats),
                't': torch.from_numpy(vrng.integers(0, setup.diffusion.train_steps, 128)),
                'noise': torch.from_numpy(vrng.standard_normal(feats.shape).astype(np.float32)),
                'obs': observation_mask(128, window, setup.clip.prefix_frames,
                                        setup.train.obs_prob, vrng),
            }

    # -- state -------------------------------------------------------------------------------
    def save_state(self) -> None:
        """Write the resumable state (weights, EMA, optimiser moments, RNG) without pickle."""
        tensors = {f'model.{k}': v for k, v in self.model.state_dict().items()}
        if self.ema is not None:
            tensors.update({f'ema.{k}': v for k, v in self.ema.state_dict().items()})
        opt_tensors, opt_meta = optimizer_state(self.opt)
        tensors.update(opt_tensors)
        tensors['rng.torch'] = torch.get_rng_state()
        save_file({k: v.contiguous() for k, v in tensors.items()},
                  str(self.out_dir / 'state.safetensors'))
        meta = {'iteration': self.iteration, 'elapsed_s': self.elapsed_s, **opt_meta,
                'rng_numpy': self.rng.bit_generator.state,
                'sampler_rng': self.sampler.rng.bit_generator.state,
                'normalizer': {'mean': self.normalizer.mean.tolist(),
                               'std': self.normalizer.std.tolist()},
                'setup': {k: to_dict(getattr(self.setup, k))
                          for k in ('model', 'diffusion', 'clip', 'loss', 'train')}}
        tmp = self.out_dir / 'state.json.tmp'
        tmp.write_text(json.dumps(meta))
        tmp.replace(self.out_dir / 'state.json')

    def load_state(self) -> bool:
        """Resume from ``state.*`` in the run folder if present; return whether it did."""
        jpath = self.out_dir / 'state.json'
        if not jpath.is_file():
            return False
        meta = json.loads(jpath.read_text())
        if meta['setup']['model'] != to_dict(self.setup.model):
            raise ValueError(f'{jpath}: the run was started with another architecture')
        tensors = load_file(str(self.out_dir / 'state.safetensors'))
        self.model.load_state_dict({k[6:]: v for k, v in tensors.items()
                                    if k.startswith('model.')}, strict=True)
        if self.ema is not None:
            self.ema.load_state_dict({k[4:]: v for k, v in tensors.items()
                                      if k.startswith('ema.')}, strict=True)
        restore_optimizer(self.opt, tensors, meta)
        torch.set_rng_state(tensors['rng.torch'])
        self.rng.bit_generator.state = meta['rng_numpy']
        self.sampler.rng.bit_generator.state = meta['sampler_rng']
        self.normalizer = Normalizer(np.asarray(meta['normalizer']['mean']),
                                     np.asarray(meta['normalizer']['std']))
        self.iteration = int(meta['iteration'])
        self.elapsed_s = float(meta['elapsed_s'])
        return True

    # -- steps -------------------------------------------------------------------------------
    def _loss(self, model, x0, t, noise, obs):
        x_t = self.schedule.add_noise(x0, noise, t)
        x_in = torch.where(obs[:, :, None, None], x0, x_t)
        pred = model(x_in, t, None, obs)
        return training_loss(pred, x0, obs, t, self.normalizer, self.setup.loss)

    def step(self) -> Dict[str, float]:
        """Run one optimisation step; return the logged terms."""
        s = self.setup
        self.model.train()
        feats = torch.from_numpy(self.sampler.sample(s.train.batch_size))
        x0 = self.normalizer.normalize(feats)
        b = x0.shape[0]
        t = torch.from_numpy(self.rng.integers(0, s.diffusion.train_steps, b))
        noise = torch.from_numpy(self.rng.standard_normal(x0.shape).astype(np.float32))
        obs = observation_mask(b, s.clip.window, s.clip.prefix_frames, s.train.obs_prob,
                               self.rng)
        lr = lr_at(self.iteration, s.train)
        for g in self.opt.param_groups:
            g['lr'] = lr
        loss, terms = self._loss(self.model, x0, t, noise, obs)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), s.train.grad_clip)
        self.opt.step()
        if self.ema is not None:
            ema_update(self.ema, self.model, s.train.ema_decay)
        self.iteration += 1
        terms.update(loss=float(loss.detach()), lr=lr)
        return terms

    @torch.no_grad()
    def validate(self) -> float:
        """Return the loss of the (EMA) model on the fixed validation batch."""
        if self.val_batch is None:
            return float('nan')
        model = self.ema if self.ema is not None else self.model
        model.eval()
        vb = self.val_batch
        loss, _ = self._loss(model, vb['x0'], vb['t'], vb['noise'], vb['obs'])
        return float(loss)

    def bundle(self) -> ModelBundle:
        """Return the trained (EMA) model as an inference bundle."""
        s = self.setup
        model = copy.deepcopy(self.ema if self.ema is not None else self.model).eval()
        info = {'iterations': self.iteration, 'train_seconds': round(self.elapsed_s, 1),
                'seed': s.train.seed, 'train_config': to_dict(s.train),
                'loss_config': to_dict(s.loss), 'ema': self.ema is not None}
        return ModelBundle(model, s.model, s.diffusion, s.clip, self.normalizer,
                           self.data_version, info)

    def run(self, resume: bool = True, progress: bool = True,
            on_log: Optional[Callable[[Dict[str, float]], None]] = None) -> ModelBundle:
        """Train to ``train.iterations`` (resuming if asked) and write ``<run>/model``."""
        if resume:
            self.load_state()
        tcfg = self.setup.train
        log_path = self.out_dir / 'log.csv'
        new_log = not log_path.is_file() or self.iteration == 0
        with open(log_path, 'w' if new_log else 'a', newline='') as fh:
            writer = csv.DictWriter(fh, fieldnames=LOG_FIELDS, extrasaction='ignore')
            if new_log:
                writer.writeheader()
            run_iterations(self, tcfg, writer, fh, 'loss',
                           lambda: {'val_loss': self.validate()}, progress=progress,
                           on_log=on_log)
        bundle = self.bundle()
        save_bundle(bundle, self.out_dir / 'model')
        plot_log(log_path, self.out_dir / 'loss.png')
        return bundle


def plot_log(log_csv, out_png) -> None:
    """Draw the loss curves of a training log (train terms and validation) to a PNG."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    rows = list(csv.DictReader(open(log_csv)))
    if not rows:
        return
    its = np.array([float(r['iteration']) for r in rows])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for key in ('loss', 'simple'):
        ax1.plot(its, [float(r[key]) for r in rows], label=key)
    val = [(float(r['iteration']), float(r['val_loss'])) for r in rows if r.get('val_loss')]
    if val:
        ax1.plot(*zip(*val), 'o-', label='val_loss')
    ax1.set_yscale('log')
    ax1.set_xlabel('iteration')
    ax1.legend()
    ax1.set_title('total and simple loss')
    for key in LOG_FIELDS[5:11]:
        ax2.plot(its, [float(r[key]) for r in rows], label=key)
    ax2.set_yscale('log')
    ax2.set_xlabel('iteration')
    ax2.legend(fontsize=7)
    ax2.set_title('unweighted geometric / interaction terms')
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
