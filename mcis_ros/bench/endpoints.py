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
``mcis bench endpoints``: the resident memory a process keeps per endpoint it made and destroyed.

What a node that follows characters as they come and go pays the middleware (the visualizer
makes subscriptions per character id, the stream process publishers; docs/reliability.md,
"Churn"). A fresh process (the graph's participant profile, a ROS domain of its own) makes and
destroys ``--count`` endpoints in turn and reports the growth of its resident memory per
endpoint (KiB; after ``WARMUP`` of each kind untimed, and glibc's ``malloc_trim``, so that
freed memory the allocator keeps is not counted), for:

- ``subscription_same_name``: every subscription on one topic;
- ``subscription_new_names``: each on a topic never used before in the process (an id that
  joins once: what churn does);
- ``subscription_new_names_latched_events``: the same as the visualizer makes a
  character's ``robot_description`` subscription (transient local, reliable, the QoS event
  callbacks of a per-character subscription);
- ``publisher_new_names``: the same with publishers.

Each made and destroyed as the nodes of the graph do it (``registry.forget_destroyed`` after
each, rclpy's dead references dropped), so what remains is below rclpy: rcl, rmw and the DDS.
"""

import json
import os
import subprocess
import sys
import tempfile
from typing import Dict

WARMUP = 300  # endpoints of each kind made first, not counted (pools, first-use caches)

_SCRIPT = r"""
import ctypes, json, sys
import psutil
import rclpy
from std_msgs.msg import String
from mcis_ros.ros import qos
from mcis_ros.ros.registry import forget_destroyed

count, warmup = int(sys.argv[1]), int(sys.argv[2])
rclpy.init()
node = rclpy.create_node('mcis_endpoint_cost')
try:
    trim = ctypes.CDLL('libc.so.6').malloc_trim
except OSError:
    trim = lambda pad: None
names = iter(range(10 ** 9))


def sub_same():
    node.destroy_subscription(node.create_subscription(String, 'same', lambda m: None, 1))


def sub_new():
    node.destroy_subscription(node.create_subscription(
        String, f'fresh_{next(names)}', lambda m: None, 1))


def sub_latched():
    node.destroy_subscription(node.create_subscription(
        String, f'fresh_{next(names)}', lambda m: None, qos.latched(),
        event_callbacks=qos.quiet_subscription()))


def pub_new():
    node.destroy_publisher(node.create_publisher(String, f'fresh_{next(names)}', 1))


def rss_kib():
    trim(0)
    return psutil.Process().memory_info().rss / 1024.0


out = {}
for key, make in (('subscription_same_name', sub_same), ('subscription_new_names', sub_new),
                  ('subscription_new_names_latched_events', sub_latched),
                  ('publisher_new_names', pub_new)):
    for _ in range(warmup):
        make()
        forget_destroyed(node)
    before = rss_kib()
    for _ in range(count):
        make()
        forget_destroyed(node)
    out[key] = round((rss_kib() - before) / count, 3)
node.destroy_node()
rclpy.shutdown()
print(json.dumps(out))
"""


def endpoints_bench(count: int, domain: int) -> Dict[str, object]:
    """Return the record of ``mcis bench endpoints`` (see the module docstring)."""
    from mcis_ros.ros.qos import transport_environment
    env = transport_environment(dict(os.environ, ROS_DOMAIN_ID=str(domain)))
    with tempfile.TemporaryDirectory(prefix='mcis_endpoints_') as home:
        env['ROS_HOME'] = home
        done = subprocess.run([sys.executable, '-c', _SCRIPT, str(count), str(WARMUP)],
                              env=env, capture_output=True, text=True, timeout=3600)
    if done.returncode != 0:
        raise RuntimeError(f'the endpoint process failed ({done.returncode}): '
                           f'{done.stderr.strip()[-500:]}')
    kib = json.loads(done.stdout.strip().splitlines()[-1])
    return {'count': count, 'warmup': WARMUP, 'domain': domain,
            'rmw': env.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp'),
            'ros_distro': env.get('ROS_DISTRO'), 'kib_per_endpoint': kib}
