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
``mcis bench robustness``: its seeded inputs, and a short fuzz run of the live graph.

Without a graph: the same seed gives the same inputs, every request and parameter kind comes
once per round, and every text sent on a topic is one its parser refuses. The run (5
characters, about 500 bad inputs in 20 s, one valid join and leave): no node crashed or was
restarted, every bad request was refused and every bad message counted as dropped by every
node that takes it, every kind was sent, and the valid join and leave were taken. The
stream's rate is the host's: the record has it (``mcis bench robustness`` reports it against
its target), this test does not assert it. With the visualizer on each character's
``trajectory`` (``--source trajectory``), c1's bad trajectories are all counted as dropped.
"""

import itertools
import json
import math
import random

from conftest import run_bench
from mcis_ros.bench import bad_inputs as rb
from mcis_ros.core.motion.urdf import joint_state_names, NUM_JOINT_STATES
from mcis_ros.ros.params import INT64_MAX, INT64_MIN
import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

KINDS = rb.all_kinds()


def _scene() -> rb.SceneIds:
    scene = rb.SceneIds()
    scene.update(['c0', 'c1', 'c2'], ['virtual_0_1'])
    scene.update(['c0', 'c1', 'c2'], ['virtual_0_1'])
    return scene


def test_the_same_seed_sends_the_same_requests_and_every_kind_each_round():
    def first(n):
        return [(kind, target, [(p.name, p.value.type, p.value.string_value,
                                 repr(p.value.double_value)) for p in params])
                for kind, target, params in itertools.islice(
                    rb.service_requests(random.Random('15:services'), _scene()), n)]
    assert first(60) == first(60)
    n = len(rb.REQUEST_KINDS)
    rounds = first(5 * n)
    for r in range(5):
        kinds = [k for k, _, _ in rounds[r * n:(r + 1) * n]]
        assert sorted(kinds) == sorted(rb.REQUEST_KINDS), kinds
    # without a virtual character, the kinds that name one fall back at the end of the round
    scene = rb.SceneIds()
    kinds = [k for k, _, _ in itertools.islice(rb.service_requests(random.Random(1), scene),
                                               len(rb.REQUEST_KINDS))]
    assert not set(kinds) & set(rb.VIRTUAL_KINDS)
    assert 'add_duplicate_real_id' in kinds and 'remove_unknown_id' in kinds


def test_every_bad_parameter_is_outside_what_the_parameter_takes():
    params = [rb.ParamInfo('f', float, 0.0, 10.0), rb.ParamInfo('i', int, 1, 100),
              rb.ParamInfo('seed', int, INT64_MIN, INT64_MAX),
              rb.ParamInfo('virtual', str, choices=('ghost', 'hide', 'show')),
              rb.ParamInfo('frame_id', str, non_empty=True), rb.ParamInfo('labels', bool)]
    t = ParameterType
    own = {float: t.PARAMETER_DOUBLE, int: t.PARAMETER_INTEGER, str: t.PARAMETER_STRING,
           bool: t.PARAMETER_BOOL}
    seen, several = set(), []
    for kind, _, request in itertools.islice(rb.parameter_inputs(random.Random(3), params), 600):
        seen.add(kind)
        if kind == 'param_several':
            several.append(len(request))
            assert len({p.name for p in request}) == len(request)
        else:
            assert len(request) == 1
        for p in request:
            v, info = p.value, next(q for q in params if q.name == p.name)
            if v.type == t.PARAMETER_DOUBLE and info.kind is float:
                assert not (info.lo <= v.double_value <= info.hi), (kind, v.double_value)
            elif v.type == t.PARAMETER_INTEGER and info.kind in (int, float):
                assert info.kind is int and not (info.lo <= v.integer_value <= info.hi), kind
            elif v.type == t.PARAMETER_DOUBLE and info.kind is int:
                assert not float(v.double_value).is_integer() or \
                    not math.isfinite(v.double_value)
            elif v.type == t.PARAMETER_STRING and info.kind is str:
                assert v.string_value not in info.choices if info.choices else \
                    not v.string_value.strip(), (kind, v.string_value)
            else:  # a value of another type than the parameter's, or of no type
                assert v.type != own[info.kind], (kind, p.name, v.type)
            if p.name in ('seed', 'labels'):  # no range, no choices: only the type is wrong
                assert v.type != own[info.kind], kind
    assert seen == set(rb.PARAM_KINDS), seen
    assert set(several) <= set(range(rb.SEVERAL[0], rb.SEVERAL[1] + 1)) and len(several) > 10


def test_every_text_sent_is_refused_by_the_topics_parser():
    for topic, (parser, _, kind) in rb.TOPICS.items():
        if kind is not String:
            continue  # serialized messages: the test below
        texts = list(itertools.islice(rb.topic_texts(random.Random(topic), topic), 300))
        assert texts[0] == '[]' and len(set(texts)) > 200
        for text in texts:
            assert '\x00' not in text
            with pytest.raises(ValueError):
                parser(text)


def test_every_character_message_sent_is_refused_and_the_streams_own_is_taken():
    assert rb.fuzzed_topics('clip_motion') == rb.TOPICS
    with pytest.raises(ValueError, match='visualizer source'):
        rb.fuzzed_topics('markers')
    good = {'joint_states': JointState(name=joint_state_names('c1/'),
                                       position=[0.1] * NUM_JOINT_STATES),
            'trajectory': JointTrajectory(joint_names=joint_state_names('c1/'), points=[
                JointTrajectoryPoint(positions=[0.1] * NUM_JOINT_STATES)] * 3)}
    for source in ('trajectory', 'joint_states'):
        extra = set(rb.fuzzed_topics(source)) - set(rb.TOPICS)
        assert extra == {f'characters/c1/{source}'}, extra
        # the visualizer reads neither scene-wide topic then: nobody to refuse them
        assert set(rb.TOPICS) - set(rb.fuzzed_topics(source)) == {'clip_motion', 'skeletons'}
        topic = extra.pop()
        parser, _, kind = rb.fuzzed_topics(source)[topic]
        assert rb.message_kind(topic) in rb.all_kinds(source)
        assert rb.message_kind(topic) not in rb.all_kinds()
        parser(serialize_message(good[source]))  # a message as the stream sends it: taken
        sent = list(itertools.islice(rb.topic_texts(random.Random(source), topic), 300))
        assert len(set(sent)) > 250, len(set(sent))
        reasons = set()
        for data in sent:
            deserialize_message(data, kind)  # well-formed: the middleware reads it
            with pytest.raises(ValueError) as exc:
                parser(data)
            reasons.add(str(exc.value).split(',')[0][:30])
        assert len(reasons) >= 3, reasons  # every check of the reader


def _missed(d):
    """Return {node: {kind: counts}} of the message kinds a node counted fewer of than sent."""
    return {n: {k: c for k, c in v['by_kind'].items() if c['counted'] < c['expected']}
            for n, v in d['dropped_messages'].items()
            if v['counted'] is None or v['counted'] < v['expected']}


def test_a_short_fuzz_run_crashes_nothing_and_every_bad_input_is_refused(ros_domain):
    proc = run_bench('robustness', '--characters', '5', '--duration', '36', '--warmup', '8',
                     '--rate', '25', '--seed', '15', '--json', timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    d = json.loads(proc.stdout)  # stdout carries the record alone
    assert d['seed'] == 15 and d['machine']['matmul_gflop_per_s_2threads'] > 0
    assert d['crashes'] == 0, (d['crashes_by_node'], proc.stderr[-4000:])
    assert d['restarts'] == 0, d['restarts_by_node']
    assert d['unrefused'] == 0, (d['unrefused_examples'], _missed(d))
    assert d['unanswered'] == 0, d['kinds']
    not_sent = [k for k in KINDS if d['kinds'][k]['sent'] == 0]
    assert not not_sent, d['kinds']
    assert set(d['answer_ms_by_kind']) == set(rb.REQUEST_KINDS), d['answer_ms_by_kind']
    assert d['inputs'] >= 300, d['inputs']
    for kind in KINDS:
        row = d['kinds'][kind]
        if not kind.startswith('msg_'):
            assert row['refused'] == row['sent'], (kind, row)
    # every node took some of the texts and counted each as dropped
    for node, drops in d['dropped_messages'].items():
        assert drops['expected'] > 0 and drops['counted'] >= drops['expected'], (node, drops)
    valid = d['valid_requests']
    assert valid['sent'] == 2 and valid['ok'] == 2 and valid['failed'] == 0, valid
    assert valid['joins_streamed'] == 1, valid
    assert set(d['targets_met']) == {'crashes', 'restarts', 'unrefused', 'min_rate_hz', 'all'}
    assert d['joint_state_rate_hz_min'] is not None and d['rate_windows'] >= 20


def test_every_clip_roots_message_is_one_the_planner_refuses_and_a_seed_repeats_them():
    from mcis_ros.ros.roots import clip_roots_from_cdr

    def first(n):
        return list(itertools.islice(rb.topic_texts(random.Random('15:roots'), 'clip_roots'), n))
    sent = first(200)
    assert sent == first(200) and all(isinstance(b, bytes) for b in sent)
    reasons = set()
    for data in sent:
        with pytest.raises(ValueError) as err:
            clip_roots_from_cdr(data)
        reasons.add(str(err.value).split(':', 1)[1].split('(')[0].strip())
    # the well-formed ones with bad content first, one reason each
    assert {'character ids must be non-empty and unique', 'root poses must be finite',
            'root rotations must be unit quaternions', 'need 1 to 4096 character ids',
            'need 2 to 600 points', 'points must be increasing in time_from_start'} <= reasons


def test_a_short_fuzz_run_with_the_visualizer_on_each_characters_trajectory(ros_domain):
    proc = run_bench('robustness', '--characters', '3', '--duration', '30', '--warmup', '8',
                     '--rate', '25', '--seed', '16', '--source', 'trajectory', '--json',
                     timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    d = json.loads(proc.stdout)
    assert d['visualizer_source'] == 'trajectory'
    assert d['crashes'] == 0 and d['restarts'] == 0, (d['crashes_by_node'], proc.stderr[-4000:])
    assert d['unrefused'] == 0, (d['unrefused_examples'], _missed(d))
    assert d['kinds']['msg_trajectory']['sent'] > 10, d['kinds']['msg_trajectory']
    assert d['kinds']['msg_trajectory']['taken_by'] == ['visualizer']
    seen = d['dropped_messages']['visualizer']['by_kind']['trajectory']
    assert seen['expected'] == d['kinds']['msg_trajectory']['sent'], seen
    assert seen['counted'] >= seen['expected'], seen
