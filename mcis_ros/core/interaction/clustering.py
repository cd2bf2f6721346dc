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
Groups, 4-character clusters and the pairings a planner chooses between (pure functions).

Vocabulary: a *group* is an ordered pair of character ids generated together; a *cluster* is
two groups, i.e. four characters, whose re-grouping a planner decides. A cluster's members are
kept in a canonical order (creation order of the characters); its *pairing index* names one of
the three ways to split four characters into two pairs (``PAIRINGS``).

Greedy clustering rule (the seed: "a 4-character group is formed by a greedy distance-based
strategy"): the units are the current groups (a pair is never split by clustering; only the
planner changes partners), placed at the mean pelvis x/z of their two members.

1. Candidate: repeatedly take the two unclustered groups whose centres are closest (ties:
   earlier groups first) and make them a cluster.
2. Keep-candidate: every previous cluster whose four members still form two current groups is
   kept; the remaining groups are clustered by rule 1.
3. Hysteresis: the candidate replaces the keep-candidate only if the summed within-cluster
   centre distance drops by more than ``hysteresis_m`` times the number of clusters that change.
4. Cluster ids are stable: a new cluster takes the id of the previous cluster it shares the most
   members with (at least two; greedy by overlap), otherwise a fresh id.

An odd number of groups cannot be clustered: the caller first fills up with a group of two
virtual characters (see ``InteractionScene``).
"""

from typing import Dict, FrozenSet, Iterable, List, Mapping, Sequence, Tuple

import numpy as np

Group = Tuple[str, str]
Members = Tuple[str, str, str, str]

# The three ways to pair four members (indices into the cluster's member tuple).
PAIRINGS: Tuple[Tuple[Tuple[int, int], Tuple[int, int]], ...] = (
    ((0, 1), (2, 3)), ((0, 2), (1, 3)), ((0, 3), (1, 2)),
)


def pairing_groups(members: Sequence[str], index: int) -> Tuple[Group, Group]:
    """Return the two groups of pairing ``index`` (0, 1 or 2) of four members."""
    if index not in (0, 1, 2):
        raise ValueError(f'pairing index must be 0, 1 or 2, got {index!r}')
    (a, b), (c, d) = PAIRINGS[index]
    return (members[a], members[b]), (members[c], members[d])


def pairing_index(members: Sequence[str], groups: Iterable[Group]) -> int:
    """Return the index of the pairing that ``groups`` form on ``members`` (-1 if none)."""
    pairs = {frozenset(g) for g in groups}
    for idx in range(3):
        g1, g2 = pairing_groups(members, idx)
        if frozenset(g1) in pairs and frozenset(g2) in pairs:
            return idx
    return -1


def _greedy(units: List[int], centres: np.ndarray) -> List[Tuple[int, int]]:
    """Pair units by repeatedly taking the closest remaining two (ties: lower index first)."""
    left = list(units)
    out = []
    if len(left) < 2:
        return out
    idx = np.asarray(left)
    d = np.linalg.norm(centres[idx][:, None] - centres[idx][None, :], axis=-1)
    d[np.diag_indices_from(d)] = np.inf
    alive = np.ones(len(left), bool)
    order = np.argsort(d, axis=None, kind='stable')
    for flat in order:
        i, j = divmod(int(flat), len(left))
        if i < j and alive[i] and alive[j]:
            out.append((left[i], left[j]))
            alive[i] = alive[j] = False
            if alive.sum() < 2:
                break
    return out


def cluster_groups(groups: Sequence[Group], positions_xz: Mapping[str, np.ndarray],
                   order: Mapping[str, int],
                   previous: Mapping[int, FrozenSet[str]], next_id: int,
                   hysteresis_m: float) -> Tuple[Dict[int, Members], int]:
    """
    Return ``({cluster_id: members}, next_id)`` for the current groups (rule in module doc).

    ``order`` gives every character's canonical rank (members are sorted by it);
    ``previous`` maps earlier cluster ids to their member sets.
    """
    if len(groups) % 2:
        raise ValueError(f'cannot cluster an odd number of groups ({len(groups)})')
    centres = np.array([(np.asarray(positions_xz[a]) + np.asarray(positions_xz[b])) / 2.0
                        for a, b in groups]).reshape(-1, 2)
    member_sets = [frozenset(g) for g in groups]
    all_units = list(range(len(groups)))
    candidate = _greedy(all_units, centres)

    kept: List[Tuple[int, int]] = []
    used = set()
    for members in previous.values():
        parts = [u for u in all_units if member_sets[u] <= members and u not in used]
        if len(parts) == 2:
            kept.append((parts[0], parts[1]))
            used.update(parts)
    keep_candidate = kept + _greedy([u for u in all_units if u not in used], centres)

    def cost(pairs):
        return sum(float(np.linalg.norm(centres[i] - centres[j])) for i, j in pairs)

    def as_sets(pairs):
        return {member_sets[i] | member_sets[j] for i, j in pairs}

    changed = len(as_sets(candidate) - as_sets(keep_candidate))
    chosen = keep_candidate
    if changed and cost(keep_candidate) - cost(candidate) > hysteresis_m * changed:
        chosen = candidate

    clusters = [tuple(sorted(member_sets[i] | member_sets[j], key=lambda c: order[c]))
                for i, j in chosen]
    return assign_ids(clusters, previous, next_id)


def assign_ids(clusters: Sequence[Members], previous: Mapping[int, FrozenSet[str]],
               next_id: int) -> Tuple[Dict[int, Members], int]:
    """Give clusters stable ids: most shared members with a previous cluster (>= 2)."""
    overlaps = []
    for n, members in enumerate(clusters):
        for cid, prev in previous.items():
            k = len(set(members) & prev)
            if k >= 2:
                overlaps.append((-k, cid, n))
    overlaps.sort()
    out: Dict[int, Members] = {}
    taken_new = set()
    for _, cid, n in overlaps:
        if cid in out or n in taken_new:
            continue
        out[cid] = clusters[n]
        taken_new.add(n)
    for n, members in enumerate(clusters):
        if n not in taken_new:
            out[next_id] = members
            next_id += 1
    return dict(sorted(out.items())), next_id


def compact_half_groups(groups: Sequence[Group], virtual: Mapping[str, bool],
                        positions_xz: Mapping[str, np.ndarray],
                        max_distance_m: float) -> List[Group]:
    """
    Pair up real characters whose partners are virtual, closest first, within a distance.

    Returns the new group list: ``(r1, v1), (r2, v2)`` become ``(r1, r2), (v1, v2)`` when r1
    and r2 are at most ``max_distance_m`` apart; all other groups are unchanged.
    """
    out = [tuple(g) for g in groups]
    while True:
        halves = [n for n, (a, b) in enumerate(out) if virtual[a] != virtual[b]]
        best = None
        for i in range(len(halves)):
            for j in range(i + 1, len(halves)):
                ri = _real_of(out[halves[i]], virtual)
                rj = _real_of(out[halves[j]], virtual)
                d = float(np.linalg.norm(np.asarray(positions_xz[ri]) -
                                         np.asarray(positions_xz[rj])))
                if d <= max_distance_m and (best is None or d < best[0]):
                    best = (d, halves[i], halves[j])
        if best is None:
            return out
        _, i, j = best
        ri, vi = _real_of(out[i], virtual), _virtual_of(out[i], virtual)
        rj, vj = _real_of(out[j], virtual), _virtual_of(out[j], virtual)
        out[i] = (ri, rj)
        out[j] = (vi, vj)


def _real_of(group: Group, virtual: Mapping[str, bool]) -> str:
    return group[0] if not virtual[group[0]] else group[1]


def _virtual_of(group: Group, virtual: Mapping[str, bool]) -> str:
    return group[0] if virtual[group[0]] else group[1]
