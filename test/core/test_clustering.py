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


"""Greedy 4-clustering, pairings and half-group compaction on hand-made layouts."""

from mcis_ros.core.interaction.clustering import (
    assign_ids, cluster_groups, compact_half_groups, pairing_groups, pairing_index, PAIRINGS)
import numpy as np
import pytest


def _xz(**kw):
    return {k: np.asarray(v, dtype=float) for k, v in kw.items()}


def _order(ids):
    return {c: i for i, c in enumerate(ids)}


def test_pairings_cover_the_three_splits_of_four():
    members = ('a', 'b', 'c', 'd')
    splits = {frozenset(frozenset(g) for g in pairing_groups(members, i)) for i in range(3)}
    assert len(splits) == 3 and len(PAIRINGS) == 3
    assert pairing_groups(members, 0) == (('a', 'b'), ('c', 'd'))
    assert pairing_groups(members, 1) == (('a', 'c'), ('b', 'd'))
    assert pairing_groups(members, 2) == (('a', 'd'), ('b', 'c'))
    assert pairing_index(members, [('d', 'a'), ('c', 'b')]) == 2
    assert pairing_index(members, [('a', 'b'), ('c', 'e')]) == -1
    with pytest.raises(ValueError):
        pairing_groups(members, 3)


def test_greedy_rule_pairs_nearest_groups_first():
    # Four groups on a line at x = 0, 1, 5, 6.5: the greedy rule pairs (0,1) then (5,6.5).
    ids = ['a', 'b', 'c', 'd', 'e', 'f', 'g', 'h']
    xz = _xz(a=(0, 0), b=(0, 0.8), c=(1, 0), d=(1, 0.8), e=(5, 0), f=(5, 0.8), g=(6.5, 0),
             h=(6.5, 0.8))
    groups = [('a', 'b'), ('e', 'f'), ('c', 'd'), ('g', 'h')]
    clusters, nxt = cluster_groups(groups, xz, _order(ids), {}, 0, 0.5)
    assert sorted(clusters.values()) == [('a', 'b', 'c', 'd'), ('e', 'f', 'g', 'h')]
    assert nxt == 2


def test_greedy_is_greedy_not_optimal():
    # Units at x = 0, 2, 3, 5 (one group each): greedy takes (2,3) first and is left with
    # (0,5), although (0,2)+(3,5) would be cheaper in total. That is the documented rule.
    ids = [f'p{i}' for i in range(8)]
    pos = {0: 0.0, 1: 2.0, 2: 3.0, 3: 5.0}
    xz = {}
    groups = []
    for g, x in pos.items():
        a, b = ids[2 * g], ids[2 * g + 1]
        xz[a] = np.array([x, 0.0])
        xz[b] = np.array([x, 0.0])
        groups.append((a, b))
    clusters, _ = cluster_groups(groups, xz, _order(ids), {}, 0, 0.0)
    got = sorted(clusters.values())
    assert got == [('p0', 'p1', 'p6', 'p7'), ('p2', 'p3', 'p4', 'p5')]


def test_hysteresis_keeps_clusters_until_the_gain_is_large():
    ids = list('abcdefgh')
    groups = [('a', 'b'), ('c', 'd'), ('e', 'f'), ('g', 'h')]
    previous = {7: frozenset('abcd'), 9: frozenset('efgh')}
    # Previous clusters cost 1.0 + 1.0 m; greedy now prefers ab+ef and cd+gh (0.9 + 0.9 m):
    # a gain of 0.2 m, below 0.75 m per changed cluster, so the clusters stay.
    xz = _xz(a=(0, 0), b=(0, 0), c=(1.0, 0), d=(1.0, 0), e=(0, 0.9), f=(0, 0.9),
             g=(1.0, 0.9), h=(1.0, 0.9))
    clusters, nxt = cluster_groups(groups, xz, _order(ids), previous, 10, 0.75)
    assert clusters == {7: tuple('abcd'), 9: tuple('efgh')} and nxt == 10
    # Without hysteresis the greedy candidate wins; ids follow the member overlap.
    clusters, _ = cluster_groups(groups, xz, _order(ids), previous, 10, 0.0)
    assert sorted(clusters.values()) == [tuple('abef'), tuple('cdgh')]
    assert set(clusters) == {7, 9}
    # A large gain (6 m -> 1 m) switches even with hysteresis.
    xz = _xz(a=(0, 0), b=(0, 0), c=(3.0, 0), d=(3.0, 0), e=(0, 0.5), f=(0, 0.5),
             g=(3.0, 0.5), h=(3.0, 0.5))
    clusters, _ = cluster_groups(groups, xz, _order(ids), previous, 10, 0.75)
    assert sorted(clusters.values()) == [tuple('abef'), tuple('cdgh')]


def test_cluster_ids_are_stable_by_overlap():
    prev = {3: frozenset('abcd'), 5: frozenset('efgh')}
    clusters, nxt = assign_ids([tuple('efgh'), tuple('abcx'), tuple('wxyz')], prev, 6)
    assert clusters == {3: tuple('abcx'), 5: tuple('efgh'), 6: tuple('wxyz')} and nxt == 7


def test_odd_number_of_groups_is_refused():
    with pytest.raises(ValueError):
        cluster_groups([('a', 'b')], _xz(a=(0, 0), b=(1, 0)), {'a': 0, 'b': 1}, {}, 0, 0.0)


def test_compaction_pairs_nearby_half_groups_only():
    virtual = {'r1': False, 'v1': True, 'r2': False, 'v2': True, 'r3': False, 'v3': True}
    xz = _xz(r1=(0, 0), v1=(0, 1), r2=(1, 0), v2=(1, 1), r3=(20, 0), v3=(20, 1))
    out = compact_half_groups([('r1', 'v1'), ('r2', 'v2'), ('r3', 'v3')], virtual, xz, 4.0)
    assert ('r1', 'r2') in out and ('v1', 'v2') in out and ('r3', 'v3') in out
    # Too far apart: nothing changes.
    out = compact_half_groups([('r1', 'v1'), ('r3', 'v3')], virtual, xz, 4.0)
    assert out == [('r1', 'v1'), ('r3', 'v3')]
