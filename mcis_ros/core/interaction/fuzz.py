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
Bad inputs, generated from a seed: the one generator of the fuzz tests and the fuzz bench.

The message texts (:func:`fuzz_texts`: fixed texts that crashed a node before, then random
JSON, mutations of valid messages, valid messages cut short or with a character changed, and
deep nesting), the ids that are not character ids (:data:`BAD_IDS`, :data:`NON_STRING_IDS`)
and the numbers that no pose or float parameter takes (:data:`BAD_NUMBERS`).
``test/core/test_wire.py`` feeds the texts to every parser; ``mcis bench robustness``
(``mcis_ros/bench/robustness.py``) sends them, and requests built from the rest, to a live
graph. Plain Python: no ROS here.
"""

import copy
import json
import math
import random
from typing import Any, Iterator, List, Optional, Tuple

from mcis_ros.core.config import SceneConfig
from mcis_ros.core.interaction.balance import (
    CharacterState, plan_rebalance, RebalancePlan, SceneSnapshot)
from mcis_ros.core.interaction.ids import MAX_ID_LENGTH
from mcis_ros.core.interaction.wire import skeletons_text
from mcis_ros.core.motion.skeleton import default_offsets_m

# The ids reported in issue 15 (each made the synthesis node's worker stop), then the rest of
# what the id rule refuses: not ROS name tokens, empty, too long.
REPORTED_IDS = ('7', 'a-b', '\u00e9', '{x}', 'x' * 300)
BAD_IDS = REPORTED_IDS + ('a b', 'a/b', '', 'a__b', 'a_', '_a', 'x' * (MAX_ID_LENGTH + 1),
                          '~c0', 'c0/joint_states', '\u00e90', 'c0\n')
NON_STRING_IDS = (7, 0, -1, 2.5, True, False, None, ['c0'], [1, 2])
BAD_NUMBERS = (math.inf, -math.inf, math.nan, 1e308, -1e308)
# A spoofed tracked list of 3000 ids (more than a scene holds; it caused underruns before)
SPOOFED_TRACKED = ' '.join(f'c{i}' for i in range(3000))
ATOMS = [0, 1, -1, 2, 3, 2 ** 31, 2 ** 63, -2 ** 70, 0.5, -1e308, 1e308, 1e-320, True, False,
         None, '', 'c0', 'c1', 'virtual_0', '7', 'a-b', '\u00e9', '{x}', 'x' * 300, '0', '-1',
         '2147483648', 'keep']
RAW_TEXTS = ('[' * 100_000, '{"a":' * 100_000, ']' * 10, 'NaN', 'Infinity', '-Infinity',
             '{"clip": NaN}', '1e999', '9' * 5000, '', ' ', 'null', 'true', '"x"', '{', '{}',
             '\x00', '\ud800', 'c0 ' * 5000, ' '.join(['c0'] * 3))
SAMPLE_DECISIONS = json.dumps({'clip': 5, 'policy': 'keep', 'decisions': {'0': 1, '3': 2}})
SAMPLE_SKELETONS = skeletons_text({'c0': default_offsets_m(), 'v1': default_offsets_m() * 0.9})


def sample_snapshot(clip: int = 5) -> SceneSnapshot:
    """Return a valid scene snapshot of 6 real characters and the virtual ones they need."""
    chars = {f'c{i}': CharacterState(False, i, (1.5 * i, 0.3 * (i % 2)), 0.1 * i)
             for i in range(6)}
    snap = SceneSnapshot(clip, chars, [('c0', 'c1'), ('c2', 'c3'), ('c4', 'c5')], {}, 0)
    plan = plan_rebalance(snap, SceneConfig())
    for group, pose in plan.spawn:
        for j, c in enumerate(group):
            chars[c] = CharacterState(True, 6 + j, (pose[0], pose[1]), pose[2])
    return SceneSnapshot(clip, chars, list(plan.groups), dict(plan.clusters),
                         plan.next_cluster_id)


def sample_plan(clip: int = 5) -> RebalancePlan:
    """Return a valid rebalance plan (a clusters message) of 6 real characters."""
    chars = {f'c{i}': CharacterState(False, i, (1.5 * i, 0.3 * (i % 2)), 0.0) for i in range(6)}
    snap = SceneSnapshot(clip, chars, [('c0', 'c1'), ('c2', 'c3'), ('c4', 'c5')], {}, 0)
    return plan_rebalance(snap, SceneConfig())


def random_value(rng: random.Random, depth: int) -> Any:
    """Return a random JSON value: an atom, or lists and objects up to ``depth`` deep."""
    roll = rng.random()
    if depth <= 0 or roll < 0.4:
        return rng.choice(ATOMS)
    if roll < 0.7:
        return [random_value(rng, depth - 1) for _ in range(rng.randrange(5))]
    return {str(rng.choice(ATOMS)): random_value(rng, depth - 1)
            for _ in range(rng.randrange(5))}


def mutate(rng: random.Random, doc: Any) -> Any:
    """Return a deep copy of a JSON document with one to three nodes replaced, dropped or added."""
    doc = copy.deepcopy(doc)
    parents: List[tuple] = []

    def walk(node):
        if isinstance(node, dict):
            for k in list(node):
                parents.append((node, k))
                walk(node[k])
        elif isinstance(node, list):
            for i in range(len(node)):
                parents.append((node, i))
                walk(node[i])
    walk(doc)
    if not parents:
        return random_value(rng, 3)
    for _ in range(rng.randrange(1, 4)):
        parent, key = rng.choice(parents)
        action = rng.random()
        try:
            if action < 0.2 and isinstance(parent, dict):
                del parent[key]
            elif action < 0.3 and isinstance(parent, list):
                parent.append(rng.choice(ATOMS))
            else:
                parent[key] = random_value(rng, 3)
        except (KeyError, IndexError):
            pass
    return doc


def fuzz_texts(rng: random.Random, n: Optional[int] = None) -> Iterator[str]:
    """
    Yield the fixed :data:`RAW_TEXTS`, then ``n`` generated texts (None: without end).

    In turn: random JSON, a mutated valid message (snapshot, plan, decisions or skeletons), a
    valid message
    cut short or with one character changed, and nesting up to 3000 deep.
    """
    valid = [json.loads(sample_snapshot().to_json()), json.loads(sample_plan().to_json()),
             json.loads(SAMPLE_DECISIONS), json.loads(SAMPLE_SKELETONS)]
    yield from RAW_TEXTS
    i = 0
    while n is None or i < n:
        kind = i % 4
        i += 1
        if kind == 0:
            text = json.dumps(random_value(rng, rng.randrange(1, 6)))
        elif kind == 1:
            text = json.dumps(mutate(rng, rng.choice(valid)))
        elif kind == 2:  # a valid message cut short, or a character changed
            text = json.dumps(rng.choice(valid))
            cut = rng.randrange(len(text))
            text = text[:cut] if rng.random() < 0.5 else \
                text[:cut] + rng.choice('[]{}",:0e-.NI ') + text[cut + 1:]
        else:
            depth = rng.randrange(1, 3000)
            text = rng.choice('[{') * depth if rng.random() < 0.5 else \
                '[' * depth + '1' + ']' * depth
            if text.startswith('{'):
                text = '{"a":' * depth + '1' + '}' * depth
        yield text


def _limit_texts() -> Tuple[str, ...]:
    """Return texts beyond the limits of every message kind: an empty list, 1e999, huge lists."""
    snap = json.loads(sample_snapshot().to_json())
    snap['groups'] = [['c0', 'c1']] * 5000
    plan = json.loads(sample_plan().to_json())
    plan['groups'] = [['c0', 'c1']] * 5000
    decisions = {'clip': 5, 'decisions': {str(i): 0 for i in range(5000)}}
    one = json.loads(SAMPLE_SKELETONS)['skeletons']['c0']
    skeletons = {'skeletons': {f'c{i}': one for i in range(5000)}}
    return ('[]', '1e999', '{"clip": 1e999}', '{not json', SPOOFED_TRACKED, json.dumps(snap),
            json.dumps(plan), json.dumps(decisions), json.dumps(skeletons),
            json.dumps(list(range(100_000))))


# The first texts the fuzz bench sends on every topic (then those of fuzz_texts)
LIMIT_TEXTS = _limit_texts()
