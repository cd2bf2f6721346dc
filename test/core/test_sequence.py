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

"""The multi-character sequence file (``mcis-sequence`` version 1)."""

from mcis_ros.core import paths
from mcis_ros.core.motion.dataset import load_motion_set
from mcis_ros.core.motion.sequence import (
    FORMAT, FORMAT_VERSION, from_take, MotionSequence, SequenceError)
from mcis_ros.core.motion.skeleton import default_offsets_m
import numpy as np
import pytest


def _sequence(c=3, t=12, **kw):
    rng = np.random.default_rng(0)
    args = {
        'positions': rng.normal(size=(c, t, 22, 3)), 'fps': 30.0,
        'character_ids': [f'char{i}' for i in range(c)], 'virtual': [False, False, True][:c],
        'skeleton_offsets': np.stack([default_offsets_m() * (1 + 0.1 * i) for i in range(c)]),
        'clip_starts': [0, 5], 'partners': [[1, 0, -1], [2, -1, 0]],
        'clusters': [[0, 0, -1], [1, -1, 1]],
        'active': [[True, True, False], [True, False, True]],
        'meta': {'seed': 3, 'note': 'test'}}
    args.update(kw)
    return MotionSequence(**args)


def test_save_load_round_trip(tmp_path):
    seq = _sequence()
    path = tmp_path / 'seq.npz'
    seq.save(path)
    with np.load(path, allow_pickle=False) as f:
        assert str(f['format']) == FORMAT and int(f['format_version']) == FORMAT_VERSION
        assert f['positions'].dtype == np.float32
    back = MotionSequence.load(path)
    assert back.num_characters == 3 and back.num_frames == 12 and back.fps == 30.0
    assert back.character_ids == ['char0', 'char1', 'char2']
    assert np.array_equal(back.positions, seq.positions)  # float32 on both sides
    for name in ('virtual', 'skeleton_offsets', 'clip_starts', 'partners', 'clusters',
                 'active'):
        assert np.array_equal(getattr(back, name), getattr(seq, name)), name
    assert back.meta == {'seed': 3, 'note': 'test'}
    assert [back.clip_of_frame(f) for f in (0, 4, 5, 11)] == [0, 0, 1, 1]


def test_defaults_make_one_clip_with_everybody_active():
    seq = MotionSequence(np.zeros((2, 4, 22, 3)), 30.0, ['a', 'b'])
    assert seq.clip_starts.tolist() == [0]
    assert seq.partners.tolist() == [[-1, -1]] and seq.clusters.tolist() == [[-1, -1]]
    assert seq.active.tolist() == [[True, True]] and seq.virtual.tolist() == [False, False]
    assert np.allclose(seq.skeleton_offsets[1], default_offsets_m())
    assert seq.meta == {}


@pytest.mark.parametrize('changes, message', [
    ({'positions': np.zeros((3, 12, 21, 3))}, r'positions must be \(C, T, 22, 3\)'),
    ({'positions': np.zeros((12, 22, 3))}, 'positions must be'),
    ({'character_ids': ['a', 'a', 'b']}, 'character_ids must be C unique names'),
    ({'character_ids': ['a', 'b']}, 'character_ids must be C unique names'),
    ({'fps': 0.0}, 'fps must be > 0'),
    ({'partners': [[1, 0, -1]]}, r'partners must be \(K=2, C=3\)'),
    ({'active': np.ones((2, 2), bool)}, 'active must be'),
    ({'virtual': [True, False]}, 'virtual must be'),
    ({'skeleton_offsets': np.zeros((3, 21, 3))}, 'skeleton_offsets'),
    ({'clip_starts': [1, 5]}, 'clip_starts must start at 0 and increase'),
    ({'clip_starts': [0, 0]}, 'clip_starts must start at 0 and increase'),
], ids=['joints', 'ndim', 'duplicate-ids', 'id-count', 'fps', 'partners', 'active', 'virtual',
        'offsets', 'clip-start', 'clip-order'])
def test_validation_errors(changes, message):
    with pytest.raises(SequenceError, match=message):
        _sequence(**changes)


def _rewrite(tmp_path, **changes):
    good = tmp_path / 'good.npz'
    _sequence().save(good)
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


def test_load_errors(tmp_path):
    text = tmp_path / 'text.npz'
    text.write_text('hello')
    with pytest.raises(SequenceError, match=r'text\.npz: not a readable sequence file'):
        MotionSequence.load(text)
    with pytest.raises(SequenceError, match=r'nope\.npz: not a readable sequence file'):
        MotionSequence.load(tmp_path / 'nope.npz')
    with pytest.raises(SequenceError, match='not an mcis-sequence file'):
        MotionSequence.load(_rewrite(tmp_path, format=np.str_('something-else')))
    with pytest.raises(SequenceError, match='format version 9, this code reads 1'):
        MotionSequence.load(_rewrite(tmp_path, format_version=np.int64(9)))
    with pytest.raises(SequenceError, match="missing key 'positions'"):
        MotionSequence.load(_rewrite(tmp_path, positions=None))
    with pytest.raises(SequenceError, match='partners must be'):
        MotionSequence.load(_rewrite(tmp_path, partners=np.zeros((2, 2), np.int64)))
    # A processed data set is not a sequence.
    with pytest.raises(SequenceError, match='not an mcis-sequence file'):
        MotionSequence.load(paths.find(paths.DEFAULT_DATA))


def test_from_take(tmp_path):
    take = load_motion_set(paths.find(paths.DEFAULT_DATA)).subset(['60_10+61_10']).takes[0]
    seq = from_take(take, 30.0)
    assert seq.character_ids == ['cmu60', 'cmu61']
    assert seq.positions.shape == (2, 431, 22, 3)
    assert np.allclose(seq.positions, take.positions, atol=1e-6)
    assert np.allclose(seq.skeleton_offsets, [s.offsets_m for s in take.skeletons], atol=1e-7)
    assert seq.clip_starts.tolist() == [0] and seq.partners.tolist() == [[1, 0]]
    assert seq.clusters.tolist() == [[0, 0]] and seq.active.tolist() == [[True, True]]
    assert seq.meta == {'source': 'data', 'take': '60_10+61_10'}
    assert from_take(take, 30.0, ['x', 'y']).character_ids == ['x', 'y']
    assert from_take(take, 30.0, ['x', 'x']).character_ids == ['a', 'b']  # not unique
    seq.save(tmp_path / 'take.npz')
    assert MotionSequence.load(tmp_path / 'take.npz').meta['take'] == '60_10+61_10'
