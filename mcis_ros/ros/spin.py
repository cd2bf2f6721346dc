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
Running a node: one ``main()`` for all, a spin loop, the watchdogs of the teardown.

:func:`run_node` is every node's ``main()``; :func:`spin` survives entities destroyed while the
executor waits; :func:`teardown_guard` ends a teardown that hangs.

Signals: Ctrl-C in a terminal sends SIGINT to the whole process group, and ``ros2 launch``
forwards it to each node again, so a node often gets a second SIGINT while it shuts down.
Python's own SIGINT handler raises ``KeyboardInterrupt`` wherever the main thread happens to
be (in a callback, in the teardown, in the interpreter's exit), which ended nodes with a
traceback and exit code -2. :func:`run_node` therefore makes every SIGINT and SIGTERM only
set a flag (rclpy's handlers, where installed, chain to it and shut the context down), and
ignores both once the node is torn down.
"""

import contextlib
import faulthandler
import os
import signal
import sys
import threading
from typing import Callable, Iterator, List, Optional

import rclpy
from rclpy.executors import (
    Executor, ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor)
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

InvalidHandle = _rclpy.InvalidHandle
RCLError = _rclpy.RCLError


def spin(executor: Executor, node, max_invalid: int = 1000,
         stop: Callable[[], bool] = lambda: False) -> int:
    """
    Spin ``executor`` until its context shuts down or ``stop()``; return the waits retried.

    A node whose callbacks run on the spinning thread should end on a flag its signal
    handler sets (``stop``) rather than on an exception raised wherever that thread is, in
    the middle of a callback or of the executor's own bookkeeping.

    The nodes create and destroy per-character publishers and subscriptions as characters
    come and go. rclpy raises ``InvalidHandle`` ("destruction was requested") when an entity
    is destroyed by another thread while the executor is adding it to its wait set; the
    executor then only needs a new wait set, so the wait is retried instead of ending the
    node. More than ``max_invalid`` such errors in a row are re-raised (a real fault). An
    ``RCLError`` once the context is no longer valid ends the loop: rclpy's SIGINT handler
    shuts the context down from another thread, possibly after the loop checked it, and the
    next wait then fails to set up ("the given context is not valid").
    """
    retried = streak = 0
    while executor.context.ok() and not stop():
        try:
            executor.spin_once(timeout_sec=0.5)
            streak = 0
        except ExternalShutdownException:
            break
        except RCLError:
            if executor.context.ok():
                raise
            break  # SIGINT shut the context down between the check and the wait's set-up
        except InvalidHandle as exc:
            retried += 1
            streak += 1
            node.get_logger().debug(f'wait retried after a destroyed entity: {exc}')
            if streak > max_invalid:
                raise
    return retried


TEARDOWN_TIMEOUT_S = 8.0
BACKSTOP_S = 4.0  # after the timeout, for a hang that holds the interpreter lock


@contextlib.contextmanager
def background_node(name: str, namespace: str) -> Iterator[Node]:
    """
    Yield a node of a private context, spun in a daemon thread; shut all down on exit.

    For a tool that watches or drives the graph from a thread of its own (the benches'
    fuzzer, churn client and fault watcher) without touching the process's default context.
    """
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(name, namespace=namespace, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = spin_in_background(executor, f'{name}-ros')
    try:
        yield node
    finally:
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=5.0)
        node.destroy_node()
        context.try_shutdown()


def spin_in_background(executor: Executor, name: str) -> threading.Thread:
    """Spin ``executor`` in a started daemon thread until its context shuts down."""
    def target():
        try:
            executor.spin()
        except ExternalShutdownException:
            pass
    thread = threading.Thread(target=target, name=name, daemon=True)
    thread.start()
    return thread


class TeardownGuard:
    """The watchdogs of :func:`teardown_guard`; ``cancel()`` when the teardown is done."""

    def __init__(self, name: str, timeout_s: float):
        def expire() -> None:
            print(f'{name}: teardown did not finish within {timeout_s:g} s (middleware); '
                  'exiting', file=sys.stderr, flush=True)
            os._exit(0)

        self.timer = threading.Timer(timeout_s, expire)
        self.timer.daemon = True
        self.timer.start()
        # The timer is a Python thread: it cannot run while a C call holds the interpreter
        # lock. faulthandler's watchdog is a native thread: it writes every thread's stack
        # to stderr (what was hanging) and ends the process with status 1.
        faulthandler.dump_traceback_later(timeout_s + BACKSTOP_S, exit=True)

    def cancel(self) -> None:
        """Stop both watchdogs."""
        self.timer.cancel()
        faulthandler.cancel_dump_traceback_later()


def teardown_guard(name: str, timeout_s: float = TEARDOWN_TIMEOUT_S) -> TeardownGuard:
    """
    Start the watchdogs of a node's teardown (destroy_node, rclpy.shutdown); return them.

    If the teardown has not finished after ``timeout_s`` the process says so on stderr and
    exits (code 0: the node was asked to stop and its work is done). Seen in full test runs
    here, cause not found: a node that was asked to stop outlived the runner's SIGINT and
    SIGTERM timeouts and was killed. Where the hang holds the interpreter lock (a middleware
    call that does not release it), a native watchdog ``BACKSTOP_S`` later dumps every
    thread's stack and exits with status 1. Cancel the guard when the teardown is done.
    """
    return TeardownGuard(name, timeout_s)


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopFlag:
    """
    Set by SIGINT and SIGTERM (``install()``); true once the node is asked to stop.

    A plain attribute, no lock: a handler runs on the main thread between two bytecodes, also
    in the middle of another handler or of code that holds a lock, so it must take none.
    """

    def __init__(self):
        self.raised = False

    def __call__(self) -> bool:
        """Return whether a stop signal has arrived."""
        return self.raised

    def _handle(self, signum, frame) -> None:
        self.raised = True

    def install(self) -> None:
        """Make SIGINT and SIGTERM set the flag, and do nothing else, from now on."""
        for sig in STOP_SIGNALS:
            signal.signal(sig, self._handle)


def ignore_stop_signals() -> None:
    """
    Ignore SIGINT and SIGTERM from now on (a node process that is done and about to exit).

    Late in the interpreter's exit Python puts every signal that has a Python handler back to
    its default action, which would end the process with -2 or -15 on one more signal;
    an ignored signal stays ignored.
    """
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


def run_node(factory: Callable[[], Node], name: str, threads: int = 1,
             switch_interval_s: Optional[float] = None, own_signals: bool = False,
             args: Optional[List[str]] = None) -> int:
    """
    Run the node ``factory()`` makes until shut down; return the exit code (every node's main).

    ``rclpy.init(args)``, the node, an executor (``threads`` > 1: a multi-threaded one), then
    :func:`spin` until the context shuts down or a stop signal arrives (SIGINT, SIGTERM). A
    ``ValueError`` while the node starts (a bad parameter: ``ConfigError``; a missing model)
    prints ``<name>: error: <message>`` and returns 2 (the runner stops the graph on it); one
    raised later, by a callback, is a crash like any other exception (exit code 1: the runner
    restarts the node), never the code of bad parameters; any exception of a node that was
    asked to stop while it started (the context went away under the factory) returns 0;
    otherwise 0. The teardown runs under :func:`teardown_guard`: shut the executor down
    (callbacks in flight get 1 s; a multi-threaded executor's threads are joined: left to the
    interpreter's exit, a worker sometimes kept a process that had been asked to stop alive
    after the guard was cancelled), destroy the node, shut rclpy down. ``switch_interval_s``
    sets the interpreter's thread switch interval first.

    Signals (see the module docstring): from the start every SIGINT and SIGTERM only sets a
    flag that the spin loop checks, however many arrive and wherever the main thread is; rclpy's
    handlers chain to it and shut the context down, which wakes the executor at once. After the
    teardown both signals are ignored: call this last in a process, as every ``main()`` does.
    ``own_signals``: no rclpy handlers, the flag alone ends the spin (between callbacks, within
    half a second), so that the context is still valid for the node's last messages (a node
    whose one thread also runs the callbacks).
    """
    if switch_interval_s is not None:
        sys.setswitchinterval(switch_interval_s)
    stopping = StopFlag()
    stopping.install()  # before rclpy.init, so that rclpy's handlers chain to it
    rclpy.init(args=args,
               signal_handler_options=SignalHandlerOptions.NO if own_signals else None)
    node = executor = None
    try:
        try:
            node = factory()
        except ValueError as exc:  # at start-up only: what the node received later is no reason
            if stopping():
                return 0
            print(f'{name}: error: {exc}')
            return 2
        executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 \
            else SingleThreadedExecutor()
        executor.add_node(node)
        spin(executor, node, stop=stopping)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: B902 - asked to stop while starting: not an error
        if not stopping():
            raise
    finally:
        guard = teardown_guard(name)
        if executor is not None:  # waits for callbacks in flight, joins executor threads
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        guard.cancel()
        ignore_stop_signals()
    return 0
