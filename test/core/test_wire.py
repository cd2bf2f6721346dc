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
The strict message parsers and the id rule, pure Python: every malformed text is a ValueError.

One parser per message kind (``core/interaction/wire.py``; the snapshot and the plan in
``balance.py``) returns a valid object or raises ValueError with the reason, never another
exception: each case below crashed a node before (issue 15), and a seeded fuzz run feeds a few
thousand generated texts (random nesting, wrong types, huge numbers, NaN and Infinity literals,
deep recursion, mutations of valid messages: ``core/interaction/fuzz.py``, the generator that
``mcis bench robustness`` sends to a live graph too) to every parser.
"""

import copy
import json
import math
import random

from mcis_ros.core.config import SceneConfig
from mcis_ros.core.interaction.balance import plan_rebalance, RebalancePlan, SceneSnapshot
from mcis_ros.core.interaction.fuzz import (
    fuzz_texts, SAMPLE_DECISIONS, sample_plan, SAMPLE_SKELETONS, sample_snapshot)
from mcis_ros.core.interaction.ids import check_id, id_problem, MAX_ID_LENGTH
from mcis_ros.core.interaction.wire import (
    MAX_CLIP, MessageError, parse_decisions, parse_skeletons, parse_tracked, Rejections,
    skeletons_text)
from mcis_ros.core.motion.skeleton import default_offsets_m
import numpy as np
import pytest


def _parsers():
    return {'scene_state': SceneSnapshot.from_json, 'clusters': RebalancePlan.from_json,
            'decisions': parse_decisions, 'tracked': parse_tracked,
            'skeletons': parse_skeletons}


def test_ids_follow_the_ros_name_token_rule_with_a_reason():
    for good in ('c0', 'late', 'virtual_3_1', 'A9', 'x' * MAX_ID_LENGTH, 'a_b_c'):
        assert check_id(good) == good and id_problem(good) is None
    reasons = {v: id_problem(v) for v in ('7', 'a-b', 'é', '{x}', 'x' * 300, 7, 'a b', 'a/b',
                                          '', 'a__b', 'a_', '_a', True, None)}
    assert reasons['7'] == "id '7' must start with a letter (a ROS name token)"
    assert reasons[7] == 'id must be a string, got integer 7'
    assert reasons[True] == 'id must be a string, got bool True'
    assert reasons['x' * 300] == 'id must be at most 64 characters, got 300'
    for bad in ('a-b', 'é', '{x}', 'a b', 'a/b'):
        assert 'only ASCII letters, digits and underscores' in reasons[bad], bad
    for bad in ('a__b', 'a_'):
        assert 'repeated or trailing underscore' in reasons[bad], bad
    assert reasons['_a'] == "id '_a' must start with a letter (a ROS name token)"
    assert reasons[''] == 'id must not be empty'
    with pytest.raises(ValueError, match='at most 64'):
        check_id('x' * 65)


def test_valid_messages_round_trip():
    snap, plan = sample_snapshot(), sample_plan()
    assert SceneSnapshot.from_json(snap.to_json()) == snap
    assert RebalancePlan.from_json(plan.to_json()) == plan
    assert parse_decisions(SAMPLE_DECISIONS) == (5, {0: 1, 3: 2})
    assert parse_tracked('c0 late c2') == ['c0', 'late', 'c2']
    skeletons = parse_skeletons(SAMPLE_SKELETONS)
    assert sorted(skeletons) == ['c0', 'v1']
    np.testing.assert_allclose(skeletons['v1'], default_offsets_m() * 0.9, atol=5e-5)
    assert parse_skeletons(skeletons_text(skeletons)).keys() == skeletons.keys()
    assert parse_tracked('') == []


@pytest.mark.parametrize('parser, text, reason', [
    ('clusters', '[]', 'clusters: not a JSON object (list)'),   # latched: stopped the graph
    ('clusters', '"plan"', 'clusters: not a JSON object (str)'),
    ('decisions', json.dumps({'clip': 1, 'decisions': []}), 'decisions: decisions: not an object'),
    ('decisions', '{"clip": 1e999, "decisions": {}}', 'decisions: not JSON (number out of range)'),
    ('decisions', '{"clip": NaN, "decisions": {}}', 'decisions: not JSON (NaN is not a number)'),
    ('decisions', '{"clip": -Infinity, "decisions": {}}',
     'decisions: not JSON (-Infinity is not a number)'),
    ('decisions', json.dumps({'clip': 2 ** 31, 'decisions': {}}),
     f'decisions: clip: not an integer in [0, {MAX_CLIP}] ({2 ** 31})'),
    ('decisions', json.dumps({'clip': 3.0, 'decisions': {}}),
     f'decisions: clip: not an integer in [0, {MAX_CLIP}] (3.0)'),
    ('decisions', json.dumps({'clip': True, 'decisions': {}}),
     f'decisions: clip: not an integer in [0, {MAX_CLIP}] (True)'),
    ('decisions', json.dumps({'clip': 1, 'decisions': {'0': 3}}),
     'decisions: decisions: pairing index: not an integer in [0, 2] (3)'),
    ('decisions', json.dumps({'clip': 1, 'decisions': {'x': 0}}),
     f'decisions: decisions: key not an integer in [0, {MAX_CLIP}] (x)'),
    ('decisions', '{"clip": ' + '9' * 5000 + ', "decisions": {}}',
     'decisions: not JSON (integer out of range)'),
    ('scene_state', '[' * 100_000, 'scene_state: nested too deeply'),
    ('scene_state', '{"a": ' * 100_000, 'scene_state: nested too deeply'),
    ('tracked', ' '.join(f'c{i}' for i in range(3000)),  # spoofed: caused underruns
     'tracked: ids: must have 1024 items at most'),
    ('tracked', 'c0 a-b', 'tracked: ids: not a valid id'),
    ('tracked', 'c0 c0', 'tracked: ids: an id twice'),
    ('skeletons', '{"skeletons": []}', 'skeletons: skeletons: not an object'),
    ('skeletons', '{"skeletons": {"a-b": []}}', 'skeletons: skeletons: not a valid id'),
    ('skeletons', '{"skeletons": {"c0": [[0, 0, 0]]}}',
     'skeletons: skeletons: offsets: must have 22'),
    ('skeletons', json.dumps({'skeletons': {'c0': [[0, 0, 0]] * 21 + [[0, 1e308, 0]]}}),
     'skeletons: skeletons: offset: not a number in [-10, 10]'),
    ('skeletons', json.dumps({'skeletons': {'c0': [[0, 0, 0]] * 21 + [[0, True, 0]]}}),
     'skeletons: skeletons: offset: not a number'),
    ('skeletons', json.dumps({'skeletons': {'c0': [[0, 0, 0]] * 21 + [[0, 0]]}}),
     'skeletons: skeletons: offset: must have 3'),
])
def test_reported_crashes_are_refusals_with_the_reason(parser, text, reason):
    with pytest.raises(MessageError) as info:
        _parsers()[parser](text)
    assert str(info.value).startswith(reason), str(info.value)


def test_snapshot_and_plan_fields_are_checked_strictly():
    snap = json.loads(sample_snapshot().to_json())
    cases = [
        (('characters', 'c0', 'pelvis_xz'), [1e308, 0.0], 'pelvis_xz: not a number in'),
        (('characters', 'c0', 'pelvis_xz'), [0.0], 'pelvis_xz: must have 2'),
        (('characters', 'c0', 'virtual'), 1, 'virtual: not true or false'),
        (('characters', 'c0', 'rank'), -1, 'rank: not an integer'),
        (('characters', 'c0'), [], 'character: not an object'),
        (('groups',), [['c0', 'c0']], 'groups: an id twice'),
        (('groups',), {}, 'groups: not a list'),
        (('clusters',), {'0': ['c0', 'nobody']}, 'clusters: an id in two clusters or in no '),
        (('next_cluster_id',), 1e300, 'next_cluster_id: not an integer'),
    ]
    for path, value, reason in cases:
        doc = copy.deepcopy(snap)
        target = doc
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
        with pytest.raises(MessageError, match=reason):
            SceneSnapshot.from_json(json.dumps(doc))
    doc = copy.deepcopy(snap)
    doc['characters']['7'] = doc['characters'].pop('c0')
    with pytest.raises(MessageError, match='characters: not a valid id'):
        SceneSnapshot.from_json(json.dumps(doc))
    plan = json.loads(sample_plan().to_json())
    plan['spawn'][0]['pose'] = [1.0, 2.0, 'x']
    with pytest.raises(MessageError, match='spawn pose: not a number'):
        RebalancePlan.from_json(json.dumps(plan))
    plan['spawn'][0]['pose'] = [1.0, 2.0]
    with pytest.raises(MessageError, match='clusters: spawn pose: must have 3'):
        RebalancePlan.from_json(json.dumps(plan))


def test_rejections_count_by_kind_and_reason():
    r = Rejections()
    for text in ('[]', '[]', '{'):
        with pytest.raises(ValueError) as info:
            RebalancePlan.from_json(text)
        r.count(info.value)
    r.count(ValueError('ragged points'), 'trajectory')
    assert r.total == 4
    assert r.values() == {'dropped: clusters: not a JSON object': 2,
                          'dropped: clusters: not JSON': 1,
                          'dropped: trajectory: malformed': 1}


def test_fuzzed_texts_are_parsed_or_refused_with_a_value_error():
    rng = random.Random(15)
    parsed = dict.fromkeys(_parsers(), 0)
    refused = dict.fromkeys(_parsers(), 0)
    texts = list(fuzz_texts(rng, 4000))
    assert len(texts) >= 4000
    for text in texts:
        for kind, parser in _parsers().items():
            try:
                value = parser(text)
            except ValueError:
                refused[kind] += 1
                continue
            except Exception as exc:  # noqa: B902 - the point of the test
                raise AssertionError(f'{kind}: {type(exc).__name__} on {text[:200]!r}') from exc
            parsed[kind] += 1
            # What a parser returns is valid: it survives its own round trip and its use.
            if kind == 'scene_state':
                assert SceneSnapshot.from_json(value.to_json()) == value
                plan_rebalance(value, SceneConfig())
            elif kind == 'clusters':
                assert RebalancePlan.from_json(value.to_json()) == value
            elif kind == 'decisions':
                clip, decisions = value
                assert 0 <= clip <= MAX_CLIP and set(decisions.values()) <= {0, 1, 2}
            elif kind == 'skeletons':
                assert all(id_problem(c) is None and o.shape == (22, 3) and
                           np.abs(o).max() <= 10.0 for c, o in value.items())
            else:
                assert all(id_problem(c) is None for c in value)
    # Every parser saw both outcomes: the generator reaches past the first checks.
    assert all(refused[k] > 1000 for k in refused), refused
    assert all(parsed[k] >= 1 for k in parsed), parsed
    assert math.isfinite(sum(parsed.values()))
