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
The synthesis node over real DDS: rate, join/leave while running, bad inputs.

Join 3 / leave 2 / join 1 while streaming; bad requests and parameters are refused with a
reason while the streams go on; per-character publishers are created and destroyed (graph
API).
"""

import math
import time

from mcis_ros.ros import qos, topics
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from test_loop import loop_model
from trajectory_msgs.msg import JointTrajectory

FPS = 30.0


def _param(name, value):
    if isinstance(value, str):
        v = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    elif isinstance(value, bool):
        v = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    elif isinstance(value, int):
        v = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    else:
        v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))
    return Parameter(name=name, value=v)


class Client:
    """Blocking calls of a SetParameters service from the probe."""

    def __init__(self, probe, service):
        self.probe = probe
        self.cli = probe.node.create_client(SetParameters, service)
        assert probe.spin_until(lambda: self.cli.service_is_ready(), 60.0), service

    def __call__(self, **params):
        req = SetParameters.Request(parameters=[_param(k, v) for k, v in params.items()])
        future = self.cli.call_async(req)
        assert self.probe.spin_until(future.done, 30.0)
        result = future.result().results[0]
        return result.successful, result.reason


def _tracked(msgs):
    return msgs[-1].data.split() if msgs else []


def test_join_leave_and_bad_inputs_while_streaming(start_node, probe):
    model = loop_model()
    tracked = probe.collect(String, topics.TRACKED, qos.latched())
    stamps, last = [], []

    def on_state(msg):
        stamps.append(msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec)
        last[:] = [(msg, time.time_ns())]

    probe.node.create_subscription(JointState, topics.character('c0', 'joint_states'),
                                   on_state, qos.stream())
    start_node('synthesis', {'model': model, 'characters': 4, 'threads': 1,
                             'scene.max_characters': 8})
    add = Client(probe, topics.ADD_CHARACTER)
    remove = Client(probe, topics.REMOVE_CHARACTER)
    assert probe.spin_until(lambda: len(stamps) > 30, 90.0), 'no joint states'

    # The stream is on the frame grid: consecutive frames are stamped one period apart (their
    # due times; how fast they arrive is the host's and is measured by `mcis bench live`).
    n0 = len(stamps)
    assert probe.spin_until(lambda: len(stamps) > n0 + 60, 90.0)
    gaps = np.diff(stamps[n0:]) / 1e9
    assert np.median(gaps) == pytest.approx(1 / FPS, abs=1e-4), gaps
    assert (gaps > 0).all(), gaps
    # Each frame (pre-serialized by the node) decodes to the full message: the character's
    # 69 joints, finite values, the fixed frame, and the due time as stamp (just passed).
    msg, received_ns = last[0]
    assert len(msg.name) == len(msg.position) == 69 and msg.name[0] == 'c0/pelvis_tx'
    assert np.isfinite(msg.position).all() and not msg.velocity and not msg.effort
    assert msg.header.frame_id == 'world'
    stamp_ns = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
    assert received_ns >= stamp_ns, (received_ns - stamp_ns) / 1e6

    # Join 3 (one with a spawn pose), leave 2, join 1.
    joined = []
    for i in range(3):
        params = {'x': 2.0, 'y': -1.0, 'yaw': 0.5} if i == 1 else {}
        ok, reason = add(**params)
        assert ok, reason
        joined.append(reason.split('=', 1)[1])
    assert probe.spin_until(lambda: len(_tracked(tracked)) == 7, 20.0), _tracked(tracked)
    for cid in ('c1', joined[0]):
        ok, reason = remove(id=cid)
        assert ok and reason == f'id={cid}', reason
    assert probe.spin_until(lambda: len(_tracked(tracked)) == 5, 20.0), _tracked(tracked)
    ok, reason = add(id='late')
    assert ok and reason == 'id=late'
    assert probe.spin_until(lambda: sorted(_tracked(tracked)) == sorted(
        ['c0', 'c2', 'c3', joined[1], joined[2], 'late']), 20.0), _tracked(tracked)

    # The publishers of the characters that left are gone (graph API of the probe).
    left = topics.character('c1', 'joint_states')
    full = f'{probe.node.get_namespace()}/{left}'
    assert probe.spin_until(lambda: probe.node.count_publishers(full) == 0, 20.0)
    assert probe.node.count_publishers(
        f'{probe.node.get_namespace()}/{topics.character("late", "joint_states")}') == 1

    # Bad requests: refused with a reason, nothing changes, the streams continue.
    for params, why in (({'id': 'c0'}, 'duplicate'), ({'x': math.nan, 'y': 0.0, 'yaw': 0.0},
                                                      'finite'),
                        ({'x': 1.0}, 'x, y and yaw'), ({'colour': 'red'}, 'unknown'),
                        ({'id': 'a b'}, 'ASCII letters, digits and underscores'),
                        # Issue 15: each stopped the generation worker (no topic name).
                        ({'id': '7'}, 'must start with a letter'), ({'id': 'a-b'}, 'ASCII'),
                        ({'id': '\u00e9'}, 'ASCII'), ({'id': '{x}'}, 'ASCII'),
                        ({'id': 'x' * 300}, 'at most 64 characters, got 300'),
                        ({'id': 7}, 'id must be a string, got integer 7'),
                        ({'x': 1e308, 'y': 0.0, 'yaw': 0.0}, 'beyond spawn_radius_m = 100 m')):
        ok, reason = add(**params)
        assert not ok and why in reason, (params, reason)
    ok, reason = add()  # the 7th real character
    assert ok, reason
    ok, reason = add()  # 8 = max_characters
    assert ok, reason
    ok, reason = add()
    assert not ok and 'full' in reason, reason
    for params, why in (({'id': 'nobody'}, 'unknown id'), ({}, 'needs one string'),
                        ({'id': 'a-b'}, 'ASCII')):  # no character has it: refused unlocked
        ok, reason = remove(**params)
        assert not ok and why in reason, (params, reason)

    # Parameters out of range are refused with the config's own reason.
    params_cli = probe.node.create_client(SetParameters, '/mcis/synthesis/set_parameters')
    assert probe.spin_until(params_cli.service_is_ready, 30.0)
    for name, value, why in (('sample_steps', 0, 'sample_steps'),
                             ('scene.guidance.smooth_scale', 0.5, 'smooth_scale'),
                             ('decision_timeout_s', -1.0, 'decision_timeout_s'),
                             ('scene.generation', 'parallel', 'generation')):
        future = params_cli.call_async(SetParameters.Request(parameters=[_param(name, value)]))
        assert probe.spin_until(future.done, 10.0)
        res = future.result().results[0]
        assert not res.successful and why in res.reason, (name, res.reason)
    # A value type that is no ParameterType: refused, the node runs on (it exited with 2).
    bad = Parameter(name='cluster_timeout_s', value=ParameterValue(type=11))
    future = params_cli.call_async(SetParameters.Request(parameters=[bad]))
    assert probe.spin_until(future.done, 10.0), 'the node did not answer'
    res = future.result().results[0]
    assert not res.successful and 'invalid parameter type 11' in res.reason, res.reason
    n1 = len(stamps)
    assert probe.spin_until(lambda: len(stamps) > n1 + FPS, 90.0), 'the stream stopped'


def _trajectory_phases_ms(start_node, probe, quiet_ms: float, clips: int = 8):
    """
    Return the frame phase (ms after a due frame) at which each trajectory was received.

    The frame grid is read from the joint states (stamped with their due times); the receive
    time is the middleware's, so the probe's own executor does not blur it.
    """
    ids = [f'c{i}' for i in range(8)]
    grid, received = [], []

    def on_state(msg):
        if not grid:
            grid.append(msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec)

    def on_trajectory(data, info):
        received.append(int(info['received_timestamp']))

    probe.node.create_subscription(JointState, topics.character('c0', 'joint_states'),
                                   on_state, qos.stream())
    for cid in ids:
        probe.node.create_subscription(JointTrajectory, topics.character(cid, 'trajectory'),
                                       on_trajectory, qos.events(10), raw=True)
    diags = probe.watch_diagnostics()
    node = start_node('synthesis', {'model': loop_model(), 'characters': len(ids),
                                    'threads': 1, 'trajectory_quiet_ms': quiet_ms})
    assert probe.spin_until(lambda: grid, 90.0), node.output()
    start = len(received)
    assert probe.spin_until(lambda: len(received) >= start + clips * len(ids), 60.0), \
        node.output()
    probe.spin_until(lambda: 'trajectory_holds' in diags.get('mcis: synthesis', {}), 5.0)
    period = 1e9 / FPS
    phases = [((t - grid[0]) % period) / 1e6 for t in received[start:]]
    return phases, int(diags.get('mcis: synthesis', {}).get('trajectory_holds', -1))


def test_trajectory_bursts_are_held_back_around_each_due_frame(start_node, probe):
    """trajectory_quiet_ms: no burst from 3 ms before a due frame to the quiet time after."""
    # A wide quiet time (20 of the 33 ms), so that bursts free to go would often land in it.
    phases, holds = _trajectory_phases_ms(start_node, probe, 20.0)
    # Bursts that were ready inside the quiet time were held (the rule itself, which frame
    # times are closed, is FrameClock's and tested in test/core/test_frame_clock.py; where the
    # bursts then arrive depends on the host's speed and is not asserted here).
    assert holds > 0 and phases


def test_without_a_quiet_time_no_burst_is_held(start_node, probe):
    """trajectory_quiet_ms 0: every burst goes out as soon as its clip is ready."""
    phases, holds = _trajectory_phases_ms(start_node, probe, 0.0)
    assert holds == 0 and phases


def test_joins_are_refused_at_capacity_and_diagnostics_say_so(start_node, probe):
    """capacity_characters forces the capacity: joins refused with the reason, until raised."""
    diags = probe.watch_diagnostics()
    start_node('synthesis', {'model': loop_model(), 'characters': 4, 'threads': 1,
                             'capacity_characters': 4})
    add = Client(probe, topics.ADD_CHARACTER)
    assert probe.spin_until(lambda: diags.get('mcis: synthesis', {}).get('characters') == '4',
                            90.0), diags  # the scene is up
    ok, reason = add()
    assert not ok and reason.startswith('at capacity: 4 characters'), reason
    assert probe.spin_until(
        lambda: diags.get('mcis: synthesis', {}).get('at_capacity', '').startswith(
            'at capacity: 4 characters'), 30.0), diags
    assert diags['mcis: synthesis']['characters'] == '4'  # nobody joined
    params = Client(probe, '/mcis/synthesis/set_parameters')
    assert params(capacity_characters=5) == (True, '')
    ok, reason = add()
    assert ok, reason
    ok, reason = add()
    assert not ok and reason.startswith('at capacity: 5 characters'), reason


def test_clips_over_the_budget_at_the_fewest_steps_go_to_the_fast_model(start_node, probe):
    """A budget no clip meets: down the steps to the distilled student, back without it."""
    diags = probe.watch_diagnostics()
    start_node('synthesis', {'model': loop_model(), 'characters': 4, 'threads': 1,
                             'sample_steps': 5, 'min_sample_steps': 4, 'step_budget': 0.001})

    def values():
        return diags.get('mcis: synthesis', {})
    assert probe.spin_until(lambda: 'fast_model_steps' in values(), 90.0), diags
    if values()['fast_model_steps'] == '0':
        pytest.skip('the model under test has no distilled student (MCIS_TEST_MODEL)')
    # 1 ms per clip: every clip is over, one rung down per clip, then the student's steps
    assert probe.spin_until(lambda: values().get('fast_model_active') == 'True'
                            and int(values().get('fast_clips', 0)) >= 2, 60.0), values()
    assert values()['sample_steps'] == values()['fast_model_steps']
    # where the per-clip protocol waits: no planner runs, so each round waited for decisions
    for part in ('plan', 'room', 'decisions', 'roots'):
        assert float(values()[f'wait_{part}_ms_p50']) >= 0.0, part
    assert float(values()['wait_decisions_ms_p50']) > 0.0
    assert not values()['at_capacity'].startswith('at capacity') or \
        'of the fast model' in values()['at_capacity']
    # without adaptive steps every clip is the model's own at sample_steps again
    params = Client(probe, '/mcis/synthesis/set_parameters')
    assert params(adaptive_steps=False) == (True, '')
    assert probe.spin_until(lambda: values().get('fast_model_active') == 'False'
                            and values().get('sample_steps') == '5', 30.0), values()
    fast = int(values()['fast_clips'])
    clips = int(values()['clips'])
    assert probe.spin_until(lambda: int(values().get('clips', 0)) >= clips + 2, 30.0)
    assert int(values()['fast_clips']) == fast
