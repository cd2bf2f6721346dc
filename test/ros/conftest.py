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
Shared fixtures of the ROS tests: real nodes over real DDS, isolated per test session.

- ``ros_domain`` (session, used by the others): sets a ``ROS_DOMAIN_ID`` of this session's
  own (from the pid; 1..100 without 61-63, which manual runs use) and
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; returns the id.
- ``start_node`` (function): ``start_node('clustering', {'scene.spawn_distance_m': 3.0})``
  runs ``mcis_ros.nodes.<module>.main`` in a subprocess with
  ``--ros-args -r __ns:=/mcis -p name:=value ...`` and returns a :class:`NodeProcess`. At the
  end of the test every node still running is stopped with SIGINT and must exit with code 0.
- ``probe`` (function): a :class:`Probe`, an rclpy node in the namespace ``/mcis`` in a private
  ``rclpy.Context`` (the test process never touches the global context).

``run_bench(*argv)`` runs ``mcis bench ARGV`` in a subprocess (the bench tests).

Nodes run with ``OMP_NUM_THREADS=1``; their output is kept in a log file that assertion
messages can quote (``NodeProcess.output()``).
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Callable, Dict, List, Optional

from diagnostic_msgs.msg import DiagnosticArray
from mcis_ros.core import paths
from mcis_ros.ros.spin import BACKSTOP_S, TEARDOWN_TIMEOUT_S
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions

NAMESPACE = '/mcis'
# A node's teardown guard ends a hung teardown by itself (mcis_ros/ros/spin.py: exit 0 after
# TEARDOWN_TIMEOUT_S, or a stack dump and exit 1 BACKSTOP_S later); wait past both, so that
# a test sees what the guard did instead of killing the node first.
STOP_TIMEOUT_S = TEARDOWN_TIMEOUT_S + BACKSTOP_S + 3.0
RESERVED_DOMAINS = (0, 61, 62, 63)


def session_domain_id(pid: Optional[int] = None) -> int:
    """Return this session's ROS_DOMAIN_ID: from the pid, in 1..100 without 61-63."""
    allowed = [d for d in range(1, 101) if d not in RESERVED_DOMAINS]
    return allowed[(os.getpid() if pid is None else pid) % len(allowed)]


def ros_arg(value) -> str:
    """
    Return a parameter value as ``-p name:=<value>`` text (YAML, as rcl parses it).

    Strings pass as they are: quote one yourself (``"'3'"``) if YAML would read another type.
    """
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    return str(value)


def node_command(module: str, params: Dict[str, object], namespace: str = NAMESPACE):
    """Return the argv and environment that run node ``module`` with ``params``."""
    cmd = [sys.executable, '-c',
           f'import sys; from mcis_ros.nodes.{module} import main; sys.exit(main())',
           '--ros-args', '-r', f'__ns:={namespace}']
    for name, value in params.items():
        cmd += ['-p', f'{name}:={ros_arg(value)}']
    return cmd, dict(os.environ, OMP_NUM_THREADS='1', PYTHONUNBUFFERED='1')


def run_bench(*argv: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    """Run ``mcis bench ARGV`` on the shipped model (skip without one); return the process."""
    try:
        paths.find(paths.DEFAULT_MODEL)
    except FileNotFoundError as exc:
        pytest.skip(f'no shipped model: {exc}')
    return subprocess.run([sys.executable, '-m', 'mcis_ros.cli.main', 'bench', *argv],
                          capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ, OMP_NUM_THREADS='1'))


class NodeProcess:
    """One node of mcis_ros running in a subprocess (see ``start_node``)."""

    def __init__(self, module: str, params: Dict[str, object], log_path: Path,
                 namespace: str = NAMESPACE, env: Optional[Dict[str, str]] = None):
        self.module = module
        self.log_path = log_path
        cmd, full_env = node_command(module, params, namespace)
        full_env.update(env or {})
        self._log = open(log_path, 'w')
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                     env=full_env)

    @property
    def running(self) -> bool:
        """Return whether the process still runs."""
        return self.proc.poll() is None

    def output(self, tail: int = 4000) -> str:
        """Return the last ``tail`` characters the node printed."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')[-tail:]

    def wait(self, timeout: float) -> int:
        """Wait for the process to end by itself; return its exit code."""
        return self.proc.wait(timeout=timeout)

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> int:
        """Send SIGINT (a clean shutdown), wait, and return the exit code (kill on timeout)."""
        if self.running:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
                self._log.close()
                raise AssertionError(f'{self.module} did not stop within {timeout} s on '
                                     f'SIGINT:\n{self.output()}')
        self._log.close()
        return self.proc.returncode


class Probe:
    """An rclpy node in a private context, with helpers to wait for things to happen."""

    def __init__(self, name: str = 'probe', namespace: str = NAMESPACE,
                 domain_id: Optional[int] = None):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.diagnostics: Dict[str, Dict[str, str]] = {}
        self._diag_sub = None

    def spin_for(self, seconds: float) -> None:
        """Process callbacks for ``seconds``."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))

    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Process callbacks until ``predicate()`` holds (True) or ``timeout`` s pass (False)."""
        deadline = time.monotonic() + timeout
        while True:
            if predicate():
                return True
            if time.monotonic() >= deadline:
                return False
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))

    def collect(self, msg_type, topic: str, qos: QoSProfile) -> List[object]:
        """Subscribe and return the list that every received message is appended to."""
        received: List[object] = []
        self.node.create_subscription(msg_type, topic, received.append, qos)
        return received

    def watch_diagnostics(self) -> Dict[str, Dict[str, str]]:
        """Keep ``{status name: {key: value}}`` of the newest ``/diagnostics`` per status."""
        if self._diag_sub is None:
            def store(msg: DiagnosticArray) -> None:
                for status in msg.status:
                    self.diagnostics[status.name] = {kv.key: kv.value for kv in status.values}
            self._diag_sub = self.node.create_subscription(
                DiagnosticArray, '/diagnostics', store, 10)
        return self.diagnostics

    def subscribers(self, topic: str) -> List[str]:
        """Return the fully qualified node names subscribed to ``topic`` (graph API)."""
        name = topic if topic.startswith('/') else f'{self.node.get_namespace()}/{topic}'
        return sorted(f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                      for i in self.node.get_subscriptions_info_by_topic(name))

    def has_node(self, name: str, namespace: str = NAMESPACE) -> bool:
        """Return whether the graph shows a node ``name`` in ``namespace``."""
        return (name, namespace) in self.node.get_node_names_and_namespaces()

    def close(self) -> None:
        """Destroy the node and shut the private context down."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


@pytest.fixture(scope='session')
def ros_domain(tmp_path_factory):
    """
    Give this test session its own DDS domain, on localhost only; return the domain id.

    And its own ROS_HOME (logs, synthesis resume files), never the user's.
    """
    keys = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_HOME')
    saved = {k: os.environ.get(k) for k in keys}
    domain = session_domain_id()
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_HOME'] = str(tmp_path_factory.mktemp('ros_home'))
    yield domain
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture
def start_node(ros_domain, tmp_path):
    """Return ``start(module, params=None, env=None)`` -> NodeProcess; stop all at the end."""
    started: List[NodeProcess] = []

    def start(module: str, params: Optional[Dict[str, object]] = None,
              env: Optional[Dict[str, str]] = None) -> NodeProcess:
        log = tmp_path / f'{module}-{len(started)}.log'
        # The test's own ROS_HOME: a synthesis node killed by one test leaves a resume file
        # that no other test's node may resume.
        env = dict({'ROS_HOME': str(tmp_path / 'ros_home')}, **(env or {}))
        node = NodeProcess(module, dict(params or {}), log, env=env)
        started.append(node)
        return node

    yield start
    failures = []
    for node in reversed(started):
        was_running = node.running
        try:
            code = node.stop()
        except AssertionError as exc:  # did not stop: killed; go on with the others
            failures.append(str(exc))
            continue
        if was_running and code != 0:
            failures.append(f'{node.module} exited with {code} on SIGINT:\n{node.output()}')
    assert not failures, '\n'.join(failures)


@pytest.fixture
def probe(ros_domain):
    """Return a Probe node (private context, namespace /mcis) in this session's domain."""
    p = Probe(domain_id=ros_domain)
    yield p
    p.close()
