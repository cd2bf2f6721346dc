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
Pre-serialized messages whose float64 arrays and header stamp are refreshed with numpy.

The streams publish the same message shapes over and over: a JointState with the same 69
names, a JointTrajectory with the same names and point count. rclpy converts a message
field by field while holding the interpreter lock (names, points, arrays), which delays the
stream thread; here a message is serialized once by rclpy with sentinel values, the byte
offsets of its float64 arrays and of ``header.stamp`` are found in the CDR buffer, and each
later message is that buffer with new values written in place, published as bytes
(``Publisher.publish`` takes serialized bytes since Foxy). What goes on the wire
deserializes to exactly the message the plain path builds (tested field by field).

Only little-endian CDR with 8-byte aligned doubles is patched; the constructor refuses
anything else (ValueError) and the callers then use plain messages.
"""

import struct
from typing import Callable, Dict, List, Optional, Sequence

from mcis_ros.ros import conversions as conv
from mcis_ros.ros.cdr import ENCAPSULATION
import numpy as np
from rclpy.serialization import serialize_message

NS_PER_S = conv.NS_PER_S
_CDR_LE = ENCAPSULATION[:2]     # little-endian plain CDR
_HEADER = len(ENCAPSULATION)    # encapsulation bytes before the CDR payload (alignment origin)


def _sentinels(count: int, block: int) -> np.ndarray:
    """Return ``count`` distinct float64 values of block ``block`` (unlikely in a message)."""
    return 1.0e200 * (1.0 + block * 1e-4) + np.arange(count, dtype=np.float64) * 1.0e186


class _Patched:
    """A CDR buffer with known float64 slots (payload-relative double indices)."""

    def __init__(self, msg, blocks: Sequence[np.ndarray]):
        data = serialize_message(msg)
        if data[:2] != _CDR_LE:
            raise ValueError('only little-endian CDR can be patched')
        index = []
        for block in blocks:
            raw = np.ascontiguousarray(block, dtype='<f8').tobytes()
            at = data.find(raw)
            if at < 0 or data.find(raw, at + 1) >= 0 or (at - _HEADER) % 8:
                raise ValueError('float64 block not found once, 8-byte aligned')
            start = (at - _HEADER) // 8
            index.append(np.arange(start, start + block.size))
        self.template = bytes(data)
        self.index = np.concatenate(index) if index else np.zeros(0, np.int64)
        self.doubles = (len(data) - _HEADER) // 8

    def fill(self, values: np.ndarray, stamp_ns: int) -> bytes:
        """Return the serialized message with ``values`` (all slots, in order) and stamp."""
        buf = bytearray(self.template)
        view = np.frombuffer(buf, dtype='<f8', count=self.doubles, offset=_HEADER)
        view[self.index] = np.asarray(values, dtype=np.float64).reshape(-1)
        # std_msgs/Header is the first field: stamp.sec (int32), stamp.nanosec (uint32).
        struct.pack_into('<iI', buf, _HEADER, int(stamp_ns // NS_PER_S),
                         int(stamp_ns % NS_PER_S))
        return bytes(buf)


class JointStateBytes:
    """Serialized ``sensor_msgs/JointState`` (names, frame fixed; positions and stamp vary)."""

    def __init__(self, names: List[str], frame_id: str):
        self.names = list(names)
        self.frame_id = frame_id
        sentinel = _sentinels(len(names), 0)
        self._patched = _Patched(conv.joint_state(self.names, sentinel, 0, frame_id),
                                 [sentinel])

    def serialize(self, values: np.ndarray, stamp_ns: int) -> bytes:
        """Return the CDR bytes of the JointState of one row of joint values."""
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (len(self.names),):
            raise ValueError(f'expected {len(self.names)} joint values, got {values.shape}')
        return self._patched.fill(values, stamp_ns)


class TrajectoryBytes:
    """Serialized ``trajectory_msgs/JointTrajectory`` of a fixed point count and frame rate."""

    def __init__(self, names: List[str], frames: int, fps: float, frame_id: str):
        self.names = list(names)
        self.frames = int(frames)
        self.fps = float(fps)
        self.frame_id = frame_id
        n = len(names)
        msg = conv.joint_trajectory(self.names, np.zeros((frames, n)), 0, fps, frame_id)
        blocks = []
        for i, point in enumerate(msg.points):
            pos, vel = _sentinels(n, 2 * i + 1), _sentinels(n, 2 * i + 2)
            point.positions, point.velocities = conv._doubles(pos), conv._doubles(vel)
            blocks += [pos, vel]
        self._patched = _Patched(msg, blocks)

    def serialize(self, values: np.ndarray, start_ns: int) -> bytes:
        """Return the CDR bytes of :func:`conversions.joint_trajectory` for (F, n) values."""
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (self.frames, len(self.names)):
            raise ValueError(f'expected ({self.frames}, {len(self.names)}) joint values, '
                             f'got {values.shape}')
        vel = conv.trajectory_velocities(values, self.fps)
        return self._patched.fill(np.stack([values, vel], axis=1), start_ns)


class CharacterMessages:
    """
    One character's JointState / JointTrajectory: pre-serialized, plain where refused.

    Keeps one template per frame id (and point count, frame rate) and rebuilds it when they
    change. Where a template is refused (a CDR layout it cannot patch) it calls
    ``on_fallback(reason)`` once and returns plain messages from then on.
    """

    def __init__(self, names: List[str], on_fallback: Callable[[str], None] = lambda _: None):
        self.names = list(names)
        self.on_fallback = on_fallback
        self.fallback = False
        self._state: Optional[JointStateBytes] = None
        self._plain_state = None
        self._trajectories: Dict[int, TrajectoryBytes] = {}

    def _build(self, cls, *args):
        try:
            return cls(self.names, *args)
        except ValueError as exc:
            self.fallback = True
            self.on_fallback(str(exc))
            return None

    def joint_state(self, values: np.ndarray, stamp_ns: int, frame_id: str):
        """Return one frame as CDR bytes (or a JointState on the fallback)."""
        if not self.fallback and (self._state is None or self._state.frame_id != frame_id):
            self._state = self._build(JointStateBytes, frame_id)
        if self.fallback:
            if self._plain_state is None:
                self._plain_state = conv.joint_state(self.names, values, stamp_ns, frame_id)
            return conv.update_joint_state(self._plain_state, values, stamp_ns, frame_id)
        return self._state.serialize(values, stamp_ns)

    def joint_trajectory(self, values: np.ndarray, start_ns: int, fps: float, frame_id: str):
        """Return a clip as CDR bytes (or a JointTrajectory on the fallback)."""
        ser = self._trajectories.get(len(values))
        if not self.fallback and (ser is None or ser.frame_id != frame_id or ser.fps != fps):
            ser = self._trajectories[len(values)] = self._build(
                TrajectoryBytes, len(values), fps, frame_id)
        if self.fallback:
            return conv.joint_trajectory(self.names, values, start_ns, fps, frame_id)
        return ser.serialize(values, start_ns)
