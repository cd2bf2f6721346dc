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
Per-character motion quality: jerk, transition smoothness, foot skating, bone lengths.

Positions are world joint positions in metres, Y up, with the joints on the second-to-last
axis and frames on the axis before it: ``(..., T, J, 3)``, J = 22 for our skeleton.

Jerk follows FlowMDM's ``calculate_jerk`` (Barquero et al., CVPR 2024,
``data_loaders/humanml/utils/metrics.py``): the third finite difference of the positions in
per-frame units (metres per frame cubed, *no* fps scaling), the L1 norm over x, y, z and the
maximum over joints. Transition smoothness (TS) is the seed paper's "peak jerk" around a
transition (Chang et al., SIGGRAPH 2025, Experiments, following FlowMDM).
"""

from typing import NamedTuple, Optional, Sequence

from mcis_ros.core.motion.skeleton import BONES, FOOT_HEIGHT_THRESHOLDS_M, FOOT_JOINTS
import numpy as np

# Half-width (frames) of the window around a transition used by transition_smoothness.
DEFAULT_TS_WINDOW = 5
# Frames each jerk value reads: jerk[i] uses positions i, i+1, i+2, i+3.
JERK_STENCIL = 4


def _positions(positions, min_frames: int = 1) -> np.ndarray:
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim < 3 or pos.shape[-1] != 3:
        raise ValueError(f'positions must be (..., T, J, 3), got {pos.shape}')
    if pos.shape[-3] < min_frames:
        raise ValueError(f'need at least {min_frames} frames, got {pos.shape[-3]}')
    return pos


def jerk(positions: np.ndarray) -> np.ndarray:
    """
    Return the per-frame jerk, shape (..., T-3), of positions (..., T, J, 3): m/frame^3.

    ``jerk[..., i] = max_j sum_xyz |p[i+3] - 3 p[i+2] + 3 p[i+1] - p[i]|``, i.e. FlowMDM's
    ``calculate_jerk``: the third finite difference (triple ``np.diff`` over frames) in
    per-frame units (multiply by fps^3 for m/s^3), L1 norm over x/y/z, maximum over joints.
    Value ``i`` reads frames ``i..i+3``. A cubic ``p(t) = a t^3 + ...`` gives ``6 |a|`` summed
    over axes; any linear or quadratic trajectory gives 0.
    """
    pos = _positions(positions, JERK_STENCIL)
    d3 = np.diff(pos, n=3, axis=-3)  # (..., T-3, J, 3)
    return np.abs(d3).sum(axis=-1).max(axis=-1)


class TransitionSmoothness(NamedTuple):
    """Peak jerk around each transition (m/frame^3) and FlowMDM's aligned jerk curve."""

    per_transition: np.ndarray  # (K,) peak of the character-mean jerk; NaN: no character
    mean: float                 # mean of the finite per_transition values (the reported TS)
    curve: np.ndarray           # (2 * window + 3,) mean over transitions per offset
    peak_of_mean: float         # max of curve: FlowMDM's PeakJerk (mean first, then max)


def transition_jerk_offsets(window: int = DEFAULT_TS_WINDOW) -> np.ndarray:
    """Return jerk-index offsets ``i - b`` (2*window+3,) whose stencil touches [b-w, b+w)."""
    # jerk[i] reads frames i..i+3; it touches [b - w, b + w - 1] iff i + 3 >= b - w and
    # i <= b + w - 1.
    return np.arange(-window - JERK_STENCIL + 1, window)


def transition_smoothness(positions: np.ndarray, boundaries: Sequence[int],
                          window: int = DEFAULT_TS_WINDOW,
                          characters: Optional[np.ndarray] = None,
                          jerk_values: Optional[np.ndarray] = None) -> TransitionSmoothness:
    """
    Compute TS, the peak jerk around transitions, for positions (C, T, J, 3).

    ``boundaries``: frames where a new clip starts (``clip_starts[1:]``), each in [1, T-1].
    For a boundary ``b`` the transition window is the frames ``[b - window, b + window)``
    (default 5: ten frames, five either side of the cut); the jerk values considered are
    those whose 4-frame stencil touches that window, ``jerk[i]`` for ``i`` in
    ``[b - window - 3, b + window - 1]`` clipped to the sequence (2 * window + 3 values).
    Per frame, the jerk (:func:`jerk`, max over joints) is averaged over the selected
    characters, and the transition's value is the maximum of that mean over the window.
    ``characters``: (K, C) or (C,) bool, which characters count at each transition (e.g.
    :func:`changed_partners`); default all. A transition with none selected is NaN.
    ``jerk_values``: :func:`jerk` of ``positions``, where the caller has it already (several
    selections of one sequence).
    ``mean`` averages the finite per-transition peaks (NaN if none). ``curve`` is the
    character-mean jerk aligned on ``b`` (offset order of :func:`transition_jerk_offsets`)
    and averaged over transitions, and ``peak_of_mean`` its maximum, as FlowMDM reports.
    """
    pos = _positions(positions, JERK_STENCIL)
    if pos.ndim != 4:
        raise ValueError(f'positions must be (C, T, J, 3), got {pos.shape}')
    if int(window) < 1:
        raise ValueError(f'window must be >= 1 frame, got {window}')
    c, t = pos.shape[:2]
    bounds = np.asarray(boundaries, dtype=np.int64).reshape(-1)
    if np.any((bounds < 1) | (bounds > t - 1)):
        raise ValueError(f'boundaries must lie in [1, {t - 1}], got {bounds.tolist()}')
    k = bounds.size
    if characters is None:
        sel = np.ones((k, c), dtype=bool)
    else:
        sel = np.asarray(characters, dtype=bool)
        sel = np.broadcast_to(sel, (k, c)) if sel.ndim == 1 else sel
        if sel.shape != (k, c):
            raise ValueError(f'characters must be (K={k}, C={c}) or (C,), got {sel.shape}')
    jk = jerk(pos) if jerk_values is None else np.asarray(jerk_values)  # (C, T-3)
    offsets = transition_jerk_offsets(int(window))
    curves = np.full((k, offsets.size), np.nan)
    for n, b in enumerate(bounds):
        if not sel[n].any():
            continue
        idx = b + offsets
        ok = (idx >= 0) & (idx < jk.shape[1])
        curves[n, ok] = jk[sel[n]][:, idx[ok]].mean(axis=0)
    per = np.array([np.max(row[np.isfinite(row)]) if np.isfinite(row).any() else np.nan
                    for row in curves])
    finite = np.isfinite(curves)
    count = finite.sum(axis=0)
    curve = np.where(count > 0, np.where(finite, curves, 0.0).sum(axis=0)
                     / np.maximum(count, 1), np.nan)
    return TransitionSmoothness(per, _nanmean(per), curve, _nanmax(curve))


def changed_partners(partners: np.ndarray, active: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Return (K-1, C) bool: characters whose partner changes at each clip start 1..K-1.

    From a sequence's ``partners`` (K, C); with ``active`` (K, C), only characters active in
    both clips count. Pairs with ``clip_starts[1:]`` as :func:`transition_smoothness` input.
    """
    part = np.asarray(partners)
    if part.ndim != 2:
        raise ValueError(f'partners must be (K, C), got {part.shape}')
    out = part[1:] != part[:-1]
    if active is not None:
        act = np.asarray(active, dtype=bool)
        if act.shape != part.shape:
            raise ValueError('active must have the shape of partners')
        out &= act[1:] & act[:-1]
    return out


def foot_skate(positions: np.ndarray, fps: float) -> float:
    """
    Return mean horizontal foot speed (m/s) in contact, from positions (..., T, 22, 3).

    For each step t -> t+1 and foot joint (``FOOT_JOINTS``: ankles and feet), the joint is
    in contact when its height (y, metres above the floor y = 0) at frame t is below
    InterGen's threshold (``FOOT_HEIGHT_THRESHOLDS_M``: 0.12 m ankles, 0.05 m feet); the
    value is the mean of ``fps * |(dx, dz)|`` over all contact steps (of all joints and
    leading dimensions pooled). Only height decides contact (InterGen's velocity test
    would exclude exactly the skating steps). NaN if nothing is ever in contact.
    """
    pos = _positions(positions, 2)
    if not fps > 0:
        raise ValueError(f'fps must be > 0, got {fps}')
    feet = pos[..., list(FOOT_JOINTS), :]  # (..., T, 4, 3)
    contact = feet[..., :-1, :, 1] < np.asarray(FOOT_HEIGHT_THRESHOLDS_M)  # (..., T-1, 4)
    step = feet[..., 1:, :, :] - feet[..., :-1, :, :]
    speed = np.hypot(step[..., 0], step[..., 2]) * float(fps)  # (..., T-1, 4)
    n = int(contact.sum())
    return float(speed[contact].sum() / n) if n else float('nan')


def bone_lengths(positions: np.ndarray) -> np.ndarray:
    """Return the lengths (..., T, 21), metres, of ``BONES`` in positions (..., T, 22, 3)."""
    pos = _positions(positions)
    parent = [p for p, _ in BONES]
    child = [c for _, c in BONES]
    return np.linalg.norm(pos[..., child, :] - pos[..., parent, :], axis=-1)


def bone_length_cv(positions: np.ndarray) -> float:
    """
    Return the mean over bones of each bone length's coefficient of variation over time.

    For positions (..., T, 22, 3): per bone (and leading index), population std over the T
    frames divided by the mean length; then the mean over the 21 bones and leading
    dimensions. Dimensionless; 0 for a rigid skeleton (e.g. forward kinematics).
    """
    lengths = bone_lengths(positions)  # (..., T, 21)
    mean = lengths.mean(axis=-2)
    std = lengths.std(axis=-2)
    cv = np.divide(std, mean, out=np.zeros_like(std), where=mean > 0)
    return float(cv.mean())


def _nanmean(values: np.ndarray) -> float:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float('nan')


def _nanmax(values: np.ndarray) -> float:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.max()) if v.size else float('nan')
