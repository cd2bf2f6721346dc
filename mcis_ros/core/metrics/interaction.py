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
Between-character metrics: hip distance (HD), penetration rate, partner distance.

Multi-character positions are ``(C, T, J, 3)`` (a ``MotionSequence``'s layout), pairs are
``(..., T, 2, J, 3)`` (the two-person model's layout); metres, Y up. The hip is the pelvis
joint (``skeleton.PELVIS``). Per-clip sequence fields (``partners``, ``active``; (K, C))
become per-frame (C, T) with :func:`per_frame`.
"""

from typing import Optional, Tuple

from mcis_ros.core.motion.skeleton import PELVIS
import numpy as np

# Pelvis distance (m) below which two characters count as interpenetrating.
PENETRATION_THRESHOLD_M = 0.3


def _characters(positions) -> np.ndarray:
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 4 or pos.shape[-1] != 3:
        raise ValueError(f'positions must be (C, T, J, 3), got {pos.shape}')
    if pos.shape[0] < 2:
        raise ValueError('need at least two characters')
    return pos


def _pair(positions_pair) -> np.ndarray:
    pos = np.asarray(positions_pair, dtype=np.float64)
    if pos.ndim < 4 or pos.shape[-3] != 2 or pos.shape[-1] != 3:
        raise ValueError(f'pair positions must be (..., T, 2, J, 3), got {pos.shape}')
    return pos


def _frame_mask(mask, c: int, t: int, name: str) -> np.ndarray:
    if mask is None:
        return np.ones((c, t), dtype=bool)
    m = np.asarray(mask)
    if m.shape == (c,):
        m = np.broadcast_to(m[:, None], (c, t))
    if m.shape != (c, t):
        raise ValueError(f'{name} must be (C={c},) or (C={c}, T={t}), got {m.shape}')
    return m


def per_frame(clip_values: np.ndarray, clip_starts: np.ndarray, num_frames: int) -> np.ndarray:
    """Expand per-clip values (K, C) to per-frame (C, T) using clip start frames (K,)."""
    vals = np.asarray(clip_values)
    starts = np.asarray(clip_starts, dtype=np.int64)
    if vals.ndim != 2 or vals.shape[0] != starts.shape[0]:
        raise ValueError(f'clip values must be (K={starts.shape[0]}, C), got {vals.shape}')
    clip = np.searchsorted(starts, np.arange(int(num_frames)), side='right') - 1  # (T,)
    if np.any(clip < 0):
        raise ValueError('clip_starts must begin at frame 0')
    return vals[clip].T


def groups_from_partners(partners: np.ndarray) -> np.ndarray:
    """Return group ids (same shape) from partner indices: min(i, partner), -1 if none."""
    part = np.asarray(partners, dtype=np.int64)
    own = np.broadcast_to(np.arange(part.shape[-1]), part.shape)
    return np.where(part >= 0, np.minimum(own, part), -1)


def pairwise_hip_distances(positions: np.ndarray, active: Optional[np.ndarray] = None,
                           squared: bool = True) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return per-frame pelvis distances (T, P) of every pair i < j, and the pairs (P, 2).

    From positions (C, T, J, 3); squared (m^2, the HD summand) by default, else metres.
    ``active`` (C,) or (C, T) bool: a pair with an inactive member at a frame is NaN. The
    HD density figure of the seed paper pools these per-(frame, pair) squared values over
    frames and pairs (our reading: its two modes, partners close and non-partners apart,
    only show per pair); :func:`hip_distance_per_frame` gives the per-frame averages.
    """
    pos = _characters(positions)
    c, t = pos.shape[:2]
    act = _frame_mask(active, c, t, 'active')
    i, j = np.triu_indices(c, 1)
    hip = pos[:, :, PELVIS]  # (C, T, 3)
    d2 = np.sum((hip[i] - hip[j]) ** 2, axis=-1)  # (P, T)
    vals = d2 if squared else np.sqrt(d2)
    vals = np.where(act[i] & act[j], vals, np.nan)
    return vals.T, np.stack([i, j], axis=1)


def hip_distance_per_frame(positions: np.ndarray,
                           active: Optional[np.ndarray] = None) -> np.ndarray:
    """Return per-frame HD (T,) in m^2: mean squared pelvis distance over active pairs i<j."""
    vals, _ = pairwise_hip_distances(positions, active)
    ok = np.isfinite(vals)
    n = ok.sum(axis=1)
    total = np.where(ok, vals, 0.0).sum(axis=1)
    return np.where(n > 0, total / np.maximum(n, 1), np.nan)


def hip_distance(positions: np.ndarray, active: Optional[np.ndarray] = None) -> float:
    """
    Return the seed paper's hip distance HD (m^2) of positions (C, T, J, 3).

    HD = 2 / (N (N-1) F) sum_f sum_{i<j} ||h_i^f - h_j^f||^2 (Experiments, HD equation):
    the mean over frames and unordered pairs of the *squared* pelvis distance, reading the
    paper's sum over i, j as over pairs i < j, since 2 / (N (N-1)) is one over their
    number. With ``active`` ((C,) or (C, T) bool) the mean runs over the (frame, pair)
    entries whose two members are active, which equals the formula when all are. NaN if
    there are none.
    """
    vals, _ = pairwise_hip_distances(positions, active)
    ok = np.isfinite(vals)
    return float(vals[ok].mean()) if ok.any() else float('nan')


def penetration_rate(positions: np.ndarray, groups: np.ndarray,
                     threshold_m: float = PENETRATION_THRESHOLD_M,
                     active: Optional[np.ndarray] = None, horizontal: bool = False) -> float:
    """
    Return the fraction of (frame, pair in different groups) with pelvises < threshold_m.

    From positions (C, T, J, 3) and ``groups`` (C,) or (C, T) ints, e.g.
    ``per_frame(groups_from_partners(seq.partners), seq.clip_starts, T)``. A pair i < j
    counts at a frame when both are active and their groups differ; a negative group means
    ungrouped (different from everyone). Distance is the 3-D pelvis distance (x/z only with
    ``horizontal``). Partners are not counted: they may dance close. NaN if no entry counts.
    """
    pos = _characters(positions)
    c, t = pos.shape[:2]
    grp = _frame_mask(groups, c, t, 'groups').astype(np.int64)
    act = _frame_mask(active, c, t, 'active').astype(bool)
    i, j = np.triu_indices(c, 1)
    hip = pos[:, :, PELVIS]
    if horizontal:
        hip = hip[..., [0, 2]]
    dist = np.linalg.norm(hip[i] - hip[j], axis=-1)  # (P, T)
    counted = act[i] & act[j] & ((grp[i] != grp[j]) | (grp[i] < 0) | (grp[j] < 0))
    n = int(counted.sum())
    return float(np.sum(counted & (dist < threshold_m)) / n) if n else float('nan')


def pair_penetration_rate(positions_pair: np.ndarray,
                          threshold_m: float = PENETRATION_THRESHOLD_M) -> float:
    """Return the fraction of frames of pairs (..., T, 2, J, 3) with pelvises < threshold_m."""
    pos = _pair(positions_pair)
    dist = np.linalg.norm(pos[..., 0, PELVIS, :] - pos[..., 1, PELVIS, :], axis=-1)
    return float(np.mean(dist < threshold_m))


def partner_distances(positions_pair: np.ndarray) -> np.ndarray:
    """Return per-frame horizontal (x/z) pelvis distances (..., T) of pairs (..., T, 2, J, 3)."""
    pos = _pair(positions_pair)
    d = pos[..., 0, PELVIS, :] - pos[..., 1, PELVIS, :]
    return np.hypot(d[..., 0], d[..., 2])


def partner_distance(positions_pair: np.ndarray) -> float:
    """Return the mean horizontal (x/z) pelvis distance (m) of pairs (..., T, 2, J, 3)."""
    return float(np.mean(partner_distances(positions_pair)))
