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
Faults lose nothing, over real DDS: a killed synthesis node, or a killed child of it, resumes.

A synthesis node killed with SIGKILL leaves its resume file; the node started in its place
goes on with the same characters (also one that joined through the service), partners and
clip counter. A killed stream or generation child is restarted by the node, which resumes the
same scene. A node stopped cleanly removes its file. How fast it comes back is measured by
``mcis bench faults`` (docs/reliability.md), not here.
"""

import json
import os
import signal

from mcis_ros.core.interaction import resume
from mcis_ros.ros import qos, topics
import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from test_loop import loop_model, synthesis_values
from test_synthesis_node import Client

pytestmark = pytest.mark.ros
TIMEOUT_S = 120.0


def _params(model, path, **extra):
    return dict({'model': model, 'characters': 3, 'threads': 1, 'resume_file': str(path),
                 'scene.max_characters': 8}, **extra)


def _states(probe):
    """Collect the scene states as parsed JSON."""
    states = []
    probe.node.create_subscription(String, topics.SCENE_STATE,
                                   lambda m: states.append(json.loads(m.data)), qos.events())
    return states


def _real(state):
    return sorted(c for c, s in state['characters'].items() if not s['virtual'])


def _pairs(state):
    return sorted(sorted(g) for g in state['groups'])


def _on_one_grid(msgs, fps: float = 30.0) -> None:
    """Assert: stamps strictly increasing, whole frame periods apart (one grid, no rewind)."""
    stamps = np.array([m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec for m in msgs],
                      dtype=np.int64)
    frames = np.diff(stamps) / (1e9 / fps)
    assert frames.size and np.all(frames > 0.5), frames[frames <= 0.5]
    assert np.all(np.abs(frames - np.round(frames)) < 1e-3), frames


def test_a_killed_node_is_resumed_with_its_characters_partners_and_clips(
        start_node, probe, tmp_path):
    model, path = loop_model(), tmp_path / 'synthesis.resume'
    states = _states(probe)
    joints = probe.collect(JointState, topics.character('c0', 'joint_states'), qos.stream())
    node = start_node('synthesis', _params(model, path))
    add = Client(probe, topics.ADD_CHARACTER)
    assert add(id='guest') == (True, 'id=guest')
    # Once the guest's clips play, the resume file has it.
    assert probe.spin_until(lambda: states and 'guest' in _real(states[-1])
                            and states[-1]['clip'] >= states[0]['clip'] + 4
                            and path.exists(), TIMEOUT_S), node.output()
    node.proc.send_signal(signal.SIGKILL)
    node.wait(10.0)
    frames = len(joints)
    before = states[-1]
    saved = resume.load(path)
    assert before['clip'] - 4 <= saved.clip <= before['clip'], (saved.clip, before['clip'])
    assert sorted(c for c, v in saved.ids.items() if not v) == ['c0', 'c1', 'c2', 'guest']
    seen = len(states)

    again = start_node('synthesis', _params(model, path))
    diags = probe.watch_diagnostics()
    assert probe.spin_until(lambda: len(states) > seen + 1, TIMEOUT_S), again.output()
    first = states[seen]
    # The clip counter goes on (the first clip after the resume keeps every group) ...
    assert first['clip'] == saved.clip + 1, (first['clip'], saved.clip)
    # ... with the same characters and partners.
    assert _real(first) == _real(before) == ['c0', 'c1', 'c2', 'guest']
    assert set(first['characters']) == set(saved.ids)
    assert _pairs(first) == sorted(sorted(g) for g in saved.meta['groups'])
    assert probe.spin_until(lambda: synthesis_values(diags).get('resumed_clip') ==
                            str(saved.clip), TIMEOUT_S), diags
    assert 'resumed at clip' in again.output()
    # c0's frames go on on the old frame grid (the new stream takes it from the resume
    # file; the old one played what it had first): never a frame twice, never back.
    assert probe.spin_until(lambda: len(joints) > frames + 60, TIMEOUT_S)
    _on_one_grid(joints)
    # The id counters went on too: a join without an id gets the next fresh one.
    assert add() == (True, 'id=c3')
    assert again.stop() == 0
    assert not path.exists()  # stopped cleanly: the next start is a new scene


def test_a_killed_child_is_restarted_and_the_scene_goes_on(start_node, probe, tmp_path):
    path = tmp_path / 'synthesis.resume'
    states = _states(probe)
    joints = probe.collect(JointState, topics.character('c0', 'joint_states'), qos.stream())
    diags = probe.watch_diagnostics()
    node = start_node('synthesis', _params(loop_model(), path))

    def values():
        return synthesis_values(diags)
    assert probe.spin_until(lambda: values().get('stream_pid') and len(states) > 3
                            and path.exists(), TIMEOUT_S), node.output()
    ids = _real(states[-1])
    for n, child in enumerate(('stream_pid', 'generation_pid'), 1):
        pid = int(values()[child])
        clip = states[-1]['clip']
        os.kill(pid, signal.SIGKILL)
        assert probe.spin_until(lambda: values().get('child_restarts') == str(n) and
                                values()[child] != str(pid), TIMEOUT_S), node.output()
        seen = len(states)
        assert probe.spin_until(lambda: len(states) > seen + 1, TIMEOUT_S), node.output()
        assert node.running, node.output()
        assert _real(states[-1]) == ids
        assert states[seen]['clip'] >= clip - 3  # resumed, not started anew at clip 0
        assert values()['worker_alive'] == 'True'
    # The stream's death replaces both; the scene process's alone, the scene process only.
    assert 'restarting the generation and stream processes' in node.output()
    assert 'restarting the generation process (the stream goes on)' in node.output()
    frames = len(joints)
    assert probe.spin_until(lambda: len(joints) > frames + 30, TIMEOUT_S)
    _on_one_grid(joints)  # across both restarts
    assert node.stop() == 0


def test_resuming_off_writes_no_file_and_a_bad_file_is_not_resumed(start_node, probe,
                                                                   tmp_path):
    path = tmp_path / 'synthesis.resume'
    states = _states(probe)
    node = start_node('synthesis', _params(loop_model(), path, resume_max_age_s=0.0))
    assert probe.spin_until(lambda: len(states) > 3, TIMEOUT_S), node.output()
    assert not path.exists()
    assert node.stop() == 0
    # A file that does not parse: refused with the reason, a new scene starts.
    path.write_bytes(b'\x00' * 64)
    node = start_node('synthesis', _params(loop_model(), path))
    seen = len(states)
    assert probe.spin_until(lambda: len(states) > seen + 1, TIMEOUT_S), node.output()
    # A new scene (not the clip counter of the first state seen: the probe may match the
    # new node's publisher only after its first clips, as under Fast DDS 2 in test-jazzy)
    assert 'resumed at clip' not in node.output(), node.output()
    assert 'not resumed' in node.output() and 'not a safetensors file' in node.output()
    assert node.stop() == 0


def test_a_resume_file_that_cannot_be_written_is_reported_and_the_scene_goes_on(
        start_node, probe, tmp_path):
    blocker = tmp_path / 'a_file'
    blocker.write_text('not a folder')
    states = _states(probe)
    node = start_node('synthesis', _params(loop_model(), blocker / 'synthesis.resume'))
    assert probe.spin_until(lambda: len(states) > 4, TIMEOUT_S), node.output()
    assert node.running and 'not written' in node.output(), node.output()
    assert node.stop() == 0
