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
BVH export, checked against an independent reader.

The files are parsed with the PyPI ``bvh`` package (hierarchy, offsets, channels, frames);
the forward kinematics of the parsed channels is written here from the BVH definition
(translation by OFFSET and position channels, then rotation channels applied in listed order
as intrinsic rotations), not taken from the package.
"""

from pathlib import Path

from bvh import Bvh
from mcis_ros.core import paths
from mcis_ros.core.motion.bvh import (
    character_paths, continuous_euler, hierarchy_order, sequence_to_bvh, write_bvh)
from mcis_ros.core.motion.dataset import load_motion_set, Take
from mcis_ros.core.motion.kinematics import forward_kinematics, inverse_kinematics
from mcis_ros.core.motion.rotations import euler_to_matrix
from mcis_ros.core.motion.sequence import from_take, MotionSequence
from mcis_ros.core.motion.skeleton import JOINT_NAMES, NUM_JOINTS
import numpy as np
import pytest

WINDOW_S = 10.0
TAKE = '60_01+61_01'


def _rot(axis: str, deg: np.ndarray) -> np.ndarray:
    """Rotation matrices about a principal axis, from the right-hand rule (test's own)."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    i = 'XYZ'.index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    m[..., i, i] = 1.0
    m[..., j, j] = c
    m[..., k, k] = c
    m[..., j, k] = -s
    m[..., k, j] = s
    return m


def read_bvh_positions(path):
    """
    Parse a BVH file; return ({root: (joint names, (T, J, 3) positions)}, frame time, frames).

    Positions are in the file's unit. Several ROOTs are supported (channels in file order).
    """
    mocap = Bvh(Path(path).read_text())
    frames = np.array(mocap.frames, dtype=np.float64)
    assert frames.shape[0] == mocap.nframes
    column = 0
    out = {}
    for root in mocap.root.filter('ROOT'):
        joints = []

        def walk(node, parent):
            nonlocal column
            chans = node['CHANNELS'][1:]
            joints.append((node.name, parent, np.array(node['OFFSET'], dtype=np.float64),
                           chans, column))
            column += len(chans)
            me = len(joints) - 1
            for child in node.filter('JOINT'):
                walk(child, me)

        walk(root, -1)
        t = frames.shape[0]
        pos = np.zeros((t, len(joints), 3))
        glob = np.zeros((t, len(joints), 3, 3))
        for idx, (_, parent, offset, chans, col) in enumerate(joints):
            trans = np.tile(offset, (t, 1))
            rot = np.broadcast_to(np.eye(3), (t, 3, 3))
            for n, ch in enumerate(chans):
                values = frames[:, col + n]
                if ch.endswith('position'):
                    trans[:, 'XYZ'.index(ch[0])] += values
                else:
                    assert ch.endswith('rotation')
                    rot = rot @ _rot(ch[0], values)
            if parent < 0:
                pos[:, idx], glob[:, idx] = trans, rot
            else:
                pos[:, idx] = pos[:, parent] + np.einsum('tij,tj->ti', glob[:, parent], trans)
                glob[:, idx] = glob[:, parent] @ rot
        out[root.name] = ([j[0] for j in joints], pos)
    assert column == frames.shape[1]
    return out, mocap.frame_time, mocap


@pytest.fixture(scope='module')
def motion_set():
    return load_motion_set(paths.find(paths.DEFAULT_DATA))


@pytest.fixture(scope='module')
def window(motion_set):
    """Return a 10 s window of a shipped salsa pair, as a Take."""
    take = next(t for t in motion_set.takes if t.name == TAKE)
    n = int(WINDOW_S * motion_set.fps)
    s = slice(200, 200 + n)
    return Take(take.name, take.positions[:, s], take.local_rot[:, s], take.skeletons)


def _in_joint_order(names, pos, prefix=''):
    index = [names.index(prefix + n) for n in JOINT_NAMES]
    return pos[:, index]


def test_hierarchy_layout(tmp_path, window):
    sk = window.skeletons[0]
    root, rot = window.positions[0, :5, 0], window.local_rot[0, :5]
    path = write_bvh(tmp_path / 'a.bvh', sk, root, rot, fps=30.0)
    _, frame_time, mocap = read_bvh_positions(path)
    text = path.read_text()
    assert text.startswith('HIERARCHY\nROOT pelvis\n')
    assert mocap.nframes == 5 and np.isclose(frame_time, 1.0 / 30.0, atol=1e-7)
    assert mocap.get_joints_names() == [JOINT_NAMES[j] for j in hierarchy_order()]
    assert mocap.joint_channels('pelvis') == [
        'Xposition', 'Yposition', 'Zposition', 'Zrotation', 'Xrotation', 'Yrotation']
    assert mocap.joint_offset('pelvis') == (0.0, 0.0, 0.0)
    for j in range(1, NUM_JOINTS):
        name = JOINT_NAMES[j]
        assert mocap.joint_channels(name) == ['Zrotation', 'Xrotation', 'Yrotation']
        assert np.allclose(mocap.joint_offset(name), sk.offsets_m[j] * 100.0, atol=1e-5)
    assert text.count('End Site') == 5  # feet, head, wrists


def test_real_window_through_ik_reparses_within_1cm(tmp_path, window, motion_set):
    """Data positions -> IK -> BVH -> independent parse and FK: the 10 s pair window."""
    seq = from_take(window, motion_set.fps)
    files = sequence_to_bvh(seq, tmp_path / 'out')
    assert [f.name for f in files] == ['cmu60.bvh', 'cmu61.bvh']
    for c, path in enumerate(files):
        parsed, frame_time, _ = read_bvh_positions(path)
        names, pos = parsed['pelvis']
        pos = _in_joint_order(names, pos) / 100.0  # centimetres
        err = np.linalg.norm(pos - window.positions[c], axis=-1)
        assert pos.shape == (300, NUM_JOINTS, 3)
        assert err.max() < 0.01
        # Measured: 2e-7 m; IK is exact on the data's own skeleton (float32 positions).
        assert err.max() < 1e-5


def test_exact_rotations_in_metres_reparse(tmp_path, window, motion_set):
    seq = from_take(window, motion_set.fps)
    files = sequence_to_bvh(seq, str(tmp_path / 'take_{index}_{name}.bvh'), units='m',
                            skeletons=window.skeletons, local_rot=window.local_rot)
    assert [f.name for f in files] == ['take_0_cmu60.bvh', 'take_1_cmu61.bvh']
    for c, path in enumerate(files):
        names, pos = read_bvh_positions(path)[0]['pelvis']
        err = np.linalg.norm(_in_joint_order(names, pos) - window.positions[c], axis=-1)
        assert err.max() < 1e-4


def test_single_file_has_one_root_per_character(tmp_path, window, motion_set):
    seq = from_take(window, motion_set.fps)
    seq.positions = seq.positions[:, :40]
    files = sequence_to_bvh(seq, tmp_path / 'pair.bvh', per_character_files=False)
    assert len(files) == 1
    parsed, _, _ = read_bvh_positions(files[0])
    assert sorted(parsed) == ['cmu60_pelvis', 'cmu61_pelvis']
    for c, cid in enumerate(seq.character_ids):
        names, pos = parsed[f'{cid}_pelvis']
        pos = _in_joint_order(names, pos, prefix=f'{cid}_') / 100.0
        assert np.linalg.norm(pos - window.positions[c, :40], axis=-1).max() < 1e-4


def test_noisy_model_like_positions(tmp_path, window):
    """Positions that do not fit the skeleton: the BVH reproduces FK(IK(p)) exactly."""
    rng = np.random.default_rng(3)
    sk = window.skeletons[1]
    noisy = window.positions[1, :90] + rng.normal(scale=0.015, size=(90, NUM_JOINTS, 3))
    seq = MotionSequence(positions=noisy[None], fps=30.0, character_ids=['model'],
                         skeleton_offsets=sk.offsets_m[None])
    (path,) = sequence_to_bvh(seq, tmp_path / 'model.bvh')
    assert path == tmp_path / 'model.bvh'
    names, pos = read_bvh_positions(path)[0]['pelvis']
    pos = _in_joint_order(names, pos) / 100.0
    fk = forward_kinematics(sk, *inverse_kinematics(sk, noisy.astype(np.float32)))
    assert np.linalg.norm(pos - fk, axis=-1).max() < 1e-4
    # The IK fit stays near the noisy input (2.6 cm rms noise per joint; measured 4 cm
    # mean, as errors of bone directions accumulate along the chains).
    assert np.linalg.norm(pos - noisy, axis=-1).mean() < 0.06


def test_euler_continuity_through_gimbal_lock():
    t = np.linspace(0.0, 1.0, 201)
    # X passes exactly through +90 degrees at frame 100; Y keeps turning past 180.
    ang = np.stack([2.0 * np.sin(3 * t), np.pi / 2 + (t - 0.5), 4.0 * t], -1)
    mats = euler_to_matrix(ang, 'zxy')
    out = continuous_euler(mats[:, None])[:, 0]
    assert np.abs(euler_to_matrix(out, 'zxy') - mats).max() < 1e-12
    assert np.abs(np.diff(out, axis=0)).max() < 0.05
    spin = continuous_euler(euler_to_matrix(
        np.stack([0 * t, 0 * t, 8.0 * t], -1), 'zxy')[:, None])[:, 0]
    assert np.allclose(spin[:, 2], 8.0 * t)  # beyond pi, no wrap jumps


def test_character_paths():
    assert character_paths('out', ['a', 'b']) == [Path('out/a.bvh'), Path('out/b.bvh')]
    assert character_paths('x.bvh', ['a']) == [Path('x.bvh')]
    assert character_paths('x.bvh', ['a', 'b/c']) == [Path('x_a.bvh'), Path('x_b_c.bvh')]
    assert character_paths('m_{index}.bvh', ['a', 'b']) == [Path('m_0.bvh'), Path('m_1.bvh')]
    # Ids that collide once made file-safe get their index in front.
    assert character_paths('out', ['a/b', 'a_b']) == [Path('out/0_a_b.bvh'),
                                                      Path('out/1_a_b.bvh')]


def test_bad_input_raises(tmp_path, window):
    sk = window.skeletons[0]
    rot = window.local_rot[0, :3]
    with pytest.raises(ValueError):
        write_bvh(tmp_path / 'a.bvh', sk, np.zeros((4, 3)), rot, fps=30.0)
    with pytest.raises(ValueError):
        write_bvh(tmp_path / 'a.bvh', sk, np.zeros((3, 3)), rot, fps=0.0)
    with pytest.raises(ValueError):
        write_bvh(tmp_path / 'a.bvh', sk, np.zeros((3, 3)), rot, fps=30.0, units='inch')
    pos = np.full((1, 3, NUM_JOINTS, 3), np.nan, np.float32)
    seq = MotionSequence(positions=pos, fps=30.0, character_ids=['a'])
    with pytest.raises(ValueError, match='non-finite'):
        sequence_to_bvh(seq, tmp_path / 'n')
    seq = MotionSequence(positions=np.zeros((2, 3, NUM_JOINTS, 3)), fps=30.0,
                         character_ids=['a', 'b'])
    with pytest.raises(ValueError, match='.bvh'):
        sequence_to_bvh(seq, tmp_path / 'folder', per_character_files=False)
