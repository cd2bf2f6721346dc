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
Classifier guidance of the interaction space (the seed's Section 3.3), analytic gradients.

For a group (i, j) being generated, per denoising step (Algorithm 1, "x0 <- x0 + grad d"):

* social distance (the seed's d(M_ij, M')): for each of the group's hips h and each other
  character's hip q in the groups that guide it, ``min(|h - q|^2 - tau, 0)``, summed over
  frames and averaged over the other characters *that come within 2 sqrt(tau)* (the seed
  averages over all of M'; in a large scene that dilutes a collision with one neighbour by the
  number of groups, so the average is taken over the neighbourhood instead). Distances are
  horizontal (x/z): guidance should move people apart on the floor, not lift them. Its
  gradient 2 (h - q) inside the threshold is applied as a translation of the whole body
  (all 22 joints) at that frame, capped at ``max_step_m``, with step ``social_scale``
  (ascent: d_social <= 0 and 0 is best), set for ``calibration_steps`` DDIM steps: a run of
  S fewer steps pushes fewer times, so each push is scaled by sqrt(calibration_steps / S)
  (the quality check of docs/performance.md runs at the live graph's fewest steps).
  Per-frame pushes would shake the body frame by
  frame (the threshold switches them on and off), so the gradient is projected onto a smooth
  drift: each person moves by its mean push over the generated frames, ramped in with a
  smoothstep from the clip boundary (``ramped``).
* smoothness (the seed's d(M_ij, M^{t-1}_ij) = sum |acc|^2): squared second differences of all
  joint positions over ``smooth_window`` frames around the clip boundary; gradient
  2 D2^T D2 p, step ``smooth_scale`` (descent), applied to generated frames only.

* boundary continuity (an addition to the seed, ``continuity_frames``): after a re-grouping
  the small model sometimes starts a character's clip away from where its own prefix ends
  (position or pose); at every step each joint of the first generated frame is moved onto the
  constant-velocity extrapolation of the prefix, the shift fading out over
  ``continuity_frames`` frames, and the model denoises around it (as InterGen's
  trajectory-control hook overwrites root channels);
* partner floor (an addition to the seed, ``partner_min_m``): the same kind of push between
  the two partners of a group when their pelvises come closer than ``partner_min_m``; the
  small model sometimes lets a close-hold pair drift into each other.
* body collision (an addition to the seed, ``collision_scale``): the gradient of the
  partners' bone-capsule overlap beyond ``collision_tolerance_m``
  (:mod:`mcis_ros.core.interaction.collision`, the capsules of ``mcis eval``) moves the
  joints of overlapping limbs and trunks apart; computed on every ``collision_stride``-th
  generated frame and interpolated linearly between them (the pushes change smoothly from
  frame to frame, and the cost falls by the stride).

All act on the position channels of the normalised x0 and keep the velocity channels
consistent (v_f = p_{f+1} - p_f). Gradients are analytic: no autograd, no backward pass.
"""

import math
from typing import Optional

from mcis_ros.core.config import GuidanceConfig
from mcis_ros.core.interaction.collision import collision_push
from mcis_ros.core.metrics.contact import BONE_RADII_M
from mcis_ros.core.motion.representation import Normalizer, POS_SLICE, VEL_SLICE
import numpy as np
import torch

_XZ = [0, 2]


class PositionChannels:
    """Read and shift joint positions inside normalised (B, T, 2, F) features."""

    def __init__(self, normalizer: Normalizer):
        self.mean = torch.from_numpy(normalizer.mean.astype(np.float32))
        self.std = torch.from_numpy(normalizer.std.astype(np.float32))
        self.pos_std = self.std[POS_SLICE].view(22, 3)
        self.pos_mean = self.mean[POS_SLICE].view(22, 3)
        self.vel_std = self.std[VEL_SLICE].view(22, 3)

    def positions(self, x0: torch.Tensor) -> torch.Tensor:
        """Return the metric (B, T, 2, 22, 3) joint positions, in the pair's canonical frame."""
        return x0[..., POS_SLICE].unflatten(-1, (22, 3)) * self.pos_std + self.pos_mean

    def shift(self, x0: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        """Return x0 with positions moved by ``delta`` (B, T, 2, 22, 3) metres."""
        vel = torch.zeros_like(delta)
        vel[:, :-1] = delta[:, 1:] - delta[:, :-1]
        out = x0.clone()
        out[..., POS_SLICE] += (delta / self.pos_std).flatten(-2)
        out[..., VEL_SLICE] += (vel / self.vel_std).flatten(-2)
        return out


def social_push(hips_xz: torch.Tensor, others_xz: torch.Tensor, others_valid: torch.Tensor,
                tau_m2: float) -> torch.Tensor:
    """
    Return the gradient of d_social w.r.t. the group's hips: (B, T, 2, 2) metres.

    ``hips_xz`` (B, T, 2, 2): the group's pelvis x/z; ``others_xz`` (B, M, T, 2): other
    characters' pelvis x/z in the same frame; ``others_valid`` (B, M) bool.
    """
    diff = hips_xz[:, None] - others_xz[:, :, :, None]  # (B, M, T, 2, 2)
    d2 = (diff ** 2).sum(-1)  # (B, M, T, 2)
    inside = (d2 < tau_m2) & others_valid[:, :, None, None]
    near = ((d2 < 4.0 * tau_m2) & others_valid[:, :, None, None]).any(dim=2)  # (B, M, 2)
    count = near.sum(dim=1).clamp_min(1).to(hips_xz.dtype)  # (B, 2)
    grad = (2.0 * diff * inside[..., None]).sum(dim=1)  # (B, T, 2, 2)
    return grad / count[:, None, :, None]


def social_energy(hips_xz: torch.Tensor, others_xz: torch.Tensor, others_valid: torch.Tensor,
                  tau_m2: float) -> torch.Tensor:
    """Return d_social per batch row (B,) (<= 0; 0 when nobody is within sqrt(tau))."""
    diff = hips_xz[:, None] - others_xz[:, :, :, None]
    d2 = (diff ** 2).sum(-1)
    valid = others_valid[:, :, None, None]
    near = ((d2 < 4.0 * tau_m2) & valid).any(dim=2)
    count = near.sum(dim=1).clamp_min(1).to(hips_xz.dtype)
    pen = torch.clamp(d2 - tau_m2, max=0.0) * valid
    return (pen.sum(dim=(1, 2)) / count).sum(-1)


def smooth_gradient(pos: torch.Tensor, boundary: int, window: int) -> torch.Tensor:
    """
    Return the gradient of sum |a_f|^2 over the window around ``boundary`` w.r.t. positions.

    ``pos`` (B, T, 2, 22, 3); a_f = p_{f+1} - 2 p_f + p_{f-1} for f in
    [boundary - window // 2, boundary + window // 2) clipped to [1, T-1).
    """
    t = pos.shape[1]
    lo = max(1, boundary - window // 2)
    hi = min(t - 1, boundary + (window + 1) // 2)
    grad = torch.zeros_like(pos)
    if hi <= lo:
        return grad
    acc = pos[:, lo + 1:hi + 1] - 2.0 * pos[:, lo:hi] + pos[:, lo - 1:hi - 1]  # a_lo..a_hi-1
    # d/dp_g of sum_f |a_f|^2 = 2 (a_{g+1} - 2 a_g + a_{g-1}), each a term only in the window.
    grad[:, lo - 1:hi - 1] += 2.0 * acc
    grad[:, lo:hi] += -4.0 * acc
    grad[:, lo + 1:hi + 1] += 2.0 * acc
    return grad


def _capped(push: torch.Tensor, max_step_m: float) -> torch.Tensor:
    """Return pushes (..., D) scaled down to at most ``max_step_m`` each."""
    norm = push.norm(dim=-1, keepdim=True)
    return push * torch.clamp(max_step_m / norm.clamp_min(1e-9), max=1.0)


def ramped(push: torch.Tensor, free: torch.Tensor) -> torch.Tensor:
    """
    Project per-frame pushes (B, T, 2, 2) onto a smooth drift over the generated frames.

    Each person moves by the mean push of its generated frames, reached with a smoothstep
    from zero at the clip boundary (continuity kept) to the full amount on the last frame.
    ``free`` (B, T, 2) marks the generated frames.
    """
    count = free.sum(dim=1, keepdim=True).clamp_min(1.0)  # (B, 1, 2)
    mean = (push * free[..., None]).sum(dim=1, keepdim=True) / count[..., None]
    x = torch.clamp(torch.cumsum(free, dim=1) / count, 0.0, 1.0)  # (B, T, 2)
    return mean * (x * x * (3.0 - 2.0 * x))[..., None]


def continuity_shift(pos: torch.Tensor, prefix: int, frames: int) -> torch.Tensor:
    """
    Return per-joint shifts (B, T, 2, 22, 3) that remove the jump at the clip boundary.

    Every joint of the first generated frame is moved onto the constant-velocity
    extrapolation of the last two prefix frames; the shift fades out with a smoothstep over
    ``frames`` frames, so the model's own motion takes over after that (motion blending).
    """
    expected = 2.0 * pos[:, prefix - 1] - pos[:, prefix - 2]  # (B, 2, 22, 3)
    jump = expected - pos[:, prefix]
    t = torch.arange(pos.shape[1], dtype=pos.dtype) - prefix
    x = torch.clamp(t / max(frames, 1), 0.0, 1.0)
    weight = torch.where(t >= 0, 1.0 - x * x * (3.0 - 2.0 * x), torch.zeros_like(x))
    return weight[None, :, None, None, None] * jump[:, None]


def interpolation_weights(frames: int, first: int, stride: int):
    """
    Return the sample frames (K,) and (frames, K) weights that interpolate them linearly.

    Samples: ``first``, ``first + stride``, ... and the last frame; frames before ``first``
    get 0 (the observed prefix), frames between two samples a linear blend of them.
    """
    idx = list(range(first, frames, stride))
    if idx and idx[-1] != frames - 1:
        idx.append(frames - 1)
    w = torch.zeros(frames, len(idx))
    for k, f in enumerate(idx):
        w[f, k] = 1.0
        if k + 1 < len(idx):
            g = idx[k + 1]
            span = torch.arange(1, g - f, dtype=torch.float32) / (g - f)
            w[f + 1:g, k] = 1.0 - span
            w[f + 1:g, k + 1] = span
    return torch.tensor(idx, dtype=torch.long), w


# Pelvises farther apart than this are never tested (two bodies' reach about the pelvis is at
# most about 1.1 m each in the data: contact.body_reach); closer ones by their own reach.
NEIGHBOUR_REACH_M = 2.4
MAX_RADIUS_M = max(BONE_RADII_M)


def neighbour_push(own: torch.Tensor, others: torch.Tensor,
                   valid: torch.Tensor) -> torch.Tensor:
    """
    Return the collision pushes (B, K, 2, 22, 3) of each person against other characters.

    ``own`` (B, K, 2, 22, 3): the group's two persons at K frames; ``others`` (B, M, K, 22,
    3) the other characters at the same frames in the same canonical frame, ``valid``
    (B, M). Only (person, other, frame) entries whose pelvises are closer than the two
    bodies' reach (at most :data:`NEIGHBOUR_REACH_M`) are tested; only the group's person is
    pushed.
    """
    out = torch.zeros_like(own)
    if others.shape[1] == 0:
        return out
    gap = own[:, None, :, :, 0, :] - others[:, :, :, None, 0, :]  # (B, M, K, 2, 3)
    # each body's reach about its pelvis, plus the thickest capsule on both sides
    own_reach = (own - own[..., :1, :]).norm(dim=-1).amax(-1)  # (B, K, 2)
    other_reach = (others - others[..., :1, :]).norm(dim=-1).amax(-1)  # (B, M, K)
    reach = (own_reach[:, None] + other_reach[..., None] + 2.0 * MAX_RADIUS_M).clamp(
        max=NEIGHBOUR_REACH_M)
    near = (gap.norm(dim=-1) < reach) & valid[:, :, None, None]
    bi, mi, ki, pi = torch.nonzero(near, as_tuple=True)
    if bi.numel() == 0:
        return out
    pairs = torch.stack([own[bi, ki, pi], others[bi, mi, ki]], dim=1)  # (R, 2, 22, 3)
    push = collision_push(pairs, 0.0)[:, 0]
    flat = out.view(-1, 22, 3)
    k = own.shape[1]
    flat.index_add_(0, (bi * k + ki) * 2 + pi, push)
    return out


class InteractionGuidance:
    """The guidance callback of one generation call (both terms, one batch of groups)."""

    def __init__(self, cfg: GuidanceConfig, normalizer: Normalizer, prefix_frames: int):
        self.cfg = cfg
        self.channels = PositionChannels(normalizer)
        self.prefix = prefix_frames
        self._samples = {}  # frames -> collision sample frames and interpolation weights

    def calibrated(self, scale: float, steps: int = 0) -> float:
        """Return a per-step ``scale`` for a run of ``steps`` (x sqrt(calibration / steps))."""
        cal = self.cfg.calibration_steps
        if cal and 0 < steps < cal:
            return scale * math.sqrt(cal / steps)
        return scale

    def social_step(self, steps: int = 0) -> float:
        """Return the social step of one denoising step of an ``steps``-step run."""
        return self.calibrated(self.cfg.social_scale, steps)

    def _collision_samples(self, frames: int):
        if frames not in self._samples:
            self._samples[frames] = interpolation_weights(
                frames, min(self.prefix, frames - 1), self.cfg.collision_stride)
        return self._samples[frames]

    def collision_acts(self, step: Optional[int], steps: int) -> bool:
        """Return whether the collision term acts on denoising step ``step`` of ``steps``."""
        if step is None or steps <= 0:
            return True
        return step >= int(self.cfg.collision_start * steps)

    def collision_frames(self, frames: int) -> torch.Tensor:
        """Return the frames (K,) of a ``frames``-long window the collision term samples."""
        return self._collision_samples(frames)[0]

    def collision_delta(self, pos: torch.Tensor, free: torch.Tensor, steps: int = 0,
                        others_joints: Optional[torch.Tensor] = None,
                        others_valid: Optional[torch.Tensor] = None) -> torch.Tensor:
        """
        Return the body-collision shifts (B, T, 2, 22, 3) of the pairs' positions (m).

        Between the partners beyond ``collision_tolerance_m``, joint by joint; with
        ``others_joints`` (B, M, K, 22, 3), the other characters at the K frames the term
        samples (:meth:`collision_frames`), also each person against those near it (any
        overlap: people of different groups should not touch; their own rows move them in
        turn). Against others the net push on a person moves the whole body on the
        floor, projected onto one smooth drift over the clip like the social term
        (:func:`ramped`): neighbours come and go at re-groupings, and pushes joint by joint
        from them would shake limbs at the clip boundary.
        """
        cfg = self.cfg
        frames, w = self._collision_samples(pos.shape[1])
        w = w.to(pos.dtype)
        sub = pos[:, frames]  # (B, K, 2, 22, 3)
        scale = self.calibrated(cfg.collision_scale, steps)
        push = scale * collision_push(sub.reshape(-1, 2, 22, 3),
                                      cfg.collision_tolerance_m).view(sub.shape)
        if cfg.max_step_m > 0:
            push = _capped(push, cfg.max_step_m)
        delta = torch.einsum('tk,bkpjc->btpjc', w, push)
        if others_joints is not None and others_valid is not None:
            body = scale * neighbour_push(sub, others_joints,
                                          others_valid).sum(dim=-2)[..., _XZ]  # (B, K, 2, 2)
            if cfg.max_step_m > 0:
                body = _capped(body, cfg.max_step_m)
            drift = ramped(torch.einsum('tk,bkpc->btpc', w, body), free)  # (B, T, 2, 2)
            delta[..., _XZ] += drift[:, :, :, None, :]
        return delta

    def apply(self, x0: torch.Tensor, others_xz: Optional[torch.Tensor],
              others_valid: Optional[torch.Tensor], free: torch.Tensor,
              steps: int = 0, others_joints: Optional[torch.Tensor] = None,
              step: Optional[int] = None) -> torch.Tensor:
        """
        Return the guided x0 (one denoising step of a run of ``steps``; 0: unknown).

        ``others_xz`` (B, M, T, 2) other characters' hips in each row's canonical frame (None:
        no social term); ``free`` (B, T, 2) float, 1 for generated (not observed) frames.
        ``others_joints`` (B, M, K, 22, 3): the same characters' joints in the row's frame at
        the frames of :meth:`collision_frames` (valid where ``others_valid``), for the
        collision term against neighbours (None: only between the partners). ``step``: the
        index of this denoising step in the run (None: unknown, every term acts).
        """
        cfg = self.cfg
        if not cfg.enabled:
            return x0
        pos = self.channels.positions(x0)
        delta = torch.zeros_like(pos)
        social = self.social_step(steps)
        if others_xz is not None and social > 0 and bool(others_valid.any()):
            push = _capped(social * social_push(
                pos[..., 0, _XZ], others_xz, others_valid, cfg.tau_m2), cfg.max_step_m)
            delta[..., _XZ] += ramped(push, free)[:, :, :, None, :]  # translate all joints
        if cfg.partner_min_m > 0 and social > 0:
            # Partners may dance close but not inside each other (an addition to the seed).
            diff = pos[:, :, 0, 0, _XZ] - pos[:, :, 1, 0, _XZ]  # (B, T, 2)
            d2 = (diff ** 2).sum(-1, keepdim=True)
            inside = (d2 < cfg.partner_min_m ** 2).to(diff.dtype)
            push = _capped(social * 2.0 * diff * inside, cfg.max_step_m)
            both = ramped(torch.stack([push, -push], dim=2), free)  # (B, T, 2, 2)
            delta[..., _XZ] += both[:, :, :, None, :]
        if cfg.collision_scale > 0 and self.collision_acts(step, steps):
            delta = delta + self.collision_delta(pos + delta, free, steps, others_joints,
                                                 others_valid)
        if cfg.continuity_frames > 0 and self.prefix >= 2:
            delta += continuity_shift(pos + delta, self.prefix, cfg.continuity_frames) * \
                free[..., None, None]
        if cfg.smooth_scale > 0 and self.prefix > 0:
            f = free[..., None, None]
            for _ in range(cfg.smooth_iterations):
                delta = delta - cfg.smooth_scale * f * smooth_gradient(
                    pos + delta, self.prefix, cfg.smooth_window)
        delta = delta * free[..., None, None]
        return self.channels.shift(x0, delta)
