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
A clip's motion for the whole scene: every character's joint values over one clip, on one topic.

``clip_motion`` (``trajectory_msgs/JointTrajectory``) is published by the stream process
with each clip, ahead of the clip's per-character trajectories and only while something
subscribes to it, in messages of at most :data:`CHARACTERS_PER_MESSAGE` characters (about
130 KB each; one burst of the paced messages each: a whole 64-character clip in one message,
1 MB, overflowed Fast DDS's 512 KB shared-memory segment and cost the planner the clip's
``clip_roots``, docs/ros_interfaces.md, "DDS transport"): ``joint_names`` are the 69 joint
names of each of the message's characters in turn (``<id>/<joint>``, the names of its
``joint_states``; real and virtual characters, whatever ``publish_virtual`` says),
``header.stamp`` the clip's first due time (the stamp of its trajectories) and point ``i``
(``time_from_start`` = i / fps) every character's joint values of frame ``i`` (the clip's
messages share the stamp): positions only (no velocities; the per-character trajectories
carry them). One subscription follows every character that comes and goes: the visualizer's
default input (a subscription per character id costs memory that Fast DDS never gives back:
docs/reliability.md, "Churn"), and a scene-wide input for avatar bridges and recorders.

The stream writes the CDR bytes with numpy (:func:`clip_motion_bytes`: they deserialize to
:func:`clip_motion_message`, tested); :class:`ClipMotionReader` reads received bytes back
strictly (a ``MessageError``, a ValueError, naming what is wrong), the names of a message
only when they changed.
"""

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

from mcis_ros.core.interaction.ids import id_problem, MAX_IDS
from mcis_ros.core.motion.urdf import joint_state_names, NUM_JOINT_STATES
from mcis_ros.ros import conversions as conv
from mcis_ros.ros.cdr import CdrReader, CdrWriter, ChunkCache, point_times_ns
import numpy as np
from trajectory_msgs.msg import JointTrajectory

NS_PER_S = conv.NS_PER_S
MAX_FRAMES = 600          # 20 s of 30 fps clip: more is not a clip of this graph
CHARACTERS_PER_MESSAGE = 8  # a clip's characters per message (30 frames: about 130 KB)
DEPTH = 32  # a reader's history: every message of a clip of 256 characters (the writer's: 8)
_NAMES_KEPT = 1024        # the most messages of one clip whose names the reader keeps
KIND = 'clip_motion'      # the kind of a refused message (MessageError, /diagnostics)
_JOINTS = joint_state_names('/')  # '/<joint>' of every character's joints


def _write_names(w: CdrWriter, ids: Tuple[str, ...]) -> None:
    w.uint32(len(ids) * NUM_JOINT_STATES)
    for cid in ids:
        for joint in _JOINTS:
            w.string(cid + joint)


def split(ids: Sequence[str]) -> List[List[str]]:
    """Return a clip's ids in the groups of its messages (:data:`CHARACTERS_PER_MESSAGE`)."""
    ids = list(ids)
    return [ids[k:k + CHARACTERS_PER_MESSAGE]
            for k in range(0, len(ids), CHARACTERS_PER_MESSAGE)]


def clip_motion_bytes(ids: Sequence[str], values: np.ndarray, start_ns: int, fps: float,
                      frame_id: str, names: Optional[ChunkCache] = None) -> bytes:
    """
    Return the CDR bytes of the clip_motion message of (F, N, 69) joint values of ``ids``.

    ``names``: a cache of the encoded joint names (the stream keeps one: the names change only
    when a character comes or goes, 552 strings for 8 characters; its owner ticks it once a
    clip, so that it holds the names of the last clips' messages only).
    """
    values = np.asarray(values, dtype='<f8')
    if values.ndim != 3 or values.shape[1] != len(ids) or values.shape[2] != NUM_JOINT_STATES:
        raise ValueError(f'need (F, {len(ids)}, {NUM_JOINT_STATES}) joint values, '
                         f'got {values.shape}')
    w = CdrWriter()
    w.pack('iI', 4, int(start_ns // NS_PER_S), int(start_ns % NS_PER_S))
    w.string(frame_id)
    w.chunk(tuple(ids), names if names is not None else ChunkCache(1), _write_names,
            tuple(ids))
    # positions; no velocities, accelerations or effort
    w.points(values.reshape(values.shape[0], -1), point_times_ns(values.shape[0], fps), 3)
    return w.data()


def clip_motion_message(ids: Sequence[str], values: np.ndarray, start_ns: int, fps: float,
                        frame_id: str) -> JointTrajectory:
    """Return the clip_motion message as an rclpy message (the plain path; tests compare)."""
    values = np.asarray(values, dtype=np.float64)
    msg = conv.joint_trajectory([cid + j for cid in ids for j in _JOINTS],
                                values.reshape(values.shape[0], -1), start_ns, fps, frame_id)
    for point in msg.points:
        point.velocities = []
    return msg


@dataclass
class ClipMotion:
    """A received clip_motion message: stamp, ids, point times, (N, F, 69) joint values."""

    stamp_ns: int
    frame_id: str
    ids: List[str]
    times_ns: np.ndarray
    values: np.ndarray

    def __post_init__(self):
        self.index = {cid: j for j, cid in enumerate(self.ids)}


class ClipMotionReader:
    """
    Reads clip_motion messages strictly; the joint names are parsed when their bytes change.

    :meth:`read` returns a :class:`ClipMotion` or raises ``MessageError`` naming the fault:
    names that are not 69 joint names of valid, distinct ids in turn, a point without one
    position per name, non-finite values, times that do not increase, too many ids or points.
    """

    def __init__(self):
        # {the names' first bytes: (all their bytes, the ids)} of the messages of this clip
        # and the one before (by stamp): what the next clip's messages may repeat, and no
        # more (names of characters that left are dropped)
        self._names: Dict[bytes, Tuple[bytes, List[str]]] = {}
        self._before: Dict[bytes, Tuple[bytes, List[str]]] = {}
        self._stamp_ns: Optional[int] = None

    def _ids(self, r: CdrReader, stamp_ns: int) -> List[str]:
        if stamp_ns != self._stamp_ns:  # a new clip
            self._before, self._names, self._stamp_ns = self._names, {}, stamp_ns
        start = r.at
        key = bytes(r.data[start:start + 64])  # the count and the first name (or most of it)
        known = self._names.get(key) or self._before.get(key)
        if known is not None:
            raw, ids = known
            if r.data[start:start + len(raw)] == raw:
                r.at = start + len(raw)
                self._names[key] = known
                return ids
        count = r.uint32()
        if count % NUM_JOINT_STATES or not 1 <= count // NUM_JOINT_STATES <= MAX_IDS:
            raise r.bad(f'need 1 to {MAX_IDS} characters of {NUM_JOINT_STATES} joint names',
                        str(count))
        ids: List[str] = []
        for _ in range(count // NUM_JOINT_STATES):
            first = r.string()
            cid = first[:-len(_JOINTS[0])] if first.endswith(_JOINTS[0]) else ''
            if id_problem(cid) is not None:
                raise r.bad('joint names must start with a valid character id', first[:60])
            for joint in _JOINTS[1:]:
                if r.string() != cid + joint:
                    raise r.bad(f'the joint names of {cid} are not its 69 joints in order')
            ids.append(cid)
        if len(set(ids)) != len(ids):
            raise r.bad('a character id twice')
        if len(self._names) >= _NAMES_KEPT:
            self._names.clear()
        self._names[key] = (bytes(r.data[start:r.at]), ids)
        return ids

    def read(self, data: bytes) -> ClipMotion:
        """Return a serialized clip_motion message's content; MessageError if it is bad."""
        r = CdrReader(data, KIND)
        stamp_ns = r.time_ns()
        frame_id = r.string()
        ids = self._ids(r, stamp_ns)
        n = len(ids) * NUM_JOINT_STATES
        frames = r.uint32()
        if not 1 <= frames <= MAX_FRAMES:
            raise r.bad(f'need 1 to {MAX_FRAMES} points', str(frames))
        values = np.empty((frames, n))
        times = np.empty(frames, dtype=np.int64)
        for i in range(frames):
            if r.uint32() != n:
                raise r.bad('every point needs one position per joint name')
            values[i] = r.doubles(n)
            for _ in range(3):  # velocities, accelerations, effort: skipped
                r.doubles(r.uint32())
            times[i] = r.time_ns()
        if not np.isfinite(values).all():
            raise r.bad('joint values must be finite')
        if (np.diff(times) <= 0).any():
            raise r.bad('points must be increasing in time_from_start')
        per_character = values.reshape(frames, len(ids), NUM_JOINT_STATES).transpose(1, 0, 2)
        return ClipMotion(stamp_ns, frame_id, ids, times, np.ascontiguousarray(per_character))


def clip_motion_from_cdr(data: bytes) -> ClipMotion:
    """Return a serialized clip_motion message's content (no names cache; tests, the fuzzer)."""
    return ClipMotionReader().read(data)
