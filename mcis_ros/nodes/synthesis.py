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
per-clip protocol of docs/ros_interfaces.md (scene state -> clusters -> decisions). A
streaming thread sleeps until each frame is due on the wall clock and publishes every real
character's frame as ``sensor_msgs/JointState``; a frame that is due but not generated is an
underrun (counted, the schedule waits). Joins and leaves
arrive as services and take effect from the next generated clip.
"""

from collections import deque
from dataclasses import dataclass
import os
import sys
import threading
import time
from typing import Deque, Dict, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcis_ros.core import paths
from mcis_ros.core.config import LiveConfig, SceneConfig
from mcis_ros.core.interaction.balance import plan_rebalance, RebalancePlan
from mcis_ros.core.interaction.remote import SceneProcess, SceneProcessError
from mcis_ros.core.interaction.scene import SceneError
from mcis_ros.core.motion.skeleton import Skeleton
from mcis_ros.core.motion.urdf import character_urdf, joint_state_names
from mcis_ros.core.sampler.clips import adapt_steps
from mcis_ros.ros import conversions as conv
from mcis_ros.ros import qos, topics
from mcis_ros.ros.params import ConfigParameters
from mcis_ros.ros.serialized import JointStateBytes, TrajectoryBytes
from mcis_ros.ros.spin import spin, teardown_guard
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory


TRAJECTORY_BURST = 4         # trajectories published back to back ...
TRAJECTORY_PAUSE_S = 0.004   # ... then a pause, so that the readers keep up


@dataclass
class _Clip:
    index: int
    start: int                      # first global frame
    length: int
    values: Dict[str, np.ndarray]   # real character -> (length, 69) joint values
    virtual: Dict[str, bool]


class _Publishers:
    """Per-character publishers, created on join and destroyed on leave."""

    def __init__(self, node: Node, cid: str, virtual: bool, urdf: str):
        self.node = node
        self.virtual = virtual
        self.names = joint_state_names(f'{cid}/')
        self.joint_states = None if virtual else node.create_publisher(
            JointState, topics.character(cid, 'joint_states'), qos.stream())
        self.trajectory = node.create_publisher(
            JointTrajectory, topics.character(cid, 'trajectory', virtual), qos.events(2))
        self.description = node.create_publisher(
            String, topics.character(cid, 'robot_description', virtual), qos.latched())
        self.description.publish(conv.string(urdf))
        # Pre-serialized messages refreshed in place (mcis_ros/ros/serialized.py): rclpy's
        # field-by-field conversion of 69 names per frame held the interpreter lock that the
        # stream thread waits for. Plain messages where the fast path is refused.
        self._state_bytes: Optional[JointStateBytes] = None
        self._trajectory_bytes: Dict[int, TrajectoryBytes] = {}
        self._fallback = False
        self.state = conv.joint_state(self.names, np.zeros(len(self.names)), 0, '')

    def joint_state(self, values: np.ndarray, stamp_ns: int, frame_id: str):
        """Return the JointState of one frame: CDR bytes, or a message on the fallback."""
        ser = self._state_bytes
        if not self._fallback and (ser is None or ser.frame_id != frame_id):
            ser = self._state_bytes = self._fast(JointStateBytes, self.names, frame_id)
        if self._fallback:
            return conv.update_joint_state(self.state, values, stamp_ns, frame_id)
        return ser.serialize(values, stamp_ns)

    def joint_trajectory(self, values: np.ndarray, start_ns: int, fps: float, frame_id: str):
        """Return the JointTrajectory of a clip: CDR bytes, or a message on the fallback."""
        ser = self._trajectory_bytes.get(len(values))
        if not self._fallback and (ser is None or ser.frame_id != frame_id or ser.fps != fps):
            ser = self._fast(TrajectoryBytes, self.names, len(values), fps, frame_id)
            self._trajectory_bytes[len(values)] = ser
        if self._fallback:
            return conv.joint_trajectory(self.names, values, start_ns, fps, frame_id)
        return ser.serialize(values, start_ns)

    def _fast(self, cls, *args):
        try:
            return cls(*args)
        except ValueError as exc:
            self.node.get_logger().warn(f'serialized fast path off ({exc}); plain messages',
                                        once=True)
            self._fallback = True
            return None

    def destroy(self) -> None:
        for pub in (self.joint_states, self.trajectory, self.description):
            if pub is not None:
                self.node.destroy_publisher(pub)


class SynthesisNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('synthesis', **kwargs)
        self.params = ConfigParameters(self, LiveConfig(), read_only=(
            'characters', 'seed', 'fps', 'model', 'threads', 'generation_niceness',
            'stream_priority', 'sample_spacing'))
        self.scene_params = ConfigParameters(self, SceneConfig(), prefix='scene.')
        live = self.params.config
        model = live.model or str(paths.find(paths.DEFAULT_MODEL))
        # The scene and the model live in a child process: generation never holds this
        # process's interpreter lock while the stream publishes (see core/interaction/remote).
        try:
            self.scene = SceneProcess(model, self.scene_params.config, live.seed,
                                      live.sample_steps, live.threads,
                                      niceness=live.generation_niceness,
                                      spacing=None if live.sample_spacing == 'model'
                                      else live.sample_spacing)
        except SceneProcessError as exc:
            raise ValueError(str(exc)) from exc
        if abs(self.scene.clip_cfg['fps'] - live.fps) > 1e-6:
            self.scene.close()
            raise ValueError(f'fps {live.fps} differs from the model frame rate '
                             f'{self.scene.clip_cfg["fps"]}')
        self.w = int(self.scene.clip_cfg['clip_frames'])
        self.scene_params.on_change = self._on_scene_config
        self.counts = (0, 0, 0)
        self.skeletons: Dict[str, Skeleton] = {}
        self.lock = threading.RLock()          # the scene
        self.buffer_lock = threading.Lock()    # the playback buffer
        self.buffer: Deque[_Clip] = deque()
        self.pubs: Dict[str, _Publishers] = {}
        self.pubs_lock = threading.Lock()
        self._tracked: Optional[List[str]] = None
        self._playing = -1
        self.last_values: Dict[str, np.ndarray] = {}
        self.stats = {'underruns': 0, 'clips': 0, 'undecided': 0, 'ignored': 0,
                      'cluster_fallbacks': 0, 'bad_messages': 0, 'late_frames': 0}
        self.clip_ms: Deque[float] = deque(maxlen=200)
        self.steps_now = self.params.config.sample_steps  # DDIM steps of the latest clip
        self.publish_delay_ms: Deque[float] = deque(maxlen=3000)
        self.stream_ms: Deque[float] = deque(maxlen=3000)  # one frame's publish loop
        self.cluster_plan: Optional[RebalancePlan] = None
        self.decisions: Dict[int, Dict[int, int]] = {}
        self.plan_event = threading.Event()
        self.decision_event = threading.Event()
        self.running = True
        self.t0_ns: Optional[int] = None
        self.next_frame = 0

        io_group = ReentrantCallbackGroup()
        self.tracked_pub = self.create_publisher(String, topics.TRACKED, qos.latched())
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
        self.streamer = threading.Thread(target=self._stream_loop, name='mcis-stream',
                                         daemon=True)
        self.worker.start()
        self.streamer.start()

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
            with self.buffer_lock:
                end = self.buffer[-1].start + self.buffer[-1].length if self.buffer else 0
            ahead = end - self.next_frame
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
        clip = _Clip(result['clip_index'], result['start_frame'],
                     len(next(iter(values.values()))), values,
                     {c: result['virtual'].get(c, False) for c in values})
        chars = self.skeletons
        self._sync_publishers(clip, chars)
        start_ns = self._frame_time_ns(clip.start)
        # Paced: a burst of every character's ~35 KB clip at once overflows Fast DDS's
        # shared-memory segment under load, and lost samples are repaired only seconds later
        # (see docs/ros_interfaces.md, "DDS transport").
        for n, (cid, v) in enumerate(values.items()):
            if n and n % TRAJECTORY_BURST == 0:
                time.sleep(TRAJECTORY_PAUSE_S)
            with self.pubs_lock:
                pubs = self.pubs.get(cid)
                if pubs is not None and (not clip.virtual[cid] or live.publish_virtual):
                    pubs.trajectory.publish(pubs.joint_trajectory(
                        v, start_ns, live.fps, live.frame_id))
        with self.buffer_lock:
            self.buffer.append(clip)
        self.stats['clips'] += 1

    def _frame_time_ns(self, frame: int) -> int:
        if self.t0_ns is None:
            # Start streaming a little after the first clip exists.
            self.t0_ns = self.get_clock().now().nanoseconds + int(0.2e9)
        return self.t0_ns + int(round(frame * 1e9 / self.params.config.fps))

    def _sync_publishers(self, clip: _Clip, chars) -> None:
        """Create publishers for the characters of a clip before it streams."""
        live = self.params.config
        with self.pubs_lock:
            for cid, virtual in clip.virtual.items():
                pubs = self.pubs.get(cid)
                if pubs is None or pubs.virtual != virtual:
                    if pubs is not None:
                        pubs.destroy()
                    urdf = character_urdf(f'{cid}/', chars[cid], live.frame_id)
                    self.pubs[cid] = _Publishers(self, cid, virtual, urdf)

    def _retire_publishers(self, clip: _Clip) -> None:
        """Destroy the publishers of characters that are not in the clip that starts now."""
        with self.pubs_lock:
            for cid in [c for c in self.pubs if c not in clip.virtual]:
                self.pubs.pop(cid).destroy()

    def _on_scene_config(self, cfg: SceneConfig) -> None:
        with self.lock:
            self.scene.set_config(cfg)

    # ------------------------------------------------------------------ streaming
    def _stream_priority(self, priority: int) -> None:
        """Put the calling (stream) thread on SCHED_FIFO ``priority``; log a refusal."""
        if priority <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (AttributeError, OSError) as exc:  # not Linux, or no CAP_SYS_NICE / rtprio
            self.get_logger().warn(f'stream_priority {priority}: SCHED_FIFO refused ({exc}); '
                                   'the stream runs with normal scheduling (docs/performance.md)')
            return
        self.get_logger().info(f'stream thread on SCHED_FIFO priority {priority}')

    def _stream_loop(self) -> None:
        """Sleep until each frame is due, then publish it (a thread: no timer phase lag)."""
        self._stream_priority(self.params.config.stream_priority)
        while self.running and rclpy.ok():
            if self.t0_ns is None:
                time.sleep(0.01)
                continue
            wait_ns = self._frame_time_ns(self.next_frame) - self.get_clock().now().nanoseconds
            if wait_ns > 0:
                time.sleep(min(wait_ns / 1e9, 0.05))
                continue
            try:
                self._stream()
            except Exception as exc:  # noqa: B902 - a failed publish must not stop the stream
                if not (self.running and rclpy.ok()):
                    return
                self.get_logger().error(f'stream: {exc!r}', throttle_duration_sec=5.0)

    def _stream(self) -> None:
        """Publish the frame that is due (wall clock); count underruns."""
        if self.t0_ns is None:
            return
        now = self.get_clock().now().nanoseconds
        due = self._frame_time_ns(self.next_frame)
        if now < due:
            return
        f = self.next_frame
        with self.buffer_lock:
            while self.buffer and self.buffer[0].start + self.buffer[0].length <= f:
                self.buffer.popleft()
            clip = self.buffer[0] if self.buffer and self.buffer[0].start <= f else None
        if clip is None:
            self.stats['underruns'] += 1
            self.t0_ns += int(round(1e9 / self.params.config.fps))  # the stream waits
            return
        self.publish_delay_ms.append((now - due) / 1e6)
        if now - due > 0.5e9 / self.params.config.fps:
            self.stats['late_frames'] += 1
        i = f - clip.start
        start = time.monotonic_ns()
        frame_id = self.params.config.frame_id
        if clip.index != self._playing:
            self._playing = clip.index
            self._retire_publishers(clip)
            real = sorted(c for c, v in clip.virtual.items() if not v)
            if real != self._tracked:
                self._tracked = real
                self.tracked_pub.publish(conv.string(' '.join(real)))
        with self.pubs_lock:
            for cid, virtual in clip.virtual.items():
                pubs = self.pubs.get(cid)
                if not virtual and pubs is not None and pubs.joint_states is not None:
                    pubs.joint_states.publish(pubs.joint_state(
                        clip.values[cid][i], due, frame_id))
        self.stream_ms.append((time.monotonic_ns() - start) / 1e6)
        self.next_frame = f + 1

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
        values = dict(self.stats, characters=real, virtual=virtual,
                      clip_compute_ms_p50=round(float(np.percentile(ms, 50)), 2),
                      clip_compute_ms_p99=round(float(np.percentile(ms, 99)), 2),
                      publish_delay_ms_p99=_p99(self.publish_delay_ms),
                      stream_publish_ms_p99=_p99(self.stream_ms),
                      next_frame=self.next_frame, worker_alive=self.worker.is_alive(),
                      sample_steps=self.steps_now)
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK if self.worker.is_alive() and not self.stats['underruns']
            else DiagnosticStatus.WARN,
            name='mcis: synthesis', hardware_id='mcis_ros',
            message=f'{real} characters, {self.stats["underruns"]} underruns',
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    def destroy_node(self):
        """Stop the worker and release every publisher."""
        self.running = False
        self.plan_event.set()
        self.decision_event.set()
        for thread in (self.worker, self.streamer):
            if thread.is_alive() and threading.current_thread() is not thread:
                thread.join(timeout=5.0)
        self.scene.close()
        with self.pubs_lock:
            for pubs in self.pubs.values():
                pubs.destroy()
            self.pubs.clear()
        return super().destroy_node()


def _p99(values) -> float:
    values = list(values)  # one atomic copy of a deque another thread appends to
    return round(float(np.percentile(values if values else [0.0], 99)), 3)


def main(args: Optional[List[str]] = None) -> int:
    """Run the synthesis node until shut down."""
    # The stream thread must get the GIL within about a millisecond of a frame's due time
    # while the worker and executor threads run Python (default switch interval: 5 ms).
    sys.setswitchinterval(0.001)
    rclpy.init(args=args)
    node = None
    try:
        node = SynthesisNode()
        executor = MultiThreadedExecutor(num_threads=3)
        executor.add_node(node)
        spin(executor, node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:
        print(f'synthesis: error: {exc}')
        return 2
    finally:
        guard = teardown_guard('synthesis')
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        guard.cancel()
    return 0
