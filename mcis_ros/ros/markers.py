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
them (:func:`joint_positions_batch`) and one REP-103 conversion for all points.
"""

from dataclasses import dataclass, field
import math
from typing import Dict, List, Mapping, Optional, Sequence, Set, Tuple

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point
from mcis_ros.core.config import VisualizerConfig
from mcis_ros.core.motion.frames import to_rep103
from mcis_ros.core.motion.skeleton import NUM_JOINTS, PARENTS
from mcis_ros.core.motion.urdf import joint_positions_to_pose, NUM_JOINT_STATES
from mcis_ros.ros import conversions as conv
from mcis_ros.viz import marker_layout as layout
import numpy as np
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
    off = np.asarray(offsets_m, dtype=np.float64)
    root, local = joint_positions_to_pose(values)          # (N, 3), (N, 22, 3, 3)
    glob = np.empty_like(local)
    pos = np.empty(local.shape[:-1])                      # (N, 22, 3)
    glob[:, 0] = local[:, 0]
    pos[:, 0] = root
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        glob[:, j] = glob[:, p] @ local[:, j]
        pos[:, j] = pos[:, p] + np.einsum('nab,nb->na', glob[:, p], off[:, j])
    return pos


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


def _rgba(rgb: Sequence[float], a: float) -> ColorRGBA:
    return ColorRGBA(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(a))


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


class MarkerBuilder:
    """
    Build the visualizer's MarkerArrays, deleting what an earlier array drew and is gone.

    The first array starts with a DELETEALL (ns ``''``: everything of this display), so that
    RViz drops markers of an earlier run; after that a marker that is not drawn any more
    (a character left, a cluster dissolved, labels switched off) gets a DELETE. Markers
    carry ``lifetime_s`` (0: forever), so that RViz also drops them when the node is gone.
    """

    def __init__(self, lifetime_s: float = 0.0):
        self.frame_id = 'world'
        self.lifetime_s = float(lifetime_s)
        self._drawn: Set[Key] = set()
        self._started = False

    def _marker(self, ns: str, mid: int, mtype: int, stamp, scale: Tuple[float, ...],
                rgba: ColorRGBA) -> Marker:
        m = Marker()
        m.header.frame_id = self.frame_id
        m.header.stamp = stamp
        m.ns = ns
        m.id = int(mid)
        m.type = mtype
        m.action = Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x, m.scale.y, m.scale.z = (float(s) for s in scale)
        m.color = rgba
        if self.lifetime_s > 0:
            ns_ = int(round(self.lifetime_s * 1e9))
            m.lifetime = Duration(sec=ns_ // 1_000_000_000, nanosec=ns_ % 1_000_000_000)
        return m

    def build(self, view: SceneView, cfg: VisualizerConfig, stamp_ns: int) -> MarkerArray:
        """Return the MarkerArray of ``view`` (deletions first, then what is drawn)."""
        stamp = conv.time_msg(stamp_ns)
        self.frame_id = cfg.frame_id
        n = len(view.ids)
        keep = [i for i in range(n) if not (view.virtual[i] and cfg.virtual == 'hide')]
        ids = [view.ids[i] for i in keep]
        virtual = [bool(view.virtual[i]) for i in keep]
        joints = np.asarray(view.joints_m, dtype=np.float64).reshape(n, NUM_JOINTS, 3)[keep]
        pts = to_rep103(joints)                                   # (K, 22, 3) REP-103
        colour_of = colour_indices(view)
        ghost = [v and cfg.virtual == 'ghost' for v in virtual]
        ghost_rgba = _rgba(layout.GHOST_RGB, layout.GHOST_ALPHA)
        rgba = [ghost_rgba if g else _rgba(layout.group_rgb(colour_of[c]), 1.0)
                for c, g in zip(ids, ghost)]
        markers: List[Marker] = []
        # One Point per joint, shared by the joints marker and the bone ends (a LINE_LIST may
        # hold the same Point twice): 22 Point objects per character instead of 64.
        joint_list = _points(pts.reshape(-1, 3))                  # K * 22
        bone_joints = layout.BONE_POINT_JOINTS.tolist()
        nj = layout.NUM_JOINT_POINTS
        for k, cid in enumerate(ids):
            slot = view.slots[cid]
            ns_bones, ns_joints = layout.character_namespaces(virtual[k])
            tag = layout.make_tag(cid, view.partners.get(cid))
            bones = self._marker(ns_bones, slot, Marker.LINE_LIST, stamp,
                                 (layout.BONE_WIDTH_M, 0.0, 0.0), rgba[k])
            own = joint_list[k * nj:(k + 1) * nj]
            bones.points = [own[j] for j in bone_joints]
            bones.text = tag
            d = layout.JOINT_DIAMETER_M
            sph = self._marker(ns_joints, slot, Marker.SPHERE_LIST, stamp, (d, d, d), rgba[k])
            sph.points = own
            sph.text = tag
            markers += [bones, sph]
            if cfg.labels:
                label = self._marker(layout.NS_LABELS, slot, Marker.TEXT_VIEW_FACING, stamp,
                                     (0.0, 0.0, layout.LABEL_HEIGHT_M), rgba[k])
                head = pts[k, layout.HEAD]
                label.pose.position = Point(x=float(head[0]), y=float(head[1]),
                                            z=float(head[2] + layout.LABEL_LIFT_M))
                label.text = cid
                markers.append(label)
        index = {c: k for k, c in enumerate(ids)}
        if cfg.partner_lines:
            line = self._partner_lines(ids, index, view, pts, rgba, stamp)
            if line is not None:
                markers.append(line)
        if cfg.cluster_outlines:
            markers += self._cluster_outlines(index, view, pts, stamp)
        return self._with_deletions(markers, stamp)

    def _partner_lines(self, ids, index, view, pts, rgba, stamp) -> Optional[Marker]:
        seg, colours = [], []
        for cid in ids:
            partner = view.partners.get(cid)
            if partner in index and view.slots[cid] < view.slots[partner]:
                a, b = index[cid], index[partner]
                seg += [pts[a, layout.PELVIS_JOINT], pts[b, layout.PELVIS_JOINT]]
                colours += [rgba[a], rgba[b]]
        if not seg:
            return None
        m = self._marker(layout.NS_PARTNERS, layout.PARTNERS_ID, Marker.LINE_LIST, stamp,
                         (layout.PARTNER_WIDTH_M, 0.0, 0.0), _rgba((1.0, 1.0, 1.0), 0.8))
        m.points = _points(np.array(seg))
        m.colors = colours
        return m

    def _cluster_outlines(self, index, view, pts, stamp) -> List[Marker]:
        out = []
        angles = np.linspace(0.0, 2.0 * math.pi, layout.CLUSTER_SEGMENTS + 1)
        ring = np.stack([np.cos(angles), np.sin(angles)], axis=-1)   # (S + 1, 2), closed
        for cluster_id, members in sorted(view.clusters.items()):
            present = [index[c] for c in members if c in index]
            if not present:
                continue
            xy = pts[present, layout.PELVIS_JOINT, :2]                       # (m, 2) REP-103
            centre = xy.mean(axis=0)
            radius = max(float(np.max(np.linalg.norm(xy - centre, axis=-1)))
                         + layout.CLUSTER_MARGIN_M, layout.CLUSTER_MIN_RADIUS_M)
            circle = np.concatenate([centre + radius * ring,
                                     np.full((len(ring), 1), layout.FLOOR_LIFT_M)], axis=-1)
            m = self._marker(layout.NS_CLUSTERS, int(cluster_id), Marker.LINE_STRIP, stamp,
                             (layout.CLUSTER_WIDTH_M, 0.0, 0.0),
                             _rgba(layout.CLUSTER_RGBA[:3], layout.CLUSTER_RGBA[3]))
            m.points = _points(circle)
            m.text = ' '.join(members)
            out.append(m)
        return out

    def _with_deletions(self, markers: List[Marker], stamp) -> MarkerArray:
        drawn = {(m.ns, m.id) for m in markers}
        head: List[Marker] = []
        if not self._started:
            head.append(self.delete_all_marker(stamp))
            self._started = True
        for ns, mid in sorted(self._drawn - drawn):
            m = Marker()
            m.header.frame_id = self.frame_id
            m.header.stamp = stamp
            m.ns, m.id, m.action = ns, int(mid), Marker.DELETE
            head.append(m)
        self._drawn = drawn
        return MarkerArray(markers=head + markers)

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
