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
The joint-state stream in a process of its own: one thread, one interpreter lock, no waiting.

The synthesis node hands every generated clip (the real characters' joint values) to a
``spawn``-ed child, which sleeps until each frame is due on the wall clock and publishes every
real character's ``sensor_msgs/JointState`` from a ROS node of its own
(``<synthesis node name>_stream``, same namespace), together with the tracked list at each
clip change. Nothing else runs Python in that process, so a frame that is due never waits for
the interpreter lock behind the synthesis node's worker and executor threads (measured: the
wake-up p99 of the stream thread inside the node was 6-8 ms at 64 characters, see
docs/performance.md). ``priority`` > 0 puts the streaming thread on ``SCHED_FIFO``.

The child writes its progress and counters into a shared integer array that the node reads
without a round trip (:class:`StreamProcess` properties). The pipe carries plain values and
numpy arrays from the node that started the child: nothing from outside is ever unpickled.
"""

from collections import deque
import math
import multiprocessing as mp
import os
import signal
import time
from typing import Deque, Dict, List, Optional

from mcis_ros.core.motion.urdf import joint_state_names
from mcis_ros.core.processes import set_fifo, start_child, stop_child
from mcis_ros.ros import qos, topics
from mcis_ros.ros.serialized import CharacterMessages
import numpy as np
import rclpy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import String

# Slots of the shared int64 array (written by the child, read by the node).
NEXT_FRAME, T0_NS, UNDERRUNS, LATE_FRAMES, WAKE_P99_US, PUBLISH_P99_US, FRAMES, FIFO, \
    YIELDS, N_SLOTS = range(10)

# The child reads the pipe (a clip is about 1 MB at 64 characters) only while a frame is at
# least this far from due, so that a transfer never delays a frame; the rest of the wait is a
# time.sleep (precise; the pipe's poll timeout has millisecond granularity).
_RECEIVE_BEFORE_S = 0.008


def next_on_grid_ns(t_ns: int, t0_ns: int, period_ns: float, phase_ns: float) -> int:
    """
    Return the first instant >= ``t_ns`` that lies ``phase_ns`` after a due frame.

    The grid has due frames at ``t0_ns + k * period_ns`` (any integer k).
    """
    k = -((t0_ns + phase_ns - t_ns) // period_ns)   # ceil((t - t0 - phase) / period)
    return t0_ns + int(math.ceil(k * period_ns + phase_ns))


def time_to_open_ns(now_ns: int, t0_ns: Optional[int], period_ns: float, lead_ns: float,
                    quiet_ns: float) -> int:
    """
    Return how long (ns) to wait until the frame grid is open to bulk traffic again.

    The grid has due frames at ``t0_ns + k * period_ns``; it is closed from ``lead_ns`` before
    each to ``quiet_ns`` after it. 0 when it is open now, or with no grid (``t0_ns`` None)
    or no quiet time.
    """
    if t0_ns is None or quiet_ns <= 0:
        return 0
    phase = (now_ns - t0_ns) % period_ns   # since the last due frame
    if quiet_ns <= phase <= period_ns - lead_ns:
        return 0
    return next_on_grid_ns(now_ns, t0_ns, period_ns, quiet_ns) - now_ns


class StreamProcessError(RuntimeError):
    """The stream process failed to start or has stopped."""


class _Clip:
    __slots__ = ('index', 'start', 'length', 'values', 'frame_id')

    def __init__(self, index: int, start: int, length: int, values: Dict[str, np.ndarray],
                 frame_id: str):
        self.index = index
        self.start = start
        self.length = length  # a clip of only virtual characters still takes its frames
        self.values = values
        self.frame_id = frame_id


class _Streamer:
    """The child's state: the clip buffer, the publishers, the schedule and its counters."""

    def __init__(self, node, shared, fps: float):
        self.node = node
        self.shared = shared
        self.fps = fps
        self.period_ns = 1e9 / fps
        self.buffer: Deque[_Clip] = deque()
        self.pubs: Dict[str, tuple] = {}  # id -> (publisher, CharacterMessages)
        self.playing = -1
        self.tracked: Optional[List[str]] = None
        self.t0_ns: Optional[int] = None
        self.next_frame = 0
        self.wake_us: Deque[int] = deque(maxlen=3000)
        self.publish_us: Deque[int] = deque(maxlen=3000)
        self._quiet = qos.quiet_publisher()
        # Yielding: the generation process is stopped for yield_ns from each due frame while
        # more than yield_ahead frames are buffered (see StreamProcess.yield_to).
        self.yield_pid: Optional[int] = None
        self.yield_ns = 0
        self.yield_ahead = 0
        self.resume_ns: Optional[int] = None  # set while the generation process is stopped
        self.tracked_pub = node.create_publisher(String, topics.TRACKED, qos.latched())

    # ------------------------------------------------------------------ inputs
    def take(self, message) -> bool:
        """Handle one message of the node; return False on 'stop'."""
        kind = message[0]
        if kind == 'stop':
            return False
        if kind == 'clip':
            _, index, start, length, t0_ns, values, frame_id = message
            if self.t0_ns is None:
                self.t0_ns = int(t0_ns)
                self.shared[T0_NS] = self.t0_ns
            for cid in values:
                if cid not in self.pubs:
                    self._create(cid)
            self.buffer.append(_Clip(int(index), int(start), int(length), values, frame_id))
            self._check_yield_pid()
        elif kind == 'yield':
            _, pid, window_ms, ahead = message
            self.resume()
            self.yield_pid = int(pid) if window_ms > 0 else None
            self.yield_ns = int(window_ms * 1e6)
            self.yield_ahead = int(ahead)
            self._check_yield_pid()
        return True

    # ------------------------------------------------------------------ yielding
    def _ahead(self) -> int:
        """Return the frames buffered from the next one on."""
        return (self.buffer[-1].start + self.buffer[-1].length - self.next_frame
                if self.buffer else 0)

    def _check_yield_pid(self) -> None:
        """
        Stop yielding if the process is no longer the synthesis node's child.

        Checked with every clip that arrives, not at every frame: a generation process that
        is gone sends no clips, so the buffer runs down and yielding stops by itself within
        a clip; the check keeps a pid that another process took from ever being stopped.
        """
        if self.yield_pid is not None and not _sibling(self.yield_pid):
            self.node.get_logger().warn(f'generation_yield_ms off: process {self.yield_pid} '
                                        'is no longer a child of the synthesis node')
            self.yield_pid = None

    def _pause(self, due: int) -> None:
        """Stop the generation process until ``due`` + yield_ns if enough is buffered."""
        if self.yield_pid is None or self.resume_ns is not None or \
                self._ahead() <= self.yield_ahead:
            return
        try:
            os.kill(self.yield_pid, signal.SIGSTOP)
        except OSError as exc:  # gone, or not ours: stop yielding, say so once
            self.node.get_logger().warn(f'generation_yield_ms off: {exc}')
            self.yield_pid = None
            return
        self.resume_ns = due + self.yield_ns
        self.shared[YIELDS] += 1

    def resume(self) -> None:
        """Let a stopped generation process run again (harmless when it runs)."""
        if self.resume_ns is None:
            return
        self.resume_ns = None
        try:
            os.kill(self.yield_pid, signal.SIGCONT)
        except OSError:
            pass

    def _create(self, cid: str) -> None:
        pub = self.node.create_publisher(JointState, topics.character(cid, 'joint_states'),
                                         qos.stream(), event_callbacks=self._quiet)
        self.pubs[cid] = (pub, CharacterMessages(joint_state_names(f'{cid}/'), self._fallback))

    def _fallback(self, reason: str) -> None:
        self.node.get_logger().warn(f'serialized fast path off ({reason}); plain messages',
                                    once=True)

    def _retire(self) -> None:
        """Destroy the publishers of characters in no clip from the playing one on."""
        keep = {c for clip in self.buffer for c in clip.values}
        for cid in [c for c in self.pubs if c not in keep]:
            self.node.destroy_publisher(self.pubs.pop(cid)[0])

    # ------------------------------------------------------------------ schedule
    def due_ns(self, frame: int) -> int:
        return self.t0_ns + int(round(frame * self.period_ns))

    def stream(self, now_ns: int) -> None:
        """Publish the frame that is due (``now_ns`` >= its due time); count underruns."""
        f = self.next_frame
        due = self.due_ns(f)
        while self.buffer and self.buffer[0].start + self.buffer[0].length <= f:
            self.buffer.popleft()
        clip = self.buffer[0] if self.buffer and self.buffer[0].start <= f else None
        if clip is None:
            self.shared[UNDERRUNS] += 1
            self.t0_ns += int(round(self.period_ns))  # the stream waits
            self.shared[T0_NS] = self.t0_ns
            return
        self._pause(due)
        self.wake_us.append((now_ns - due) // 1000)
        if now_ns - due > 0.5 * self.period_ns:
            self.shared[LATE_FRAMES] += 1
        start = time.monotonic_ns()
        new_clip = clip.index != self.playing
        if new_clip:
            self.playing = clip.index
            real = sorted(clip.values)
            if real != self.tracked:  # the tracked list changes with the clip's first frame
                self.tracked = real
                self.tracked_pub.publish(String(data=' '.join(real)))
        i = f - clip.start
        for cid, values in clip.values.items():
            entry = self.pubs.get(cid)
            if entry is not None:
                entry[0].publish(entry[1].joint_state(values[i], due, clip.frame_id))
        self.publish_us.append((time.monotonic_ns() - start) // 1000)
        self.next_frame = f + 1
        self.shared[NEXT_FRAME] = self.next_frame
        self.shared[FRAMES] += 1
        if new_clip:
            self._retire()  # after the frame: destroying publishers never delays it
        if self.next_frame % int(self.fps) == 0:
            self.shared[WAKE_P99_US] = _p99(self.wake_us)
            self.shared[PUBLISH_P99_US] = _p99(self.publish_us)

    def close(self) -> None:
        self.resume()
        for entry in self.pubs.values():
            self.node.destroy_publisher(entry[0])
        self.pubs.clear()


def _sibling(pid: int) -> bool:
    """Return whether ``pid`` has this process's parent (True where /proc cannot tell)."""
    try:
        with open(f'/proc/{pid}/stat', 'rb') as f:
            ppid = int(f.read().rsplit(b')', 1)[1].split()[1])
    except FileNotFoundError:
        return not os.path.isdir('/proc/self')  # no such process, or no /proc at all
    except (OSError, ValueError, IndexError):
        return True
    return ppid == os.getppid()


def _p99(values) -> int:
    return int(np.percentile(np.fromiter(values, np.int64), 99)) if values else 0


def _serve(conn, shared, namespace: str, name: str, fps: float, priority: int) -> None:
    """Child main loop (see the module docstring)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the node decides when we stop
    try:
        context = rclpy.Context()
        rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node(name, namespace=namespace, context=context,
                                 start_parameter_services=False, use_global_arguments=False)
        streamer = _Streamer(node, shared, fps)
    except Exception as exc:  # noqa: B902 - report any start-up failure to the parent
        conn.send(('error', f'{type(exc).__name__}: {exc}'))
        return
    # After rclpy.init: the middleware's own threads keep normal scheduling; publishing is
    # synchronous in this thread.
    refusal = set_fifo(priority) if priority > 0 else None
    shared[FIFO] = priority if priority > 0 and refusal is None else 0
    conn.send(('ok', {'pid': os.getpid(), 'fifo_refused': refusal}))
    try:
        running = True
        while running:
            if streamer.t0_ns is None:
                wait_s = 0.05
            else:
                wait_s = (streamer.due_ns(streamer.next_frame) - time.time_ns()) / 1e9
            if streamer.resume_ns is not None:
                until_s = (streamer.resume_ns - time.time_ns()) / 1e9
                if until_s < wait_s:  # the resume comes before the next frame
                    time.sleep(max(0.0, until_s))
                    streamer.resume()
                    continue
            if wait_s > _RECEIVE_BEFORE_S:
                if conn.poll(min(wait_s - _RECEIVE_BEFORE_S, 0.05)):
                    running = streamer.take(conn.recv())
                continue
            if wait_s > 0:
                time.sleep(wait_s)
            streamer.stream(time.time_ns())
    except (EOFError, OSError):
        pass  # the node went away
    finally:
        try:
            streamer.close()
            node.destroy_node()
            rclpy.shutdown(context=context)
        except Exception:  # noqa: B902 - the process ends anyway
            pass


class StreamProcess:
    """Handle of the stream child (see the module docstring)."""

    def __init__(self, namespace: str, name: str, fps: float, priority: int = 0,
                 start_timeout_s: float = 60.0):
        self.shared = mp.get_context('spawn').RawArray('q', N_SLOTS)
        self.proc, self.conn, value = start_child(
            _serve, (self.shared, namespace, name, float(fps), int(priority)), 'stream',
            start_timeout_s, StreamProcessError)
        self.pid = value['pid']
        self.fifo_refused: Optional[str] = value['fifo_refused']

    def yield_to(self, pid: int, window_ms: float, ahead_frames: int) -> None:
        """
        Stop process ``pid`` (SIGSTOP) from each due frame for ``window_ms``, then continue it.

        Only while more than ``ahead_frames`` frames are buffered, so a process that is behind
        is never held up; 0 ms turns it off. The subscribers of the frame then get the cores
        it would hold. The stream always continues a process it stopped (when it closes,
        too); :meth:`close` of the node's side should still send SIGCONT in case the stream
        process was killed.
        """
        self.conn.send(('yield', int(pid), float(window_ms), int(ahead_frames)))

    def queue(self, index: int, start: int, length: int, t0_ns: int,
              values: Dict[str, np.ndarray], frame_id: str) -> None:
        """Hand a clip (``length`` frames from ``start``; real characters' values) over."""
        if not self.proc.is_alive():
            raise StreamProcessError('the stream process has stopped')
        try:
            self.conn.send(('clip', int(index), int(start), int(length), int(t0_ns),
                            dict(values), str(frame_id)))
        except (OSError, BrokenPipeError) as exc:
            raise StreamProcessError(f'the stream process stopped ({exc})') from exc

    @property
    def alive(self) -> bool:
        """Return whether the child runs."""
        return self.proc.is_alive()

    @property
    def next_frame(self) -> int:
        """Return the next frame the stream will publish."""
        return int(self.shared[NEXT_FRAME])

    @property
    def t0_ns(self) -> Optional[int]:
        """Return the wall time of frame 0 (moved on by underruns), or None before it is set."""
        return int(self.shared[T0_NS]) or None

    def counters(self) -> Dict[str, object]:
        """Return the stream's counters and timing (p99 over its last 3000 frames)."""
        s = self.shared
        return {'underruns': int(s[UNDERRUNS]), 'late_frames': int(s[LATE_FRAMES]),
                'frames_streamed': int(s[FRAMES]),
                'publish_delay_ms_p99': round(s[WAKE_P99_US] / 1000.0, 3),
                'stream_publish_ms_p99': round(s[PUBLISH_P99_US] / 1000.0, 3),
                'stream_fifo_priority': int(s[FIFO]), 'generation_yields': int(s[YIELDS]),
                'stream_alive': self.alive}

    def close(self) -> None:
        """Stop the child (politely, then for good)."""
        stop_child(self.proc, self.conn)
