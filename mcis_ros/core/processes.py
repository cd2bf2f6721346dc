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
Child processes of the live graph, the clip pipe between them, and their CPU scheduling.

The synthesis node runs two ``spawn``-ed children, the scene (generation) and the stream:
:func:`start_child` starts one with a pipe and waits for its first message (``('ok', info)``
or ``('error', reason)``), :func:`stop_child` asks it to stop and then makes sure (a child
that a SIGSTOP holds is continued first, :func:`resume`). A child ignores SIGINT
(:func:`ignore_interrupts`): Ctrl-C reaches the whole process group, and the parent stops
its children itself. :func:`set_fifo` and
:func:`set_policy` change the calling thread's scheduling and return the refusal instead of
raising, so a child can report it to its parent.

The clip pipe (:func:`clip_pipe`) carries each generated clip's joint values from the scene
child straight to the stream child, which publishes everything on the frame grid: the node
that created the pipe and handed one end to each child at spawn only gets metadata back. The
stream child reads it without ever blocking (:class:`ClipReceiver`), so a sender that is
stopped (generation_yield_ms), slow or gone in the middle of a clip never delays a frame.
Both ends belong to children of the same node: nothing from outside is ever unpickled.
"""

import fcntl
import multiprocessing as mp
import os
import pickle
import signal
import struct
import time
from typing import Any, Callable, Dict, List, NamedTuple, Optional, Sequence, Tuple, Type

import numpy as np

POLICIES = {'batch': 'SCHED_BATCH', 'idle': 'SCHED_IDLE'}

_LENGTH = struct.Struct('!Q')     # the clip pipe's frame header: payload bytes
_PIPE_BYTES = 1 << 20             # pipe capacity asked for (Linux pipe-max-size default)


class ClipValues(NamedTuple):
    """One clip's joint values, as the scene child sends them to the stream child."""

    index: int                       # the clip index
    start: int                       # its first global frame
    frames: int                      # its length (a clip of only virtual characters too)
    values: Dict[str, np.ndarray]    # id -> (frames, 69) joint values, unwrapped over time
    virtual: Dict[str, bool]         # id -> virtual flag, the same ids


def clip_pipe() -> Tuple[Any, Any]:
    """Return (receiving end, sending end) of a clip pipe; pass each to one spawned child."""
    receiver, sender = mp.get_context('spawn').Pipe(duplex=False)
    try:
        fcntl.fcntl(sender.fileno(), fcntl.F_SETPIPE_SZ, _PIPE_BYTES)
    except (AttributeError, OSError):  # not Linux, or above the limit: the default size
        pass
    return receiver, sender


class ClipSender:
    """The scene child's end of the clip pipe: whole messages, blocking while the pipe is full."""

    def __init__(self, conn):
        self.conn = conn  # the Connection from clip_pipe() (only its descriptor is used)

    def send(self, clip: ClipValues) -> None:
        """Send one clip (OSError when the stream child is gone)."""
        data = pickle.dumps(clip, protocol=pickle.HIGHEST_PROTOCOL)
        view = memoryview(_LENGTH.pack(len(data)) + data)
        fd = self.conn.fileno()
        while view:
            view = view[os.write(fd, view):]

    def close(self) -> None:
        """Close this end (the receiver then sees the end of the pipe)."""
        self.conn.close()


class ClipReceiver:
    """The stream child's end: reads what has arrived without blocking, returns whole clips."""

    def __init__(self, conn):
        self.conn = conn
        os.set_blocking(conn.fileno(), False)
        self.buffer = bytearray()
        self.closed = False  # the sender closed its end (or died)

    def fileno(self) -> int:
        """Return the descriptor (for select and multiprocessing.connection.wait)."""
        return self.conn.fileno()

    def read(self, until_ns: Optional[int] = None) -> List[ClipValues]:
        """Take what is in the pipe (until ``until_ns`` wall time at most); the whole clips."""
        while not self.closed and (until_ns is None or time.time_ns() < until_ns):
            try:
                chunk = os.read(self.conn.fileno(), _PIPE_BYTES)
            except BlockingIOError:
                break
            if not chunk:
                self.closed = True
            self.buffer += chunk
        clips = []
        while len(self.buffer) >= _LENGTH.size:
            (size,) = _LENGTH.unpack_from(self.buffer)
            end = _LENGTH.size + size
            if len(self.buffer) < end:
                break
            with memoryview(self.buffer)[_LENGTH.size:end] as view:
                clips.append(pickle.loads(view))
            del self.buffer[:end]
        return clips

    def close(self) -> None:
        """Close this end."""
        self.conn.close()


def ignore_interrupts() -> None:
    """
    In a child of :func:`start_child`, first thing: ignore SIGINT; its parent stops it.

    Ctrl-C sends SIGINT to the whole process group, children included: a child that took it
    would end with a ``KeyboardInterrupt`` traceback wherever it was, while its parent still
    needs it for an orderly stop. The child started with SIGINT blocked (so that one arriving
    while it imports its modules waits); ignored, a pending one is discarded when it is
    unblocked here.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def forkserver_available() -> bool:
    """Return whether this platform's multiprocessing has the forkserver start method."""
    return 'forkserver' in mp.get_all_start_methods()


def warm_forkserver(preload: Sequence[str]) -> None:
    """
    Start multiprocessing's fork server now, importing ``preload`` once, in the background.

    Children started with ``method='forkserver'`` (:func:`start_child`) are then forked
    from a process that has those modules loaded: a child that needs torch starts without
    importing it (about 1.2 s on the 2-core VM). The server starts with SIGINT blocked, as
    every child it forks (as a spawned child's exec inherits it); it ends when this process
    does. Returns at once: the imports run in the server while this process goes on.
    """
    from multiprocessing import forkserver
    mp.get_context('forkserver').set_forkserver_preload(list(preload))
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        forkserver.ensure_running()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)


def _stat(pid: int) -> Optional[List[bytes]]:
    """Return the fields after the name in /proc/<pid>/stat (0: state); None if unreadable."""
    try:
        with open(f'/proc/{int(pid)}/stat', 'rb') as f:
            return f.read().rsplit(b')', 1)[1].split()
    except (OSError, ValueError, IndexError):
        return None


def parent_pid(pid: int) -> Optional[int]:
    """Return the parent of process ``pid`` (Linux /proc); None if it is gone or unreadable."""
    fields = _stat(pid)
    return int(fields[1]) if fields and len(fields) > 1 else None


def process_identity(pid: int) -> Optional[Tuple[int, int]]:
    """
    Return ``(pid, start time in clock ticks since boot)`` of a running process, else None.

    Names one process across a reused pid (Linux /proc); None where it is gone or a zombie.
    """
    fields = _stat(pid)
    if not fields or len(fields) < 20 or fields[0] in (b'Z', b'X'):
        return None
    return int(pid), int(fields[19])


def forkserver_pid() -> Optional[int]:
    """Return the pid of this process's fork server, None while it has none."""
    from multiprocessing import forkserver
    pid = getattr(getattr(forkserver, '_forkserver', None), '_forkserver_pid', None)
    return int(pid) if pid else None


def start_child(target: Callable, args: Tuple, name: str, timeout_s: float,
                error: Type[Exception], method: str = 'spawn'
                ) -> Tuple[Any, Any, Dict[str, Any]]:
    """
    Start ``target(conn, *args)`` in a daemon child; return (process, conn, info).

    ``method``: ``'spawn'`` (a new interpreter) or ``'forkserver'`` (forked from the fork
    server, :func:`warm_forkserver`, started here with nothing preloaded if it is not
    running). The child sends ``('ok', info)`` when it is ready; anything else, or nothing
    within ``timeout_s``, stops it and raises ``error`` with the reason. The child starts
    with SIGINT blocked (the mask is inherited through the spawn's exec, or from the fork
    server) and ``target`` must call :func:`ignore_interrupts` first.
    """
    ctx = mp.get_context(method)
    conn, child = ctx.Pipe()
    proc = ctx.Process(target=target, name=f'mcis-{name}', args=(child,) + tuple(args),
                       daemon=True)
    # Blocked in this thread only (another thread, or this one afterwards, takes a SIGINT
    # meant for this process), around the fork and exec that the child inherits it from.
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        proc.start()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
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
    """
    Send ``('stop', ())``, wait ``timeout_s`` for the child to end, then terminate it.

    A child that a SIGSTOP holds (generation_yield_ms) is continued first, or it would never
    answer.
    """
    if proc.is_alive():
        resume(proc.pid)
        try:
            conn.send(('stop', ()))
        except (OSError, BrokenPipeError):
            pass
        proc.join(timeout=timeout_s)
    if proc.is_alive():
        proc.terminate()
        proc.join(timeout=3.0)
    conn.close()


def resume(pid: int) -> None:
    """Continue process ``pid`` if a SIGSTOP holds it (harmless if it runs or is gone)."""
    try:
        os.kill(pid, signal.SIGCONT)
    except OSError:
        pass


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
