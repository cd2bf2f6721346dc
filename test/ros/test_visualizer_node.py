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
The visualizer node over real DDS, fed by a probe that plays synthesis and clustering.

Per-character inputs (``source:=joint_states``): real characters c0, c1, c2 (c2's first
robot_description is malformed) and a virtual v0; the plan pairs c0 with c1 and c2 with v0 in
one cluster. Then c1 and v0 leave. The default (``source:=clip_motion``): the same scene from
the scene-wide skeletons and clip_motion messages, with no subscription per character.
"""

import signal

from mcis_ros.core.interaction.balance import RebalancePlan
from mcis_ros.core.interaction.wire import skeletons_text
from mcis_ros.core.motion.skeleton import default_offsets_m, Skeleton
from mcis_ros.core.motion.urdf import character_urdf, joint_state_names, NUM_JOINT_STATES, \
    pose_to_joint_positions
from mcis_ros.ros import conversions as conv
from mcis_ros.ros import qos, topics
from mcis_ros.ros.clip_motion import clip_motion_bytes
from mcis_ros.viz import marker_layout as layout
import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

pytestmark = pytest.mark.ros

TIMEOUT_S = 20.0
SKELETON = Skeleton(default_offsets_m())
# Pelvis (x, z) in the motion frame; REP-103 (x, y) = (z, x).
WHERE = {'c0': (0.0, 1.0), 'c1': (1.2, 1.0), 'c2': (0.0, -1.0), 'v0': (1.2, -1.0)}
PELVIS_HEIGHT_M = 0.95


def _values(cid: str) -> np.ndarray:
    x, z = WHERE[cid]
    return pose_to_joint_positions(SKELETON, np.array([x, PELVIS_HEIGHT_M, z]),
                                   np.broadcast_to(np.eye(3), (22, 3, 3)))


def _drawn(array: MarkerArray) -> dict:
    """Return {id: marker} of the characters' bones markers in an array (by tag)."""
    return {layout.parse_tag(m.text)[0]: m for m in array.markers
            if m.action == Marker.ADD and m.ns in layout.BONE_NAMESPACES}


def _rgba(m: Marker) -> tuple:
    return tuple(round(v, 3) for v in (m.color.r, m.color.g, m.color.b, m.color.a))


class _Feed:
    """The probe's publishers: what synthesis and clustering would publish."""

    def __init__(self, probe):
        node = probe.node
        self.probe = probe
        self.tracked = node.create_publisher(String, topics.TRACKED, qos.latched())
        self.clusters = node.create_publisher(String, topics.CLUSTERS, qos.latched())
        self.description, self.motion = {}, {}
        for cid in ('c0', 'c1', 'c2', 'v0'):
            virtual = cid.startswith('v')
            self.description[cid] = node.create_publisher(
                String, topics.character(cid, 'robot_description', virtual), qos.latched())
            self.motion[cid] = node.create_publisher(
                JointTrajectory if virtual else JointState,
                topics.character(cid, 'trajectory' if virtual else 'joint_states', virtual),
                qos.events(2) if virtual else qos.stream())
        self.streaming = {'c0', 'c1', 'c2'}
        self.bad_next = set()
        node.create_timer(0.1, self._stream)

    def _stream(self) -> None:
        for cid in sorted(self.streaming):
            names = joint_state_names(f'{cid}/')
            values = _values(cid)
            if cid in self.bad_next:               # one message with a wrong joint count
                self.bad_next.discard(cid)
                names, values = names[:10], values[:10]
            self.motion[cid].publish(JointState(name=names, position=values.tolist()))

    def urdf(self, cid: str) -> None:
        self.description[cid].publish(String(data=character_urdf(f'{cid}/', SKELETON)))

    def trajectory(self, cid: str) -> None:
        now = self.probe.node.get_clock().now().nanoseconds
        values = np.repeat(_values(cid)[None], 30, axis=0)
        self.motion[cid].publish(conv.joint_trajectory(
            joint_state_names(f'{cid}/'), values, now - 50_000_000, 30.0, 'world'))

    def plan(self, groups, clusters) -> None:
        plan = RebalancePlan(clip=3, groups=groups, clusters=clusters, next_cluster_id=4)
        self.clusters.publish(String(data=plan.to_json()))


def test_markers_follow_characters_groups_and_leaves(start_node, probe):
    node = start_node('visualizer', {'rate_hz': 10.0, 'source': 'joint_states'})
    arrays = probe.collect(MarkerArray, topics.MARKERS, qos.stream())
    diags = probe.watch_diagnostics()
    feed = _Feed(probe)
    assert NUM_JOINT_STATES == 69
    assert probe.spin_until(lambda: feed.tracked.get_subscription_count() >= 1 and
                            feed.clusters.get_subscription_count() >= 1, TIMEOUT_S), \
        node.output()

    def diag(key, default='0'):
        return diags.get('mcis: visualizer', {}).get(key, default)

    # A malformed plan (latched, depth 1: counted before the good one replaces it), then the
    # inputs, with a malformed URDF for c2.
    feed.clusters.publish(String(data='{not json'))
    assert probe.spin_until(lambda: diag('bad_messages') == '1', TIMEOUT_S), diags
    feed.urdf('c0')
    feed.urdf('c1')
    feed.description['c2'].publish(String(data='<robot name="c2"><link'))
    feed.urdf('v0')
    feed.tracked.publish(String(data='c0 c1 c2'))
    feed.plan([('c0', 'c1'), ('c2', 'v0')], {3: ('c0', 'c1', 'c2', 'v0')})
    assert probe.spin_until(lambda: feed.motion['v0'].get_subscription_count() >= 1,
                            TIMEOUT_S), node.output()
    feed.trajectory('v0')

    def drawn_now(*ids):
        return bool(arrays) and set(_drawn(arrays[-1])) == set(ids)

    assert probe.spin_until(lambda: drawn_now('c0', 'c1', 'v0'), TIMEOUT_S), \
        (node.output(), [_drawn(a).keys() for a in arrays[-3:]])
    last = arrays[-1]
    bones = _drawn(last)
    slots = {c: m.id for c, m in bones.items()}
    assert bones['c0'].ns == bones['c1'].ns == 'bones' and bones['v0'].ns == 'virtual_bones'
    assert bones['c0'].header.frame_id == 'world'
    assert len(bones['c0'].points) == 42
    # Partners share a colour; the virtual character is ghosted.
    assert _rgba(bones['c0']) == _rgba(bones['c1'])
    assert _rgba(bones['c0'])[3] == 1.0
    assert _rgba(bones['v0']) == (0.5, 0.5, 0.5, 0.25)
    # REP-103: c0 stands at motion (x, z) = (0, 1), i.e. ROS (x, y) = (1, 0).
    joints = {m.id: m for m in last.markers if m.ns == 'joints'}
    pelvis = joints[slots['c0']].points[0]
    assert (pelvis.x, pelvis.y, pelvis.z) == pytest.approx((1.0, 0.0, PELVIS_HEIGHT_M))
    keys = {(m.ns, m.id) for m in last.markers if m.action == Marker.ADD}
    assert {('labels', slots['c0']), ('partners', 0), ('clusters', 3)} <= keys
    partners = next(m for m in last.markers if m.ns == 'partners')
    assert len(partners.points) == 2                   # only c0-c1: c2 is not drawn yet

    # The rest kept going; the malformed URDF was counted too.
    assert probe.spin_until(lambda: int(diag('bad_messages')) >= 2 and
                            diag('waiting_for_description') == '1', TIMEOUT_S), diags

    # A good URDF for c2: it appears, in its group's colour, different from c0's.
    feed.urdf('c2')
    assert probe.spin_until(lambda: drawn_now('c0', 'c1', 'c2', 'v0'), TIMEOUT_S), \
        node.output()
    bones = _drawn(arrays[-1])
    assert bones['c2'].ns == 'bones' and _rgba(bones['c2']) != _rgba(bones['c0'])
    assert {c: m.id for c, m in bones.items() if c != 'c2'} == slots      # ids are stable
    partners = next(m for m in arrays[-1].markers if m.ns == 'partners')
    assert len(partners.points) == 4

    def bad_counted():  # c1's joint states bad until one is counted (a depth-1 reader under
        feed.bad_next.add('c1')  # load keeps the newest of two: a single one could be lost)
        return int(diag('bad_messages')) >= 3
    assert probe.spin_until(bad_counted, TIMEOUT_S), diags
    feed.bad_next.discard('c1')
    assert 'c1' in _drawn(arrays[-1])                  # the bad joint states were ignored

    # A parsed description is unsubscribed (latched, fixed per id); the motion stays.
    descriptions = [topics.character('c1', 'robot_description'),
                    topics.character('v0', 'robot_description', True)]
    assert probe.spin_until(lambda: all(probe.node.count_subscribers(f'/mcis/{t}') == 0
                                        for t in descriptions), TIMEOUT_S)
    assert probe.spin_until(lambda: diag('subscriptions') == '4', TIMEOUT_S), diags

    # c1 leaves (and v0 with its group): DELETEs, then their subscriptions are gone.
    c1_topics = [topics.character('c1', 'joint_states')]
    v0_topics = [topics.character('v0', 'trajectory', True)]
    for t in c1_topics + v0_topics:
        assert probe.node.count_subscribers(f'/mcis/{t}') == 1, t
    seen = len(arrays)
    feed.plan([('c0', 'c2')], {})
    feed.tracked.publish(String(data='c0 c2'))
    feed.streaming.discard('c1')

    def deleted():
        out = set()
        for a in arrays[seen:]:
            out |= {(m.ns, m.id) for m in a.markers if m.action == Marker.DELETE}
        return out

    gone = {('bones', slots['c1']), ('joints', slots['c1']), ('labels', slots['c1']),
            ('virtual_bones', slots['v0']), ('virtual_joints', slots['v0']),
            ('labels', slots['v0']), ('clusters', 3)}
    assert probe.spin_until(lambda: gone <= deleted() and drawn_now('c0', 'c2'), TIMEOUT_S), \
        (deleted(), node.output())
    bones = _drawn(arrays[-1])
    assert _rgba(bones['c0']) == _rgba(bones['c2'])    # now partners
    assert probe.spin_until(lambda: all(probe.node.count_subscribers(f'/mcis/{t}') == 0
                                        for t in c1_topics + v0_topics), TIMEOUT_S)
    assert feed.motion['c1'].get_subscription_count() == 0
    assert feed.motion['c0'].get_subscription_count() == 1
    assert probe.spin_until(lambda: diag('subscriptions') == '2', TIMEOUT_S), diags
    # what arrived over DDS above was the node's CDR bytes, not a fallback to plain markers
    assert diag('markers_serialized') == 'True', diags
    assert node.stop() == 0
    # its last message, sent on SIGINT while the context is still valid, deletes everything
    assert probe.spin_until(lambda: [m.action for m in arrays[-1].markers] ==
                            [Marker.DELETEALL], TIMEOUT_S), arrays[-1]


def test_clip_motion_draws_every_character_without_subscriptions_of_its_own(start_node, probe):
    node = start_node('visualizer', {'rate_hz': 10.0})
    arrays = probe.collect(MarkerArray, topics.MARKERS, qos.stream())
    diags = probe.watch_diagnostics()
    n = probe.node
    tracked = n.create_publisher(String, topics.TRACKED, qos.latched())
    clusters = n.create_publisher(String, topics.CLUSTERS, qos.latched())
    skeletons = n.create_publisher(String, topics.SKELETONS, qos.latched())
    motion = n.create_publisher(JointTrajectory, topics.CLIP_MOTION, qos.events(32))
    assert probe.spin_until(lambda: motion.get_subscription_count() >= 1 and
                            skeletons.get_subscription_count() >= 1, TIMEOUT_S), node.output()

    def diag(key, default='0'):
        return diags.get('mcis: visualizer', {}).get(key, default)

    def clip(ids, start_ns):
        values = np.stack([np.repeat(_values(c)[None], 30, axis=0) for c in ids], axis=1)
        motion.publish(clip_motion_bytes(ids, values, start_ns, 30.0, 'world'))

    def drawn_now(*ids):
        return bool(arrays) and set(_drawn(arrays[-1])) == set(ids)

    everyone = ('c0', 'c1', 'c2', 'v0')
    skeletons.publish(String(data=skeletons_text({c: SKELETON.offsets_m for c in everyone})))
    # c2's clip comes before the tracked list names it (the stream sends clips ahead): kept
    now = n.get_clock().now().nanoseconds
    clip(list(everyone), now - 50_000_000)
    tracked.publish(String(data='c0 c1'))
    plan = RebalancePlan(clip=3, groups=[('c0', 'c1'), ('c2', 'v0')],
                         clusters={3: ('c0', 'c1', 'c2', 'v0')}, next_cluster_id=4)
    clusters.publish(String(data=plan.to_json()))
    tracked.publish(String(data='c0 c1 c2'))
    assert probe.spin_until(lambda: drawn_now(*everyone), TIMEOUT_S), \
        (node.output(), [_drawn(a).keys() for a in arrays[-3:]])
    bones = _drawn(arrays[-1])
    assert {m.ns for c, m in bones.items() if c != 'v0'} == {'bones'}
    assert bones['v0'].ns == 'virtual_bones'
    assert _rgba(bones['c0']) == _rgba(bones['c1']) != _rgba(bones['c2'])
    slots = {c: m.id for c, m in bones.items()}
    joints = {m.id: m for m in arrays[-1].markers if m.ns == 'joints'}
    pelvis = joints[slots['c1']].points[0]   # motion (x, z) = (1.2, 1.0): ROS (1.0, 1.2)
    assert (pelvis.x, pelvis.y, pelvis.z) == pytest.approx((1.0, 1.2, PELVIS_HEIGHT_M))
    assert diag('subscriptions') == '0', diags
    for cid in everyone:
        assert n.count_subscribers(f'/mcis/{topics.character(cid, "trajectory")}') == 0

    # Bad scene-wide messages are counted and change nothing.
    bad = int(diag('bad_messages'))
    skeletons.publish(String(data='{"skeletons": {"c0": [[0, 0, 0]]}}'))
    motion.publish(clip_motion_bytes(['c0'], np.full((30, 1, 69), 1.0), now, 30.0, 'world')[:-9])
    assert probe.spin_until(lambda: int(diag('bad_messages')) >= bad + 2, TIMEOUT_S), diags
    assert diag('dropped: skeletons: skeletons: offsets: must have 22') == '1', diags
    assert diag('dropped: clip_motion: message truncated') == '1', diags
    seen = len(arrays)
    assert probe.spin_until(lambda: len(arrays) > seen + 2 and drawn_now(*everyone), TIMEOUT_S)

    # c1 leaves (its group with it): deleted; c0's next clip moves it.
    clusters.publish(String(data=RebalancePlan(clip=4, groups=[('c0', 'c2')], clusters={},
                                               next_cluster_id=4).to_json()))
    tracked.publish(String(data='c0 c2'))
    later = n.get_clock().now().nanoseconds
    values = np.stack([np.repeat(_values(c)[None], 30, axis=0) for c in ('c0', 'c2')], axis=1)
    values[:, 0, 0] += 0.5   # c0's pelvis_tx: +0.5 m along ROS x
    motion.publish(clip_motion_bytes(['c0', 'c2'], values, later, 30.0, 'world'))
    assert probe.spin_until(lambda: drawn_now('c0', 'c2'), TIMEOUT_S), node.output()

    def c0_pelvis_x():
        joints = {m.id: m for m in arrays[-1].markers if m.ns == 'joints'}
        return joints[slots['c0']].points[0].x if slots['c0'] in joints else None
    assert probe.spin_until(lambda: c0_pelvis_x() == pytest.approx(1.5), TIMEOUT_S), \
        c0_pelvis_x()
    assert node.stop() == 0


def test_sigterm_clears_the_markers_and_exits_cleanly(start_node, probe):
    node = start_node('visualizer', {'rate_hz': 10.0})
    arrays = probe.collect(MarkerArray, topics.MARKERS, qos.stream())
    assert probe.spin_until(lambda: len(arrays) >= 2, TIMEOUT_S), node.output()
    seen = len(arrays)
    node.proc.send_signal(signal.SIGTERM)
    assert node.wait(TIMEOUT_S) == 0, node.output()
    assert probe.spin_until(lambda: len(arrays) > seen and [
        m.action for m in arrays[-1].markers] == [Marker.DELETEALL], TIMEOUT_S)


# The phase of the marker updates on the frame grid (frame_offset_ms) is arithmetic of
# FrameClock.aim, tested in test/core/test_frame_clock.py; where the updates land on a real
# host is a timing of that host, so no test asserts it (make test never depends on speed).
