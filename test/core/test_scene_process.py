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

"""The generation child process: lower CPU priority than the streams, same clips."""

import multiprocessing as mp
from multiprocessing.connection import wait
import os
import signal
import time

from mcis_ros.core import paths
from mcis_ros.core.config import ConfigError, LiveConfig, SceneConfig
from mcis_ros.core.errors import SceneError
from mcis_ros.core.interaction.remote import SceneProcess
from mcis_ros.core.processes import clip_pipe, ClipReceiver, set_policy
import numpy as np
import pytest
import torch


def _receive(receiver: ClipReceiver, timeout_s: float = 60.0):
    """Return the next clip from the pipe (as the stream process reads it)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        wait([receiver], deadline - time.monotonic())
        clips = receiver.read()
        if clips:
            assert len(clips) == 1
            return clips[0]
    raise AssertionError('no clip')


def test_generation_runs_niced_and_continues_each_character(shipped_bundle):
    end, sender = clip_pipe()
    receiver = ClipReceiver(end)
    scene = SceneProcess(str(paths.find(paths.DEFAULT_MODEL)), SceneConfig(), seed=0, steps=4,
                         threads=1, niceness=7, clips=sender)
    try:
        assert os.getpriority(os.PRIO_PROCESS, scene.pid) == min(19, os.nice(0) + 7)
        first = scene.reset(4)
        values0 = _receive(receiver)
        scene.apply_rebalance(scene.rebalance())
        nxt = scene.step({}, 4)
        values1 = _receive(receiver)
        assert nxt['steps'] == 4  # the count this clip was generated with
        # The node gets the metadata, the stream the values (of the same clips).
        assert 'values' not in first and sorted(nxt['ids']) == sorted(first['ids'])
        assert (values0.index, values0.start, values0.frames) == \
            (first['clip_index'], first['start_frame'], first['frames'])
        assert (values1.index, values1.start) == (nxt['clip_index'], nxt['start_frame'])
        assert sorted(values1.values) == sorted(nxt['ids']) == sorted(values1.virtual)
        for cid, values in values1.values.items():
            assert values.shape == (30, 69) and values1.virtual[cid] == nxt['virtual'][cid]
            # Root position continues from the last frame of the first clip (< 10 cm/frame).
            jump = np.abs(values[0, :3] - values0.values[cid][-1, :3]).max()
            assert jump < 0.1, (cid, jump)
            # Revolute joints are unwrapped across the clip boundary (no 2 pi jumps).
            assert np.abs(values[0, 3:] - values0.values[cid][-1, 3:]).max() < np.pi
    finally:
        scene.close()
        receiver.close()


@pytest.mark.parametrize('field, value', [('generation_niceness', -1),
                                          ('generation_niceness', 20),
                                          ('stream_priority', 100),
                                          ('stream_priority', -5),
                                          ('generation_yield_ms', -1.0),
                                          ('generation_yield_ms', 16.7)])
def test_priority_settings_out_of_range_are_refused_by_name(field, value):
    with pytest.raises(ConfigError, match=field):
        LiveConfig(**{field: value})


def test_generation_yield_must_stay_below_half_a_frame():
    assert LiveConfig(generation_yield_ms=0.0).generation_yield_ms == 0.0
    assert LiveConfig(fps=60.0, generation_yield_ms=8.0).generation_yield_ms == 8.0
    with pytest.raises(ConfigError, match=r'generation_yield_ms.*half a frame at fps 60'):
        LiveConfig(fps=60.0, generation_yield_ms=9.0)


def test_trajectory_quiet_time_leaves_part_of_each_frame_open():
    assert LiveConfig(trajectory_quiet_ms=0.0).trajectory_quiet_ms == 0.0
    # 33.3 ms frames: 3 ms ahead of each and 5 ms left open, so at most 25.3 ms after it
    assert LiveConfig(trajectory_quiet_ms=25.0).trajectory_quiet_ms == 25.0
    for bad in (-1.0, 25.5):
        with pytest.raises(ConfigError, match=r'trajectory_quiet_ms: must be in \[0, 25.3'):
            LiveConfig(trajectory_quiet_ms=bad)
    with pytest.raises(ConfigError, match=r'trajectory_quiet_ms.*at fps 60'):
        LiveConfig(fps=60.0, trajectory_quiet_ms=9.0)


def test_a_stopped_scene_process_is_continued_and_closes(shipped_bundle):
    scene = SceneProcess(str(paths.find(paths.DEFAULT_MODEL)), SceneConfig(), seed=0, steps=4,
                         threads=1)
    os.kill(scene.pid, signal.SIGSTOP)  # as the stream holds it while yielding
    scene.close()
    assert not scene.proc.is_alive()
    # asked politely and answered (exit 0), not terminated after the timeout (-SIGTERM)
    assert scene.proc.exitcode == 0, scene.proc.exitcode


def test_generation_policy_is_applied_to_the_child(shipped_bundle):
    # SCHED_BATCH through the whole path (the node's parameter -> the child, which then
    # generates); not SCHED_IDLE here: beside busy processes (make test-hog) an idle child
    # gets almost no time, so its start-up (torch) would depend on the machine being free.
    scene = SceneProcess(str(paths.find(paths.DEFAULT_MODEL)), SceneConfig(), seed=0, steps=4,
                         threads=1, policy='batch')
    try:
        assert scene.policy_refused is None
        assert os.sched_getscheduler(scene.pid) == os.SCHED_BATCH
        assert sorted(scene.reset(2)['ids'])  # and it generates
    finally:
        scene.close()


def _report_policy(conn, policy):
    refused = set_policy(policy)
    conn.send((refused, os.sched_getscheduler(0)))


@pytest.mark.parametrize('policy, expected', [('batch', os.SCHED_BATCH),
                                              ('idle', os.SCHED_IDLE)])
def test_each_generation_policy_is_the_linux_policy_of_its_name(policy, expected):
    # A child that does nothing else: under SCHED_IDLE it needs only microseconds to answer.
    ctx = mp.get_context('spawn')
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_report_policy, args=(child, policy), daemon=True)
    proc.start()
    try:
        assert parent.poll(120.0), 'the child did not answer'
        assert parent.recv() == (None, expected)
    finally:
        proc.join(30.0)


def test_unknown_generation_policy_is_refused_by_name():
    with pytest.raises(ConfigError, match='generation_policy'):
        LiveConfig(generation_policy='fifo')


def test_the_fast_model_generates_a_clip_when_asked_and_only_then(shipped_bundle):
    fast = str(paths.find(paths.DEFAULT_FAST_MODEL))
    scene = SceneProcess(str(paths.find(paths.DEFAULT_MODEL)), SceneConfig(), seed=0, steps=4,
                         threads=1, fast=(fast, True))
    try:
        assert scene.fast_steps == 2  # the shipped student's own steps
        level, text = scene.fast_note
        assert level == 'info' and 'takes over below min_sample_steps' in text
        scene.reset(4)
        scene.apply_rebalance(scene.rebalance())
        fast_clip = scene.step({}, 4, fast=True)
        own_clip = scene.step({}, 4)
        assert (fast_clip['steps'], fast_clip['fast']) == (2, True)
        assert (own_clip['steps'], own_clip['fast']) == (4, False)
        assert own_clip['clip_index'] == fast_clip['clip_index'] + 1
    finally:
        scene.close()


def test_a_fast_model_that_cannot_stand_in_is_left_out_with_the_reason(shipped_bundle):
    model = str(paths.find(paths.DEFAULT_MODEL))
    # the teacher itself is no distilled student: warned, none used, the scene runs
    scene = SceneProcess(model, SceneConfig(), seed=0, steps=4, threads=1,
                         fast=(model, False))
    try:
        assert scene.fast_steps is None
        level, text = scene.fast_note
        assert level == 'warn' and 'not a distilled student' in text
        scene.reset(2)
        with pytest.raises(SceneError, match='no fast model'):
            scene.step({}, 4, fast=True)
        assert scene.step({}, 4)['steps'] == 4  # still serving
    finally:
        scene.close()
    scene = SceneProcess(model, SceneConfig(), seed=0, steps=4, threads=1,
                         fast=('/nonexistent/student', False))
    try:
        assert scene.fast_steps is None
        assert scene.fast_note[0] == 'warn' and '/nonexistent/student' in scene.fast_note[1]
    finally:
        scene.close()


def test_the_shipped_student_is_not_taken_for_another_model(shipped_bundle, tmp_path):
    from mcis_ros.core.model.checkpoint import load_bundle, save_bundle
    bundle = load_bundle(paths.find(paths.DEFAULT_MODEL))
    with torch.no_grad():  # another model of the same kind (another SHA-256)
        next(bundle.model.parameters()).add_(1e-3)
    other = save_bundle(bundle, tmp_path / 'retrained')
    fast = str(paths.find(paths.DEFAULT_FAST_MODEL))
    scene = SceneProcess(str(other), SceneConfig(), seed=0, steps=4, threads=1,
                         fast=(fast, True))
    try:
        assert scene.fast_steps is None and 'distilled from another model' in scene.fast_note[1]
    finally:
        scene.close()
    # named explicitly it is used, with a warning
    scene = SceneProcess(str(other), SceneConfig(), seed=0, steps=4, threads=1,
                         fast=(fast, False))
    try:
        assert scene.fast_steps == 2 and scene.fast_note[0] == 'warn'
    finally:
        scene.close()


def test_live_fast_model_parameter_names_the_student_or_none():
    assert LiveConfig().fast('shipped') == ('shipped', True)
    assert LiveConfig(fast_model='runs/distill/model').fast('shipped') == \
        ('runs/distill/model', False)
    assert LiveConfig(fast_model='none').fast('shipped') is None


def test_every_clip_that_reaches_the_stream_is_in_the_resume_file_already(tmp_path):
    """With a checkpoint, the file is written before the clip goes down the pipe."""
    from mcis_ros.core.interaction import resume
    end, sender = clip_pipe()
    receiver = ClipReceiver(end)
    path = tmp_path / 'scene.resume'
    scene = SceneProcess(str(paths.find(paths.DEFAULT_MODEL)), SceneConfig(), seed=0, steps=2,
                         threads=1, clips=sender)
    try:
        first = scene.reset(3, (path, 0, 10 ** 9, (123, 456)))
        assert first['checkpoint_error'] is None
        for k in range(3):
            clip = _receive(receiver)
            saved = resume.load(path)  # read as soon as the clip arrived
            assert [t['clip'] for t in saved.meta['tail']][-1] == clip.index == k
            assert saved.clip == k + 1 and saved.meta['tail_stream'] == [123, 456]
            tail = resume.tail_clips(saved, 30.0, 0)
            np.testing.assert_allclose(tail[-1].values['c0'], clip.values['c0'], atol=1e-4)
            if k < 2:
                scene.step({}, 2, checkpoint=(path, 0, 10 ** 9, (123, 456)))
        # The tail starts at the playing clip the node names.
        assert [t['clip'] for t in resume.load(path).meta['tail']] == [0, 1, 2]
        # Without a checkpoint the clip goes at once and the file stays as it was.
        scene.step({}, 2)
        assert _receive(receiver).index == 3 and resume.load(path).clip == 3
    finally:
        scene.close()
        receiver.close()
