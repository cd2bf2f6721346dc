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

"""GraphRecorder over real DDS: it subscribes to topics as they appear, and drops one for good."""

import collections

from conftest import Probe
from mcis_ros.ros.recorder import GraphRecorder
from std_msgs.msg import String

NAMESPACE = '/mcis_rec'


def test_a_dropped_topic_is_unsubscribed_and_stays_so(ros_domain):
    talker = Probe('talker', namespace=NAMESPACE)
    listener = Probe('listener', namespace=NAMESPACE)
    try:
        pubs = {name: talker.node.create_publisher(String, name, 10) for name in ('a', 'b')}
        talker.node.create_timer(0.02, lambda: [p.publish(String(data='x'))
                                                for p in pubs.values()])
        got = collections.Counter()
        graph = GraphRecorder(listener.node, NAMESPACE, poll_s=0.1, extra_topics=(),
                              on_message=lambda topic, *_: got.update([topic]))

        def spin_both_until(predicate, timeout):
            return listener.spin_until(lambda: talker.spin_for(0.02) or predicate(), timeout)

        assert spin_both_until(lambda: got[f'{NAMESPACE}/a'] > 5 and got[f'{NAMESPACE}/b'] > 5,
                               20.0), got
        graph.drop(f'{NAMESPACE}/a')
        assert spin_both_until(
            lambda: listener.node.count_subscribers(f'{NAMESPACE}/a') == 0, 10.0)
        a, b = got[f'{NAMESPACE}/a'], got[f'{NAMESPACE}/b']
        spin_both_until(lambda: False, 1.5)  # several discovery passes later
        assert got[f'{NAMESPACE}/a'] == a, 'a dropped topic was subscribed again'
        assert got[f'{NAMESPACE}/b'] > b + 20, 'the other topic stopped'
        assert listener.node.count_subscribers(f'{NAMESPACE}/b') == 1
    finally:
        listener.close()
        talker.close()


def test_a_topic_whose_publishers_left_is_unsubscribed_and_comes_back(ros_domain):
    talker = Probe('talker', namespace=NAMESPACE)
    listener = Probe('listener', namespace=NAMESPACE)
    try:
        got = collections.Counter()
        graph = GraphRecorder(listener.node, NAMESPACE, poll_s=0.1, sweep_s=0.3,
                              extra_topics=(), on_message=lambda topic, *_: got.update([topic]))

        def spin_both_until(predicate, timeout):
            return listener.spin_until(lambda: talker.spin_for(0.02) or predicate(), timeout)

        topic = f'{NAMESPACE}/c'
        for round_ in range(3):  # join, leave, join again ...: nothing is left behind
            pub = talker.node.create_publisher(String, 'c', 10)
            n = got[topic]
            assert spin_both_until(lambda: pub.publish(String(data='x')) or got[topic] > n + 5,
                                   20.0), (round_, got)
            assert graph.subscriptions() == 1
            talker.node.destroy_publisher(pub)
            assert spin_both_until(lambda: listener.node.count_subscribers(topic) == 0, 20.0), \
                round_
            assert graph.subscriptions() == 0
            assert graph.types == {}  # nothing kept per topic gone (churn: one per character)
    finally:
        listener.close()
        talker.close()
