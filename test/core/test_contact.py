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

from mcis_ros.core.metrics import contact
from mcis_ros.core.motion.skeleton import BONES, default_offsets_m, NUM_JOINTS, PARENTS
import numpy as np
import pytest


def _reference_distance(p1, q1, p2, q2):
    """Brute force: sample s densely, then ternary-search the convex min over t in between."""
    def g(s):  # (n, m) distance from the point at s of segment 1 to segment 2
        pts = p1[:, None] + s[..., None] * (q1 - p1)[:, None]
        return contact.point_segment_distance(pts, p2[:, None], q2[:, None])
    grid = np.broadcast_to(np.linspace(0.0, 1.0, 2001), (p1.shape[0], 2001))
    k = np.argmin(g(grid), axis=1)
    lo = np.clip((k - 1) / 2000.0, 0.0, 1.0)[:, None]
    hi = np.clip((k + 1) / 2000.0, 0.0, 1.0)[:, None]
    for _ in range(100):
        m1, m2 = lo + (hi - lo) / 3.0, hi - (hi - lo) / 3.0
        left = g(m1) < g(m2)
        hi, lo = np.where(left, m2, hi), np.where(left, lo, m1)
    return g((lo + hi) / 2.0)[:, 0]


def _random_segments(rng, n):
    p1, q1, p2, q2 = (rng.normal(size=(n, 3)) for _ in range(4))
    # degenerate, parallel, near-parallel, crossing and collinear cases among random ones
    q1[:20] = p1[:20]
    q2[10:30] = p2[10:30]
    q2[30:60] = p2[30:60] + (q1[30:60] - p1[30:60]) * rng.uniform(-2, 2, (30, 1))
    q2[60:90] = p2[60:90] + (q1[60:90] - p1[60:90]) + 1e-7 * rng.normal(size=(30, 3))
    p2[90:110] = p1[90:110] + 0.3 * (q1[90:110] - p1[90:110])
    q2[90:110] = p2[90:110] + rng.normal(size=(20, 3))
    p2[110:130] = p1[110:130] + 1.5 * (q1[110:130] - p1[110:130])
    q2[110:130] = p1[110:130] + 2.5 * (q1[110:130] - p1[110:130])
    return p1, q1, p2, q2


def test_segment_distance_matches_brute_force_within_1e_9():
    rng = np.random.default_rng(0)
    p1, q1, p2, q2 = _random_segments(rng, 400)
    got = contact.segment_distance(p1, q1, p2, q2)
    ref = _reference_distance(p1, q1, p2, q2)
    assert np.max(np.abs(got - ref)) < 1e-9
    # the crossing cases (segment 2 starts on segment 1) are at distance 0
    assert np.max(got[90:110]) < 1e-12


def test_segment_distance_known_cases():
    o = np.zeros(3)
    x, y, z = np.eye(3)
    # parallel, overlapping projections: the offset
    assert contact.segment_distance(o, x, 0.3 * y, 0.3 * y + 2 * x) == pytest.approx(0.3)
    # parallel and collinear, apart along the line: the gap between the ends
    assert contact.segment_distance(o, x, 1.5 * x, 3 * x) == pytest.approx(0.5)
    # an X in two planes 0.2 apart: the plane gap
    assert contact.segment_distance(-x, x, 0.2 * z - y, 0.2 * z + y) == pytest.approx(0.2)
    # crossing in one plane: touching
    assert contact.segment_distance(-x, x, -y, y) == pytest.approx(0.0, abs=1e-15)
    # skew, the closest points beyond the ends: end to end
    assert contact.segment_distance(o, x, 2 * x + y + z, 3 * x + y + z) == pytest.approx(
        np.sqrt(3.0))
    # zero-length: point to point and point to segment
    assert contact.segment_distance(o, o, 3 * y, 3 * y) == pytest.approx(3.0)
    assert contact.segment_distance(0.5 * x + y, 0.5 * x + y, o, x) == pytest.approx(1.0)
    assert contact.segment_distance(o, x, 2 * x + y, 2 * x + y) == pytest.approx(np.sqrt(2.0))


def test_segment_distance_is_symmetric_and_broadcasts():
    rng = np.random.default_rng(1)
    p1, q1, p2, q2 = _random_segments(rng, 200)
    d = contact.segment_distance(p1, q1, p2, q2)
    np.testing.assert_allclose(contact.segment_distance(p2, q2, p1, q1), d, atol=1e-13)
    np.testing.assert_allclose(contact.segment_distance(q1, p1, q2, p2), d, atol=1e-13)
    grid = contact.segment_distance(p1[:5, None], q1[:5, None], p2[None, :7], q2[None, :7])
    assert grid.shape == (5, 7)
    one = contact.segment_distance(p1[3], q1[3], p2[4], q2[4])
    assert grid[3, 4] == pytest.approx(float(one), abs=1e-15)


def test_radii_table():
    r = np.array(contact.BONE_RADII_M)
    assert r.shape == (len(BONES),) == (21,)
    by_name = dict(zip(contact.BONE_NAMES, r))
    assert by_name['spine2'] == 0.11 and by_name['left_knee'] == 0.07
    assert by_name['left_wrist'] == by_name['right_wrist'] == 0.035
    assert by_name['head'] == 0.09 and by_name['left_ankle'] == 0.05


def _planar_rest_pose():
    pos = np.zeros((NUM_JOINTS, 3))
    off = default_offsets_m()
    for j in range(1, NUM_JOINTS):
        pos[j] = pos[PARENTS[j]] + off[j]
    pos[:, 2] = 0.0  # feet folded into the frontal plane: every bone in the plane z = 0
    return pos


def test_two_planar_bodies_a_known_distance_apart():
    a = _planar_rest_pose()
    gaps = np.array([0.05, 0.15, 0.219, 0.25, 1.0])
    b = a[None] + gaps[:, None, None] * np.array([0.0, 0.0, 1.0])  # (5, 22, 3)
    depth, bones = contact.capsule_depth(np.broadcast_to(a, b.shape), b, return_bones=True)
    # same bone of both at the gap, every other pair at least the gap: 2 r_max - gap
    r_max = max(contact.BONE_RADII_M)
    np.testing.assert_allclose(depth, np.maximum(2 * r_max - gaps, 0.0), atol=1e-12)
    assert bones[0, 0] == bones[0, 1] and contact.BONE_RADII_M[bones[0, 0]] == r_max
    assert np.all(bones[3:] == -1)
    # uniform radii r: depth 2 r - gap
    depth = contact.capsule_depth(np.broadcast_to(a, b.shape), b, radii=np.full(21, 0.04))
    np.testing.assert_allclose(depth, np.maximum(0.08 - gaps, 0.0), atol=1e-12)


def test_capsule_depth_vectorised_equals_a_loop_and_is_symmetric():
    rng = np.random.default_rng(2)
    a = _planar_rest_pose() + 0.08 * rng.normal(size=(3, 40, NUM_JOINTS, 3))
    b = _planar_rest_pose() + 0.08 * rng.normal(size=(3, 40, NUM_JOINTS, 3))
    b[..., 2] += rng.uniform(0.0, 0.5, (3, 40, 1))
    depth = contact.capsule_depth(a, b)
    assert depth.shape == (3, 40)
    r = contact.BONE_RADII_M
    loop = np.zeros((3, 40))
    for k, (pk, ck) in enumerate(BONES):
        for m, (pm, cm) in enumerate(BONES):
            dist = contact.segment_distance(a[..., pk, :], a[..., ck, :], b[..., pm, :],
                                            b[..., cm, :])
            loop = np.maximum(loop, r[k] + r[m] - dist)
    # and the brute-force reference for every bone pair of two frames
    ka, kb = np.meshgrid(np.arange(21), np.arange(21), indexing='ij')
    par, chi = np.array(BONES)[:, 0], np.array(BONES)[:, 1]
    for u, v in ((0, 0), (2, 39)):
        ref = _reference_distance(a[u, v, par[ka.ravel()]], a[u, v, chi[ka.ravel()]],
                                  b[u, v, par[kb.ravel()]], b[u, v, chi[kb.ravel()]])
        rr = np.asarray(r)
        assert max(0.0, np.max(rr[ka.ravel()] + rr[kb.ravel()] - ref)) == pytest.approx(
            depth[u, v], abs=1e-9)
    np.testing.assert_allclose(depth, loop, atol=1e-9)
    assert 0.0 < np.mean(depth > 0) < 1.0
    np.testing.assert_allclose(contact.capsule_depth(b, a), depth, atol=1e-13)
    # pair layout and chunking give the same numbers
    pairs = np.stack([a, b], axis=-3)  # (3, 40, 2, 22, 3)
    np.testing.assert_allclose(contact.pair_capsule_depth(pairs), depth, atol=0)


def test_scene_contact_partners_non_partners_and_culling():
    a = _planar_rest_pose()
    t = 4
    pos = np.zeros((3, t, NUM_JOINTS, 3))
    pos[0] = a
    pos[1] = a + np.array([0.0, 0.0, 0.15])  # partner of 0: 0.07 m deep
    pos[2] = a + np.array([0.0, 0.0, 0.20])  # another group: 0.02 deep with 0, apart from 1?
    pos[2, 2:] += np.array([10.0, 0.0, 0.0])  # far away in frames 2, 3
    groups = np.array([[0] * t, [0] * t, [2] * t])
    out = contact.scene_contact(pos, groups)
    np.testing.assert_allclose(out['partner_depth_m'], [0.07] * t, atol=1e-12)
    np.testing.assert_allclose(out['partner_distance_m'], [0.15] * t, atol=1e-12)
    # non-partner pairs (0, 2) and (1, 2), frames in order
    np.testing.assert_allclose(out['nonpartner_depth_m'], [0.02, 0.02, 0, 0, 0.17, 0.17, 0, 0],
                               atol=1e-12)
    # an inactive member removes the pair at that frame; -1 groups are nobody's partner
    active = np.ones((3, t), bool)
    active[2, 0] = False
    groups[:2, 3] = -1
    out = contact.scene_contact(pos, groups, active)
    assert out['partner_depth_m'].shape == (3,) and out['nonpartner_depth_m'].shape == (7,)
    reach = contact.body_reach(pos)
    assert reach.shape == (3, t) and np.all(reach > 0.9) and np.all(reach < 1.3)


def test_settled_partners_are_those_together_long_enough():
    part = np.array([[True, True, True, False, True, True],
                     [False, True, True, True, True, False]])
    np.testing.assert_array_equal(contact.partner_runs(part),
                                  [[1, 2, 3, 0, 1, 2], [0, 1, 2, 3, 4, 0]])
    t = 6
    pos = np.zeros((3, t, NUM_JOINTS, 3))
    pos += _planar_rest_pose()
    pos[1] += np.array([0.5, 0.0, 0.0])
    pos[2] += np.array([0.0, 0.0, 0.9])
    pos[2, :, :, 0] += np.arange(t)[:, None] * 0.01  # a partner whose distance grows
    # 0 and 2 partners in frames 0-2, then 0 and 1 from frame 3 on (1 and 2 apart)
    groups = np.array([[0, 0, 0, 1, 1, 1], [3, 3, 3, 1, 1, 1], [0, 0, 0, 4, 4, 4]])
    out = contact.scene_contact(pos, groups, settled_frames=1)
    assert out['partner_distance_m'].shape == (6,)
    # pair order (0, 1), (0, 2), (1, 2): (0, 1) settled at frames 4, 5; (0, 2) at 1, 2
    np.testing.assert_allclose(out['settled_partner_distance_m'],
                               [0.5, 0.5, np.hypot(0.01, 0.9), np.hypot(0.02, 0.9)],
                               atol=1e-12)
    from mcis_ros.core.evaluation import scene_contact_metrics
    keys = scene_contact_metrics(pos, groups, np.ones((3, t), bool), 0.05, settled_frames=1)
    # partner entries: (0, 2) at 0.90-0.92 m in frames 0-2, (0, 1) at 0.5 m in frames 3-5
    assert keys['partner_close_share'] == 0.0
    assert keys['settled_partner_distance_mean_m'] == pytest.approx(
        np.mean([0.5, 0.5, np.hypot(0.01, 0.9), np.hypot(0.02, 0.9)]))
    pos[1, 3:] -= np.array([0.25, 0.0, 0.0])  # partners (0, 1) now 0.25 m apart
    keys = scene_contact_metrics(pos, groups, np.ones((3, t), bool), 0.05, settled_frames=1)
    assert keys['partner_close_share'] == pytest.approx(0.5)
    assert keys['settled_partner_close_share'] == pytest.approx(0.5)
    all_of_them = contact.scene_contact(pos, groups)
    np.testing.assert_allclose(np.sort(all_of_them['settled_partner_distance_m']),
                               np.sort(all_of_them['partner_distance_m']))


def test_depth_summary():
    d = np.array([0.0] * 90 + [0.01] * 5 + [0.1] * 5)
    s = contact.depth_summary(d, deep_threshold_m=0.05, prefix='partner_')
    assert s['partner_capsule_depth_mean_m'] == pytest.approx(0.0055)
    assert s['partner_capsule_depth_p95_m'] == pytest.approx(0.01 + 0.09 * 0.05)
    assert s['partner_contact_share'] == pytest.approx(0.10)
    assert s['partner_deep_share'] == pytest.approx(0.05)
    assert contact.depth_summary(d)['deep_share'] is None
    assert set(contact.depth_summary([]).values()) == {None}


def test_scene_metrics_split_partners_from_non_partners():
    from mcis_ros.core.evaluation import scene_metrics
    from mcis_ros.core.motion.sequence import MotionSequence
    a = _planar_rest_pose()
    t = 6
    pos = np.zeros((4, t, NUM_JOINTS, 3))
    for c, dz in enumerate((0.0, 0.15, 0.35, 0.5)):  # 0-1 and 2-3 partners, 1-2 0.2 apart
        pos[c] = a + np.array([0.0, 0.0, dz])
    seq = MotionSequence(pos, 30.0, ['a', 'b', 'c', 'd'], clip_starts=np.array([0, 3]),
                         partners=np.array([[1, 0, 3, 2], [1, 0, 3, 2]]))
    out = scene_metrics(seq, deep_threshold_m=0.05)
    assert out['partner_capsule_depth_mean_m'] == pytest.approx(0.07)
    assert out['partner_capsule_depth_p95_m'] == pytest.approx(0.07)
    assert out['partner_deep_share'] == 1.0 and out['partner_contact_share'] == 1.0
    assert out['partner_distance_mean_m'] == pytest.approx(0.15)
    assert out['partner_distance_p5_m'] == pytest.approx(0.15)
    # non-partners: (0, 2) 0.35 apart, (0, 3) 0.5, (1, 2) 0.2 (0.02 deep), (1, 3) 0.35
    assert out['nonpartner_contact_share'] == pytest.approx(0.25)
    assert out['nonpartner_capsule_depth_mean_m'] == pytest.approx(0.005)
    assert out['nonpartner_deep_share'] == 0.0
    assert scene_metrics(seq)['partner_deep_share'] is None
