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
PPO training of the transition planner (stable-baselines3) in the interaction-space MDP.

PPO because the action space is small and discrete, the environment is slow (every step runs
the diffusion model) and on-policy updates with clipped ratios are stable with few samples;
SB3's default categorical MlpPolicy (tanh) is used at a small width. Outputs in the run
folder: ``progress.csv`` (SB3's CSV logger), ``eval.csv`` (held-out-seed returns of the
deterministic policy and of a uniformly random policy on the same seeds), ``learning.png``,
and the actor as ``planner.{json,safetensors}`` (see ``policy.py``; no pickle).
"""

import csv
from pathlib import Path
import time
from typing import Callable, Dict, List, Optional

from mcis_ros.core.config import PlannerConfig, SceneConfig, to_dict
from mcis_ros.core.model.checkpoint import ModelBundle
from mcis_ros.core.planner.env import ClusterEnv
from mcis_ros.core.planner.policy import MlpActor, save_planner
from mcis_ros.core.sampler.clips import PairClipSampler
import numpy as np

EVAL_SEED_BASE = 1_000_000  # held-out episode seeds: never used while training


def evaluate(env: ClusterEnv, act: Callable[[np.ndarray], int], episodes: int,
             seed_base: int = EVAL_SEED_BASE) -> Dict[str, float]:
    """Return mean/std episode return (and its parts) of ``act`` on fixed held-out seeds."""
    returns, smooth, div = [], [], []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed_base + e)
        total = s_sum = d_sum = 0.0
        done = False
        while not done:
            obs, r, term, trunc, info = env.step(act(obs))
            total += r
            s_sum += info['r_smooth']
            d_sum += info['r_div']
            done = term or trunc
        returns.append(total)
        smooth.append(s_sum)
        div.append(d_sum)
    return {'return_mean': float(np.mean(returns)), 'return_std': float(np.std(returns)),
            'r_smooth': float(np.mean(smooth)), 'r_div': float(np.mean(div))}


def actor_from_sb3(policy) -> MlpActor:
    """Extract the actor MLP (policy_net + action_net) of an SB3 ActorCriticPolicy."""
    import torch.nn as nn
    layers = [m for m in policy.mlp_extractor.policy_net if isinstance(m, nn.Linear)]
    layers.append(policy.action_net)
    return MlpActor([m.weight.detach().cpu().numpy() for m in layers],
                    [m.bias.detach().cpu().numpy() for m in layers])


def train_planner(bundle: ModelBundle, cfg: PlannerConfig, out_dir,
                  scene_cfg: SceneConfig = SceneConfig(), progress: bool = True,
                  log: Optional[Callable[[str], None]] = None) -> Path:
    """Train with PPO and write the run folder; return the planner stem."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import configure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    sampler = PairClipSampler(bundle, steps=cfg.train_sample_steps)
    env = ClusterEnv(sampler, cfg, scene_cfg, seed=cfg.seed)
    eval_env = ClusterEnv(sampler, cfg, scene_cfg, seed=cfg.seed + 1)
    model = PPO('MlpPolicy', env, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps,
                batch_size=cfg.batch_size, n_epochs=cfg.n_epochs, gamma=cfg.gamma,
                ent_coef=cfg.ent_coef, seed=cfg.seed, device='cpu', verbose=0,
                policy_kwargs={'net_arch': {'pi': list(cfg.hidden), 'vf': list(cfg.hidden)},
                               'activation_fn': torch.nn.Tanh})
    model.set_logger(configure(str(out), ['csv']))
    rng = np.random.default_rng(cfg.seed + 99)
    random_eval = evaluate(eval_env, lambda o: int(rng.integers(0, 3)), cfg.eval_episodes)
    rows: List[Dict[str, float]] = []
    t0 = time.perf_counter()

    def record(step: int) -> None:
        actor = actor_from_sb3(model.policy)
        res = evaluate(eval_env, lambda o: int(actor.act(o)), cfg.eval_episodes)
        res.update(timesteps=step, seconds=round(time.perf_counter() - t0, 1),
                   random_return_mean=random_eval['return_mean'])
        rows.append(res)
        if log:
            log(f'[{step} steps] held-out return {res["return_mean"]:.3f} '
                f'(random {random_eval["return_mean"]:.3f})')

    class Hook(BaseCallback):

        def __init__(self):
            super().__init__()
            self.bar = None
            self.next_eval = cfg.eval_every

        def _on_training_start(self):
            if progress:
                from tqdm import tqdm
                self.bar = tqdm(total=cfg.total_timesteps, unit='step', dynamic_ncols=True)

        def _on_step(self):
            if self.bar is not None:
                self.bar.update(1)
            if self.num_timesteps >= self.next_eval:
                record(self.num_timesteps)
                self.next_eval += cfg.eval_every
            return True

        def _on_training_end(self):
            if self.bar is not None:
                self.bar.close()

    record(0)
    model.learn(total_timesteps=cfg.total_timesteps, callback=Hook())
    if rows[-1]['timesteps'] < model.num_timesteps:
        record(model.num_timesteps)
    seconds = time.perf_counter() - t0
    with open(out / 'eval.csv', 'w', newline='') as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    plot_learning(out / 'eval.csv', out / 'progress.csv', out / 'learning.png')
    actor = actor_from_sb3(model.policy)
    meta = {'train_seconds': round(seconds, 1), 'timesteps': int(model.num_timesteps),
            'train_sample_steps': cfg.train_sample_steps, 'model_data': bundle.data_version,
            'random_return_mean': random_eval['return_mean'],
            'final_return_mean': rows[-1]['return_mean'], 'scene': to_dict(scene_cfg),
            'algorithm': 'PPO (stable-baselines3)'}
    return save_planner(actor, cfg, out / 'planner', meta)


def plot_learning(eval_csv, progress_csv, out_png) -> None:
    """Draw held-out returns of the policy vs. the random policy (and training returns)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    rows = list(csv.DictReader(open(eval_csv)))
    steps = [float(r['timesteps']) for r in rows]
    mean = np.array([float(r['return_mean']) for r in rows])
    std = np.array([float(r['return_std']) for r in rows])
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(steps, mean, 'o-', label='learned policy (held-out seeds)')
    ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
    ax.axhline(float(rows[0]['random_return_mean']), color='grey', ls='--',
               label='random policy (same seeds)')
    try:
        prog = list(csv.DictReader(open(progress_csv)))
        pts = [(float(r['time/total_timesteps']), float(r['rollout/ep_rew_mean']))
               for r in prog if r.get('rollout/ep_rew_mean')]
        if pts:
            ax.plot(*zip(*pts), color='tab:orange', alpha=0.6, label='training episodes')
    except (OSError, KeyError, ValueError):
        pass
    ax.set_xlabel('environment steps (clips)')
    ax.set_ylabel('episode return')
    ax.legend()
    ax.set_title('transition planner: PPO learning curve')
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
