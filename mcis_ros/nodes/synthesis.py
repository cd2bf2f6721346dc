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
The synthesis node: owns the interaction scene and the model, streams every character.

A worker thread generates clip n+1 while clip n plays (``lookahead_clips`` ahead), running the
per-clip protocol of docs/ros_interfaces.md (scene state -> clusters -> decisions), and
publishes each clip's trajectories. The stream process (mcis_ros/ros/stream.py, a child with
its own ROS node ``<name>_stream``) sleeps until each frame is due on the wall clock and
publishes every real character's frame as ``sensor_msgs/JointState``; a frame that is due but
not generated is an underrun (counted, the schedule waits). Joins and leaves arrive as
services and take effect from the next generated clip.
"""

from collections import deque
from dataclasses import dataclass
import threading
import time
from typing import Deque, Dict, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcis_ros.core import paths
from mcis_ros.core.config import (
    LiveConfig, sampler_spacing, SceneConfig, TRAJECTORY_LEAD_MS)
from mcis_ros.core.interaction.balance import plan_rebalance, RebalancePlan
from mcis_ros.core.interaction.remote import SceneProcess, SceneProcessError
from mcis_ros.core.interaction.scene import SceneError
from mcis_ros.core.motion.skeleton import Skeleton
from mcis_ros.core.motion.urdf import character_urdf, joint_state_names
from mcis_ros.core.sampler.clips import adapt_steps
from mcis_ros.ros import conversions as conv
from mcis_ros.ros import qos, topics
from mcis_ros.ros.params import ConfigParameters
from mcis_ros.ros.serialized import CharacterMessages
from mcis_ros.ros.spin import run_node
from mcis_ros.ros.stream import StreamProcess, StreamProcessError, time_to_open_ns
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory


TRAJECTORY_BURST = 4         # trajectories published back to back ...
TRAJECTORY_PAUSE_S = 0.004   # ... then a pause, so that the readers keep up


@dataclass
class _Queued:
    start: int                      # first global frame
    length: int
    ids: frozenset                  # every character of the clip, real and virtual


class _Publishers:
    """Per-character trajectory and description publishers (joint states: the stream)."""

    def __init__(self, node: Node, cid: str, virtual: bool, urdf: str):
        self.node = node
        self.virtual = virtual
        self.names = joint_state_names(f'{cid}/')
        quiet = qos.quiet_publisher()  # no QoS-event handlers (mcis_ros/ros/qos.py)
        self.trajectory = node.create_publisher(
            JointTrajectory, topics.character(cid, 'trajectory', virtual), qos.events(2),
            event_callbacks=quiet)
        self.description = node.create_publisher(
            String, topics.character(cid, 'robot_description', virtual), qos.latched(),
            event_callbacks=quiet)
        self.description.publish(conv.string(urdf))
        # Pre-serialized messages refreshed in place (mcis_ros/ros/serialized.py): rclpy's
        # field-by-field conversion of 30 points of 69 joints takes 5 times as long.
        self.messages = CharacterMessages(self.names, lambda reason: node.get_logger().warn(
            f'serialized fast path off ({reason}); plain messages', once=True))

    def destroy(self) -> None:
        for pub in (self.trajectory, self.description):
            self.node.destroy_publisher(pub)


class SynthesisNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('synthesis', **kwargs)
        self.params = ConfigParameters(self, LiveConfig())
        self.scene_params = ConfigParameters(self, SceneConfig(), prefix='scene.')
        live = self.params.config
        model = live.model or str(paths.find(paths.DEFAULT_MODEL))
        # The scene and the model live in a child process: generation never holds this
        # process's interpreter lock while the stream publishes (see core/interaction/remote).
        try:
            self.scene = SceneProcess(model, self.scene_params.config, live.seed,
                                      live.sample_steps, live.threads,
                                      niceness=live.generation_niceness,
                                      policy=live.generation_policy,
                                      backend=live.model_backend,
                                      spacing=sampler_spacing(live.sample_spacing))
        except SceneProcessError as exc:
            raise ValueError(str(exc)) from exc
        if abs(self.scene.clip_cfg['fps'] - live.fps) > 1e-6:
            self.scene.close()
            raise ValueError(f'fps {live.fps} differs from the model frame rate '
                             f'{self.scene.clip_cfg["fps"]}')
        self.get_logger().info(f'denoiser on {self.scene.backend} '
                               f'(model_backend {live.model_backend})')
        if self.scene.policy_refused:
            self.get_logger().warn(f'generation_policy {self.scene.policy_refused}; the '
                                   'generation process runs with normal scheduling')
        # The joint-state stream: a process of its own, so that a due frame never waits for
        # this process's interpreter lock (mcis_ros/ros/stream.py).
        try:
            self.stream = StreamProcess(self.get_namespace(), f'{self.get_name()}_stream',
                                        live.fps, live.stream_priority)
        except StreamProcessError as exc:
            self.scene.close()
            raise ValueError(str(exc)) from exc
        if self.stream.fifo_refused:
            self.get_logger().warn(
                f'stream_priority {live.stream_priority}: SCHED_FIFO refused '
                f'({self.stream.fifo_refused}); the stream runs with normal scheduling '
                '(docs/ros_interfaces.md, "Stream timing")')
        elif live.stream_priority:
            self.get_logger().info(f'stream on SCHED_FIFO priority {live.stream_priority}')
        self.w = int(self.scene.clip_cfg['clip_frames'])
        if live.generation_yield_ms > 0:
            # While a whole clip is buffered, generation can spare a few ms of each frame.
            self.stream.yield_to(self.scene.pid, live.generation_yield_ms, self.w)
        self.scene_params.on_change = self._on_scene_config
        self.counts = (0, 0, 0)
        self.skeletons: Dict[str, Skeleton] = {}
        self.lock = threading.RLock()          # the scene
        self.queued: Deque[_Queued] = deque()  # clips handed to the stream, not yet over
        self.pubs: Dict[str, _Publishers] = {}
        self.pubs_lock = threading.Lock()
        self.last_values: Dict[str, np.ndarray] = {}
        self.stats = {'clips': 0, 'undecided': 0, 'ignored': 0, 'cluster_fallbacks': 0,
                      'bad_messages': 0, 'trajectory_holds': 0}
        self.clip_ms: Deque[float] = deque(maxlen=200)
        self.steps_now = self.params.config.sample_steps  # DDIM steps of the latest clip
        self.cluster_plan: Optional[RebalancePlan] = None
        self.decisions: Dict[int, Dict[int, int]] = {}
        self.plan_event = threading.Event()
        self.decision_event = threading.Event()
        self.running = True
        self.t0_ns: Optional[int] = None       # frame 0's wall time until the stream has it

        io_group = ReentrantCallbackGroup()
        self.state_pub = self.create_publisher(String, topics.SCENE_STATE, qos.events())
        self.cluster_pub = self.create_publisher(String, topics.CLUSTERS, qos.latched())
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self.create_subscription(String, topics.CLUSTERS, self._on_clusters, qos.latched(),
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
    def _work(self) -> None:
        try:
            with self.lock:
                result = self.scene.reset(self.params.config.characters)
                self.counts = tuple(result['counts'])
            # Give a clustering node a moment to discover us (bounded; it is optional).
            deadline = time.monotonic() + 2.0
            while self.state_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
            self._buffer_clip(result)
            while self.running and rclpy.ok():
                target, deadline = self._planning_round()
                self._wait_for_room()  # the planner decides meanwhile
                self._await_decisions(target, deadline)
                if not self.running:
                    break
                live = self.params.config
                steps = self._steps(live)
                with self.lock:
                    plan = self.decisions.pop(self.counts[2], {})
                    t0 = time.perf_counter()
                    result = self.scene.step(plan, steps)
                    self.clip_ms.append((time.perf_counter() - t0) * 1000.0)
                    self.counts = tuple(result['counts'])
                self.stats['undecided'] += result['undecided_clusters']
                self.stats['ignored'] += result['ignored_decisions']
                self._buffer_clip(result)
        except Exception as exc:  # noqa: B902 - report and stop the worker, not the process
            if not (self.running and rclpy.ok()):
                return  # shutting down: the context (or the scene process) went away
            self.get_logger().fatal(f'generation worker stopped: {exc!r}')
            self.running = False
            raise

    def _steps(self, live: LiveConfig) -> int:
        """Return the DDIM steps of the next clip (fewer while clips run over the budget)."""
        if not live.adaptive_steps or not self.clip_ms:
            self.steps_now = live.sample_steps
        else:
            self.steps_now = adapt_steps(self.steps_now, self.clip_ms[-1],
                                         live.step_budget * 1000.0 * self.w / live.fps,
                                         live.min_sample_steps, live.sample_steps)
        return self.steps_now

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
            self._retire_publishers()
            end = self.queued[-1].start + self.queued[-1].length if self.queued else 0
            ahead = end - self.stream.next_frame
            if ahead <= self.params.config.lookahead_clips * self.w:
                return
            time.sleep(0.005)

    def _buffer_clip(self, result) -> None:
        """Queue a generated clip (joint values from the scene process), publish trajectories."""
        live = self.params.config
        values: Dict[str, np.ndarray] = {}
        for cid, (offsets, hinges) in result['skeletons'].items():
            if cid not in self.skeletons:
                self.skeletons[cid] = Skeleton(offsets, name=cid, hinge_axes=hinges)
        for cid, v in result['values'].items():
            values[cid] = conv.unwrap_continuous(v, self.last_values.get(cid))
            self.last_values[cid] = values[cid][-1]
        self.last_values = {c: v for c, v in self.last_values.items() if c in values}
        self.skeletons = {c: sk for c, sk in self.skeletons.items() if c in values}
        virtual = {c: bool(result['virtual'].get(c, False)) for c in values}
        start, length = int(result['start_frame']), len(next(iter(values.values())))
        self._sync_publishers(virtual, self.skeletons)
        start_ns = self._frame_time_ns(start)
        self.stream.queue(result['clip_index'], start, length, self.t0_ns,
                          {c: v for c, v in values.items() if not virtual[c]}, live.frame_id)
        self.queued.append(_Queued(start, length, frozenset(values)))
        # Paced: a burst of every character's ~35 KB clip at once overflows Fast DDS's
        # shared-memory segment under load, and lost samples are repaired only seconds later
        # (see docs/ros_interfaces.md, "DDS transport").
        # And held back around each due frame (trajectory_quiet_ms): readers take a core for a
        # burst, which the frame's subscribers need then.
        for n, (cid, v) in enumerate(values.items()):
            if n and n % TRAJECTORY_BURST == 0:
                time.sleep(TRAJECTORY_PAUSE_S)
            if n % TRAJECTORY_BURST == 0:
                self._hold_for_frame(live)
            with self.pubs_lock:
                pubs = self.pubs.get(cid)
                if pubs is not None and (not virtual[cid] or live.publish_virtual):
                    pubs.trajectory.publish(pubs.messages.joint_trajectory(
                        v, start_ns, live.fps, live.frame_id))
        self.stats['clips'] += 1

    def _hold_for_frame(self, live: LiveConfig) -> None:
        """Sleep while a due frame is near (``trajectory_quiet_ms``, LiveConfig)."""
        hold = time_to_open_ns(time.time_ns(), self.stream.t0_ns, 1e9 / live.fps,
                               TRAJECTORY_LEAD_MS * 1e6, live.trajectory_quiet_ms * 1e6)
        if hold > 0:
            self.stats['trajectory_holds'] += 1
            time.sleep(hold / 1e9)

    def _frame_time_ns(self, frame: int) -> int:
        """Return the wall time (ns) a frame is due: the stream's schedule, after underruns."""
        t0 = self.stream.t0_ns
        if t0 is None:
            if self.t0_ns is None:
                # Start streaming a little after the first clip exists.
                self.t0_ns = time.time_ns() + int(0.2e9)
            t0 = self.t0_ns
        return t0 + int(round(frame * 1e9 / self.params.config.fps))

    def _sync_publishers(self, virtual: Dict[str, bool], chars) -> None:
        """Create publishers for the characters of a clip before it streams."""
        live = self.params.config
        with self.pubs_lock:
            for cid, is_virtual in virtual.items():
                pubs = self.pubs.get(cid)
                if pubs is None or pubs.virtual != is_virtual:
                    if pubs is not None:
                        pubs.destroy()
                    urdf = character_urdf(f'{cid}/', chars[cid], live.frame_id)
                    self.pubs[cid] = _Publishers(self, cid, is_virtual, urdf)

    def _retire_publishers(self) -> None:
        """Destroy the publishers of characters in no clip from the one now playing on."""
        frame, played = self.stream.next_frame, False
        while len(self.queued) > 1 and self.queued[1].start <= frame:
            self.queued.popleft()
            played = True
        if not played:
            return  # the playing clip is the same as at the last call: nobody left since
        keep = set().union(*(q.ids for q in self.queued))
        with self.pubs_lock:
            for cid in [c for c in self.pubs if c not in keep]:
                self.pubs.pop(cid).destroy()

    def _on_scene_config(self, cfg: SceneConfig) -> None:
        with self.lock:
            self.scene.set_config(cfg)

    # ------------------------------------------------------------------ inputs
    def _on_clusters(self, msg: String) -> None:
        try:
            plan = RebalancePlan.from_json(msg.data)
        except ValueError as exc:
            self.stats['bad_messages'] += 1
            self.get_logger().warn(f'ignoring clusters message: {exc}', throttle_duration_sec=5.0)
            return
        self.cluster_plan = plan
        self.plan_event.set()

    def _on_decisions(self, msg: String) -> None:
        try:
            clip, decisions = conv.parse_decisions(msg.data)
        except ValueError as exc:
            self.stats['bad_messages'] += 1
            self.get_logger().warn(f'ignoring decisions message: {exc}',
                                   throttle_duration_sec=5.0)
            return
        self.decisions[clip] = decisions
        for old in [k for k in self.decisions if k < clip - 4]:
            del self.decisions[old]
        self.decision_event.set()

    def _reply(self, response, ok: bool, reason: str):
        response.results = [SetParametersResult(successful=ok, reason=reason)]
        return response

    def _on_add(self, request, response):
        try:
            cid, pose = conv.spawn_request(conv.parameter_values(request.parameters))
            with self.lock:
                new_id = self.scene.add_character(cid, pose)
                plan = self.scene.rebalance()
                self.counts = self.scene.counts()
        except (ValueError, SceneError, SceneProcessError) as exc:
            return self._reply(response, False, str(exc))
        self.cluster_pub.publish(conv.string(plan.to_json()))
        self.get_logger().info(f'character {new_id} joins')
        return self._reply(response, True, f'id={new_id}')

    def _on_remove(self, request, response):
        values = conv.parameter_values(request.parameters)
        cid = values.get('id')
        if set(values) != {'id'} or not isinstance(cid, str):
            return self._reply(response, False, 'remove_character needs one string parameter id')
        try:
            with self.lock:
                self.scene.remove_character(cid)
                plan = self.scene.rebalance()
                self.counts = self.scene.counts()
        except (SceneError, SceneProcessError) as exc:
            return self._reply(response, False, str(exc))
        self.cluster_pub.publish(conv.string(plan.to_json()))
        self.get_logger().info(f'character {cid} leaves')
        return self._reply(response, True, f'id={cid}')

    # ------------------------------------------------------------------ diagnostics
    def _diagnostics(self) -> None:
        ms = np.array(self.clip_ms) if self.clip_ms else np.zeros(1)
        real, virtual, _ = self.counts
        stream = self.stream.counters()
        values = dict(self.stats, **stream, characters=real, virtual=virtual,
                      clip_compute_ms_p50=round(float(np.percentile(ms, 50)), 2),
                      clip_compute_ms_p99=round(float(np.percentile(ms, 99)), 2),
                      next_frame=self.stream.next_frame, worker_alive=self.worker.is_alive(),
                      sample_steps=self.steps_now, model_backend=self.scene.backend,
                      # the node's child processes, for whoever pins, renices or profiles them
                      generation_pid=self.scene.pid, stream_pid=self.stream.pid)
        healthy = self.worker.is_alive() and stream['stream_alive']
        if not stream['stream_alive']:
            # A stream that died while it held generation (yielding) would leave it stopped
            # and the worker waiting on it; close() continues it as well.
            self.scene.resume()
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK if healthy and not stream['underruns']
            else DiagnosticStatus.WARN if healthy else DiagnosticStatus.ERROR,
            name='mcis: synthesis', hardware_id='mcis_ros',
            message=f'{real} characters, {stream["underruns"]} underruns'
            + ('' if stream['stream_alive'] else ', stream process stopped'),
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    def destroy_node(self):
        """Stop the worker and release every publisher."""
        self.running = False
        self.plan_event.set()
        self.decision_event.set()
        if self.worker.is_alive() and threading.current_thread() is not self.worker:
            self.worker.join(timeout=5.0)
        self.stream.close()
        self.scene.close()
        with self.pubs_lock:
            for pubs in self.pubs.values():
                pubs.destroy()
            self.pubs.clear()
        return super().destroy_node()


def main(args: Optional[List[str]] = None) -> int:
    """Run the synthesis node until shut down."""
    # The executor threads (the clustering plan, the decisions) must get the interpreter lock
    # within a millisecond or so while other threads of the node run Python: with the default
    # switch interval (5 ms) the plan missed cluster_timeout_s in 2 of 3 runs of
    # test/ros/test_loop.py, with 1 ms in none of 3.
    return run_node(SynthesisNode, 'synthesis', threads=3, switch_interval_s=0.001, args=args)
