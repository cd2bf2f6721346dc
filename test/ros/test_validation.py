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
Validation at the ROS boundary (issue 15): requests and messages a node refuses and survives.

Without nodes: ``spawn_request`` answers the reported ids with what is wrong, and a request
parameter of no usable type and a yaw beyond the heading bound too (both found by ``mcis bench
robustness``); every id the id rule takes makes valid topic names (rclpy's own check) and the
reported ones do not, and every float parameter's descriptor and ``replace_dotted`` refuse
non-finite and huge values. Over
real DDS: a ``set_parameters`` request with a value type that is no ``ParameterType`` is
refused with a reason and the node keeps answering (it exited with code 2 before), and
malformed messages on every JSON topic are dropped and counted by reason on ``/diagnostics``
while the nodes keep running; bytes that are no message of a typed subscription's type never
reach the node (the middleware drops them) and the node runs on.
"""

import json
import math
from typing import Callable

from mcis_ros.core.config import (
    leaves, LiveConfig, PlannerNodeConfig, SceneConfig, VisualizerConfig)
from mcis_ros.core.interaction.fuzz import REPORTED_IDS
from mcis_ros.core.interaction.ids import check_id
from mcis_ros.ros import conversions as conv
from mcis_ros.ros import qos, topics
from mcis_ros.ros.params import descriptors, replace_dotted
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters, SetParametersAtomically
from rclpy.exceptions import InvalidTopicNameException
from rclpy.validate_full_topic_name import validate_full_topic_name
from std_msgs.msg import String

pytestmark = pytest.mark.ros
TIMEOUT_S = 30.0


def test_spawn_requests_say_what_is_wrong_with_the_id():
    for cid in REPORTED_IDS + ('a b', 'a__b'):
        with pytest.raises(ValueError, match=r'^id '):
            conv.spawn_request({'id': cid})
    with pytest.raises(ValueError, match=r'^id must be a string, got integer 7$'):
        conv.spawn_request({'id': 7})
    with pytest.raises(ValueError, match=r'^id must be at most 64 characters, got 300$'):
        conv.spawn_request({'id': 'x' * 300})
    assert conv.spawn_request({'id': 'late'}) == ('late', None)
    cid, pose = conv.spawn_request({'id': 'g1', 'x': 1.0, 'y': 2.0, 'yaw': 7.0})
    assert cid == 'g1' and pose[:2] == (2.0, 1.0)
    assert pose[2] == pytest.approx(7.0 - 2.0 * math.pi)  # wrapped to [-pi, pi]


@pytest.mark.parametrize('type_', [
    ParameterType.PARAMETER_NOT_SET, 10, 11, 255, ParameterType.PARAMETER_BYTE_ARRAY,
    ParameterType.PARAMETER_INTEGER_ARRAY, ParameterType.PARAMETER_STRING_ARRAY])
def test_a_request_parameter_without_one_usable_value_is_refused_not_taken_as_absent(type_):
    # Found by mcis bench robustness: an id of type 11 (or NOT_SET, or an array) read as no id
    # at all, and add_character answered id=c3: a new character joined on a bad request.
    param = Parameter(name='id', value=ParameterValue(type=type_))
    with pytest.raises(ValueError, match=r'^id: '):
        conv.parameter_values([param])
    good = Parameter(name='id', value=ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                     string_value='late'))
    assert conv.parameter_values([good]) == {'id': 'late'}


def test_a_spawn_yaw_beyond_the_heading_bound_is_refused():
    # Found by mcis bench robustness: yaw = -1e308 was taken (wrapped to a meaningless angle).
    for yaw in (1e308, -1e308, 1000.5):
        with pytest.raises(ValueError, match=r'^yaw must be within'):
            conv.spawn_request({'id': 'g1', 'x': 1.0, 'y': 2.0, 'yaw': yaw})
    assert conv.spawn_request({'id': 'g1', 'x': 1.0, 'y': 2.0, 'yaw': -999.0})[1] is not None


def test_the_id_rule_makes_valid_topic_names_and_the_reported_ids_do_not():
    for cid in ('c0', 'late', 'virtual_3_1', 'A9', 'x' * 64):
        check_id(cid)
        for leaf in ('joint_states', 'trajectory', 'robot_description'):
            validate_full_topic_name(f'/mcis/{topics.character(cid, leaf)}')
    for cid in ('7', 'a-b', '{x}'):  # each made the synthesis node's worker stop
        with pytest.raises(InvalidTopicNameException):
            validate_full_topic_name(f'/mcis/{topics.character(cid, "joint_states")}')


def _float_params():
    for cfg in (LiveConfig(), SceneConfig(), PlannerNodeConfig(), VisualizerConfig()):
        for name, leaf in leaves(type(cfg)).items():
            if leaf.kind is float:
                yield cfg, name


def test_every_float_parameter_is_finite_and_bounded_in_its_descriptor():
    params = list(_float_params())
    assert len(params) >= 20
    for cfg, name in params:
        (r,) = descriptors(cfg)[name].floating_point_range
        assert math.isfinite(r.from_value) and math.isfinite(r.to_value), name
        assert r.to_value <= 1e4, (name, r.to_value)
        for bad in (math.inf, -math.inf, math.nan, 1e308, -1e308):
            with pytest.raises(ValueError, match=f'^{name}: must be'):
                replace_dotted(cfg, {name: bad})


def _raw(name: str, type_: int) -> Parameter:
    return Parameter(name=name, value=ParameterValue(type=type_))


def _call(probe, node, cli, request, tries: int = 3):
    """
    Return the answer of a service call; fail if the node exits.

    A call is sent again (up to ``tries`` times) if no answer came in 10 s while the node
    still runs: under CI load the server can answer before it has discovered the client's
    reader, and DDS then drops the answer (the requests here are idempotent).
    """
    for _ in range(tries):
        future = cli.call_async(request)
        if probe.spin_until(future.done, 10.0):
            return future.result()
        assert node.running, f'no answer: the node has exited\n{node.output()}'
        cli.remove_pending_request(future)
    raise AssertionError(f'no answer in {tries} tries of 10 s while the node runs\n'
                         f'{node.output()}')


@pytest.mark.parametrize('module, params, name', [
    ('clustering', {}, 'scene.guidance.tau_m2'),
    ('visualizer', {}, 'rate_hz'),
    ('planner', {'policy': 'keep'}, 'decision_wait_s'),
])
def test_a_parameter_of_an_invalid_type_is_refused_and_the_node_runs(start_node, probe, module,
                                                                     params, name):
    node = start_node(module, params)
    base = f'/mcis/{module}'
    set_cli = probe.node.create_client(SetParameters, f'{base}/set_parameters')
    atomic_cli = probe.node.create_client(SetParametersAtomically,
                                          f'{base}/set_parameters_atomically')
    for cli in (set_cli, atomic_cli):
        assert probe.spin_until(cli.service_is_ready, TIMEOUT_S), node.output()
    res = _call(probe, node, set_cli, SetParameters.Request(parameters=[_raw(name, 11)]))
    (result,) = res.results
    assert not result.successful
    assert result.reason == f'{name}: invalid parameter type 11 (not a ParameterType)'
    res = _call(probe, node, atomic_cli, SetParametersAtomically.Request(
        parameters=[_raw(name, 255), _raw(name, ParameterType.PARAMETER_DOUBLE)]))
    assert not res.result.successful and 'invalid parameter type 255' in res.result.reason
    # A mixed request: the bad one refused, the good one taken; the node still answers.
    good = Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                     double_value=0.5))
    res = _call(probe, node, set_cli, SetParameters.Request(parameters=[_raw(name, 11), good]))
    assert [r.successful for r in res.results] == [False, True], res.results
    assert node.running, node.output()
    assert node.stop() == 0


BAD_TEXTS = ['[]', '{not json', '{"clip": 1e999, "groups": [], "clusters": {}}', 'NaN',
             '[' * 100_000, json.dumps({'clip': 'x'}), '"plan"', '{}']


def test_malformed_messages_are_dropped_and_counted_by_reason(start_node, probe):
    nodes = [start_node('clustering'), start_node('visualizer'),
             start_node('planner', {'policy': 'keep'})]
    diags = probe.watch_diagnostics()
    pubs = {topic: probe.node.create_publisher(String, topic, profile) for topic, profile in (
        (topics.SCENE_STATE, qos.events()), (topics.CLUSTERS, qos.latched()),
        (topics.DECISIONS, qos.events()), (topics.TRACKED, qos.latched()))}
    wanted = {topics.SCENE_STATE: 2, topics.CLUSTERS: 2, topics.TRACKED: 1}
    assert probe.spin_until(lambda: all(pubs[t].get_subscription_count() >= n
                                        for t, n in wanted.items()), TIMEOUT_S)
    n = len(BAD_TEXTS)

    def counted(c_n: int, v_n: int, p_n: int) -> Callable[[], bool]:
        def done() -> bool:
            c, v, p = (diags.get(f'mcis: {k}', {})
                       for k in ('clustering', 'visualizer', 'planner'))
            return c.get('bad_messages') == str(c_n) and v.get('bad_messages') == str(v_n) \
                and p.get('bad_messages') == str(p_n)
        return done

    # One at a time, each counted before the next: the latched topics keep one message, and a
    # second one sent before the first was taken replaces it (a fixed pause lost one under load).
    for k, text in enumerate(BAD_TEXTS, 1):
        for topic in (topics.SCENE_STATE, topics.CLUSTERS, topics.DECISIONS):
            pubs[topic].publish(String(data=text))
        assert probe.spin_until(counted(k, k, 2 * k), TIMEOUT_S), (text, diags)
    pubs[topics.TRACKED].publish(String(data=' '.join(f'c{i}' for i in range(3000))))
    assert probe.spin_until(counted(n, n + 1, 2 * n), TIMEOUT_S), diags
    pubs[topics.TRACKED].publish(String(data='c0 a-b'))
    assert probe.spin_until(counted(n, n + 2, 2 * n), TIMEOUT_S), diags
    # The latched '[]' stays on the clusters topic (it stopped the graph before).
    pubs[topics.CLUSTERS].publish(String(data='[]'))
    assert probe.spin_until(counted(n, n + 3, 2 * n + 1), TIMEOUT_S), diags
    assert all(node.running for node in nodes), [node.output() for node in nodes]
    clustering, visualizer = diags['mcis: clustering'], diags['mcis: visualizer']
    assert clustering['dropped: scene_state: not a JSON object'] == '2'  # '[]' and '"plan"'
    assert clustering['dropped: scene_state: nested too deeply'] == '1'
    assert clustering['dropped: scene_state: not JSON'] == '3'  # '{not json', 1e999, NaN
    assert clustering['dropped: scene_state: characters: missing'] == '2'
    assert visualizer['dropped: clusters: not a JSON object'] == '3'
    assert visualizer['dropped: tracked: ids: must have 1024 items at most'] == '1'
    assert visualizer['dropped: tracked: ids: not a valid id'] == '1'
    assert diags['mcis: planner']['dropped: clusters: not a JSON object'] == '3'
    assert visualizer['subscriptions'] == '0'
    for node in nodes:
        assert node.stop() == 0


def test_bytes_that_are_no_message_never_reach_a_typed_subscription(start_node, probe):
    # A String whose length field runs past the bytes (and a sample shorter than its CDR
    # header): rmw cannot deserialize them, logs it and drops them; the node's callback never
    # sees them, so they are not counted, and the next text is taken as always.
    node = start_node('clustering')
    diags = probe.watch_diagnostics()
    pub = probe.node.create_publisher(String, topics.SCENE_STATE, qos.events())
    assert probe.spin_until(lambda: pub.get_subscription_count() >= 1, TIMEOUT_S)
    header = bytes([0, 1, 0, 0])  # CDR, little endian
    for data in (header + (2 ** 31).to_bytes(4, 'little') + b'{}', header[:2],
                 header + (100).to_bytes(4, 'little') + b'short'):
        pub.publish(data)
    pub.publish(String(data='[]'))  # a text the node refuses: counted once
    assert probe.spin_until(
        lambda: diags.get('mcis: clustering', {}).get('bad_messages') == '1', TIMEOUT_S), diags
    probe.spin_for(1.5)  # a later diagnostics round: still one
    assert diags['mcis: clustering']['bad_messages'] == '1', diags
    assert diags['mcis: clustering']['dropped: scene_state: not a JSON object'] == '1'
    assert node.running, node.output()
    assert node.stop() == 0
