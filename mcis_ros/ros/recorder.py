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
Record a running scene to MCAP (ROS 2 profile) and read its poses back as a sequence.

``McapRecorder`` writes what ``ros2 bag record -s mcap`` writes: the ``ros2`` profile, one
``ros2msg`` schema per message type (the type's ``.msg`` text followed by every dependency,
each after a line of 80 ``=`` and ``MSG: pkg/Type``: rosbag2's
``docs/message_definition_encoding.md``, with each section headed by the type's name as the
fields write it, ``std_msgs/Header`` and not ``std_msgs/msg/Header``, which Foxglove's parser
does not match to a field), ``cdr`` channels with the publishers' ``offered_qos_profiles``
(rosbag2's YAML, policies as strings, so latched topics replay latched) and the serialized
messages exactly as DDS delivered them (raw subscriptions: no Python decode or re-encode).
mcap-ros2-support's reader and Foxglove's (``@mcap/core`` with ``@foxglove/rosmsg`` and
``@foxglove/rosmsg2-serialization``, tested where npm is available) decode the result; ``ros2
bag play`` replays it.

``GraphRecorder`` finds the topics of a namespace (plus ``/diagnostics``) as they appear and
subscribes to each with a QoS matching its publishers. ``sequence_from_mcap`` turns the
recorded joint states back into a ``MotionSequence`` (forward kinematics on each character's
recorded URDF skeleton) for ``mcis render``.
"""

import importlib
from pathlib import Path
import re
import sys
import threading
import time
from typing import Callable, Dict, Iterable, List, Optional, Tuple

from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcis_ros.core.motion.sequence import MotionSequence
from mcis_ros.core.motion.skeleton import default_offsets_m, NUM_JOINTS, Skeleton
from mcis_ros.core.motion.urdf import joint_state_names, skeleton_from_urdf
from mcis_ros.ros import conversions as conv
from mcis_ros.ros import qos
from mcis_ros.ros.registry import forget_destroyed
import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring'))
SEPARATOR = '=' * 80
LIBRARY = 'mcis_ros recorder (mcap python)'


# ---------------------------------------------------------------------- message definitions
def _split_type(type_name: str) -> Tuple[str, str]:
    """Return (package, name) of ``pkg/msg/Name`` or ``pkg/Name``."""
    parts = type_name.split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise ValueError(f'not a message type name: {type_name!r}')


def share_dirs(package: str) -> List[Path]:
    """Return the folders that may hold ``<package>``'s share/ (ament index, module, prefix)."""
    out = []
    try:
        from ament_index_python.packages import get_package_share_directory
        out.append(Path(get_package_share_directory(package)))
    except (KeyError, LookupError, OSError, ValueError):
        pass  # no AMENT_PREFIX_PATH (the PyPI wheels) or not indexed
    try:
        module = importlib.import_module(package)
        # <prefix>/lib/pythonX.Y/site-packages/<package>/__init__.py -> <prefix>/share/<package>
        out.append(Path(module.__file__).resolve().parents[4] / 'share' / package)
    except (ImportError, IndexError, TypeError):
        pass
    out.append(Path(sys.prefix) / 'share' / package)
    return out


def _msg_text(package: str, name: str) -> str:
    tried = []
    for base in share_dirs(package):
        path = base / 'msg' / f'{name}.msg'
        if path.is_file():
            return path.read_text()
        tried.append(str(path))
    raise LookupError(f'no definition of {package}/msg/{name}; looked in {", ".join(tried)}')


def _field_types(package: str, text: str) -> List[str]:
    """Return the non-primitive field types (``pkg/msg/Name``) of a .msg text, in order."""
    out = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        token = line.split()[0]
        base = re.sub(r'\[[^\]]*\]$', '', token).split('<=')[0]
        if base in PRIMITIVES or '=' in token:
            continue
        if '/' in base:
            pkg, name = _split_type(base)
        elif base == 'Header':  # ROS 1 shorthand that rosidl still accepts
            pkg, name = 'std_msgs', 'Header'
        else:
            pkg, name = package, base
        out.append(f'{pkg}/msg/{name}')
    return out


def message_definition(type_name: str) -> str:
    """
    Return the complete ``ros2msg`` definition of a message type (with dependencies).

    Each dependency follows a line of 80 ``=`` and ``MSG: pkg/Type`` (no ``/msg/``: the
    spelling of the fields that name it).
    """
    package, name = _split_type(type_name)
    top = _msg_text(package, name)
    seen = {f'{package}/msg/{name}'}
    deps: List[Tuple[str, str]] = []

    def visit(pkg: str, text: str) -> None:
        for dep in _field_types(pkg, text):
            if dep in seen:
                continue
            seen.add(dep)
            dep_pkg, dep_name = _split_type(dep)
            dep_text = _msg_text(dep_pkg, dep_name)
            deps.append((dep, dep_text))
            visit(dep_pkg, dep_text)

    visit(package, top)
    parts = [top.rstrip('\n')]
    parts += [f'{SEPARATOR}\nMSG: {"/".join(_split_type(dep))}\n{text.rstrip(chr(10))}'
              for dep, text in deps]
    return '\n'.join(parts) + '\n'


# ---------------------------------------------------------------------- QoS metadata
def _policy(value) -> str:
    """Return rmw's string of a QoS policy (``keep_last``, ``transient_local``, ...)."""
    return value.name.lower()


def _duration(d) -> str:
    ns = int(d.nanoseconds)
    return f'\n    sec: {ns // 1_000_000_000}\n    nsec: {ns % 1_000_000_000}'


def offered_qos_yaml(profiles: Iterable[QoSProfile]) -> str:
    """Return rosbag2's ``offered_qos_profiles`` YAML of publisher QoS profiles."""
    out = []
    for p in profiles:
        out.append(
            f'- history: {_policy(p.history)}\n'
            f'  depth: {int(p.depth)}\n'
            f'  reliability: {_policy(p.reliability)}\n'
            f'  durability: {_policy(p.durability)}\n'
            f'  deadline:{_duration(p.deadline)}\n'
            f'  lifespan:{_duration(p.lifespan)}\n'
            f'  liveliness: {_policy(p.liveliness)}\n'
            f'  liveliness_lease_duration:{_duration(p.liveliness_lease_duration)}\n'
            f'  avoid_ros_namespace_conventions: '
            f'{"true" if p.avoid_ros_namespace_conventions else "false"}')
    return '\n'.join(out) + ('\n' if out else '')


def _compression() -> CompressionType:
    try:
        import zstandard  # noqa: F401 - the mcap writer's ZSTD codec
        return CompressionType.ZSTD
    except ImportError:
        return CompressionType.NONE


# ---------------------------------------------------------------------- writing
class McapRecorder:
    """An MCAP file of serialized ROS 2 messages (thread-safe ``write``)."""

    def __init__(self, path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, 'wb')
        self._writer = Writer(self._file, compression=_compression())
        self._writer.start(profile='ros2', library=LIBRARY)
        self._schemas: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self._sequence: Dict[int, int] = {}
        self._lock = threading.Lock()
        self.counts: Dict[str, int] = {}
        self.closed = False

    def channel(self, topic: str, type_name: str, qos_yaml: str = '') -> int:
        """Register (once) a topic of ``type_name``; return its channel id."""
        with self._lock:
            if topic in self._channels:
                return self._channels[topic]
            if type_name not in self._schemas:
                self._schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding=SchemaEncoding.ROS2,
                    data=message_definition(type_name).encode())
            cid = self._writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.CDR,
                schema_id=self._schemas[type_name],
                metadata={'offered_qos_profiles': qos_yaml})
            self._channels[topic] = cid
            self._sequence[cid] = 0
            self.counts[topic] = 0
            return cid

    def write(self, topic: str, data: bytes, log_time_ns: Optional[int] = None) -> None:
        """Append one serialized message of a registered topic."""
        with self._lock:
            if self.closed:
                return
            cid = self._channels[topic]
            t = time.time_ns() if log_time_ns is None else int(log_time_ns)
            self._sequence[cid] += 1
            self._writer.add_message(channel_id=cid, log_time=t, publish_time=t,
                                     data=bytes(data), sequence=self._sequence[cid])
            self.counts[topic] += 1

    def close(self) -> None:
        """Write the summary and close the file (idempotent)."""
        with self._lock:
            if not self.closed:
                self.closed = True
                self._writer.finish()
                self._file.close()


def _message_class(type_name: str):
    package, name = _split_type(type_name)
    return getattr(importlib.import_module(f'{package}.msg'), name)


def subscription_qos(profiles: List[QoSProfile], depth: int = 100) -> QoSProfile:
    """Return a QoS that matches every publisher (rosbag2's ``adapt_request_to_offers``)."""
    reliable = bool(profiles) and all(
        p.reliability == ReliabilityPolicy.RELIABLE for p in profiles)
    latched = bool(profiles) and all(
        p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class GraphRecorder:
    """
    Subscribe (raw) to every topic of a namespace and ``/diagnostics`` as they appear.

    Each message goes to ``recorder`` (if any, while ``active``) and to ``on_message(topic,
    type_name, data, t_ns)``. Topics are looked up every ``poll_s`` seconds on ``node``'s graph;
    every ``sweep_s`` seconds a subscription whose topic has no publisher left (a character
    that left) is closed, so that churn leaves none behind; it is opened again if the topic
    comes back.
    """

    def __init__(self, node: Node, namespace: str, recorder: Optional[McapRecorder] = None,
                 on_message: Optional[Callable[[str, str, bytes, int], None]] = None,
                 poll_s: float = 0.25, extra_topics: Tuple[str, ...] = ('/diagnostics',),
                 accept: Optional[Callable[[str], bool]] = None, sweep_s: float = 2.0):
        self.node = node
        self.accept = accept
        self.prefix = '/' + namespace.strip('/') + '/' if namespace.strip('/') else '/'
        self.extra = set(extra_topics)
        self.recorder = recorder
        self.on_message = on_message
        self.active = True
        self.types: Dict[str, str] = {}
        self._subs = {}
        self._dropped: set = set()
        self._sweep_every = max(1, round(sweep_s / poll_s))
        self._polls = 0
        self.timer = node.create_timer(poll_s, self.discover)

    def drop(self, topic: str) -> None:
        """Unsubscribe from ``topic`` at the next discovery and never subscribe to it again."""
        self._dropped.add(topic)

    def wanted(self, topic: str) -> bool:
        """Return whether a topic is recorded (and passes ``accept``, if given)."""
        if self.accept is not None and not self.accept(topic):
            return False
        return topic in self.extra or topic.startswith(self.prefix)

    def discover(self) -> None:
        """Subscribe to the wanted topics that have publishers and no subscription yet."""
        while self._dropped:  # here, on the executor's thread: never under its wait
            topic = self._dropped.pop()
            sub = self._subs.get(topic)
            if sub is not None:
                self.node.destroy_subscription(sub)
            self._subs[topic] = None
        self._polls += 1
        if self._polls % self._sweep_every == 0:
            self._sweep()
        for topic, types in self.node.get_topic_names_and_types():
            if topic in self._subs or not types or not self.wanted(topic):
                continue
            infos = self.node.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            type_name = types[0]
            try:
                cls = _message_class(type_name)
                profiles = [i.qos_profile for i in infos]
                if self.recorder is not None:
                    self.recorder.channel(topic, type_name, offered_qos_yaml(profiles))
            except (ImportError, AttributeError, LookupError, ValueError) as exc:
                self.node.get_logger().warn(f'not recording {topic} ({type_name}): {exc}')
                self._subs[topic] = None
                continue
            self.types[topic] = type_name
            self._subs[topic] = self.node.create_subscription(
                cls, topic, self._callback(topic, type_name), subscription_qos(profiles),
                raw=True, event_callbacks=qos.quiet_subscription())

    def _sweep(self) -> None:
        """Close the subscriptions of topics that no publisher offers any more."""
        for topic, sub in list(self._subs.items()):
            if sub is not None and topic not in self._dropped and \
                    self.node.count_publishers(topic) == 0:
                self.node.destroy_subscription(sub)
                del self._subs[topic]
                self.types.pop(topic, None)
        forget_destroyed(self.node)

    def subscriptions(self) -> int:
        """Return how many subscriptions are open (the graph's topics with publishers)."""
        return sum(sub is not None for sub in self._subs.values())

    def _callback(self, topic: str, type_name: str):
        def store(data: bytes) -> None:
            t = time.time_ns()
            if self.active and self.recorder is not None:
                self.recorder.write(topic, data, t)
            if self.on_message is not None:
                self.on_message(topic, type_name, data, t)
        return store


# ---------------------------------------------------------------------- reading back
def read_raw(path, topics: Optional[Iterable[str]] = None):
    """Yield ``(topic, schema name, data, log_time_ns)`` of an MCAP file in log-time order."""
    with open(path, 'rb') as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(
                topics=list(topics) if topics is not None else None, log_time_order=True):
            yield channel.topic, schema.name if schema else '', message.data, message.log_time


def sequence_from_mcap(path, namespace: str = 'mcis', fps: Optional[float] = None
                       ) -> MotionSequence:
    """
    Return the real characters' motion in a recording as a ``MotionSequence``.

    Frame ``f`` is the joint state stamped ``t0 + f / fps`` (``t0``: the first stamp; ``fps``
    from the median stamp step unless given). Each frame is a clip of its own, so ``active``
    says exactly which characters streamed then (joins, leaves, restarts); inactive frames
    hold the nearest streamed pose. Raises ValueError without joint states.
    """
    ns = '/' + namespace.strip('/')
    rx = re.compile(rf'^{re.escape(ns)}/characters/([^/]+)/(joint_states|robot_description)$')
    states: Dict[str, List[Tuple[int, np.ndarray]]] = {}
    urdf: Dict[str, str] = {}
    for topic, _, data, _ in read_raw(path):
        m = rx.match(topic)
        if not m:
            continue
        cid, leaf = m.groups()
        if leaf == 'robot_description':
            urdf[cid] = deserialize_message(data, String).data
            continue
        msg = deserialize_message(data, JointState)
        names = joint_state_names(f'{cid}/')
        index = {n: i for i, n in enumerate(msg.name)}
        if any(n not in index for n in names):
            continue
        pos = np.asarray(msg.position, dtype=np.float64)
        states.setdefault(cid, []).append(
            (conv.time_ns(msg.header.stamp), pos[[index[n] for n in names]]))
    if not states:
        raise ValueError(f'{path}: no joint states under {ns}/characters/')
    stamps = np.array(sorted({s for rows in states.values() for s, _ in rows}), dtype=np.int64)
    if fps is None:
        steps = np.diff(stamps)
        steps = steps[steps > 0]
        fps = 1e9 / float(np.median(steps)) if len(steps) else 30.0
    t0 = int(stamps[0])
    ids = sorted(states, key=lambda c: (len(c), c))
    frames = {c: np.rint((np.array([s for s, _ in states[c]]) - t0) * fps / 1e9).astype(int)
              for c in ids}
    num_frames = int(max(f.max() for f in frames.values())) + 1
    positions = np.zeros((len(ids), num_frames, NUM_JOINTS, 3), dtype=np.float32)
    active = np.zeros((num_frames, len(ids)), dtype=bool)
    offsets = []
    for i, cid in enumerate(ids):
        try:
            skeleton = skeleton_from_urdf(urdf[cid], f'{cid}/')
        except (KeyError, ValueError):
            skeleton = Skeleton(default_offsets_m(), name=cid)
        offsets.append(skeleton.offsets_m)
        values = np.stack([v for _, v in states[cid]])          # (F, 69)
        joints = conv.joint_positions(skeleton, values)         # (F, 22, 3), motion frame
        positions[i, frames[cid]] = joints
        active[frames[cid], i] = True
        seen = np.flatnonzero(active[:, i])
        # Hold the nearest streamed pose where the character did not stream.
        every = np.arange(num_frames)
        after = seen[np.clip(np.searchsorted(seen, every), 0, len(seen) - 1)]
        before = seen[np.clip(np.searchsorted(seen, every, side='right') - 1, 0, len(seen) - 1)]
        pick = np.where(np.abs(before - every) <= np.abs(after - every), before, after)
        positions[i] = positions[i, pick]
    return MotionSequence(
        positions=positions, fps=float(fps), character_ids=ids,
        skeleton_offsets=np.stack(offsets), clip_starts=np.arange(num_frames),
        active=active, meta={'source': 'mcis scene', 'recording': Path(path).name,
                             'namespace': ns})
