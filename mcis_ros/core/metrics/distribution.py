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
Distribution distances: the Fréchet distance and a hand-made kinematic feature set.

The Fréchet distance between Gaussians fitted to two feature sets is the formula of FID
(Heusel et al., 2017) as FlowMDM and InterGen compute it (``calculate_frechet_distance``):
``||mu_a - mu_b||^2 + tr(S_a + S_b - 2 (S_a S_b)^(1/2))``, sample covariances with N - 1.
Here the trace of the square root is taken from the eigenvalues of the symmetric PSD matrix
``S_a^(1/2) S_b S_a^(1/2)``, which has the eigenvalues of ``S_a S_b``: numpy only, no
complex round-off, exact for singular covariances (fewer samples than dimensions).

Without a learned motion encoder for our data (InterGen's evaluator is trained on
InterHuman text), :func:`kinematic_features` describes a two-person window by 22
interpretable statistics that hold for any motion type (no salsa-specific terms),
invariant to world translation, yaw, mirroring and the order of the two persons.
"""

from typing import Tuple

from mcis_ros.core.motion.representation import facing_direction, foot_contacts, heading_of
from mcis_ros.core.motion.skeleton import PELVIS
import numpy as np

# Body parts for the joint-speed features (22-joint skeleton indices).
SPEED_PARTS = (
    ('legs', (1, 2, 4, 5, 7, 8, 10, 11)),
    ('spine', (3, 6, 9, 12, 15)),
    ('arms', (13, 14, 16, 17, 18, 19, 20, 21)),
)
WRISTS = (20, 21)

# Per-person features, each averaged over the two persons of the window.
PERSON_FEATURES = (
    'root_speed_mean', 'root_speed_std',
    'legs_speed_mean', 'legs_speed_std', 'spine_speed_mean', 'spine_speed_std',
    'arms_speed_mean', 'arms_speed_std',
    'pelvis_height_mean', 'pelvis_height_std',
    'yaw_rate_mean', 'foot_contact_ratio', 'wrist_height_rel_mean',
    'facing_partner_cos_mean', 'facing_partner_cos_std',
    'hand_partner_dist_mean', 'hand_partner_dist_std',
)
# Features of the pair as a whole.
PAIR_FEATURES = (
    'partner_dist_mean', 'partner_dist_std', 'relative_facing_cos_mean',
    'relative_facing_cos_std', 'approach_speed_mean',
)
KINEMATIC_FEATURE_NAMES = PERSON_FEATURES + PAIR_FEATURES


def sqrtm_psd(matrix: np.ndarray) -> np.ndarray:
    """Return the PSD square root (D, D) of a symmetric matrix, negative eigenvalues taken as 0."""
    m = np.asarray(matrix, dtype=np.float64)
    m = 0.5 * (m + m.T)
    vals, vecs = np.linalg.eigh(m)
    return (vecs * np.sqrt(np.clip(vals, 0.0, None))) @ vecs.T


def trace_sqrt_product(cov_a: np.ndarray, cov_b: np.ndarray) -> float:
    """Return tr((S_a S_b)^(1/2)) of two PSD (D, D) matrices, via eig(S_a^(1/2) S_b S_a^(1/2))."""
    root = sqrtm_psd(cov_a)
    inner = root @ np.asarray(cov_b, dtype=np.float64) @ root
    vals = np.linalg.eigvalsh(0.5 * (inner + inner.T))
    return float(np.sum(np.sqrt(np.clip(vals, 0.0, None))))


def gaussian_frechet_distance(mu_a: np.ndarray, cov_a: np.ndarray, mu_b: np.ndarray,
                              cov_b: np.ndarray) -> float:
    """Return the squared Fréchet (2-Wasserstein) distance of N(mu_a, cov_a) and N(mu_b, cov_b)."""
    mu_a, mu_b = np.atleast_1d(mu_a).astype(np.float64), np.atleast_1d(mu_b).astype(np.float64)
    cov_a, cov_b = np.atleast_2d(cov_a), np.atleast_2d(cov_b)
    if mu_a.shape != mu_b.shape or cov_a.shape != cov_b.shape or \
            cov_a.shape != (mu_a.size, mu_a.size):
        raise ValueError('means and covariances of the two Gaussians must match in size')
    diff = mu_a - mu_b
    value = (diff @ diff + np.trace(cov_a) + np.trace(cov_b)
             - 2.0 * trace_sqrt_product(cov_a, cov_b))
    return float(max(value, 0.0))  # >= 0 exactly; only round-off goes below


def feature_statistics(features: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Return the mean (D,) and sample covariance (D, D) (N - 1) of features (N, D)."""
    f = np.asarray(features, dtype=np.float64)
    if f.ndim != 2 or f.shape[0] < 2:
        raise ValueError(f'features must be (N >= 2, D), got {f.shape}')
    return f.mean(axis=0), np.atleast_2d(np.cov(f, rowvar=False))


def frechet_distance(feats_a: np.ndarray, feats_b: np.ndarray) -> float:
    """Return the Fréchet distance of Gaussians fitted to features (N, D) and (M, D), as FID."""
    mu_a, cov_a = feature_statistics(feats_a)
    mu_b, cov_b = feature_statistics(feats_b)
    if mu_a.shape != mu_b.shape:
        raise ValueError(f'feature sizes differ: {mu_a.size} vs {mu_b.size}')
    return gaussian_frechet_distance(mu_a, cov_a, mu_b, cov_b)


def standardize(features: np.ndarray, reference: np.ndarray,
                min_std: float = 1e-6) -> np.ndarray:
    """Z-score features (N, D) with the per-feature mean and population std of reference (M, D)."""
    ref = np.asarray(reference, dtype=np.float64)
    std = np.maximum(ref.std(axis=0), min_std)
    return (np.asarray(features, dtype=np.float64) - ref.mean(axis=0)) / std


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-9)


def kinematic_features(windows: np.ndarray, fps: float) -> np.ndarray:
    """
    Return kinematic features (B, 22) of two-person windows (B, T, 2, 22, 3), T >= 2.

    Columns are ``KINEMATIC_FEATURE_NAMES``. Per person, then averaged over the two:
    root (pelvis x/z) speed mean/std (m/s); per body part (``SPEED_PARTS``) the per-frame
    mean joint speed, its mean/std over the window (m/s); pelvis height mean/std (m);
    mean |yaw rate| of the hip facing (rad/s); InterGen foot-contact ratio (height and
    velocity test, 4 foot joints); mean wrist height above the pelvis (m); cosine between
    the facing and the direction to the partner's pelvis, mean/std; distance from the
    nearer wrist to the partner's nearest joint, mean/std (m). Of the pair: pelvis x/z
    distance mean/std (m), cosine between the two facings mean/std, mean |rate of change|
    of the pelvis distance (m/s).
    """
    w = np.asarray(windows, dtype=np.float64)
    if w.ndim != 5 or w.shape[2:] != (2, 22, 3) or w.shape[1] < 2:
        raise ValueError(f'windows must be (B, T >= 2, 2, 22, 3), got {w.shape}')
    fps = float(fps)
    pos = np.swapaxes(w, 1, 2)  # (B, 2, T, 22, 3)
    other = pos[:, ::-1]
    step = np.diff(pos, axis=2)  # (B, 2, T-1, 22, 3)
    speed = np.linalg.norm(step, axis=-1) * fps  # (B, 2, T-1, 22)
    root_speed = np.hypot(step[..., PELVIS, 0], step[..., PELVIS, 2]) * fps  # (B, 2, T-1)
    cols = [root_speed.mean(-1), root_speed.std(-1)]
    for _, joints in SPEED_PARTS:
        part = speed[..., list(joints)].mean(-1)  # (B, 2, T-1)
        cols += [part.mean(-1), part.std(-1)]
    height = pos[..., PELVIS, 1]  # (B, 2, T)
    cols += [height.mean(-1), height.std(-1)]
    yaw = np.diff(heading_of(pos), axis=-1)
    yaw = np.abs((yaw + np.pi) % (2.0 * np.pi) - np.pi) * fps
    cols.append(yaw.mean(-1))
    cols.append(foot_contacts(pos).mean(axis=(-1, -2)))
    wrist = pos[..., list(WRISTS), 1].mean(-1) - height
    cols.append(wrist.mean(-1))
    facing = facing_direction(pos)  # (B, 2, T, 3)
    to_partner = (other[..., PELVIS, :] - pos[..., PELVIS, :]) * np.array([1.0, 0.0, 1.0])
    cos_partner = np.sum(facing * _unit(to_partner), axis=-1)  # (B, 2, T)
    cols += [cos_partner.mean(-1), cos_partner.std(-1)]
    hands = pos[..., list(WRISTS), :]  # (B, 2, T, 2, 3)
    gap = np.linalg.norm(hands[..., :, None, :] - other[..., None, :, :], axis=-1)
    hand_dist = gap.min(axis=(-1, -2))  # (B, 2, T)
    cols += [hand_dist.mean(-1), hand_dist.std(-1)]
    person = np.stack(cols, axis=-1).mean(axis=1)  # (B, 17)
    d = pos[:, 0, :, PELVIS] - pos[:, 1, :, PELVIS]  # (B, T, 3)
    dist = np.hypot(d[..., 0], d[..., 2])
    rel = np.sum(facing[:, 0] * facing[:, 1], axis=-1)  # (B, T)
    approach = np.abs(np.diff(dist, axis=-1)) * fps
    pair = np.stack([dist.mean(-1), dist.std(-1), rel.mean(-1), rel.std(-1),
                     approach.mean(-1)], axis=-1)
    return np.concatenate([person, pair], axis=-1)
