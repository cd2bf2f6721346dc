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
from typing import Dict, List, Mapping, Tuple

from mcis_ros.core.config import SceneConfig
from mcis_ros.core.interaction.clustering import (
    cluster_groups, compact_half_groups, Group, Members)
import numpy as np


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
        """Parse :meth:`to_json` output; raises ValueError naming what is wrong."""
        try:
            d = json.loads(text)
            chars = {str(c): CharacterState(bool(s['virtual']), int(s['rank']),
                                            (float(s['pelvis_xz'][0]), float(s['pelvis_xz'][1])),
                                            float(s.get('heading', 0.0)))
                     for c, s in d['characters'].items()}
            groups = [(str(a), str(b)) for a, b in d['groups']]
            clusters = {int(k): tuple(str(c) for c in m) for k, m in d['clusters'].items()}
            snap = SceneSnapshot(int(d['clip']), chars, groups, clusters,
                                 int(d['next_cluster_id']))
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ValueError(f'malformed scene snapshot: {exc}') from exc
        _check_partition(snap.groups, set(snap.characters), 'snapshot groups')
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
        """Parse :meth:`to_json` output; raises ValueError naming what is wrong."""
        try:
            d = json.loads(text)
            spawn = []
            for s in d.get('spawn', []):
                pose = tuple(float(v) for v in s['pose'])
                if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
                    raise ValueError('spawn pose must be three finite numbers')
                spawn.append(((str(s['group'][0]), str(s['group'][1])), pose))
            return RebalancePlan(
                int(d['clip']), [(str(a), str(b)) for a, b in d['groups']],
                [str(c) for c in d.get('drop', [])], spawn,
                {int(k): tuple(str(c) for c in m) for k, m in d['clusters'].items()},
                int(d['next_cluster_id']))
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ValueError(f'malformed rebalance plan: {exc}') from exc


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
