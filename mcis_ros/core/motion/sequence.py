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
Multi-character motion sequences on disk (``.npz``, no pickles): what tools exchange.

``mcis generate`` writes them, ``mcis render`` / ``mcis export`` / ``mcis eval`` read them,
and a processed data take converts to one. Keys (``format_version`` 1):

====================  =====================  =============================================
key                   shape / dtype          meaning
====================  =====================  =============================================
format                () str                 ``mcis-sequence``
format_version        () int                 1
fps                   () float               frames per second
positions             (C, T, 22, 3) float32  world joint positions, metres, Y up
character_ids         (C,) str               stable character names
virtual               (C,) bool              virtual (filler) characters
skeleton_offsets      (C, 22, 3) float32     rest offsets used for IK/export
clip_starts           (K,) int               first frame of each clip
partners              (K, C) int             partner index per clip (-1: none / inactive)
clusters              (K, C) int             4-cluster id per clip (-1: none)
active                (K, C) bool            character present during the clip
meta                  () str                 JSON: generator settings, seeds, ...
====================  =====================  =============================================

A sequence without clips (e.g. a data take) has K = 1 with everybody active from frame 0.
"""

from dataclasses import dataclass, field
import json
from pathlib import Path
from typing import Dict, Optional, Sequence as Seq

from mcis_ros.core.motion.skeleton import default_offsets_m, NUM_JOINTS
import numpy as np

FORMAT = 'mcis-sequence'
FORMAT_VERSION = 1


class SequenceError(ValueError):
    """A sequence file is missing, unreadable or inconsistent; the message says which."""


@dataclass
class MotionSequence:
    """Positions of C characters over T frames, with the grouping of each clip."""

    positions: np.ndarray            # (C, T, 22, 3)
    fps: float
    character_ids: Seq[str]
    virtual: np.ndarray = None       # (C,) bool
    skeleton_offsets: np.ndarray = None  # (C, 22, 3)
    clip_starts: np.ndarray = None   # (K,)
    partners: np.ndarray = None      # (K, C)
    clusters: np.ndarray = None      # (K, C)
    active: np.ndarray = None        # (K, C)
    meta: Dict[str, object] = field(default_factory=dict)

    def __post_init__(self):
        pos = np.asarray(self.positions, dtype=np.float32)
        if pos.ndim != 4 or pos.shape[2:] != (NUM_JOINTS, 3):
            raise SequenceError(f'positions must be (C, T, {NUM_JOINTS}, 3), got {pos.shape}')
        c = pos.shape[0]
        self.positions = pos
        self.character_ids = [str(i) for i in self.character_ids]
        if len(self.character_ids) != c or len(set(self.character_ids)) != c:
            raise SequenceError('character_ids must be C unique names')
        if not self.fps > 0:
            raise SequenceError(f'fps must be > 0, got {self.fps}')
        self.virtual = (np.zeros(c, bool) if self.virtual is None
                        else np.asarray(self.virtual, dtype=bool))
        if self.skeleton_offsets is None:
            self.skeleton_offsets = np.broadcast_to(default_offsets_m(), (c, NUM_JOINTS, 3))
        self.skeleton_offsets = np.asarray(self.skeleton_offsets, dtype=np.float32)
        if self.clip_starts is None:
            self.clip_starts = np.zeros(1, dtype=np.int64)
        self.clip_starts = np.asarray(self.clip_starts, dtype=np.int64)
        k = self.clip_starts.shape[0]
        self.partners = (np.full((k, c), -1, np.int64) if self.partners is None
                         else np.asarray(self.partners, dtype=np.int64))
        self.clusters = (np.full((k, c), -1, np.int64) if self.clusters is None
                         else np.asarray(self.clusters, dtype=np.int64))
        self.active = (np.ones((k, c), bool) if self.active is None
                       else np.asarray(self.active, dtype=bool))
        for name in ('partners', 'clusters', 'active'):
            if getattr(self, name).shape != (k, c):
                raise SequenceError(f'{name} must be (K={k}, C={c})')
        if self.virtual.shape != (c,) or self.skeleton_offsets.shape != (c, NUM_JOINTS, 3):
            raise SequenceError('virtual must be (C,) and skeleton_offsets (C, 22, 3)')
        if k and (self.clip_starts[0] != 0 or np.any(np.diff(self.clip_starts) <= 0)):
            raise SequenceError('clip_starts must start at 0 and increase')

    @property
    def num_characters(self) -> int:
        """Return the number of characters C."""
        return int(self.positions.shape[0])

    @property
    def num_frames(self) -> int:
        """Return the number of frames T."""
        return int(self.positions.shape[1])

    def clip_of_frame(self, frame: int) -> int:
        """Return the index of the clip that contains ``frame``."""
        return int(np.searchsorted(self.clip_starts, frame, side='right') - 1)

    def save(self, path) -> None:
        """Write the sequence as ``.npz``."""
        np.savez_compressed(
            path, format=np.str_(FORMAT), format_version=np.int64(FORMAT_VERSION),
            fps=np.float64(self.fps), positions=self.positions,
            character_ids=np.array(self.character_ids), virtual=self.virtual,
            skeleton_offsets=self.skeleton_offsets, clip_starts=self.clip_starts,
            partners=self.partners, clusters=self.clusters, active=self.active,
            meta=np.str_(json.dumps(self.meta, sort_keys=True)))

    @staticmethod
    def load(path) -> 'MotionSequence':
        """Read a sequence; raises SequenceError with the reason if it is not one."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as f:
                data = {k: f[k] for k in f.files}
        except (OSError, ValueError, EOFError) as exc:
            raise SequenceError(f'{path}: not a readable sequence file ({exc})') from exc
        if str(data.get('format', '')) != FORMAT:
            raise SequenceError(f'{path}: not an {FORMAT} file')
        if int(data['format_version']) != FORMAT_VERSION:
            raise SequenceError(f'{path}: format version {int(data["format_version"])}, '
                                f'this code reads {FORMAT_VERSION}')
        try:
            meta = json.loads(str(data.get('meta', '{}')))
            return MotionSequence(
                positions=data['positions'], fps=float(data['fps']),
                character_ids=[str(s) for s in data['character_ids']],
                virtual=data.get('virtual'), skeleton_offsets=data.get('skeleton_offsets'),
                clip_starts=data.get('clip_starts'), partners=data.get('partners'),
                clusters=data.get('clusters'), active=data.get('active'), meta=meta)
        except KeyError as exc:
            raise SequenceError(f'{path}: missing key {exc}') from exc


def from_take(take, fps: float, character_ids: Optional[Seq[str]] = None) -> MotionSequence:
    """Convert a processed two-person take (``dataset.Take``) to a sequence of one clip."""
    ids = list(character_ids or [s.name for s in take.skeletons])
    if len(set(ids)) != 2:
        ids = ['a', 'b']
    return MotionSequence(
        positions=take.positions, fps=fps, character_ids=ids,
        skeleton_offsets=np.stack([s.offsets_m for s in take.skeletons]),
        partners=np.array([[1, 0]]), clusters=np.zeros((1, 2), np.int64),
        meta={'source': 'data', 'take': take.name})
