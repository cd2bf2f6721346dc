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
``mcis scene``: the four nodes as supervised processes, joins and leaves, MCAP recording.

Real nodes over real DDS in this session's domain (``ros_domain`` of conftest.py). The model:
``$MCIS_TEST_MODEL`` or the shipped one; the scene tests skip without either. Light settings
(one torch thread, 2 DDIM steps, random policy) keep a run within a few seconds of CPU.
"""

import json
import os
from pathlib import Path
import re
import signal
import subprocess
import sys

from foxglove import foxglove_decode
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcis_ros.core import paths
from mcis_ros.core.motion.sequence import MotionSequence
from mcis_ros.core.motion.urdf import joint_state_names
import numpy as np
import psutil
import pytest
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from test_mcap_schemas import recording_schemas, schema_problems

ROOT = Path(__file__).resolve().parents[2]
LIGHT = ['--policy', 'random', '-p', 'synthesis:threads=1', '-p', 'synthesis:sample_steps=2']
RUN_TIMEOUT_S = 300


def _model():
    env = os.environ.get('MCIS_TEST_MODEL')
    if env:
        return env
    try:
        return str(paths.find(paths.DEFAULT_MODEL))
    except FileNotFoundError:
        return None


MODEL = _model()
needs_model = pytest.mark.skipif(
    MODEL is None, reason='no model: set MCIS_TEST_MODEL=<stem> (or ship '
                          'mcis_ros/assets/weights/model.*)')


def _mcis(*args, **kwargs):
    return subprocess.run([sys.executable, '-m', 'mcis_ros.cli.main', *args],
                          capture_output=True, text=True, cwd=ROOT, **kwargs)


def _start_scene(args, log: Path) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS='1')
    return subprocess.Popen([sys.executable, '-m', 'mcis_ros.cli.main', 'scene', *args],
                            stdout=open(log, 'w'), stderr=subprocess.STDOUT, cwd=ROOT, env=env)


def _wait(proc: subprocess.Popen, log: Path) -> int:
    try:
        return proc.wait(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        raise AssertionError(f'mcis scene did not end:\n{log.read_text()[-4000:]}')


def _messages(mcap: Path):
    """Return ``{topic: [(log_time_ns, raw bytes)]}`` of a recording."""
    out = {}
    with open(mcap, 'rb') as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((message.log_time, message.data))
    return out


# ---------------------------------------------------------------------- one recorded scene
@pytest.fixture(scope='module')
def scene(ros_domain, tmp_path_factory):
    """5 characters for 8 s: a join at 3 s, a leave of c1 at 5 s, a bad leave at 4 s."""
    if MODEL is None:
        pytest.skip('no model: set MCIS_TEST_MODEL=<stem> (or ship the model)')
    out = tmp_path_factory.mktemp('scene')
    log = out / 'scene.log'
    args = ['--characters', '5', '--duration', '8', '--model', MODEL, '--record',
            str(out / 'tmp.mcap'), '--sequence', str(out / 'tmp.npz'), '--render',
            str(out / 'tmp.png'), '--join-at', '3',
            '--leave-at', '5:c1', '--leave-at', '4:nobody', '--summary-json',
            str(out / 'summary.json'), *LIGHT]
    rc = _wait(_start_scene(args, log), log)
    summary = json.loads((out / 'summary.json').read_text()) \
        if (out / 'summary.json').is_file() else {}
    return {'rc': rc, 'log': log.read_text(), 'summary': summary, 'mcap': out / 'tmp.mcap',
            'npz': out / 'tmp.npz', 'png': out / 'tmp.png', 'messages': _messages(out / 'tmp.mcap')
            if (out / 'tmp.mcap').is_file() else {}}


def _t0(scene):
    """Log time (ns) of the first joint state: the scene's time zero."""
    return min(msgs[0][0] for topic, msgs in scene['messages'].items()
               if topic.endswith('/joint_states'))


@needs_model
def test_scene_exits_0_after_a_clean_stop(scene):
    assert scene['rc'] == 0, scene['log'][-4000:]
    s = scene['summary']
    assert s['ok'] and s['stop_reason'] == 'duration'
    assert all(n['restarts'] == 0 and n['clean_stop'] for n in s['nodes'].values())
    assert set(s['nodes']) == {'synthesis', 'clustering', 'planner', 'visualizer'}
    assert isinstance(s['synthesis']['underruns'], int)
    assert s['synthesis']['clips'] >= 6


@needs_model
def test_joint_states_of_every_character_at_30_hz(scene):
    msgs = scene['messages']
    c1 = deserialize_message(msgs['/mcis/characters/c1/joint_states'][-1][1], JointState)
    c1_end = c1.header.stamp.sec + 1e-9 * c1.header.stamp.nanosec
    for cid in ('c0', 'c2', 'c3', 'c4'):
        states = [deserialize_message(d, JointState)
                  for _, d in msgs[f'/mcis/characters/{cid}/joint_states']]
        stamps = np.array([s.header.stamp.sec + 1e-9 * s.header.stamp.nanosec
                           for s in states])
        assert np.median(np.diff(stamps)) == pytest.approx(1 / 30, abs=1e-3), cid
        assert len(states) > 2 * 30, (cid, len(states))
        assert states[0].name == joint_state_names(f'{cid}/')
        assert len(states[-1].position) == 69
        # ... after c1 left (at 5 s, after the bad leave at 4 s): the streams went on.
        assert states[-1].header.stamp.sec + 1e-9 * states[-1].header.stamp.nanosec > \
            c1_end, cid


@needs_model
def test_markers_and_the_other_streams_are_recorded(scene):
    msgs = scene['messages']
    assert len(msgs.get('/mcis/markers', [])) >= 0.5 * 15 * 8
    for topic in ('/mcis/clusters', '/mcis/decisions', '/mcis/scene_state',
                  '/mcis/characters/tracked', '/mcis/characters/c0/trajectory',
                  '/mcis/characters/c0/robot_description', '/diagnostics'):
        assert msgs.get(topic), topic


def _stamps(scene, cid):
    """Return the header stamps (s) of a character's recorded joint states."""
    states = [deserialize_message(d, JointState)
              for _, d in scene['messages'][f'/mcis/characters/{cid}/joint_states']]
    return np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in states])


@needs_model
def test_join_and_leave_show_in_the_tracked_list(scene):
    t0 = _t0(scene)
    tracked = [((t - t0) / 1e9, d) for t, d in scene['messages']['/mcis/characters/tracked']]
    tracked = [(t, deserialize_message(d, String).data.split()) for t, d in tracked]
    assert tracked[0][1] == ['c0', 'c1', 'c2', 'c3', 'c4']
    joined = next(t for t, ids in tracked if 'c5' in ids)
    left = next(t for t, ids in tracked if 'c5' in ids and 'c1' not in ids)
    # Not before the request (a lower bound on the clock: never a slow host's problem) ...
    assert joined >= 3.0 and left >= 5.0, tracked
    # ... and from the next generated clip on. Counted in c0's frames from the moment the
    # request was made (its ``called_s``, on the same clock as the recording: seconds since
    # the first joint state arrived): the clip playing then, the two generated ahead and the
    # one being generated may still hold the old scene; four 1 s clips, at most 120 frames.
    # In frames, not seconds, and from the call, not from the scheduled time: a slow or
    # loaded host plays later, or calls later, but no more frames in between.
    events = {(e['kind'], e['at_s']): e for e in scene['summary']['events']}
    arrived = np.array([(t - t0) / 1e9
                        for t, _ in scene['messages']['/mcis/characters/c0/joint_states']])
    frames = _stamps(scene, 'c0')
    first_c5 = _stamps(scene, 'c5')[0]
    last_c1 = _stamps(scene, 'c1')[-1]
    for (kind, at), frame in ((('join', 3.0), first_c5), (('leave', 5.0), last_c1)):
        played_at_call = np.searchsorted(arrived, events[(kind, at)]['called_s'])
        assert np.searchsorted(frames, frame) - played_at_call <= 30 * 4 + 1, \
            (kind, played_at_call, tracked)
    assert tracked[-1][1] == ['c0', 'c2', 'c3', 'c4', 'c5']
    assert events[('join', 3.0)]['accepted'] and events[('join', 3.0)]['id'] == 'c5'
    assert events[('leave', 5.0)]['accepted'] and events[('leave', 5.0)]['id'] == 'c1'


@needs_model
def test_bad_leave_is_rejected_with_a_reason(scene):
    bad = [e for e in scene['summary']['events'] if e['id'] == 'nobody']
    assert len(bad) == 1 and not bad[0]['accepted']
    assert 'nobody' in bad[0]['reason']
    assert 'rejected' in scene['log'].lower()


@needs_model
def test_recording_round_trips_through_mcap_ros2(scene):
    with open(scene['mcap'], 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
    assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
    assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
    qos = {c.topic: c.metadata['offered_qos_profiles'] for c in summary.channels.values()}
    assert 'durability: transient_local' in qos['/mcis/characters/c0/robot_description']
    assert 'durability: volatile' in qos['/mcis/characters/c0/joint_states']
    decoded = {}
    with open(scene['mcap'], 'rb') as f:  # mcap_ros2 decodes every message from its schema
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(log_time_order=True):
            decoded.setdefault(channel.topic, []).append(msg)
    assert {t: len(v) for t, v in decoded.items()} == \
        {t: len(v) for t, v in scene['messages'].items()}
    raw = deserialize_message(scene['messages']['/mcis/characters/c0/joint_states'][0][1],
                              JointState)
    first = decoded['/mcis/characters/c0/joint_states'][0]
    assert list(first.name) == list(raw.name)
    assert np.array_equal(np.asarray(first.position), np.asarray(raw.position))
    markers = decoded['/mcis/markers'][-1]
    assert markers.markers and markers.markers[0].header.frame_id == 'world'


@needs_model
def test_the_recording_decodes_with_foxglove(scene):
    # The schemas as any reader resolves them, then Foxglove's own npm stack (skipped with
    # one line where npm is absent), which failed at the first schema before.
    problems = [p for name, text in recording_schemas(scene['mcap']).items()
                for p in schema_problems(name, text)]
    assert not problems, '\n'.join(problems)
    got = foxglove_decode(scene['mcap'])
    assert got['errors'] == []
    assert got['topics'] == {t: len(v) for t, v in scene['messages'].items()}
    assert got['decoded'] == got['messages'] == sum(map(len, scene['messages'].values()))
    state = got['first']['/mcis/characters/c0/joint_states']
    assert state['name'] == joint_state_names('c0/') and len(state['position']) == 69


@needs_model
def test_sequence_holds_the_streamed_characters(scene):
    seq = MotionSequence.load(scene['npz'])
    assert seq.fps == pytest.approx(30.0)
    assert seq.character_ids == ['c0', 'c1', 'c2', 'c3', 'c4', 'c5']
    c1, c5 = seq.character_ids.index('c1'), seq.character_ids.index('c5')
    # c1 streams from the start (its first frames may reach the recorder's late-matched
    # subscription a few frames late) and has left by the end; c5 joined mid-run.
    assert seq.active[:15, c1].any() and not seq.active[-1, c1]
    assert not seq.active[:15, c5].any() and seq.active[-1, c5]
    assert 7.5 <= seq.num_frames / seq.fps <= 8.6
    assert np.isfinite(seq.positions).all()


@needs_model
def test_render_writes_the_picture(scene):
    assert scene['summary']['files']['render'] == str(scene['png'])
    assert scene['png'].stat().st_size > 10_000


# ---------------------------------------------------------------------- supervision
@needs_model
def test_killed_node_is_restarted_and_streams_again(ros_domain, probe, tmp_path):
    log = tmp_path / 'scene.log'
    summary_path = tmp_path / 'summary.json'
    # No --duration: the scene runs until this test has seen the restart (SIGINT), however
    # long a restart takes on this host.
    proc = _start_scene(['--characters', '3', '--model', MODEL,
                         '--join-at', '1', '--summary-json', str(summary_path), *LIGHT], log)
    try:
        states = probe.collect(JointState, 'characters/c0/joint_states', QoSProfile(depth=50))
        joined = probe.collect(JointState, 'characters/c3/joint_states', QoSProfile(depth=50))
        assert probe.spin_until(lambda: joined, 120.0), log.read_text()[-4000:]
        children = [p for p in psutil.Process(proc.pid).children()
                    if 'synthesis' in p.cmdline()]
        assert len(children) == 1, [p.cmdline() for p in psutil.Process(proc.pid).children()]
        children[0].send_signal(signal.SIGKILL)
        probe.spin_for(1.0)
        before = len(states), len(joined)
        # Picked up again: a new synthesis process streams c0 and c3.
        assert probe.spin_until(lambda: len(states) > before[0] + 30 and
                                len(joined) > before[1] + 30, 300.0), log.read_text()[-4000:]
        # The join is in the resumed scene (its clips played before the kill), or, if it was
        # answered in the last clips before the kill, replayed.
        given_back = re.compile(r'join c3: in the resumed scene already|'
                                r'replayed join c3 into the restarted synthesis: ok')
        assert probe.spin_until(lambda: given_back.search(log.read_text()), 60.0), \
            log.read_text()[-4000:]
        restarted = [p for p in psutil.Process(proc.pid).children()
                     if 'synthesis' in p.cmdline()]
        assert [p.pid for p in restarted] != [children[0].pid]
    finally:
        proc.send_signal(signal.SIGINT)
        rc = _wait(proc, log)
    assert rc == 0, log.read_text()[-4000:]
    s = json.loads(summary_path.read_text())
    assert s['nodes']['synthesis']['restarts'] == 1
    assert s['nodes']['synthesis']['exit_codes'][0] == -signal.SIGKILL
    assert all(n['restarts'] == 0 for name, n in s['nodes'].items() if name != 'synthesis')
    # The restarted node went on from the run's resume file.
    assert 'resumed at clip' in log.read_text()


@needs_model
def test_sigint_stops_every_child_and_exits_0(ros_domain, probe, tmp_path):
    log = tmp_path / 'scene.log'
    proc = _start_scene(['--characters', '2', '--model', MODEL, *LIGHT], log)
    try:
        states = probe.collect(JointState, 'characters/c0/joint_states', QoSProfile(depth=10))
        assert probe.spin_until(lambda: states, 120.0), log.read_text()[-4000:]
        children = psutil.Process(proc.pid).children()
        assert len(children) == 4
    finally:
        proc.send_signal(signal.SIGINT)
        rc = _wait(proc, log)
    assert rc == 0, log.read_text()[-4000:]
    assert not any(c.is_running() and c.status() != psutil.STATUS_ZOMBIE for c in children)


# ---------------------------------------------------------------------- user errors
@pytest.mark.parametrize('args, message', [
    (['--leave-at', '3'], 'expected S:ID'),
    (['--param', 'synthesis:no_such=1'], 'no such parameter'),
    (['--param', 'nobody:threads=1'], 'unknown node'),
    (['--duration', '5', '--join-at', '6'], 'not before --duration'),
    (['--param', 'synthesis:fps=fast'], 'fps: expected float'),
    (['--model', '/nonexistent/model'], 'no such checkpoint'),
    (['--record', 'x.bag'], 'expected a .mcap file'),
])
def test_user_errors_exit_2_with_one_line(args, message, tmp_path):
    proc = _mcis('scene', '--model', MODEL or '/nonexistent/model', *args, timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert message in proc.stderr


def test_unknown_key_in_the_params_file_is_an_error(tmp_path):
    text = (ROOT / 'config' / 'scene.yaml').read_text().replace(
        'sample_steps:', 'sample_stepz:')
    (tmp_path / 'bad.yaml').write_text(text)
    proc = _mcis('scene', '--params', str(tmp_path / 'bad.yaml'), timeout=120)
    assert proc.returncode == 2
    assert "unknown parameter 'sample_stepz'" in proc.stderr


def test_print_params_is_the_shipped_file():
    proc = _mcis('scene', '--print-params', timeout=120)
    assert proc.returncode == 0
    assert proc.stdout == (ROOT / 'config' / 'scene.yaml').read_text()
