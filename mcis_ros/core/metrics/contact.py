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
Body-volume interpenetration: one capsule per bone, the deepest overlap of two characters.

A character is the 21 capsules of its bones (``skeleton.BONES``: segment from the parent
joint to the joint, radius from :data:`BONE_RADII_M`). The depth of two characters at a
frame is the deepest overlap of any capsule of one with any capsule of the other,
``max over bone pairs (r1 + r2 - segment distance)``, and 0 where no two capsules touch.

Radii (:data:`BONE_RADII_M`) are round adult figures, not fitted to this data's subjects:
each the radius of a circle whose circumference is a typical girth of that body part (thigh
about 45 cm mid-thigh, calf 33 cm, upper arm 29 cm, forearm 23 cm, head 57 cm; the order
reported by adult anthropometric surveys such as ANSUR II), the torso capsules half a chest
or abdominal depth of about 22 cm, all rounded down so that a capsule stays inside the body
it stands for: a positive depth is then a lower bound of the real overlap of two bodies. The
joints of the data are skeleton joints (inside the body), so the capsules run through the
limbs' centres. Hands have no joints here and no capsules: the forearm capsule ends at the
wrist. Salsa partners do touch and hold each other; the data's own depths are the reference
for what a held pair looks like in this measure: on the held-out salsa takes partners'
capsules overlap in 27 % of frames, 95th percentile 0.042 m, at most 0.078 m, and the
deepest frames are a forearm on the partner's upper arm (the hand hold) or back, not trunks
(``docs/model.md``).

Positions are ``(..., 22, 3)`` metres, Y up; any leading shape.
"""

from typing import Dict, Optional, Tuple

from mcis_ros.core.motion.skeleton import BONES, JOINT_NAMES, NUM_JOINTS, PELVIS
import numpy as np

# Capsule radius (m) per body part; the part of each bone is named after its child joint.
BODY_PART_RADII_M: Dict[str, float] = {
    'pelvis': 0.10,       # pelvis -> hips: the hip girdle (about 20 cm deep)
    'torso': 0.11,        # pelvis -> spine1 -> spine2 -> spine3: abdomen and chest
    'upper_chest': 0.08,  # spine3 -> neck: the top of the chest below the neck
    'shoulder': 0.06,     # spine3 -> collars -> shoulders: the shoulder girdle
    'head': 0.09,         # neck -> head (57 cm head girth)
    'thigh': 0.07,        # hip -> knee (45 cm mid-thigh girth)
    'shin': 0.05,         # knee -> ankle (33 cm calf girth)
    'foot': 0.035,        # ankle -> ball of the foot (foot height)
    'upper_arm': 0.045,   # shoulder -> elbow (29 cm upper-arm girth)
    'forearm': 0.035,     # elbow -> wrist (23 cm forearm girth)
}
# The body part of each bone, by its child joint's name.
_BONE_PART = {
    'left_hip': 'pelvis', 'right_hip': 'pelvis', 'spine1': 'torso', 'spine2': 'torso',
    'spine3': 'torso', 'neck': 'upper_chest', 'left_collar': 'shoulder',
    'right_collar': 'shoulder', 'left_shoulder': 'shoulder', 'right_shoulder': 'shoulder',
    'head': 'head', 'left_knee': 'thigh', 'right_knee': 'thigh', 'left_ankle': 'shin',
    'right_ankle': 'shin', 'left_foot': 'foot', 'right_foot': 'foot',
    'left_elbow': 'upper_arm', 'right_elbow': 'upper_arm', 'left_wrist': 'forearm',
    'right_wrist': 'forearm',
}
# Radius (m) of each of the 21 bone capsules, in the order of skeleton.BONES (joints 1..21).
BONE_RADII_M: Tuple[float, ...] = tuple(
    BODY_PART_RADII_M[_BONE_PART[JOINT_NAMES[child]]] for _, child in BONES)
BONE_NAMES: Tuple[str, ...] = tuple(JOINT_NAMES[child] for _, child in BONES)

# Frames per chunk of the bone-pair computation (21 x 21 pairs each): bounds the memory.
_CHUNK_FRAMES = 512
_BONE_PARENT = np.array([p for p, _ in BONES])
_BONE_CHILD = np.array([c for _, c in BONES])


def _radii(radii) -> np.ndarray:
    r = np.asarray(BONE_RADII_M if radii is None else radii, dtype=np.float64)
    if r.shape != (len(BONES),) or np.any(r < 0) or not np.all(np.isfinite(r)):
        raise ValueError(f'radii must be {len(BONES)} finite values >= 0, got {r.shape}')
    return r


def _positions(positions, name: str) -> np.ndarray:
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim < 2 or pos.shape[-2:] != (NUM_JOINTS, 3):
        raise ValueError(f'{name} must be (..., {NUM_JOINTS}, 3), got {pos.shape}')
    return pos


def capsules(positions: np.ndarray, radii=None) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return the bone capsules of positions (..., 22, 3): starts, ends (..., 21, 3), radii (21,).

    Bone k runs from joint ``BONES[k][0]`` (the parent) to ``BONES[k][1]``; ``radii``
    (21,) defaults to :data:`BONE_RADII_M`.
    """
    pos = _positions(positions, 'positions')
    return pos[..., _BONE_PARENT, :], pos[..., _BONE_CHILD, :], _radii(radii)


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return the distance from points p to segments a-b (all (..., 3), broadcast)."""
    p, a, b = (np.asarray(v, dtype=np.float64) for v in (p, a, b))
    d = b - a
    dd = np.sum(d * d, axis=-1)
    with np.errstate(divide='ignore', invalid='ignore'):
        t = np.where(dd > 0.0, np.sum((p - a) * d, axis=-1) / np.where(dd > 0.0, dd, 1.0),
                     0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * d), axis=-1)


def segment_distance(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray,
                     q2: np.ndarray) -> np.ndarray:
    """
    Return the closest distance between segments p1-q1 and p2-q2 (all (..., 3), broadcast).

    Closed form: the squared distance |p1 + s d1 - p2 - t d2|^2 is a convex quadratic on
    the square (s, t) in [0, 1]^2, so its minimum is either the unconstrained stationary
    point (when it lies inside the square) or on an edge of the square, where one end of
    one segment is closest to the other segment. The result is the least of those five
    candidates. Zero-length and parallel segments need no special case: their minimum is on
    an edge.
    """
    p1, q1, p2, q2 = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64)
                                           for v in (p1, q1, p2, q2)))
    edges = np.minimum(
        np.minimum(point_segment_distance(p1, p2, q2), point_segment_distance(q1, p2, q2)),
        np.minimum(point_segment_distance(p2, p1, q1), point_segment_distance(q2, p1, q1)))
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.sum(d1 * d1, axis=-1)
    e = np.sum(d2 * d2, axis=-1)
    b = np.sum(d1 * d2, axis=-1)
    c = np.sum(d1 * r, axis=-1)
    f = np.sum(d2 * r, axis=-1)
    denom = a * e - b * b  # >= 0; 0 for parallel or zero-length segments
    ok = denom > 1e-12 * np.maximum(a * e, 1e-300)
    safe = np.where(ok, denom, 1.0)
    s = (b * f - c * e) / safe
    t = (a * f - b * c) / safe
    inside = ok & (s > 0.0) & (s < 1.0) & (t > 0.0) & (t < 1.0)
    s, t = np.where(inside, s, 0.0), np.where(inside, t, 0.0)
    between = r + s[..., None] * d1 - t[..., None] * d2
    stationary = np.where(inside, np.linalg.norm(between, axis=-1), np.inf)
    return np.minimum(edges, stationary)


def capsule_depth(a_positions: np.ndarray, b_positions: np.ndarray, radii=None,
                  return_bones: bool = False):
    """
    Return the per-frame deepest capsule overlap (m, 0 when apart) of two characters.

    ``a_positions``, ``b_positions``: (..., 22, 3), the same leading shape; result (...).
    Depth = max over the 21 x 21 bone pairs of (r_i + r_j - segment distance), floored at
    0. With ``return_bones`` also the (..., 2) bone indices (into ``BONES``) of the deepest
    pair, -1 where the depth is 0.
    """
    a_pos = _positions(a_positions, 'a_positions')
    b_pos = _positions(b_positions, 'b_positions')
    if a_pos.shape != b_pos.shape:
        raise ValueError(f'positions differ in shape: {a_pos.shape} vs {b_pos.shape}')
    r = _radii(radii)
    lead = a_pos.shape[:-2]
    a_flat = a_pos.reshape(-1, NUM_JOINTS, 3)  # (N, 22, 3)
    b_flat = b_pos.reshape(-1, NUM_JOINTS, 3)
    n = a_flat.shape[0]
    nb = len(BONES)
    reach = r[:, None] + r[None, :]  # (21, 21)
    depth = np.zeros(n)
    which = np.full(n, -1, dtype=np.int64)
    for lo in range(0, n, _CHUNK_FRAMES):
        a0, a1, _ = capsules(a_flat[lo:lo + _CHUNK_FRAMES], r)  # (n, 21, 3)
        b0, b1, _ = capsules(b_flat[lo:lo + _CHUNK_FRAMES], r)
        dist = segment_distance(a0[:, :, None], a1[:, :, None], b0[:, None],
                                b1[:, None])  # (n, 21, 21)
        over = (reach[None] - dist).reshape(dist.shape[0], nb * nb)
        k = np.argmax(over, axis=1)
        best = over[np.arange(over.shape[0]), k]
        depth[lo:lo + over.shape[0]] = np.maximum(best, 0.0)
        which[lo:lo + over.shape[0]] = np.where(best > 0.0, k, -1)
    depth = depth.reshape(lead)
    if not return_bones:
        return depth
    bones = np.stack([np.where(which >= 0, which // nb, -1),
                      np.where(which >= 0, which % nb, -1)], axis=-1)
    return depth, bones.reshape(lead + (2,))


def pair_capsule_depth(positions_pair: np.ndarray, radii=None) -> np.ndarray:
    """Return the per-frame depth (..., T) of pairs (..., T, 2, 22, 3)."""
    pos = np.asarray(positions_pair, dtype=np.float64)
    if pos.ndim < 4 or pos.shape[-3:] != (2, NUM_JOINTS, 3):
        raise ValueError(f'pair positions must be (..., T, 2, 22, 3), got {pos.shape}')
    return capsule_depth(pos[..., 0, :, :], pos[..., 1, :, :], radii)


def body_reach(positions: np.ndarray, radii=None) -> np.ndarray:
    """Return (...) the radius of a sphere about the pelvis that holds every capsule."""
    a, b, r = capsules(positions, radii)
    pelvis = np.asarray(positions, dtype=np.float64)[..., PELVIS:PELVIS + 1, :]
    far = np.maximum(np.linalg.norm(a - pelvis, axis=-1), np.linalg.norm(b - pelvis, axis=-1))
    return np.max(far + r, axis=-1)


def partner_runs(partner: np.ndarray) -> np.ndarray:
    """
    Return (P, T) how many frames in a row each pair has been partners up to each frame.

    ``partner`` (P, T) bool; 0 where a pair is not partners, 1 on the first frame of a
    partnership, and so on.
    """
    part = np.asarray(partner, dtype=bool)
    run = np.zeros(part.shape, np.int64)
    if part.size:
        run[:, 0] = part[:, 0]
        for f in range(1, part.shape[1]):
            run[:, f] = np.where(part[:, f], run[:, f - 1] + 1, 0)
    return run


def scene_contact(positions: np.ndarray, groups: np.ndarray,
                  active: Optional[np.ndarray] = None, radii=None,
                  settled_frames: int = 0) -> Dict[str, np.ndarray]:
    """
    Return capsule depths and partner distances of every (frame, pair) of a scene.

    From positions (C, T, 22, 3), ``groups`` (C, T) ints (negative: ungrouped) and
    ``active`` (C, T) bool (default all). Pairs i < j with both members active are
    partners at a frame when their groups are equal and >= 0, else non-partners. Returns
    ``partner_depth_m`` and ``partner_distance_m`` (horizontal pelvis distance) of the
    partner entries and ``nonpartner_depth_m`` of the others, each 1-D over (pair, frame).
    Only pairs whose bounding spheres about the pelvis (:func:`body_reach`) overlap are given
    the capsule test; the others are exactly 0 deep, so the cost follows the number of close
    pairs (about N K for K neighbours each), not N^2. ``settled_partner_distance_m``: the
    partner distances of the entries whose pair has been partners for more than
    ``settled_frames`` frames in a row (partners that stay together, past the approach that
    follows a re-grouping; all partner entries for 0).
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 4 or pos.shape[2:] != (NUM_JOINTS, 3):
        raise ValueError(f'positions must be (C, T, {NUM_JOINTS}, 3), got {pos.shape}')
    c, t = pos.shape[:2]
    grp = np.asarray(groups, dtype=np.int64)
    act = np.ones((c, t), bool) if active is None else np.asarray(active, dtype=bool)
    if grp.shape != (c, t) or act.shape != (c, t):
        raise ValueError(f'groups and active must be (C={c}, T={t}), got {grp.shape}, '
                         f'{act.shape}')
    i, j = np.triu_indices(c, 1)  # (P,)
    hip = pos[:, :, PELVIS]  # (C, T, 3)
    gap = hip[i] - hip[j]  # (P, T, 3)
    both = act[i] & act[j]
    partner = both & (grp[i] == grp[j]) & (grp[i] >= 0)
    reach = body_reach(pos, radii)  # (C, T)
    near = both & (np.linalg.norm(gap, axis=-1) < reach[i] + reach[j])  # (P, T)
    depth = np.zeros((i.shape[0], t))
    pi, ti = np.nonzero(near)
    if pi.size:
        depth[pi, ti] = capsule_depth(pos[i[pi], ti], pos[j[pi], ti], radii)
    dist = np.hypot(gap[..., 0], gap[..., 2])
    settled = partner & (partner_runs(partner) > settled_frames)
    return {'partner_depth_m': depth[partner],
            'partner_distance_m': dist[partner],
            'settled_partner_distance_m': dist[settled],
            'nonpartner_depth_m': depth[both & ~partner]}


def depth_summary(depth_m: np.ndarray, deep_threshold_m: Optional[float] = None,
                  prefix: str = '') -> Dict[str, Optional[float]]:
    """
    Return the mean, 95th percentile and shares of depths (m), keys prefixed by ``prefix``.

    ``capsule_depth_mean_m``, ``capsule_depth_p95_m``, ``contact_share`` (depth > 0) and
    ``deep_share`` (depth > ``deep_threshold_m``; None without a threshold). All None for no
    entries.
    """
    d = np.asarray(depth_m, dtype=np.float64).ravel()
    keys = ('capsule_depth_mean_m', 'capsule_depth_p95_m', 'contact_share', 'deep_share')
    if d.size == 0:
        return {prefix + k: None for k in keys}
    vals = (float(d.mean()), float(np.percentile(d, 95)), float(np.mean(d > 0.0)),
            None if deep_threshold_m is None else float(np.mean(d > deep_threshold_m)))
    return {prefix + k: v for k, v in zip(keys, vals)}
