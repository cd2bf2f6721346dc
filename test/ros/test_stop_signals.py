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
Ctrl-C and SIGTERM end every node with exit code 0 and no traceback, however often they come.

Ctrl-C in a terminal sends SIGINT to the whole process group (the synthesis node's children
included) and ``ros2 launch`` forwards it to each node again, so a node gets a second SIGINT
while it shuts down. Each node runs here in a process group of its own; once it is up, the
signal goes to the group (SIGINT) or to the node (SIGTERM) again and again until the node has
exited, so that signals arrive in every phase of its shutdown. The bounds are hang guards.
"""

import os
from pathlib import Path
import signal
import subprocess
import time

from conftest import NAMESPACE, node_command, STOP_TIMEOUT_S
from mcis_ros.ros import qos, topics
import pytest
from sensor_msgs.msg import JointState
from test_loop import loop_model

pytestmark = pytest.mark.ros

START_TIMEOUT_S = 90.0
REPEAT_S = 0.02          # between two signals
GONE_TIMEOUT_S = 30.0    # for the synthesis node's children, after the node has exited


def _start(module: str, params: dict, log: Path) -> subprocess.Popen:
    cmd, env = node_command(module, params, NAMESPACE)
    with open(log, 'w') as out:
        return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)  # its own process group


def _signal_until_exit(proc: subprocess.Popen, sig: int, group: bool) -> int:
    """Send ``sig`` every REPEAT_S until ``proc`` exits (hang guard); return how many went."""
    sent = 0
    deadline = time.monotonic() + STOP_TIMEOUT_S + 15.0
    while proc.poll() is None and time.monotonic() < deadline:
        try:
            if group:
                os.killpg(proc.pid, sig)
            else:
                proc.send_signal(sig)
        except ProcessLookupError:
            break
        sent += 1
        try:
            proc.wait(timeout=REPEAT_S)
        except subprocess.TimeoutExpired:
            pass
    return sent


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


CASES = [
    ('clustering', {}, signal.SIGINT),
    ('planner', {'policy': 'random'}, signal.SIGINT),
    ('visualizer', {}, signal.SIGINT),
    ('synthesis', {'characters': 2, 'threads': 1}, signal.SIGINT),
    ('clustering', {}, signal.SIGTERM),
    ('synthesis', {'characters': 2, 'threads': 1}, signal.SIGTERM),
]


@pytest.mark.parametrize('module, params, sig', CASES,
                         ids=[f'{m}-{signal.Signals(s).name}' for m, _, s in CASES])
def test_repeated_stop_signals_exit_0_without_a_traceback(
        probe, tmp_path, module, params, sig):
    if module == 'synthesis':
        params = dict(params, model=loop_model())
    states = probe.collect(JointState, topics.character('c0', 'joint_states'), qos.stream())
    log = tmp_path / f'{module}.log'
    proc = _start(module, params, log)
    try:
        up = probe.spin_until(
            lambda: proc.poll() is not None or (
                probe.has_node(module) and (module != 'synthesis' or len(states) > 0)),
            START_TIMEOUT_S)
        assert up and proc.poll() is None, log.read_text()[-4000:]
        # SIGINT as Ctrl-C sends it, to the group; SIGTERM as launch and `kill` send it.
        sent = _signal_until_exit(proc, sig, group=sig == signal.SIGINT)
        rc = proc.wait(timeout=5.0)
        children_left = True
        deadline = time.monotonic() + GONE_TIMEOUT_S
        while children_left and time.monotonic() < deadline:
            children_left = _group_alive(proc.pid)
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5.0)
        if _group_alive(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
    out = log.read_text()
    assert rc == 0, f'exit code {rc} after {sent} signals:\n{out[-4000:]}'
    for word in ('Traceback', 'KeyboardInterrupt', 'Exception ignored'):
        assert word not in out, f'{word!r} after {sent} signals:\n{out[-4000:]}'
    assert not children_left, 'a process of the group outlived the node'
