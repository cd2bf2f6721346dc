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
Twice: with Fast DDS's default participant profile and with the graph's
(``config/fastdds.xml``, on the subscriber and the publishers), in a ROS domain of their own
so that nothing else in the graph is involved. Only Fast DDS (``RMW_IMPLEMENTATION`` unset or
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


def _trials(env: Dict[str, str], trials: int) -> List[Optional[float]]:
    """Run one subscriber and ``trials`` publishers in turn; the latency of each (None: lost)."""
    sub = subprocess.Popen([sys.executable, '-c', _SUBSCRIBER,
                            str(trials * (PUBLISH_S + 5.0) + 10.0), str(trials)],
                           env=env, stdout=subprocess.PIPE, text=True)
    try:
        if sub.stdout.readline().strip() != 'ready':
            raise RuntimeError('the discovery subscriber did not start')
        time.sleep(1.0)  # the subscriber is running, as a controller is before a restart
        for n in range(trials):
            subprocess.run([sys.executable, '-c', _PUBLISHER, str(n), str(PUBLISH_S),
                            str(AFTER_MATCH_S)], env=env, check=True, timeout=60)
        out, _ = sub.communicate(timeout=60)
    finally:
        if sub.poll() is None:
            sub.kill()
            sub.wait()
    first = json.loads(out.strip().splitlines()[-1])
    return [None if str(n) not in first else round(float(first[str(n)]), 3)
            for n in range(trials)]


def _summary(latencies: List[Optional[float]]) -> Dict[str, object]:
    got = np.array([v for v in latencies if v is not None])
    return {'latency_s': latencies, 'lost': sum(v is None for v in latencies),
            'median_s': round(float(np.median(got)), 3) if got.size else None,
            'max_s': round(float(got.max()), 3) if got.size else None}


def discovery_bench(trials: int, domain: int) -> Dict[str, object]:
    """Return the record of ``mcis bench discovery`` (see the module docstring)."""
    from mcis_ros.ros.qos import PROFILES_VARIABLES, transport_environment
    if os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp':
        raise RuntimeError('mcis bench discovery measures Fast DDS (rmw_fastrtps_cpp) only')
    base = {k: v for k, v in os.environ.items() if k not in PROFILES_VARIABLES}
    base['ROS_DOMAIN_ID'] = str(domain)
    with tempfile.TemporaryDirectory(prefix='mcis_discovery_') as home:
        base['ROS_HOME'] = str(Path(home))  # no logs of these processes elsewhere
        default = _trials(base, trials)
        shipped = _trials(transport_environment(base), trials)
    return {'trials': trials, 'domain': domain, 'publish_s': PUBLISH_S,
            'default_profile': _summary(default),
            'graph_profile': dict(_summary(shipped), file='config/fastdds.xml')}
