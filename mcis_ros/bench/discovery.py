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
``mcis bench discovery``: how soon a new process's publisher reaches a running subscriber.

What a restart costs at a subscriber beyond the restart itself (docs/reliability.md,
"Discovery after a restart"): a subscriber process runs; ``--trials`` publisher processes are
started one after the other, each publishing as soon as its publisher exists (until 0.5 s
after it matched the subscriber, 15 s at most: a trial not matched by then is ``lost``); per
trial the record has the seconds from the publisher's creation to the subscriber's first
message of it.

What a new process costs the processes already running (``--joins``; the stall of a dead
node's restart, docs/reliability.md): a publisher process publishes a stamped joint state
every 1/30 s, as the stream does, and a small message a second on another topic (its
``clip_roots``); the graph's latency probe (``mcis_ros.ros.probe``, a subscriber process, as
a controller is) takes the joint states; then ``--joins``
processes are started one after the other, each subscribing to the second topic and killed
(SIGKILL) after ``JOIN_S`` seconds, the next one 0.25 s later (a planner killed and
restarted). Per join the record has the longest wait between two
joint states at the probe and the publisher's longest ``publish()`` call while the joiner
lived. A publisher's first message to a new participant opens that participant's
shared-memory port, and Fast DDS checks the port's health first, in the publishing thread,
waiting up to a third of the port's ``healthy_check_timeout_ms`` (1000 ms by default: up to
333 ms, and the whole timeout before it where the port is still a killed process's) for its
listener to show life (eProsima/Fast-DDS#6535): every other publisher of the process waits
too.

Twice: with Fast DDS's default participant profile and with the graph's
(``config/fastdds.xml``, on every process), in a ROS domain of their own so that nothing else
in the graph is involved. Only Fast DDS (``RMW_IMPLEMENTATION`` unset or
``rmw_fastrtps_cpp``).
"""

import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, Optional

import numpy as np

PUBLISH_S = 15.0  # a publisher gives up after this long unmatched (the trial is then lost)
AFTER_MATCH_S = 0.5  # and publishes this long after it matched the subscriber
JOIN_S = 3.0  # a joiner subscribes this long (matched within it: the first 1 s message)
FRAME_S = 1.0 / 30.0  # the stall publisher's frame period (the stream's at 30 Hz)

_SUBSCRIBER = r"""
import json, sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('mcis_discovery_subscriber')
first = {}
def take(msg):
    trial, made = msg.data.split()
    if trial not in first:
        first[trial] = time.time() - float(made)
node.create_subscription(String, 'mcis_discovery', take,
                         QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
print('ready', flush=True)
end = time.time() + float(sys.argv[1])
while time.time() < end and len(first) < int(sys.argv[2]):
    rclpy.spin_once(node, timeout_sec=0.05)
print(json.dumps(first), flush=True)
"""

_PUBLISHER = r"""
import sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('mcis_discovery_publisher')
pub = node.create_publisher(String, 'mcis_discovery',
                            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
made = time.time()
end = made + float(sys.argv[2])
while time.time() < end:
    pub.publish(String(data=f'{sys.argv[1]} {made:.6f}'))
    if pub.get_subscription_count() and end > time.time() + float(sys.argv[3]):
        end = time.time() + float(sys.argv[3])  # matched: a little longer, then the next
    time.sleep(0.01)
"""


STALL_NAMESPACE = 'mcis_stall'  # the stall publisher's, as the graph's stream's ('mcis')

# The stream stand-in: c0's joint states (stamped, as the stream stamps each frame) every
# FRAME_S and 'clips' every 1 s; 'ready' once the probe takes the joint states; on stdin EOF
# it prints [(wall time, publish() seconds)] of every call that took over 2 ms.
_STALL_PUBLISHER = r"""
import json, sys, threading, time
import rclpy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from mcis_ros.ros import qos, topics
rclpy.init()
node = rclpy.create_node('mcis_stall_publisher', namespace='/' + sys.argv[2])
frames = node.create_publisher(JointState, topics.character('c0', 'joint_states'),
                               qos.stream())
clips = node.create_publisher(String, 'clips', qos.stream())
end = time.monotonic() + 30.0
while not frames.get_subscription_count() and time.monotonic() < end:
    time.sleep(0.05)
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
slow, n, period = [], 0, float(sys.argv[1])
every = int(round(1.0 / period))
msg = JointState()
print('ready' if frames.get_subscription_count() else 'unmatched', flush=True)
due = time.monotonic()
while not stop.is_set():
    msg.header.stamp = node.get_clock().now().to_msg()
    sends = [(frames, msg)] + ([(clips, String(data=str(n)))] if n % every == 0 else [])
    for pub, data in sends:
        t = time.monotonic()
        pub.publish(data)
        took = time.monotonic() - t
        if took > 0.002:
            slow.append((time.time(), took))
    n += 1
    due += period
    time.sleep(max(0.0, due - time.monotonic()))
print(json.dumps(slow), flush=True)
"""

# A restarted node's stand-in: subscribes to the clips for argv[2] seconds.
_JOINER = r"""
import sys, time
import rclpy
from std_msgs.msg import String
from mcis_ros.ros import qos
rclpy.init()
node = rclpy.create_node('mcis_stall_joiner', namespace='/' + sys.argv[1])
node.create_subscription(String, 'clips', lambda m: None, qos.stream())
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
"""


def _start_ready(script: str, env: Dict[str, str], *args: str) -> subprocess.Popen:
    """Start ``script`` with a stdin pipe; return once it printed 'ready'."""
    proc = subprocess.Popen([sys.executable, '-c', script, *args], env=env, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    if proc.stdout.readline().strip() != 'ready':
        proc.kill()
        proc.wait()
        raise RuntimeError('a process of mcis bench discovery did not start')
    return proc


def _finish(proc: subprocess.Popen):
    """Close ``proc``'s stdin (its stop) and return the JSON it prints last."""
    try:
        out, _ = proc.communicate(input='', timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return json.loads(out.strip().splitlines()[-1])


def _stalls(env: Dict[str, str], joins: int) -> List[Dict[str, float]]:
    """Run the stall measurement (module docstring); per join its longest gap and call."""
    with tempfile.TemporaryDirectory(prefix='mcis_stall_') as tmp:
        out = Path(tmp) / 'probe.npy'
        # the graph's latency probe (mcis_ros/ros/probe.py), with this measurement's env
        probe = subprocess.Popen(
            [sys.executable, '-m', 'mcis_ros.ros.probe', '--namespace', STALL_NAMESPACE,
             '--ids', 'c0', '--out', str(out), '--max-seconds', str(joins * 10 + 120)],
            env=env)
        windows = []
        try:
            pub = _start_ready(_STALL_PUBLISHER, env, repr(FRAME_S), STALL_NAMESPACE)
            try:
                time.sleep(1.0)  # both running, as the graph is before a restart
                for _ in range(joins):
                    # started as the runner restarts a node, and killed (SIGKILL) as the
                    # faults bench kills one: its successor is likely to get its
                    # participant id and shared-memory port again, while the others still
                    # hold the dead one's
                    start = time.time()
                    joiner = subprocess.Popen([sys.executable, '-c', _JOINER,
                                               STALL_NAMESPACE, str(10 * JOIN_S)], env=env)
                    time.sleep(JOIN_S)
                    joiner.kill()
                    joiner.wait()
                    windows.append((start, time.time()))
                    time.sleep(0.25)
            finally:
                slow = _finish(pub)
        finally:
            probe.terminate()  # it writes its rows as it stops
            probe.wait(timeout=60)
        rows = np.load(out) if out.is_file() else np.zeros((0, 3), np.int64)
    times = np.sort(rows[:, 2]) / 1e9  # callback times (epoch s)
    found = []
    for start, end in windows:
        inside = times[(times >= start) & (times <= end + 0.2)]
        before = times[times < start][-1:]
        t = np.concatenate([before, inside])
        calls = [took for at, took in slow if start <= at <= end + 0.2]
        found.append({'gap_s': round(float(np.diff(t).max()), 3) if len(t) > 1 else None,
                      'publish_s_max': round(max(calls, default=0.0), 3)})
    return found


def _stall_summary(rows: List[Dict[str, float]]) -> Dict[str, object]:
    gaps = [r['gap_s'] for r in rows if r['gap_s'] is not None]
    return {'gap_s': gaps, 'publish_s_max': [r['publish_s_max'] for r in rows],
            'gap_s_max': max(gaps, default=None),
            'joins_over_0_1_s': sum(g > 0.1 for g in gaps),
            'frame_s': round(FRAME_S, 4)}


def _trials(env: Dict[str, str], trials: int) -> List[Optional[float]]:
    """Run one subscriber and ``trials`` publishers in turn; the latency of each (None: lost)."""
    sub = _start_ready(_SUBSCRIBER, env, str(trials * (PUBLISH_S + 5.0) + 10.0), str(trials))
    try:
        time.sleep(1.0)  # the subscriber is running, as a controller is before a restart
        for n in range(trials):
            subprocess.run([sys.executable, '-c', _PUBLISHER, str(n), str(PUBLISH_S),
                            str(AFTER_MATCH_S)], env=env, check=True, timeout=60)
    finally:
        first = _finish(sub)  # it ends by itself once it has every trial
    return [None if str(n) not in first else round(float(first[str(n)]), 3)
            for n in range(trials)]


def _summary(latencies: List[Optional[float]]) -> Dict[str, object]:
    got = np.array([v for v in latencies if v is not None])
    return {'latency_s': latencies, 'lost': sum(v is None for v in latencies),
            'median_s': round(float(np.median(got)), 3) if got.size else None,
            'max_s': round(float(got.max()), 3) if got.size else None}


def discovery_bench(trials: int, domain: int, joins: int = 0) -> Dict[str, object]:
    """Return the record of ``mcis bench discovery`` (see the module docstring)."""
    from mcis_ros.ros.qos import PROFILES_VARIABLES, transport_environment
    if os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp':
        raise RuntimeError('mcis bench discovery measures Fast DDS (rmw_fastrtps_cpp) only')
    base = {k: v for k, v in os.environ.items() if k not in PROFILES_VARIABLES}
    base['ROS_DOMAIN_ID'] = str(domain)
    with tempfile.TemporaryDirectory(prefix='mcis_discovery_') as home:
        base['ROS_HOME'] = str(Path(home))  # no logs of these processes elsewhere
        graph = transport_environment(base)
        default = _summary(_trials(base, trials)) if trials else {}
        shipped = _summary(_trials(graph, trials)) if trials else {}
        if joins:
            default['stall'] = _stall_summary(_stalls(base, joins))
            shipped['stall'] = _stall_summary(_stalls(graph, joins))
    return {'trials': trials, 'joins': joins, 'domain': domain, 'publish_s': PUBLISH_S,
            'join_s': JOIN_S, 'default_profile': default,
            'graph_profile': dict(shipped, file='config/fastdds.xml')}
