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
The synthesis node: owns the interaction scene and the model, and the graph's services.

A worker thread has clip n+1 generated while clip n plays (``lookahead_clips`` ahead), running
the per-clip protocol of docs/ros_interfaces.md (scene state -> clusters -> decisions). Two
child processes do the per-frame work: the scene process (mcis_ros/core/interaction/remote.py)
generates each clip and sends its joint values straight to the stream process
(mcis_ros/ros/stream.py, its own ROS node ``<name>_stream``) over a pipe this node creates,
and the stream process publishes everything on the frame grid: every real character's
``sensor_msgs/JointState`` when its frame is due (a frame that is due but not generated is an
underrun: counted, the schedule waits), the tracked list, each clip's root tracks, its
motion for the whole scene (``clip_motion``) and its trajectories. This node only gets each
clip's metadata back; it publishes the latched per-character ``robot_description``, every
character's skeleton in one latched ``skeletons`` message (the visualizer's:
docs/ros_interfaces.md), the scene state and (as a fallback) the clusters, and answers the
join and leave services, which take effect from the next generated clip.

Faults (docs/ros_interfaces.md, "Faults"): after each clip, the scene process writes the
resume file: the scene at the end of its newest clip and the tail, the clips from the playing
one to that (core/interaction/resume.py). A node that starts with a fresh one goes on from it
(same characters, partners, clip counter) instead of a new scene, on the old frame grid: the
old stream process plays what it has buffered and ends (it drains), or, where it is gone, the
new stream plays the tail's frames still ahead of the clock while the generation process
starts; the scene goes on from the tail's end. A dead scene process is replaced under the
running stream (which gets the new clip pipe); a dead stream process is replaced with the
scene process, resuming the same way.
"""

from collections import deque
from dataclasses import dataclass
import threading
import time
from typing import Deque, Dict, List, Optional, Sequence, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from mcis_ros.core import paths
from mcis_ros.core.config import LiveConfig, SceneConfig
from mcis_ros.core.errors import SceneError
from mcis_ros.core.interaction import resume, wire
from mcis_ros.core.interaction.balance import plan_rebalance, RebalancePlan
from mcis_ros.core.interaction.remote import (
    Checkpoint, PRELOAD as SCENE_PRELOAD, SceneProcessError)
from mcis_ros.core.motion.skeleton import Skeleton
from mcis_ros.core.motion.urdf import character_urdf
from mcis_ros.core.processes import (
    clip_pipe, ClipValues, forkserver_pid, process_identity, warm_forkserver)
from mcis_ros.core.sampler.budget import (
    adapt_rung, capacity_refusal, ladder, Rung, rung_index)
from mcis_ros.ros import conversions as conv
from mcis_ros.ros import qos, topics
from mcis_ros.ros.children import (
    scene_start_method, start_children, start_scene, startup_notes, yield_to_scene)
from mcis_ros.ros.intake import Intake
from mcis_ros.ros.params import ConfigParameters
from mcis_ros.ros.registry import CharacterRegistry, newest_keys
from mcis_ros.ros.spin import run_node
from mcis_ros.ros.stream import START_DELAY_S, StreamProcessError, StreamSettings
import numpy as np
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from std_msgs.msg import String

# A resumed scene waits at most this long for a subscriber of its first scene state (s).
RESUME_DISCOVERY_S = 0.5
# Where each round of the per-clip protocol waits besides the step (wait_<part>_ms_p50).
WAIT_PARTS = ('plan', 'room', 'decisions', 'roots')


@dataclass
class _Queued:
    clip: int                       # clip index
    start: int                      # first global frame
    length: int
    virtual: Dict[str, bool]        # every character of the clip, real and virtual


class _Description:
    """A character's latched URDF (``robot_description``) publisher."""

    def __init__(self, node: 'SynthesisNode', cid: str, virtual: bool):
        self.node = node
        self.pub = node.create_publisher(
            String, topics.character(cid, 'robot_description', virtual), qos.latched(),
            event_callbacks=qos.quiet_publisher())  # no QoS-event handlers (ros/qos.py)
        self.pub.publish(conv.string(character_urdf(f'{cid}/', node.skeletons[cid],
                                                    node.params.config.frame_id)))

    def close(self) -> None:
        self.node.destroy_publisher(self.pub)


class SynthesisNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('synthesis', **kwargs)
        self.params = ConfigParameters(self, LiveConfig())
        self.scene_params = ConfigParameters(self, SceneConfig(), prefix='scene.')
        live = self.params.config
        if scene_start_method(live) == 'forkserver':
            # First: torch loads in the fork server while this node sets itself up.
            warm_forkserver(SCENE_PRELOAD)
        self.resume_path = resume.resume_path(live.resume_file, live.resume_max_age_s,
                                              self.get_namespace(), self.get_name())
        self.skeletons: Dict[str, Skeleton] = {}
        self.tail: List[ClipValues] = []  # the resume file's clips the stream got
        self.on_old_grid = False  # the stream goes on on the grid of the resume file's
        self.draining: List = []  # streams replaced while they had frames to play
        # Before the children: the graph discovers these while the children start.
        self.state_pub = self.create_publisher(String, topics.SCENE_STATE, qos.events())
        self.cluster_pub = self.create_publisher(String, topics.CLUSTERS, qos.latched())
        self.skeletons_pub = self.create_publisher(String, topics.SKELETONS, qos.latched())
        self.skeletons_sent: Optional[frozenset] = None  # the ids of the last skeletons sent
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self._start_children()
        self.w = int(self.scene.clip_cfg['clip_frames'])
        self.scene_params.on_change = self._on_scene_config
        self.params.on_change = lambda cfg: self.stream.configure(StreamSettings.of(cfg))
        self.counts = (0, 0, 0)
        self.lock = threading.RLock()          # the scene
        self.queued: Deque[_Queued] = deque()  # clips sent to the stream, not yet over
        self.descriptions = CharacterRegistry(  # the worker's only
            lambda cid, virtual: _Description(self, cid, virtual))
        self.stats = {'clips': 0, 'undecided': 0, 'ignored': 0, 'cluster_fallbacks': 0,
                      'bad_messages': 0, 'child_restarts': 0, 'fast_clips': 0,
                      'resumed_tail_frames': 0}
        self.resumed_clip = -1    # the clip the scene last resumed at (-1: never)
        self.fatal = False        # the worker stopped on an error
        self.intake = Intake(self, self.stats)  # the parsers of the messages it takes
        self.clip_ms: Deque[float] = deque(maxlen=200)
        # Where each round of the per-clip protocol spends its time besides the step (ms):
        # the clustering node's plan, room in the stream's buffer, the planner's decisions,
        # the clip's root tracks going out (after the resume file is written; on /diagnostics
        # as wait_<part>_ms_p50).
        self.wait_ms: Dict[str, Deque[float]] = {
            k: deque(maxlen=200) for k in WAIT_PARTS}
        self.rung = Rung(self.params.config.sample_steps)  # steps and model of the latest clip
        self.cluster_plan: Optional[RebalancePlan] = None
        self.decisions: Dict[int, Dict[int, int]] = {}
        # The planner's decisions arrive on an executor thread while the worker takes them:
        # every read-modify-write of ``decisions`` holds this (a bare dict iteration there
        # raised 'dictionary changed size during iteration' and stopped the node).
        self.decisions_lock = threading.Lock()
        self.plan_event = threading.Event()
        self.plan_lock = threading.Lock()      # cluster_plan, set by concurrent callbacks
        self.decision_event = threading.Event()
        self.running = True

        io_group = ReentrantCallbackGroup()
        self.create_subscription(String, topics.CLUSTERS, self._on_clusters, qos.latched_reader(),
                                 callback_group=io_group)
        self.create_subscription(String, topics.DECISIONS, self._on_decisions, qos.events(),
                                 callback_group=io_group)
        self.create_service(SetParameters, topics.ADD_CHARACTER, self._on_add,
                            callback_group=io_group)
        self.create_service(SetParameters, topics.REMOVE_CHARACTER, self._on_remove,
                            callback_group=io_group)
        self.create_timer(1.0, self._diagnostics, callback_group=io_group)
        self.worker = threading.Thread(target=self._work, name='mcis-synthesis', daemon=True)
        self.worker.start()

    # ------------------------------------------------------------------ generation
    def _start_children(self) -> None:
        """
        Start the two children (mcis_ros/ros/stream.py, start_children).

        The scene process generates (never holding this process's interpreter lock) and sends
        each clip's joint values over a pipe to the stream process, which publishes everything
        on the frame grid.
        """
        live = self.params.config
        self.tail, self.on_old_grid = [], False
        saved = self._saved_state(live)

        def play_tail(stream) -> None:
            # As soon as the new stream runs (the generation process takes longer): the
            # frames of the tail that are still ahead of the clock, on the old grid. The
            # old stream plays them itself if it still runs (it drains: its node died or
            # replaced it); the new one then starts where the tail ends.
            due_ns = time.time_ns() + int(START_DELAY_S * 1e9)
            try:
                clips = self._known(saved, resume.tail_clips(saved, live.fps, due_ns))
            except resume.ResumeError as exc:
                self.get_logger().warn(f'the tail of the resume file is not played: {exc}')
                return
            t0_ns, end = saved.meta.get('tail_t0_ns'), int(saved.meta['frame'])
            if t0_ns is None:
                return  # the old stream never played: the scene goes on on a new grid
            old = saved.meta.get('tail_stream')
            if clips and not (isinstance(old, list) and process_identity(int(old[0])) ==
                              tuple(old)):
                self.tail = clips
            # The old grid, from the first tail frame still due (or the tail's end: over,
            # or the old stream plays it; then later by whole frames if it is due already).
            stream.play_tail(self.tail, t0_ns, self.tail[0].start if self.tail else end,
                             {c['id']: bool(c['virtual']) for c in saved.meta['characters']
                              if 'skeleton' in c})
            self.on_old_grid = True
        self.scene, self.stream = start_children(
            self.get_namespace(), f'{self.get_name()}_stream', live,
            live.model or str(paths.find(paths.DEFAULT_MODEL)), self.scene_params.config,
            StreamSettings.of(live), on_stream=play_tail if saved is not None else None)
        for level, text in startup_notes(self.scene, self.stream, live):
            getattr(self.get_logger(), level)(text)

    def _saved_state(self, live: LiveConfig) -> Optional[resume.ResumeState]:
        """Return the resume file's state if there is one to resume from (else None)."""
        if self.resume_path is None or not self.resume_path.exists():
            return None
        try:
            return resume.load(self.resume_path, live.resume_max_age_s)
        except resume.ResumeError:
            return None  # the scene process's restore says why, and a new scene starts

    def _known(self, saved: resume.ResumeState,
               clips: Sequence[ClipValues]) -> List[ClipValues]:
        """
        Keep the characters of ``clips`` whose skeleton the state has; learn those skeletons.

        (A character that left by the tail's end is not in the state; its last frames are
        not played again.)
        """
        known = {cid for cid in {c for clip in clips for c in clip.values}
                 if f'offsets/{cid}' in saved.arrays and f'hinges/{cid}' in saved.arrays}
        for cid in known:
            self.skeletons[cid] = Skeleton(saved.arrays[f'offsets/{cid}'], name=cid,
                                           hinge_axes=saved.arrays[f'hinges/{cid}'])
        return [clip._replace(values={c: v for c, v in clip.values.items() if c in known},
                              virtual={c: v for c, v in clip.virtual.items() if c in known})
                for clip in clips]

    def _work(self) -> None:
        try:
            # Give a clustering node a moment to discover us (bounded; it is optional), before
            # the first clip of a new scene starts the stream's clock. A resumed scene's first
            # clip keeps its groups (no plan to wait for) and goes first (the streams wait
            # for it), but the state of the round after it should still reach the graph: a
            # shorter wait, usually over before it starts (the graph discovers the node while
            # its children start).
            resuming = self.resume_path is not None and self.resume_path.exists()
            if not resuming:
                self._await_subscriber(2.0)
            self._first_clip()
            if resuming:
                self._await_subscriber(RESUME_DISCOVERY_S)
            while self.running and rclpy.ok():
                try:
                    self._next_clip()
                except (StreamProcessError, SceneProcessError) as exc:
                    if not (self.running and rclpy.ok()):
                        return
                    self._restart_children(exc)
        except Exception as exc:  # noqa: B902 - report and stop the worker, not the process
            if not (self.running and rclpy.ok()):
                return  # shutting down: the context (or the scene process) went away
            self.get_logger().fatal(f'generation worker stopped: {exc!r}')
            self.running = False
            self.fatal = True
            raise

    def _await_subscriber(self, timeout_s: float) -> None:
        """Wait until the scene state has a subscriber, ``timeout_s`` at most."""
        deadline = time.monotonic() + timeout_s
        while self.state_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)

    def _first_clip(self) -> None:
        """Go on from the resume file if there is a fresh one that fits, else start anew."""
        live = self.params.config
        with self.lock:
            resumed = None
            if self.resume_path is not None and self.resume_path.exists():
                try:
                    resumed = self.scene.restore(self.resume_path, live.resume_max_age_s)
                except SceneError as exc:
                    self.get_logger().warn(f'not resumed: {exc}; a new scene starts')
            if resumed is None and (self.on_old_grid or self.stream.t0_ns is not None):
                # The stream goes on from the old scene's tail, or is the old scene's: start
                # both anew, without it.
                resume.discard(self.resume_path)
                for child in (self.stream, self.scene):
                    child.close()
                self._start_children()
            if resumed is None:
                result = self.scene.reset(live.characters, self._checkpoint())
            else:
                for clip in self.tail:  # the stream plays these first
                    self.queued.append(_Queued(clip.index, clip.start, clip.frames,
                                               dict(clip.virtual)))
                self.stats['resumed_tail_frames'] += sum(c.frames for c in self.tail)
                # The first clip of a resumed scene keeps every group (no planning round yet)
                # and is the cheapest the ladder has: the streams wait for it.
                floor = self._ladder(live)[-1]
                result = self.scene.step({}, floor.steps, floor.fast, self._checkpoint())
                self.resumed_clip = int(resumed['clip'])
                real = sorted(c for c, v in resumed['ids'].items() if not v)
                tail = sum(c.frames for c in self.tail)
                self.get_logger().info(
                    f'resumed at clip {resumed["clip"]} (frame {resumed["frame"]}) from '
                    f'{self.resume_path}: {len(real)} characters ({", ".join(real)})'
                    + (f'; {tail} frames made before the restart streamed meanwhile'
                       if tail else ''))
            self.counts = tuple(result['counts'])
        self._queue_clip(result)
        self._after_clip(result)

    def _restart_children(self, exc: Exception) -> None:
        """
        Replace dead children and resume the scene.

        A dead scene process while the stream runs: a new scene process only, its clip pipe
        handed to the stream (which goes on with what it has). Else both: a stream that
        still runs plays what it has (drains) while the new one starts.
        """
        with self.lock:
            if not (isinstance(exc, SceneProcessError) and self._restart_generation(exc)):
                self.get_logger().error(f'{exc}; restarting the generation and stream '
                                        'processes')
                if self.stream.alive:  # it plays what it has while the new one starts
                    self.stream.drain()
                    self.draining.append(self.stream)
                else:
                    self.stream.close()
                self.scene.close()
                self.queued.clear()
                self.clip_ms.clear()
                self._start_children()
            self.stats['child_restarts'] += 1
        self._first_clip()

    def _restart_generation(self, exc: Exception) -> bool:
        """Start a new scene process for the running stream; False: both must be replaced."""
        live = self.params.config
        saved = self._saved_state(live)
        if saved is None or not self.stream.alive:
            return False  # nothing to resume the stream's scene from
        self.get_logger().error(f'{exc}; restarting the generation process (the stream '
                                'goes on)')
        self.scene.close()
        last = saved.clip - 1  # the newest clip in the file: the new process goes on from it
        try:
            tail = resume.tail_clips(saved, live.fps, 0)  # all: the stream takes what it lacks
        except resume.ResumeError as err:
            self.get_logger().error(f'the tail of the resume file: {err}; restarting both')
            return False
        receiver, sender = clip_pipe()
        try:
            self.stream.take_pipe(receiver, last, tail)
            self.scene = start_scene(live, live.model or str(paths.find(paths.DEFAULT_MODEL)),
                                     self.scene_params.config, sender)
            yield_to_scene(self.stream, self.scene, live)
        except (StreamProcessError, ValueError) as err:
            sender.close()
            self.get_logger().error(f'{err}; restarting both')
            return False
        self.queued = deque(q for q in self.queued if q.clip <= last)
        self.clip_ms.clear()
        self.tail, self.on_old_grid = [], False
        return True

    def _next_clip(self) -> None:
        """One round of the per-clip protocol and the clip it generates."""
        t0 = time.perf_counter()
        target, deadline = self._planning_round()
        t1 = time.perf_counter()
        self._wait_for_room()  # the planner decides meanwhile
        t2 = time.perf_counter()
        self._await_decisions(target, deadline)
        t3 = time.perf_counter()
        for key, a, b in (('plan', t0, t1), ('room', t1, t2), ('decisions', t2, t3)):
            self.wait_ms[key].append((b - a) * 1000.0)
        if not self.running:
            return
        live = self.params.config
        rung = self._rung(live)
        with self.lock:
            with self.decisions_lock:
                plan = self.decisions.pop(self.counts[2], {})
            t0 = time.perf_counter()
            result = self.scene.step(plan, rung.steps, rung.fast, self._checkpoint())
            self.clip_ms.append((time.perf_counter() - t0) * 1000.0)
            self.counts = tuple(result['counts'])
        self.rung = Rung(int(result['steps']), bool(result['fast']))  # what it was made with
        self.stats['fast_clips'] += int(self.rung.fast)
        self.stats['undecided'] += result['undecided_clusters']
        self.stats['ignored'] += result['ignored_decisions']
        self._queue_clip(result)
        self._after_clip(result)

    def _ladder(self, live: LiveConfig) -> Tuple[Rung, ...]:
        """Return the clip settings the node may use, the most work first (budget.ladder)."""
        if not live.adaptive_steps:
            return (Rung(live.sample_steps),)
        return ladder(live.sample_steps, live.min_sample_steps, self.scene.fast_steps)

    def _rung(self, live: LiveConfig) -> Rung:
        """
        Return the DDIM steps and model of the next clip.

        Fewer steps while clips run over the budget, then the fast model; back up when there
        is room (budget.adapt_rung).
        """
        rungs = self._ladder(live)  # one rung without adaptive steps
        if not self.clip_ms:
            return rungs[0]
        return adapt_rung(rungs, self.rung, self.clip_ms[-1],
                          live.step_budget * 1000.0 * self.w / live.fps)

    def _planning_round(self) -> Tuple[int, float]:
        """
        Publish the state and take the clustering node's plan (or compute it).

        Return the clip the planner's decisions are for and the monotonic deadline for them.
        """
        live = self.params.config
        with self.lock:
            snap = self.scene.snapshot()
            self.plan_event.clear()
            self.decision_event.clear()
        self.state_pub.publish(conv.string(snap.to_json()))
        self.plan_event.wait(live.cluster_timeout_s)
        with self.lock:
            applied = False
            plan = self.cluster_plan
            if plan is not None and plan.clip == snap.clip:
                try:
                    self.scene.apply_rebalance(plan)
                    applied = True
                except SceneError as exc:
                    self.get_logger().warn(f'clustering plan rejected ({exc}); using local',
                                           throttle_duration_sec=5.0)
            if not applied:
                plan = plan_rebalance(self.scene.snapshot(), self.scene.cfg)
                self.scene.apply_rebalance(plan)
                self.stats['cluster_fallbacks'] += 1
                self.cluster_pub.publish(conv.string(plan.to_json()))
            self.counts = self.scene.counts()
            target = self.counts[2]
        return target, time.monotonic() + live.decision_timeout_s

    def _await_decisions(self, target: int, deadline: float) -> None:
        """Wait (until the deadline at most) for the planner's decisions of clip ``target``."""
        while time.monotonic() < deadline and target not in self.decisions:
            self.decision_event.wait(max(0.0, deadline - time.monotonic()))
            self.decision_event.clear()

    def _wait_for_room(self) -> None:
        """Block until fewer than ``lookahead_clips`` whole clips wait unplayed."""
        while self.running and rclpy.ok():
            if not self.stream.alive:
                raise StreamProcessError('the stream process has stopped')
            self._retire()
            end = self.queued[-1].start + self.queued[-1].length if self.queued else 0
            ahead = end - self.stream.next_frame
            if ahead <= self.params.config.lookahead_clips * self.w:
                return
            time.sleep(0.005)

    def _queue_clip(self, result) -> None:
        """Take a clip's metadata (its values went to the stream); sync the descriptions."""
        virtual = {c: bool(result['virtual'].get(c, False)) for c in result['ids']}
        self.queued.append(_Queued(int(result['clip_index']), int(result['start_frame']),
                                   int(result['frames']), virtual))
        # The skeletons of every character of the clips from the playing one on (a resumed
        # tail's among them).
        queued = {c for clip in self.queued for c in clip.virtual}
        old = self.skeletons
        self.skeletons = {c: old.get(c) or Skeleton(offsets, name=c, hinge_axes=hinges)
                          for c, (offsets, hinges) in result['skeletons'].items()}
        self.skeletons.update({c: s for c, s in old.items() if c in queued
                               and c not in self.skeletons})
        self._sync_descriptions()
        self.stats['clips'] += 1
        # The planner decides on this clip's root tracks (clip_roots, which the stream
        # publishes as the clip arrives): they are out before the next round (within a clip's
        # duration). The per-character trajectories follow, paced, while the next clip is
        # made; the previous clip's are all out first, so they never fall a clip behind.
        start = time.monotonic()
        deadline = start + self.w / self.params.config.fps
        index = int(result['clip_index'])
        while (self.stream.roots_sent <= index or self.stream.trajectories_sent < index) and \
                time.monotonic() < deadline and self.running and self.stream.alive:
            time.sleep(0.002)
        self.wait_ms['roots'].append((time.monotonic() - start) * 1000.0)

    def _sync_descriptions(self) -> None:
        """Keep descriptions of the characters of the clips from the playing one on."""
        wanted = newest_keys(clip.virtual for clip in self.queued)
        self.descriptions.sync(wanted)
        ids = frozenset(c for c in wanted if c in self.skeletons)
        if ids != self.skeletons_sent:
            self.skeletons_pub.publish(conv.string(wire.skeletons_text(
                {c: self.skeletons[c].offsets_m for c in sorted(ids)})))
            self.skeletons_sent = ids

    def _retire(self) -> None:
        """Forget played clips; a character leaves when no clip from the playing one has it."""
        frame, played = self.stream.next_frame, False
        while len(self.queued) > 1 and self.queued[1].start <= frame:
            self.queued.popleft()
            played = True
        if played:  # else the playing clip is the same as at the last call: nobody left since
            self._sync_descriptions()

    def _checkpoint(self) -> Optional[Checkpoint]:
        """
        Return the resume file to write with the next clip (None: resuming is off).

        The scene at its end and the tail: the clips from the playing one on (resume.py),
        which a restart streams again from where the clock is, so nothing made is lost. The
        scene process writes it before the clip goes to the stream: every clip a stream has
        is in the file.
        """
        if self.resume_path is None:
            return None
        self._retire()
        playing = self.queued[0].clip if self.queued else self.counts[2]
        return self.resume_path, playing, self.stream.t0_ns, self.stream.identity

    def _after_clip(self, result) -> None:
        """Reap streams that drained; say so where the resume file could not be written."""
        for stream in [s for s in self.draining if not s.proc.is_alive()]:
            stream.close()  # played what it had and ended
            self.draining.remove(stream)
        if result.get('checkpoint_error'):
            self.get_logger().warn(f'resume file {self.resume_path} not written: '
                                   f'{result["checkpoint_error"]}', throttle_duration_sec=10.0)

    def _on_scene_config(self, cfg: SceneConfig) -> None:
        with self.lock:
            self.scene.set_config(cfg)

    # ------------------------------------------------------------------ inputs
    def _on_clusters(self, msg: String) -> None:
        plan = self.intake.parse(RebalancePlan.from_json, msg.data, 'clusters message')
        if plan is None:
            return
        with self.plan_lock:  # (its reader takes every message: an older one may follow)
            current = self.cluster_plan
            if current is not None and current.clip - 8 <= plan.clip < current.clip:
                return
            self.cluster_plan = plan
        self.plan_event.set()

    def _on_decisions(self, msg: String) -> None:
        parsed = self.intake.parse(conv.parse_decisions, msg.data, 'decisions message')
        if parsed is None:
            return
        clip, decisions = parsed
        if abs(clip - self.counts[2]) > 8:  # far from the scene's clip: not for this scene
            return self.intake.refuse('decisions', 'clip far from the scene clip', str(clip))
        with self.decisions_lock:
            self.decisions[clip] = decisions
            for old in [k for k in self.decisions if k < clip - 4]:
                del self.decisions[old]
        self.decision_event.set()

    def _capacity(self) -> Optional[str]:
        """Return why joins are refused now (capacity_refusal), or None."""
        live = self.params.config
        rungs = self._ladder(live)
        floor = rungs[-1] if rung_index(rungs, self.rung) == len(rungs) - 1 else None
        return capacity_refusal(self.counts[0], live.capacity_characters, floor, self.clip_ms,
                                1000.0 * self.w / live.fps)

    def _on_add(self, request, response):
        refused = self._capacity()
        if refused:
            return conv.reply(response, False, refused)
        try:  # the request's own checks, before the scene's lock (held while a clip is made)
            cid, pose = conv.spawn_request(conv.parameter_values(request.parameters))
        except ValueError as exc:
            return conv.reply(response, False, str(exc))
        return self._change(response, lambda: self.scene.add_character(cid, pose), 'joins')

    def _on_remove(self, request, response):
        try:
            cid = conv.remove_request(conv.parameter_values(request.parameters))
        except ValueError as exc:
            return conv.reply(response, False, str(exc))
        return self._change(response, lambda: self.scene.remove_character(cid) or cid, 'leaves')

    def _change(self, response, change, verb: str):
        """
        Join or leave (``change()`` returns the id), rebalance; answer the service call.

        The scene's checks (a taken or unknown id, a full scene, a pose beyond the spawn
        radius) run under its lock, so their refusals wait for the clip in progress.
        """
        try:
            with self.lock:
                cid = change()
                plan = self.scene.rebalance()
                self.counts = self.scene.counts()
        except (ValueError, SceneError, SceneProcessError) as exc:
            return conv.reply(response, False, str(exc))
        self.cluster_pub.publish(conv.string(plan.to_json()))
        self.get_logger().info(f'character {cid} {verb}')
        return conv.reply(response, True, f'id={cid}')

    # ------------------------------------------------------------------ diagnostics
    def _diagnostics(self) -> None:
        ms = np.array(list(self.clip_ms) or [0.0])  # list(): one copy under the GIL
        real, virtual, _ = self.counts
        stream, full = self.stream.counters(), self._capacity()
        values = dict(self.stats, **stream, **self.intake.values(), characters=real,
                      virtual=virtual, at_capacity=full or '',
                      clip_compute_ms_p50=round(float(np.percentile(ms, 50)), 2),
                      clip_compute_ms_p99=round(float(np.percentile(ms, 99)), 2),
                      **{f'wait_{k}_ms_p50': round(float(np.median(v)), 2) if v else 0.0
                         for k, v in ((k, list(d)) for k, d in self.wait_ms.items())},
                      next_frame=self.stream.next_frame, worker_alive=self.worker.is_alive(),
                      sample_steps=self.rung.steps, fast_model_active=self.rung.fast,
                      fast_model_steps=self.scene.fast_steps or 0,
                      model_backend=self.scene.backend,
                      resumed_clip=self.resumed_clip,
                      # the node's child processes, for whoever pins, renices or profiles them
                      generation_pid=self.scene.pid, stream_pid=self.stream.pid,
                      forkserver_pid=forkserver_pid() or 0)
        healthy = self.worker.is_alive() and stream['stream_alive']
        self.diag_pub.publish(conv.diagnostics(
            self.get_clock().now().to_msg(), 'synthesis',
            ('ok' if not stream['underruns'] else 'warn') if healthy else 'error',
            f'{real} characters, {stream["underruns"]} underruns'
            + ('' if stream['stream_alive'] else ', stream process stopped')
            + (f', {full}' if full else ''), values))

    def destroy_node(self):
        """Stop the worker and release every publisher."""
        self.running = False
        self.plan_event.set()
        self.decision_event.set()
        if self.worker.is_alive() and threading.current_thread() is not self.worker:
            self.worker.join(timeout=5.0)
        for stream in [self.stream] + self.draining:
            stream.close()
        self.scene.close()
        if not self.worker.is_alive():
            self.descriptions.close_all()
        if not self.fatal:
            resume.discard(self.resume_path)  # a scene that stopped cleanly is not resumed
        return super().destroy_node()


def main(args: Optional[List[str]] = None) -> int:
    """Run the synthesis node until shut down."""
    # The executor threads (the clustering plan, the decisions) must get the interpreter lock
    # within a millisecond or so while other threads of the node run Python: with the default
    # switch interval (5 ms) the plan missed cluster_timeout_s in 2 of 3 runs of
    # test/ros/test_loop.py, with 1 ms in none of 3.
    return run_node(SynthesisNode, 'synthesis', threads=3, switch_interval_s=0.001, args=args)
