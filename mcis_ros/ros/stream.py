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
The stream process: everything published on the frame grid, from one thread of its own.

A ``spawn``-ed child of the synthesis node with a ROS node of its own (``<synthesis node
name>_stream``, same namespace). The scene child sends each generated clip's joint values
straight to it over the clip pipe (``mcis_ros/core/processes.py``: the synthesis node made the
pipe and handed one end to each child; it only gets the clip's metadata back). The stream
process owns the frame clock (:class:`mcis_ros.core.frame_clock.FrameClock`, the first clip's
first frame due ``start_delay_s`` after it arrives: frame 0, or a later frame of a scene that
resumed from a resume file) and publishes, in one thread:

- at each due frame, every real character's ``sensor_msgs/JointState`` stamped with the due
  time, and the tracked list at each clip change;
- each clip's root tracks (``clip_roots``, every character's pelvis pose over the clip in one
  ``MultiDOFJointTrajectory``, mcis_ros/ros/roots.py), as the clip arrives: what the planner
  decides on;
- each clip's motion for the whole scene (``clip_motion``, every character's joint values in
  ``JointTrajectory`` messages of 8 characters, mcis_ros/ros/clip_motion.py; only while it has
  a subscriber), first of the clip's paced messages, a burst per message;
- each clip's per-character ``JointTrajectory`` (``characters/<id>/trajectory``, virtual
  ones on ``virtual/<id>/trajectory`` when ``publish_virtual``; only those that have a
  subscriber when their turn comes), stamped with the clip's first due time,
  ``TRAJECTORY_BURST`` at a time with ``TRAJECTORY_PAUSE_NS`` between bursts and only where
  the clock is open (held around each due frame for ``trajectory_quiet_ms``, each
  hold counted as ``trajectory_holds``).

Nothing else runs Python in that process, so a frame that is due never waits for the
interpreter lock behind the synthesis node's worker and executor threads (measured: the
wake-up p99 of the stream thread inside the node was 6-8 ms at 64 characters, see
docs/performance.md). ``priority`` > 0 puts the streaming thread on ``SCHED_FIFO``. The
stream also yields to generation: it stops the generation process (SIGSTOP) for
``generation_yield_ms`` from each due frame while more than a clip is buffered, and is the one
place that continues it (SIGCONT): when the window ends, when yielding changes or stops, when
it closes, and (:attr:`StreamProcess.alive`, the node's side) when the stream process is gone.

The child writes its progress and counters into a shared integer array that the node reads
without a round trip (:class:`StreamProcess` properties). The node's pipe carries plain
values (yielding, live settings, stop) from the node that started the child: nothing from
outside is ever unpickled.
"""

from collections import deque
from dataclasses import dataclass
import math
import multiprocessing as mp
from multiprocessing.connection import Connection, wait as wait_ready
from multiprocessing.reduction import recv_handle, send_handle
import os
import signal
import threading
import time
from typing import Deque, Dict, List, Optional, Sequence, Tuple

from mcis_ros.core.frame_clock import FrameClock
from mcis_ros.core.motion.urdf import joint_state_names
from mcis_ros.core.processes import ClipReceiver, ClipValues, ignore_interrupts, parent_pid, \
    process_identity, resume, set_fifo, start_child, stop_child
from mcis_ros.ros import qos, topics
from mcis_ros.ros.cdr import ChunkCache
from mcis_ros.ros.clip_motion import clip_motion_bytes, split
from mcis_ros.ros.registry import CharacterRegistry, newest_keys
from mcis_ros.ros.roots import clip_roots_bytes, root_poses
from mcis_ros.ros.serialized import CharacterMessages
import numpy as np
import rclpy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

# Slots of the shared int64 array (written by the child, read by the node).
NEXT_FRAME, T0_NS, UNDERRUNS, LATE_FRAMES, WAKE_P99_US, PUBLISH_P99_US, FRAMES, FIFO, \
    YIELDS, HOLDS, SENT, ROOTS_SENT, N_SLOTS = range(13)

# Per-clip trajectories go out this many back to back, then a pause: a burst of every
# character's ~35 KB clip at once overflows Fast DDS's shared-memory segment under load, and
# lost samples are repaired only seconds later (see docs/ros_interfaces.md, "DDS transport").
TRAJECTORY_BURST = 4
TRAJECTORY_PAUSE_NS = 4_000_000
# The first frame is due this long after the first clip arrives (or, on a grid handed over by
# a resumed node, at least this long after it came).
START_DELAY_S = 0.2

# The child reads its pipes (a clip is about 1 MB at 64 characters) and starts a burst of
# trajectories only while a frame is at least this far from due, so that neither ever delays
# a frame; the rest of the wait is a time.sleep (precise; a poll timeout has millisecond
# granularity).
_RECEIVE_BEFORE_NS = 8_000_000
_POLL_MIN_NS = 2_000_000     # shorter waits sleep instead of polling
_IDLE_NS = 50_000_000        # the longest poll (no clip yet)


@dataclass(frozen=True)
class StreamSettings:
    """The live settings of the stream (LiveConfig parameters that may change at runtime)."""

    frame_id: str = 'world'
    publish_virtual: bool = True
    trajectory_quiet_ms: float = 0.0

    @staticmethod
    def of(live) -> 'StreamSettings':
        """Return the stream's settings in a LiveConfig."""
        return StreamSettings(live.frame_id, live.publish_virtual, live.trajectory_quiet_ms)


class StreamProcessError(RuntimeError):
    """The stream process failed to start or has stopped."""


class _Clip:
    __slots__ = ('index', 'start', 'length', 'real', 'virtual', 'frame_id')

    def __init__(self, clip: ClipValues, frame_id: str):
        self.index = int(clip.index)
        self.start = int(clip.start)
        self.length = int(clip.frames)  # a clip of only virtual characters still takes frames
        self.virtual = {c: bool(clip.virtual.get(c, False)) for c in clip.values}
        self.real = {c: v for c, v in clip.values.items() if not self.virtual[c]}
        self.frame_id = frame_id


class _Publisher:
    """One character's publisher of one message kind, with its pre-serialized messages."""

    def __init__(self, node, msg_type, topic: str, profile, cid: str, fallback):
        self.node = node
        self.pub = node.create_publisher(msg_type, topic, profile,
                                         event_callbacks=qos.quiet_publisher())
        # Pre-serialized messages refreshed in place (mcis_ros/ros/serialized.py): rclpy's
        # field-by-field conversion of 30 points of 69 joints takes 5 times as long.
        self.messages = CharacterMessages(joint_state_names(f'{cid}/'), fallback)

    def close(self) -> None:
        self.node.destroy_publisher(self.pub)


class _Streamer:
    """The child's state: clip buffer, clock, publishers, trajectories to send, counters."""

    def __init__(self, node, shared, fps: float, settings: StreamSettings,
                 start_delay_s: float):
        self.node = node
        self.shared = shared
        self.fps = fps
        self.settings = settings
        self.start_delay_ns = int(start_delay_s * 1e9)
        self.clock: Optional[FrameClock] = None  # from the first clip on
        self.buffer: Deque[_Clip] = deque()
        # Joint states of the real characters; trajectories of every character (the key,
        # the virtual flag, picks the topic).
        self.states = CharacterRegistry(lambda cid, _: _Publisher(
            node, JointState, topics.character(cid, 'joint_states'), qos.stream(), cid,
            self._fallback))
        self.trajectories = CharacterRegistry(lambda cid, virtual: _Publisher(
            node, JointTrajectory, topics.character(cid, 'trajectory', virtual),
            qos.events(2), cid, self._fallback))
        # (id, virtual, values, start_ns, frame_id, clip); id None: a clip_motion message
        # (values: its ids and the ClipValues)
        self.pending: Deque[Tuple] = deque()
        self.burst_ns = 0                     # earliest start of the next burst
        self.playing = -1
        self.last_clip = -1                   # the newest clip received
        self.tracked: Optional[List[str]] = None
        self.next_frame = 0
        self.wake_us: Deque[int] = deque(maxlen=3000)
        self.publish_us: Deque[int] = deque(maxlen=3000)
        # Yielding: the generation process is stopped for the clock's yield window from each
        # due frame while more than yield_ahead frames are buffered (StreamProcess.yield_to).
        self.yield_pid: Optional[int] = None
        self.yield_via: Optional[int] = None  # the fork server that started it, if one did
        self.yield_ms = 0.0
        self.yield_ahead = 0
        self.resume_ns: Optional[int] = None  # set while the generation process is stopped
        # Draining: the node is gone, or replaced this process; play what is buffered, then
        # end (drained) instead of waiting for more (an underrun).
        self.draining = False
        self.drained = False
        # A resumed scene's characters ({id: virtual}): their publishers are made as the
        # grid is handed over, before any clip, so that subscribers have matched them by the
        # first frame (discovery of a new process's endpoints takes a second or more).
        self.announced: Dict[str, bool] = {}
        self.tracked_pub = node.create_publisher(String, topics.TRACKED, qos.latched())
        self.roots_pub = node.create_publisher(MultiDOFJointTrajectory, topics.CLIP_ROOTS,
                                               qos.events(2))
        # (its readers keep every message of a clip: MOTION_DEPTH; the writer, which the
        # readers acknowledge as they receive, keeps a few)
        self.motion_pub = node.create_publisher(JointTrajectory, topics.CLIP_MOTION,
                                                qos.events(8))
        # the encoded joint names of the clip_motion messages of the last two clips (a tick
        # a clip)
        self.motion_names = ChunkCache(generation=1)

    # ------------------------------------------------------------------ inputs
    def take(self, message) -> bool:
        """Handle one message of the node; return False on 'stop'."""
        kind = message[0]
        if kind == 'stop':
            return False
        if kind == 'yield':
            _, pid, window_ms, ahead, via = message
            self.resume()
            self.yield_pid = int(pid) if window_ms > 0 else None
            self.yield_via = via
            self.yield_ms = float(window_ms)
            self.yield_ahead = int(ahead)
            self._check_yield_pid()
        elif kind == 'settings':
            self.settings = message[1]
        elif kind == 'drain':
            self.drain()
        elif kind == 'pipe':  # a new scene process (its pipe's end was taken in _run)
            _, last, clips = message
            for clip in clips:  # the resume file's tail: those not had yet
                self.take_clip(clip)
            self.truncate(last)
        elif kind == 'tail':  # a resumed scene's clips that were made already (resume.py)
            _, clips, t0_ns, first_frame, ids = message
            if self.clock is None:
                self.announced = dict(ids)
                self._sync()
                self.next_frame = int(first_frame)
                self.clock = FrameClock.at_fps(int(t0_ns), self.fps)
                # Due too soon (the restart took longer than the tail lasted): later by whole
                # frames, so the grid keeps its phase (as after an underrun).
                late = time.time_ns() + self.start_delay_ns - self.clock.due_ns(self.next_frame)
                if late > 0:
                    self.clock = self.clock.delayed(math.ceil(late / self.clock.period_ns))
                self.shared[NEXT_FRAME] = self.next_frame
                self.shared[T0_NS] = self.clock.t0_ns
            for clip in clips:
                self.take_clip(clip)
        self._set_windows()
        return True

    def _set_windows(self) -> None:
        if self.clock is not None:
            self.clock = self.clock.with_windows(self.settings.trajectory_quiet_ms,
                                                 self.yield_ms)

    def take_clip(self, clip: ClipValues) -> None:
        """Buffer a clip from the scene process; queue its trajectories (once a clip)."""
        if clip.index <= self.last_clip:
            return  # had already (a resume file's tail repeats what the stream may have)
        if self.clock is None:
            # The first clip's first frame is due start_delay_s from now; it is frame 0 of a
            # new scene, or a later one of a resumed scene (the grid goes on from there).
            self.next_frame = int(clip.start)
            self.shared[NEXT_FRAME] = self.next_frame
            period = 1e9 / self.fps
            self.clock = FrameClock.at_fps(time.time_ns() + self.start_delay_ns
                                           - int(round(self.next_frame * period)), self.fps)
            self._set_windows()
            self.shared[T0_NS] = self.clock.t0_ns
        settings = self.settings
        entry = _Clip(clip, settings.frame_id)
        self.buffer.append(entry)
        self._sync()
        start_ns = self.clock.due_ns(entry.start)
        self._publish_roots(clip, start_ns, settings.frame_id)
        if clip.values and self.motion_pub.get_subscription_count() > 0:
            # the scene's motion first, paced like the trajectories (a burst per message)
            self.motion_names.tick()
            for ids in split(clip.values):
                self.pending.append((None, False, (ids, clip), start_ns, settings.frame_id,
                                     entry.index))
        for cid, values in clip.values.items():
            if settings.publish_virtual or not entry.virtual[cid]:
                self.pending.append((cid, entry.virtual[cid], values, start_ns,
                                     settings.frame_id, entry.index))
        self.last_clip = entry.index
        self._count_sent()
        self._check_yield_pid()

    def _publish_roots(self, clip: ClipValues, start_ns: int, frame_id: str) -> None:
        """Publish the clip's root tracks at once (one message; the planner's input)."""
        if clip.values:
            ids = list(clip.values)
            poses = root_poses(np.stack([clip.values[c][:, :6] for c in ids]))
            self.roots_pub.publish(clip_roots_bytes(ids, poses, start_ns, self.fps, frame_id))
        self.shared[ROOTS_SENT] = int(clip.index) + 1

    def _count_sent(self) -> None:
        """Tell the node up to which clip every trajectory is out (it waits for them)."""
        self.shared[SENT] = self.pending[0][5] if self.pending else self.last_clip + 1

    def _sync(self) -> None:
        """Keep publishers for the characters of the clips from the playing one on, only those."""
        if self.playing >= 0:
            self.announced = {}  # playing: the clips say who is there
        self.states.sync(dict({c: None for c, v in self.announced.items() if not v},
                              **{c: None for clip in self.buffer for c in clip.real}))
        self.trajectories.sync(newest_keys([self.announced]
                                           + [clip.virtual for clip in self.buffer]))

    def _fallback(self, reason: str) -> None:
        self.node.get_logger().warn(f'serialized fast path off ({reason}); plain messages',
                                    once=True)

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
        if self.yield_pid is not None and not _sibling(self.yield_pid, self.yield_via):
            self.node.get_logger().warn(f'generation_yield_ms off: process {self.yield_pid} '
                                        'is no longer a child of the synthesis node')
            self.yield_pid = None

    def _pause(self, frame: int) -> None:
        """Stop the generation process for the yield window of ``frame`` if enough is buffered."""
        if self.yield_pid is None or self.resume_ns is not None or \
                self._ahead() <= self.yield_ahead:
            return
        try:
            os.kill(self.yield_pid, signal.SIGSTOP)
        except OSError as exc:  # gone, or not ours: stop yielding, say so once
            self.node.get_logger().warn(f'generation_yield_ms off: {exc}')
            self.yield_pid = None
            return
        self.resume_ns = self.clock.yield_window(frame)[1]
        self.shared[YIELDS] += 1

    def truncate(self, last: int) -> None:
        """
        Forget the clips after clip ``last`` that have not started.

        A new scene process makes them again, from the resume file's scene at the end of
        ``last``.
        """
        self.buffer = deque(c for c in self.buffer if c.index <= last or c.start < self.next_frame)
        kept = {c.index for c in self.buffer}
        self.pending = deque(p for p in self.pending if p[5] in kept)
        # the next clip to take is last + 1 (or after a later one that already plays)
        self.last_clip = max([last] + list(kept))
        self._count_sent()

    def drain(self) -> None:
        """Stop yielding; stream what is buffered, then end (see ``draining``)."""
        self.resume()
        self.yield_pid = None
        self.draining = True
        self.drained = self.clock is None  # nothing was ever buffered

    def resume(self) -> None:
        """Let a stopped generation process run again (harmless when it runs)."""
        if self.resume_ns is None:
            return
        self.resume_ns = None
        resume(self.yield_pid)

    # ------------------------------------------------------------------ schedule
    def next_due_ns(self) -> Optional[int]:
        """Return the due time of the next frame (None before the first clip)."""
        return None if self.clock is None else self.clock.due_ns(self.next_frame)

    def stream(self, now_ns: int) -> None:
        """Publish the frame that is due (``now_ns`` >= its due time); count underruns."""
        f = self.next_frame
        due = self.clock.due_ns(f)
        while self.buffer and self.buffer[0].start + self.buffer[0].length <= f:
            self.buffer.popleft()
        clip = self.buffer[0] if self.buffer and self.buffer[0].start <= f else None
        if clip is None and self.draining:
            self.drained = True  # all played: the stream that replaced this one goes on
            return
        if clip is None:
            self.shared[UNDERRUNS] += 1
            self.clock = self.clock.delayed()  # the stream waits
            self.shared[T0_NS] = self.clock.t0_ns
            return
        self._pause(f)
        self.wake_us.append((now_ns - due) // 1000)
        if now_ns - due > 0.5 * self.clock.period_ns:
            self.shared[LATE_FRAMES] += 1
        start = time.monotonic_ns()
        new_clip = clip.index != self.playing
        if new_clip:
            self.playing = clip.index
            real = sorted(clip.real)
            if real != self.tracked:  # the tracked list changes with the clip's first frame
                self.tracked = real
                self.tracked_pub.publish(String(data=' '.join(real)))
        i = f - clip.start
        for cid, values in clip.real.items():
            entry = self.states.get(cid)
            if entry is not None:
                entry.pub.publish(entry.messages.joint_state(values[i], due, clip.frame_id))
        self.publish_us.append((time.monotonic_ns() - start) // 1000)
        self.next_frame = f + 1
        self.shared[NEXT_FRAME] = self.next_frame
        self.shared[FRAMES] += 1
        if new_clip:
            self._sync()  # after the frame: destroying publishers never delays it
        if self.next_frame % int(self.fps) == 0:
            self.shared[WAKE_P99_US] = _p99(self.wake_us)
            self.shared[PUBLISH_P99_US] = _p99(self.publish_us)

    def burst(self, now_ns: int, due_ns: Optional[int]) -> Optional[int]:
        """
        Publish the next burst of trajectories if it may go now.

        Return when to look again (ns; None while none wait). A burst waits for the pause
        after the last one and for the clock to open (a hold, counted); like a pipe read, it
        never starts within ``_RECEIVE_BEFORE_NS`` of a due frame (the clock's lead at
        least), so that it never delays the frame.
        """
        if not self.pending:
            return None
        if now_ns < self.burst_ns:
            return self.burst_ns
        hold = self.clock.time_to_open(now_ns)
        if hold > 0:
            self.shared[HOLDS] += 1
            self.burst_ns = now_ns + hold
            return self.burst_ns
        if due_ns is not None and due_ns - now_ns < max(self.clock.lead_ns, _RECEIVE_BEFORE_NS):
            return due_ns
        sent = 0
        while self.pending and sent < TRAJECTORY_BURST:
            if self.pending[0][0] is None:  # a clip_motion message: a burst of its own
                if sent:
                    break
                _, _, (ids, clip), start_ns, frame_id, _ = self.pending.popleft()
                self.motion_pub.publish(clip_motion_bytes(
                    ids, np.stack([clip.values[c] for c in ids], axis=1), start_ns, self.fps,
                    frame_id, self.motion_names))
                break
            cid, virtual, values, start_ns, frame_id, _ = self.pending.popleft()
            entry = self.trajectories.get(cid)
            # (a trajectory nobody takes is not sent: the visualizer takes clip_motion)
            if entry is not None and self.trajectories.key(cid) == virtual and \
                    entry.pub.get_subscription_count() > 0:
                entry.pub.publish(entry.messages.joint_trajectory(values, start_ns, self.fps,
                                                                  frame_id))
                sent += 1
        self._count_sent()
        self.burst_ns = time.time_ns() + TRAJECTORY_PAUSE_NS
        return self.burst_ns if self.pending else None

    def close(self) -> None:
        self.resume()
        self.states.close_all()
        self.trajectories.close_all()


def _sibling(pid: int, via: Optional[int] = None) -> bool:
    """
    Return whether ``pid`` was started by this process's parent (True where /proc cannot tell).

    Directly, or by process ``via`` if that is a child of the parent (its fork server: the
    scene process of ``synthesis:fork_server``).
    """
    if not os.path.isdir('/proc/self'):
        return True  # no /proc to ask
    ppid = parent_pid(pid)
    return ppid is not None and (ppid == os.getppid() or (
        via is not None and ppid == via and parent_pid(via) == os.getppid()))


def _p99(values) -> int:
    return int(np.percentile(np.fromiter(values, np.int64), 99)) if values else 0


def _run(conn, receiver: Optional[ClipReceiver], streamer: _Streamer) -> None:
    """Run the child's loop: frames when due, then resumes, bursts, and the pipes between."""
    ready_from = [conn] + ([receiver] if receiver is not None else [])
    while True:
        now = time.time_ns()
        due = streamer.next_due_ns()
        if streamer.drained:
            return
        if due is not None and now >= due:
            streamer.stream(now)
            continue
        if streamer.resume_ns is not None and now >= streamer.resume_ns:
            streamer.resume()
            continue
        retry = streamer.burst(now, due)
        now = time.time_ns()
        wake = min([t for t in (due, streamer.resume_ns, retry) if t is not None],
                   default=now + _IDLE_NS)
        receive_until = wake if due is None else min(wake, due - _RECEIVE_BEFORE_NS)
        if streamer.resume_ns is not None or receive_until - now < _POLL_MIN_NS:
            time.sleep(max(0, wake - now) / 1e9)  # precise: a frame or a resume is near
            continue
        for source in wait_ready(ready_from, min(receive_until - now, _IDLE_NS) / 1e9):
            if source is conn:
                try:
                    message = conn.recv()
                    if message[0] == 'pipe':  # a new scene process: its pipe's end follows
                        handle = recv_handle(conn)
                except (EOFError, OSError):  # the node died: play what is buffered, then end
                    ready_from.remove(conn)
                    streamer.drain()
                    continue
                if message[0] == 'pipe':  # what is left in the old pipe: in the file's tail
                    if receiver is not None:
                        receiver.close()
                        if receiver in ready_from:
                            ready_from.remove(receiver)
                    receiver = ClipReceiver(Connection(handle, writable=False))
                    ready_from.append(receiver)
                if not streamer.take(message):
                    return
            else:
                for clip in receiver.read(until_ns=receive_until):
                    streamer.take_clip(clip)
                if receiver.closed:  # the scene process is gone: stream what is buffered
                    ready_from.remove(receiver)


def _serve(conn, shared, namespace: str, name: str, fps: float, priority: int, clips,
           settings: StreamSettings, start_delay_s: float) -> None:
    """Child main: the ROS node, then the loop (see the module docstring)."""
    ignore_interrupts()  # the parent decides when we stop (Ctrl-C reaches us too)
    try:
        receiver = ClipReceiver(clips) if clips is not None else None
        context = rclpy.Context()
        rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node(name, namespace=namespace, context=context,
                                 start_parameter_services=False, use_global_arguments=False)
        streamer = _Streamer(node, shared, fps, settings, start_delay_s)
    except Exception as exc:  # noqa: B902 - report any start-up failure to the parent
        conn.send(('error', f'{type(exc).__name__}: {exc}'))
        return
    # After rclpy.init: the middleware's own threads keep normal scheduling; publishing is
    # synchronous in this thread.
    refusal = set_fifo(priority) if priority > 0 else None
    shared[FIFO] = priority if priority > 0 and refusal is None else 0
    conn.send(('ok', {'pid': os.getpid(), 'fifo_refused': refusal}))
    try:
        _run(conn, receiver, streamer)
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

    def __init__(self, namespace: str, name: str, fps: float, clips=None, priority: int = 0,
                 settings: Optional[StreamSettings] = None, start_delay_s: float = START_DELAY_S,
                 start_timeout_s: float = 60.0):
        """
        Start the child; ``clips`` is the receiving end of a clip pipe (core/processes.py).

        The child takes that end over: this process's copy is closed once it runs. Frame 0
        is due ``start_delay_s`` after the first clip arrives.
        """
        self.shared = mp.get_context('spawn').RawArray('q', N_SLOTS)
        self.settings = settings = settings or StreamSettings()
        self._lock = threading.Lock()          # the pipe to the child, from several threads
        self._held: Optional[int] = None       # the process the stream yields to
        try:
            self.proc, self.conn, value = start_child(
                _serve, (self.shared, namespace, name, float(fps), int(priority), clips,
                         settings, float(start_delay_s)),
                'stream', start_timeout_s, StreamProcessError)
        finally:
            if clips is not None:
                clips.close()
        self.pid = value['pid']
        self.identity = process_identity(self.pid)  # (pid, start ticks): the resume file's
        self.fifo_refused: Optional[str] = value['fifo_refused']

    def _send(self, message) -> None:
        try:
            with self._lock:
                self.conn.send(message)
        except (OSError, BrokenPipeError) as exc:
            raise StreamProcessError(f'the stream process stopped ({exc})') from exc

    def yield_to(self, pid: int, window_ms: float, ahead_frames: int,
                 via: Optional[int] = None) -> None:
        """
        Stop process ``pid`` (SIGSTOP) from each due frame for ``window_ms``, then continue it.

        Only while more than ``ahead_frames`` frames are buffered, so a process that is behind
        is never held up; 0 ms turns it off. The subscribers of the frame then get the cores
        it would hold. The stream always continues a process it stopped: when it closes, and
        from this side when the stream process is found gone (:attr:`alive`, :meth:`close`).
        Only a child of this process, or of process ``via`` (this process's fork server, a
        child of it) is ever stopped.
        """
        self._held = int(pid) if window_ms > 0 else None
        self._send(('yield', int(pid), float(window_ms), int(ahead_frames),
                    None if via is None else int(via)))

    def play_tail(self, clips: Sequence, t0_ns: int, first_frame: int,
                  ids: Dict[str, bool]) -> None:
        """
        Go on on the frame grid ``t0_ns`` from ``first_frame``: ``clips`` first, then the rest.

        ``clips`` (resume.tail_clips, may be empty: another stream plays them) are a resumed
        scene's clips that were generated before the crash; the scene process's clips
        follow on the same grid. ``ids`` ({id: virtual}, the resumed characters) get their
        publishers at once. Ignored by a stream that has a clip already.
        """
        self._send(('tail', list(clips), int(t0_ns), int(first_frame),
                    {str(c): bool(v) for c, v in ids.items()}))

    def take_pipe(self, receiver, last: int, clips: Sequence = ()) -> None:
        """
        Read clips from ``receiver`` (a new clip pipe's end) from now on.

        For a new scene process in place of a dead one, going on from the resume file's
        scene at the end of clip ``last`` (the stream goes on: no new process, nothing for
        the subscribers to discover). ``clips``: the file's tail (ClipValues); the stream
        takes those it has not had (the dead process wrote one to the file but did not send
        it, or the stream had not read it), then forgets its clips after ``last`` that have
        not started (sent but not in the file: a write that failed). This process's copy of
        ``receiver`` is closed. StreamProcessError if the stream is gone.
        """
        try:
            with self._lock:
                self.conn.send(('pipe', int(last), list(clips)))
                send_handle(self.conn, receiver.fileno(), self.pid)
        except (OSError, BrokenPipeError) as exc:
            raise StreamProcessError(f'the stream process stopped ({exc})') from exc
        finally:
            receiver.close()

    def drain(self) -> None:
        """
        Let the child stream what it has buffered, then end on its own (no more clips).

        For a child that another stream replaces (the scene process that fed it died): it
        plays the frames up to where the new one starts. Its handle needs :meth:`close`
        later only to reap it.
        """
        self._held = None
        try:
            self._send(('drain',))
        except StreamProcessError:
            pass  # gone already

    def configure(self, settings: StreamSettings) -> None:
        """Use new live settings from the next clip (frame id, publish_virtual) or burst on."""
        if settings != self.settings:
            self.settings = settings
            self._send(('settings', settings))

    @property
    def alive(self) -> bool:
        """Return whether the child runs (a process it held is continued once it does not)."""
        alive = self.proc.is_alive()
        if not alive and self._held is not None:
            resume(self._held)  # a stream that died while it held generation
            self._held = None
        return alive

    @property
    def next_frame(self) -> int:
        """Return the next frame the stream will publish."""
        return int(self.shared[NEXT_FRAME])

    @property
    def trajectories_sent(self) -> int:
        """Return the index of the last clip whose trajectories are all published, plus one."""
        return int(self.shared[SENT])

    @property
    def roots_sent(self) -> int:
        """Return the index of the last clip whose clip_roots message is published, plus one."""
        return int(self.shared[ROOTS_SENT])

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
                'trajectory_holds': int(s[HOLDS]), 'stream_alive': self.alive}

    def close(self) -> None:
        """Stop the child (politely, then for good); continue a process it held."""
        stop_child(self.proc, self.conn)
        if self._held is not None:
            resume(self._held)
            self._held = None
