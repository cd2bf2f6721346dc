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

"""Resume files: a restored scene goes on as the one it was taken from, bad files refused."""

import json
from pathlib import Path
import time

from mcis_ros.core.config import SceneConfig
from mcis_ros.core.interaction import resume
from mcis_ros.core.interaction.scene import InteractionScene, plan_random, SceneError
from mcis_ros.core.sampler.clips import PairClipSampler
import numpy as np
import pytest
from safetensors.numpy import save_file

STEPS = 2  # cheap; the same code path as the live steps


@pytest.fixture(scope='module')
def sampler(shipped_bundle):
    return PairClipSampler(shipped_bundle, steps=STEPS)


@pytest.fixture(scope='module')
def running(sampler):
    """Return a scene a few clips in, with a join, a leave and re-groupings behind it."""
    scene = InteractionScene(sampler, SceneConfig(), seed=3, record=False)
    scene.reset(5)
    rng = np.random.default_rng(1)
    scene.step(plan_random(scene, rng))
    scene.add_character('guest', (2.0, 1.0, 0.5))
    scene.remove_character('c1')
    scene.step(plan_random(scene, rng))
    return scene


def test_a_restored_scene_generates_the_same_next_clips(sampler, running, tmp_path):
    path = tmp_path / 'scene.resume'
    resume.save(path, running.resume_state())
    other = InteractionScene(sampler, SceneConfig(), seed=99, record=False)
    other.restore(resume.load(path, max_age_s=60.0))
    assert list(other.characters) == list(running.characters)
    assert other.groups == running.groups and other.clusters == running.clusters
    assert other.clip_index == running.clip_index and other.frame == running.frame
    for cid, ch in running.characters.items():
        assert other.characters[cid].virtual == ch.virtual
        np.testing.assert_array_equal(other.characters[cid].skeleton.offsets_m,
                                      ch.skeleton.offsets_m)
    plan = {k: (i % 3) for i, k in enumerate(running.clusters)}
    for _ in range(2):
        a, b = running.step(plan), other.step(plan)
        assert a.clip_index == b.clip_index and a.start_frame == b.start_frame
        assert a.groups == b.groups
        for cid in a.positions:
            np.testing.assert_array_equal(a.positions[cid], b.positions[cid])
    # The id counters go on too: the next joins get the same fresh ids.
    assert running.add_character() == other.add_character()
    assert running._fresh_virtual_id() == other._fresh_virtual_id()


def test_pending_joins_are_resumed_and_spawned_as_before(sampler, tmp_path):
    """A join with a pose waits for the next step (pending): a resume file keeps it."""
    scene = InteractionScene(sampler, SceneConfig(), seed=4, record=False)
    scene.reset(4)
    scene.step()
    scene.add_character('guest', (2.0, 1.0, 0.5))
    scene.add_character('host', (-2.0, 1.0, 0.0))
    scene.remove_character('host')  # a pending one that left: a pending virtual one now
    assert 'guest' in scene.pending_ids
    path = tmp_path / 'scene.resume'
    resume.save(path, scene.resume_state())
    other = InteractionScene(sampler, SceneConfig(), seed=99, record=False)
    other.restore(resume.load(path, max_age_s=60.0))
    assert other.pending_ids == scene.pending_ids
    assert other.snapshot().to_json() == scene.snapshot().to_json()
    plan = {k: (i % 3) for i, k in enumerate(scene.clusters)}
    a, b = scene.step(plan), other.step(plan)
    assert a.groups == b.groups and other.pending_ids == scene.pending_ids == []
    assert 'guest' in a.positions
    for cid in a.positions:
        np.testing.assert_array_equal(a.positions[cid], b.positions[cid])


def _write(path, meta, arrays=None):
    save_file(arrays or {'x': np.zeros(1, np.float32)}, str(path),
              metadata={'state': json.dumps(meta)})


def test_bad_files_are_refused_with_the_reason(sampler, running, tmp_path):
    path = tmp_path / 'scene.resume'
    with pytest.raises(resume.ResumeError, match='cannot read'):
        resume.load(path)
    path.write_bytes(b'not safetensors at all')
    with pytest.raises(resume.ResumeError, match='not a safetensors file'):
        resume.load(path)
    _write(path, {'format': 'other'})
    with pytest.raises(resume.ResumeError, match='not an mcis-resume file'):
        resume.load(path)
    _write(path, {'format': resume.FORMAT, 'version': 99, 'saved_unix': time.time()})
    with pytest.raises(resume.ResumeError, match='version 99'):
        resume.load(path)
    resume.save(path, running.resume_state())
    state = resume.load(path, max_age_s=60.0)
    assert state.clip == running.clip_index
    old = time.time() - 600.0
    _write(path, dict(state.meta, saved_unix=old), state.arrays)
    with pytest.raises(resume.ResumeError, match='more than resume_max_age_s'):
        resume.load(path, max_age_s=60.0)


def test_a_state_that_does_not_fit_changes_nothing(sampler, running):
    state = running.resume_state()
    scene = InteractionScene(sampler, SceneConfig(), seed=5, record=False)
    scene.reset(2)
    before = (list(scene.characters), scene.groups, scene.clip_index)

    def broken(edit):
        s = resume.ResumeState(json.loads(json.dumps(state.meta)), dict(state.arrays))
        edit(s)
        return s

    cases = {
        'clips of': lambda s: s.meta['clip'].update(clip_frames=7),
        'not valid or not unique': lambda s: s.meta['characters'][0].update(id='a-b'),
        'does not fit': lambda s: s.arrays.update(
            {f'history/{state.meta["characters"][0]["id"]}': np.zeros((1, 262), np.float32)}),
        'exactly once': lambda s: s.meta['groups'].pop(),
        'in fours': lambda s: s.meta['clusters'].clear(),
        'KeyError': lambda s: s.meta.pop('counters'),
    }
    for reason, edit in cases.items():
        with pytest.raises(SceneError, match=reason):
            scene.restore(broken(edit))
        assert (list(scene.characters), scene.groups, scene.clip_index) == before


def test_the_default_file_is_per_domain_namespace_and_node(monkeypatch, tmp_path):
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    monkeypatch.setenv('ROS_DOMAIN_ID', '17')
    assert resume.resume_path('', 30.0, '/a/b', 'synthesis') == \
        tmp_path / 'mcis' / 'domain17_a_b_synthesis.resume'
    monkeypatch.delenv('ROS_DOMAIN_ID')
    assert resume.resume_path('', 30.0, '/', 'synthesis').name == 'domain0_synthesis.resume'
    assert resume.resume_path('~/x.resume', 30.0, '/mcis', 'synthesis') == \
        Path('~/x.resume').expanduser()
    assert resume.resume_path('', 0.0, '/mcis', 'synthesis') is None  # resuming off


def _with_tail(state, t0_ns=10 ** 9, fps=30.0):
    """``state`` with a tail of two clips of its characters that end at its frame."""
    from mcis_ros.core.processes import ClipValues
    w, end = 30, int(state.meta['frame'])
    ids = {c['id']: bool(c['virtual']) for c in state.meta['characters'] if 'skeleton' in c}
    rng = np.random.default_rng(0)
    clips = [ClipValues(k, end - (2 - n) * w, w, {c: rng.normal(size=(w, 69)) for c in ids},
                        ids) for n, k in enumerate((state.clip - 2, state.clip - 1))]
    return resume.with_tail(state, clips, t0_ns, (123, 456)), clips


def test_the_tail_is_cut_where_the_clock_is_and_kept_on_its_grid(running, tmp_path):
    state, clips = _with_tail(running.resume_state())
    path = tmp_path / 'scene.resume'
    resume.save(path, state)
    loaded = resume.load(path)
    assert loaded.meta['tail_stream'] == [123, 456] and loaded.meta['tail_t0_ns'] == 10 ** 9
    period, start = 1e9 / 30.0, clips[0].start
    # From the first frame due at or after the time asked: the first clip cut there.
    cut = resume.tail_clips(loaded, 30.0, 10 ** 9 + int((start + 7.5) * period))
    assert [(c.index, c.start, c.frames) for c in cut] == \
        [(clips[0].index, start + 8, 22), (clips[1].index, start + 30, 30)]
    for got, sent, skip in zip(cut, clips, (8, 0)):
        assert set(got.values) == set(sent.values) and got.virtual == sent.virtual
        for cid, values in got.values.items():  # float32 on disk
            np.testing.assert_allclose(values, sent.values[cid][skip:], rtol=1e-6, atol=1e-6)
    # Before it: all of it; after its end, or without a grid: nothing.
    assert [c.frames for c in resume.tail_clips(loaded, 30.0, 0)] == [30, 30]
    assert resume.tail_clips(loaded, 30.0, 10 ** 9 + int((start + 61) * period)) == []
    nogrid = resume.ResumeState(dict(loaded.meta, tail_t0_ns=None), loaded.arrays)
    assert resume.tail_clips(nogrid, 30.0, 0) == []


def test_a_tail_that_does_not_fit_is_refused_with_the_reason(running):
    state, _ = _with_tail(running.resume_state())
    tail = state.meta['tail']
    cases = {
        'starts at frame': {'tail': [dict(tail[0], start=tail[0]['start'] - 1), tail[1]]},
        'the tail ends at frame': {'frame': state.meta['frame'] + 5},
        'does not parse': {'tail': [dict(tail[0], virtual=None)]},
    }
    for reason, edit in cases.items():
        with pytest.raises(resume.ResumeError, match=reason):
            resume.tail_clips(resume.ResumeState(dict(state.meta, **edit), state.arrays),
                              30.0, 0)
    first = f'tail/{tail[0]["clip"]}/'
    arrays = {k: v for k, v in state.arrays.items() if not k.startswith(first)}
    with pytest.raises(resume.ResumeError, match='does not parse'):
        resume.tail_clips(resume.ResumeState(state.meta, arrays), 30.0, 0)
    short = dict(state.arrays)
    key = next(k for k in short if k.startswith('tail/'))
    short[key] = short[key][:-1]
    with pytest.raises(resume.ResumeError, match='another length'):
        resume.tail_clips(resume.ResumeState(state.meta, short), 30.0, 0)
