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
The one denoising loop of the code base (the seed's Algorithm 1).

Per step: predict x0 from x_t; reset the observed frames to the observed clip in x0 space
("masking for inpainting"); apply the guidance callback x0 <- x0 + grad d ("classifier
guidance"); take the DDIM step to the next timestep. The final x0 is returned.
"""

from typing import Callable, Optional

from mcis_ros.core.sampler.schedule import ddim_step, NoiseSchedule
import torch

# guidance(x0, step_index, timestep) -> new x0; x0 is normalised (B, T, 2, F).
GuidanceFn = Callable[[torch.Tensor, int, int], torch.Tensor]


def expand_mask(mask: Optional[torch.Tensor], like: torch.Tensor) -> Optional[torch.Tensor]:
    """Broadcast a (B, T) or (B, T, 2) observed-frame mask to ``like`` (B, T, 2, F) as bool."""
    if mask is None:
        return None
    m = mask.bool()
    if m.dim() == 2:  # (B, T): both persons
        m = m[:, :, None].expand(-1, -1, like.shape[2])
    if m.shape != like.shape[:3]:
        raise ValueError(f'mask shape {tuple(mask.shape)} does not match x {tuple(like.shape)}')
    return m[..., None].expand_as(like)


@torch.no_grad()
def sample(model: torch.nn.Module, schedule: NoiseSchedule, shape, steps: int,
           spacing: str = 'trailing', eta: float = 0.0, cond: Optional[torch.Tensor] = None,
           observed: Optional[torch.Tensor] = None, mask: Optional[torch.Tensor] = None,
           guidance: Optional[GuidanceFn] = None, generator: Optional[torch.Generator] = None,
           noise: Optional[torch.Tensor] = None) -> torch.Tensor:
    """
    Run DDIM from noise and return x0 of shape ``shape`` = (B, T, 2, F), normalised.

    ``observed`` (B, T, 2, F) holds normalised frames that are given where ``mask``
    ((B, T) or (B, T, 2); 1 = given) is set: they enter the network clean and replace its
    prediction at every step; guidance never changes them. ``noise`` fixes the start sample
    (else drawn from ``generator``).
    """
    if noise is None:
        noise = torch.randn(shape, generator=generator)
    x = noise
    full_mask = expand_mask(mask, x) if observed is not None else None
    if observed is not None and full_mask is None:
        raise ValueError('observed frames need a mask')
    ts = schedule.timesteps(steps, spacing)
    batch = shape[0]
    x0 = x
    for i, t in enumerate(ts):
        t_prev = ts[i + 1] if i + 1 < len(ts) else -1
        x_in = torch.where(full_mask, observed, x) if full_mask is not None else x
        t_vec = torch.full((batch,), t, dtype=torch.long)
        x0 = model(x_in, t_vec, cond, mask)
        if full_mask is not None:
            x0 = torch.where(full_mask, observed, x0)  # Algorithm 1: masking for inpainting
        if guidance is not None:
            x0 = guidance(x0, i, t)                     # Algorithm 1: x0 <- x0 + grad d
            if full_mask is not None:
                x0 = torch.where(full_mask, observed, x0)
        x = ddim_step(schedule, x, x0, t, t_prev, eta, generator)
    return x0
