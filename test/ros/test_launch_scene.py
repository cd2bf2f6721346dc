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
launch_testing test of ``launch/scene.launch.py``: the four nodes come up and talk.

Runs where ``launch_testing`` is installed (a ROS 2 machine, or the scratch environment of
docs/launch_testing.md) with ``colcon test``, ``python -m pytest`` (its pytest plugin) or
``launch_test``; elsewhere (the PyPI wheels) the module is skipped. The launch uses a short
configuration (3 characters, 2 DDIM steps, one torch thread, random policy) and its own
``ROS_DOMAIN_ID``: ``$MCIS_TEST_DOMAIN_ID`` where set, else one from the pid (101-200). The
model: ``$MCIS_TEST_MODEL`` or the shipped one; without either, or where ``mcis_ros`` is not
built and sourced (``colcon build``, ``source install/setup.bash``: ``ros2 launch`` finds the
nodes through the ament index), the tests are skipped.
"""

import atexit
from contextlib import contextmanager
import os
from pathlib import Path
import tempfile
import time
import unittest

import pytest

pytest.importorskip('launch_testing', reason='launch_testing is not installed (ROS 2 only; '
                                             'see docs/launch_testing.md)')

from ament_index_python.packages import get_package_prefix  # noqa: E402, I100
from launch import LaunchDescription  # noqa: E402
from launch.actions import (  # noqa: E402
    IncludeLaunchDescription, PopEnvironment, PushEnvironment, SetEnvironmentVariable)
from launch.launch_description_sources import PythonLaunchDescriptionSource  # noqa: E402
import launch_testing.actions  # noqa: E402
import launch_testing.asserts  # noqa: E402
import launch_testing.markers  # noqa: E402
from launch_testing_ros import WaitForTopics  # noqa: E402
from mcis_ros.core import paths  # noqa: E402
from mcis_ros.ros.param_file import read_params_file  # noqa: E402
import rclpy  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402
import yaml  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
LAUNCH_FILE = ROOT / 'launch' / 'scene.launch.py'
PACKAGE = 'mcis_ros'
NAMESPACE = '/mcis'
NODES = ('synthesis', 'clustering', 'planner', 'visualizer')


def _domain() -> str:
    """Return our DDS domain: ``$MCIS_TEST_DOMAIN_ID``, else 101..200 from the pid."""
    # 101..200 keeps apart from conftest's 1..100 and the manual 61-63.
    text = os.environ.get('MCIS_TEST_DOMAIN_ID', '').strip()
    if not text:
        return str(101 + os.getpid() % 100)
    if not text.isdigit() or not 0 <= int(text) <= 232:
        raise ValueError(f'MCIS_TEST_DOMAIN_ID={text!r}: use a ROS domain id, 0..232')
    return text


DOMAIN = _domain()
STARTUP_TIMEOUT_S = 120.0  # model loading on a busy 2-core machine


def _model():
    env = os.environ.get('MCIS_TEST_MODEL')
    if env:
        return env
    try:
        return str(paths.find(paths.DEFAULT_MODEL))
    except FileNotFoundError:
        return None


def _not_built():
    """Return why ``ros2 launch`` cannot find the package's nodes, or None."""
    try:
        get_package_prefix(PACKAGE)
    except (LookupError, OSError, ValueError) as exc:
        return (f'{PACKAGE} is not in the ament index ({exc}): colcon build, then source '
                'install/setup.bash')
    return None


MODEL = _model()
NO_MODEL = 'no model: set MCIS_TEST_MODEL=<stem> (or ship mcis_ros/assets/weights/model.*)'
SKIP = _not_built() or (None if MODEL else NO_MODEL)
# make ros-test sets it: there a skip would hide that the launch was never tested.
REQUIRED = os.environ.get('MCIS_TEST_REQUIRE_ROS_TOOLS') == '1'


def _skip_if_unavailable(test: unittest.TestCase):
    """Skip ``test`` where the launch could not run (fail instead under make ros-test)."""
    if SKIP and REQUIRED:
        test.fail(f'{SKIP} (MCIS_TEST_REQUIRE_ROS_TOOLS=1)')
    if SKIP:
        test.skipTest(SKIP)


def _short_params_file() -> str:
    """Write the shipped scene.yaml with a light live configuration; return its path."""
    text = (ROOT / 'config' / 'scene.yaml').read_text()
    read_params_file(text)  # the shipped file must parse
    doc = yaml.safe_load(text)
    doc['/**/synthesis']['ros__parameters'].update(threads=1, sample_steps=2)
    fd, path = tempfile.mkstemp(prefix='mcis_launch_test_', suffix='.yaml')
    with os.fdopen(fd, 'w') as f:
        yaml.safe_dump(doc, f)
    atexit.register(os.unlink, path)
    return path


@pytest.mark.launch_test
@launch_testing.markers.keep_alive
def generate_test_description():
    """Launch the scene (short configuration, own domain) and signal readiness at once."""
    if SKIP:
        return LaunchDescription([launch_testing.actions.ReadyToTest()])
    scene = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(str(LAUNCH_FILE)),
        launch_arguments={'params_file': _short_params_file(), 'rviz': 'false',
                          'model': MODEL, 'characters': '3',
                          'use_learned_planner': 'false'}.items())
    return LaunchDescription([
        # The nodes get the domain; the environment of this process is restored right after.
        PushEnvironment(),
        SetEnvironmentVariable('ROS_DOMAIN_ID', DOMAIN),
        SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'),
        SetEnvironmentVariable('OMP_NUM_THREADS', '1'),
        scene,
        PopEnvironment(),
        launch_testing.actions.ReadyToTest(),
    ])


@contextmanager
def _in_domain():
    """Make rclpy contexts created inside the block join the launched nodes' domain."""
    saved = {k: os.environ.get(k) for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')}
    os.environ.update(ROS_DOMAIN_ID=DOMAIN, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class TestSceneGraph(unittest.TestCase):
    """While the scene runs: every node is in the graph and every stream flows."""

    def setUp(self):
        _skip_if_unavailable(self)

    def test_streams_flow(self):
        topics = [(f'{NAMESPACE}/characters/c0/joint_states', JointState),
                  (f'{NAMESPACE}/markers', MarkerArray),
                  (f'{NAMESPACE}/clusters', String),
                  (f'{NAMESPACE}/decisions', String)]
        with _in_domain():
            wait = WaitForTopics(topics, timeout=STARTUP_TIMEOUT_S)
        try:
            self.assertTrue(wait.wait(), f'no messages on {sorted(wait.topics_not_received())}')
            decision = wait.received_messages(f'{NAMESPACE}/decisions')[0]
            self.assertIn('"policy": "random"', decision.data)  # use_learned_planner:=false
            state = wait.received_messages(f'{NAMESPACE}/characters/c0/joint_states')[0]
            self.assertEqual(len(state.name), 69)
        finally:
            wait.shutdown()

    def test_all_nodes_in_namespace(self):
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=int(DOMAIN),
                   signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = rclpy.create_node('launch_test_graph', context=context)
            deadline = time.monotonic() + STARTUP_TIMEOUT_S
            missing = set(NODES)
            while missing and time.monotonic() < deadline:
                seen = set(node.get_node_names_and_namespaces())
                missing = {n for n in NODES if (n, NAMESPACE) not in seen}
                time.sleep(0.2)
            self.assertFalse(missing, f'nodes not in {NAMESPACE}: {sorted(missing)}')
            node.destroy_node()
        finally:
            context.try_shutdown()


@launch_testing.post_shutdown_test()
class TestSceneShutdown(unittest.TestCase):
    """After launch's SIGINT every node has stopped cleanly."""

    def test_exit_codes(self, proc_info):
        _skip_if_unavailable(self)
        self.assertEqual(len(proc_info.process_names()), len(NODES))
        # 0 only: a node that took a second SIGINT while it shut down (Ctrl-C reaches the
        # process group, launch forwards it again) still exits cleanly (ros/spin.py).
        launch_testing.asserts.assertExitCodes(
            proc_info, allowable_exit_codes=[launch_testing.asserts.EXIT_OK])
