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
InterGen's training losses (spec section 5.4) on (B, T, 2, 262) x0 predictions.

Terms and default weights (``LossConfig``): simple (normalised MSE, 1), velocity (30), bone
length (10), foot contact (30), distance map (3), joint affinity (3), relative orientation
(0.01). Geometric and interaction terms other than simple and RO apply only to samples with
t <= t_bar (700), as InterGen's damping.

Changes for the live clip protocol, documented in docs/model.md: frames given as the observed
prefix are excluded from the simple loss, and the geometric terms are computed on the
*composite* clip (observed frames from the data, the rest predicted), so that the velocity
term also penalises a jump at the prefix boundary.
"""

from typing import Dict, Tuple

from mcis_ros.core.config import LossConfig
from mcis_ros.core.motion.representation import Normalizer, POS_SLICE
from mcis_ros.core.motion.skeleton import (
    BONES, FOOT_HEIGHT_THRESHOLDS_M, FOOT_JOINTS, FOOT_VELOCITY_THRESHOLD, L_HIP, R_HIP)
import torch

_PARENT_IDX = [p for p, _ in BONES]
_CHILD_IDX = [c for _, c in BONES]


def positions(x: torch.Tensor, normalizer: Normalizer) -> torch.Tensor:
    """Return the denormalised (B, T, 2, 22, 3) joint positions of normalised features."""
    feats = normalizer.denormalize(x)
    return feats[..., POS_SLICE].reshape(*x.shape[:-1], 22, 3)


def _masked_mean(values: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Return sum(values * weight) / sum(weight) (0 when the weight is empty)."""
    weight = weight.to(values.dtype).expand_as(values)
    return (values * weight).sum() / weight.sum().clamp_min(1.0)


def facing_yaw(pos: torch.Tensor) -> torch.Tensor:
    """Return the facing angle (..., ) about +Y of positions (..., 22, 3): up x (R_hip - L_hip)."""
    across = pos[..., R_HIP, :] - pos[..., L_HIP, :]
    # forward = (0, 1, 0) x across = (across_z, 0, -across_x)
    return torch.atan2(across[..., 2], -across[..., 0])


def interaction_losses(pos_p: torch.Tensor, pos_t: torch.Tensor, frame_w: torch.Tensor,
                       cfg: LossConfig) -> Dict[str, torch.Tensor]:
    """Return distance-map, joint-affinity and relative-orientation terms (per sample)."""
    # (B, T, 22, 22) cross-person joint distances
    d_p = torch.cdist(pos_p[:, :, 0], pos_p[:, :, 1])
    d_t = torch.cdist(pos_t[:, :, 0], pos_t[:, :, 1])
    w = frame_w[..., None, None]
    near_p = (d_p < cfg.dm_threshold_m).to(d_p.dtype) * w
    dm = ((d_p - d_t) ** 2 * near_p).flatten(1).sum(-1) / near_p.flatten(1).sum(-1).clamp_min(1)
    touch = (d_t < cfg.ja_threshold_m).to(d_p.dtype) * w
    ja = (d_p ** 2 * touch).flatten(1).sum(-1) / touch.flatten(1).sum(-1).clamp_min(1)
    rel_p = facing_yaw(pos_p[:, :, 1]) - facing_yaw(pos_p[:, :, 0])
    rel_t = facing_yaw(pos_t[:, :, 1]) - facing_yaw(pos_t[:, :, 0])
    # Yaw quaternion (w, y) = (cos(a/2), sin(a/2)) of the relative heading, MSE on both.
    ro_terms = ((torch.cos(rel_p / 2) - torch.cos(rel_t / 2)) ** 2
                + (torch.sin(rel_p / 2) - torch.sin(rel_t / 2)) ** 2)
    ro = (ro_terms * frame_w).sum(-1) / frame_w.sum(-1).clamp_min(1)
    return {'distance_map': dm, 'joint_affinity': ja, 'relative_orientation': ro}


def geometric_losses(pos_p: torch.Tensor, pos_t: torch.Tensor, frame_w: torch.Tensor
                     ) -> Dict[str, torch.Tensor]:
    """Return velocity, bone-length and foot-contact terms per sample, both persons summed."""
    vel_p = pos_p[:, 1:] - pos_p[:, :-1]  # (B, T-1, 2, 22, 3)
    vel_t = pos_t[:, 1:] - pos_t[:, :-1]
    pair_w = torch.maximum(frame_w[:, 1:], frame_w[:, :-1])  # (B, T-1)
    vel = ((vel_p - vel_t) ** 2).mean(dim=(-1, -2)).sum(-1)  # (B, T-1)
    vel = (vel * pair_w).sum(-1) / pair_w.sum(-1).clamp_min(1)
    bl_p = (pos_p[..., _CHILD_IDX, :] - pos_p[..., _PARENT_IDX, :]).norm(dim=-1)
    bl_t = (pos_t[..., _CHILD_IDX, :] - pos_t[..., _PARENT_IDX, :]).norm(dim=-1)
    bl = ((bl_p - bl_t) ** 2).mean(-1).sum(-1)  # (B, T)
    bl = (bl * frame_w).sum(-1) / frame_w.sum(-1).clamp_min(1)
    feet = pos_p[..., list(FOOT_JOINTS), :]  # (B, T, 2, 4, 3)
    disp2 = ((feet[:, 1:] - feet[:, :-1]) ** 2).sum(-1)  # (B, T-1, 2, 4)
    heights = feet[:, :-1, ..., 1]
    thr = pos_p.new_tensor(FOOT_HEIGHT_THRESHOLDS_M)
    contact = ((disp2 < FOOT_VELOCITY_THRESHOLD) & (heights < thr)).to(pos_p.dtype).detach()
    fc = (disp2 * contact).mean(-1).sum(-1)  # (B, T-1)
    fc = (fc * pair_w).sum(-1) / pair_w.sum(-1).clamp_min(1)
    return {'velocity': vel, 'bone_length': bl, 'foot_contact': fc}


def training_loss(pred: torch.Tensor, target: torch.Tensor, obs: torch.Tensor,
                  t: torch.Tensor, normalizer: Normalizer,
                  cfg: LossConfig) -> Tuple[torch.Tensor, Dict[str, float]]:
    """
    Return the weighted total loss and its terms (as floats, for logging).

    ``pred``/``target``: normalised (B, T, 2, F); ``obs``: (B, T) bool observed frames;
    ``t``: (B,) timesteps.
    """
    free = (~obs).to(pred.dtype)  # (B, T)
    simple = _masked_mean((pred - target) ** 2, free[:, :, None, None])
    comp = torch.where(obs[:, :, None, None], target, pred)
    pos_p = positions(comp, normalizer)
    pos_t = positions(target, normalizer)
    damp = (t <= cfg.t_bar).to(pred.dtype)  # (B,)
    geo = geometric_losses(pos_p, pos_t, free)
    inter = interaction_losses(pos_p, pos_t, free, cfg)
    terms = {'simple': simple}
    for name, per_sample in list(geo.items()) + list(inter.items()):
        if name == 'relative_orientation':
            terms[name] = per_sample.mean()
        else:
            terms[name] = (per_sample * damp).sum() / pred.shape[0]
    total = sum(getattr(cfg, name) * value for name, value in terms.items())
    return total, {k: float(v.detach()) for k, v in terms.items()}
