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
InterHuman import on synthetic files that follow the documented layout.

InterHuman itself cannot ship (CC BY-NC-SA), so each test writes a small folder in tmp_path:
positions are FK of a default-shaped skeleton (person 2 scaled by 0.92) under smooth random
rotations, written Z up into the 492-column layout with the 6D rotation columns filled in
InterGen's layout and the hand columns zero.
"""

import json

from mcis_ros.cli.main import main
from mcis_ros.core.motion import interhuman
from mcis_ros.core.motion.dataset import load_motion_set, load_split
from mcis_ros.core.motion.kinematics import forward_kinematics, global_from_local
from mcis_ros.core.motion.rotations import axis_angle_to_matrix, matrix_to_6d, yaw_matrix
from mcis_ros.core.motion.skeleton import default_offsets_m, NUM_JOINTS, PARENTS, Skeleton
import numpy as np
import pytest

FRAMES = 90
SCALES = (1.0, 0.92)
DANCE = ['Two people dance a slow waltz.', 'They are dancing together, holding hands.',
         'DANCING in a circle with a partner.']
WALK = ['One person walks towards the other.', 'A person walks and waves.',
        'Someone strolls past in abundance of time.']
ONE_DANCE = ['A person waves at the other.', 'They shake hands.', 'Then they danced briefly.']


def _person(rng, frames, scale, start_xz, heading, speed):
    """Return (skeleton, Y-up positions (T, 22, 3), local rotations) of one synthetic person."""
    t = np.arange(frames) / 30.0
    freq = rng.uniform(0.3, 1.2, (NUM_JOINTS, 3, 2))
    phase = rng.uniform(0.0, 2.0 * np.pi, (NUM_JOINTS, 3, 2))
    aa = 0.2 * np.sin(2.0 * np.pi * freq[None] * t[:, None, None, None] + phase[None]).sum(-1)
    aa[:, 0] *= 0.3
    aa[:, [4, 5], 0] = 0.5 + 0.4 * np.sin(2.0 * np.pi * t[:, None] + phase[None, [4, 5], 0, 0])
    rot = axis_angle_to_matrix(aa)
    rot[:, 0] = yaw_matrix(heading + 0.4 * t) @ rot[:, 0]
    root = np.zeros((frames, 3))
    root[:, 0] = start_xz[0] + speed * t * np.sin(heading)
    root[:, 1] = 0.9 * scale
    root[:, 2] = start_xz[1] + speed * t * np.cos(heading)
    skeleton = Skeleton(default_offsets_m() * scale)
    return skeleton, forward_kinematics(skeleton, root, rot), rot


def _pair(seed, frames=FRAMES):
    rng = np.random.default_rng(seed)
    return [_person(rng, frames, SCALES[0], (0.0, 0.0), 0.3, 0.6),
            _person(rng, frames, SCALES[1], (0.4, 1.2), 0.3 + np.pi, 0.5)]


def _rows(positions, local_rot):
    """Write one person in InterHuman's (T, 492) layout, Z up, float32."""
    rows = np.zeros((positions.shape[0], interhuman.ROW_DIM), dtype=np.float32)
    rows[:, interhuman.BODY_COLUMNS] = interhuman.y_up_to_z_up(positions).reshape(-1, 66)
    rows[:, interhuman.ROT6D_COLUMNS] = matrix_to_6d(local_rot[:, 1:]).reshape(-1, 126)
    return rows


def _floored(positions):
    out = positions.copy()
    out[..., 1] -= np.percentile(positions[..., 1].min(-1), 1.0)
    return out


def _write_clip(root, clip_id, seed, captions=None, frames=FRAMES, person2=True, nan=False):
    pair = _pair(seed, frames)
    for k, (_, pos, rot) in enumerate(pair):
        if k == 1 and not person2:
            continue
        rows = _rows(pos, rot)
        if nan:
            rows[frames // 2, 5] = np.nan
        np.save(root / 'motions_processed' / f'person{k + 1}' / f'{clip_id}.npy', rows)
    if captions is not None:
        (root / 'annots' / f'{clip_id}.txt').write_text('\n'.join(captions) + '\n')
    return pair


@pytest.fixture(scope='module')
def data_root(tmp_path_factory):
    """Build a synthetic InterHuman folder; return (root, {clip id: synthetic pair})."""
    root = tmp_path_factory.mktemp('interhuman')
    for sub in ('motions_processed/person1', 'motions_processed/person2', 'annots'):
        (root / sub).mkdir(parents=True)
    pairs = {
        '1': _write_clip(root, '1', 1, DANCE),
        '2': _write_clip(root, '2', 2, WALK),
        '7': _write_clip(root, '7', 7, ONE_DANCE),
        '8': _write_clip(root, '8', 8, DANCE),  # ignored
    }
    _write_clip(root, '3', 3, DANCE, person2=False)
    _write_clip(root, '4', 4, DANCE, frames=30)
    _write_clip(root, '5', 5, DANCE, nan=True)
    _write_clip(root, '6', 6, None)
    (root / 'annots' / '38(1).txt').write_text('stray file\n')
    (root / 'train.txt').write_text('1\n2\n3\n8\n')
    (root / 'val.txt').write_text('7\n')
    (root / 'test.txt').write_text('4\n5\n')
    (root / 'ignore_list.txt').write_text('8\n')
    return root, pairs


def test_axis_change_maps_z_up_to_y_up():
    p = np.array([1.0, 2.0, 3.0])
    assert np.allclose(interhuman.z_up_to_y_up(p), [1.0, 3.0, -2.0])
    assert np.allclose(interhuman.y_up_to_z_up(interhuman.z_up_to_y_up(p)), p)
    # Right-handed: a proper rotation, not a reflection.
    assert np.isclose(np.linalg.det(interhuman.Z_UP_TO_Y_UP), 1.0)


def test_synthetic_rows_use_the_intergen_6d_layout():
    _, pos, rot = _pair(0, 5)[0]
    rows = _rows(pos, rot)
    # Column 0 of the local rotation is (v0, v2, v4), column 1 is (v1, v3, v5).
    knee = rows[:, 186 + 6 * 3:186 + 6 * 4]
    assert np.allclose(knee[:, 0::2], rot[:, 4, :, 0], atol=1e-6)
    assert np.allclose(knee[:, 1::2], rot[:, 4, :, 1], atol=1e-6)


def _varying_bones(rng, skeleton, rot, root, rel):
    """FK with every bone's length varying smoothly by about ``rel`` per frame."""
    frames = rot.shape[0]
    t = np.arange(frames) / 30.0
    phase = rng.uniform(0.0, 2.0 * np.pi, NUM_JOINTS)
    stretch = 1.0 + rel * np.sin(2.0 * np.pi * 0.7 * t[:, None] + phase[None])
    glob = global_from_local(rot)
    pos = np.zeros((frames, NUM_JOINTS, 3))
    pos[:, 0] = root
    for j in range(1, NUM_JOINTS):
        off = skeleton.offsets_m[j] * stretch[:, j:j + 1]
        pos[:, j] = pos[:, PARENTS[j]] + np.einsum('tij,tj->ti', glob[:, PARENTS[j]], off)
    return pos


def test_fk_of_fitted_skeleton_reproduces_positions():
    rng = np.random.default_rng(11)
    skeleton, pos, rot = _pair(11)[1]
    # Rigid source (what SMPL FK gives): exact up to float error (measured 3e-15 m), and the
    # pelvis orientation is recovered exactly; twist elsewhere follows the IK's own rules.
    fitted, fk, local_rot = interhuman.convert_person(pos, 'p')
    assert np.abs(fitted.bone_lengths_m - skeleton.bone_lengths_m).max() < 1e-6
    assert np.linalg.norm(fk - _floored(pos), axis=-1).max() < 1e-6
    assert np.allclose(local_rot[:, 0], rot[:, 0], atol=1e-9)
    # Bone lengths varying +-1 % per frame: measured mean 2.0 mm, max 7.8 mm (seed 11);
    # the error adds up along each chain, so ankles and feet carry the most (7.7, 7.8 mm).
    wobbly = _varying_bones(rng, skeleton, rot, pos[:, 0], 0.01)
    _, fk, _ = interhuman.convert_person(wobbly, 'p')
    err = np.linalg.norm(fk - _floored(wobbly), axis=-1)
    assert err.mean() < 0.004 and err.max() < 0.012
    # Independent 5 mm jitter on every joint is harsher (each bone's direction is off too):
    # measured mean 1.2 cm, max 4.0 cm.
    jitter = pos + rng.normal(0.0, 0.005, pos.shape)
    _, fk, _ = interhuman.convert_person(jitter, 'p')
    err = np.linalg.norm(fk - _floored(jitter), axis=-1)
    assert err.mean() < 0.02 and err.max() < 0.06


def test_import_with_caption_filter(data_root, tmp_path, capsys):
    root, pairs = data_root
    out = tmp_path / 'dance.npz'
    assert main(['data', 'import-interhuman', str(root), '--out', str(out),
                 '--captions', r'\bdanc\w*']) == 0
    printed = capsys.readouterr().out
    assert 'kept 2 of 8 clips' in printed
    assert '1 caption filter' in printed and '1 missing person2 file' in printed
    motion_set = load_motion_set(out)
    assert [t.name for t in motion_set.takes] == ['1', '7']
    assert motion_set.fps == 30.0 and motion_set.data_version == interhuman.DATA_VERSION
    for take in motion_set.takes:
        assert take.num_frames == FRAMES
        for k, (skeleton, pos, _) in enumerate(pairs[take.name]):
            got = take.positions[k]
            # Y up: pelvis about 0.9 m * scale above the floor, floor at the 1st percentile.
            assert 0.8 * SCALES[k] < np.median(got[:, 0, 1]) < 1.0 * SCALES[k]
            assert abs(np.percentile(got[..., 1].min(-1), 1.0)) < 0.005
            # Positions after the float16 rotation round trip: measured mean 0.1 mm, max
            # 0.5 mm (the brief's bound is 1 cm); the IK/FK part alone is below 1e-6 m.
            err = np.linalg.norm(got - _floored(pos), axis=-1)
            assert err.max() < 0.002
            # The pair stays in its shared world frame (x and z are not re-centred).
            assert np.allclose(got[:, 0, [0, 2]], pos[:, 0, [0, 2]], atol=0.005)
            assert np.allclose(take.skeletons[k].bone_lengths_m, skeleton.bone_lengths_m,
                               atol=5e-4)
    split = load_split(tmp_path / 'dance_split.json')
    assert (split['train'], split['val'], split['test']) == (['1'], ['7'], [])
    captions = json.loads((tmp_path / 'dance_captions.json').read_text())
    assert captions['1'] == DANCE and captions['7'] == ONE_DANCE


def test_min_caption_matches_and_limit(data_root, tmp_path):
    root, _ = data_root
    result = interhuman.import_interhuman(root, captions=r'\bdanc\w*', min_caption_matches=2)
    assert result.kept == ['1']
    assert result.skipped[interhuman.CAPTION_FILTER] == ['2', '7']
    assert main(['data', 'import-interhuman', str(root), '--out', str(tmp_path / 'a.npz'),
                 '--limit', '1']) == 0
    assert [t.name for t in load_motion_set(tmp_path / 'a.npz').takes] == ['1']


def test_import_all_counts_every_skip_reason(data_root, tmp_path):
    root, _ = data_root
    result = interhuman.import_interhuman(root)
    assert result.kept == ['1', '2', '7']
    assert result.skipped == {
        interhuman.NO_PERSON2: ['3'], interhuman.TOO_SHORT: ['4'],
        interhuman.NON_FINITE: ['5'], interhuman.NO_ANNOTS: ['6'], interhuman.IGNORED: ['8']}
    assert result.split == {'train': ['1', '2'], 'val': ['7'], 'test': []}
    # A window of 30 frames keeps the 30-frame clip.
    assert '4' in interhuman.import_interhuman(root, min_frames=30).kept


def test_broken_files_are_skipped_not_fatal(tmp_path):
    root = tmp_path / 'ih'
    for sub in ('motions_processed/person1', 'motions_processed/person2', 'annots'):
        (root / sub).mkdir(parents=True)
    _write_clip(root, '1', 1, DANCE)
    (root / 'motions_processed' / 'person1' / '2.npy').write_bytes(b'not numpy')
    (root / 'motions_processed' / 'person2' / '2.npy').write_bytes(b'not numpy')
    (root / 'annots' / '2.txt').write_text('a dance\n')
    np.save(root / 'motions_processed' / 'person1' / '3.npy', np.zeros((60, 66), np.float32))
    np.save(root / 'motions_processed' / 'person2' / '3.npy', np.zeros((60, 66), np.float32))
    (root / 'annots' / '3.txt').write_text('a dance\n')
    rows = _rows(*_pair(4)[0][1:])
    np.save(root / 'motions_processed' / 'person1' / '4.npy', rows)
    np.save(root / 'motions_processed' / 'person2' / '4.npy', rows[:-1])
    (root / 'annots' / '4.txt').write_text('\n\n')
    (root / 'annots' / '5.txt').write_text('a dance\n')
    np.save(root / 'motions_processed' / 'person1' / '5.npy', rows)
    np.save(root / 'motions_processed' / 'person2' / '5.npy', rows[:-1])
    result = interhuman.import_interhuman(root)
    assert result.kept == ['1']
    assert result.skipped == {interhuman.UNREADABLE: ['2', '3'], interhuman.NO_ANNOTS: ['4'],
                              interhuman.LENGTH_MISMATCH: ['5']}
    assert result.split is None
    assert main(['data', 'import-interhuman', str(root), '--out',
                 str(tmp_path / 'o.npz')]) == 0
    assert not (tmp_path / 'o_split.json').exists()


def test_bad_paths_and_arguments_exit_2(data_root, tmp_path, capsys):
    root, _ = data_root
    out = str(tmp_path / 'x.npz')
    assert main(['data', 'import-interhuman', str(tmp_path / 'missing'), '--out', out]) == 2
    assert 'InterHuman folder not found' in capsys.readouterr().err
    assert main(['data', 'import-interhuman', str(tmp_path), '--out', out]) == 2
    assert 'motions_processed/person1' in capsys.readouterr().err
    assert main(['data', 'import-interhuman', str(root), '--out', out, '--captions', '(']) == 2
    assert main(['data', 'import-interhuman', str(root), '--out', out,
                 '--captions', 'no such caption']) == 2
    assert 'no clip kept' in capsys.readouterr().err
    assert main(['data', 'import-interhuman', str(root), '--out', str(tmp_path / 'x.txt')]) == 2
    assert main(['data', 'import-interhuman', str(root), '--out', out,
                 '--min-caption-matches', '2']) == 2
    with pytest.raises(SystemExit) as exc:
        main(['data', 'import-interhuman', str(root), '--out', out, '--limit', '0'])
    assert exc.value.code == 2
    assert not (tmp_path / 'x.npz').exists()
