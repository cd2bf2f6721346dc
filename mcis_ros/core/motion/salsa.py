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
Build the processed CMU salsa set (subjects 60 lead + 61 follow, takes 01..15).

Steps per take: parse both ASF/AMC files, retarget to the 22-joint skeleton, resample
60 -> 30 fps (every second frame), trim the apart phases at the start and end, put each
person's floor at y = 0, and keep the pair in the shared capture frame.

Trimming rule: frames whose pelvis x/z distance is at most ``TRIM_DISTANCE_M`` count as
"together"; gaps of "apart" shorter than ``TRIM_GAP_S`` inside are ignored; the longest
together-run is kept, less ``TRIM_MARGIN_S`` at each end (the approach and the release).
Floor: per person and take, the 1st percentile over frames of the lowest joint's height is
subtracted (robust to single-frame glitches; InterGen instead floors each window).
"""

from pathlib import Path
from typing import Callable, Iterable, Optional, Tuple

from mcis_ros.core.motion import cmu
from mcis_ros.core.motion.dataset import MotionSet, Take
from mcis_ros.core.motion.kinematics import forward_kinematics
import numpy as np

DATA_VERSION = 'cmu-salsa-v1'
SOURCE_FPS = 60.0
TARGET_FPS = 30.0
TRIM_DISTANCE_M = 1.5
TRIM_GAP_S = 0.5
TRIM_MARGIN_S = 0.5
FLOOR_PERCENTILE = 1.0
TAKES = tuple(range(1, 16))
LEAD, FOLLOW = '60', '61'


def take_name(number: int) -> str:
    """Name of a salsa take in the processed set, e.g. ``60_01+61_01``."""
    return f'{LEAD}_{number:02d}+{FOLLOW}_{number:02d}'


def together_range(distance_m: np.ndarray, fps: float) -> Tuple[int, int]:
    """[start, stop) of the frames kept by the trimming rule in the module docstring."""
    together = distance_m <= TRIM_DISTANCE_M
    gap = int(round(TRIM_GAP_S * fps))
    # Close short apart-gaps that have together-frames on both sides.
    idx = np.flatnonzero(together)
    if idx.size == 0:
        return 0, 0
    filled = together.copy()
    jumps = np.flatnonzero(np.diff(idx) > 1)
    for j in jumps:
        a, b = idx[j], idx[j + 1]
        if b - a - 1 <= gap:
            filled[a:b] = True
    # Longest run of True.
    padded = np.concatenate([[False], filled, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    runs = edges.reshape(-1, 2)
    best = runs[np.argmax(runs[:, 1] - runs[:, 0])]
    margin = int(round(TRIM_MARGIN_S * fps))
    start, stop = int(best[0]) + margin, int(best[1]) - margin
    return (start, stop) if stop > start else (0, 0)


def _floored(motion: cmu.RetargetedMotion) -> cmu.RetargetedMotion:
    pos = motion.positions
    floor = np.percentile(pos[..., 1].min(axis=-1), FLOOR_PERCENTILE)
    root = motion.root_pos.copy()
    root[:, 1] -= floor
    return cmu.RetargetedMotion(motion.skeleton, root, motion.local_rot,
                                motion.cmu_joints - np.array([0.0, floor, 0.0]), motion.fps)


def load_pair(source: Path, number: int) -> Take:
    """Read, retarget, resample, floor and trim one salsa take."""
    factor = int(round(SOURCE_FPS / TARGET_FPS))
    people = []
    for subject in (LEAD, FOLLOW):
        m = cmu.load_take(source / f'{subject}.asf', source / f'{subject}_{number:02d}.amc',
                          fps=SOURCE_FPS, name=f'cmu{subject}')
        people.append(_floored(cmu.resample(m, factor)))
    lead, follow = people
    if lead.root_pos.shape[0] != follow.root_pos.shape[0]:
        raise ValueError(f'take {number:02d}: partners have different frame counts')
    dist = np.linalg.norm((lead.root_pos - follow.root_pos)[:, [0, 2]], axis=-1)
    start, stop = together_range(dist, TARGET_FPS)
    if stop - start < TARGET_FPS:
        raise ValueError(f'take {number:02d}: less than a second of the pair together')
    pos = np.stack([forward_kinematics(p.skeleton, p.root_pos[start:stop],
                                       p.local_rot[start:stop]) for p in people])
    rot = np.stack([p.local_rot[start:stop] for p in people])
    return Take(take_name(number), pos, rot, [lead.skeleton, follow.skeleton],
                (start * factor, (stop - 1) * factor))


def build(source, takes: Iterable[int] = TAKES,
          progress: Optional[Callable[[str], None]] = None) -> MotionSet:
    """Build the processed salsa set from a folder of CMU files (60.asf, 60_01.amc, ...)."""
    source = Path(source)
    missing = [f for f in (f'{LEAD}.asf', f'{FOLLOW}.asf') if not (source / f).is_file()]
    if missing:
        raise FileNotFoundError(f'{source}: missing {", ".join(missing)}')
    out = []
    for n in takes:
        take = load_pair(source, n)
        if progress:
            progress(f'{take.name}: {take.num_frames} frames kept')
        out.append(take)
    return MotionSet(out, TARGET_FPS, DATA_VERSION)
