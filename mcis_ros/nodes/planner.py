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
The planner node: decides a pairing for every 4-character cluster, once per clip.

Step 4 of the per-clip loop in docs/ros_interfaces.md. For each plan on the latched
``clusters`` topic (``clip`` = n) the node holds the last clip of every cluster member: the
root tracks of ``clip_roots`` (one ``MultiDOFJointTrajectory`` per clip with every
character's pelvis pose, real and virtual; mcis_ros/ros/roots.py), read from its CDR bytes.
One subscription whatever the scene's size, so joins and leaves create and destroy nothing
here. A cluster is decided once all four members hold the same, newest clip (same
``header.stamp``) that is newer than the clip used for the previous plan:

- ``learned``: ``LearnedPlanner.decide`` on the members' pelvis tracks (the shipped planner
  unless ``planner`` names one; the node does not start without a planner file);
- ``random``: uniform over the three pairings (seeded);
- ``keep``: the pairing the plan's groups already form.

``decisions`` is published once per plan, as soon as every cluster is decided or after
``decision_wait_s`` with the decided ones (the synthesis node keeps the groups of the others).
Apart from the learned planner's diversity memory the node holds no state across clips. Every
message is parsed strictly (``wire.py``; a plan must also be decidable, :func:`parse_plan`);
a plan far ahead of the last ``scene_state`` is dropped, one a few clips behind the current
plan is stale, one far behind becomes the reference (docs/ros_interfaces.md, Validation).
``/diagnostics`` reports decisions per clip, the act time per cluster (the learned policy's
pelvis tracks are taken as each clip_roots message arrives, off the plan -> decision path,
``roots_ms_p50``), members missing at the timeout and bad messages.
"""

from collections import deque
from dataclasses import dataclass
import time
from typing import Deque, Dict, FrozenSet, List, Optional, Sequence

from diagnostic_msgs.msg import DiagnosticArray
from mcis_ros.core.config import PlannerNodeConfig
from mcis_ros.core.interaction.balance import RebalancePlan, SceneSnapshot
from mcis_ros.core.interaction.clustering import pairing_index
from mcis_ros.core.interaction.wire import MessageError
from mcis_ros.core.planner.policy import load_learned
from mcis_ros.ros import conversions as conv
from mcis_ros.ros import qos, topics
from mcis_ros.ros.intake import Intake
from mcis_ros.ros.params import ConfigParameters
from mcis_ros.ros.roots import clip_roots_from_cdr
from mcis_ros.ros.spin import run_node
import numpy as np
from rclpy.node import Node
from std_msgs.msg import String
from trajectory_msgs.msg import MultiDOFJointTrajectory

# A plan at most this many clips behind the current one is stale (dropped); farther behind, it
# is taken (the clip counter restarted, or the current plan came from far ahead).
STALE_CLIPS = 8


@dataclass
class _Track:
    """The last clip of one character."""

    stamp_ns: int
    frames: int
    fps: float
    pelvis_xz: Optional[np.ndarray] = None   # (F, 2) motion frame, m (learned policy only)
    heading: Optional[np.ndarray] = None     # (F,) rad


def check_plan(plan: RebalancePlan) -> None:
    """Raise ValueError unless every cluster is four distinct ids forming two plan groups."""
    for k, members in plan.clusters.items():
        if len(set(members)) != 4 or pairing_index(members, plan.groups) < 0:
            raise MessageError('clusters', 'a cluster is not two groups of the plan',
                               f'cluster {k} {list(members)}')


def parse_plan(text: str) -> RebalancePlan:
    """Return the plan of a clusters message that the planner can decide; ValueError if not."""
    plan = RebalancePlan.from_json(text)
    check_plan(plan)
    return plan


class PlannerNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('planner', **kwargs)
        self.params = ConfigParameters(self, PlannerNodeConfig())
        cfg = self.params.config
        self.policy = cfg.policy
        self.learned = load_learned(cfg.planner, how=(
            'pass -p planner:=<stem>, or use -p policy:=random or -p policy:=keep')) \
            if cfg.policy == 'learned' else None
        self.rng = np.random.default_rng(cfg.seed)
        self.tracks: Dict[str, _Track] = {}     # id -> its clip of the last clip_roots
        self.newest_ns = -1                     # newest clip stamp received
        self.floor_ns = -1                      # clip stamp used for the previous plan
        self.used_ns = -1                       # clip stamp used for the current plan
        self.plan: Optional[RebalancePlan] = None
        self.scene_clip: Optional[int] = None   # clip of the last scene_state
        self.plan_text = ''
        self.pending: Dict[int, Sequence[str]] = {}
        self.decided: Dict[int, int] = {}
        self.stats = {'plans': 0, 'published': 0, 'decisions': 0, 'timeouts': 0,
                      'missing_members': 0, 'bad_messages': 0, 'stale_plans': 0}
        self.intake = Intake(self, self.stats)
        self.last = {'clip': -1, 'clusters': 0, 'decisions': 0, 'missing': 0}
        self.act_ms: Deque[float] = deque(maxlen=500)
        self.roots_ms: Deque[float] = deque(maxlen=500)
        self.decision_pub = self.create_publisher(String, topics.DECISIONS, qos.events())
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self.create_subscription(String, topics.SCENE_STATE, self._on_scene_state, qos.events())
        self.create_subscription(String, topics.CLUSTERS, self._on_clusters,
                                 qos.latched_reader())
        # Depth 8: a clip's message must not be replaced by a later one before it is taken
        # (beside busy processes, 1 of 44 was so with depth 2 while bad ones came 5 a second).
        self.create_subscription(MultiDOFJointTrajectory, topics.CLIP_ROOTS, self._on_roots,
                                 qos.events(8), raw=True)
        self.wait_timer = self.create_timer(cfg.decision_wait_s, self._on_wait_over)
        self.wait_timer.cancel()
        self.create_timer(1.0, self._diagnostics)

    # ------------------------------------------------------------------ inputs
    def _on_scene_state(self, msg: String) -> None:
        """Learn the scene's clip (a plan far ahead of it is refused)."""
        snap = self.intake.parse(SceneSnapshot.from_json, msg.data, 'scene_state message')
        if snap is not None:
            self.scene_clip = snap.clip

    def _on_clusters(self, msg: String) -> None:
        plan = self.intake.parse(parse_plan, msg.data, 'clusters message')
        if plan is None:
            return
        if self.scene_clip is not None and plan.clip > self.scene_clip + STALE_CLIPS:
            return self.intake.refuse('clusters', 'clip far ahead of the scene state',
                                      str(plan.clip))
        if self.plan is not None:
            # A plan a few clips behind is stale; one far behind (a restarted synthesis node,
            # or after a plan from far ahead) becomes the reference, so none leaves us deaf.
            if self.plan.clip - STALE_CLIPS <= plan.clip < self.plan.clip:
                self.stats['stale_plans'] += 1
                return
            if msg.data == self.plan_text:
                return  # the same plan again (e.g. latched from a second publisher)
            if plan.clip > self.plan.clip:
                self.floor_ns = max(self.floor_ns, self.used_ns)
        self.stats['plans'] += 1
        self.plan, self.plan_text = plan, msg.data
        self.pending = dict(plan.clusters)
        self.decided = {}
        self.used_ns = -1
        if self.learned is not None:
            live = {frozenset(m) for m in plan.clusters.values()}
            for key in [k for k in self.learned.memory if k not in live]:
                del self.learned.memory[key]
        self.wait_timer.reset()
        self._try_decide()

    def _on_roots(self, data: bytes) -> None:
        t0 = time.perf_counter()
        try:
            roots = clip_roots_from_cdr(data)
        except ValueError as exc:
            self.intake.drop(f'{topics.CLIP_ROOTS} message', exc)
            return
        # The learned policy's features are taken here, off the plan -> decision path.
        frames = roots.poses.shape[1]
        if self.learned is not None:
            self.tracks = {c: _Track(roots.stamp_ns, frames, roots.fps, xz, hd)
                           for c, (xz, hd) in roots.tracks().items()}
        else:
            self.tracks = {c: _Track(roots.stamp_ns, frames, roots.fps) for c in roots.ids}
        self.roots_ms.append((time.perf_counter() - t0) * 1000.0)
        self.newest_ns = max(self.newest_ns, roots.stamp_ns)
        if self.pending:
            self._try_decide()

    def _track(self, member: str) -> Optional[_Track]:
        """Return ``member``'s clip in the last clip_roots message, if it had one."""
        return self.tracks.get(member)

    # ------------------------------------------------------------------ decisions
    def _clip_of(self, members: Sequence[str]) -> Optional[List[_Track]]:
        """Return the members' tracks if all four hold the same, newest, fresh clip."""
        tracks = [self._track(c) for c in members]
        if any(t is None for t in tracks):
            return None
        stamp = tracks[0].stamp_ns
        if stamp != self.newest_ns or stamp <= self.floor_ns or \
                any(t.stamp_ns != stamp or t.frames != tracks[0].frames for t in tracks):
            return None
        return tracks

    def _fresh(self, member: str) -> bool:
        track = self._track(member)
        return track is not None and track.stamp_ns == self.newest_ns > self.floor_ns

    def _try_decide(self) -> None:
        for k, members in list(self.pending.items()):
            tracks = self._clip_of(members)
            if tracks is None:
                continue
            t0 = time.perf_counter()
            self.decided[k] = self._decide(members, tracks)
            self.act_ms.append((time.perf_counter() - t0) * 1000.0)
            self.used_ns = max(self.used_ns, tracks[0].stamp_ns)
            del self.pending[k]
        if not self.pending:
            self._publish()

    def _decide(self, members: Sequence[str], tracks: List[_Track]) -> int:
        current = pairing_index(members, self.plan.groups)
        if self.policy == 'keep':
            return current
        if self.policy == 'random':
            return int(self.rng.integers(3))
        xz = np.stack([t.pelvis_xz for t in tracks])   # (4, F, 2)
        hd = np.stack([t.heading for t in tracks])     # (4, F)
        key: FrozenSet[str] = frozenset(members)
        return self.learned.decide(key, xz, hd, tracks[0].fps, current)

    def _on_wait_over(self) -> None:
        self.wait_timer.cancel()
        if self.plan is None or not self.pending:
            return
        self.stats['timeouts'] += 1
        missing = {c for m in self.pending.values() for c in m if not self._fresh(c)}
        self.stats['missing_members'] += len(missing)
        self.get_logger().warn(
            f'clip {self.plan.clip}: {len(self.pending)} cluster(s) undecided, no fresh clip '
            f'of {sorted(missing)}', throttle_duration_sec=5.0)
        self.pending = {}
        self._publish(missing=len(missing))

    def _publish(self, missing: int = 0) -> None:
        self.wait_timer.cancel()
        plan = self.plan
        self.decision_pub.publish(conv.string(
            conv.decisions_json(plan.clip, self.decided, self.policy)))
        self.last.update(clip=plan.clip, clusters=len(plan.clusters),
                         decisions=len(self.decided), missing=missing)
        self.stats['published'] += 1
        self.stats['decisions'] += len(self.decided)

    # ------------------------------------------------------------------ diagnostics
    def _diagnostics(self) -> None:
        ms = np.array(self.act_ms) if self.act_ms else np.zeros(1)
        roots_ms = np.array(self.roots_ms) if self.roots_ms else np.zeros(1)
        values = dict(self.stats, **self.intake.values(), policy=self.policy,
                      clip=self.last['clip'],
                      scene_clip=-1 if self.scene_clip is None else self.scene_clip,
                      clusters=self.last['clusters'], decisions_last=self.last['decisions'],
                      missing_last=self.last['missing'],
                      act_ms_p50=round(float(np.percentile(ms, 50)), 3),
                      act_ms_p99=round(float(np.percentile(ms, 99)), 3),
                      act_ms_max=round(float(ms.max()), 3),
                      roots_ms_p50=round(float(np.percentile(roots_ms, 50)), 3))
        undecided = self.last['clusters'] - self.last['decisions']
        self.diag_pub.publish(conv.diagnostics(
            self.get_clock().now().to_msg(), 'planner', 'warn' if undecided else 'ok',
            f'clip {self.last["clip"]}: {self.last["decisions"]}/{self.last["clusters"]} '
            f'clusters decided ({self.policy})', values))


def main(args: Optional[List[str]] = None) -> int:
    """Run the planner node until shut down."""
    return run_node(PlannerNode, 'planner', args=args)


if __name__ == '__main__':
    raise SystemExit(main())
