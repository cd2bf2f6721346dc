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
Which characters guide a group, and where: the scene's guidance callbacks (the seed's M').

``guidance.py`` holds the terms for one batch of groups, each group's own frames and the other
characters' hips given in its canonical frame. This module builds the callbacks that the
sampler calls at every denoising step (``clips.ClipGuidance``) for the three ways the scene
generates:

* :func:`first_clip_guidance`: the first clip, all groups in one batch, each pushed away from
  the other groups' x0 estimates of the previous denoising step (no prefix, no smoothness);
* :func:`batched_guidance`: a continuing clip of all groups in one batch, each guided by the
  other groups' estimates of the previous step within its neighbourhood (:func:`neighbours`);
* :func:`sequential_guidance`: Algorithm 1 literally, one group guided by the groups
  generated before it in this step.

Each callback scales the terms for the DDIM steps of the run it is called in (the context's
``steps``). Geometry: world pelvis x/z of normalised canonical x0 (:func:`hips_world`) and
world points into each group's canonical frame (:func:`to_frame`, :func:`others_in_frames`).
"""

import math
from typing import List, Optional, Tuple

from mcis_ros.core.interaction.guidance import InteractionGuidance
from mcis_ros.core.motion.representation import CanonicalFrame
from mcis_ros.core.sampler.clips import ClipContext, ClipGuidance
import numpy as np
import torch


def first_clip_guidance(guidance: InteractionGuidance,
                        num_groups: int) -> Optional[ClipGuidance]:
    """Return the batched social guidance of a first clip (no smoothness term: no prefix)."""
    if not guidance.cfg.enabled or num_groups < 2:
        return None
    state = {'prev': None}

    def guide(x0, step, t, ctx: ClipContext):
        hips_w = hips_world(guidance, x0, ctx.frame)
        prev = state['prev']
        state['prev'] = hips_w
        if prev is None:
            return x0
        others, valid = others_in_frames(prev, ctx.frame)
        free = torch.ones(x0.shape[:3])
        return guidance.apply(x0, others, valid, free, ctx.steps, step=step)

    return guide


def batched_guidance(guidance: InteractionGuidance, hist_a: np.ndarray, hist_b: np.ndarray,
                     window: int) -> Optional[ClipGuidance]:
    """
    Return the guidance of all groups of a continuing clip generated in one batch.

    ``hist_a``/``hist_b`` (G, k, 262): the groups' world-frame prefixes; ``window``: frames
    per person of a model window. Each group is guided by its neighbours' x0 estimates of the
    previous denoising step (before the first: the prefix, then its last pose held).
    """
    if not guidance.cfg.enabled:
        return None
    k = guidance.prefix
    # Estimates before the first denoising step: the prefix, then the last prefix pose held.
    hips = np.stack([hist_a[:, :, [0, 2]], hist_b[:, :, [0, 2]]], axis=2)  # (G, k, 2, 2)
    est = np.concatenate([hips, np.repeat(hips[:, -1:], window - k, axis=1)], axis=1)
    state = {'prev': torch.from_numpy(est.astype(np.float32))}
    gcfg = guidance.cfg
    near = neighbours(hips[:, -1], 2.0 * math.sqrt(gcfg.tau_m2) + gcfg.neighbour_margin_m)

    collide = gcfg.collision_scale > 0
    state['joints'] = None  # world joints of the previous step's estimates (collision)

    def guide(x0, step, t, ctx: ClipContext):
        others, valid = others_in_frames(state['prev'], ctx.frame, near)
        joints = None if state['joints'] is None else \
            joints_in_frames(state['joints'], ctx.frame, near)
        free = torch.from_numpy((~ctx.observed_mask).astype(np.float32))
        out = guidance.apply(x0, others, valid, free, ctx.steps, joints, step=step)
        state['prev'] = hips_world(guidance, out, ctx.frame)
        if collide:  # the other groups' joints at the frames the collision term samples
            frames = guidance.collision_frames(out.shape[1])
            state['joints'] = joints_world(guidance, out[:, frames], ctx.frame)
        return out

    return guide


def sequential_guidance(guidance: InteractionGuidance, done_hips: List[np.ndarray],
                        done_joints: Optional[List[np.ndarray]] = None
                        ) -> Optional[ClipGuidance]:
    """
    Return the guidance of one group against the groups M' generated before it (Algorithm 1).

    ``done_hips``: per group generated before, its world pelvis x/z (window, 2, 2);
    ``done_joints`` (optional, for the collision term): its world joints (window, 2, 22, 3),
    of which the term takes the frames it samples.
    """
    if not guidance.cfg.enabled:
        return None
    others_w = None
    joints_w = None
    if done_hips:
        done = torch.from_numpy(np.stack(done_hips).astype(np.float32))  # (n, T, 2, 2)
        others_w = done.permute(0, 2, 1, 3).reshape(1, -1, done.shape[1], 2)
    if done_joints and guidance.cfg.collision_scale > 0:
        frames = guidance.collision_frames(done_joints[0].shape[0]).numpy()
        joints = torch.from_numpy(np.stack([d[frames] for d in done_joints]).astype(
            np.float32))  # (n, K, 2, 22, 3)
        joints_w = joints.permute(0, 2, 1, 3, 4).reshape((1, -1) + joints.shape[1:2] +
                                                         joints.shape[3:])

    def guide(x0, step, t, ctx: ClipContext):
        free = torch.from_numpy((~ctx.observed_mask).astype(np.float32))
        if others_w is None:
            return guidance.apply(x0, None, None, free, ctx.steps, step=step)
        others = to_frame(others_w, ctx.frame)
        valid = torch.ones(others.shape[:2], dtype=torch.bool)
        joints = None if joints_w is None else points_to_frame(joints_w, ctx.frame)
        return guidance.apply(x0, others, valid, free, ctx.steps, joints, step=step)

    return guide


def hips_world(guidance: InteractionGuidance, x0: torch.Tensor,
               frame: CanonicalFrame) -> torch.Tensor:
    """Return world pelvis x/z (B, T, 2, 2) of normalised canonical x0 (B, T, 2, F)."""
    pos = guidance.channels.positions(x0)[..., 0, :]  # (B, T, 2, 3)
    rot = torch.from_numpy(frame.rotation.astype(np.float32))  # (B, 3, 3)
    origin = torch.from_numpy(frame.origin_m.astype(np.float32))
    world = torch.einsum('btpi,bij->btpj', pos, rot) + origin[:, None, None, :]
    return world[..., [0, 2]]


def joints_world(guidance: InteractionGuidance, x0: torch.Tensor,
                 frame: CanonicalFrame) -> torch.Tensor:
    """Return world joints (B, T, 2, 22, 3) of normalised canonical x0 (B, T, 2, F)."""
    pos = guidance.channels.positions(x0)  # (B, T, 2, 22, 3)
    rot = torch.from_numpy(frame.rotation.astype(np.float32))  # (B, 3, 3)
    origin = torch.from_numpy(frame.origin_m.astype(np.float32))
    return torch.einsum('btpji,bik->btpjk', pos, rot) + origin[:, None, None, None, :]


def points_to_frame(points_w: torch.Tensor, frame: CanonicalFrame) -> torch.Tensor:
    """Map world 3-d points (B, M, T, J, 3) into each row's canonical frame."""
    rot = torch.from_numpy(frame.rotation.astype(np.float32))  # (B, 3, 3)
    origin = torch.from_numpy(frame.origin_m.astype(np.float32))
    return torch.einsum('bmtji,bki->bmtjk', points_w - origin[:, None, None, None, :], rot)


def joints_in_frames(joints_w: torch.Tensor, frame: CanonicalFrame,
                     candidates: torch.Tensor) -> torch.Tensor:
    """Return the ``candidates``' (G, K) joints (G, K, T, 22, 3) in each group's frame."""
    g, t = joints_w.shape[:2]
    flat = joints_w.permute(0, 2, 1, 3, 4).reshape((2 * g, t) + joints_w.shape[3:])
    return points_to_frame(flat[candidates.clamp_min(0)], frame)


def to_frame(points_w: torch.Tensor, frame: CanonicalFrame) -> torch.Tensor:
    """Map world x/z points (B, M, T, 2) into each row's canonical frame (rows = frames)."""
    r = torch.from_numpy(frame.rotation[:, [0, 2]][:, :, [0, 2]].astype(np.float32))  # (B,2,2)
    o = torch.from_numpy(frame.origin_m[:, [0, 2]].astype(np.float32))  # (B, 2)
    return torch.einsum('bmtj,bij->bmti', points_w - o[:, None, None, :], r)


def neighbours(hips_xz: np.ndarray, radius_m: float) -> torch.Tensor:
    """
    Return, per group, the characters that may enter its social term: (G, K) long, -1 pads.

    ``hips_xz`` (G, 2, 2): world pelvis x/z of each group's two characters at the clip start;
    character ``j`` of the flattened (2G) list is a candidate of group ``g`` when it is not
    one of g's own and within ``radius_m`` of one of them. The social term only counts
    characters within 2 sqrt(tau) of a hip, so with a radius of that plus what two dancers
    can close in one clip nothing is lost, and the term costs O(G K) instead of O(G^2)
    (docs/performance.md).
    """
    g = hips_xz.shape[0]
    pts = hips_xz.reshape(2 * g, 2)
    d2 = ((hips_xz[:, :, None, :] - pts[None, None]) ** 2).sum(-1).min(axis=1)  # (G, 2G)
    ok = d2 <= radius_m ** 2
    rows = np.arange(g)
    ok[rows, 2 * rows] = ok[rows, 2 * rows + 1] = False
    k = max(1, int(ok.sum(axis=1).max()))
    # Each row's candidates in ascending order, then -1 pads (a stable sort puts True first).
    order = np.argsort(~ok, axis=1, kind='stable')[:, :k]
    out = np.where(np.take_along_axis(ok, order, axis=1), order, -1).astype(np.int64)
    return torch.from_numpy(out)


def others_in_frames(hips_w: torch.Tensor, frame: CanonicalFrame,
                     candidates: Optional[torch.Tensor] = None
                     ) -> Tuple[torch.Tensor, torch.Tensor]:
    """
    Return other characters' hips in each group's canonical frame, and a validity mask.

    ``hips_w`` (G, T, 2, 2) world pelvis x/z of all groups. Without ``candidates``: every
    character, (G, 2G, T, 2), and a (G, 2G) mask that excludes each row's own two; with
    ``candidates`` (G, K) from :func:`neighbours`: those, (G, K, T, 2), pads invalid.
    """
    g, t = hips_w.shape[:2]
    flat = hips_w.permute(0, 2, 1, 3).reshape(2 * g, t, 2)
    if candidates is not None:
        others = to_frame(flat[candidates.clamp_min(0)], frame)
        return others, candidates >= 0
    others = to_frame(flat[None].expand(g, -1, -1, -1), frame)
    valid = torch.ones(g, 2 * g, dtype=torch.bool)
    rows = torch.arange(g)
    valid[rows, 2 * rows] = False
    valid[rows, 2 * rows + 1] = False
    return others, valid
