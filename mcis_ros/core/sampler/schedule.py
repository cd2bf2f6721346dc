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
Noise schedule and the DDIM step (no model, no data: pure arithmetic).

Cosine schedule as InterGen / improved DDPM (spec section 5.1):
alpha_bar(t) = cos^2(((t/T + 0.008) / 1.008) * pi / 2),
beta_i = min(1 - alpha_bar(i+1) / alpha_bar(i), 0.999), and alphas_cumprod = cumprod(1 - beta).
"""

import math
from typing import List

import numpy as np
import torch


def cosine_betas(num_steps: int, max_beta: float = 0.999) -> np.ndarray:
    """Return the (num_steps,) cosine-schedule betas."""
    def alpha_bar(t):
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
    return np.array([min(1.0 - alpha_bar((i + 1) / num_steps) / alpha_bar(i / num_steps),
                         max_beta) for i in range(num_steps)], dtype=np.float64)


def linear_betas(num_steps: int) -> np.ndarray:
    """Return DDPM's linear betas scaled to ``num_steps``."""
    scale = 1000.0 / num_steps
    return np.linspace(scale * 1e-4, scale * 0.02, num_steps, dtype=np.float64)


class NoiseSchedule:
    """Cumulative signal levels of a discrete diffusion process with ``num_steps`` steps."""

    def __init__(self, num_steps: int = 1000, kind: str = 'cosine'):
        if kind == 'cosine':
            betas = cosine_betas(num_steps)
        elif kind == 'linear':
            betas = linear_betas(num_steps)
        else:
            raise ValueError(f"unknown schedule {kind!r}; expected 'cosine' or 'linear'")
        self.num_steps = num_steps
        self.kind = kind
        self.betas = betas
        self.alphas_cumprod = np.cumprod(1.0 - betas)
        self._acp = torch.from_numpy(self.alphas_cumprod).float()

    def alpha_bar(self, t: torch.Tensor) -> torch.Tensor:
        """Return alpha_bar at integer timesteps ``t`` (any shape)."""
        return self._acp.to(t.device)[t.long()]

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Sample q(x_t | x0) = sqrt(ab) x0 + sqrt(1 - ab) noise, ``t`` per batch row."""
        ab = self.alpha_bar(t).view(-1, *([1] * (x0.dim() - 1))).to(x0.dtype)
        return ab.sqrt() * x0 + (1.0 - ab).sqrt() * noise

    def timesteps(self, num_inference_steps: int, spacing: str = 'trailing') -> List[int]:
        """
        Return the descending timesteps of a DDIM run.

        ``leading`` is InterGen's respacing (stride T/n, steps {0, s, 2s, ...}; for n = 50:
        980, 960, ..., 0). ``trailing`` starts at T-1 ({T-1, T-1-s, ...}), so the first step
        sees pure noise, which matters with few steps (Lin et al., 2024). ``quadratic`` is
        the DDIM paper's quadratic selection, t_i = (T-1) (i/n)^2 for i = n..1 (Song et al.,
        2021, Appendix D.2): it also starts at pure noise but spends more steps at low noise,
        so the last prediction sees a nearly clean input (for n = 4: 999, 562, 250, 62);
        where steps would coincide (large n) the lowest free timesteps fill in.
        """
        n = int(num_inference_steps)
        if not 1 <= n <= self.num_steps:
            raise ValueError(f'num_inference_steps must be in [1, {self.num_steps}], got {n}')
        if spacing == 'leading':
            stride = self.num_steps // n
            steps = list(range(0, self.num_steps, stride))[:n]
        elif spacing == 'trailing':
            steps = np.round(np.arange(self.num_steps, 0, -self.num_steps / n)).astype(int) - 1
            steps = sorted(int(s) for s in steps)
        elif spacing == 'quadratic':
            frac = (np.arange(n, 0, -1) / n) ** 2
            steps = sorted({int(s) for s in np.round(frac * (self.num_steps - 1))})
            if len(steps) < n:  # many steps: the low end collapses; add the lowest free ones
                rest = [s for s in range(self.num_steps) if s not in steps]
                steps = sorted(steps + rest[:n - len(steps)])
        else:
            raise ValueError(f'unknown spacing {spacing!r}; '
                             "expected 'leading', 'trailing' or 'quadratic'")
        return sorted(steps, reverse=True)


def ddim_step(schedule: NoiseSchedule, x_t: torch.Tensor, x0: torch.Tensor, t: int,
              t_prev: int, eta: float = 0.0,
              generator: torch.Generator = None) -> torch.Tensor:
    """
    Return x_{t_prev} from x_t and the predicted x0 (Song et al. 2021, eq. 12).

    ``t_prev < 0`` means the end of the chain: x0 itself is returned.
    """
    if t_prev < 0:
        return x0
    ab_t = float(schedule.alphas_cumprod[t])
    ab_prev = float(schedule.alphas_cumprod[t_prev])
    eps = (x_t - math.sqrt(ab_t) * x0) / math.sqrt(1.0 - ab_t)
    sigma = eta * math.sqrt((1.0 - ab_prev) / (1.0 - ab_t) * (1.0 - ab_t / ab_prev))
    out = math.sqrt(ab_prev) * x0 + math.sqrt(max(1.0 - ab_prev - sigma ** 2, 0.0)) * eps
    if sigma > 0:
        noise = torch.randn(x_t.shape, generator=generator, dtype=x_t.dtype)
        out = out + sigma * noise
    return out
