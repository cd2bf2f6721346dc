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
``mcis scene`` replays the accepted joins into a restarted synthesis node over real services.

A killed synthesis node's ``add_character`` service stays matched until its participant's lease
runs out; here that is a server node that is never spun (it never answers), beside which the
"restarted" server appears only after the first request is out. The runner must ask again,
and must take the answer "already exists" to a repeat as done. Also the runner's public
``on_message`` hook, which the live benchmark watches a run through.
"""

import threading
import time
from typing import List

from conftest import Probe
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcis_ros.ros import runner as scene_runner
import pytest
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.serialization import serialize_message

NAMESPACE = '/mcis_replay'


class _Server(Probe):
    """A live add_character server in its own context: it keeps ids, rejects a duplicate."""

    def __init__(self, slow_first_s: float = 0.0):
        super().__init__('live_synthesis', namespace=NAMESPACE)
        self.requests: List[str] = []
        self.ids = set()
        self.slow_first_s = slow_first_s
        self.node.create_service(SetParameters, 'add_character', self._on_add)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def _on_add(self, request, response):
        cid = request.parameters[0].value.string_value
        self.requests.append(cid)
        if len(self.requests) == 1 and self.slow_first_s:
            time.sleep(self.slow_first_s)  # answered after the runner stopped waiting
        if cid in self.ids:
            result = SetParametersResult(successful=False,
                                         reason=f'duplicate id: {cid!r} already exists')
        else:
            self.ids.add(cid)
            result = SetParametersResult(successful=True, reason=f'id={cid}')
        response.results = [result]
        return response


@pytest.fixture
def runner(ros_domain, tmp_path):
    """Give a SceneRunner without children whose service clients are on a spinning probe."""
    probe = Probe('mcis_scene_runner', namespace=NAMESPACE)
    r = scene_runner.SceneRunner(tmp_path / 'p.yaml', tmp_path / 'o.yaml', NAMESPACE, (),
                                 None, [], None, 10.0, 0, 30.0)
    r.add_client = probe.node.create_client(SetParameters, 'add_character')
    r.remove_client = probe.node.create_client(SetParameters, 'remove_character')
    # The killed node's server: matched, never answering.
    stale = rclpy.create_node('stale_synthesis', namespace=NAMESPACE, context=probe.context)
    stale.create_service(SetParameters, 'add_character', lambda req, res: res)
    spinner = threading.Thread(target=probe.executor.spin, daemon=True)
    spinner.start()
    assert r.add_client.wait_for_service(timeout_sec=10.0)
    yield r
    stale.destroy_node()
    probe.close()


def _start_live_server_soon(servers, delay_s=0.5, **kwargs):
    def start():
        time.sleep(delay_s)
        servers.append(_Server(**kwargs))
    t = threading.Thread(target=start, daemon=True)
    t.start()
    return t


def test_unanswered_replay_is_asked_again_and_reaches_the_restarted_node(runner):
    servers: List[_Server] = []
    _start_live_server_soon(servers)
    try:
        t = time.monotonic()
        ok, said = runner._replay('join', 'c3')
        took = time.monotonic() - t
        assert ok, said
        assert said.startswith('ok (') and 'attempts' in said, said
        assert servers[0].requests.count('c3') >= 1 and servers[0].ids == {'c3'}
        assert took < scene_runner.SERVICE_TIMEOUT_S, took
    finally:
        for s in servers:
            s.close()


def test_a_repeat_answered_already_exists_counts_as_replayed(runner):
    # The live node takes the first request it sees but answers it too late; the repeat
    # is rejected as a duplicate, which means the join is in.
    servers: List[_Server] = []
    _start_live_server_soon(servers, delay_s=0.0,
                            slow_first_s=scene_runner.REPLAY_ATTEMPT_S + 1.0)
    try:
        deadline = time.monotonic() + 10.0
        while not servers and time.monotonic() < deadline:
            time.sleep(0.05)
        assert servers, 'the live server did not start'
        time.sleep(1.0)  # matched to the live server too (a miss is asked again anyway)
        ok, said = runner._replay('join', 'c3')
        assert ok, said
        assert servers[0].ids == {'c3'} and len(servers[0].requests) >= 2, servers[0].requests
    finally:
        for s in servers:
            s.close()


def test_replay_gives_up_with_a_reason_when_no_server_answers(runner, monkeypatch):
    monkeypatch.setattr(scene_runner, 'SERVICE_TIMEOUT_S', 5.0)
    t = time.monotonic()
    ok, said = runner._replay('join', 'c3')
    assert not ok
    assert 'no answer from the synthesis node within 5 s' in said and 'attempts' in said, said
    # gave up at all (a hang guard, far above the 5 s + one attempt it takes)
    assert time.monotonic() - t < 5.0 + scene_runner.REPLAY_ATTEMPT_S + 60.0


def test_on_message_sees_every_message_after_the_runners_own_bookkeeping(tmp_path):
    # The hook the live benchmark watches a run through (no subclass, no private method).
    seen = []

    def on_message(topic, type_name, data, t_ns):
        seen.append((topic, type_name, t_ns, r.synthesis_status().get('underruns'), r.t0))

    r = scene_runner.SceneRunner(tmp_path / 'p.yaml', tmp_path / 'o.yaml', NAMESPACE, (),
                                 None, [], None, 10.0, 0, 30.0, on_message=on_message,
                                 topic_filter=lambda topic: True)
    status = DiagnosticStatus(name=scene_runner.SYNTHESIS_STATUS,
                              values=[KeyValue(key='underruns', value='3')])
    diagnostics = serialize_message(DiagnosticArray(status=[status]))
    assert r.synthesis_status() == {} and r.elapsed() == 0.0 and r.node_pids() == {}
    r._on_message('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', diagnostics, 5)
    states = f'/{r.namespace}/characters/c0/joint_states'
    r._on_message(states, 'sensor_msgs/msg/JointState', b'', 6)
    assert seen[0] == ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 5, '3', None)
    assert seen[1][:3] == (states, 'sensor_msgs/msg/JointState', 6)
    assert seen[1][4] is not None  # the first joint state started the clock before the hook
    assert r.joint_states['c0'][0] == 1
