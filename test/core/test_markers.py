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

"""Marker building of the visualizer (pure: no node, no DDS), its layout and RViz view."""

from pathlib import Path

from mcis_ros.core.config import VisualizerConfig
from mcis_ros.core.motion.skeleton import default_offsets_m, JOINT_INDEX, Skeleton
from mcis_ros.core.motion.urdf import joint_state_names, NUM_JOINT_STATES, \
    pose_to_joint_positions
from mcis_ros.ros import conversions as conv
from mcis_ros.ros.markers import (joint_positions_batch, joint_state_values, MarkerBuilder,
                                  SceneView, trajectory_track)
from mcis_ros.viz import marker_layout as layout
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from visualization_msgs.msg import Marker, MarkerArray

SKELETON = Skeleton(default_offsets_m())
PELVIS_HEIGHT_M = 0.95


def _standing(x_m: float, z_m: float) -> np.ndarray:
    """Return joint positions (22, 3), motion frame, of a rest pose with its pelvis at x, z."""
    values = pose_to_joint_positions(SKELETON, np.array([x_m, PELVIS_HEIGHT_M, z_m]),
                                     np.broadcast_to(np.eye(3), (22, 3, 3)))
    return joint_positions_batch(SKELETON.offsets_m[None], values[None])[0]


def _scene(virtual_mode='ghost', drop=(), **cfg) -> tuple:
    """Return (view, config) of c0+c1 (partners), c2 + virtual v0 (partners), one cluster."""
    ids = [c for c in ('c0', 'c1', 'c2', 'v0') if c not in drop]
    where = {'c0': (0.0, 0.0), 'c1': (0.0, 1.2), 'c2': (2.0, 0.0), 'v0': (2.0, 1.2)}
    view = SceneView(
        ids=ids, joints_m=np.stack([_standing(*where[c]) for c in ids]),
        virtual=[c.startswith('v') for c in ids],
        slots={'c0': 0, 'c1': 1, 'c2': 2, 'v0': 3},
        partners={'c0': 'c1', 'c1': 'c0', 'c2': 'v0', 'v0': 'c2'},
        clusters={7: ('c0', 'c1', 'c2', 'v0')})
    return view, VisualizerConfig(virtual=virtual_mode, **cfg)


def _by_key(array) -> dict:
    return {(m.ns, m.id): m for m in array.markers if m.action == Marker.ADD}


def _rgba(m: Marker) -> tuple:
    return tuple(round(v, 4) for v in (m.color.r, m.color.g, m.color.b, m.color.a))


def _xyz(points) -> np.ndarray:
    return np.array([(p.x, p.y, p.z) for p in points])


def test_batched_forward_kinematics_matches_per_character_fk():
    rng = np.random.default_rng(3)
    offsets = default_offsets_m()[None] * rng.uniform(0.8, 1.2, (5, 1, 1))
    values = rng.normal(0.0, 0.4, (5, NUM_JOINT_STATES))
    got = joint_positions_batch(offsets, values)
    for i in range(5):
        want = conv.joint_positions(Skeleton(offsets[i]), values[i])
        np.testing.assert_allclose(got[i], want, atol=1e-12)


def test_rep103_axes_motion_forward_is_ros_x():
    view = SceneView(['a'], _standing(0.0, 1.0)[None], [False], {'a': 0})
    markers = _by_key(MarkerBuilder().build(view, VisualizerConfig(), 0))
    joints = _xyz(markers[('joints', 0)].points)
    # A character standing at motion-frame z = 1 (forward) stands at ROS x = 1, y = 0.
    np.testing.assert_allclose(joints[0], [1.0, 0.0, PELVIS_HEIGHT_M], atol=1e-9)
    # Its left hip (motion +x, the character's left) is at ROS +y; up is ROS +z.
    assert joints[JOINT_INDEX['left_hip'], 1] > 0.05
    assert joints[JOINT_INDEX['head'], 2] > PELVIS_HEIGHT_M + 0.4
    assert markers[('joints', 0)].header.frame_id == 'world'


def test_point_counts_types_and_tags():
    view, cfg = _scene()
    array = MarkerBuilder().build(view, cfg, 1_500_000_000)
    m = _by_key(array)
    assert array.markers[0].action == Marker.DELETEALL and array.markers[0].ns == ''
    for slot, cid, ns_b, ns_j in ((0, 'c0', 'bones', 'joints'), (1, 'c1', 'bones', 'joints'),
                                  (2, 'c2', 'bones', 'joints'),
                                  (3, 'v0', 'virtual_bones', 'virtual_joints')):
        bones, joints, label = m[(ns_b, slot)], m[(ns_j, slot)], m[('labels', slot)]
        assert bones.type == Marker.LINE_LIST and len(bones.points) == 42
        assert joints.type == Marker.SPHERE_LIST and len(joints.points) == 22
        assert label.type == Marker.TEXT_VIEW_FACING and label.text == cid
        assert layout.parse_tag(bones.text)[0] == cid == layout.parse_tag(joints.text)[0]
        pts = _xyz(joints.points)
        np.testing.assert_allclose(layout.joints_from_bone_points(_xyz(bones.points)), pts)
        assert label.pose.position.z == pytest.approx(pts[layout.HEAD, 2] + layout.LABEL_LIFT_M)
        assert bones.header.stamp.sec == 1 and bones.header.stamp.nanosec == 500_000_000
        assert bones.pose.orientation.w == 1.0
    assert layout.parse_tag(m[('bones', 0)].text) == ('c0', 'c1')
    assert layout.parse_tag(m[('virtual_bones', 3)].text) == ('v0', 'c2')
    partners = m[('partners', 0)]
    assert partners.type == Marker.LINE_LIST and len(partners.points) == 4    # two pairs
    np.testing.assert_allclose(_xyz(partners.points)[:2], [[0.0, 0.0, PELVIS_HEIGHT_M],
                                                           [1.2, 0.0, PELVIS_HEIGHT_M]])
    circle = m[('clusters', 7)]
    pts = _xyz(circle.points)
    assert circle.type == Marker.LINE_STRIP and len(pts) == layout.CLUSTER_SEGMENTS + 1
    np.testing.assert_allclose(pts[0], pts[-1])                                # closed
    np.testing.assert_allclose(pts[:, 2], layout.FLOOR_LIFT_M)                 # on the floor
    centre = pts[:-1, :2].mean(axis=0)
    np.testing.assert_allclose(centre, [0.6, 1.0], atol=1e-9)
    radius = np.linalg.norm(pts[:, :2] - centre, axis=-1)
    assert np.all(radius > np.hypot(0.6, 1.0))                         # encloses the members
    assert circle.text == 'c0 c1 c2 v0'
    assert len(m) == 4 * 3 + 2


def test_colours_partners_share_groups_differ_virtual_ghosted():
    view, cfg = _scene()
    m = _by_key(MarkerBuilder().build(view, cfg, 0))
    c0, c1, c2 = (_rgba(m[('bones', s)]) for s in (0, 1, 2))
    assert c0 == c1 == _rgba(m[('joints', 1)]) == _rgba(m[('labels', 0)])
    assert c0 != c2
    assert c0 == tuple(round(v, 4) for v in layout.group_rgb(0) + (1.0,))
    assert c2 == tuple(round(v, 4) for v in layout.group_rgb(2) + (1.0,))
    ghost = _rgba(m[('virtual_bones', 3)])
    assert ghost == (0.5, 0.5, 0.5, 0.25) == _rgba(m[('virtual_joints', 3)])
    # 'show': the virtual character takes its group's colour; 'hide': it is not drawn.
    shown = _by_key(MarkerBuilder().build(*_scene('show'), 0))
    assert _rgba(shown[('virtual_bones', 3)]) == c2
    hidden = _by_key(MarkerBuilder().build(*_scene('hide'), 0))
    assert not [k for k in hidden if k[1] == 3 and k[0] != 'clusters']
    assert len(hidden[('partners', 0)].points) == 2
    # Colours are stable: a group keeps its colour when others come and go.
    view2, _ = _scene(drop=('c0',))
    again = _by_key(MarkerBuilder().build(view2, cfg, 0))
    assert _rgba(again[('bones', 1)]) == c0 and _rgba(again[('bones', 2)]) == c2


def test_palette_is_distinct_for_many_groups():
    colours = {tuple(round(c, 3) for c in layout.group_rgb(i)) for i in range(64)}
    assert len(colours) == 64
    assert all(max(c) > 0.4 for c in colours)                          # none near black


def test_markers_that_go_away_are_deleted():
    builder = MarkerBuilder(lifetime_s=1.5)
    view, cfg = _scene()
    first = builder.build(view, cfg, 0)
    assert [mk.action for mk in first.markers].count(Marker.DELETEALL) == 1
    assert first.markers[1].lifetime.sec == 1 and first.markers[1].lifetime.nanosec == 5e8
    steady = builder.build(view, cfg, 0)
    assert all(mk.action == Marker.ADD for mk in steady.markers)
    assert {(mk.ns, mk.id) for mk in steady.markers} == {(mk.ns, mk.id)
                                                         for mk in first.markers[1:]}
    # c1 leaves: its bones, joints and label are deleted, c0 keeps its ids.
    gone = builder.build(_scene(drop=('c1',))[0], cfg, 0)
    deleted = {(mk.ns, mk.id) for mk in gone.markers if mk.action == Marker.DELETE}
    assert deleted == {('bones', 1), ('joints', 1), ('labels', 1)}
    assert ('bones', 0) in _by_key(gone)
    # Switching labels off deletes them; hiding virtual characters deletes theirs (and the
    # last partner line, which had a virtual end).
    quiet = VisualizerConfig(labels=False, virtual='hide')
    off = builder.build(_scene(drop=('c1',))[0], quiet, 0)
    deleted = {(mk.ns, mk.id) for mk in off.markers if mk.action == Marker.DELETE}
    assert deleted == {('labels', 0), ('labels', 2), ('labels', 3), ('virtual_bones', 3),
                       ('virtual_joints', 3), ('partners', 0)}
    cleared = builder.clear(0)
    assert [mk.action for mk in cleared.markers] == [Marker.DELETEALL]


def _read(out) -> MarkerArray:
    """Return what a subscriber reads of serialize()'s output (bytes or an array)."""
    data = out if isinstance(out, bytes) else serialize_message(out)
    return deserialize_message(data, MarkerArray)


def _moved(view: SceneView, dx: float) -> SceneView:
    return SceneView(view.ids, view.joints_m + dx, view.virtual, view.slots, view.partners,
                     view.clusters)


@pytest.mark.parametrize('options', [{}, {'labels': False, 'virtual_mode': 'hide'},
                                     {'partner_lines': False, 'cluster_outlines': False}])
def test_serialized_bytes_read_as_the_plain_array(options):
    fast, plain = MarkerBuilder(lifetime_s=1.5), MarkerBuilder(lifetime_s=1.5)
    view, cfg = _scene(**options)
    for tick, drop in enumerate([(), (), ('c1',), ('c1',), (), ()]):
        # moving characters, new stamps, a lifetime that changes, one leaving and returning
        fast.lifetime_s = plain.lifetime_s = 1.5 + 0.25 * tick
        moved = _moved(_scene(drop=drop, **options)[0], 0.1 * tick)
        out = fast.serialize(moved, cfg, 1_000_000_007 * tick)
        ref = plain.build(moved, cfg, 1_000_000_007 * tick)
        assert isinstance(out, bytes), fast.fallback
        assert _read(out) == _read(ref), tick
    assert [m.action for m in _read(fast.serialize(view, cfg, 0)).markers].count(
        Marker.DELETE) == 0
    assert fast.fallback is None


def test_serialized_empty_scene_and_deletions():
    fast = MarkerBuilder()
    empty = SceneView([], np.zeros((0, 22, 3)), [], {})
    assert [m.action for m in _read(fast.serialize(empty, VisualizerConfig(), 0)).markers] \
        == [Marker.DELETEALL]
    view, cfg = _scene()
    fast.serialize(view, cfg, 0)
    gone = _read(fast.serialize(_scene(drop=('c1',))[0], cfg, 0))
    deleted = {(m.ns, m.id) for m in gone.markers if m.action == Marker.DELETE}
    assert deleted == {('bones', 1), ('joints', 1), ('labels', 1)}


def test_chunk_cache_keeps_what_recent_messages_used():
    from mcis_ros.ros.cdr import ChunkCache
    cache = ChunkCache(generation=2)
    cache['a'], cache['b'] = b'1', b'2'
    cache.tick()
    cache.tick()  # a new generation: both are the previous one now
    assert cache.get('a') == b'1' and len(cache) == 2  # 'a' moves up, 'b' stays behind
    cache.tick()
    cache.tick()  # 'b', unused for a whole generation, is dropped
    assert cache.get('b') is None and cache.get('a') == b'1' and len(cache) == 1
    with pytest.raises(ValueError, match='generation 0'):
        ChunkCache(0)


def test_serialized_markers_keep_a_bounded_cache_while_ids_come_and_go():
    # 400 updates, a new pair of ids every 4: the cache holds what recent updates used, not
    # every id that was ever drawn, and the bytes stay those of the plain array.
    fast, plain = MarkerBuilder(lifetime_s=1.0), MarkerBuilder(lifetime_s=1.0)
    cfg, sizes = VisualizerConfig(), []
    for tick in range(400):
        n = tick // 4
        a, b = f'p{n}', f'q{n}'
        view = SceneView(
            ids=['c0', a, b], joints_m=np.stack([_standing(0.0, 0.0), _standing(1.0, 0.0),
                                                 _standing(1.0, 1.2)]),
            virtual=[False, False, True], slots={'c0': 0, a: 1, b: 2},
            partners={a: b, b: a}, clusters={n: ('c0', a, b)})
        out = fast.serialize(view, cfg, tick)
        if tick % 50 == 0:
            assert _read(out) == _read(plain.build(view, cfg, tick)), tick
        else:
            plain.build(view, cfg, tick)  # the same deletions from here on
        sizes.append(len(fast._cache))
    assert fast.fallback is None
    assert max(sizes[200:]) <= max(sizes[:100]) * 1.5, (max(sizes[:100]), max(sizes[200:]))


def test_cdr_writer_generic_fields_match_rclpy():
    from geometry_msgs.msg import Point, Polygon
    from mcis_ros.ros.cdr import CdrWriter
    from std_msgs.msg import Header
    for msg in (Header(frame_id='odd'), Polygon(points=[]), JointState(
            name=['a', 'bc'], position=[1.0, 2.5], effort=[3.0]),
            Marker(ns='n', text='t', points=[Point(x=1.0)], mesh_resource='m')):
        w = CdrWriter()
        w.message(msg)
        assert deserialize_message(w.data(), type(msg)) == msg, msg


def test_empty_scene_builds_no_markers():
    view = SceneView([], np.zeros((0, 22, 3)), [], {})
    array = MarkerBuilder().build(view, VisualizerConfig(), 0)
    assert [mk.action for mk in array.markers] == [Marker.DELETEALL]


def test_joint_state_values_by_name_and_rejections():
    names = joint_state_names('c0/')
    values = np.arange(NUM_JOINT_STATES, dtype=np.float64)
    msg = conv.joint_state(names, values, 0, 'world')
    np.testing.assert_array_equal(joint_state_values(msg, names), values)
    order = np.random.default_rng(0).permutation(NUM_JOINT_STATES)
    shuffled = JointState(name=[names[i] for i in order], position=values[order].tolist())
    np.testing.assert_array_equal(joint_state_values(shuffled, names), values)
    with pytest.raises(ValueError, match='69'):
        joint_state_values(JointState(name=names[:5], position=[0.0] * 5), names)
    with pytest.raises(ValueError, match='names'):
        joint_state_values(conv.joint_state(joint_state_names('c1/'), values, 0, 'w'), names)
    bad = values.copy()
    bad[4] = np.nan
    with pytest.raises(ValueError, match='finite'):
        joint_state_values(conv.joint_state(names, bad, 0, 'w'), names)


def test_trajectory_track_plays_by_its_stamps():
    names = joint_state_names('v0/')
    values = np.arange(4, dtype=np.float64)[:, None] * np.ones((4, NUM_JOINT_STATES))
    start = 10 * 10**9
    track = trajectory_track(conv.joint_trajectory(names, values, start, 10.0, 'world'), names)
    assert track.sample(start - 1)[0] == 0.0            # before the start: the first point
    assert track.sample(start + 150_000_000)[0] == 1.0  # 0.15 s at 10 fps: point 1
    assert track.sample(start + 10**10)[0] == 3.0       # after the end: held
    with pytest.raises(ValueError):
        trajectory_track(conv.joint_trajectory(joint_state_names('x/'), values, start, 10.0,
                                               'world'), names)


def test_tags_round_trip():
    assert layout.parse_tag(layout.make_tag('c3', 'virtual_4_0')) == ('c3', 'virtual_4_0')
    assert layout.parse_tag(layout.make_tag('c3')) == ('c3', None)
    with pytest.raises(ValueError):
        layout.parse_tag('a b c')


def test_rviz_config_shows_the_markers():
    import yaml
    from mcis_ros.ros import topics
    path = Path(__file__).resolve().parents[2] / 'rviz' / 'scene.rviz'
    cfg = yaml.safe_load(path.read_text())
    assert {'Panels', 'Visualization Manager', 'Window Geometry'} <= set(cfg)
    vm = cfg['Visualization Manager']
    assert {'Displays', 'Global Options', 'Tools', 'Views'} <= set(vm)
    assert vm['Global Options']['Fixed Frame'] == VisualizerConfig().frame_id == 'world'
    displays = {d['Class']: d for d in vm['Displays']}
    assert displays['rviz_default_plugins/Grid']['Enabled'] is True
    markers = displays['rviz_default_plugins/MarkerArray']
    assert markers['Enabled'] is True
    assert markers['Topic']['Value'] == f'/mcis/{topics.MARKERS}' == layout.TOPIC
    assert (markers['Topic']['Reliability Policy'], markers['Topic']['Durability Policy']) == \
        ('Reliable', 'Volatile')
    assert set(markers['Namespaces']) == {
        layout.NS_BONES, layout.NS_JOINTS, layout.NS_VIRTUAL_BONES, layout.NS_VIRTUAL_JOINTS,
        layout.NS_LABELS, layout.NS_PARTNERS, layout.NS_CLUSTERS}
    robot = displays['rviz_default_plugins/RobotModel']
    assert robot['Enabled'] is False and robot['Value'] is False
    assert 'robot_state_publisher' in robot['Name']
    assert robot['Description Topic']['Value'] == \
        f'/mcis/{topics.character("c0", "robot_description")}'
    assert robot['Description Topic']['Durability Policy'] == 'Transient Local'
    view = vm['Views']['Current']
    assert view['Class'] == 'rviz_default_plugins/Orbit'
    assert view['Distance'] == pytest.approx(8.0)
    assert view['Pitch'] == pytest.approx(np.radians(30.0), abs=1e-3)
    assert [view['Focal Point'][k] for k in 'XYZ'] == [0, 0, 0]
