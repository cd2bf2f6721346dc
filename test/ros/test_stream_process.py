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

"""The stream process: frames on the wall-clock schedule, publishers follow the clips."""

import subprocess
import sys
import time

from mcis_ros.core.motion.urdf import joint_state_names
from mcis_ros.ros import qos, topics
from mcis_ros.ros.stream import StreamProcess, time_to_open_ns
import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import String

FPS = 30.0
FRAMES = 6


def _clip(ids, start, rng):
    return {c: rng.normal(size=(FRAMES, 69)) for c in ids}


def test_time_to_open_waits_past_the_closed_part_of_each_frame():
    period, lead, quiet = 1e9 / 30.0, 3e6, 6e6
    t0 = 1_000_000_000
    ms = 1_000_000
    assert time_to_open_ns(t0, t0, period, lead, quiet) == 6 * ms          # at a due frame
    assert time_to_open_ns(t0 + 2 * ms, t0, period, lead, quiet) == 4 * ms
    assert time_to_open_ns(t0 + 6 * ms, t0, period, lead, quiet) == 0      # open from here
    assert time_to_open_ns(t0 + 30 * ms, t0, period, lead, quiet) == 0     # until 3 ms ahead
    wait = time_to_open_ns(t0 + 31 * ms, t0, period, lead, quiet)          # of the next
    assert abs(wait - (period - 31 * ms + quiet)) <= 1
    assert time_to_open_ns(t0 + 5 * ms, None, period, lead, quiet) == 0    # no grid yet
    assert time_to_open_ns(t0 + 5 * ms, t0, period, lead, 0.0) == 0        # no quiet time
    # From any instant, the wait ends in the open part of a frame.
    rng = np.random.default_rng(0)
    for now in t0 + rng.integers(0, int(10 * period), 500):
        end = int(now) + time_to_open_ns(int(now), t0, period, lead, quiet)
        assert quiet - 1 <= (end - t0) % period <= period - lead + 1


def test_frames_stamps_values_tracked_and_retired_publishers(probe):
    rng = np.random.default_rng(0)
    states = {c: probe.collect(JointState, topics.character(c, 'joint_states'),
                               qos.stream(depth=100)) for c in ('a', 'b')}
    tracked = probe.collect(String, topics.TRACKED, qos.latched())
    stream = StreamProcess(probe.node.get_namespace(), 'stream_under_test', FPS)
    try:
        assert stream.t0_ns is None and stream.next_frame == 0
        first, second = _clip(('a', 'b'), 0, rng), _clip(('a',), FRAMES, rng)
        topic_b = probe.node.resolve_topic_name(topics.character('b', 'joint_states'))
        # Frame 0 due in 3 s: time for discovery, so that no frame is lost before matching.
        t0 = time.time_ns() + int(3e9)
        stream.queue(0, 0, FRAMES, t0, first, 'world')
        assert probe.spin_until(lambda: probe.node.count_publishers(topic_b) == 1, 20.0)
        stream.queue(1, FRAMES, FRAMES, 0, second, 'world')  # t0 of later clips is ignored
        # A clip without real characters takes its frames (no underruns, nothing published).
        stream.queue(2, 2 * FRAMES, FRAMES, 0, {}, 'world')
        assert probe.spin_until(lambda: stream.counters()['underruns'] >= 3, 20.0)
        probe.spin_for(0.5)
        counters = stream.counters()
        assert stream.t0_ns == t0 + counters['underruns'] * int(round(1e9 / FPS))
        next_frame = stream.next_frame
    finally:
        stream.close()
    assert not stream.alive
    assert next_frame == 3 * FRAMES and counters['frames_streamed'] == 3 * FRAMES
    # Every frame of the real characters, stamped with its due time, values as given.
    a, b = states['a'], states['b']
    assert len(a) == 2 * FRAMES and len(b) == FRAMES
    names = joint_state_names('a/')
    for f, msg in enumerate(a):
        stamp = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
        assert stamp == t0 + int(round(f * 1e9 / FPS))
        assert list(msg.name) == names and msg.header.frame_id == 'world'
        values = first['a'][f] if f < FRAMES else second['a'][f - FRAMES]
        np.testing.assert_array_equal(np.array(msg.position), values)
    np.testing.assert_array_equal(np.array(b[-1].position), first['b'][-1])
    # b's publisher went with the clip that no longer has b, the tracked list followed (and
    # is empty for the clip without real characters).
    assert [m.data for m in tracked][-3:] == ['a b', 'a', '']


def test_bad_priority_is_refused_or_applied(probe):
    stream = StreamProcess(probe.node.get_namespace(), 'stream_priority_test', FPS, priority=10)
    try:
        fifo = stream.counters()['stream_fifo_priority']
        # Applied (root, CAP_SYS_NICE or an rtprio limit) or refused with the reason kept.
        assert (fifo == 10 and stream.fifo_refused is None) or \
            (fifo == 0 and stream.fifo_refused)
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


def _yield_to_spinner(probe, rng, pid: int) -> None:
    stream = StreamProcess(probe.node.get_namespace(), 'stream_yield_test', FPS)
    frames = 60  # 2 s of frames per clip
    try:
        stream.yield_to(pid, 10.0, frames)
        t0 = time.time_ns() + int(0.5e9)
        # One clip buffered: never more than `frames` ahead, so no yield.
        stream.queue(0, 0, frames, t0, {'a': rng.normal(size=(frames, 69))}, 'world')
        seen = []
        while stream.next_frame < frames // 2:
            seen.append(_state(pid))
            time.sleep(0.002)
        assert stream.counters()['generation_yields'] == 0 and 'T' not in seen
        # Two more clips: from now on more than a clip is ahead, each frame stops the spinner.
        for i in (1, 2):
            stream.queue(i, i * frames, frames, 0, {'a': rng.normal(size=(frames, 69))},
                         'world')
        before = stream.next_frame
        seen = []
        while stream.next_frame < before + 30:
            seen.append(_state(pid))
            time.sleep(0.002)
        yields = stream.counters()['generation_yields']
        # 10 ms of each 33 ms frame stopped: about 30 % of the samples
        assert yields >= 25 and 0.1 < seen.count('T') / len(seen) < 0.6
    finally:
        stream.close()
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
        stream = StreamProcess(probe.node.get_namespace(), 'stream_yield_other', FPS)
        try:
            stream.yield_to(pid, 10.0, 30)
            t0 = time.time_ns() + int(0.3e9)
            for i in range(3):
                stream.queue(i, i * 30, 30, t0, {'a': rng.normal(size=(30, 69))}, 'world')
            seen = []
            while stream.next_frame < 20:
                seen.append(_state(pid))
                time.sleep(0.002)
            assert stream.counters()['generation_yields'] == 0 and 'T' not in seen
        finally:
            stream.close()
    finally:
        subprocess.run(['pkill', '-P', str(shell.pid)])
        shell.kill()
        shell.wait()
