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
Smoke test of the graph with the ROS command-line tools, as a ROS user drives it.

``ros2 launch mcis_ros scene.launch.py rviz:=false characters:=4`` in its own process group and
``ROS_DOMAIN_ID`` (``$MCIS_TEST_DOMAIN_ID`` where set, else 201-230 from the pid); then
``ros2 node list`` shows the four nodes, ``ros2 topic hz`` sees c0's joint states (the rate is
printed, not asserted: hosts differ), ``ros2 service call`` joins a character and makes it
leave, a synthesis node killed with SIGKILL is respawned and resumes c0..c3 from its resume
file, and SIGINT to the process group (Ctrl-C in a terminal) ends every process with exit code
0: launch reports "process has finished cleanly" for each node, and nothing prints a traceback.

Needs ``ros2`` (ros2cli, ros2launch) and the package built and sourced (``colcon build``,
``source install/setup.bash``); elsewhere (the PyPI wheels, plain ``make test``) it is skipped,
and ``make ros-test`` (``test/ros_tools/run.sh``) makes that skip a failure.
"""

import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import time

import psutil
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = 'mcis_ros'
NAMESPACE = '/mcis'
NODES = ('synthesis', 'clustering', 'planner', 'visualizer')
TOPIC = f'{NAMESPACE}/characters/c0/joint_states'
# Hang guards only, far above what a slow host takes (model loading on a busy 2-core machine).
STARTUP_TIMEOUT_S = 180.0
CLI_TIMEOUT_S = 60.0
HZ_LISTEN_S = 5.0
STOP_TIMEOUT_S = 60.0


def _domain() -> str:
    """Return our DDS domain: ``$MCIS_TEST_DOMAIN_ID``, else 201..230 from the pid."""
    # 201..230: apart from conftest's 1..100, the launch test's 101..200 and the manual 61-63.
    text = os.environ.get('MCIS_TEST_DOMAIN_ID', '').strip()
    if not text:
        return str(201 + os.getpid() % 30)
    if not text.isdigit() or not 0 <= int(text) <= 232:
        raise ValueError(f'MCIS_TEST_DOMAIN_ID={text!r}: use a ROS domain id, 0..232')
    return text


def _unavailable():
    """Return why the ROS tools cannot drive the graph here, or None."""
    if shutil.which('ros2') is None:
        return 'ros2 is not on PATH'
    try:
        import launch  # noqa: F401
        from ament_index_python.packages import get_package_share_directory
        import ros2launch  # noqa: F401
    except ImportError as exc:
        return f'{exc.name} is not installed'
    try:
        share = Path(get_package_share_directory(PACKAGE))
    except (LookupError, OSError, ValueError):
        return f'{PACKAGE} is not in the ament index (colcon build; source install/setup.bash)'
    if not (share / 'launch' / 'scene.launch.py').is_file():
        return f'{share} has no launch/scene.launch.py'
    return None


def _short_params_file(tmp_path: Path) -> Path:
    """Write the shipped scene.yaml with a light live configuration; return its path."""
    doc = yaml.safe_load((ROOT / 'config' / 'scene.yaml').read_text())
    # One torch thread, 2 DDIM steps; a fixed capacity, so that a busy host does not refuse
    # the join as "at capacity" (that refusal has its own tests).
    doc['/**/synthesis']['ros__parameters'].update(
        threads=1, sample_steps=2, capacity_characters=16)
    path = tmp_path / 'scene_smoke.yaml'
    path.write_text(yaml.safe_dump(doc))
    return path


class Launch:
    """``ros2 launch`` in its own session (process group); output kept in a file."""

    def __init__(self, args, env, log_path: Path):
        self.log_path = log_path
        self.log = open(log_path, 'w')
        # SIGINT back to its default in the child: a shell that started us in the background
        # may have left it ignored, and an ignored SIGINT stays ignored across exec.
        self.proc = subprocess.Popen(
            ['ros2', 'launch', PACKAGE, 'scene.launch.py', *args], env=env,
            stdout=self.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        self.pgid = self.proc.pid

    def output(self) -> str:
        self.log.flush()
        return self.log_path.read_text(errors='replace')

    def tail(self, chars: int = 4000) -> str:
        return '\n--- ros2 launch output (tail) ---\n' + self.output()[-chars:]

    def group_alive(self) -> bool:
        try:
            os.killpg(self.pgid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    def interrupt(self, timeout_s: float) -> bool:
        """SIGINT to the whole group (as Ctrl-C); True if every process is gone in time."""
        if self.group_alive():
            os.killpg(self.pgid, signal.SIGINT)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None and not self.group_alive():
                return True
            time.sleep(0.2)
        return False

    def kill(self):
        if self.group_alive():
            os.killpg(self.pgid, signal.SIGKILL)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
        self.log.close()


def _node_process(launch: Launch, name: str) -> psutil.Process:
    """Return the process of node ``name`` under ``ros2 launch`` (waits for it)."""
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < deadline:
        for proc in psutil.Process(launch.proc.pid).children(recursive=True):
            try:
                if f'__node:={name}' in proc.cmdline():
                    return proc
            except psutil.Error:
                continue
        time.sleep(0.2)
    raise AssertionError(f'no {name} process under ros2 launch' + launch.tail())


def _cli(env, *args, timeout_s: float = CLI_TIMEOUT_S) -> str:
    """Run ``ros2 <args>``; return its output (stdout and stderr)."""
    proc = subprocess.run(['ros2', *args], env=env, stdin=subprocess.DEVNULL,
                          capture_output=True, text=True, timeout=timeout_s)
    return proc.stdout + proc.stderr


def _wait_for_nodes(launch: Launch, env) -> set:
    """Poll ``ros2 node list`` until it shows every node; return the names still missing."""
    wanted = {f'{NAMESPACE}/{n}' for n in NODES}
    listed = set()
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < deadline and launch.proc.poll() is None:
        listed = set(_cli(env, 'node', 'list', '--no-daemon', '--spin-time', '2').split())
        if wanted <= listed:
            return set()
        time.sleep(1.0)
    return wanted - listed if launch.proc.poll() is None else wanted


def _topic_hz(env, log_path: Path):
    """Listen with ``ros2 topic hz`` (bounded); return its average rates (Hz) and output."""
    with open(log_path, 'w') as log:
        proc = subprocess.Popen(
            ['ros2', 'topic', 'hz', TOPIC], env=env, stdin=subprocess.DEVNULL, stdout=log,
            stderr=subprocess.STDOUT,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        try:
            # Listen HZ_LISTEN_S more once it prints a first rate (discovery takes a while).
            deadline = time.monotonic() + STARTUP_TIMEOUT_S
            while time.monotonic() < deadline and proc.poll() is None:
                if 'average rate' in log_path.read_text(errors='replace'):
                    time.sleep(HZ_LISTEN_S)
                    break
                time.sleep(0.5)
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=CLI_TIMEOUT_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    out = log_path.read_text(errors='replace')
    return [float(r) for r in re.findall(r'average rate: ([0-9.]+)', out)], out


def _service_call(env, service: str, request: str) -> str:
    return _cli(env, 'service', 'call', f'{NAMESPACE}/{service}',
                'rcl_interfaces/srv/SetParameters', request)


@pytest.mark.ros
@pytest.mark.slow
def test_launch_with_ros_tools(tmp_path):
    # Skip inside the test: a module-level skip makes the launch_testing pytest plugin skip
    # the whole folder.
    missing = _unavailable()
    if missing and os.environ.get('MCIS_TEST_REQUIRE_ROS_TOOLS') == '1':
        pytest.fail(f'{missing} (MCIS_TEST_REQUIRE_ROS_TOOLS=1: make ros-test needs the tools)')
    if missing:
        pytest.skip(f'ros2 launch smoke test: {missing} (make ros-test runs it)')
    env = dict(os.environ, ROS_DOMAIN_ID=_domain(), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               OMP_NUM_THREADS='1', PYTHONUNBUFFERED='1', ROS_HOME=str(tmp_path / 'ros_home'))
    launch = Launch(['rviz:=false', 'characters:=4', 'use_learned_planner:=false',
                     f'params_file:={_short_params_file(tmp_path)}'],
                    env, tmp_path / 'launch.log')
    try:
        missing_nodes = _wait_for_nodes(launch, env)
        assert not missing_nodes, f'ros2 node list lacks {sorted(missing_nodes)}' + launch.tail()

        rates, hz_out = _topic_hz(env, tmp_path / 'hz.log')
        assert rates and rates[-1] > 0, f'ros2 topic hz {TOPIC}:\n{hz_out[-2000:]}' + \
            launch.tail()
        print(f'\nros2 topic hz {TOPIC}: average rate {rates[-1]:.2f} Hz '
              f'(the stream is scheduled at 30 Hz; a busy host shows less)')

        joined = _service_call(env, 'add_character', '{parameters: []}')
        assert 'successful=True' in joined, f'add_character:\n{joined}' + launch.tail()
        found = re.search(r"reason='id=([^']+)'", joined)
        assert found, f'add_character answered no id:\n{joined}'
        cid = found.group(1)
        left = _service_call(
            env, 'remove_character',
            f'{{parameters: [{{name: id, value: {{type: 4, string_value: {cid}}}}}]}}')
        assert 'successful=True' in left, f'remove_character {cid}:\n{left}' + launch.tail()
        print(f'ros2 service call: {cid} joined and left')

        # A synthesis node that dies is respawned and resumes its scene (resume file).
        synthesis = _node_process(launch, 'synthesis')
        synthesis.send_signal(signal.SIGKILL)
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while time.monotonic() < deadline and 'resumed at clip' not in launch.output():
            time.sleep(0.5)
        assert 'resumed at clip' in launch.output(), 'no resume after SIGKILL' + launch.tail()
        again = _node_process(launch, 'synthesis')
        assert again.pid != synthesis.pid
        # Latched (transient local): said explicitly, since the killed node's stream may still
        # be listed as a publisher until its lease ends, and echo then guesses volatile.
        tracked = _cli(env, 'topic', 'echo', '--once', '--qos-durability', 'transient_local',
                       '--qos-reliability', 'reliable', f'{NAMESPACE}/characters/tracked',
                       'std_msgs/msg/String', timeout_s=STARTUP_TIMEOUT_S)
        assert 'c0 c1 c2 c3' in tracked, f'tracked after the respawn:\n{tracked}' + \
            launch.tail()
        print('SIGKILL to the synthesis node: respawned, resumed c0 c1 c2 c3')

        assert launch.proc.poll() is None, 'ros2 launch ended early' + launch.tail()
        stopped = launch.interrupt(STOP_TIMEOUT_S)
        assert stopped, 'processes still running after SIGINT' + launch.tail()
        out = launch.output()
        assert launch.proc.returncode == 0, \
            f'ros2 launch exit code {launch.proc.returncode}' + launch.tail()
        assert 'Traceback' not in out, 'a traceback in the output' + launch.tail()
        died = re.findall(r'\[ERROR\] \[(\w+)-\d+\]: process has died', out)
        assert died == ['synthesis'], f'died: {died} (only the killed one may)' + launch.tail()
        clean = set(re.findall(r'\[INFO\] \[(\w+)-\d+\]: process has finished cleanly', out))
        assert clean == set(NODES), \
            f'finished cleanly: {sorted(clean)}, not all of {NODES}' + launch.tail()
        print('SIGINT to the launch process group: every process exited 0')
    finally:
        launch.kill()
