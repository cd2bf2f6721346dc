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

"""The stream process: frames, root tracks and trajectories on the wall-clock grid."""

import multiprocessing as mp
import subprocess
import sys
import time

from mcis_ros.core.motion.urdf import joint_state_names
from mcis_ros.core.processes import clip_pipe, ClipSender, ClipValues, forkserver_pid, \
    warm_forkserver
from mcis_ros.ros import conversions as conv
from mcis_ros.ros import qos, topics
from mcis_ros.ros.clip_motion import clip_motion_from_cdr
from mcis_ros.ros.roots import clip_roots_from_cdr, root_poses
from mcis_ros.ros.stream import StreamProcess, StreamSettings
import numpy as np
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

FPS = 30.0
FRAMES = 6


def _clip(ids, rng, frames=FRAMES):
    return {c: rng.normal(size=(frames, 69)) for c in ids}


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec


def test_frames_trajectories_stamps_values_tracked_and_retired_publishers(probe):
    rng = np.random.default_rng(0)
    states = {c: probe.collect(JointState, topics.character(c, 'joint_states'),
                               qos.stream(depth=100)) for c in ('a', 'b', 'v')}
    tracks = {c: probe.collect(JointTrajectory, topics.character(c, 'trajectory', c > 'u'),
                               qos.events(10)) for c in ('a', 'b', 'v', 'w')}
    tracked = probe.collect(String, topics.TRACKED, qos.latched())
    roots = probe.collect(MultiDOFJointTrajectory, topics.CLIP_ROOTS, qos.events(10))
    motion = probe.collect(JointTrajectory, topics.CLIP_MOTION, qos.events(10))
    receiver, sender = clip_pipe()
    clips = ClipSender(sender)
    # Frame 0 due 3 s after the first clip: time for discovery, so that no frame is lost.
    stream = StreamProcess(probe.node.get_namespace(), 'stream_under_test', FPS, receiver,
                           start_delay_s=3.0)
    period = 1e9 / FPS
    real_v = {'a': False, 'b': False, 'v': True}
    values = [_clip(('a', 'b', 'v'), rng), _clip(('a', 'v'), rng), _clip(('a', 'w'), rng), {}]
    try:
        assert stream.t0_ns is None and stream.next_frame == 0
        topic_v = probe.node.resolve_topic_name(topics.character('v', 'trajectory', True))
        sent = time.time_ns()
        clips.send(ClipValues(0, 0, FRAMES, values[0], real_v))
        # (the first trajectories of a new character may go out before anyone matched)
        assert probe.spin_until(lambda: probe.node.count_publishers(topic_v) == 1, 20.0)
        probe.spin_for(0.5)
        t0 = stream.t0_ns
        # frame 0 is due start_delay_s after the clip arrived (how soon it arrived is the
        # host's: the upper bound only guards against a clock that ignores the delay)
        assert t0 is not None and 2.9e9 < t0 - sent < 3e9 + 30e9
        clips.send(ClipValues(1, FRAMES, FRAMES, values[1], real_v))
        # clip 1's trajectory of v, before the settings change below (clip 0's may come too:
        # a trajectory goes out once its publisher has matched the probe)
        clip1_ns = t0 + int(round(FRAMES * period))
        assert probe.spin_until(lambda: any(_stamp(m) == clip1_ns for m in tracks['v']), 10.0)
        # A settings change: later clips' virtual characters get no trajectory.
        stream.configure(StreamSettings(publish_virtual=False))
        probe.spin_for(0.3)
        clips.send(ClipValues(2, 2 * FRAMES, FRAMES, values[2], {'a': False, 'w': True}))
        # A clip without real characters takes its frames (no underruns, nothing published).
        clips.send(ClipValues(3, 3 * FRAMES, FRAMES, values[3], {}))
        assert probe.spin_until(lambda: stream.counters()['underruns'] >= 3, 20.0)
        probe.spin_for(0.5)
        counters = stream.counters()
        assert stream.t0_ns == t0 + counters['underruns'] * int(round(period))
        next_frame = stream.next_frame
        # every clip's trajectories are out (the node waits for them before the next round)
        assert stream.trajectories_sent == 4 and stream.roots_sent == 4
        # v's trajectory publisher went with the clips that have v
        assert probe.node.count_publishers(topic_v) == 0
    finally:
        stream.close()
        clips.close()
    assert not stream.alive
    assert next_frame == 4 * FRAMES and counters['frames_streamed'] == 4 * FRAMES
    # Every frame of the real characters, stamped with its due time, values as given.
    a, b = states['a'], states['b']
    assert len(a) == 3 * FRAMES and len(b) == FRAMES and not states['v']
    names = joint_state_names('a/')
    for f, msg in enumerate(a):
        assert _stamp(msg) == t0 + int(round(f * period))
        assert list(msg.name) == names and msg.header.frame_id == 'world'
        np.testing.assert_array_equal(np.array(msg.position), values[f // FRAMES]['a'][f % FRAMES])
    np.testing.assert_array_equal(np.array(b[-1].position), values[0]['b'][-1])
    # b's publisher went with the clip that no longer has b, the tracked list followed (and
    # is empty for the clip without real characters).
    assert [m.data for m in tracked][-3:] == ['a b', 'a', '']
    # One trajectory per character and clip (virtual ones under virtual/ while
    # publish_virtual), stamped with the clip's first due time, the clip's values at 1/fps.
    starts = {t0 + int(round(k * FRAMES * period)): k for k in range(4)}
    assert [starts[_stamp(m)] for m in tracks['a']][-2:] == [1, 2]
    assert [starts[_stamp(m)] for m in tracks['v']][-1:] == [1] and not tracks['w']
    for cid, msgs in tracks.items():
        for msg in msgs:
            assert list(msg.joint_names) == joint_state_names(f'{cid}/')
            assert msg.header.frame_id == 'world' and len(msg.points) == FRAMES
            assert conv.time_ns(msg.points[1].time_from_start) == int(round(period))
            np.testing.assert_array_equal(conv.trajectory_values(msg),
                                          values[starts[_stamp(msg)]][cid])
    # One clip_roots per clip with characters, every one of them (virtual ones too, whatever
    # publish_virtual), stamped as its trajectories: each one's root pose at 1/fps.
    got = [clip_roots_from_cdr(serialize_message(m)) for m in roots]
    assert [starts[r.stamp_ns] for r in got][-2:] == [1, 2]
    for r in got:
        clip = values[starts[r.stamp_ns]]
        assert r.ids == list(clip) and abs(r.fps - FPS) < 1e-6
        np.testing.assert_allclose(r.poses, root_poses(np.stack([clip[c] for c in r.ids])),
                                   atol=1e-12)
    # One clip_motion per clip with characters (it has a subscriber: the probe), every one of
    # them whatever publish_virtual, stamped as its trajectories, the clip's values as given.
    scene = [clip_motion_from_cdr(serialize_message(m)) for m in motion]
    assert [starts[m.stamp_ns] for m in scene][-2:] == [1, 2]
    for m in scene:
        clip = values[starts[m.stamp_ns]]
        assert m.ids == list(clip) and m.frame_id == 'world'
        assert m.times_ns[1] == int(round(period))
        np.testing.assert_array_equal(m.values, np.stack([clip[c] for c in m.ids]))


def test_bad_priority_is_refused_or_applied(probe):
    stream = StreamProcess(probe.node.get_namespace(), 'stream_priority_test', FPS, priority=10)
    try:
        fifo = stream.counters()['stream_fifo_priority']
        # Applied (root, CAP_SYS_NICE or an rtprio limit) or refused with the reason kept.
        assert (fifo == 10 and stream.fifo_refused is None) or \
            (fifo == 0 and stream.fifo_refused)
    finally:
        stream.close()


def test_the_stream_node_takes_nothing_from_ros(probe):
    # No parameter services and no subscriptions: no ROS input reaches the stream process
    # (issue 15: every boundary is validated; this one has none).
    stream = StreamProcess(probe.node.get_namespace(), 'stream_no_inputs', FPS)
    try:
        ns = probe.node.get_namespace()
        assert probe.spin_until(
            lambda: 'stream_no_inputs' in probe.node.get_node_names(), 20.0)
        # publishers show up once discovered: the node's own list is complete when they do
        assert probe.spin_until(lambda: any(
            n.endswith('/characters/tracked') for n, _ in
            probe.node.get_publisher_names_and_types_by_node('stream_no_inputs', ns)), 20.0)
        services = probe.node.get_service_names_and_types_by_node('stream_no_inputs', ns)
        # rclpy's own type description service at most (Iron and later; its request is
        # rcl's to check), no parameter services
        assert [n.rsplit('/', 1)[-1] for n, _ in services] in ([], ['get_type_description'])
        assert probe.node.get_subscriber_names_and_types_by_node('stream_no_inputs', ns) == []
    finally:
        stream.close()


def _state(pid: int) -> str:
    with open(f'/proc/{pid}/stat') as f:
        return f.read().rsplit(')', 1)[1].split()[0]


def test_yielding_stops_the_generation_process_only_while_clips_are_buffered(probe):
    """generation_yield_ms: the stream stops the process from each due frame, then goes on."""
    rng = np.random.default_rng(1)
    spinner = subprocess.Popen([sys.executable, '-c', 'while True: pass'])
    try:
        _yield_to_spinner(probe, rng, spinner.pid)
    finally:
        spinner.kill()
        spinner.wait()


def test_yielding_stops_a_generation_process_of_the_fork_server(probe):
    """synthesis:fork_server: the scene process is the fork server's child, and is stopped."""
    rng = np.random.default_rng(3)
    warm_forkserver([])
    sleeper = mp.get_context('forkserver').Process(target=time.sleep, args=(120.0,),
                                                   daemon=True)
    sleeper.start()
    try:
        assert forkserver_pid() is not None
        _yield_to_spinner(probe, rng, sleeper.pid, via=forkserver_pid())
    finally:
        sleeper.kill()
        sleeper.join()


def _yield_to_spinner(probe, rng, pid: int, via=None) -> None:
    receiver, sender = clip_pipe()
    clips = ClipSender(sender)
    stream = StreamProcess(probe.node.get_namespace(), 'stream_yield_test', FPS, receiver,
                           start_delay_s=0.5)
    frames = 60  # 2 s of frames per clip
    try:
        stream.yield_to(pid, 10.0, frames, via=via)
        # One clip buffered: never more than `frames` ahead, so no yield.
        clips.send(ClipValues(0, 0, frames, _clip('a', rng, frames), {'a': False}))
        seen = []
        while stream.next_frame < frames // 2:
            seen.append(_state(pid))
            time.sleep(0.002)
        assert stream.counters()['generation_yields'] == 0 and 'T' not in seen
        # Two more clips: from now on more than a clip is ahead, each frame stops the spinner.
        for i in (1, 2):
            clips.send(ClipValues(i, i * frames, frames, _clip('a', rng, frames), {'a': False}))
        before = stream.next_frame
        seen = []
        while stream.next_frame < before + 30:
            seen.append(_state(pid))
            time.sleep(0.002)
        yields = stream.counters()['generation_yields']
        # stopped from due frames and continued in between (how long each time is the
        # host's: no share of the samples is asserted)
        assert yields >= 1 and 'T' in seen and any(state != 'T' for state in seen), \
            (yields, seen.count('T'), len(seen))
    finally:
        stream.close()
        clips.close()
    time.sleep(0.1)
    assert _state(pid) != 'T'  # a stream that closes lets the process run


def test_yielding_never_stops_a_process_of_another_parent(probe):
    """A pid that is not the synthesis node's child (a reused pid) is never stopped."""
    rng = np.random.default_rng(2)
    # the spinner's parent is the shell, not this process (the stream's parent)
    shell = subprocess.Popen(['sh', '-c', f'{sys.executable} -c "while True: pass" & wait'])
    try:
        deadline = time.monotonic() + 10.0
        pid = None
        while pid is None and time.monotonic() < deadline:
            out = subprocess.run(['pgrep', '-P', str(shell.pid)], capture_output=True,
                                 text=True).stdout.split()
            pid = int(out[0]) if out else None
            time.sleep(0.05)
        assert pid is not None
        receiver, sender = clip_pipe()
        clips = ClipSender(sender)
        stream = StreamProcess(probe.node.get_namespace(), 'stream_yield_other', FPS, receiver,
                               start_delay_s=0.3)
        try:
            stream.yield_to(pid, 10.0, 30)
            for i in range(3):
                clips.send(ClipValues(i, i * 30, 30, _clip('a', rng, 30), {'a': False}))
            seen = []
            while stream.next_frame < 20:
                seen.append(_state(pid))
                time.sleep(0.002)
            assert stream.counters()['generation_yields'] == 0 and 'T' not in seen
        finally:
            stream.close()
            clips.close()
    finally:
        subprocess.run(['pkill', '-P', str(shell.pid)])
        shell.kill()
        shell.wait()


def test_a_drained_stream_plays_its_buffer_and_ends_and_a_tail_goes_on_on_its_grid(probe):
    """
    A restart loses no frame: the replaced stream drains, the new one goes on on its grid.

    Stream A (its node died, or its scene process) drains: it plays the two clips it has,
    counts no underrun and ends by itself. Stream B, started in its place, gets the resume
    file's tail on A's grid (play_tail) and the clips after it from its pipe: every frame
    once, in order, with its values, stamped on A's grid (later by whole frames at most).
    """
    rng = np.random.default_rng(4)
    states = []
    sub = probe.node.create_subscription(JointState, topics.character('a', 'joint_states'),
                                         states.append, qos.stream(depth=100))
    pipes = [clip_pipe(), clip_pipe()]
    ns = probe.node.get_namespace()
    # Frame 0 due 8 s after A's first clip: time for both publishers to be matched first
    # (waited for below), so that no frame is lost to discovery.
    a = StreamProcess(ns, 'stream_drained', FPS, pipes[0][0], start_delay_s=8.0)
    b = StreamProcess(ns, 'stream_resumed', FPS, pipes[1][0])
    senders = [ClipSender(pipes[0][1]), ClipSender(pipes[1][1])]
    values = [_clip(('a',), rng) for _ in range(4)]
    real = {'a': False}
    period = 1e9 / FPS
    try:
        for k in (0, 1):
            senders[0].send(ClipValues(k, k * FRAMES, FRAMES, values[k], real))
        assert probe.spin_until(lambda: a.t0_ns is not None, 20.0)
        t0 = a.t0_ns
        a.drain()
        tail = [ClipValues(2, 2 * FRAMES, FRAMES, values[2], real)]
        b.play_tail(tail, t0, 2 * FRAMES, real)
        assert probe.spin_until(lambda: sub.get_publisher_count() == 2, 30.0)
        senders[1].send(ClipValues(3, 3 * FRAMES, FRAMES, values[3], real))
        assert probe.spin_until(lambda: not a.proc.is_alive() and len(states) >= 4 * FRAMES,
                                30.0), (a.proc.is_alive(), len(states))
        probe.spin_for(0.3)
        drained = a.counters()
    finally:
        for stream in (a, b):
            stream.close()
        for sender in senders:
            sender.close()
    assert drained['underruns'] == 0 and drained['frames_streamed'] == 2 * FRAMES
    stamps = [_stamp(m) for m in states]
    assert len(states) == 4 * FRAMES and stamps == sorted(stamps)
    step = int(round(period))
    late = (stamps[2 * FRAMES] - t0 - int(round(2 * FRAMES * period))) // step
    for f, msg in enumerate(states):
        assert _stamp(msg) == t0 + int(round(f * period)) + (late * step if f >= 2 * FRAMES
                                                             else 0), f
        np.testing.assert_array_equal(np.array(msg.position), values[f // FRAMES]['a'][f % FRAMES])
    assert late >= 0


def test_a_tail_due_already_goes_on_later_by_whole_frames(probe):
    """
    A grid whose first frame is past (a slow restart): later by whole periods, not now.

    The resumed characters' publishers are there before the first clip (and go with it when
    it has not got them: v).
    """
    rng = np.random.default_rng(5)
    states = []
    sub = probe.node.create_subscription(JointState, topics.character('a', 'joint_states'),
                                         states.append, qos.stream(depth=100))
    receiver, sender = clip_pipe()
    # The first frame is due at least start_delay_s after the grid is handed over: time for
    # the publisher, made at once, to be matched (waited for below) before it.
    stream = StreamProcess(probe.node.get_namespace(), 'stream_late_tail', FPS, receiver,
                           start_delay_s=6.0)
    clips = ClipSender(sender)
    step = int(round(1e9 / FPS))
    try:
        asked = time.time_ns()
        old_t0 = asked - 10 ** 10  # frame 0 of the old grid was due 10 s ago
        stream.play_tail([], old_t0, 0, {'a': False, 'v': True})
        # The resumed characters' publishers come at once, before any clip.
        topic = probe.node.resolve_topic_name(topics.character('a', 'joint_states'))
        topic_v = probe.node.resolve_topic_name(topics.character('v', 'trajectory', True))
        assert probe.spin_until(lambda: probe.node.count_publishers(topic) == 1 and
                                probe.node.count_publishers(topic_v) == 1 and
                                sub.get_publisher_count() == 1, 30.0)
        clips.send(ClipValues(0, 0, FRAMES, _clip(('a',), rng), {'a': False}))
        assert probe.spin_until(lambda: len(states) >= FRAMES, 20.0)
        assert probe.spin_until(lambda: probe.node.count_publishers(topic_v) == 0, 20.0)
    finally:
        stream.close()
        clips.close()
    first = _stamp(states[0])
    assert first >= asked + 6e9  # the start delay, not at once
    assert (first - old_t0) % step == 0  # on the old grid's phase
    assert [_stamp(m) - first for m in states[:FRAMES]] == \
        [int(round(f * 1e9 / FPS)) for f in range(FRAMES)]


def test_a_new_clip_pipe_takes_the_files_clips_the_stream_lacks_and_drops_those_it_lacks(probe):
    """
    A dead scene process replaced under the running stream (take_pipe): nothing lost twice.

    The resume file's tail gives the stream the clip it lacks (2: written, never sent) and
    not one it has (1, whatever the file says); a clip it had but the file lacks (3', sent
    after a write that failed) is dropped before it starts, and the new process's 3'' plays.
    """
    rng = np.random.default_rng(6)
    states = []
    sub = probe.node.create_subscription(JointState, topics.character('a', 'joint_states'),
                                         states.append, qos.stream(depth=100))
    real = {'a': False}
    values = [_clip(('a',), rng) for _ in range(6)]  # 0, 1, 2, 1 (the file's), 3', 3''
    pipes = [clip_pipe() for _ in range(3)]
    # Frame 0 due 10 s after the first clip: the handovers below are over long before.
    stream = StreamProcess(probe.node.get_namespace(), 'stream_new_pipe', FPS, pipes[0][0],
                           start_delay_s=10.0)
    senders = [ClipSender(p[1]) for p in pipes]
    period = 1e9 / FPS
    try:
        for k in (0, 1):
            senders[0].send(ClipValues(k, k * FRAMES, FRAMES, values[k], real))
        assert probe.spin_until(lambda: stream.roots_sent == 2, 20.0)
        file_tail = [ClipValues(1, FRAMES, FRAMES, values[3], real),
                     ClipValues(2, 2 * FRAMES, FRAMES, values[2], real)]
        stream.take_pipe(pipes[1][0], 2, file_tail)
        senders[1].send(ClipValues(3, 3 * FRAMES, FRAMES, values[4], real))
        assert probe.spin_until(lambda: stream.roots_sent == 4, 20.0)
        stream.take_pipe(pipes[2][0], 2, [])  # the file ends at clip 2: 3' goes
        senders[2].send(ClipValues(3, 3 * FRAMES, FRAMES, values[5], real))
        assert probe.spin_until(lambda: sub.get_publisher_count() == 1, 30.0)
        t0 = stream.t0_ns
        assert probe.spin_until(lambda: len(states) >= 4 * FRAMES, 40.0), len(states)
    finally:
        stream.close()
        for sender in senders:
            sender.close()
    expected = [values[0], values[1], values[2], values[5]]
    for f, msg in enumerate(states[:4 * FRAMES]):
        assert _stamp(msg) == t0 + int(round(f * period)), f
        np.testing.assert_array_equal(np.array(msg.position),
                                      expected[f // FRAMES]['a'][f % FRAMES])
