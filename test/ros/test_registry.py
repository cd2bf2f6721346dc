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

"""The character registry: its sync rules, and teardown of real entities over DDS."""

import gc

from mcis_ros.ros import qos, topics
from mcis_ros.ros.registry import CharacterRegistry, forget_destroyed
import pytest
import rclpy
from std_msgs.msg import String


class _Handle:

    def __init__(self, log, cid, key):
        self.log, self.cid, self.key = log, cid, key
        log.append(('open', cid, key))

    def close(self):
        self.log.append(('close', self.cid, self.key))


def _registry(log, **kwargs):
    return CharacterRegistry(lambda cid, key: _Handle(log, cid, key), **kwargs)


def test_sync_adds_and_removes_by_set_difference():
    log = []
    reg = _registry(log)
    assert reg.sync({'b': False, 'a': False}) == (['a', 'b'], [])
    assert sorted(reg) == ['a', 'b'] and len(reg) == 2 and 'a' in reg
    assert reg.sync({'a': False, 'b': False}) == ([], [])   # nothing changes, nothing made
    assert reg.sync({'b': False, 'c': False}) == (['c'], ['a'])
    assert log == [('open', 'a', False), ('open', 'b', False), ('close', 'a', False),
                   ('open', 'c', False)]
    assert reg.get('a') is None and reg['b'].cid == 'b' and reg.key('c') is False


def test_a_changed_key_is_a_removal_then_an_addition():
    log = []
    reg = _registry(log)
    reg.sync({'a': False, 'b': False})
    old = reg['b']
    log.clear()
    assert reg.sync({'a': False, 'b': True}) == (['b'], ['b'])
    assert log == [('close', 'b', False), ('open', 'b', True)]  # the old one goes first
    assert reg['b'] is not old and reg.key('b') is True


def test_close_all_closes_every_handle_once():
    log = []
    reg = _registry(log)
    reg.sync({'a': None, 'b': None})
    reg.close_all()
    closed = [e for e in log if e[0] == 'close']
    assert len(reg) == 0 and closed == [('close', 'a', None), ('close', 'b', None)]
    reg.close_all()
    assert len(log) == 4


def test_a_factory_that_fails_leaves_the_id_out_or_raises():
    def factory(cid, key):
        if ' ' in cid:
            raise ValueError(f'bad id {cid!r}')
        return _Handle([], cid, key)

    errors = []
    reg = CharacterRegistry(factory, on_error=lambda cid, exc: errors.append((cid, str(exc))))
    assert reg.sync({'a b': False, 'c': False}) == (['c'], [])
    assert errors == [('a b', "bad id 'a b'")] and 'a b' not in reg
    # asked again next time (it was never added)
    assert reg.sync({'a b': False, 'c': False}) == ([], []) and len(errors) == 2
    strict = CharacterRegistry(factory)
    with pytest.raises(ValueError, match='bad id'):
        strict.sync({'a b': False})


def test_handles_may_change_the_registry_view_while_iterating():
    reg = _registry([])
    reg.sync({'a': 0, 'b': 0})
    for cid in reg:      # a list: no mutation while iterating a dict
        reg.sync({})
    assert len(reg) == 0 and reg.items() == [] and reg.values() == []


class _Publisher:

    def __init__(self, node, cid, virtual):
        self.node = node
        self.pub = node.create_publisher(
            String, f'registry_test/{topics.character(cid, "x", virtual)}', qos.latched())

    def close(self):
        self.node.destroy_publisher(self.pub)


class _Subscription:

    def __init__(self, node, cid, virtual):
        self.node = node
        self.sub = node.create_subscription(
            String, f'registry_test/{topics.character(cid, "x", virtual)}', lambda _: None,
            qos.latched())

    def close(self):
        self.node.destroy_subscription(self.sub)


def test_publishers_and_subscriptions_follow_the_wanted_set_back_to_zero(probe):
    """A -> AB -> B -> nothing over real DDS: the graph counts follow, and end at 0."""
    node = probe.node
    pubs = CharacterRegistry(lambda cid, virtual: _Publisher(node, cid, virtual))
    subs = CharacterRegistry(lambda cid, virtual: _Subscription(node, cid, virtual))

    def topic(cid, virtual=False):
        return f'{node.get_namespace()}/registry_test/{topics.character(cid, "x", virtual)}'

    def counts():
        return {c: (node.count_publishers(topic(c)), node.count_subscribers(topic(c)))
                for c in ('A', 'B')}

    steps = [({'A': False}, {'A': (1, 1), 'B': (0, 0)}),
             ({'A': False, 'B': False}, {'A': (1, 1), 'B': (1, 1)}),
             ({'B': False}, {'A': (0, 0), 'B': (1, 1)}),
             ({}, {'A': (0, 0), 'B': (0, 0)})]
    for wanted, expected in steps:
        pubs.sync(wanted)
        subs.sync(wanted)
        assert probe.spin_until(lambda: counts() == expected, 10.0), (wanted, counts())
    # A key that changes moves the character to the other topic, and nothing stays behind.
    for registry in (pubs, subs):
        registry.sync({'B': False})
        registry.sync({'B': True})
    assert probe.spin_until(lambda: counts()['B'] == (0, 0) and (
        node.count_publishers(topic('B', True)), node.count_subscribers(topic('B', True)))
        == (1, 1), 10.0)
    pubs.close_all()
    subs.close_all()
    assert probe.spin_until(lambda: (node.count_publishers(topic('B', True)),
                                     node.count_subscribers(topic('B', True))) == (0, 0), 10.0)


def test_destroyed_subscriptions_leave_the_callback_group(probe):
    """A destroyed entity stays in its callback group (ros2/rclpy#1356) until forgotten."""
    node = rclpy.create_node('registry_forget_test', context=probe.node.context)
    try:
        group = node.default_callback_group
        before = len(group.entities)
        for k in range(40):
            node.destroy_subscription(node.create_subscription(
                String, f'registry_forget/t{k}', lambda _: None, qos.events(),
                event_callbacks=qos.quiet_subscription()))
        gc.collect()
        assert len(group.entities) == before + 40  # the leak this guards against
        live = node.create_subscription(String, 'registry_forget/live', lambda _: None,
                                        qos.events(), event_callbacks=qos.quiet_subscription())
        assert forget_destroyed(node) == 40
        assert len(group.entities) == before + 1
        assert group.can_execute(live)  # the live one is still known to its group
        assert forget_destroyed(node) == 0
    finally:
        node.destroy_node()
