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

"""A node's executor survives InvalidHandle from an entity destroyed while it waits."""

import subprocess
import sys
import threading
import time

from mcis_ros.ros.spin import InvalidHandle, spin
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


def test_teardown_guard_ends_a_hung_teardown_and_cancels_cleanly():
    code = ('import time; from mcis_ros.ros.spin import teardown_guard; '
            'g = teardown_guard("demo", 0.3); {}; time.sleep(3.0); print("done")')
    t0 = time.monotonic()
    hung = subprocess.run([sys.executable, '-c', code.format('pass')], capture_output=True,
                          text=True, timeout=30)
    assert hung.returncode == 0 and time.monotonic() - t0 < 2.9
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
    assert 0.3 + 4.0 <= elapsed < 30.0, elapsed
