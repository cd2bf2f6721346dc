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
Import InterHuman (InterGen's two-person data set) into the processed motion-set format.

InterHuman is CC BY-NC-SA and may not be redistributed: nothing of it ships with this package,
and the files written here are for local use only. Layout read under ``DATA_ROOT``
(``shared/research/intergen.md`` section 1):

* ``motions_processed/person1/<id>.npy`` and ``motions_processed/person2/<id>.npy``: float
  arrays (T, 492) at 30 fps. Columns 0:66 are the world positions of the 22 SMPL body joints,
  Z up; columns 186:312 the local 6D rotations of SMPL joints 1..21; the rest (hands) is unused.
* ``annots/<id>.txt``: captions, one per line.
* ``train.txt``, ``val.txt``, ``test.txt`` (one id per line) and optionally
  ``ignore_list.txt`` (ids to skip).

Conversion per clip and person:

1. Positions go from Z up to our Y up by (x, y, z) -> (x, z, -y), InterGen's own axis change.
2. Floor: the 1st percentile over frames of the lowest joint's height is subtracted, as in the
   salsa set (:mod:`mcis_ros.core.motion.salsa`); the pair stays in its shared world frame.
3. A rigid skeleton is estimated with :meth:`Skeleton.from_positions` (median bone lengths),
   one per clip and person, named ``ih<id>_p1`` / ``ih<id>_p2``.
4. Local rotations come from :func:`kinematics.inverse_kinematics` on the floored positions;
   the stored positions are FK of those, so they match the source up to the source's
   bone-length variation about the median (measured in ``test/core/test_interhuman.py``).

InterHuman's own 6D rotations are **not** used. They are local rotations relative to the SMPL
rest pose of that person's shape (bent bones, shape-dependent offsets), not to our T-pose
skeleton with default bone directions, so they cannot be put into our FK without the SMPL
model; and the root orientation is not in the file at all. Positions are what InterGen's
features are built from, and IK on them gives rotations consistent with our skeleton.
Twist about a bone that positions do not fix (wrists, head, feet) follows our IK's rules.

Clips are skipped, never fatally, for: an id on the ignore list, no or empty caption file,
too few caption lines matching the ``captions`` regex, a missing person-2 file, an
unreadable file or one not shaped (T, 492), partners with different frame counts, fewer
frames than the model window, non-finite body positions or results, a bone of (median)
length zero, and a numerical failure of the fit. Each reason is counted.
"""

from dataclasses import dataclass, field
import json
from pathlib import Path
import re
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from mcis_ros.core.config import ClipConfig
from mcis_ros.core.motion.dataset import MotionSet, Take
from mcis_ros.core.motion.kinematics import forward_kinematics, inverse_kinematics
from mcis_ros.core.motion.salsa import FLOOR_PERCENTILE
from mcis_ros.core.motion.skeleton import NUM_JOINTS, Skeleton
import numpy as np

DATA_VERSION = 'interhuman-v1'
FPS = 30.0
ROW_DIM = 492
BODY_COLUMNS = slice(0, 3 * NUM_JOINTS)  # 22 SMPL body joint positions, world, Z up
ROT6D_COLUMNS = slice(186, 186 + 6 * (NUM_JOINTS - 1))  # joints 1..21, InterGen 6D layout
SPLITS = ('train', 'val', 'test')
# Z up -> Y up: (x, y, z) -> (x, z, -y) (InterGen utils/utils.py trans_matrix).
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

# Skip reasons, in the order they are checked.
IGNORED = 'on ignore_list.txt'
NO_ANNOTS = 'missing or empty annots'
CAPTION_FILTER = 'caption filter'
NO_PERSON2 = 'missing person2 file'
UNREADABLE = 'unreadable or not (T, 492)'
LENGTH_MISMATCH = 'partners differ in frame count'
TOO_SHORT = 'shorter than the window'
NON_FINITE = 'non-finite positions'
DEGENERATE = 'zero-length bone'
FAILED = 'conversion failed'
SKIP_REASONS = (IGNORED, NO_ANNOTS, CAPTION_FILTER, NO_PERSON2, UNREADABLE, LENGTH_MISMATCH,
                TOO_SHORT, NON_FINITE, DEGENERATE, FAILED)
MIN_BONE_M = 1e-3
PROGRESS_EVERY = 500


class InterHumanError(ValueError):
    """Raised when DATA_ROOT does not have the InterHuman layout at all."""


class _Skip(Exception):
    """One clip is left out; the message is one of SKIP_REASONS."""


@dataclass
class ImportResult:
    """What :func:`import_interhuman` kept, what it skipped and why, and the split."""

    motion_set: MotionSet
    captions: Dict[str, List[str]]
    skipped: Dict[str, List[str]] = field(default_factory=dict)  # reason -> clip ids
    split: Optional[Dict[str, List[str]]] = None  # None: no split file under DATA_ROOT
    examined: int = 0
    available: int = 0
    min_frames: int = 0

    @property
    def kept(self) -> List[str]:
        """Return the ids of the kept clips, in import order."""
        return [t.name for t in self.motion_set.takes]

    def summary(self) -> Dict[str, object]:
        """Return counts for printing: kept, skipped per reason, split sizes."""
        out = {'available': self.available, 'examined': self.examined,
               'kept': len(self.kept), 'frames': self.motion_set.num_frames,
               'skipped': {r: len(self.skipped[r]) for r in SKIP_REASONS if self.skipped.get(r)}}
        if self.split is not None:
            out['split'] = {k: len(self.split[k]) for k in SPLITS}
        return out


def z_up_to_y_up(points: np.ndarray) -> np.ndarray:
    """Map InterHuman Z-up points (..., 3) to our Y-up frame: (x, y, z) -> (x, z, -y)."""
    return np.asarray(points, dtype=np.float64) @ Z_UP_TO_Y_UP.T


def y_up_to_z_up(points: np.ndarray) -> np.ndarray:
    """Map our Y-up points (..., 3) to InterHuman's Z-up frame (inverse of z_up_to_y_up)."""
    return np.asarray(points, dtype=np.float64) @ Z_UP_TO_Y_UP


def read_id_list(path: Path) -> List[str]:
    """Return the clip ids of a one-id-per-line file (blank lines and ``.npy`` dropped)."""
    ids = []
    for line in Path(path).read_text(encoding='utf-8', errors='replace').splitlines():
        name = line.strip()
        if name.endswith('.npy'):
            name = name[:-4]
        if name:
            ids.append(name)
    return ids


def read_captions(path: Path) -> List[str]:
    """Return the non-empty, stripped caption lines of an annots file."""
    text = Path(path).read_text(encoding='utf-8', errors='replace')
    return [line.strip() for line in text.splitlines() if line.strip()]


def count_matches(captions: Sequence[str], pattern: re.Pattern) -> int:
    """Return how many caption lines the compiled regex is found in."""
    return sum(1 for line in captions if pattern.search(line))


def compile_caption_filter(regex: str) -> re.Pattern:
    """Compile a case-insensitive caption regex; raises ValueError with the reason if bad."""
    try:
        return re.compile(regex, re.IGNORECASE)
    except re.error as exc:
        raise ValueError(f'bad caption regex {regex!r}: {exc}') from exc


def body_positions(rows: np.ndarray) -> np.ndarray:
    """Return the 22 body joints (T, 22, 3), Y up, of an InterHuman (T, 492) array."""
    rows = np.asarray(rows)
    if rows.ndim != 2 or rows.shape[1] != ROW_DIM:
        raise ValueError(f'expected a (T, {ROW_DIM}) array, got {rows.shape}')
    return z_up_to_y_up(rows[:, BODY_COLUMNS].astype(np.float64).reshape(-1, NUM_JOINTS, 3))


def floor_height(positions: np.ndarray) -> float:
    """Return the floor of one person: a low percentile of the per-frame lowest joint."""
    return float(np.percentile(positions[..., 1].min(axis=-1), FLOOR_PERCENTILE))


def convert_person(positions: np.ndarray,
                   name: str) -> Tuple[Skeleton, np.ndarray, np.ndarray]:
    """
    Fit a skeleton and local rotations to one person's Y-up positions (T, 22, 3).

    Returns (skeleton, FK positions on the floor, local rotations (T, 22, 3, 3)).
    """
    pos = np.asarray(positions, dtype=np.float64).copy()
    pos[..., 1] -= floor_height(pos)
    skeleton = Skeleton.from_positions(pos, name=name)
    root, local_rot = inverse_kinematics(skeleton, pos)
    return skeleton, forward_kinematics(skeleton, root, local_rot), local_rot


def convert_clip(clip_id: str, rows1: np.ndarray, rows2: np.ndarray) -> Take:
    """Build the Take of one clip from the two persons' (T, 492) arrays."""
    skeletons, pos, rot = [], [], []
    for person, rows in (('p1', rows1), ('p2', rows2)):
        sk, p, r = convert_person(body_positions(rows), f'ih{clip_id}_{person}')
        skeletons.append(sk)
        pos.append(p.astype(np.float32))
        rot.append(r.astype(np.float32))  # float32 halves memory; the file stores float16
    frames = pos[0].shape[0]
    return Take(clip_id, np.stack(pos), np.stack(rot), skeletons, (0, frames - 1))


def _id_key(clip_id: str):
    return (0, int(clip_id), '') if clip_id.isdigit() else (1, 0, clip_id)


def _load_rows(path: Path) -> np.ndarray:
    try:
        rows = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError):
        raise _Skip(UNREADABLE) from None
    if not isinstance(rows, np.ndarray):  # an .npz under an .npy name
        rows.close()
        raise _Skip(UNREADABLE)
    if rows.ndim != 2 or rows.shape[1] != ROW_DIM or rows.dtype.kind not in 'fiu':
        raise _Skip(UNREADABLE)
    return rows


def _check_clip(root: Path, clip_id: str, pattern, min_matches: int,
                min_frames: int) -> Tuple[List[str], np.ndarray, np.ndarray]:
    annots = root / 'annots' / f'{clip_id}.txt'
    try:
        captions = read_captions(annots)
    except OSError:
        captions = []
    if not captions:
        raise _Skip(NO_ANNOTS)
    if pattern is not None and count_matches(captions, pattern) < min_matches:
        raise _Skip(CAPTION_FILTER)
    motions = root / 'motions_processed'
    if not (motions / 'person2' / f'{clip_id}.npy').is_file():
        raise _Skip(NO_PERSON2)
    rows1 = _load_rows(motions / 'person1' / f'{clip_id}.npy')
    rows2 = _load_rows(motions / 'person2' / f'{clip_id}.npy')
    if rows1.shape[0] != rows2.shape[0]:
        raise _Skip(LENGTH_MISMATCH)
    if rows1.shape[0] < min_frames:
        raise _Skip(TOO_SHORT)
    if not (np.all(np.isfinite(rows1[:, BODY_COLUMNS]))
            and np.all(np.isfinite(rows2[:, BODY_COLUMNS]))):
        raise _Skip(NON_FINITE)
    return captions, rows1, rows2


def _defect(take: Take) -> Optional[str]:
    if any(np.min(sk.bone_lengths_m) < MIN_BONE_M for sk in take.skeletons):
        return DEGENERATE
    if not (np.all(np.isfinite(take.positions)) and np.all(np.isfinite(take.local_rot))):
        return NON_FINITE
    return None


def _read_split(root: Path, kept: Sequence[str]) -> Optional[Dict[str, List[str]]]:
    files = {k: root / f'{k}.txt' for k in SPLITS}
    if not any(f.is_file() for f in files.values()):
        return None
    kept_set = set(kept)
    taken = set()
    split: Dict[str, List[str]] = {}
    # An id listed twice goes to the most held-out split, so that test never leaks to train.
    for key in ('test', 'val', 'train'):
        ids = read_id_list(files[key]) if files[key].is_file() else []
        split[key] = [i for i in dict.fromkeys(ids) if i in kept_set and i not in taken]
        taken.update(split[key])
    return {k: split[k] for k in SPLITS}


def import_interhuman(root, captions: Optional[str] = None, min_caption_matches: int = 1,
                      min_frames: Optional[int] = None, limit: Optional[int] = None,
                      progress: Optional[Callable[[str], None]] = None) -> ImportResult:
    """
    Convert the InterHuman clips under ``root`` into a MotionSet (see the module docstring).

    ``captions`` is a regex searched case-insensitively in each caption line; a clip is kept
    if at least ``min_caption_matches`` lines match (no regex: every captioned clip).
    ``min_frames`` defaults to the model window plus one pose (``ClipConfig``), the fewest
    frames a training window reads. ``limit`` stops after that many kept clips. Raises
    InterHumanError if ``root`` lacks ``motions_processed/person1`` and ValueError for a bad
    regex or count; defects of single clips are skipped and counted instead.
    """
    root = Path(root)
    person1 = root / 'motions_processed' / 'person1'
    if not person1.is_dir():
        raise InterHumanError(f'{root}: no motions_processed/person1 folder (not InterHuman)')
    pattern = compile_caption_filter(captions) if captions is not None else None
    if min_caption_matches < 1:
        raise ValueError(f'min_caption_matches must be >= 1, got {min_caption_matches}')
    if min_frames is None:
        min_frames = ClipConfig().window + 1
    ignore_file = root / 'ignore_list.txt'
    ignored = set(read_id_list(ignore_file)) if ignore_file.is_file() else set()
    ids = sorted((p.stem for p in person1.glob('*.npy') if p.is_file()), key=_id_key)
    takes: List[Take] = []
    kept_captions: Dict[str, List[str]] = {}
    skipped: Dict[str, List[str]] = {}
    examined = 0
    for clip_id in ids:
        if limit is not None and len(takes) >= limit:
            break
        if progress and examined and examined % PROGRESS_EVERY == 0:
            progress(f'{examined} of {len(ids)} clips examined, {len(takes)} kept')
        examined += 1
        try:
            if clip_id in ignored:
                raise _Skip(IGNORED)
            lines, rows1, rows2 = _check_clip(root, clip_id, pattern, min_caption_matches,
                                              min_frames)
        except _Skip as skip:
            skipped.setdefault(str(skip), []).append(clip_id)
            continue
        try:
            take = convert_clip(clip_id, rows1, rows2)
        except ValueError:  # np.linalg.LinAlgError included
            skipped.setdefault(FAILED, []).append(clip_id)
            continue
        reason = _defect(take)
        if reason:
            skipped.setdefault(reason, []).append(clip_id)
            continue
        takes.append(take)
        kept_captions[clip_id] = lines
    motion_set = MotionSet(takes, FPS, DATA_VERSION,
                           meta={'source': 'InterHuman', 'license': 'CC BY-NC-SA 4.0',
                                 'captions': kept_captions})
    skipped = {r: skipped[r] for r in SKIP_REASONS if r in skipped}
    return ImportResult(motion_set, kept_captions, skipped,
                        _read_split(root, [t.name for t in takes]), examined, len(ids),
                        min_frames)


def sidecar_paths(out: Path) -> Dict[str, Path]:
    """Return where the split and caption JSON files of an output ``.npz`` go."""
    out = Path(out)
    stem = out.name[:-4] if out.name.endswith('.npz') else out.name
    return {'split': out.with_name(f'{stem}_split.json'),
            'captions': out.with_name(f'{stem}_captions.json')}


def write_sidecars(result: ImportResult, out: Path) -> Dict[str, Path]:
    """Write the split (salsa_split.json format) and captions JSON next to ``out``."""
    paths = sidecar_paths(out)
    written = {}
    if result.split is not None:
        doc = {'description': 'InterHuman split (train/val/test.txt) restricted to the '
                              'imported clips. Local use only: InterHuman is CC BY-NC-SA.'}
        doc.update(result.split)
        paths['split'].write_text(json.dumps(doc, indent=2) + '\n')
        written['split'] = paths['split']
    paths['captions'].write_text(json.dumps(result.captions, indent=1) + '\n')
    written['captions'] = paths['captions']
    return written
