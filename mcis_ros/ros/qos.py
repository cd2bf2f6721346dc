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


"""QoS profiles of the mcis_ros graph (one place; see docs/ros_interfaces.md)."""

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)


def stream(depth: int = 1) -> QoSProfile:
    """Return the profile of high-rate streams (joint states, markers): reliable, depth 1."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def latched(depth: int = 1) -> QoSProfile:
    """
    Return the profile of state that late joiners must get: transient local, ``depth`` 1.

    A reader that must see every message of several writers (a bad one beside the graph's
    own, which a depth-1 reader may drop unseen) takes a larger ``depth``.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def latched_reader() -> QoSProfile:
    """
    Return the profile of the nodes' readers of latched state: :func:`latched`, depth 8.

    Every message in order: a depth-1 reader keeps the newest of two messages that arrive
    together, so a bad message beside the graph's own could go unseen instead of being
    counted (``mcis bench robustness`` lost 1 of 62 ``clusters`` texts so at the planner).
    """
    return latched(depth=8)


def events(depth: int = 10) -> QoSProfile:
    """Return the profile of per-clip messages (trajectories, scene state, decisions)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


# QoS-event handlers. rclpy gives every publisher and subscription default handlers (an
# incompatible-QoS warning and more); each is a waitable that every executor iteration walks
# in Python. The per-character entities (two or three per character in several nodes) go
# without: at 64 characters the visualizer's 128 subscriptions with their default handlers
# were most of its executor time. A peer with incompatible QoS still gets rclpy's warning on
# its own side, and the graph's entities all use the profiles above.
def quiet_publisher() -> PublisherEventCallbacks:
    """Return the event callbacks of a per-character publisher: none, not the defaults."""
    return PublisherEventCallbacks(use_default_callbacks=False)


def quiet_subscription() -> SubscriptionEventCallbacks:
    """Return the event callbacks of a per-character subscription: none, not the defaults."""
    return SubscriptionEventCallbacks(use_default_callbacks=False)


# Transport settings the graph's processes get where the user set none: the participant profile
# config/fastdds.xml (announcements every 0.25 s instead of 3 s, so that a restarted process
# is matched within a fraction of a second, and a shared-memory port check of 30 ms at
# most instead of 333 ms or more in the publishing thread when a process starts:
# docs/ros_interfaces.md, "DDS transport"), with Fast DDS's transports (shared memory on
# the host, UDP beyond). Fast DDS 2 (Humble
# to Jazzy) reads the profile from FASTRTPS_DEFAULT_PROFILES_FILE, Fast DDS 3 from
# FASTDDS_DEFAULT_PROFILES_FILE (and warns about the old name): the one of ROS_DISTRO's Fast
# DDS is set (unset: Fast DDS 3). The per-clip trajectory bursts (one ~35 KB JointTrajectory
# per character) fit its 512 KB shared-memory segment because the stream process paces them
# (TRAJECTORY_BURST, ros/stream.py). LARGE_DATA (TCP + shared memory) was the setting before:
# its TCP transport deadlocked in Fast DDS 3.2's participant teardown
# (TCPChannelResourceBasic::disconnect, every node of a 64-character graph at once, holding
# the interpreter lock) in 2 of 7 stops; docs/ros_interfaces.md, "DDS transport".
TRANSPORT_ENV: dict = {'FASTDDS_DEFAULT_PROFILES_FILE': 'config/fastdds.xml'}
# the profile's variable: [0] Fast DDS 3, [1] Fast DDS 2 (these distributions)
PROFILES_VARIABLES = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE')
FAST_DDS_2_DISTROS = ('humble', 'iron', 'jazzy')


def transport_environment(env: dict) -> dict:
    """
    Return ``env`` with :data:`TRANSPORT_ENV` added where the user did not set it.

    Values that name a shipped file (``config/...``) become its absolute path.
    """
    from mcis_ros.core import paths
    out = dict(env)
    if out.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') == 'rmw_fastrtps_cpp':
        for key, value in TRANSPORT_ENV.items():
            if key == PROFILES_VARIABLES[0]:
                if any(name in out for name in PROFILES_VARIABLES):
                    continue  # the user's profile
                key = PROFILES_VARIABLES[out.get('ROS_DISTRO', '') in FAST_DDS_2_DISTROS]
            if key not in out:
                out[key] = str(paths.find(value)) if value.startswith('config/') else value
    return out
