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
Acclaim ASF/AMC reader and forward kinematics (CMU motion capture).

Conventions (Acclaim / CMU): each bone has a rest ``direction`` and ``length`` in the global
frame, an ``axis`` (Euler XYZ, degrees) giving its local frame C, and DOFs ``rx ry rz`` read
from the AMC file. With M the DOF rotation (static X, then Y, then Z: M = Rz Ry Rx), the bone's

local transform is L = C M C^-1 and its global rotation is G = G_parent L. The bone's end point
is its start plus ``G @ direction * length``. Units: ``length`` in the ASF header scales lengths
and root translation; CMU's metres = value * (1 / 0.45) * 2.54 / 100 (data README).
"""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Tuple

from mcis_ros.core.motion.rotations import axis_rotation
import numpy as np

# CMU FAQ conversion from ASF length units (with `length 0.45` in the header) to metres.
CMU_UNIT_TO_M = (1.0 / 0.45) * 2.54 / 100.0


class MocapFormatError(ValueError):
    """Raised when an ASF or AMC file cannot be parsed; the message names file and line."""


@dataclass
class Bone:
    """One ASF bone: rest direction (unit, global frame), length (m), axis frame, DOFs."""

    name: str
    direction: np.ndarray
    length_m: float
    axis_deg: np.ndarray
    dofs: Tuple[str, ...]
    parent: str = ''
    children: List[str] = field(default_factory=list)

    @property
    def c_matrix(self) -> np.ndarray:
        """Local axis frame C = Rz Ry Rx from the ASF ``axis`` line."""
        ax = np.deg2rad(self.axis_deg)
        return axis_rotation('z', ax[2]) @ axis_rotation('y', ax[1]) @ axis_rotation('x', ax[0])


@dataclass
class AsfSkeleton:
    """Parsed ASF: bones by name (root included) and a parent-first order."""

    bones: Dict[str, Bone]
    order: List[str]
    root_order: Tuple[str, ...]
    unit_to_m: float


def _lines(path: Path) -> List[str]:
    try:
        text = Path(path).read_text(encoding='latin-1')
    except OSError as exc:
        raise MocapFormatError(f'{path}: cannot read ({exc.strerror})') from exc
    return [ln.strip() for ln in text.replace('\r', '').split('\n')]


def read_asf(path) -> AsfSkeleton:
    """Parse an ASF skeleton file; raises MocapFormatError naming the file and line."""
    lines = _lines(path)
    bones: Dict[str, Bone] = {}
    section = ''
    length_unit = 1.0
    root_order: Tuple[str, ...] = ('TX', 'TY', 'TZ', 'RX', 'RY', 'RZ')
    cur: Dict[str, object] = {}
    hierarchy: List[Tuple[str, List[str]]] = []
    for lineno, line in enumerate(lines, 1):
        if not line or line.startswith('#'):
            continue
        try:
            if line.startswith(':'):
                section = line.split()[0][1:]
                continue
            tok = line.split()
            if section == 'units' and tok[0] == 'length':
                length_unit = float(tok[1])
            elif section == 'root' and tok[0] == 'order':
                root_order = tuple(t.upper() for t in tok[1:])
            elif section == 'bonedata':
                if tok[0] == 'begin':
                    cur = {'dofs': ()}
                elif tok[0] == 'end':
                    bones[cur['name']] = Bone(
                        name=cur['name'], direction=np.asarray(cur['direction']),
                        length_m=float(cur['length']), axis_deg=np.asarray(cur['axis']),
                        dofs=tuple(cur['dofs']))
                elif tok[0] == 'name':
                    cur['name'] = tok[1]
                elif tok[0] == 'direction':
                    cur['direction'] = [float(v) for v in tok[1:4]]
                elif tok[0] == 'length':
                    cur['length'] = float(tok[1])
                elif tok[0] == 'axis':
                    cur['axis'] = [float(v) for v in tok[1:4]]
                    if len(tok) > 4 and tok[4].upper() != 'XYZ':
                        raise MocapFormatError(
                            f'{path}:{lineno}: axis order {tok[4]} is not supported (XYZ only)')
                elif tok[0] == 'dof':
                    cur['dofs'] = tuple(t.lower() for t in tok[1:])
            elif section == 'hierarchy' and tok[0] not in ('begin', 'end'):
                hierarchy.append((tok[0], tok[1:]))
        except (KeyError, IndexError, ValueError) as exc:
            if isinstance(exc, MocapFormatError):
                raise
            raise MocapFormatError(f'{path}:{lineno}: malformed line {line!r}') from exc
    if not bones or not hierarchy:
        raise MocapFormatError(f'{path}: no :bonedata or :hierarchy section found')
    unit_to_m = (1.0 / length_unit) * 2.54 / 100.0
    bones['root'] = Bone('root', np.zeros(3), 0.0, np.zeros(3), ('rx', 'ry', 'rz'))
    for name, bone in bones.items():
        if name != 'root':
            n = np.linalg.norm(bone.direction)
            if n < 1e-9:
                raise MocapFormatError(f'{path}: bone {name} has a zero direction')
            bone.direction = bone.direction / n
            bone.length_m = bone.length_m * unit_to_m
    for parent, children in hierarchy:
        for child in children:
            if parent not in bones or child not in bones:
                raise MocapFormatError(f'{path}: hierarchy names unknown bone {parent}/{child}')
            bones[child].parent = parent
            bones[parent].children.append(child)
    order: List[str] = []
    stack = ['root']
    while stack:
        name = stack.pop(0)
        order.append(name)
        stack.extend(bones[name].children)
    return AsfSkeleton(bones=bones, order=order, root_order=root_order, unit_to_m=unit_to_m)


def read_amc(path, skeleton: AsfSkeleton) -> Dict[str, np.ndarray]:
    """
    Parse an AMC motion file into {bone: (T, ndof)} arrays in file units (degrees, ASF length).

    Frames must be numbered contiguously from 1; bones missing from a frame are an error.
    """
    lines = _lines(path)
    frames: List[Dict[str, List[float]]] = []
    expected = 1
    for lineno, line in enumerate(lines, 1):
        if not line or line.startswith('#') or line.startswith(':'):
            continue
        tok = line.split()
        if tok[0].isdigit():
            if int(tok[0]) != expected:
                raise MocapFormatError(
                    f'{path}:{lineno}: frame {tok[0]} out of order, expected {expected}')
            frames.append({})
            expected += 1
            continue
        if not frames:
            raise MocapFormatError(f'{path}:{lineno}: data before the first frame number')
        name = tok[0]
        if name not in skeleton.bones:
            raise MocapFormatError(f'{path}:{lineno}: unknown bone {name!r}')
        try:
            frames[-1][name] = [float(v) for v in tok[1:]]
        except ValueError as exc:
            raise MocapFormatError(f'{path}:{lineno}: non-numeric value in {line!r}') from exc
        ndof = len(skeleton.root_order) if name == 'root' else len(skeleton.bones[name].dofs)
        if len(frames[-1][name]) != ndof:
            raise MocapFormatError(f'{path}:{lineno}: bone {name} has '
                                   f'{len(frames[-1][name])} values, want {ndof}')
    if not frames:
        raise MocapFormatError(f'{path}: no frames')
    out: Dict[str, np.ndarray] = {}
    for name, bone in skeleton.bones.items():
        ndof = len(skeleton.root_order) if name == 'root' else len(bone.dofs)
        if ndof == 0:
            continue
        try:
            arr = np.asarray([f[name] for f in frames], dtype=np.float64)
        except KeyError as exc:
            raise MocapFormatError(f'{path}: bone {name} missing in some frame') from exc
        if arr.shape != (len(frames), ndof):
            raise MocapFormatError(f'{path}: bone {name} has {arr.shape[1]} values, want {ndof}')
        out[name] = arr
    return out


def forward_kinematics(skeleton: AsfSkeleton, motion: Dict[str, np.ndarray]):
    """
    Global rotations and end points of every bone.

    Returns ``(rot, start, end)`` dicts of arrays: rot[b] (T, 3, 3) maps rest-pose vectors of
    bone b to the posed world frame; start[b] and end[b] (T, 3) in metres, Y up.
    """
    root = motion['root']
    num_frames = root.shape[0]
    ro = skeleton.root_order
    trans = np.stack([root[:, ro.index(a)] for a in ('TX', 'TY', 'TZ')], -1)
    trans = trans * skeleton.unit_to_m
    rad = np.deg2rad(np.stack([root[:, ro.index(a)] for a in ('RX', 'RY', 'RZ')], -1))
    rot_order = [a for a in ro if a.startswith('R')]
    rot: Dict[str, np.ndarray] = {}
    start: Dict[str, np.ndarray] = {}
    end: Dict[str, np.ndarray] = {}
    # Root: M composed in the root's order of appearance (RX RY RZ -> Rz Ry Rx).
    m = np.broadcast_to(np.eye(3), (num_frames, 3, 3))
    for a in rot_order:
        m = axis_rotation(a[1].lower(), rad[:, 'XYZ'.index(a[1])]) @ m
    rot['root'] = m
    start['root'] = trans
    end['root'] = trans
    for name in skeleton.order[1:]:
        bone = skeleton.bones[name]
        c = bone.c_matrix
        dof_m = np.broadcast_to(np.eye(3), (num_frames, 3, 3))
        if bone.dofs:
            values = np.deg2rad(motion[name])
            angles = {d: values[:, i] for i, d in enumerate(bone.dofs)}
            for axis in ('x', 'y', 'z'):
                if 'r' + axis in angles:
                    dof_m = axis_rotation(axis, angles['r' + axis]) @ dof_m
        local = c @ dof_m @ c.T
        rot[name] = rot[bone.parent] @ local
        start[name] = end[bone.parent]
        end[name] = start[name] + rot[name] @ (bone.direction * bone.length_m)
    return rot, start, end


def rest_vectors(skeleton: AsfSkeleton) -> Dict[str, np.ndarray]:
    """Rest-pose vector (m) of every bone: direction * length, global frame."""
    return {n: b.direction * b.length_m for n, b in skeleton.bones.items()}
