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
numpy <-> ROS messages: the only module that knows both (see docs/ros_interfaces.md).

Poses leave the core in the motion frame (Y up); ``core.motion.urdf`` converts joint values to
REP-103 through ``core.motion.frames``, the one place of that conversion.
"""

import array
import json
import math
from typing import Dict, List, Optional, Sequence, Tuple

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcis_ros.core.interaction import wire
from mcis_ros.core.interaction.balance import MAX_ANGLE_RAD
from mcis_ros.core.interaction.ids import check_id
from mcis_ros.core.motion.kinematics import forward_kinematics
from mcis_ros.core.motion.skeleton import Skeleton
from mcis_ros.core.motion.urdf import joint_positions_to_pose, NUM_JOINT_STATES
import numpy as np
from rcl_interfaces.msg import Parameter, ParameterType, SetParametersResult
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

NS_PER_S = 1_000_000_000


def time_msg(ns: int) -> Time:
    """Return a builtin_interfaces/Time for nanoseconds."""
    return Time(sec=int(ns // NS_PER_S), nanosec=int(ns % NS_PER_S))


def time_ns(stamp: Time) -> int:
    """Return nanoseconds of a builtin_interfaces/Time."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def _doubles(row: np.ndarray) -> array.array:
    """Return a float64 row as array('d') (the fast path of rclpy's sequence<double>)."""
    out = array.array('d')
    out.frombytes(np.ascontiguousarray(row, dtype=np.float64).tobytes())
    return out


def joint_state(names: List[str], values: np.ndarray, stamp_ns: int, frame_id: str,
                velocities: Optional[np.ndarray] = None) -> JointState:
    """Build a JointState from one row of joint values (rad / m)."""
    msg = JointState()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = frame_id
    msg.name = names
    msg.position = _doubles(values)
    if velocities is not None:
        msg.velocity = _doubles(velocities)
    return msg


def update_joint_state(msg: JointState, values: np.ndarray, stamp_ns: int,
                       frame_id: str) -> JointState:
    """Refresh a JointState built by :func:`joint_state` in place (same joint names)."""
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = frame_id
    msg.position = _doubles(values)
    return msg


def trajectory_velocities(values: np.ndarray, fps: float) -> np.ndarray:
    """Return the per-frame velocities (F, n) of a trajectory's (F, n) joint values."""
    return np.gradient(values, axis=0) * fps if len(values) > 1 else np.zeros_like(values)


def joint_trajectory(names: List[str], values: np.ndarray, start_ns: int, fps: float,
                     frame_id: str) -> JointTrajectory:
    """Build a JointTrajectory from (F, n) joint values, one point per frame at 1/fps."""
    msg = JointTrajectory()
    msg.header.stamp = time_msg(start_ns)
    msg.header.frame_id = frame_id
    msg.joint_names = names
    vel = trajectory_velocities(values, fps)
    points = []
    for i in range(values.shape[0]):
        t_ns = int(round(i * NS_PER_S / fps))
        points.append(JointTrajectoryPoint(
            positions=_doubles(values[i]), velocities=_doubles(vel[i]),
            time_from_start=Duration(sec=t_ns // NS_PER_S, nanosec=t_ns % NS_PER_S)))
    msg.points = points
    return msg


def trajectory_values(msg: JointTrajectory) -> np.ndarray:
    """Return the (F, n) joint values of a JointTrajectory."""
    if not msg.points:
        return np.zeros((0, len(msg.joint_names)))
    return np.array([np.asarray(p.positions, dtype=np.float64) for p in msg.points])


def joint_positions(skeleton: Skeleton, values: np.ndarray) -> np.ndarray:
    """Return world joint positions (..., 22, 3) in the MOTION frame from joint values."""
    root, rot = joint_positions_to_pose(values)
    return forward_kinematics(skeleton, root, rot)


def string(text: str) -> String:
    """Build a std_msgs/String."""
    return String(data=text)


def decisions_json(clip: int, decisions: Dict[int, int], policy: str) -> str:
    """Serialise planner decisions for clip ``clip``."""
    return json.dumps({'clip': int(clip), 'policy': policy,
                       'decisions': {str(k): int(v) for k, v in decisions.items()}})


def parse_decisions(text: str) -> Tuple[int, Dict[int, int]]:
    """Parse a decisions message (``wire.parse_decisions``); ValueError naming what is wrong."""
    return wire.parse_decisions(text)


def parameter_values(params: Sequence[Parameter]) -> Dict[str, object]:
    """
    Return {name: python value} of rcl_interfaces/Parameter messages (a service's request).

    Each must hold one bool, integer, double or string; any other value type (no value, an
    array, a type that is no ParameterType) raises ValueError naming the parameter: read as
    absent, an id of type 11 made add_character join a new character.
    """
    out = {}
    for p in params:
        t = p.value.type
        if t == ParameterType.PARAMETER_DOUBLE:
            out[p.name] = float(p.value.double_value)
        elif t == ParameterType.PARAMETER_INTEGER:
            out[p.name] = int(p.value.integer_value)
        elif t == ParameterType.PARAMETER_STRING:
            out[p.name] = str(p.value.string_value)
        elif t == ParameterType.PARAMETER_BOOL:
            out[p.name] = bool(p.value.bool_value)
        elif t == ParameterType.PARAMETER_NOT_SET:
            raise ValueError(f'{p.name}: no value (PARAMETER_NOT_SET)')
        elif ParameterType.PARAMETER_BYTE_ARRAY <= t <= ParameterType.PARAMETER_STRING_ARRAY:
            raise ValueError(f'{p.name}: an array (parameter type {t}) where one value is '
                             'expected')
        else:
            raise ValueError(f'{p.name}: invalid parameter type {t} (not a ParameterType)')
    return out


def spawn_request(values: Dict[str, object]) -> Tuple[Optional[str], Optional[Tuple]]:
    """
    Return (id, pose) of an add_character request; raises ValueError with the reason.

    The id follows the id rule (``core.interaction.ids``); the pose is REP-103 ``x``, ``y``
    (m, world) and ``yaw`` (rad, at most ``MAX_ANGLE_RAD`` = 1000 in size, as a heading in a
    message; wrapped to [-pi, pi]), converted to the motion
    frame's (x, z, heading) = (y, x, yaw). The scene refuses a pose beyond
    ``spawn_radius_m`` and an id that is taken.
    """
    unknown = sorted(set(values) - {'id', 'x', 'y', 'yaw'})
    if unknown:
        raise ValueError(f'unknown parameter(s): {", ".join(unknown)} (use id, x, y, yaw)')
    cid = values.get('id')
    if cid is not None:
        check_id(cid)
    keys = [k for k in ('x', 'y', 'yaw') if k in values]
    if not keys:
        return cid, None
    if len(keys) != 3:
        raise ValueError('a spawn pose needs all of x, y and yaw')
    nums = [values[k] for k in ('x', 'y', 'yaw')]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in nums):
        raise ValueError('x, y and yaw must be numbers')
    if not all(math.isfinite(float(v)) for v in nums):
        raise ValueError('malformed pose: x, y and yaw must be finite')
    x, y, yaw = (float(v) for v in nums)
    if not abs(yaw) <= MAX_ANGLE_RAD:  # as a heading in a message; 1e308 wraps to noise
        raise ValueError(f'yaw must be within +-{MAX_ANGLE_RAD:g} rad, got {yaw:g}')
    return cid, (y, x, math.remainder(yaw, math.tau))  # the scene bounds x and y


def reply(response, ok: bool, reason: str):
    """Fill a SetParameters response with one result (a service's answer) and return it."""
    response.results = [SetParametersResult(successful=ok, reason=reason)]
    return response


def remove_request(values: Dict[str, object]) -> str:
    """
    Return the id of a remove_character request; raises ValueError with the reason.

    An id that breaks the id rule is refused here (no character can have it); whether the
    id is a real character's is the scene's check.
    """
    cid = values.get('id')
    if set(values) != {'id'} or not isinstance(cid, str):
        raise ValueError('remove_character needs one string parameter id')
    return check_id(cid)


LEVELS = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
          'error': DiagnosticStatus.ERROR}


def diagnostics(stamp: Time, node: str, level: str, message: str,
                values: Dict[str, object]) -> DiagnosticArray:
    """Build a node's ``/diagnostics`` message: one status ``mcis: <node>``, values as text."""
    msg = DiagnosticArray(status=[DiagnosticStatus(
        level=LEVELS[level], name=f'mcis: {node}', hardware_id='mcis_ros', message=message,
        values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])])
    msg.header.stamp = stamp
    return msg


__all__ = ['NUM_JOINT_STATES', 'diagnostics', 'joint_state', 'joint_trajectory',
           'trajectory_values', 'joint_positions', 'string', 'decisions_json', 'parse_decisions',
           'parameter_values', 'remove_request', 'reply', 'spawn_request', 'time_msg', 'time_ns']
