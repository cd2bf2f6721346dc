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
BVH (Biovision hierarchy) export of 22-joint poses, for Blender, MotionBuilder and friends.

File layout (what :func:`write_bvh` writes):

- ``HIERARCHY``: ``ROOT pelvis`` and one ``JOINT`` per skeleton joint, nested depth first
  (children in joint-index order). ``OFFSET`` is the skeleton's rest offset from the parent in
  the data's own frame: Y up, x the character's left, z forward at rest. BVH is conventionally
  Y-up, so no axis change is made (REP-103 is for ROS only, see ``frames.py``). The root
  ``OFFSET`` is zero; leaves (feet, head, wrists) end in an ``End Site`` that continues their
  bone by a fixed length (``END_SITE_LENGTHS_M``).
- Units: centimetres by default (``units='cm'``, the MotionBuilder / Mixamo convention; import
  into Blender with scale 0.01 to get metres), or metres with ``units='m'``. Offsets, end sites
  and root positions all use the same unit. Angles are degrees.
- Channels: the root has ``Xposition Yposition Zposition Zrotation Xrotation Yrotation``, every
  other joint ``Zrotation Xrotation Yrotation``. BVH applies rotation channels in the listed
  order as intrinsic rotations, so a joint's local rotation is ``R = Rz(z) @ Rx(x) @ Ry(y)``,
  mapping the joint's rest-frame vectors into its parent's frame, exactly the convention of
  ``kinematics.py`` (the root's rotation is its global orientation).
- ``MOTION``: ``Frames: T``, ``Frame Time: 1/fps`` and one line per frame with the channels of
  every joint in hierarchy order.

Euler angles and gimbal lock: each rotation is decomposed with
``rotations.matrix_to_euler(R, 'zxy')``, which is exact for every rotation. Frame to frame the
angles are then made continuous, so that readers interpolating channels do not flip: of the
two equivalent Tait-Bryan triples ``(z, x, y)`` and ``(z + 180, 180 - x, y + 180)`` the one
nearest the previous frame is taken, and each angle is moved by whole turns to the previous
value (angles may therefore leave [-180, 180], e.g. a root that keeps turning). At gimbal lock
(``|x| = 90`` degrees, where only ``z +/- y`` is defined) the ``Y`` angle keeps its previous
value and ``Z`` takes the rest, so the channels stay exact and continuous. With ZXY channels
lock means a joint rotated 90 degrees about its local x axis (left-right), e.g. a hip flexed
to the horizontal; near lock the angles stay exact but may change quickly.

Several characters: :func:`sequence_to_bvh` writes one standard single-root file per
character by default. With ``per_character_files=False`` it writes one file with one ``ROOT``
per character (joint names prefixed with the character id); the format allows that, but many
readers only load the first root.
"""

from pathlib import Path
import re
from typing import List, NamedTuple, Optional, Sequence

from mcis_ros.core.motion.kinematics import CHILDREN, inverse_kinematics
from mcis_ros.core.motion.rotations import axis_rotation, matrix_to_euler
from mcis_ros.core.motion.sequence import MotionSequence
from mcis_ros.core.motion.skeleton import JOINT_NAMES, NUM_JOINTS, Skeleton
import numpy as np

# Intrinsic order of the rotation channels (Zrotation Xrotation Yrotation).
EULER_ORDER = 'zxy'
ROOT_CHANNELS = ('Xposition', 'Yposition', 'Zposition', 'Zrotation', 'Xrotation', 'Yrotation')
JOINT_CHANNELS = ('Zrotation', 'Xrotation', 'Yrotation')
UNIT_SCALE = {'cm': 100.0, 'm': 1.0}
# Length (m) of the End Site that continues each leaf bone: toes, top of the head, hands.
END_SITE_LENGTHS_M = {'left_foot': 0.05, 'right_foot': 0.05, 'head': 0.10,
                      'left_wrist': 0.08, 'right_wrist': 0.08}
_LOCK_COS = 1e-6
_NAME_OK = re.compile(r'^[A-Za-z0-9_.:\-]+$')


class BvhCharacter(NamedTuple):
    """One character for a BVH ROOT: root positions (T, 3), local rotations (T, 22, 3, 3)."""

    skeleton: Skeleton
    root_pos: np.ndarray
    local_rot: np.ndarray
    joint_names: Sequence[str] = JOINT_NAMES


def hierarchy_order() -> List[int]:
    """Return the joint indices in BVH (depth-first, children by index) order."""
    order = []

    def visit(j):
        order.append(j)
        for c in CHILDREN[j]:
            visit(c)

    visit(0)
    return order


def continuous_euler(rot: np.ndarray, order: str = EULER_ORDER) -> np.ndarray:
    """
    Decompose rotations (T, ..., 3, 3) into intrinsic Euler angles continuous along axis 0.

    Every output triple reproduces its matrix exactly (``euler_to_matrix(out, order)``);
    among the equivalent triples the one nearest the previous frame is chosen, and at gimbal
    lock the last angle keeps its previous value (see the module docstring). Radians.
    """
    rot = np.asarray(rot, dtype=np.float64)
    ang = matrix_to_euler(rot, order)
    if ang.shape[0] == 0:
        return ang
    lock = np.cos(ang[..., 1]) < _LOCK_COS
    out = np.empty_like(ang)
    out[0] = ang[0]
    flip = np.array([np.pi, 0.0, np.pi])
    for t in range(1, ang.shape[0]):
        prev = out[t - 1]
        cur = ang[t].copy()
        if np.any(lock[t]):
            sel = lock[t]
            keep = prev[sel][..., 2]
            # R = R_i(a) R_j(b) R_k(keep) -> decompose R R_k(keep)^T, also locked, last = 0.
            rest = rot[t][sel] @ np.swapaxes(axis_rotation(order[2], keep), -1, -2)
            cur[sel] = matrix_to_euler(rest, order)
            cur[sel, 2] = keep
        alt = cur + flip
        alt[..., 1] = np.pi - cur[..., 1]
        cur = _nearest_turn(cur, prev)
        alt = _nearest_turn(alt, prev)
        use_alt = np.sum((alt - prev) ** 2, -1) < np.sum((cur - prev) ** 2, -1)
        out[t] = np.where(use_alt[..., None], alt, cur)
    return out


def _nearest_turn(angles: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Shift each angle by whole turns to lie within half a turn of ``ref``."""
    return angles + 2.0 * np.pi * np.round((ref - angles) / (2.0 * np.pi))


def _check_character(ch: BvhCharacter) -> BvhCharacter:
    root = np.asarray(ch.root_pos, dtype=np.float64)
    rot = np.asarray(ch.local_rot, dtype=np.float64)
    if root.ndim != 2 or root.shape[1] != 3 or root.shape[0] < 1:
        raise ValueError(f'root_pos must be (T, 3) with T >= 1, got {root.shape}')
    if rot.shape != (root.shape[0], NUM_JOINTS, 3, 3):
        raise ValueError(f'local_rot must be ({root.shape[0]}, {NUM_JOINTS}, 3, 3), '
                         f'got {rot.shape}')
    if not (np.all(np.isfinite(root)) and np.all(np.isfinite(rot))):
        raise ValueError('root_pos and local_rot must be finite')
    names = [str(n) for n in ch.joint_names]
    if len(names) != NUM_JOINTS or len(set(names)) != NUM_JOINTS:
        raise ValueError(f'joint_names must be {NUM_JOINTS} unique names')
    bad = [n for n in names if not _NAME_OK.match(n)]
    if bad:
        raise ValueError(f'BVH joint names may not contain spaces or braces: {bad}')
    return BvhCharacter(ch.skeleton, root, rot, names)


def _fmt(v) -> str:
    return ' '.join(f'{x:.6f}' for x in v)


def _end_site_m(skeleton: Skeleton, joint: int, name: str) -> np.ndarray:
    off = skeleton.offsets_m[joint]
    n = np.linalg.norm(off)
    direction = off / n if n > 1e-9 else np.array([0.0, 1.0, 0.0])
    return direction * END_SITE_LENGTHS_M.get(name, 0.05)


def _hierarchy_lines(ch: BvhCharacter, scale: float) -> List[str]:
    lines = []

    def visit(j, depth):
        ind = '\t' * depth
        kind = 'ROOT' if j == 0 else 'JOINT'
        channels = ROOT_CHANNELS if j == 0 else JOINT_CHANNELS
        offset = np.zeros(3) if j == 0 else ch.skeleton.offsets_m[j]
        lines.append(f'{ind}{kind} {ch.joint_names[j]}')
        lines.append(f'{ind}{{')
        lines.append(f'{ind}\tOFFSET {_fmt(offset * scale)}')
        lines.append(f'{ind}\tCHANNELS {len(channels)} {" ".join(channels)}')
        for c in CHILDREN[j]:
            visit(c, depth + 1)
        if not CHILDREN[j]:
            end = _end_site_m(ch.skeleton, j, JOINT_NAMES[j]) * scale
            lines.extend([f'{ind}\tEnd Site', f'{ind}\t{{', f'{ind}\t\tOFFSET {_fmt(end)}',
                          f'{ind}\t}}'])
        lines.append(f'{ind}}}')

    visit(0, 0)
    return lines


def _motion_columns(ch: BvhCharacter, scale: float) -> np.ndarray:
    """Channel values (T, 6 + 21 * 3) of one character, in hierarchy order."""
    order = hierarchy_order()
    deg = np.degrees(continuous_euler(ch.local_rot[:, order]))  # (T, 22, 3) as (z, x, y)
    return np.concatenate([ch.root_pos * scale, deg.reshape(deg.shape[0], -1)], axis=1)


def write_bvh_characters(path, characters: Sequence[BvhCharacter], fps: float,
                         units: str = 'cm') -> Path:
    """
    Write one BVH file with one ROOT per character (all with the same number of frames).

    One character gives a standard single-root file. Joint names must be unique across the
    characters. Returns the path written.
    """
    if units not in UNIT_SCALE:
        raise ValueError(f'units must be one of {sorted(UNIT_SCALE)}, got {units!r}')
    if not fps > 0 or not np.isfinite(fps):
        raise ValueError(f'fps must be a finite number > 0, got {fps}')
    chars = [_check_character(c) for c in characters]
    if not chars:
        raise ValueError('no character to write')
    frames = {c.root_pos.shape[0] for c in chars}
    if len(frames) != 1:
        raise ValueError(f'characters have different frame counts: {sorted(frames)}')
    all_names = [n for c in chars for n in c.joint_names]
    if len(set(all_names)) != len(all_names):
        raise ValueError('joint names repeat across characters; prefix them')
    scale = UNIT_SCALE[units]
    lines = ['HIERARCHY']
    for ch in chars:
        lines += _hierarchy_lines(ch, scale)
    columns = np.concatenate([_motion_columns(ch, scale) for ch in chars], axis=1)
    lines += ['MOTION', f'Frames: {columns.shape[0]}', f'Frame Time: {1.0 / fps:.8f}']
    lines += [_fmt(row) for row in columns]
    path = Path(path)
    path.write_text('\n'.join(lines) + '\n')
    return path


def write_bvh(path, skeleton: Skeleton, root_pos: np.ndarray, local_rot: np.ndarray,
              fps: float, joint_names: Sequence[str] = JOINT_NAMES,
              units: str = 'cm') -> Path:
    """
    Write one character's motion as a standard single-root BVH file.

    ``root_pos`` (T, 3) and ``local_rot`` (T, 22, 3, 3) as in ``kinematics.py`` (metres, Y
    up); ``units`` 'cm' (default) or 'm'. Returns the path written.
    """
    return write_bvh_characters(
        path, [BvhCharacter(skeleton, root_pos, local_rot, joint_names)], fps, units)


def safe_name(name: str) -> str:
    """Return ``name`` with every character other than letters, digits, '_', '-' as '_'."""
    out = re.sub(r'[^A-Za-z0-9_\-]', '_', str(name))
    return out or '_'


def character_paths(out, character_ids: Sequence[str]) -> List[Path]:
    """
    Return the file of each character for one-file-per-character export.

    ``out`` is a name pattern with ``{name}`` (the character id made file-safe) and / or
    ``{index}``; or a ``.bvh`` path, used as is for one character and as ``<stem>_<name>.bvh``
    for several; or else a folder, holding ``<name>.bvh`` per character.
    """
    text = str(out)
    names = [safe_name(c) for c in character_ids]
    if len(set(names)) != len(names):
        names = [f'{i}_{n}' for i, n in enumerate(names)]
    if '{name}' in text or '{index}' in text:
        paths = [Path(text.format(name=n, index=i)) for i, n in enumerate(names)]
        if len(set(paths)) != len(paths):
            raise ValueError(f'pattern {text!r} gives the same file for several characters')
        return paths
    out = Path(out)
    if out.suffix.lower() == '.bvh':
        if len(names) == 1:
            return [out]
        return [out.with_name(f'{out.stem}_{n}{out.suffix}') for n in names]
    return [out / f'{n}.bvh' for n in names]


def sequence_to_bvh(seq: MotionSequence, out, per_character_files: bool = True,
                    units: str = 'cm', skeletons: Optional[Sequence[Skeleton]] = None,
                    local_rot: Optional[np.ndarray] = None) -> List[Path]:
    """
    Export every character of a sequence to BVH; return the files written.

    Rotations come from inverse kinematics of the positions on each character's skeleton
    (``seq.skeleton_offsets[c]`` unless ``skeletons`` is given), unless ``local_rot``
    (C, T, 22, 3, 3) is given, e.g. the exact rotations of a data take; the root position is
    the pelvis position either way. With ``per_character_files`` (the default) each
    character gets its own standard file, named as :func:`character_paths` describes;
    otherwise ``out`` is one ``.bvh`` file holding one ROOT per character with joints named
    ``<character>_<joint>`` (many readers only load the first root). Folders are created.
    """
    c_count = seq.num_characters
    if skeletons is None:
        skeletons = [Skeleton(seq.skeleton_offsets[c].astype(np.float64),
                              name=seq.character_ids[c]) for c in range(c_count)]
    if len(skeletons) != c_count:
        raise ValueError(f'need {c_count} skeletons, got {len(skeletons)}')
    if local_rot is not None and np.shape(local_rot)[:2] != (c_count, seq.num_frames):
        raise ValueError(f'local_rot must be ({c_count}, {seq.num_frames}, 22, 3, 3)')
    chars = []
    for c in range(c_count):
        pos = seq.positions[c].astype(np.float64)
        if not np.all(np.isfinite(pos)):
            bad = np.flatnonzero(~np.all(np.isfinite(pos), axis=(1, 2)))
            raise ValueError(f'character {seq.character_ids[c]}: non-finite positions in '
                             f'{bad.size} frames (first {int(bad[0])})')
        if local_rot is None:
            root, rot = inverse_kinematics(skeletons[c], pos)
        else:
            root, rot = pos[:, 0], np.asarray(local_rot[c], dtype=np.float64)
        chars.append(BvhCharacter(skeletons[c], root, rot))
    if per_character_files:
        paths = character_paths(out, seq.character_ids)
        for path, ch in zip(paths, chars):
            path.parent.mkdir(parents=True, exist_ok=True)
            write_bvh_characters(path, [ch], seq.fps, units)
        return paths
    path = Path(out)
    if path.suffix.lower() != '.bvh':
        raise ValueError(f'a single-file export needs a .bvh path, got {path}')
    names = [safe_name(c) for c in seq.character_ids]
    if len(set(names)) != len(names):
        names = [f'{i}_{n}' for i, n in enumerate(names)]
    chars = [ch._replace(joint_names=[f'{n}_{j}' for j in JOINT_NAMES])
             for n, ch in zip(names, chars)]
    path.parent.mkdir(parents=True, exist_ok=True)
    return [write_bvh_characters(path, chars, seq.fps, units)]
