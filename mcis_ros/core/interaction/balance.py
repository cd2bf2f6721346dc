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
Virtual characters and clusters as a pure function of a scene snapshot.

``plan_rebalance(snapshot, cfg)`` is what the clustering node runs and what the scene runs
itself when no clustering node answers: it returns a :class:`RebalancePlan` that
``InteractionScene.apply_rebalance`` carries out. Rules (in order):

1. Real characters whose partner is virtual are paired with each other, closest first,
   within ``max_pair_distance_m``; their virtual partners become a group of two.
2. Clusters need an even number of groups: groups of two virtual characters beyond that are
   dropped (farthest from any real character first); if one is missing, a new one is spawned
   ``spawn_distance_m`` beyond the group that is farthest from the others, facing the scene.
3. Clusters are recomputed with the greedy rule and hysteresis of ``clustering.py``.
"""

from dataclasses import dataclass, field
import json
import math
from typing import Any, Dict, List, Mapping, Tuple

from mcis_ros.core.config import SceneConfig
from mcis_ros.core.interaction.clustering import (
    cluster_groups, compact_half_groups, Group, Members)
from mcis_ros.core.interaction.wire import load_object, Reader
import numpy as np

MAX_ANGLE_RAD = 1.0e3  # |heading| in a message (rad)


@dataclass(frozen=True)
class CharacterState:
    """What balancing and clustering need to know about one character."""

    virtual: bool
    rank: int
    pelvis_xz: Tuple[float, float]
    heading: float = 0.0


@dataclass(frozen=True)
class SceneSnapshot:
    """The scene at a clip boundary, as published to the clustering node."""

    clip: int
    characters: Dict[str, CharacterState]
    groups: List[Group]
    clusters: Dict[int, Members]
    next_cluster_id: int

    def to_json(self) -> str:
        """Serialise (motion frame: x/z metres, Y up)."""
        return json.dumps({
            'clip': self.clip,
            'characters': {c: {'virtual': s.virtual, 'rank': s.rank,
                               'pelvis_xz': list(s.pelvis_xz), 'heading': s.heading}
                           for c, s in self.characters.items()},
            'groups': [list(g) for g in self.groups],
            'clusters': {str(k): list(m) for k, m in self.clusters.items()},
            'next_cluster_id': self.next_cluster_id})

    @staticmethod
    def from_json(text: str) -> 'SceneSnapshot':
        """Parse :meth:`to_json` output strictly (``wire.py``); MessageError saying what is bad."""
        r = Reader('scene_state')
        d = load_object(r.kind, text)
        chars = {}
        for c, s in r.obj(r.field(d, 'characters'), 'characters').items():
            s = r.obj(s, 'character', most=8)
            xz = r.seq(r.field(s, 'pelvis_xz'), 'pelvis_xz', length=2)
            chars[r.char_id(c, 'characters')] = CharacterState(
                r.boolean(r.field(s, 'virtual'), 'virtual'), r.integer(r.field(s, 'rank'), 'rank'),
                (r.number(xz[0], 'pelvis_xz'), r.number(xz[1], 'pelvis_xz')),
                r.number(r.field(s, 'heading', 0.0), 'heading', MAX_ANGLE_RAD))
        groups = _groups(r, r.field(d, 'groups'))
        clusters = _clusters(r, r.field(d, 'clusters'), set(chars))
        snap = SceneSnapshot(r.integer(r.field(d, 'clip'), 'clip'), chars, groups, clusters,
                             r.integer(r.field(d, 'next_cluster_id'), 'next_cluster_id'))
        try:
            _check_partition(snap.groups, set(snap.characters), 'snapshot groups')
        except ValueError as exc:
            raise r.fail('groups: not a partition of the characters') from exc
        return snap


@dataclass(frozen=True)
class RebalancePlan:
    """Groups, dropped and spawned virtual characters, and clusters for the next clip."""

    clip: int
    groups: List[Group]
    drop: List[str] = field(default_factory=list)
    spawn: List[Tuple[Group, Tuple[float, float, float]]] = field(default_factory=list)
    clusters: Dict[int, Members] = field(default_factory=dict)
    next_cluster_id: int = 0

    def to_json(self) -> str:
        """Serialise (spawn poses as motion-frame x, z, heading)."""
        return json.dumps({
            'clip': self.clip, 'groups': [list(g) for g in self.groups], 'drop': self.drop,
            'spawn': [{'group': list(g), 'pose': list(p)} for g, p in self.spawn],
            'clusters': {str(k): list(m) for k, m in self.clusters.items()},
            'next_cluster_id': self.next_cluster_id})

    @staticmethod
    def from_json(text: str) -> 'RebalancePlan':
        """Parse :meth:`to_json` output strictly (``wire.py``); MessageError saying what is bad."""
        r = Reader('clusters')
        d = load_object(r.kind, text)
        spawn = []
        for s in r.seq(r.field(d, 'spawn', []), 'spawn'):
            group = r.ids(r.field(s, 'group'), 'spawn group', length=2)
            x, z, heading = r.seq(r.field(s, 'pose'), 'spawn pose', length=3)
            spawn.append(((group[0], group[1]), (r.number(x, 'spawn pose'),
                                                 r.number(z, 'spawn pose'),
                                                 r.number(heading, 'spawn pose', MAX_ANGLE_RAD))))
        groups = _groups(r, r.field(d, 'groups'))
        listed = {c for g in groups for c in g}
        return RebalancePlan(
            r.integer(r.field(d, 'clip'), 'clip'), groups,
            list(r.ids(r.field(d, 'drop', []), 'drop')), spawn,
            _clusters(r, r.field(d, 'clusters'), listed),
            r.integer(r.field(d, 'next_cluster_id'), 'next_cluster_id'))


def _groups(r: Reader, value: Any) -> List[Group]:
    """Return the groups of a message: pairs of ids, each id in one group at most."""
    groups = [r.ids(g, 'groups', length=2) for g in r.seq(value, 'groups')]
    if len({c for g in groups for c in g}) != 2 * len(groups):
        raise r.fail('groups: an id in two groups')
    return [(a, b) for a, b in groups]


def _clusters(r: Reader, value: Any, known: set) -> Dict[int, Members]:
    """Return the clusters of a message: up to four known ids each, each id in one at most."""
    out = {r.key_integer(k, 'clusters'): r.ids(m, 'clusters', most=4)
           for k, m in r.obj(value, 'clusters').items()}
    members = [c for m in out.values() for c in m]
    if len(set(members)) != len(members) or not set(members) <= known:
        raise r.fail('clusters: an id in two clusters or in no group')
    return out


def _check_partition(groups: List[Group], ids: set, what: str) -> None:
    seen = [c for g in groups for c in g]
    if sorted(seen) != sorted(ids):
        raise ValueError(f'{what} do not partition the characters exactly once')


def plan_rebalance(snap: SceneSnapshot, cfg: SceneConfig) -> RebalancePlan:
    """Return the plan restoring the invariants (rules in the module docstring)."""
    virt = {c: s.virtual for c, s in snap.characters.items()}
    xz = {c: np.asarray(s.pelvis_xz, dtype=np.float64) for c, s in snap.characters.items()}
    order = {c: s.rank for c, s in snap.characters.items()}
    groups = compact_half_groups(snap.groups, virt, xz, cfg.max_pair_distance_m)
    with_real = [g for g in groups if not (virt[g[0]] and virt[g[1]])]
    all_virtual = [g for g in groups if virt[g[0]] and virt[g[1]]]
    need = (len(with_real) % 2) if with_real else 0
    drop: List[str] = []
    if len(all_virtual) > need:
        real_xz = np.array([xz[c] for c in virt if not virt[c]]).reshape(-1, 2)

        def remoteness(g):
            if not len(real_xz):
                return 0.0
            centre = (xz[g[0]] + xz[g[1]]) / 2.0
            return float(np.min(np.linalg.norm(real_xz - centre, axis=-1)))

        all_virtual.sort(key=remoteness)
        drop = [c for g in all_virtual[need:] for c in g]
        all_virtual = all_virtual[:need]
    spawn: List[Tuple[Group, Tuple[float, float, float]]] = []
    new_groups = with_real + all_virtual
    if need and not all_virtual:
        pose = filler_pose(with_real, xz, cfg.spawn_distance_m)
        taken = set(snap.characters)
        names = []
        n = 0
        while len(names) < 2:
            name = f'virtual_{snap.clip}_{n}'
            n += 1
            if name not in taken:
                names.append(name)
        group = (names[0], names[1])
        spawn.append((group, pose))
        new_groups = new_groups + [group]
        for c in group:
            xz[c] = np.array(pose[:2])
            order[c] = max(order.values(), default=-1) + 1
    previous = {k: frozenset(m) for k, m in snap.clusters.items()}
    clusters, next_id = ({}, snap.next_cluster_id) if not new_groups else cluster_groups(
        new_groups, xz, order, previous, snap.next_cluster_id, cfg.cluster_hysteresis_m)
    return RebalancePlan(snap.clip, new_groups, drop, spawn, clusters, next_id)


def filler_pose(with_real: List[Group], xz: Mapping[str, np.ndarray],
                distance_m: float) -> Tuple[float, float, float]:
    """Return (x, z, heading) for a filler group: beyond the loneliest group, facing in."""
    centres = np.array([(xz[a] + xz[b]) / 2.0 for a, b in with_real])
    scene_centre = centres.mean(0)
    d = np.linalg.norm(centres[:, None] - centres[None, :], axis=-1)
    d[np.diag_indices_from(d)] = np.inf
    lonely = int(np.argmax(d.min(axis=1))) if len(centres) > 1 else 0
    direction = centres[lonely] - scene_centre
    if np.linalg.norm(direction) < 1e-6:
        direction = np.array([1.0, 0.0])
    direction = direction / np.linalg.norm(direction)
    pos = centres[lonely] + direction * distance_m
    return (float(pos[0]), float(pos[1]), float(math.atan2(-direction[0], -direction[1])))


def cluster_index(clusters: Mapping[int, Members]) -> Dict[str, int]:
    """Return {character: cluster id}."""
    return {c: k for k, m in clusters.items() for c in m}
