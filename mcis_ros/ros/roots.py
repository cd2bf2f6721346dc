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
A clip's root tracks: every character's pelvis pose over one clip, in one message.

``clip_roots`` (``trajectory_msgs/MultiDOFJointTrajectory``) is published by the stream
process as a clip arrives, before the clip's per-character trajectories: ``joint_names`` are
the clip's character ids (real and virtual, whatever ``publish_virtual`` says),
``header.stamp`` the clip's first due time (the stamp of its trajectories), and point ``i``
(``time_from_start`` = i / fps) holds ``transforms[j]``, the pelvis link's pose of character
``j`` in the frame ``header.frame_id`` (the root joint of its URDF: translation, and the
rotation as a quaternion), without velocities or accelerations. It is what the planner node
decides on: about 56 bytes per character and frame instead of the ~1.2 KB of each joint
trajectory point, so one message carries a 4-cluster's recent clips for every cluster (at 136
characters 0.23 MB against the trajectories' 4.8 MB, which go out paced; ros/stream.py).

The stream writes the CDR bytes with numpy (:func:`clip_roots_bytes`: they deserialize to
:func:`clip_roots_message`, tested); :func:`clip_roots_from_cdr` reads received bytes back
strictly (a ``MessageError``, a ValueError, naming what is wrong).
"""

from dataclasses import dataclass
from typing import Dict, List, Sequence, Tuple

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Quaternion, Transform, Vector3
from mcis_ros.core.interaction.wire import MessageError
from mcis_ros.core.motion.rotations import matrix_to_quat, quat_to_matrix
from mcis_ros.core.motion.urdf import root_track, root_transform
from mcis_ros.ros import conversions as conv
from mcis_ros.ros.cdr import CdrReader, CdrWriter, point_times_ns
import numpy as np
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

NS_PER_S = conv.NS_PER_S
MAX_CHARACTERS = 4096   # more ids than a scene can hold: a message to refuse
MAX_FRAMES = 600        # 20 s of 30 fps clip: more is not a clip of this graph
KIND = 'clip_roots'     # the kind of a refused message (MessageError, /diagnostics)


def root_poses(values: np.ndarray) -> np.ndarray:
    """
    Return (..., F, 7) root poses (tx, ty, tz, qx, qy, qz, qw) from (..., F, 69) joint values.

    The pelvis link's pose in the URDF's (REP-103) frame; the quaternion has w >= 0.
    """
    translation, rotation = root_transform(values)
    q = matrix_to_quat(rotation)  # (w, x, y, z)
    return np.concatenate([translation, q[..., 1:], q[..., :1]], axis=-1)


def clip_roots_bytes(ids: Sequence[str], poses: np.ndarray, start_ns: int, fps: float,
                     frame_id: str) -> bytes:
    """Return the CDR bytes of the clip_roots message of (N, F, 7) root poses of ``ids``."""
    poses = np.asarray(poses, dtype='<f8')
    if poses.ndim != 3 or poses.shape[0] != len(ids) or poses.shape[2] != 7:
        raise ValueError(f'need ({len(ids)}, F, 7) root poses, got {poses.shape}')
    w = CdrWriter()
    w.pack('iI', 4, int(start_ns // NS_PER_S), int(start_ns % NS_PER_S))
    w.string(frame_id)
    w.uint32(len(ids))
    for cid in ids:
        w.string(cid)
    # transforms: N x (Vector3, Quaternion); no velocities, no accelerations
    w.points(poses.transpose(1, 0, 2), point_times_ns(poses.shape[1], fps), 2)
    return w.data()


def clip_roots_message(ids: Sequence[str], poses: np.ndarray, start_ns: int, fps: float,
                       frame_id: str) -> MultiDOFJointTrajectory:
    """Return the clip_roots message as an rclpy message (the plain path; tests compare)."""
    msg = MultiDOFJointTrajectory()
    msg.header.stamp = conv.time_msg(start_ns)
    msg.header.frame_id = frame_id
    msg.joint_names = list(ids)
    poses = np.asarray(poses, dtype=np.float64)
    for i, t_ns in enumerate(point_times_ns(poses.shape[1], fps)):
        msg.points.append(MultiDOFJointTrajectoryPoint(
            transforms=[Transform(translation=Vector3(x=p[0], y=p[1], z=p[2]),
                                  rotation=Quaternion(x=p[3], y=p[4], z=p[5], w=p[6]))
                        for p in poses[:, i, :].tolist()],
            time_from_start=Duration(sec=t_ns // NS_PER_S, nanosec=t_ns % NS_PER_S)))
    return msg


@dataclass
class ClipRoots:
    """A received clip_roots message: its stamp, frame rate, ids and (N, F, 7) root poses."""

    stamp_ns: int
    fps: float
    ids: List[str]
    poses: np.ndarray

    def tracks(self) -> Dict[str, Tuple[np.ndarray, np.ndarray]]:
        """Return ``{id: (pelvis x/z (F, 2), heading (F,))}`` in the motion frame."""
        q = self.poses[..., [6, 3, 4, 5]]  # (w, x, y, z)
        xz, heading = root_track(self.poses[..., :3], quat_to_matrix(q))
        return {cid: (xz[j], heading[j]) for j, cid in enumerate(self.ids)}


def _bad(reason: str, detail: str = '') -> MessageError:
    return MessageError(KIND, reason, detail)


def clip_roots_from_cdr(data: bytes) -> ClipRoots:
    """
    Return a serialized clip_roots message's content; MessageError naming what is wrong.

    Reads the CDR bytes as the planner's raw subscription gets them (no rclpy message of
    some 4000 Transforms is built: at 136 characters about 2 ms with the tracks, against
    about 50 ms for rclpy's deserialization alone).
    """
    r = CdrReader(data, KIND)
    stamp_ns = r.time_ns()
    r.string()  # frame_id
    n = r.uint32()
    if not 1 <= n <= MAX_CHARACTERS:
        raise _bad(f'need 1 to {MAX_CHARACTERS} character ids', str(n))
    ids = [r.string() for _ in range(n)]
    frames = r.uint32()
    if not 2 <= frames <= MAX_FRAMES:
        raise _bad(f'need 2 to {MAX_FRAMES} points', str(frames))
    poses = np.empty((n, frames, 7))
    times = np.empty(frames, dtype=np.int64)
    for i in range(frames):
        if r.uint32() != n:
            raise _bad('every point needs one transform per id')
        poses[:, i, :] = r.doubles(7 * n).reshape(n, 7)
        for size in (48, 48):  # velocities, accelerations: Twists, skipped
            r.doubles(size // 8 * r.uint32())
        times[i] = r.time_ns()
    return _checked(stamp_ns, ids, poses, times)


def _checked(stamp_ns: int, ids: List[str], poses: np.ndarray, times: np.ndarray) -> ClipRoots:
    if len(set(ids)) != len(ids) or not all(ids):
        raise _bad('character ids must be non-empty and unique')
    if not np.isfinite(poses).all():
        raise _bad('root poses must be finite')
    with np.errstate(over='ignore'):  # finite but huge: inf, refused below
        norm = np.linalg.norm(poses[..., 3:], axis=-1)
    if np.abs(norm - 1.0).max() > 1e-3:
        raise _bad('root rotations must be unit quaternions')
    if (np.diff(times) <= 0).any():
        raise _bad('points must be increasing in time_from_start')
    fps = NS_PER_S * (len(times) - 1) / float(times[-1] - times[0])
    return ClipRoots(stamp_ns, fps, ids, poses)
