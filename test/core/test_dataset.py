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

"""The processed motion-set file, the shipped salsa set and split, windows, ``mcis data``."""

import json
from pathlib import Path

from mcis_ros.cli.main import main
from mcis_ros.core import paths
from mcis_ros.core.motion import salsa
from mcis_ros.core.motion.dataset import (
    DatasetError, load_motion_set, load_split, MotionSet, save_motion_set, Take,
    WindowSampler)
from mcis_ros.core.motion.kinematics import forward_kinematics
from mcis_ros.core.motion.representation import FEATURE_DIM
from mcis_ros.core.motion.rotations import axis_angle_to_matrix
from mcis_ros.core.motion.skeleton import default_offsets_m, NUM_JOINTS, Skeleton
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
RAW = ROOT.parent / 'shared' / 'data' / 'cmu_mocap' / 'asfamc'
needs_raw = pytest.mark.skipif(
    not (RAW / '60.asf').is_file(),
    reason=f'raw CMU salsa files not found in {RAW} (../shared beside the repo)')
WINDOW = 40


@pytest.fixture(autouse=True)
def _shipped_files_only(monkeypatch):
    monkeypatch.delenv('MCIS_ROS_SHARE', raising=False)


@pytest.fixture(scope='module')
def shipped():
    return load_motion_set(paths.find(paths.DEFAULT_DATA))


@pytest.fixture(scope='module')
def split():
    return load_split(paths.find(paths.DEFAULT_SPLIT))


def _synthetic_take(seed, frames=50, name='t', skeletons=None):
    rng = np.random.default_rng(seed)
    sks = skeletons or [Skeleton(default_offsets_m(), name='s')] * 2
    rot = axis_angle_to_matrix(rng.normal(size=(2, frames, NUM_JOINTS, 3)) * 0.5)
    root = np.cumsum(rng.normal(size=(2, frames, 3)) * 0.01, axis=1) + [0.0, 0.9, 0.0]
    pos = np.stack([forward_kinematics(sks[p], root[p], rot[p]) for p in range(2)])
    return Take(name, pos, rot, sks, (3, 99))


def _saved(tmp_path, **changes):
    """Write a valid file, then rewrite it with some keys changed (None: dropped)."""
    good = tmp_path / 'good.npz'
    save_motion_set(MotionSet([_synthetic_take(0)], 30.0, 'test-v1'), good)
    with np.load(good, allow_pickle=False) as f:
        data = {k: f[k] for k in f.files}
    for k, v in changes.items():
        if v is None:
            data.pop(k)
        else:
            data[k] = v
    bad = tmp_path / 'bad.npz'
    np.savez(bad, **data)
    return bad


def test_save_load_round_trip(tmp_path):
    short = Skeleton(default_offsets_m() * 0.9, name='short')
    tall = Skeleton(default_offsets_m() * 1.1, name='tall', hinge_axes=np.tile([0, 0, 1.0],
                                                                               (4, 1)))
    takes = [_synthetic_take(1, 50, 'a', [short, tall]),
             _synthetic_take(2, 30, 'b', [tall, short])]
    path = tmp_path / 'set.npz'
    save_motion_set(MotionSet(takes, 30.0, 'test-v1'), path)
    with np.load(path, allow_pickle=False) as f:
        assert f['local_rot'].dtype == np.float16 and f['root_pos'].dtype == np.float32
        assert f['subject_names'].tolist() == ['short', 'tall']  # one skeleton per subject
        assert f['person_subject'].tolist() == [[0, 1], [1, 0]]
        assert f['root_pos'].shape == (80, 2, 3) and f['local_rot'].shape == (80, 2, 22, 4)
        assert 'positions' not in f.files
    back = load_motion_set(path)
    assert back.fps == 30.0 and back.data_version == 'test-v1' and back.num_frames == 80
    for orig, got in zip(takes, back.takes):
        assert got.name == orig.name and got.source_frames == (3, 99)
        assert got.positions.shape == orig.positions.shape
        err = np.linalg.norm(got.positions - orig.positions, axis=-1)
        assert err.max() < 1e-3  # float16 rotations: measured 0.6 mm max, 0.1 mm mean
        assert np.abs(got.positions[:, :, 0] - orig.positions[:, :, 0]).max() < 1e-6
        assert np.abs(got.local_rot - orig.local_rot).max() < 5e-3
        for a, b in zip(got.skeletons, orig.skeletons):
            assert a.name == b.name
            assert np.allclose(a.offsets_m, b.offsets_m, atol=1e-7)
            assert np.allclose(a.hinge_axes, b.hinge_axes, atol=1e-7)


def test_shipped_takes_survive_a_second_round_trip(tmp_path, shipped):
    sub = shipped.subset(['60_10+61_10', '60_12+61_12'])
    save_motion_set(sub, tmp_path / 'again.npz')
    back = load_motion_set(tmp_path / 'again.npz')
    for a, b in zip(sub.takes, back.takes):
        assert np.linalg.norm(a.positions - b.positions, axis=-1).max() < 1e-3


@pytest.mark.parametrize('changes, message', [
    ({'local_rot': None, 'fps': None}, 'missing keys fps, local_rot'),
    ({'format_version': np.int64(2)}, 'format version 2, this code reads 1'),
    ({'trial_lengths': np.array([49])}, 'array shapes do not match trial_lengths'),
], ids=['missing-keys', 'wrong-version', 'wrong-lengths'])
def test_bad_files_raise_dataset_error(tmp_path, changes, message):
    bad = _saved(tmp_path, **changes)
    with pytest.raises(DatasetError) as info:
        load_motion_set(bad)
    assert str(info.value).startswith(str(bad)) and message in str(info.value)


def test_unreadable_files_raise_dataset_error(tmp_path):
    text = tmp_path / 'text.npz'
    text.write_text('not a zip file')
    with pytest.raises(DatasetError, match=r'text\.npz: not a readable processed motion file'):
        load_motion_set(text)
    with pytest.raises(DatasetError, match=r'missing\.npz: not a readable'):
        load_motion_set(tmp_path / 'missing.npz')
    # A pickled object array is refused, not unpickled.
    pickled = tmp_path / 'pickled.npz'
    np.savez(pickled, format_version=np.array([{'a': 1}], dtype=object))
    with pytest.raises(DatasetError, match='not a readable'):
        load_motion_set(pickled)


def test_shipped_set_stats(shipped):
    stats = shipped.stats()
    assert stats['pairs'] == 15 and stats['fps'] == 30.0 and stats['feature_dim'] == FEATURE_DIM
    assert stats['frames'] > 12000 and stats['frames'] == shipped.num_frames  # 13416
    assert stats['seconds'] == pytest.approx(stats['frames'] / 30.0, abs=0.01)
    assert stats['data_version'] == salsa.DATA_VERSION
    assert [t.name for t in shipped.takes] == [salsa.take_name(n) for n in range(1, 16)]
    for take in shipped.takes:
        assert take.num_frames > WINDOW + 1
        assert take.positions.shape == (2, take.num_frames, 22, 3)
        assert np.all(np.isfinite(take.positions))
        assert [s.name for s in take.skeletons] == ['cmu60', 'cmu61']
        # Floors at y = 0 per person and take (measured 1st percentiles within 5 mm).
        for p in range(2):
            assert abs(np.percentile(take.positions[p, :, :, 1].min(-1), 1)) < 0.01
        # Trimmed to the together phase (pelvises within 1.5 m; gaps up to 0.5 s allowed).
        apart = take.positions[0, :, 0] - take.positions[1, :, 0]
        d = np.linalg.norm(apart[:, [0, 2]], axis=-1)
        assert np.median(d) < 0.8 and np.mean(d > salsa.TRIM_DISTANCE_M) < 0.05


def test_shipped_split(shipped, split):
    names = {t.name for t in shipped.takes}
    train, val, test = (set(split[k]) for k in ('train', 'val', 'test'))
    assert len(test) >= 2 and len(val) >= 1 and len(train) >= 10
    assert not (train & val) and not (train & test) and not (val & test)
    assert train | val | test == names  # whole takes, every one used once
    sizes = [len(split[k]) for k in ('train', 'val', 'test')]
    assert sum(sizes) == len(train | val | test)  # no duplicates within a list
    # The split's names select takes from the set.
    assert [t.name for t in shipped.subset(split['test']).takes] == split['test']


def test_split_errors(tmp_path):
    path = tmp_path / 'split.json'
    path.write_text(json.dumps({'train': ['a', 'b'], 'val': ['c'], 'test': ['b']}))
    with pytest.raises(DatasetError, match='overlap'):
        load_split(path)
    path.write_text(json.dumps({'train': ['a'], 'val': []}))
    with pytest.raises(DatasetError, match="list under 'test'"):
        load_split(path)
    path.write_text('{not json')
    with pytest.raises(DatasetError, match='not a readable split file'):
        load_split(path)
    with pytest.raises(DatasetError, match='not in the data set: nope'):
        MotionSet([_synthetic_take(0)], 30.0).subset(['t', 'nope'])


def test_window_sampler_shapes_and_determinism(shipped):
    sub = shipped.subset(['60_10+61_10', '60_12+61_12'])
    sampler = WindowSampler(sub, WINDOW, seed=7)
    assert len(sampler) == 2 * (431 - WINDOW + 714 - WINDOW)  # mirrored copies included
    assert len(WindowSampler(sub, WINDOW, mirror=False)) == 431 - WINDOW + 714 - WINDOW
    batch = sampler.sample(6)
    assert batch.shape == (6, WINDOW, 2, 262) and batch.dtype == np.float32
    again = WindowSampler(sub, WINDOW, seed=7).sample(6)
    assert np.array_equal(batch, again)
    assert not np.array_equal(batch, WindowSampler(sub, WINDOW, seed=8).sample(6))
    assert not np.array_equal(batch, sampler.sample(6))  # the stream moves on
    # Slot 0 is always at the origin of the canonical frame at the first frame.
    assert np.allclose(batch[:, 0, 0, [0, 2]], 0.0, atol=1e-6)
    # Swapping the persons swaps who is in slot 0 (heights do not depend on the frame).
    starts = sampler.starts[[0, 100, 500]]
    plain = sampler.windows(starts, np.zeros(3, bool))
    swapped = sampler.windows(starts, np.ones(3, bool))
    assert np.allclose(swapped[:, :, 0, 1:66:3], plain[:, :, 1, 1:66:3], atol=1e-6)
    assert np.allclose(swapped[:, 0, 0, [0, 2]], 0.0, atol=1e-6)
    # Windows never cross a take boundary: every window is one continuous motion.
    vel = plain[..., 66:132].reshape(3, WINDOW, 2, 22, 3)
    pos = plain[..., :66].reshape(3, WINDOW, 2, 22, 3)
    assert np.allclose(pos[:, 1:] - pos[:, :-1], vel[:, :-1], atol=1e-5)
    with pytest.raises(DatasetError, match='longer than the window'):
        WindowSampler(sub, 1000)
    with pytest.raises(ValueError):
        WindowSampler(sub, 0)


def test_all_windows_covers_both_orders(shipped):
    sub = shipped.subset(['60_10+61_10'])
    sampler = WindowSampler(sub, WINDOW, seed=0)
    chunks = list(sampler.all_windows(stride=50, batch=4))
    per_order = 2 * len(range(0, 431 - WINDOW, 50))  # original + mirrored
    assert sum(c.shape[0] for c in chunks) == 2 * per_order
    assert all(c.shape[1:] == (WINDOW, 2, 262) for c in chunks)


def test_together_range_on_hand_made_distances():
    """30 fps: gaps up to 15 frames are closed, 15 frames of margin come off each end."""
    fps = 30.0
    near, far = 0.8, 2.0

    def dist(*runs):
        return np.concatenate([np.full(n, d) for n, d in runs])

    assert salsa.together_range(dist((100, near)), fps) == (15, 85)
    # A 15-frame apart gap inside is closed ...
    assert salsa.together_range(dist((60, near), (15, far), (50, near)), fps) == (15, 110)
    # ... a 16-frame one is not: the longest together run wins.
    assert salsa.together_range(dist((50, near), (16, far), (84, near)), fps) == (81, 135)
    # Apart phases at the start and end are trimmed, the margin taken inside the run.
    assert salsa.together_range(dist((20, far), (80, near), (20, far)), fps) == (35, 85)
    # The threshold is inclusive (1.5 m counts as together).
    assert salsa.together_range(dist((40, 1.5), (10, 1.5001)), fps) == (15, 25)
    # Nothing together, or a run shorter than two margins: nothing kept.
    assert salsa.together_range(dist((50, far)), fps) == (0, 0)
    assert salsa.together_range(dist((10, far), (30, near), (10, far)), fps) == (0, 0)
    # At 60 fps the gap and margin double.
    assert salsa.together_range(dist((100, near), (30, far), (100, near)), 60.0) == (30, 200)


@needs_raw
def test_build_reproduces_the_shipped_takes(shipped):
    """Measured: positions within 0.65 mm (the shipped file's float16 rotations)."""
    built = salsa.build(RAW, takes=(10, 12))
    assert built.fps == 30.0 and built.data_version == salsa.DATA_VERSION
    for take in built.takes:
        ship = shipped.subset([take.name]).takes[0]
        assert take.num_frames == ship.num_frames
        assert tuple(take.source_frames) == tuple(ship.source_frames)
        assert np.linalg.norm(take.positions - ship.positions, axis=-1).max() < 1e-3
        for a, b in zip(take.skeletons, ship.skeletons):
            assert a.name == b.name and np.allclose(a.offsets_m, b.offsets_m, atol=1e-6)
    assert [t.num_frames for t in built.takes] == [431, 714]
    with pytest.raises(FileNotFoundError, match='60.asf'):
        salsa.build(RAW / 'nowhere', takes=(1,))


def test_cli_data_stats_json(capsys, shipped):
    assert main(['data', 'stats', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['pairs'] == 15 and out['fps'] == 30.0 and out['feature_dim'] == 262
    assert out['frames'] == shipped.num_frames
    assert out['seconds'] == pytest.approx(out['frames'] / 30.0, abs=0.01)
    splits = out['splits']
    assert [splits[k]['pairs'] for k in ('train', 'val', 'test')] == [12, 1, 2]
    assert sum(splits[k]['frames'] for k in splits) == out['frames']


def test_cli_data_stats_text(capsys):
    assert main(['data', 'stats']) == 0
    text = capsys.readouterr().out
    assert 'pairs' in text and 'feature_dim    262' in text and 'test           2 pairs' in text


def test_cli_data_stats_missing_file_exits_2(tmp_path, capsys):
    assert main(['data', 'stats', str(tmp_path / 'none.npz')]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith('mcis data: error: ') and 'none.npz' in err
    assert len(err.splitlines()) == 1
    assert main(['data', 'stats', '--split', str(tmp_path / 'none.json')]) == 2
    assert 'none.json' in capsys.readouterr().err
