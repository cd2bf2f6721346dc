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
Parameter descriptors over real DDS: what ``ros2 param describe`` shows, and the refusals.

The clustering and visualizer nodes (the cheapest to start) answer ``describe_parameters``
with the ranges, read-only flags and descriptions of the config specs, and refuse values out
of range, non-finite floats and read-only changes with a reason naming the parameter and the
bound, while an integer for a float parameter is taken.
"""

import math

from mcis_ros.core.config import field_spec, SceneConfig, VisualizerConfig
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters

pytestmark = pytest.mark.ros
TIMEOUT_S = 30.0


def _value(value) -> ParameterValue:
    if isinstance(value, str):
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    if isinstance(value, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    if isinstance(value, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))


class _Params:
    """Blocking describe / get / set calls on one node's parameter services."""

    def __init__(self, probe, node: str):
        self.probe = probe
        base = f'/mcis/{node}'
        self.describe_cli = probe.node.create_client(DescribeParameters,
                                                     f'{base}/describe_parameters')
        self.get_cli = probe.node.create_client(GetParameters, f'{base}/get_parameters')
        self.set_cli = probe.node.create_client(SetParameters, f'{base}/set_parameters')
        for cli in (self.describe_cli, self.get_cli, self.set_cli):
            assert probe.spin_until(cli.service_is_ready, TIMEOUT_S), node

    def _call(self, cli, request):
        # service_is_ready says the request reaches the server, not that its response can
        # come back yet (DDS matches the two directions on their own): a first request sent
        # then may go unanswered. Every call here is idempotent, so it is sent again.
        for _ in range(3):
            future = cli.call_async(request)
            if self.probe.spin_until(future.done, 10.0):
                return future.result()
            cli.remove_pending_request(future)
        raise AssertionError(f'no answer from {cli.srv_name} in 3 tries')

    def describe(self, *names):
        res = self._call(self.describe_cli, DescribeParameters.Request(names=list(names)))
        return {d.name: d for d in res.descriptors}

    def get(self, name):
        res = self._call(self.get_cli, GetParameters.Request(names=[name]))
        v = res.values[0]
        return {ParameterType.PARAMETER_DOUBLE: v.double_value,
                ParameterType.PARAMETER_INTEGER: v.integer_value,
                ParameterType.PARAMETER_STRING: v.string_value,
                ParameterType.PARAMETER_BOOL: v.bool_value}[v.type]

    def assign(self, name, value):
        req = SetParameters.Request(parameters=[Parameter(name=name, value=_value(value))])
        res = self._call(self.set_cli, req).results[0]
        return res.successful, res.reason


def test_descriptors_carry_the_specs_and_refusals_name_the_bound(start_node, probe):
    start_node('clustering')
    start_node('visualizer')
    clustering = _Params(probe, 'clustering')
    visualizer = _Params(probe, 'visualizer')

    # A float: closed range, open lower bound shown as its limit and said in words.
    d = clustering.describe('scene.guidance.smooth_scale', 'scene.guidance.tau_m2',
                            'scene.history_frames', 'scene.guidance.smooth_window')
    smooth = d['scene.guidance.smooth_scale']
    assert smooth.description == field_spec(SceneConfig, 'guidance.smooth_scale').description
    assert not smooth.read_only and not smooth.integer_range
    (r,) = smooth.floating_point_range
    assert (r.from_value, r.to_value, r.step) == (0.0, 1.0 / 16.0, 0.0)
    assert smooth.additional_constraints.startswith('a number in [0, 0.0625)')
    (r,) = d['scene.guidance.tau_m2'].floating_point_range
    assert (r.from_value, r.to_value) == (0.0, 100.0)
    assert d['scene.guidance.tau_m2'].additional_constraints == 'a number in (0, 100]'
    # An int: integer range (every number parameter is bounded on both sides).
    (r,) = d['scene.guidance.smooth_window'].integer_range
    assert (r.from_value, r.to_value, r.step) == (3, 1000, 0)
    (r,) = d['scene.history_frames'].integer_range
    assert r.from_value == 0
    assert d['scene.history_frames'].additional_constraints == 'an integer in [0, 1000000]'

    # Read-only: flagged, and refused while running.
    d = visualizer.describe('source', 'cpu_budget', 'frame_offset_ms', 'virtual')
    assert d['source'].read_only and not d['cpu_budget'].read_only
    assert d['source'].description == field_spec(VisualizerConfig, 'source').description
    (r,) = d['cpu_budget'].floating_point_range
    assert (r.from_value, r.to_value) == (0.0, 1.0)
    (r,) = d['frame_offset_ms'].floating_point_range
    assert (r.from_value, r.to_value) == (0.0, 100.0)
    assert d['virtual'].additional_constraints == "'ghost', 'hide' or 'show'"
    ok, reason = visualizer.assign('source', 'joint_states')
    assert not ok and 'read-only' in reason and 'source' in reason, reason

    # Out of range: refused naming the parameter and the bound, the value stays.
    ok, reason = visualizer.assign('cpu_budget', 1.5)
    assert not ok and 'cpu_budget' in reason and '1.0' in reason, reason
    ok, reason = visualizer.assign('cpu_budget', 2)  # an integer for a float: the spec's check
    assert not ok and reason == 'cpu_budget: must be in [0, 1]', reason
    ok, reason = clustering.assign('scene.guidance.smooth_window', 2)
    assert not ok and 'scene.guidance.smooth_window' in reason and '3' in reason, reason
    ok, reason = clustering.assign('scene.guidance.smooth_scale', 1.0 / 16.0)  # the open bound
    assert not ok and reason.startswith(
        'scene.guidance.smooth_scale: must be in [0, 0.0625)'), reason
    assert visualizer.get('cpu_budget') == 0.25
    # Non-finite and huge floats: refused (past the descriptor's finite range).
    for bad in (math.inf, 1e308, 1e-300):
        ok, reason = visualizer.assign('rate_hz', bad)
        assert not ok and 'rate_hz' in reason, (bad, reason)
    ok, reason = clustering.assign('scene.guidance.tau_m2', math.nan)
    assert not ok and 'scene.guidance.tau_m2' in reason, reason
    assert visualizer.get('rate_hz') == 15.0
    # A wrong type: refused with the expected type.
    ok, reason = visualizer.assign('rate_hz', 'fast')
    assert not ok and reason.startswith('rate_hz: expected float, got str'), reason

    # In range: taken, an integer for a float too.
    assert visualizer.assign('cpu_budget', 1) == (True, '')
    assert visualizer.assign('rate_hz', 12.5) == (True, '')
    assert clustering.assign('scene.guidance.smooth_window', 5) == (True, '')
    assert visualizer.get('rate_hz') == 12.5


def test_a_bad_start_value_exits_with_the_configs_message(start_node):
    node = start_node('clustering', {'scene.guidance.smooth_scale': 0.5})
    assert node.wait(timeout=TIMEOUT_S) == 2
    assert 'clustering: error: scene.guidance.smooth_scale: must be in [0, 0.0625)' in \
        node.output(), node.output()
