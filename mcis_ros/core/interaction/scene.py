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
The coordinatable interaction space (the seed's Section 3.3): N characters, clip by clip.

One :class:`InteractionScene` serves the offline tools, the RL environment and the live
synthesis node. State: characters with stable ids and their own motion history (262-d rows
in the world frame), the current two-character groups and the 4-character clusters.

One :meth:`InteractionScene.step` produces the next clip for every character given a plan
(a pairing index per cluster): re-group by the plan, take each character's OWN last k frames as
the inpainting prefix (also when its partner changed), map each pair into the model's
canonical frame and back, and generate all groups, guided by the social-distance and
smoothness terms (``guidance.py``; who guides whom: ``social.py``). ``generation='sequential'``
follows Algorithm 1 literally (group after group, each guided by the groups already generated
this step); ``generation='batched'`` generates all groups in one batch, each guided by the
other groups' x0 estimates from the previous denoising step. The DDIM step count is an
argument of the step (``steps``; None: the sampler's default) and comes back in its result.

Rigid decoding: the model decodes joint positions whose bones stretch from frame to frame.
Each character keeps the bone lengths of its first generated window (median over its frames,
as decoded: its :class:`Skeleton`) for its whole life, and every window it gets is projected
onto them (``representation.rigid_features``) before it joins the history, so that the next
clip's prefix, the step results, the recording and everything exported from them are rigid.

Virtual characters fill groups and clusters that are short of real ones. They are generated
like everybody else, flagged, never reported as real, and recycled: a character that leaves
becomes virtual (so its partner's motion stays continuous), and a character that joins without
a spawn pose takes over a virtual character (and its motion). Surplus virtual characters are
dropped; see :meth:`InteractionScene.rebalance`. New pairs (a join with a spawn pose, or a
virtual pair that rebalancing adds) are pending until the next step, which generates all of
their first windows in one batch before the clip (:meth:`InteractionScene.spawn_pending`).
Offline scenes record every clip (``recording.py``) for :meth:`InteractionScene.to_sequence`.
"""

from dataclasses import dataclass, field
import itertools
import math
import time
from typing import Dict, FrozenSet, List, Mapping, Optional, Sequence, Tuple

from mcis_ros.core.config import SceneConfig
from mcis_ros.core.errors import SceneError  # noqa: F401 - raised here, importable from here
from mcis_ros.core.interaction.balance import (
    CharacterState, plan_rebalance, RebalancePlan, SceneSnapshot)
from mcis_ros.core.interaction.clustering import (
    cluster_groups, Group, Members, pairing_groups, pairing_index)
from mcis_ros.core.interaction.guidance import InteractionGuidance
from mcis_ros.core.interaction.ids import id_problem
from mcis_ros.core.interaction.recording import ClipRecord, to_sequence
from mcis_ros.core.interaction.resume import ResumeState
from mcis_ros.core.interaction.social import (
    batched_guidance, first_clip_guidance, sequential_guidance)
from mcis_ros.core.motion.representation import (
    FEATURE_DIM, feature_positions, heading_frame, heading_of, rigid_features,
    transform_features)
from mcis_ros.core.motion.sequence import MotionSequence
from mcis_ros.core.motion.skeleton import Skeleton
from mcis_ros.core.sampler.clips import pair_bone_lengths, PairClipSampler, rigid_pairs
import numpy as np
import torch


@dataclass
class Character:
    """
    One character: id, flags, own motion history (world-frame 262-d rows).

    A spawned character is pending until the next step generates its first window: no
    history and no skeleton yet, only the spawn pose (x_m, z_m, heading_rad) it will have.
    """

    cid: str
    virtual: bool
    rank: int
    history: Optional[np.ndarray]  # (H, 262); None while pending
    skeleton: Optional[Skeleton] = None
    joined_frame: int = 0        # scene frame at which it entered the streams
    spawn_pose: Optional[np.ndarray] = None  # (3,) while pending

    @property
    def pending(self) -> bool:
        """Return whether its first window is still to be generated (a spawn, next step)."""
        return self.history is None

    @property
    def pelvis_xz(self) -> np.ndarray:
        """Return the current pelvis x/z (m); a pending character's spawn position."""
        if self.history is None:
            return np.asarray(self.spawn_pose[:2], dtype=np.float64)
        return self.history[-1, [0, 2]].astype(np.float64)

    @property
    def heading(self) -> float:
        """Return the current heading angle (rad, 0 = +Z); a pending one's spawn heading."""
        if self.history is None:
            return float(self.spawn_pose[2])
        return float(heading_of(feature_positions(self.history[-1])))


@dataclass
class StepResult:
    """What one step produced."""

    clip_index: int
    start_frame: int
    positions: Dict[str, np.ndarray]     # id -> (w, 22, 3) world positions of the new frames
    groups: List[Group]                  # the groups that generated this clip
    clusters: Dict[int, Members]         # clusters after the step (for the next plan)
    virtual: Dict[str, bool]
    model_seconds: float
    steps: int                           # DDIM steps the clip was generated with
    regrouped: List[str] = field(default_factory=list)  # characters whose partner changed
    ignored_decisions: int = 0           # plan entries for unknown clusters
    undecided_clusters: int = 0          # clusters without a decision (kept their groups)


class InteractionScene:
    """The interaction space of N characters; see the module docstring."""

    def __init__(self, sampler: PairClipSampler, cfg: SceneConfig = SceneConfig(),
                 seed: int = 0, layout: str = 'grid', record: bool = True):
        if layout not in ('grid', 'origin'):
            raise SceneError(f"layout must be 'grid' or 'origin', got {layout!r}")
        self.sampler = sampler
        self.cfg = cfg
        self.layout = layout
        self.record = record
        self.k = sampler.clip.prefix_frames
        self.w = sampler.clip.clip_frames
        if self.k < 1:
            raise SceneError('the interaction space needs prefix_frames >= 1')
        self.generator = torch.Generator().manual_seed(int(seed))
        self.rng = np.random.default_rng(seed)
        self.guidance = InteractionGuidance(cfg.guidance, sampler.bundle.normalizer, self.k)
        self.characters: Dict[str, Character] = {}
        self.groups: List[Group] = []
        self.clusters: Dict[int, Members] = {}
        self.frame = 0
        self.clip_index = 0
        self._next_cluster_id = 0
        self._rank = itertools.count()
        self._virtual_names = itertools.count()
        self._real_names = itertools.count()
        self.clips: List[ClipRecord] = []
        # id -> skeleton offsets (22, 3) of every id recorded (for to_sequence)
        self._offsets: Dict[str, np.ndarray] = {}
        # spawned pairs (A, B, A's pose) whose first window the next step generates
        self._pending: List[Tuple[Character, Character, np.ndarray]] = []

    def set_config(self, cfg: SceneConfig) -> None:
        """Use ``cfg`` from the next step on (the guidance is rebuilt from it)."""
        self.cfg = cfg
        self.guidance = InteractionGuidance(cfg.guidance, self.sampler.bundle.normalizer, self.k)

    # ------------------------------------------------------------------ queries
    @property
    def real_ids(self) -> List[str]:
        """Return the ids of real characters in creation order."""
        return [c.cid for c in sorted(self.characters.values(), key=lambda c: c.rank)
                if not c.virtual]

    @property
    def virtual_ids(self) -> List[str]:
        """Return the ids of virtual characters in creation order."""
        return [c.cid for c in sorted(self.characters.values(), key=lambda c: c.rank)
                if c.virtual]

    def partner_of(self, cid: str) -> Optional[str]:
        """Return the current partner of a character (None if it has no group)."""
        for a, b in self.groups:
            if cid in (a, b):
                return b if cid == a else a
        return None

    def cluster_of(self, cid: str) -> Optional[int]:
        """Return the id of the cluster a character is in."""
        for k, members in self.clusters.items():
            if cid in members:
                return k
        return None

    def current_pairing(self, cluster_id: int) -> int:
        """Return the pairing index the current groups form in a cluster."""
        return pairing_index(self.clusters[cluster_id], self.groups)

    @property
    def pending_ids(self) -> List[str]:
        """Return the ids of the characters whose first window the next step generates."""
        return [c.cid for c in sorted(self.characters.values(), key=lambda c: c.rank)
                if c.pending]

    def recent_positions(self, cid: str, frames: int) -> np.ndarray:
        """Return the last ``frames`` world positions (frames, 22, 3) of a character."""
        ch = self._get(cid)
        if ch.pending:
            raise SceneError(f'{cid!r} joined and has no motion until the next clip')
        return feature_positions(ch.history[-frames:])

    # ------------------------------------------------------------------ setup
    def reset(self, num_characters: int, ids: Optional[Sequence[str]] = None) -> StepResult:
        """Start a scene of real characters: lay out groups and generate the first clip."""
        if not isinstance(num_characters, int) or num_characters < 1:
            raise SceneError(f'need at least one character, got {num_characters!r}')
        if num_characters > self.cfg.max_characters:
            raise SceneError(f'{num_characters} characters exceed max_characters='
                             f'{self.cfg.max_characters}')
        ids = list(ids) if ids is not None else [self._fresh_real_id() for _ in
                                                 range(num_characters)]
        if len(ids) != num_characters or len(set(ids)) != num_characters:
            raise SceneError('ids must be unique, one per character')
        if any(id_problem(c) for c in ids):
            raise SceneError(next(id_problem(c) for c in ids if id_problem(c)))
        self.characters.clear()
        self._offsets.clear()
        self._pending = []
        self.groups, self.clusters, self.clips = [], {}, []
        self.frame = self.clip_index = 0
        names = list(ids)
        if len(names) % 2:
            names.append(self._fresh_virtual_id())
        if (len(names) // 2) % 2:
            names += [self._fresh_virtual_id(), self._fresh_virtual_id()]
        virtual = {n: n not in ids for n in names}
        groups = [(names[i], names[i + 1]) for i in range(0, len(names), 2)]
        anchors, headings = self._layout(len(groups))
        steps = self.sampler.steps
        feats = self.sampler.first_clip(heading_frame(anchors, headings), self.generator,
                                        first_clip_guidance(self.guidance, len(groups)), steps)
        for g, (a, b) in enumerate(groups):
            for p, cid in enumerate((a, b)):
                self._create(cid, virtual[cid], feats[g, :, p])
        self.groups = groups
        self.clusters, self._next_cluster_id = cluster_groups(
            groups, self._positions_xz(), self._order(), {}, 0, 0.0)
        result = self._finish_clip(groups, 0, feats.shape[1], 0.0, steps, [], 0, 0)
        return result

    def _layout(self, num_groups: int) -> Tuple[np.ndarray, np.ndarray]:
        """Return group anchors (G, 3) and headings (G,) of the initial layout."""
        anchors = np.zeros((num_groups, 3))
        headings = np.zeros(num_groups)
        if self.layout == 'origin':
            return anchors, headings  # InterGen baseline: every pair in its own frame
        num_clusters = num_groups // 2
        side = int(math.ceil(math.sqrt(num_clusters)))
        s = self.cfg.cluster_spacing_m
        for c in range(num_clusters):
            cx = (c % side - (side - 1) / 2.0) * s
            cz = (c // side - (side - 1) / 2.0) * s
            for j, sign in enumerate((-1.0, 1.0)):
                anchors[2 * c + j] = (cx + sign * self.cfg.group_offset_m, 0.0, cz)
                headings[2 * c + j] = 0.0 if sign < 0 else math.pi
        return anchors, headings

    def _create(self, cid: str, virtual: bool, rows: np.ndarray) -> Character:
        """
        Add a character from its first generated window ``rows`` (T, 262), made rigid.

        Its skeleton, and so its bone lengths for the rest of its life (also under a new id),
        has the median bone lengths of that window as decoded (``Skeleton.from_positions``);
        the window is projected onto them (``rigid_features``) before it becomes the history
        (a spawned pair's window is made rigid as a pair: :meth:`spawn_pending`).
        """
        skeleton = Skeleton.from_positions(feature_positions(rows), name=cid)
        rows = rigid_features(rows, skeleton.bone_lengths_m)
        ch = Character(cid, virtual, next(self._rank), np.asarray(rows, dtype=np.float32),
                       skeleton, self.frame)
        self.characters[cid] = ch
        if self.record:
            self._offsets[cid] = skeleton.offsets_m
        return ch

    # ------------------------------------------------------------------ join / leave
    def add_character(self, cid: Optional[str] = None,
                      pose: Optional[Sequence[float]] = None) -> str:
        """
        Add a real character; return its id. Takes effect from the next clip.

        ``pose`` = (x_m, z_m, heading_rad) in the motion frame (Y up; heading 0 faces +Z). With
        a pose, a new character (and a virtual partner) is spawned there. Without one, the
        newcomer takes over a virtual character (and its motion), or is spawned
        ``spawn_distance_m`` beyond the scene if there is none. Raises SceneError (and
        changes nothing) on an id that breaks the id rule (``ids.py``) or is taken by a real or
        virtual character (pending ones included), a full scene, or a pose that is malformed
        or farther than ``spawn_radius_m`` from the origin.

        Nothing is generated here: a spawned pair is pending (:meth:`spawn_pending`) until
        the next step generates its first window, so that a join is answered at once and
        never holds up the clip being generated (issue 15: a join made the next clip wait
        for a model run of its own).
        """
        if cid is not None and id_problem(cid):
            raise SceneError(id_problem(cid))
        if cid is not None and cid in self.characters:
            kind = 'a virtual' if self.characters[cid].virtual else 'a real'
            raise SceneError(f'duplicate id: {cid!r} already exists ({kind} character)')
        if len(self.real_ids) + 1 > self.cfg.max_characters:
            raise SceneError(f'scene is full (max_characters={self.cfg.max_characters})')
        if pose is not None:
            self._check_pose(pose)
        if not self.characters:
            raise SceneError('the scene has not been reset yet')
        new_id = cid if cid is not None else self._fresh_real_id()
        if pose is None:
            donor = self._virtual_to_recycle()
            if donor is not None:
                self._rename(donor, new_id, virtual=False)
                self.rebalance()
                return new_id
            pose = self._auto_spawn_pose()
        self._spawn_pairs([(new_id, False), (self._fresh_virtual_id(), True)],
                          np.asarray(pose, dtype=np.float64))
        self.rebalance()
        return new_id

    def _check_pose(self, pose: Sequence[float]) -> None:
        """Raise SceneError unless ``pose`` is three finite numbers within the spawn radius."""
        try:
            p = np.asarray(pose, dtype=np.float64)
        except (TypeError, ValueError):
            p = np.zeros(0)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise SceneError('spawn pose must be three finite numbers (x_m, z_m, heading_rad)')
        distance = math.hypot(p[0], p[1])
        if distance > self.cfg.spawn_radius_m:
            raise SceneError(f'spawn pose is {distance:.4g} m from the origin, beyond '
                             f'spawn_radius_m = {self.cfg.spawn_radius_m:g} m')

    def remove_character(self, cid: str) -> None:
        """Remove a real character; its partner gets a virtual partner from the next clip."""
        ch = self.characters.get(cid)
        if ch is None:
            raise SceneError(f'unknown id: {cid!r}')
        if ch.virtual:
            raise SceneError(f'{cid!r} is a virtual character, not one that can leave')
        # The leaver continues as a virtual character so that nobody's motion jumps.
        self._rename(cid, self._fresh_virtual_id(), virtual=True)
        self.rebalance()

    def _virtual_to_recycle(self) -> Optional[str]:
        """Return the virtual character a newcomer should take over, if any."""
        virt = {c: self.characters[c].virtual for c in self.characters}
        halves = [g for g in self.groups if virt[g[0]] != virt[g[1]]]
        if halves:
            return halves[0][0] if virt[halves[0][0]] else halves[0][1]
        vv = [g for g in self.groups if virt[g[0]] and virt[g[1]]]
        return vv[0][0] if vv else None

    def _auto_spawn_pose(self) -> np.ndarray:
        xz = np.array([c.pelvis_xz for c in self.characters.values()])
        centre = xz.mean(0)
        radius = float(np.max(np.linalg.norm(xz - centre, axis=-1))) if len(xz) else 0.0
        angle = float(self.rng.uniform(0, 2 * math.pi))
        direction = np.array([math.sin(angle), math.cos(angle)])
        pos = centre + direction * (radius + self.cfg.spawn_distance_m)
        return np.array([pos[0], pos[1], angle + math.pi])  # face the scene

    def _rename(self, old: str, new: str, virtual: bool) -> None:
        ch = self.characters.pop(old)
        ch.cid = new
        ch.virtual = virtual
        ch.joined_frame = self.frame
        self.characters[new] = ch
        if self.record and ch.skeleton is not None:  # a pending one's come with its window
            self._offsets[new] = ch.skeleton.offsets_m
        self.groups = [tuple(new if c == old else c for c in g) for g in self.groups]
        self.clusters = {k: tuple(new if c == old else c for c in m)
                         for k, m in self.clusters.items()}

    def _spawn_pairs(self, pair: Sequence[Tuple[str, bool]], pose: np.ndarray) -> None:
        """
        Add a new group that the next step leads, person A first, to ``pose`` (pending).

        Both characters exist from now on (ids, ranks, the group; their spawn pose stands for
        their position and heading), and :meth:`spawn_pending` generates their first window
        at the start of the next step.
        """
        pose = np.asarray(pose, dtype=np.float64)
        chars = []
        for p, (cid, virtual) in enumerate(pair):
            # B's heading: facing A's, as a generated pair mostly stands
            at = pose if p == 0 else pose + np.array([0.0, 0.0, math.pi])
            ch = Character(cid, virtual, next(self._rank), None, None, self.frame, at)
            self.characters[cid] = ch
            chars.append(ch)
        self._pending.append((chars[0], chars[1], pose))
        self.groups = self.groups + [(pair[0][0], pair[1][0])]

    def spawn_pending(self, steps: Optional[int] = None) -> List[str]:
        """
        Generate the first window of every pending pair (one batched first clip); their ids.

        ``steps``: DDIM steps (None: the sampler's default); :meth:`step` calls it first with
        the clip's own. Each pair's window is generated at the origin and then turned and
        moved: the newcomers continue from its last frame (their history), so A's pelvis is
        at the pose's (x, z) on that frame, and A's hips (``heading_of``, as every heading
        here) face the pose's heading on the frame after it, the first one streamed, as A's
        last turn per frame carries on (a character spinning turns by a tenth of a radian a
        frame). A pair whose characters have all gone (dropped) before is not generated.
        """
        pairs = [(a, b, pose) for a, b, pose in self._pending
                 if any(self.characters.get(c.cid) is c for c in (a, b))]
        self._pending = []
        if not pairs:
            return []
        n = len(pairs)
        origin = heading_frame(np.zeros((n, 3)), np.zeros(n))
        feats = self.sampler.first_clip(origin, self.generator, None, steps)  # (n, T, 2, F)
        # Rigid first (the lengths _materialize takes, and does not project again), so that
        # the hips turned to the pose are the ones streamed.
        feats = rigid_pairs(feats, pair_bone_lengths(feats))
        made = []
        for i, (a, b, pose) in enumerate(pairs):
            pos = feature_positions(feats[i, -2:, 0])  # A's last two poses (2, 22, 3)
            h_prev, h_last = heading_of(pos)
            turn = math.remainder(float(h_last - h_prev), 2.0 * math.pi)
            last = heading_frame(pos[-1, 0], np.array(h_last + turn))  # to canonical
            spawn = heading_frame(np.array([pose[0], 0.0, pose[1]]), np.array(pose[2]))
            rows = np.stack([transform_features(transform_features(feats[i, :, p], last,
                                                                   False), spawn, True)
                             for p in range(2)], axis=1)  # (T, 2, F)
            for p, ch in enumerate((a, b)):
                if self.characters.get(ch.cid) is ch:
                    self._materialize(ch, rows[:, p])
                    made.append(ch.cid)
        return made

    def _materialize(self, ch: Character, rows: np.ndarray) -> None:
        """Give a pending character its first window ``rows`` (T, 262, rigid) and skeleton."""
        ch.skeleton = Skeleton.from_positions(feature_positions(rows), name=ch.cid)
        ch.history = np.asarray(rows, dtype=np.float32)
        ch.spawn_pose = None
        if self.record:
            self._offsets[ch.cid] = ch.skeleton.offsets_m

    # ------------------------------------------------------------------ virtual balance
    def snapshot(self) -> SceneSnapshot:
        """Return the state that balancing and clustering need (see ``balance.py``)."""
        chars = {c: CharacterState(ch.virtual, ch.rank, tuple(float(v) for v in ch.pelvis_xz),
                                   ch.heading) for c, ch in self.characters.items()}
        return SceneSnapshot(self.clip_index, chars, list(self.groups), dict(self.clusters),
                             self._next_cluster_id)

    def rebalance(self) -> RebalancePlan:
        """Restore every invariant with the scene's own plan (``balance.plan_rebalance``)."""
        plan = plan_rebalance(self.snapshot(), self.cfg)
        self.apply_rebalance(plan)
        return plan

    def apply_rebalance(self, plan: RebalancePlan) -> None:
        """
        Carry out a rebalance plan (e.g. one computed by the clustering node).

        Raises SceneError and changes nothing if the plan is stale (another clip) or does not
        fit the current characters: dropped ids must be virtual, spawned ids new, and the
        groups must hold every remaining character exactly once.
        """
        if plan.clip != self.clip_index:
            raise SceneError(f'plan is for clip {plan.clip}, the scene is at {self.clip_index}')
        spawned = {c for g, _ in plan.spawn for c in g}
        for c in plan.drop:
            if c not in self.characters or not self.characters[c].virtual:
                raise SceneError(f'plan drops {c!r}, which is not a virtual character here')
        if spawned & set(self.characters):
            raise SceneError('plan spawns ids that already exist')
        remaining = (set(self.characters) - set(plan.drop)) | spawned
        listed = [c for g in plan.groups for c in g]
        if sorted(listed) != sorted(remaining):
            raise SceneError('plan groups do not hold every character exactly once')
        clustered = sorted(c for m in plan.clusters.values() for c in m)
        if clustered != sorted(remaining) or any(len(m) != 4 for m in plan.clusters.values()):
            raise SceneError('plan clusters do not cover every character in fours')
        for c in plan.drop:
            del self.characters[c]
        self.groups = [g for g in plan.groups if not (set(g) & spawned)]
        for group, pose in plan.spawn:
            self._spawn_pairs([(group[0], True), (group[1], True)], np.asarray(pose))
        self.groups = [tuple(g) for g in plan.groups]
        self.clusters = {k: tuple(m) for k, m in plan.clusters.items()}
        self._next_cluster_id = plan.next_cluster_id

    # ------------------------------------------------------------------ stepping
    def apply_plan(self, plan: Optional[Mapping[int, int]]) -> Tuple[List[Group], int, int]:
        """
        Return the groups for the next clip, plus (ignored, undecided) counts.

        ``plan`` maps cluster ids to pairing indices (0, 1, 2); clusters without a decision
        keep their current pairing; decisions for unknown clusters are ignored and counted.
        """
        plan = dict(plan or {})
        for v in plan.values():
            if v not in (0, 1, 2):
                raise SceneError(f'pairing index must be 0, 1 or 2, got {v!r}')
        ignored = sum(1 for k in plan if k not in self.clusters)
        undecided = 0
        groups: List[Group] = []
        virt = {c: ch.virtual for c, ch in self.characters.items()}
        for k, members in self.clusters.items():
            idx = plan.get(k)
            if idx is None:
                undecided += 1
                idx = pairing_index(members, self.groups)
            for g in pairing_groups(members, idx):
                # Person A (the canonical reference) is the real one, else the older one.
                a, b = g
                if virt[a] and not virt[b]:
                    a, b = b, a
                groups.append((a, b))
        return groups, ignored, undecided

    def step(self, plan: Optional[Mapping[int, int]] = None, steps: Optional[int] = None,
             rebalance: bool = True, sampler: Optional[PairClipSampler] = None) -> StepResult:
        """
        Generate the next clip for every character under ``plan`` (see apply_plan).

        ``steps``: DDIM steps of this clip (None: the sampler's default); the result says
        which were used. With ``rebalance`` (offline use) the scene then restores its
        invariants itself; the live node passes False and applies the clustering node's plan
        (``apply_rebalance``). ``sampler``: generate this clip with another sampler whose
        model has the scene model's clip layout and normaliser (the live graph's distilled
        student under load; ``checkpoint.student_mismatch``); the scene's own stays the
        default of every other clip.
        """
        if sampler is not None and sampler is not self.sampler:
            own, self.sampler = self.sampler, sampler
            try:
                return self.step(plan, steps, rebalance)
            finally:
                self.sampler = own
        if not self.characters:
            raise SceneError('the scene has not been reset yet')
        try:
            steps = self.sampler.steps_for(steps)
        except ValueError as exc:
            raise SceneError(str(exc)) from exc
        groups, ignored, undecided = self.apply_plan(plan)  # checks the plan first
        t0 = time.perf_counter()
        self.spawn_pending(steps)  # the joins since the last clip: their first windows
        spawn_s = time.perf_counter() - t0
        before = {c: self.partner_of(c) for c in self.characters}
        hist_a = np.stack([self.characters[a].history[-self.k:] for a, _ in groups])
        hist_b = np.stack([self.characters[b].history[-self.k:] for _, b in groups])
        t0 = time.perf_counter()
        if self.cfg.generation == 'batched' or len(groups) == 1:
            guide = batched_guidance(self.guidance, hist_a, hist_b, self.sampler.window)
            feats = self.sampler.next_clip(hist_a, hist_b, self.generator, guide, steps=steps)
        else:
            feats = self._sequential(hist_a, hist_b, steps)
        model_s = time.perf_counter() - t0 + spawn_s
        # Rigid decoding: every person's new frames onto its own bone lengths, so that the
        # history (the next clip's inpainted prefix) and every output have rigid skeletons.
        lengths = np.stack([[self.characters[c].skeleton.bone_lengths_m for c in g]
                            for g in groups])  # (G, 2, 21)
        feats = rigid_pairs(feats, lengths)
        for g, (a, b) in enumerate(groups):
            for p, cid in enumerate((a, b)):
                ch = self.characters[cid]
                ch.history = np.concatenate([ch.history, feats[g, :, p].astype(np.float32)])
                if self.cfg.history_frames:
                    ch.history = ch.history[-max(self.cfg.history_frames, self.k):]
        self.groups = groups
        regrouped = [c for c in self.characters if before.get(c) != self.partner_of(c)]
        start = self.frame
        if rebalance:
            self.rebalance()
        return self._finish_clip(groups, start, self.w, model_s, steps, regrouped, ignored,
                                 undecided)

    def _finish_clip(self, groups, start, length, model_s, steps, regrouped, ignored,
                     undecided) -> StepResult:
        positions = {}
        for a, b in groups:
            for cid in (a, b):
                if cid in self.characters:
                    positions[cid] = feature_positions(self.characters[cid].history[-length:])
        virtual = {c: ch.virtual for c, ch in self.characters.items()}
        if self.record:
            self.clips.append(ClipRecord.of(start, length, groups, self.clusters, virtual,
                                            positions))
        self.frame = start + length
        result = StepResult(self.clip_index, start, positions, list(groups),
                            dict(self.clusters), virtual, model_s, steps, regrouped, ignored,
                            undecided)
        self.clip_index += 1
        return result

    def _sequential(self, hist_a: np.ndarray, hist_b: np.ndarray, steps: int) -> np.ndarray:
        """Algorithm 1: groups one after another, each guided by those generated before."""
        outs = []
        done_hips: List[np.ndarray] = []  # (window, 2, 2) world hips of generated groups
        done_joints: List[np.ndarray] = []  # (window, 2, 22, 3) their world joints
        for g in range(hist_a.shape[0]):
            feats = self.sampler.next_clip(
                hist_a[g:g + 1], hist_b[g:g + 1], self.generator,
                sequential_guidance(self.guidance, done_hips, done_joints), steps=steps)
            outs.append(feats[0])
            window = np.concatenate([np.stack([hist_a[g], hist_b[g]], axis=1), feats[0]])
            done_hips.append(window[:, :, [0, 2]])
            done_joints.append(feature_positions(window))
        return np.stack(outs)

    # ------------------------------------------------------------------ helpers
    def _positions_xz(self) -> Dict[str, np.ndarray]:
        return {c: ch.pelvis_xz for c, ch in self.characters.items()}

    def _order(self) -> Dict[str, int]:
        return {c: ch.rank for c, ch in self.characters.items()}

    def _get(self, cid: str) -> Character:
        if cid not in self.characters:
            raise SceneError(f'unknown id: {cid!r}')
        return self.characters[cid]

    def _fresh_real_id(self) -> str:
        while True:
            name = f'c{next(self._real_names)}'
            if name not in self.characters:
                return name

    def _fresh_virtual_id(self) -> str:
        while True:
            name = f'virtual_{next(self._virtual_names)}'
            if name not in self.characters:
                return name

    # ------------------------------------------------------------------ resume
    def resume_state(self) -> ResumeState:
        """
        Return the state at the end of the last clip (see ``resume.py``).

        Each character keeps the last ``prefix_frames`` rows of its history (all that the
        next clip reads), so a scene restored from it generates the same next clip.
        """
        def peek(name: str) -> int:
            n = next(getattr(self, name))
            setattr(self, name, itertools.count(n))
            return n
        chars, arrays = [], {}
        for cid, ch in self.characters.items():
            if ch.pending:  # a spawn still to be generated: its pose, and its pair below
                chars.append({'id': cid, 'virtual': ch.virtual, 'rank': ch.rank,
                              'joined_frame': ch.joined_frame,
                              'spawn_pose': [float(v) for v in ch.spawn_pose]})
                continue
            chars.append({'id': cid, 'virtual': ch.virtual, 'rank': ch.rank,
                          'joined_frame': ch.joined_frame, 'skeleton': ch.skeleton.name})
            arrays[f'history/{cid}'] = ch.history[-self.k:].astype(np.float32)
            arrays[f'offsets/{cid}'] = ch.skeleton.offsets_m
            arrays[f'hinges/{cid}'] = ch.skeleton.hinge_axes
        pending = []
        for a, b, pose in self._pending:  # a pair all of whose members went is left out
            ids = [c.cid if self.characters.get(c.cid) is c else None for c in (a, b)]
            if any(ids):
                pending.append([ids, [float(v) for v in pose]])
        arrays['torch_generator'] = self.generator.get_state().numpy()
        meta = {'clip_index': self.clip_index, 'frame': self.frame, 'characters': chars,
                'groups': [list(g) for g in self.groups],
                'clusters': {str(k): list(m) for k, m in self.clusters.items()},
                'next_cluster_id': self._next_cluster_id, 'pending': pending,
                'counters': {name: peek(name)
                             for name in ('_rank', '_virtual_names', '_real_names')},
                'rng': self.rng.bit_generator.state,
                'clip': {'clip_frames': self.w, 'prefix_frames': self.k}}
        return ResumeState(meta, arrays)

    def restore(self, state: ResumeState) -> None:
        """
        Continue from ``state`` (``resume_state`` of a scene of the same model and config).

        Raises SceneError naming the problem, and changes nothing, if it does not fit.
        """
        meta, arrays = state.meta, state.arrays
        try:
            clip = meta['clip']
            if (clip['clip_frames'], clip['prefix_frames']) != (self.w, self.k):
                raise SceneError(f"made with clips of {clip['clip_frames']}+"
                                 f"{clip['prefix_frames']} frames, this model has "
                                 f'{self.w}+{self.k}')
            characters: Dict[str, Character] = {}
            for c in meta['characters']:
                cid = c['id']
                if not isinstance(cid, str) or id_problem(cid) or cid in characters:
                    raise SceneError(f'character id {cid!r} is not valid or not unique')
                if 'spawn_pose' in c:
                    at = np.asarray(c['spawn_pose'], dtype=np.float64)
                    if at.shape != (3,) or not np.all(np.isfinite(at)):
                        raise SceneError(f'{cid}: spawn pose {c["spawn_pose"]!r} does not fit')
                    characters[cid] = Character(cid, bool(c['virtual']), int(c['rank']), None,
                                                None, int(c['joined_frame']), at)
                    continue
                history = np.asarray(arrays[f'history/{cid}'], dtype=np.float32)
                if history.ndim != 2 or history.shape[0] < self.k or \
                        history.shape[1] != FEATURE_DIM or \
                        not np.all(np.isfinite(history)):
                    raise SceneError(f'{cid}: history of shape {history.shape} does not fit')
                skeleton = Skeleton(arrays[f'offsets/{cid}'], name=str(c['skeleton']),
                                    hinge_axes=arrays[f'hinges/{cid}'])
                characters[cid] = Character(cid, bool(c['virtual']), int(c['rank']), history,
                                            skeleton, int(c['joined_frame']))
            groups = [tuple(str(x) for x in g) for g in meta['groups']]
            clusters = {int(k): tuple(str(x) for x in m) for k, m in meta['clusters'].items()}
            listed = sorted(c for g in groups for c in g)
            if any(len(g) != 2 for g in groups) or listed != sorted(characters):
                raise SceneError('groups do not hold every character exactly once in pairs')
            if any(len(m) != 4 for m in clusters.values()) or \
                    sorted(c for m in clusters.values() for c in m) != listed:
                raise SceneError('clusters do not cover every character in fours')
            counters = {k: int(meta['counters'][k])
                        for k in ('_rank', '_virtual_names', '_real_names')}
            rng = np.random.default_rng()
            rng.bit_generator.state = meta['rng']
            generator = torch.Generator()
            generator.set_state(torch.from_numpy(np.asarray(arrays['torch_generator'],
                                                            dtype=np.uint8).copy()))
            clip_index, frame = int(meta['clip_index']), int(meta['frame'])
            next_cluster = int(meta['next_cluster_id'])
            pending = []
            for ids, pose in meta.get('pending', []):
                pair = [characters[i] if i is not None else None for i in ids]
                if len(pair) != 2 or not any(pair) or \
                        any(ch is not None and not ch.pending for ch in pair):
                    raise SceneError(f'pending pair {ids!r} does not fit')
                # a member that had gone stands in as a character of no id (not created)
                pair = [ch or Character('', True, -1, None) for ch in pair]
                pending.append((pair[0], pair[1], np.asarray(pose, dtype=np.float64)))
            if sorted(c.cid for a, b, _ in pending for c in (a, b) if c.cid) != \
                    sorted(c for c, ch in characters.items() if ch.pending):
                raise SceneError('pending characters and pending pairs do not match')
        except SceneError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError, RuntimeError) as exc:
            raise SceneError(f'resume state does not fit: {type(exc).__name__}: {exc}') from None
        self.characters = characters
        self._pending = pending
        self.groups, self.clusters, self._next_cluster_id = groups, clusters, next_cluster
        self.clip_index, self.frame = clip_index, frame
        for name, n in counters.items():
            setattr(self, name, itertools.count(n))
        self.rng, self.generator = rng, generator
        self.clips, self._offsets = [], {}
        if self.record:
            self._offsets = {c: ch.skeleton.offsets_m for c, ch in characters.items()
                             if ch.skeleton is not None}

    # ------------------------------------------------------------------ export
    def to_sequence(self, meta: Optional[Dict[str, object]] = None) -> MotionSequence:
        """
        Return everything recorded so far as a MotionSequence (inactive frames padded).

        Its ``skeleton_offsets`` are each character's own skeleton, whose bone lengths its
        positions have (rigid decoding), so that IK-based exports (BVH) reproduce them.
        """
        if not self.clips:
            raise SceneError('nothing recorded yet')
        return to_sequence(self.clips, self.sampler.clip.fps, meta, self._offsets)


def plan_keep(scene: InteractionScene) -> Dict[int, int]:
    """Return the plan that keeps every cluster's current pairing."""
    return {k: scene.current_pairing(k) for k in scene.clusters}


def plan_random(scene: InteractionScene, rng: np.random.Generator,
                rate: Optional[float] = None) -> Dict[int, int]:
    """
    Return a random plan per cluster (the seed's InterGen-dagger).

    Without ``rate``, each cluster's pairing is uniform among the three (so it changes with
    probability 2/3); with ``rate`` R in [0, 1], it changes with probability R, to one of the
    other two pairings uniformly, and keeps the current one otherwise.
    """
    if rate is None:
        return {k: int(rng.integers(0, 3)) for k in scene.clusters}
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f'regroup rate must be in [0, 1], got {rate!r}')
    plan = {}
    for k in scene.clusters:
        now = scene.current_pairing(k)
        change, other = rng.random() < rate, int(rng.integers(1, 3))
        plan[k] = (now + other) % 3 if change else now
    return plan


def members_frozen(clusters: Mapping[int, Members]) -> Dict[int, FrozenSet[str]]:
    """Return cluster members as frozensets (for comparisons)."""
    return {k: frozenset(m) for k, m in clusters.items()}
