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
Child processes of the live graph and their CPU scheduling (Linux policies).

The synthesis node runs two ``spawn``-ed children, the scene (generation) and the joint-state
stream: :func:`start_child` starts one with a pipe and waits for its first message
(``('ok', info)`` or ``('error', reason)``), :func:`stop_child` asks it to stop and then
makes sure. :func:`set_fifo` and :func:`set_policy` change the calling thread's scheduling
and return the refusal instead of raising, so a child can report it to its parent.
"""

import multiprocessing as mp
import os
from typing import Any, Callable, Dict, Optional, Tuple, Type

POLICIES = {'batch': 'SCHED_BATCH', 'idle': 'SCHED_IDLE'}


def start_child(target: Callable, args: Tuple, name: str, timeout_s: float,
                error: Type[Exception]) -> Tuple[Any, Any, Dict[str, Any]]:
    """
    Start ``target(conn, *args)`` in a spawned daemon child; return (process, conn, info).

    The child sends ``('ok', info)`` when it is ready; anything else, or nothing within
    ``timeout_s``, stops it and raises ``error`` with the reason.
    """
    ctx = mp.get_context('spawn')
    conn, child = ctx.Pipe()
    proc = ctx.Process(target=target, name=f'mcis-{name}', args=(child,) + tuple(args),
                       daemon=True)
    proc.start()
    child.close()
    if not conn.poll(timeout_s):
        stop_child(proc, conn)
        raise error(f'the {name} process did not start')
    status, value = conn.recv()
    if status != 'ok':
        stop_child(proc, conn)
        raise error(f'the {name} process failed to start: {value}')
    return proc, conn, value


def stop_child(proc, conn, timeout_s: float = 5.0) -> None:
    """Send ``('stop', ())``, wait ``timeout_s`` for the child to end, then terminate it."""
    if proc.is_alive():
        try:
            conn.send(('stop', ()))
        except (OSError, BrokenPipeError):
            pass
        proc.join(timeout=timeout_s)
    if proc.is_alive():
        proc.terminate()
        proc.join(timeout=3.0)
    conn.close()


def set_fifo(priority: int) -> Optional[str]:
    """Put the calling thread on SCHED_FIFO ``priority``; return the refusal, or None."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:  # not Linux, or no CAP_SYS_NICE / rtprio limit
        return str(exc)
    return None


def set_policy(policy: str) -> Optional[str]:
    """Put the calling thread on ``policy`` ('batch', 'idle'; unprivileged); refusal or None."""
    try:
        os.sched_setscheduler(0, getattr(os, POLICIES[policy]), os.sched_param(0))
    except (AttributeError, OSError) as exc:  # not Linux
        return f'{policy}: {exc}'
    return None
