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
The visualizer node: every character as RViz markers on ``markers``, at ``rate_hz``.

Inputs (docs/ros_interfaces.md): the latched tracked list of real characters, the latched
``clusters`` plan (groups, hence partners and colours; clusters; and, as the members that
are not tracked, the virtual characters), and the characters' skeletons and motion. By
default (``source:=clip_motion``) both come on two scene-wide topics, whoever comes and
goes: the latched ``skeletons`` (every character's rest offsets) and each clip's
``clip_motion`` (the joint values over the clip of 8 characters a message, played by their
stamps). A subscription per character id would keep memory in the middleware for every id
that ever came (Fast DDS keeps a payload pool entry per topic name: docs/reliability.md,
"Churn"), so the default needs none. With ``source:=trajectory`` (each character's
``trajectory`` per clip) or ``joint_states`` (the 30 Hz stream of a real character; virtual
ones by their trajectories) it reads the per-character topics instead, and each character's
latched ``robot_description`` (the skeleton, via ``urdf.skeleton_from_urdf``): subscriptions
created and destroyed as characters come and go (a ``CharacterRegistry``,
mcis_ros/ros/registry.py). The markers follow ``mcis_ros.viz.marker_layout``; anything that
left gets a DELETE. Malformed messages are counted on ``/diagnostics`` and ignored.
"""

from collections import deque
from functools import partial
import time
from typing import Deque, Dict, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from mcis_ros.core.config import VisualizerConfig
from mcis_ros.core.frame_clock import FrameClock
from mcis_ros.core.interaction.balance import RebalancePlan
from mcis_ros.core.interaction.wire import parse_skeletons, parse_tracked
from mcis_ros.core.motion.urdf import joint_state_names, skeleton_from_urdf
from mcis_ros.ros import conversions as conv
from mcis_ros.ros import markers, qos, topics
from mcis_ros.ros.clip_motion import ClipMotionReader, DEPTH as MOTION_DEPTH
from mcis_ros.ros.intake import Intake
from mcis_ros.ros.params import ConfigParameters
from mcis_ros.ros.registry import CharacterRegistry, forget_destroyed
from mcis_ros.ros.spin import run_node
import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

# Markers outlive a few missed ticks, never a stopped node (RViz drops them by themselves).
LIFETIME_TICKS = 5
MIN_LIFETIME_S = 1.0
CLEAR_ACK_S = 1.0  # how long the last message (delete everything) may wait for subscribers
RECENT_CLIPS = 3   # clip_motion: the clips kept for characters named after their clip came


class _Character:
    """The subscriptions and the latest state of one character, real or virtual."""

    def __init__(self, node: 'VisualizerNode', cid: str, virtual: bool):
        self.node = node
        self.cid = cid
        self.virtual = virtual
        self.names = joint_state_names(f'{cid}/')
        self.offsets: Optional[np.ndarray] = None          # (22, 3) from the URDF
        self.values: Optional[np.ndarray] = None           # (69,) latest joint values
        self.tracks: Deque[markers.Track] = deque(maxlen=3)
        # The motion subscription, and the description's until one has been parsed (the
        # description is latched and never changes for an id; a subscription fewer per
        # character is less for every executor iteration to walk).
        self.subs = []
        self.description_sub = None
        quiet = qos.quiet_subscription()
        self.from_tracks = virtual or node.source != 'joint_states'
        if node.source == 'clip_motion':
            self.offsets = node.skeletons.get(cid)
            return  # the scene-wide messages feed it: no subscription of its own
        if self.from_tracks:
            motion = (JointTrajectory, 'trajectory', node._on_trajectory, qos.events(2))
        else:
            motion = (JointState, 'joint_states', node._on_joint_state, qos.stream())
        try:
            for msg_type, leaf, callback, profile in [
                    (String, 'robot_description', node._on_description, qos.latched()), motion]:
                self.subs.append(node.create_subscription(
                    msg_type, topics.character(cid, leaf, virtual), partial(callback, self),
                    profile, event_callbacks=quiet))
            self.description_sub = self.subs[0]
        except Exception:  # noqa: B902 - leave nothing behind, then report
            self.close()
            raise

    def release_description(self) -> None:
        """Unsubscribe from the description (it has been parsed)."""
        if self.description_sub is not None:
            self.subs.remove(self.description_sub)
            self.node.destroy_subscription(self.description_sub)
            self.description_sub = None

    def pose(self, now_ns: int) -> Optional[np.ndarray]:
        """Return the joint values to draw now, or None (nothing yet, or not started)."""
        if not self.from_tracks:
            return self.values
        started = [t for t in self.tracks if t.start_ns <= now_ns]
        return started[-1].sample(now_ns) if started else None

    def close(self) -> None:
        for sub in self.subs:
            self.node.destroy_subscription(sub)
        self.subs = []
        self.description_sub = None


class VisualizerNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('visualizer', **kwargs)
        self.params = ConfigParameters(self, VisualizerConfig(), on_change=self._on_config)
        self.source = self.params.config.source
        # Every callback runs on the executor's one thread (main): no state is shared.
        self.chars: CharacterRegistry[_Character] = CharacterRegistry(
            lambda cid, virtual: _Character(self, cid, virtual),
            on_error=lambda cid, exc: self._bad(f'character id {cid!r}', exc))
        self.slots: Dict[str, int] = {}
        self.tracked: List[str] = []
        self.plan: Optional[RebalancePlan] = None
        self.stats = {'bad_messages': 0, 'published': 0, 'skipped': 0}
        self.intake = Intake(self, self.stats)
        self.build_ms: Deque[float] = deque(maxlen=200)
        self.drawn = 0
        self.next_ns = 0  # earliest time of the next marker update (cpu_budget)
        self.published_ns: Deque[int] = deque(maxlen=50)
        # The stream's frame grid (a due time, the frame period in ns), from the trajectory
        # stamps; None until one arrives (and under simulated time, where it does not apply).
        self.clock: Optional[FrameClock] = None
        self.sim_time = bool(self.get_parameter('use_sim_time').value)
        cfg = self.params.config
        self.builder = markers.MarkerBuilder(lifetime_s=self._lifetime(cfg))
        self.marker_pub = self.create_publisher(MarkerArray, topics.MARKERS, qos.stream())
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self.create_subscription(String, topics.TRACKED, self._on_tracked, qos.latched_reader())
        self.create_subscription(String, topics.CLUSTERS, self._on_clusters,
                                 qos.latched_reader())
        self.skeletons: Dict[str, np.ndarray] = {}  # source clip_motion: {id: (22, 3) offsets}
        # source clip_motion: the messages of the last clips ({stamp: [ClipMotion]}), for
        # characters that the tracked list or the plan names after their first clip came (the
        # clip goes out ahead, the list as it plays)
        self.recent: Dict[int, List] = {}
        if self.source == 'clip_motion':
            self.motion_reader = ClipMotionReader()
            self.create_subscription(String, topics.SKELETONS, self._on_skeletons,
                                     qos.latched_reader())
            # (a clip comes in several messages, one right after the other: keep them all)
            self.create_subscription(JointTrajectory, topics.CLIP_MOTION, self._on_clip_motion,
                                     qos.events(MOTION_DEPTH), raw=True)
        self.timer = self.create_timer(1.0 / cfg.rate_hz, self._publish)
        self.create_timer(1.0, self._diagnostics)

    @staticmethod
    def _lifetime(cfg: VisualizerConfig) -> float:
        return max(MIN_LIFETIME_S, LIFETIME_TICKS / cfg.rate_hz)

    def _on_config(self, cfg: VisualizerConfig) -> None:
        self.builder.lifetime_s = self._lifetime(cfg)
        self.timer.timer_period_ns = int(round(1e9 / cfg.rate_hz))
        self._sync()

    def _bad(self, what: str, exc: Exception) -> None:
        self.intake.drop(what, exc, what.split()[0])

    # ------------------------------------------------------------------ membership
    def _on_tracked(self, msg: String) -> None:
        tracked = self.intake.parse(parse_tracked, msg.data, 'tracked message')
        if tracked is not None:
            self.tracked = sorted(tracked)
            self._sync()

    def _on_clusters(self, msg: String) -> None:
        plan = self.intake.parse(RebalancePlan.from_json, msg.data, 'clusters message')
        if plan is not None:
            self.plan = plan
            self._sync()

    def _wanted(self) -> Dict[str, bool]:
        """Return {id: virtual} of the characters to subscribe to."""
        wanted = dict.fromkeys(self.tracked, False)
        if self.plan is not None and self.params.config.virtual != 'hide':
            for group in self.plan.groups:
                for c in group:
                    wanted.setdefault(c, True)
        return wanted

    def _sync(self) -> None:
        """Create and destroy per-character subscriptions (a virtual flag that flips: both)."""
        added, removed = self.chars.sync(self._wanted())
        if removed:
            forget_destroyed(self)
        for cid in removed:
            self.slots.pop(cid, None)
        for cid in added:
            for stamp in sorted(self.recent):
                for motion in self.recent[stamp]:
                    self._take_motion(self.chars[cid], motion)
            used = set(self.slots.values())
            self.slots[cid] = next(i for i in range(len(used) + 1) if i not in used)

    # ------------------------------------------------------------------ scene-wide
    def _on_skeletons(self, msg: String) -> None:
        skeletons = self.intake.parse(parse_skeletons, msg.data, 'skeletons message')
        if skeletons is not None:
            self.skeletons = skeletons
            for cid, ch in self.chars.items():
                ch.offsets = skeletons.get(cid, ch.offsets)

    def _on_clip_motion(self, data: bytes) -> None:
        motion = self.intake.parse(self.motion_reader.read, data, 'clip_motion message')
        if motion is None:
            return
        self.recent.setdefault(motion.stamp_ns, []).append(motion)
        for stamp in sorted(self.recent)[:-RECENT_CLIPS]:
            del self.recent[stamp]
        for cid in motion.ids:  # the message's 8 characters, not every character
            ch = self.chars.get(cid)
            if ch is not None:
                self._take_motion(ch, motion)
        self._frame_clock(motion.stamp_ns, motion.times_ns)

    @staticmethod
    def _take_motion(ch: _Character, motion) -> None:
        """Add a character's track of a clip_motion message (if it is in the clip)."""
        j = motion.index.get(ch.cid)
        if j is not None:
            ch.tracks.append(markers.Track(motion.stamp_ns, motion.times_ns, motion.values[j]))

    # ------------------------------------------------------------------ per character
    def _on_description(self, ch: _Character, msg: String) -> None:
        try:
            offsets = skeleton_from_urdf(msg.data, prefix=f'{ch.cid}/').offsets_m
        except ValueError as exc:
            self._bad(f'robot_description of {ch.cid}', exc)
            return
        ch.offsets = offsets
        if self.chars.get(ch.cid) is ch:
            ch.release_description()

    def _on_joint_state(self, ch: _Character, msg: JointState) -> None:
        try:
            values = markers.joint_state_values(msg, ch.names)
        except ValueError as exc:
            self._bad(f'joint_states of {ch.cid}', exc)
            return
        ch.values = values

    def _on_trajectory(self, ch: _Character, msg: JointTrajectory) -> None:
        try:
            track = markers.trajectory_track(msg, ch.names)
        except ValueError as exc:
            self._bad(f'trajectory of {ch.cid}', exc)
            return
        ch.tracks.append(track)
        self._frame_clock(track.start_ns, track.times_ns)

    def _frame_clock(self, start_ns: int, times_ns: np.ndarray) -> None:
        """Take the stream's frame grid from a clip's stamps."""
        if len(times_ns) > 1 and times_ns[1] > times_ns[0]:
            self.clock = FrameClock(start_ns, int(times_ns[1] - times_ns[0]))

    # ------------------------------------------------------------------ output
    def _snapshot(self, now_ns: int) -> Tuple:
        """Return what can be drawn now (the arrays are never mutated)."""
        ids, offsets, values, virtual = [], [], [], []
        for cid in sorted(self.chars, key=self.slots.get):
            ch = self.chars[cid]
            pose = ch.pose(now_ns)
            if ch.offsets is None or pose is None:
                continue
            ids.append(cid)
            offsets.append(ch.offsets)
            values.append(pose)
            virtual.append(ch.virtual)
        partners, clusters = {}, {}
        if self.plan is not None:
            for a, b in self.plan.groups:
                partners[a], partners[b] = b, a
            clusters = dict(self.plan.clusters)
        return (ids, offsets, values, virtual, dict(self.slots), partners, clusters)

    def _publish(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        if now_ns < self.next_ns:
            self.stats['skipped'] += 1
            self._aim(now_ns)
            return
        t0 = time.perf_counter()
        ids, offsets, values, virtual, slots, partners, clusters = self._snapshot(now_ns)
        if ids:
            joints = markers.joint_positions_batch(np.stack(offsets), np.stack(values))
            good = np.all(np.isfinite(joints), axis=(1, 2))
        else:
            joints, good = np.zeros((0, 22, 3)), np.zeros(0, bool)
        keep = np.flatnonzero(good).tolist()
        view = markers.SceneView([ids[i] for i in keep], joints[keep],
                                 [virtual[i] for i in keep], slots, partners, clusters)
        # CDR bytes written with numpy (a MarkerArray where the builder fell back)
        msg = self.builder.serialize(view, self.params.config, now_ns)
        if self.builder.fallback:
            self.get_logger().warn(f'serialized markers off ({self.builder.fallback}); plain '
                                   'markers', once=True)
        self.build_ms.append((time.perf_counter() - t0) * 1000.0)
        self.drawn = len(keep)
        self.marker_pub.publish(msg)
        self.stats['published'] += 1
        cfg = self.params.config
        if cfg.cpu_budget > 0:
            # Rest long enough that this update's cost is at most cpu_budget of the interval.
            cost_ns = (time.perf_counter() - t0) * 1e9
            self.next_ns = now_ns + int(cost_ns / cfg.cpu_budget) - int(0.5e9 / cfg.rate_hz)
            # markers must outlive the (longer) interval between updates
            self.builder.lifetime_s = max(self._lifetime(cfg),
                                          LIFETIME_TICKS * (self.next_ns - now_ns) / 1e9)
        self.published_ns.append(now_ns)
        self._aim(now_ns)

    def _aim(self, now_ns: int) -> None:
        """Set the timer's next call ``frame_offset_ms`` after a due frame, an interval on."""
        cfg = self.params.config
        if self.clock is None or cfg.frame_offset_ms <= 0 or self.sim_time:
            return
        offset = int(cfg.frame_offset_ms * 1e6) % self.clock.period_ns  # whole ns (stamps)
        # the aligned instant nearest to one interval from now (and not before cpu_budget's)
        target = self.clock.aim(now_ns, int(round(1e9 / cfg.rate_hz)), offset, self.next_ns)
        self.timer.timer_period_ns = max(1_000_000, target - now_ns)
        self.timer.reset()

    def _rate_hz(self) -> float:
        """Return the recent marker update rate (Hz; rate_hz unless cpu_budget lowers it)."""
        t = list(self.published_ns)
        return (len(t) - 1) * 1e9 / (t[-1] - t[0]) if len(t) >= 2 and t[-1] > t[0] else 0.0

    def _diagnostics(self) -> None:
        ms = np.array(self.build_ms) if self.build_ms else np.zeros(1)
        real = sum(not c.virtual for c in self.chars.values())
        virtual = len(self.chars) - real
        waiting = sum(c.offsets is None for c in self.chars.values())
        subs = sum(len(c.subs) for c in self.chars.values())
        values = dict(self.stats, **self.intake.values(), characters=real, virtual=virtual,
                      drawn=self.drawn,
                      waiting_for_description=waiting, subscriptions=subs,
                      marker_rate_hz=round(self._rate_hz(), 2),
                      markers_serialized=self.builder.fallback is None,
                      build_ms_p50=round(float(np.percentile(ms, 50)), 2),
                      build_ms_p99=round(float(np.percentile(ms, 99)), 2))
        self.diag_pub.publish(conv.diagnostics(
            self.get_clock().now().to_msg(), 'visualizer', 'ok',
            f'{self.drawn} characters drawn, {self.stats["bad_messages"]} bad messages', values))

    def destroy_node(self):
        """Delete every marker and release the per-character subscriptions."""
        try:
            self.marker_pub.publish(self.builder.clear(self.get_clock().now().nanoseconds))
            # reliable: wait (briefly) until subscribers have it, or it dies with the writer
            self.marker_pub.wait_for_all_acked(Duration(seconds=CLEAR_ACK_S))
        except Exception:  # noqa: B902 - best effort while shutting down
            pass
        self.chars.close_all()
        return super().destroy_node()


def main(args: Optional[List[str]] = None) -> int:
    """
    Run the visualizer node until SIGINT or SIGTERM.

    The node handles both signals itself, as a flag the spin loop checks between callbacks
    (its one thread also runs the callbacks, so an exception raised by a handler would land
    inside one), so that the context is still valid when it leaves: its last message
    deletes every marker it drew.
    """
    # One thread: a second one only contends for the interpreter lock, and every
    # executor iteration walks the per-character subscriptions in Python once more.
    return run_node(VisualizerNode, 'visualizer', own_signals=True, args=args)
