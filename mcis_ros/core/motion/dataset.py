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
The processed two-person motion set: file format, splits, windows and normaliser stats.

File format (``.npz``, no pickles; ``format_version`` 1):

==================  ==================  ==================================================
key                 shape / dtype       meaning
==================  ==================  ==================================================
format_version      () int              1
data_version        () str              e.g. ``cmu-salsa-v1``
fps                 () float            frames per second (30)
trial_names         (N,) str            take names, e.g. ``60_01+61_01``
trial_lengths       (N,) int            frames per take
trial_source        (N, 2) int          first/last frame kept, in source frames
subject_names       (S,) str            one per skeleton
skeleton_offsets    (S, 22, 3) float32  rest offsets (m)
skeleton_hinges     (S, 4, 3) float32   knee/elbow hinge axes
person_subject      (N, 2) int          skeleton index of person A / B of each take
root_pos            (F, 2, 3) float32   pelvis positions, all takes concatenated (m, Y up)
local_rot           (F, 2, 22, 4) f16   local joint rotations as (w, x, y, z) quaternions
==================  ==================  ==================================================

Positions are not stored: they are FK of the skeleton and the rotations, so every position
in the set is consistent with one rigid skeleton per subject.
"""

from dataclasses import dataclass, field
import json
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from mcis_ros.core.motion.kinematics import forward_kinematics
from mcis_ros.core.motion.representation import (
    FEATURE_DIM, mirror_positions, mirror_rotations, Normalizer, pair_features)
from mcis_ros.core.motion.rotations import matrix_to_quat, quat_to_matrix
from mcis_ros.core.motion.skeleton import NUM_JOINTS, Skeleton
import numpy as np

FORMAT_VERSION = 1


class DatasetError(ValueError):
    """Raised for a missing, unreadable or inconsistent processed data file."""


@dataclass
class Take:
    """One two-person take: world positions and local rotations of both persons."""

    name: str
    positions: np.ndarray  # (2, T, 22, 3)
    local_rot: np.ndarray  # (2, T, 22, 3, 3)
    skeletons: Sequence[Skeleton]  # two
    source_frames: Sequence[int] = (0, 0)

    @property
    def num_frames(self) -> int:
        """Return the number of frames."""
        return int(self.positions.shape[1])


@dataclass
class MotionSet:
    """A list of two-person takes at one frame rate."""

    takes: List[Take]
    fps: float
    data_version: str = 'unknown'
    meta: Dict[str, object] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        """Return frames per person over all takes."""
        return sum(t.num_frames for t in self.takes)

    def subset(self, names: Sequence[str]) -> 'MotionSet':
        """Return the takes with the given names, in that order; unknown names are an error."""
        by_name = {t.name: t for t in self.takes}
        missing = [n for n in names if n not in by_name]
        if missing:
            raise DatasetError(f'takes not in the data set: {", ".join(missing)}')
        return MotionSet([by_name[n] for n in names], self.fps, self.data_version, self.meta)

    def stats(self) -> Dict[str, object]:
        """Return summary numbers (pairs, frames, fps, feature_dim, seconds)."""
        return {'pairs': len(self.takes), 'frames': self.num_frames, 'fps': self.fps,
                'feature_dim': FEATURE_DIM, 'seconds': round(self.num_frames / self.fps, 2),
                'data_version': self.data_version}


def save_motion_set(motion_set: MotionSet, path) -> None:
    """Write the compact file described in the module docstring."""
    skeletons: List[Skeleton] = []
    subject_of: Dict[str, int] = {}
    person_subject = []
    for take in motion_set.takes:
        row = []
        for sk in take.skeletons:
            if sk.name not in subject_of:
                subject_of[sk.name] = len(skeletons)
                skeletons.append(sk)
            row.append(subject_of[sk.name])
        person_subject.append(row)
    root = np.concatenate([t.positions[:, :, 0].transpose(1, 0, 2) for t in motion_set.takes])
    quats = np.concatenate([matrix_to_quat(t.local_rot).transpose(1, 0, 2, 3)
                            for t in motion_set.takes])
    np.savez_compressed(
        path,
        format_version=np.int64(FORMAT_VERSION),
        data_version=np.str_(motion_set.data_version),
        fps=np.float64(motion_set.fps),
        trial_names=np.array([t.name for t in motion_set.takes]),
        trial_lengths=np.array([t.num_frames for t in motion_set.takes], dtype=np.int64),
        trial_source=np.array([list(t.source_frames) for t in motion_set.takes],
                              dtype=np.int64),
        subject_names=np.array([s.name for s in skeletons]),
        skeleton_offsets=np.stack([s.offsets_m for s in skeletons]).astype(np.float32),
        skeleton_hinges=np.stack([s.hinge_axes for s in skeletons]).astype(np.float32),
        person_subject=np.array(person_subject, dtype=np.int64),
        root_pos=root.astype(np.float32),
        local_rot=quats.astype(np.float16),
    )


def load_motion_set(path) -> MotionSet:
    """Read a processed set; raises DatasetError with the reason if the file is not one."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError, EOFError) as exc:
        raise DatasetError(f'{path}: not a readable processed motion file ({exc})') from exc
    need = ('format_version', 'fps', 'trial_names', 'trial_lengths', 'skeleton_offsets',
            'person_subject', 'root_pos', 'local_rot', 'subject_names')
    missing = [k for k in need if k not in data]
    if missing:
        raise DatasetError(f'{path}: missing keys {", ".join(missing)}')
    if int(data['format_version']) != FORMAT_VERSION:
        raise DatasetError(f'{path}: format version {int(data["format_version"])}, '
                           f'this code reads {FORMAT_VERSION}')
    lengths = data['trial_lengths']
    total = int(lengths.sum())
    if data['root_pos'].shape != (total, 2, 3) or data['local_rot'].shape != (
            total, 2, NUM_JOINTS, 4):
        raise DatasetError(f'{path}: array shapes do not match trial_lengths')
    hinges = data.get('skeleton_hinges')
    skeletons = [Skeleton(data['skeleton_offsets'][i].astype(np.float64),
                          name=str(data['subject_names'][i]),
                          hinge_axes=None if hinges is None else hinges[i])
                 for i in range(len(data['subject_names']))]
    rot_all = quat_to_matrix(data['local_rot'].astype(np.float64))
    root_all = data['root_pos'].astype(np.float64)
    takes = []
    start = 0
    source = data.get('trial_source', np.zeros((len(lengths), 2), dtype=np.int64))
    for i, name in enumerate(data['trial_names']):
        stop = start + int(lengths[i])
        sks = [skeletons[int(s)] for s in data['person_subject'][i]]
        rot = rot_all[start:stop].transpose(1, 0, 2, 3, 4)
        pos = np.stack([forward_kinematics(sks[p], root_all[start:stop, p], rot[p])
                        for p in range(2)])
        takes.append(Take(str(name), pos, rot, sks, tuple(int(v) for v in source[i])))
        start = stop
    version = str(data['data_version']) if 'data_version' in data else 'unknown'
    return MotionSet(takes, float(data['fps']), version)


def load_split(path) -> Dict[str, List[str]]:
    """Read a split file: JSON with 'train', 'val' and 'test' lists of take names."""
    try:
        split = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise DatasetError(f'{path}: not a readable split file ({exc})') from exc
    for key in ('train', 'val', 'test'):
        if not isinstance(split.get(key), list):
            raise DatasetError(f'{path}: split file needs a list under {key!r}')
    overlap = set(split['train']) & (set(split['val']) | set(split['test']))
    if overlap or set(split['val']) & set(split['test']):
        raise DatasetError(f'{path}: split lists overlap')
    return split


class WindowSampler:
    """
    Random pair windows with InterGen's augmentations: mirroring and person-order swap.

    ``window`` is the number of *feature* frames; each window reads ``window + 1`` poses.
    """

    def __init__(self, motion_set: MotionSet, window: int, mirror: bool = True,
                 swap: bool = True, seed: Optional[int] = None):
        if window < 1:
            raise ValueError('window must be at least one frame')
        self.window = window
        self.swap = swap
        pos, rot, starts = [], [], []
        offset = 0
        variants = [False, True] if mirror else [False]
        self.num_variants = len(variants)  # the mirrored starts are the second equal part
        for mirrored in variants:
            for take in motion_set.takes:
                if take.num_frames < window + 1:
                    continue
                p, r = take.positions, take.local_rot
                if mirrored:
                    p, r = mirror_positions(p), mirror_rotations(r)
                pos.append(p)
                rot.append(r)
                starts.append(offset + np.arange(take.num_frames - window))
                offset += take.num_frames
        if not pos:
            raise DatasetError(f'no take is longer than the window ({window + 1} frames)')
        self.positions = np.concatenate(pos, axis=1)  # (2, F, 22, 3)
        self.local_rot = np.concatenate(rot, axis=1)  # (2, F, 22, 3, 3)
        self.starts = np.concatenate(starts)
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        """Return the number of distinct window starts (mirrors included)."""
        return int(self.starts.size)

    def windows(self, starts: np.ndarray, swap: np.ndarray) -> np.ndarray:
        """Build features (B, window, 2, 262) for given start indices and swap flags."""
        idx = starts[:, None] + np.arange(self.window + 1)[None, :]  # (B, W+1)
        a = np.where(swap, 1, 0)
        b = 1 - a
        pos_a = self.positions[a[:, None], idx]  # (B, W+1, 22, 3)
        pos_b = self.positions[b[:, None], idx]
        rot_a = self.local_rot[a[:, None], idx]
        rot_b = self.local_rot[b[:, None], idx]
        feats, _ = pair_features(pos_a, rot_a, pos_b, rot_b)
        return feats.astype(np.float32)

    def sample(self, batch: int) -> np.ndarray:
        """Draw a random batch of features (B, window, 2, 262)."""
        starts = self.starts[self.rng.integers(0, self.starts.size, size=batch)]
        swap = self.rng.random(batch) < 0.5 if self.swap else np.zeros(batch, dtype=bool)
        return self.windows(starts, swap)

    def all_windows(self, stride: int, batch: int = 256):
        """Iterate over every ``stride``-th window, both person orders, in batches."""
        # Stride each variant on its own so that the mirrored copies are the same windows.
        chosen = np.concatenate([s[::stride] for s in np.split(self.starts, self.num_variants)])
        orders = [False, True] if self.swap else [False]
        for swap in orders:
            for i in range(0, chosen.size, batch):
                s = chosen[i:i + batch]
                yield self.windows(s, np.full(s.size, swap))


def compute_normalizer(sampler: WindowSampler, stride: int = 4,
                       min_std: float = 1e-3) -> Normalizer:
    """Compute mean/std over windows of the sampler's set (mirrors, both orders pooled)."""
    total = np.zeros(FEATURE_DIM)
    total_sq = np.zeros(FEATURE_DIM)
    count = 0
    for feats in sampler.all_windows(stride):
        flat = feats.reshape(-1, FEATURE_DIM).astype(np.float64)
        total += flat.sum(0)
        total_sq += (flat ** 2).sum(0)
        count += flat.shape[0]
    mean = total / count
    std = np.sqrt(np.maximum(total_sq / count - mean ** 2, 0.0))
    return Normalizer(mean.astype(np.float32), np.maximum(std, min_std).astype(np.float32))
