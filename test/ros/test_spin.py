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
A node's executor survives InvalidHandle from an entity destroyed while it waits.

Also the teardown watchdogs, and ``run_node`` (every node's ``main()``): exit code 2 with
the message on a ValueError, 0 after SIGINT or SIGTERM.
"""

import signal
import subprocess
import sys
import threading
import time

from mcis_ros.ros.spin import InvalidHandle, RCLError, spin
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String


class _RacyExecutor(SingleThreadedExecutor):
    """
    Fail the first waits of a real executor.

    As rclpy's waits fail when another thread destroys an entity while the wait set is
    built (a race too rare to provoke in a test).
    """

    def __init__(self, failures: int, **kwargs):
        super().__init__(**kwargs)
        self.failures = failures

    def spin_once(self, timeout_sec=None):
        if self.failures:
            self.failures -= 1
            raise InvalidHandle('cannot use Destroyable because destruction was requested')
        super().spin_once(timeout_sec=timeout_sec)


def _spin_in_thread(failures, max_invalid=1000):
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('spin_probe', context=context)
    got = threading.Event()
    node.create_subscription(String, 'spin_probe/in', lambda m: got.set(), 10)
    pub = node.create_publisher(String, 'spin_probe/in', 10)
    executor = _RacyExecutor(failures, context=context)
    executor.add_node(node)
    out = {}

    def run():
        try:
            out['retried'] = spin(executor, node, max_invalid=max_invalid)
        except Exception as exc:  # noqa: B902 - the test reports whatever ended the spin
            out['error'] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return context, node, pub, got, thread, out


def test_waits_are_retried_and_callbacks_still_run(ros_domain):
    context, node, pub, got, thread, out = _spin_in_thread(failures=3)
    try:
        for _ in range(50):
            pub.publish(String(data='x'))
            if got.wait(0.1):
                break
        assert got.is_set(), out
    finally:
        context.try_shutdown()
        thread.join(timeout=5.0)
        node.destroy_node()
    assert out == {'retried': 3}


def test_a_persistent_fault_is_raised_not_hidden(ros_domain):
    context, node, pub, got, thread, out = _spin_in_thread(failures=10 ** 6, max_invalid=5)
    thread.join(timeout=5.0)
    try:
        assert isinstance(out.get('error'), InvalidHandle)
    finally:
        context.try_shutdown()
        node.destroy_node()
    with pytest.raises(KeyError):
        out['retried']


class _LateShutdownExecutor(SingleThreadedExecutor):
    """Shut the context down inside the wait, as rclpy's SIGINT handler may after the check."""

    def spin_once(self, timeout_sec=None):
        self.context.try_shutdown()
        super().spin_once(timeout_sec=timeout_sec)  # RCLError: the context is not valid


def test_a_context_shut_down_after_the_check_ends_the_spin(ros_domain):
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('spin_probe', context=context)
    executor = _LateShutdownExecutor(context=context)
    executor.add_node(node)
    try:
        assert spin(executor, node) == 0
    finally:
        node.destroy_node()
    live = rclpy.Context()
    rclpy.init(context=live)
    node = rclpy.create_node('spin_probe', context=live)

    class _Broken(SingleThreadedExecutor):

        def spin_once(self, timeout_sec=None):
            raise RCLError('failed while the context is valid')

    try:
        with pytest.raises(RCLError):  # a real fault is not hidden
            spin(_Broken(context=live), node)
    finally:
        node.destroy_node()
        live.try_shutdown()


def test_teardown_guard_ends_a_hung_teardown_and_cancels_cleanly():
    code = ('import time; from mcis_ros.ros.spin import teardown_guard; '
            'g = teardown_guard("demo", 0.3); {}; time.sleep(3.0); print("done")')
    hung = subprocess.run([sys.executable, '-c', code.format('pass')], capture_output=True,
                          text=True, timeout=30)
    assert hung.returncode == 0  # ended by the guard: the sleep did not get to print 'done'
    assert 'demo: teardown did not finish within 0.3 s' in hung.stderr
    assert 'done' not in hung.stdout
    ok = subprocess.run([sys.executable, '-c', code.format('g.cancel()')], capture_output=True,
                        text=True, timeout=30)
    assert ok.returncode == 0 and 'done' in ok.stdout and not ok.stderr


def test_teardown_guard_backstop_ends_a_hang_that_holds_the_interpreter_lock():
    # A catastrophic regular expression runs in C without releasing the lock: the Python
    # timer cannot fire; the native watchdog dumps the stacks and ends the process.
    code = ('import re; from mcis_ros.ros.spin import teardown_guard; '
            'g = teardown_guard("demo", 0.3); re.match(r"(a+)+$", "a" * 64 + "b"); '
            'print("done")')
    t0 = time.monotonic()
    hung = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60)
    elapsed = time.monotonic() - t0
    assert hung.returncode == 1 and 'done' not in hung.stdout, hung
    assert 'most recent call first' in hung.stderr, hung.stderr
    assert elapsed >= 0.3 + 4.0, elapsed  # the guard's 0.3 s, then the backstop's 4 s


RUN_NODE = """
import sys
from mcis_ros.ros.spin import run_node
from rclpy.node import Node

def make():
    if sys.argv[1] == 'bad':
        raise ValueError('scene.guidance.tau_m2: must be > 0')
    node = Node('toy')
    node.create_timer(0.05, lambda: print('spinning', flush=True))
    if sys.argv[1] == 'late':
        def fail():
            raise ValueError('a bad message')
        node.create_timer(0.2, fail)
    return node

sys.exit(run_node(make, 'toy', threads=int(sys.argv[2]), own_signals=sys.argv[3] == 'own',
                  switch_interval_s=0.001))
"""


def test_run_node_returns_2_with_the_message_on_a_value_error(ros_domain):
    out = subprocess.run([sys.executable, '-c', RUN_NODE, 'bad', '1', 'rclpy'],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out
    assert out.stdout.strip() == 'toy: error: scene.guidance.tau_m2: must be > 0', out


def test_a_value_error_after_start_up_is_not_the_bad_parameters_exit(ros_domain):
    """Issue 15: a callback's ValueError exited with 2, and mcis scene stopped the graph."""
    out = subprocess.run([sys.executable, '-c', RUN_NODE, 'late', '1', 'rclpy'],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1, out
    assert 'ValueError: a bad message' in out.stderr and 'toy: error' not in out.stdout, out


@pytest.mark.parametrize('threads, signals', [(1, 'rclpy'), (3, 'rclpy'), (1, 'own')])
def test_run_node_spins_until_sigint_and_exits_0(ros_domain, threads, signals):
    proc = subprocess.Popen([sys.executable, '-u', '-c', RUN_NODE, 'good', str(threads),
                             signals], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == 'spinning'
        for sig in (signal.SIGINT,) if signals == 'rclpy' else (signal.SIGTERM,):
            proc.send_signal(sig)
        rc = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 0, proc.stdout.read()
