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

"""The latency probe of `mcis bench live`, a process of its own, over real DDS."""

import signal
import subprocess
import sys
import time

from mcis_ros.bench.live import pct
from mcis_ros.core.motion.urdf import joint_state_names
from mcis_ros.ros import qos, topics
from mcis_ros.ros.probe import stamp_ns
from mcis_ros.ros.serialized import JointStateBytes
import numpy as np
from sensor_msgs.msg import JointState


def test_probe_records_stamp_receive_and_callback_times(probe, tmp_path):
    out = tmp_path / 'latency.npy'
    proc = subprocess.Popen([sys.executable, '-m', 'mcis_ros.ros.probe', '--namespace', 'mcis',
                             '--ids', 'c0,c8', '--out', str(out), '--max-seconds', '60'])
    names = joint_state_names('c8/')
    fast = JointStateBytes(names, 'world')
    pub = probe.node.create_publisher(JointState, topics.character('c8', 'joint_states'),
                                      qos.stream())
    other = probe.node.create_publisher(JointState, topics.character('c9', 'joint_states'),
                                        qos.stream())
    try:
        assert probe.spin_until(lambda: pub.get_subscription_count() == 1, 30.0)
        for n in range(20):  # until the probe's reader has matched us too (stamps 1..20 ns)
            pub.publish(fast.serialize(np.zeros(len(names)), n + 1))
            probe.spin_for(0.05)
        sent = []
        for _ in range(20):
            now = time.time_ns()
            pub.publish(fast.serialize(np.zeros(len(names)), now))
            other.publish(fast.serialize(np.zeros(len(names)), now))  # not probed
            sent.append(now)
            probe.spin_for(0.02)
        probe.spin_for(0.5)
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20.0) == 0
    rows = np.load(out)
    assert rows.shape[1] == 3
    rows = rows[rows[:, 0] > 1000]  # without the matching phase
    assert sorted(rows[:, 0].tolist()) == sent
    # stamp <= middleware receive <= callback (how long each took is the host's)
    assert (rows[:, 1] >= rows[:, 0]).all() and (rows[:, 2] >= rows[:, 1]).all()


def test_stamp_of_short_or_big_endian_buffers():
    assert stamp_ns(b'\x00\x01\x00') is None
    big = b'\x00\x00\x00\x00' + (5).to_bytes(4, 'big') + (7).to_bytes(4, 'big')
    assert stamp_ns(big) == 5 * 10 ** 9 + 7


def test_probe_ends_when_its_parent_is_gone(tmp_path):
    # A benchmark killed without its cleanup must not leave a probe loading the next run:
    # the parent (a shell here) ends after a few seconds, then the probe writes its file.
    out = tmp_path / 'latency.npy'
    started = time.monotonic()
    shell = subprocess.run(
        ['sh', '-c', f'"{sys.executable}" -m mcis_ros.ros.probe --namespace mcis_orphan '
         f'--ids c0 --out "{out}" --max-seconds 120 & sleep 6'], timeout=60)
    assert shell.returncode == 0
    while not out.is_file() and time.monotonic() - started < 60.0:
        time.sleep(0.2)
    assert out.is_file(), 'the probe outlived its parent'
    assert np.load(out).shape == (0, 3)


def test_a_latency_of_no_messages_is_unknown_not_zero():
    # A probe that received nothing (a subscriber DDS never matched) must not read as 0 ms.
    assert pct(np.zeros(0), 99) is None
    assert pct(np.array([1.0, 2.0, 3.0]), 50) == 2.0
