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
numpy <-> messages of the visualizer: its inputs as arrays, its MarkerArray out.

The marker counterpart of ``conversions.py``, kept apart from it. The layout (namespaces, ids,
point order, colours) is ``mcis_ros.viz.marker_layout``; positions arrive in the motion frame
(Y up) and go to REP-103 through ``core.motion.frames.to_rep103``, the one place of that
conversion. Everything is vectorised over characters: one forward-kinematics pass for all of
them (:func:`joint_positions_batch`, the core's ``kinematics.forward_kinematics_batch``) and one
REP-103 conversion for all points.
"""

from dataclasses import dataclass, field
import math
from typing import Dict, List, Mapping, NamedTuple, Optional, Sequence, Set, Tuple

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point
from mcis_ros.core.config import VisualizerConfig
from mcis_ros.core.motion.frames import to_rep103
from mcis_ros.core.motion.kinematics import forward_kinematics_batch
from mcis_ros.core.motion.skeleton import NUM_JOINTS
from mcis_ros.core.motion.urdf import joint_positions_to_pose, NUM_JOINT_STATES
from mcis_ros.ros import conversions as conv
from mcis_ros.ros.cdr import CdrWriter, ChunkCache, encoded_string, fields as cdr_fields
from mcis_ros.viz import marker_layout as layout
import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

Key = Tuple[str, int]


# --- inputs ---------------------------------------------------------------------------------

def joint_state_values(msg: JointState, names: Sequence[str]) -> np.ndarray:
    """
    Return the (69,) joint values of a JointState in the order of ``names``.

    A message in exactly that order (as synthesis publishes it) is taken as it is; another
    order is permuted by name. Raises ValueError on a wrong count, missing names or values
    that are not finite.
    """
    values = np.asarray(msg.position, dtype=np.float64)
    if values.shape != (NUM_JOINT_STATES,):
        raise ValueError(f'need {NUM_JOINT_STATES} joint positions, got {values.size}')
    got = list(msg.name)
    if got != list(names):
        if len(got) != values.size or set(got) != set(names):
            raise ValueError('joint names do not match the character')
        index = {n: i for i, n in enumerate(got)}
        values = values[[index[n] for n in names]]
    if not np.all(np.isfinite(values)):
        raise ValueError('joint positions must be finite')
    return values


@dataclass(frozen=True)
class Track:
    """A JointTrajectory as arrays: played from ``start_ns`` by its points' times."""

    start_ns: int
    times_ns: np.ndarray   # (F,) time_from_start of each point, increasing
    values: np.ndarray     # (F, 69)

    def sample(self, now_ns: int) -> np.ndarray:
        """Return the joint values due at ``now_ns`` (held at either end)."""
        i = int(np.searchsorted(self.times_ns, now_ns - self.start_ns, side='right')) - 1
        return self.values[min(max(i, 0), len(self.values) - 1)]


def trajectory_track(msg: JointTrajectory, names: Sequence[str]) -> Track:
    """Return a :class:`Track` of a JointTrajectory; raises ValueError if it is malformed."""
    if list(msg.joint_names) != list(names):
        raise ValueError('trajectory joint names do not match the character')
    if not msg.points:
        raise ValueError('trajectory has no points')
    if any(len(p.positions) != NUM_JOINT_STATES for p in msg.points):
        raise ValueError(f'every trajectory point needs {NUM_JOINT_STATES} positions')
    values = conv.trajectory_values(msg)
    times = np.array([conv.time_ns(p.time_from_start) for p in msg.points], dtype=np.int64)
    if not np.all(np.isfinite(values)) or np.any(np.diff(times) < 0):
        raise ValueError('trajectory values must be finite and its times increasing')
    return Track(conv.time_ns(msg.header.stamp), times, values)


def joint_positions_batch(offsets_m: np.ndarray, values: np.ndarray) -> np.ndarray:
    """
    Return joint positions (N, 22, 3) in the MOTION frame for N characters at once.

    ``offsets_m`` (N, 22, 3) are the characters' rest offsets, ``values`` (N, 69) their joint
    values; the same as ``conversions.joint_positions`` per character, vectorised over N.
    """
    root, local = joint_positions_to_pose(values)          # (N, 3), (N, 22, 3, 3)
    return forward_kinematics_batch(offsets_m, root, local)


# --- markers --------------------------------------------------------------------------------

@dataclass(frozen=True)
class SceneView:
    """What one MarkerArray shows; positions in the motion frame (Y up)."""

    ids: Sequence[str]                     # drawn characters (N,)
    joints_m: np.ndarray                   # (N, 22, 3)
    virtual: Sequence[bool]                # (N,)
    slots: Mapping[str, int]               # marker id of every known character (>= ids)
    partners: Mapping[str, str] = field(default_factory=dict)
    clusters: Mapping[int, Sequence[str]] = field(default_factory=dict)


def _points(xyz: np.ndarray) -> List[Point]:
    """Return geometry_msgs/Point messages of an (M, 3) array."""
    return [Point(x=x, y=y, z=z) for x, y, z in np.asarray(xyz, dtype=np.float64).tolist()]


def colour_indices(view: SceneView) -> Dict[str, int]:
    """Return each drawn character's colour index: the lowest slot of its group."""
    out = {}
    for cid in view.ids:
        mates = [cid]
        partner = view.partners.get(cid)
        if partner is not None and partner in view.slots:
            mates.append(partner)
        out[cid] = min(view.slots[c] for c in mates)
    return out


@dataclass
class _Geometry:
    """The numbers of one MarkerArray, computed before any message object (REP-103)."""

    ids: List[str]
    virtual: List[bool]
    pts: np.ndarray                       # (K, 22, 3) joints
    labels: np.ndarray                    # (K, 3) label positions
    partner_pairs: List[Tuple[int, int]]  # drawn partners (index pairs, lower slot first)
    segments: np.ndarray                  # (2 P, 3) partner line ends
    circles: List[Tuple[int, Sequence[str], np.ndarray]]  # (cluster id, members, (S + 1, 3))


def _geometry(view: SceneView, cfg: VisualizerConfig) -> _Geometry:
    n = len(view.ids)
    keep = [i for i in range(n) if not (view.virtual[i] and cfg.virtual == 'hide')]
    ids = [view.ids[i] for i in keep]
    joints = np.asarray(view.joints_m, dtype=np.float64).reshape(n, NUM_JOINTS, 3)[keep]
    pts = to_rep103(joints)                                       # (K, 22, 3) REP-103
    labels = pts[:, layout.HEAD] + np.array([0.0, 0.0, layout.LABEL_LIFT_M])
    index = {c: k for k, c in enumerate(ids)}
    pairs = []
    for cid in ids:
        partner = view.partners.get(cid)
        if partner in index and view.slots[cid] < view.slots[partner]:
            pairs.append((index[cid], index[partner]))
    ends = [x for pair in pairs for x in pair]
    segments = pts[ends, layout.PELVIS_JOINT] if ends else np.zeros((0, 3))
    angles = np.linspace(0.0, 2.0 * math.pi, layout.CLUSTER_SEGMENTS + 1)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=-1)       # (S + 1, 2), closed
    circles = []
    for cluster_id, members in sorted(view.clusters.items()):
        present = [index[c] for c in members if c in index]
        if not present:
            continue
        xy = pts[present, layout.PELVIS_JOINT, :2]                   # (m, 2) REP-103
        centre = xy.mean(axis=0)
        radius = max(float(np.max(np.linalg.norm(xy - centre, axis=-1)))
                     + layout.CLUSTER_MARGIN_M, layout.CLUSTER_MIN_RADIUS_M)
        circle = np.concatenate([centre + radius * ring,
                                 np.full((len(ring), 1), layout.FLOOR_LIFT_M)], axis=-1)
        circles.append((int(cluster_id), members, circle))
    return _Geometry(ids, [bool(view.virtual[i]) for i in keep], pts, labels, pairs,
                     segments, circles)


class _Spec(NamedTuple):
    """One marker as the builder sets it; every other field keeps Marker's default."""

    action: int
    ns: str
    mid: int
    mtype: int = 0
    scale: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgba: Tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    position: Optional[Tuple[float, float, float]] = None
    points: Optional[np.ndarray] = None            # (M, 3) float64
    colors: Optional[np.ndarray] = None            # (M, 4) RGBA
    text: str = ''


_DEFAULT = Marker()
_VARYING = ('header', 'pose', 'lifetime', 'points', 'colors')  # written on every update
_NO_POINTS, _NO_COLOURS = np.zeros((0, 3)), np.zeros((0, 4))
# Constant runs are kept for the updates of this many messages at least (one update of 64
# characters uses about 800, 4 per marker; partner tags and group colours change with every
# re-grouping, and ids come and go): cdr.ChunkCache.
_CACHE_GENERATION = 30


def _plan() -> List[Tuple[str, object]]:
    """Return Marker's fields as runs: ('var', name) or ('const', [(name, type), ...])."""
    out: List[Tuple[str, object]] = []
    for name, type_name in cdr_fields(Marker):
        if name in _VARYING:
            out.append(('var', name))
        elif out and out[-1][0] == 'const':
            out[-1][1].append((name, type_name))
        else:
            out.append(('const', [(name, type_name)]))
    return out


_PLAN = _plan()


def _rest_pose(w: CdrWriter) -> None:
    w.pack('7d', 8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


def _write_const(w: CdrWriter, entries, s: '_Spec') -> None:
    """Write the fields of a spec that do not change between updates (one run of them)."""
    for name, type_name in entries:
        if name == 'ns':
            w.string(s.ns)
        elif name in ('id', 'type', 'action'):
            w.pack('i', 4, {'id': s.mid, 'type': s.mtype if s.action == Marker.ADD else 0,
                            'action': s.action}[name])
        elif name == 'scale':
            w.pack('3d', 8, *s.scale)
        elif name == 'color':
            w.pack('4f', 4, *s.rgba)
        elif name == 'text':
            w.string(s.text)
        else:
            w.value(type_name, getattr(_DEFAULT, name))


class MarkerBuilder:
    """
    Build the visualizer's MarkerArrays, deleting what an earlier array drew and is gone.

    The first array starts with a DELETEALL (ns ``''``: everything of this display), so that
    RViz drops markers of an earlier run; after that a marker that is not drawn any more
    (a character left, a cluster dissolved, labels switched off) gets a DELETE. Markers
    carry ``lifetime_s`` (0: forever), so that RViz also drops them when the node is gone.

    :meth:`build` returns a MarkerArray; :meth:`serialize` the same array as CDR bytes,
    written with numpy (``mcis_ros.ros.cdr``) instead of some 200 Marker and 5000 Point
    objects that rclpy then converts one by one (``mcis bench messages``: about a tenth of
    the time at 64 characters). The bytes are checked against rclpy's own serialization
    (deserialized, field by field) until an array with points and per-point colours has
    passed; where a check fails the builder says why in ``fallback`` and stays plain.
    """

    def __init__(self, lifetime_s: float = 0.0):
        self.frame_id = 'world'
        self.lifetime_s = float(lifetime_s)
        self._drawn: Set[Key] = set()
        self._started = False
        self._checked = False
        self._cache = ChunkCache(_CACHE_GENERATION)
        self.fallback: Optional[str] = None  # why serialize() stays plain, once it must

    def build(self, view: SceneView, cfg: VisualizerConfig, stamp_ns: int) -> MarkerArray:
        """Return the MarkerArray of ``view`` (deletions first, then what is drawn)."""
        self.frame_id = cfg.frame_id
        return self._plain(self._update(view, cfg), stamp_ns)

    def serialize(self, view: SceneView, cfg: VisualizerConfig, stamp_ns: int):
        """Return :meth:`build`'s array as CDR bytes (a MarkerArray on the fallback)."""
        self.frame_id = cfg.frame_id
        specs = self._update(view, cfg)
        if self.fallback is not None:
            return self._plain(specs, stamp_ns)
        data = self._cdr(specs, stamp_ns)
        if not self._checked:
            plain = self._plain(specs, stamp_ns)
            try:
                same = deserialize_message(data, MarkerArray) == deserialize_message(
                    serialize_message(plain), MarkerArray)  # float32 colours as sent
            except Exception as exc:  # noqa: B902 - any failure to read back is a refusal
                same, why = False, f'{type(exc).__name__}: {exc}'
            else:
                why = 'the CDR writer disagrees with rclpy on a MarkerArray'
            if not same:
                self.fallback = why
                return plain
            self._checked = any(s.points is not None for s in specs) and \
                any(s.colors is not None for s in specs)
        return data

    # ------------------------------------------------------------------ what is drawn
    def _update(self, view: SceneView, cfg: VisualizerConfig) -> List[_Spec]:
        """Return the specs of this update (deletions first) and remember what is drawn."""
        drawn = self._specs(_geometry(view, cfg), view, cfg)
        keys = {(s.ns, s.mid) for s in drawn}
        head: List[_Spec] = []
        if not self._started:
            head.append(_Spec(Marker.DELETEALL, '', 0))
            self._started = True
        head += [_Spec(Marker.DELETE, ns, mid) for ns, mid in sorted(self._drawn - keys)]
        self._drawn = keys
        return head + drawn

    def _specs(self, g: _Geometry, view: SceneView, cfg: VisualizerConfig) -> List[_Spec]:
        colour_of = colour_indices(view)
        rgba = [(*layout.GHOST_RGB, layout.GHOST_ALPHA) if v and cfg.virtual == 'ghost'
                else (*layout.group_rgb(colour_of[c]), 1.0) for c, v in zip(g.ids, g.virtual)]
        rgba = [tuple(float(x) for x in c) for c in rgba]
        out: List[_Spec] = []
        bone_joints = layout.BONE_POINT_JOINTS
        d = float(layout.JOINT_DIAMETER_M)
        for k, cid in enumerate(g.ids):
            slot = int(view.slots[cid])
            ns_bones, ns_joints = layout.character_namespaces(g.virtual[k])
            tag = layout.make_tag(cid, view.partners.get(cid))
            out.append(_Spec(Marker.ADD, ns_bones, slot, Marker.LINE_LIST,
                             (float(layout.BONE_WIDTH_M), 0.0, 0.0), rgba[k],
                             points=g.pts[k, bone_joints], text=tag))
            out.append(_Spec(Marker.ADD, ns_joints, slot, Marker.SPHERE_LIST, (d, d, d),
                             rgba[k], points=g.pts[k], text=tag))
            if cfg.labels:
                out.append(_Spec(Marker.ADD, layout.NS_LABELS, slot, Marker.TEXT_VIEW_FACING,
                                 (0.0, 0.0, float(layout.LABEL_HEIGHT_M)), rgba[k],
                                 position=tuple(float(x) for x in g.labels[k]), text=cid))
        if cfg.partner_lines and g.partner_pairs:
            colours = np.array([rgba[i] for pair in g.partner_pairs for i in pair])
            out.append(_Spec(Marker.ADD, layout.NS_PARTNERS, layout.PARTNERS_ID,
                             Marker.LINE_LIST, (float(layout.PARTNER_WIDTH_M), 0.0, 0.0),
                             (1.0, 1.0, 1.0, 0.8), points=g.segments, colors=colours))
        if cfg.cluster_outlines:
            cluster_rgba = tuple(float(x) for x in layout.CLUSTER_RGBA)
            for cluster_id, members, circle in g.circles:
                out.append(_Spec(Marker.ADD, layout.NS_CLUSTERS, cluster_id, Marker.LINE_STRIP,
                                 (float(layout.CLUSTER_WIDTH_M), 0.0, 0.0), cluster_rgba,
                                 points=circle, text=' '.join(members)))
        return out

    # ------------------------------------------------------------------ messages
    def _lifetime(self) -> Tuple[int, int]:
        if self.lifetime_s <= 0:
            return 0, 0
        ns_ = int(round(self.lifetime_s * 1e9))
        return ns_ // 1_000_000_000, ns_ % 1_000_000_000

    def _plain(self, specs: Sequence[_Spec], stamp_ns: int) -> MarkerArray:
        stamp = conv.time_msg(stamp_ns)
        sec, nsec = self._lifetime()
        out = []
        for s in specs:
            m = Marker()
            m.header.frame_id = self.frame_id
            m.header.stamp = stamp
            m.ns, m.id, m.action = s.ns, int(s.mid), s.action
            if s.action == Marker.ADD:
                m.type = s.mtype
                m.pose.orientation.w = 1.0
                m.scale.x, m.scale.y, m.scale.z = s.scale
                m.color = ColorRGBA(r=s.rgba[0], g=s.rgba[1], b=s.rgba[2], a=s.rgba[3])
                if sec or nsec:
                    m.lifetime = Duration(sec=sec, nanosec=nsec)
                if s.position is not None:
                    m.pose.position = Point(x=s.position[0], y=s.position[1],
                                            z=s.position[2])
                if s.points is not None:
                    m.points = _points(s.points)
                if s.colors is not None:
                    m.colors = [ColorRGBA(r=c[0], g=c[1], b=c[2], a=c[3])
                                for c in np.asarray(s.colors, np.float64).tolist()]
                m.text = s.text
            out.append(m)
        return MarkerArray(markers=out)

    def _cdr(self, specs: Sequence[_Spec], stamp_ns: int) -> bytes:
        w = CdrWriter()
        w.uint32(len(specs))
        sec, nsec = divmod(int(stamp_ns), conv.NS_PER_S)
        life = self._lifetime()
        frame = encoded_string(self.frame_id)
        self._cache.tick()
        for s in specs:
            add = s.action == Marker.ADD
            const = (s.action, s.ns, s.mid, s.mtype, s.scale, s.rgba, s.text)
            for index, (kind, entries) in enumerate(_PLAN):
                if kind == 'const':
                    w.chunk((index, const), self._cache, _write_const, entries, s)
                elif entries == 'header':  # std_msgs/Header: stamp (int32, uint32), frame_id
                    w.pack('iI', 4, sec, nsec)
                    w.buf += frame   # a string right after 4-aligned ints: no padding
                elif entries == 'pose':    # position, orientation (x, y, z, w)
                    if s.position is None:
                        w.chunk('pose', self._cache, _rest_pose)
                    else:
                        w.pack('7d', 8, *s.position, 0.0, 0.0, 0.0, 1.0)
                elif entries == 'lifetime':
                    w.pack('iI', 4, *(life if add else (0, 0)))
                elif entries == 'points':
                    w.structs(s.points if s.points is not None else _NO_POINTS, '<f8', 8)
                else:  # colors
                    w.structs(s.colors if s.colors is not None else _NO_COLOURS, '<f4', 4)
        return w.data()

    def delete_all_marker(self, stamp=None) -> Marker:
        """Return a DELETEALL marker (ns ``''``: every namespace of the display)."""
        m = Marker()
        m.header.frame_id = self.frame_id
        if stamp is not None:
            m.header.stamp = stamp
        m.action = Marker.DELETEALL
        return m

    def clear(self, stamp_ns: int) -> MarkerArray:
        """Return an array deleting everything drawn; the next build starts afresh."""
        self._drawn = set()
        self._started = True
        return MarkerArray(markers=[self.delete_all_marker(conv.time_msg(stamp_ns))])
