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
Planner observations and rewards: motion-type agnostic functions of a 4-character cluster.

Observation (the seed's state s = M_{i,j,i',j'}, the cluster's recent clip), from pelvis
trajectories and headings only — no joint detail — so that the planner does not depend on
the kind of motion (the seed's transfer argument):

* the cluster frame: origin at the four pelvises' centroid on the last frame, x axis towards
  member 0, so the features are invariant to where the cluster is and how it is turned;
* per member and per sampled frame (``obs_frames`` evenly over the last clip): pelvis x/z in
  the cluster frame (m), pelvis x/z velocity (m/s / 2), heading as (cos, sin) in that frame;
* the six pairwise pelvis distances on the last frame (m / 2);
* the current pairing and the last ``memory`` decisions of this cluster, one-hot (3 each;
  all-zero for unknown), and which of the three pairings would be novel now (3 flags).

Reward (the seed's r = r_smooth + r_div): ``r_smooth = exp(-|acc_t - acc_{t+1}|^2 / s^2)``
with acc_t / acc_{t+1} the mean joint accelerations (m/s^2) over the five frames before /
after the clip boundary, squared difference averaged over joints and the four characters,
``s = smooth_scale_ms2``; ``r_div = 1`` when the chosen pairing is *novel*: not among the
last ``memory`` decisions of this cluster (keeping the current pairing is therefore never
novel).
"""

from typing import Sequence

import numpy as np

OBS_FRAMES = 8
MEMORY = 1
SMOOTH_HALF_WINDOW = 5


def observation_size(obs_frames: int = OBS_FRAMES, memory: int = MEMORY) -> int:
    """Return the length of an observation vector."""
    return 4 * obs_frames * 6 + 6 + 3 * (1 + memory) + 3


def cluster_observation(pelvis_xz: np.ndarray, heading: np.ndarray, fps: float,
                        current_pairing: int, recent_decisions: Sequence[int],
                        obs_frames: int = OBS_FRAMES, memory: int = MEMORY) -> np.ndarray:
    """
    Build one observation (float32) of a cluster.

    ``pelvis_xz`` (4, F, 2) pelvis x/z of the members (canonical member order) over the
    last clip, ``heading`` (4, F) their headings (rad, 0 = +Z, positive towards +X).
    """
    xz = np.asarray(pelvis_xz, dtype=np.float64)
    hd = np.asarray(heading, dtype=np.float64)
    if xz.shape[0] != 4 or xz.shape[-1] != 2 or hd.shape != xz.shape[:2] or xz.shape[1] < 2:
        raise ValueError(f'need pelvis (4, F>=2, 2) and heading (4, F), got {xz.shape}, '
                         f'{hd.shape}')
    centre = xz[:, -1].mean(0)
    ref = xz[0, -1] - centre
    ang = np.arctan2(ref[1], ref[0]) if np.linalg.norm(ref) > 1e-6 else 0.0
    c, s = np.cos(-ang), np.sin(-ang)
    rot = np.array([[c, -s], [s, c]])  # turns member 0 onto +x
    local = (xz - centre) @ rot.T
    vel = np.gradient(local, axis=1) * fps
    # Heading as a direction in the x/z plane: (sin h, cos h) in world x/z, then rotated.
    direc = np.stack([np.sin(hd), np.cos(hd)], axis=-1) @ rot.T
    idx = np.linspace(0, xz.shape[1] - 1, obs_frames).round().astype(int)
    per = np.concatenate([local[:, idx], vel[:, idx] / 2.0, direc[:, idx]], axis=-1)
    last = xz[:, -1]
    dist = [np.linalg.norm(last[i] - last[j]) / 2.0 for i in range(4) for j in range(i + 1, 4)]
    onehots = [_onehot(current_pairing)]
    hist = list(recent_decisions)[-memory:]
    hist = [-1] * (memory - len(hist)) + hist
    onehots += [_onehot(d) for d in hist]
    novel = [1.0 if is_novel(a, recent_decisions, memory) else 0.0 for a in range(3)]
    return np.concatenate([per.ravel(), dist, np.concatenate(onehots),
                           novel]).astype(np.float32)


def _onehot(i: int) -> np.ndarray:
    v = np.zeros(3)
    if i in (0, 1, 2):
        v[i] = 1.0
    return v


def is_novel(action: int, recent_decisions: Sequence[int], memory: int = MEMORY) -> bool:
    """Return whether a pairing is novel: not among the last ``memory`` decisions."""
    return int(action) not in list(recent_decisions)[-memory:]


def transition_acceleration_change(positions: np.ndarray, boundary: int, fps: float,
                                   half_window: int = SMOOTH_HALF_WINDOW) -> float:
    """
    Return |acc_t - acc_{t+1}|^2 around a clip boundary, averaged over joints and characters.

    ``positions`` (C, T, 22, 3) world positions; acc_t and acc_{t+1} are the mean joint
    accelerations (m/s^2) over ``half_window`` frames before and after ``boundary``.
    """
    p = np.asarray(positions, dtype=np.float64)
    lo, hi = boundary - half_window - 1, boundary + half_window + 1
    if lo < 0 or hi > p.shape[1]:
        raise ValueError(f'boundary {boundary} needs {half_window + 1} frames on each side')
    acc = (p[:, lo + 2:hi] - 2.0 * p[:, lo + 1:hi - 1] + p[:, lo:hi - 2]) * fps ** 2
    before = acc[:, :half_window].mean(axis=1)
    after = acc[:, half_window:].mean(axis=1)
    return float(np.mean(np.sum((before - after) ** 2, axis=-1)))


def smooth_reward(acc_change: float, scale_ms2: float) -> float:
    """Return r_smooth = exp(-acc_change / scale^2)."""
    return float(np.exp(-acc_change / scale_ms2 ** 2))
