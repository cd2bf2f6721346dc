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

import math

from mcis_ros.core import metrics
from mcis_ros.core.motion.kinematics import forward_kinematics
from mcis_ros.core.motion.representation import mirror_positions
from mcis_ros.core.motion.rotations import axis_angle_to_matrix, yaw_matrix
from mcis_ros.core.motion.skeleton import (
    default_offsets_m, FOOT_JOINTS, NUM_JOINTS, PARENTS, PELVIS, Skeleton)
import numpy as np
import pytest

REST = Skeleton(default_offsets_m()).rest_positions() + np.array([0.0, 0.95, 0.0])


def _still(frames, *leading):
    """Return a rest pose held for ``frames`` frames, shape (*leading, T, 22, 3)."""
    return np.broadcast_to(REST, tuple(leading) + (frames, NUM_JOINTS, 3)).copy()


# --- jerk ---------------------------------------------------------------------------------

def test_jerk_of_cubic_is_six_a_in_per_frame_units():
    t = np.arange(10.0)
    pos = np.zeros((3, 10, NUM_JOINTS, 3))  # leading batch dimension of 3
    a = np.array([0.01, -0.002, 0.0])
    pos[:, :, 5] = (a * t[:, None] ** 3 + 0.3 * t[:, None] ** 2 - 0.2 * t[:, None] + 1.0)
    pos[:, :, 7, 0] = 0.001 * t ** 3  # smaller cubic on another joint: the max wins
    jk = metrics.jerk(pos)
    assert jk.shape == (3, 7)
    np.testing.assert_allclose(jk, 6 * 0.012, rtol=1e-9)  # 6 * sum_xyz |a|, no fps factor


def test_jerk_of_line_and_parabola_is_zero_and_of_a_step_is_1_2_1():
    t = np.arange(8.0)[:, None, None]
    line = np.broadcast_to(0.05 * t + 0.1 * t ** 2, (8, NUM_JOINTS, 3))
    np.testing.assert_allclose(metrics.jerk(line), 0.0, atol=1e-12)
    step = np.zeros((8, NUM_JOINTS, 3))
    step[4:, 3, 2] = 0.5  # z jump of 0.5 m between frames 3 and 4
    np.testing.assert_allclose(metrics.jerk(step), [0, 0.5, 1.0, 0.5, 0])
    with pytest.raises(ValueError):
        metrics.jerk(np.zeros((3, NUM_JOINTS, 3)))


# --- transition smoothness -----------------------------------------------------------------

def _jump_sequence():
    pos = _still(40, 2)
    pos[0, 20:, :, 0] += 0.1  # character 0 jumps 0.1 m in x at the cut b = 20
    return pos


def test_transition_smoothness_on_a_known_jump():
    pos = _jump_sequence()
    ts = metrics.transition_smoothness(pos, [20, 30])
    # Character 0's jerk around 20 is 0.1, 0.2, 0.1 (i = 17, 18, 19); mean with the still
    # character 1 peaks at 0.1. The jump is outside b = 30's window (i in [22, 34]).
    np.testing.assert_allclose(ts.per_transition, [0.1, 0.0], atol=1e-12)
    assert ts.mean == pytest.approx(0.05)
    offsets = metrics.transition_jerk_offsets(5)
    np.testing.assert_array_equal(offsets, np.arange(-8, 5))
    assert ts.curve.shape == (13,)
    expect = np.zeros(13)
    expect[offsets == -3] = 0.05 / 2
    expect[offsets == -2] = 0.1 / 2
    expect[offsets == -1] = 0.05 / 2
    np.testing.assert_allclose(ts.curve, expect, atol=1e-12)
    assert ts.peak_of_mean == pytest.approx(0.05)
    # Only the character whose partner changed: the full 0.2 peak.
    only = metrics.transition_smoothness(pos, [20, 30], characters=[[True, False]] * 2)
    np.testing.assert_allclose(only.per_transition, [0.2, 0.0], atol=1e-12)
    # Nobody selected at a transition: NaN there, left out of the mean.
    some = metrics.transition_smoothness(pos, [20, 30],
                                         characters=[[True, False], [False, False]])
    assert some.per_transition[0] == pytest.approx(0.2) and np.isnan(some.per_transition[1])
    assert some.mean == pytest.approx(0.2)
    # A wider window reaches the jump from b = 30 (i from 17).
    wide = metrics.transition_smoothness(pos, [30], window=10)
    np.testing.assert_allclose(wide.per_transition, [0.1], atol=1e-12)


def test_transition_smoothness_window_edges_and_errors():
    pos = _jump_sequence()
    # b = 38: jerk indices 30..36 exist (T - 4 = 36), the rest are beyond the end.
    ts = metrics.transition_smoothness(pos, [38])
    assert np.isfinite(ts.curve).sum() == 7
    for bad in ([0], [40]):
        with pytest.raises(ValueError):
            metrics.transition_smoothness(pos, bad)
    with pytest.raises(ValueError):
        metrics.transition_smoothness(pos, [20], characters=np.ones((2, 2), bool))


def test_changed_partners():
    partners = np.array([[1, 0, 3, 2], [2, 3, 0, 1], [2, 3, 0, 1], [2, -1, 0, -1]])
    np.testing.assert_array_equal(metrics.changed_partners(partners), [
        [True] * 4, [False] * 4, [False, True, False, True]])
    active = np.ones((4, 4), bool)
    active[3, 3] = False
    assert not metrics.changed_partners(partners, active)[2, 3]


# --- hip distance ----------------------------------------------------------------------------

def _three_characters():
    pos = np.zeros((3, 2, NUM_JOINTS, 3))
    hips = np.array([[0.0, 0.9, 0.0], [3.0, 0.9, 0.0], [0.0, 0.9, 4.0]])
    pos[:, 0, PELVIS] = hips
    pos[:, 1, PELVIS] = hips * np.array([2.0, 1.0, 2.0])  # x/z distances doubled
    pos[:, :, 5] = 7.0  # other joints must not matter
    return pos


def test_hip_distance_is_mean_squared_pelvis_distance_over_pairs():
    pos = _three_characters()
    # Frame 0: squared distances 9, 16, 25; frame 1: 36, 64, 100.
    # HD = 2 / (N (N-1) F) * sum = 2 / (3 * 2 * 2) * 250.
    assert metrics.hip_distance(pos) == pytest.approx(250.0 / 6.0)
    np.testing.assert_allclose(metrics.hip_distance_per_frame(pos), [50 / 3, 200 / 3])
    vals, pairs = metrics.pairwise_hip_distances(pos)
    np.testing.assert_array_equal(pairs, [[0, 1], [0, 2], [1, 2]])
    np.testing.assert_allclose(vals, [[9, 16, 25], [36, 64, 100]])
    dist, _ = metrics.pairwise_hip_distances(pos, squared=False)
    np.testing.assert_allclose(dist, [[3, 4, 5], [6, 8, 10]])


def test_hip_distance_with_inactive_characters():
    pos = _three_characters()
    active = np.ones((3, 2), bool)
    active[2, 1] = False
    np.testing.assert_allclose(metrics.hip_distance_per_frame(pos, active), [50 / 3, 36.0])
    assert metrics.hip_distance(pos, active) == pytest.approx((9 + 16 + 25 + 36) / 4)
    vals, _ = metrics.pairwise_hip_distances(pos, active)
    assert np.isnan(vals[1, 1]) and np.isnan(vals[1, 2]) and vals[1, 0] == 36
    # A per-character mask (C,) holds for all frames.
    assert metrics.hip_distance(pos, [True, True, False]) == pytest.approx((9 + 36) / 2)


# --- penetration -----------------------------------------------------------------------------

def _four_characters():
    # A-B and C-D are partners. Frame 0: C is 0.25 m from A and 0.05 m from B; frame 1 away.
    pos = np.zeros((4, 2, NUM_JOINTS, 3))
    pos[:, :, PELVIS, 1] = 0.9
    pos[1, :, PELVIS, 0] = 0.2
    pos[2, 0, PELVIS, 0] = 0.25
    pos[2, 1, PELVIS, 0] = 2.0
    pos[3, :, PELVIS, 0] = 5.0
    return pos


def test_penetration_rate_counts_pairs_of_different_groups():
    pos = _four_characters()
    partners = np.array([[1, 0, 3, 2]])
    groups = metrics.groups_from_partners(partners)
    np.testing.assert_array_equal(groups, [[0, 0, 2, 2]])
    per = metrics.per_frame(groups, [0], 2)
    assert per.shape == (4, 2)
    # Counted pairs: A-C, A-D, B-C, B-D at two frames; A-C and B-C overlap at frame 0.
    assert metrics.penetration_rate(pos, per) == pytest.approx(2 / 8)
    assert metrics.penetration_rate(pos, groups[0]) == pytest.approx(2 / 8)
    # Ungrouped characters (-1) count against everybody: A-B also overlaps at both frames.
    assert metrics.penetration_rate(pos, [-1, -1, -1, -1]) == pytest.approx(4 / 12)
    # Inactive D: only A-C and B-C remain.
    assert metrics.penetration_rate(pos, groups[0], active=[1, 1, 1, 0]) == pytest.approx(0.5)
    assert metrics.penetration_rate(pos, groups[0], threshold_m=0.1) == pytest.approx(1 / 8)


def test_penetration_rate_horizontal_and_single_pair():
    pos = _four_characters()
    pos[2, 0, PELVIS, 1] = 0.5  # C 0.4 m lower: 3-D distance to B > 0.3, horizontal 0.05
    groups = [0, 0, 2, 2]
    assert metrics.penetration_rate(pos, groups) == 0.0
    assert metrics.penetration_rate(pos, groups, horizontal=True) == pytest.approx(2 / 8)
    pair = np.zeros((4, 2, NUM_JOINTS, 3))
    pair[:, 1, PELVIS, 2] = [0.1, 0.5, 0.29, 0.31]
    assert metrics.pair_penetration_rate(pair) == pytest.approx(0.5)
    assert metrics.pair_penetration_rate(np.stack([pair, pair])) == pytest.approx(0.5)


def test_per_frame_follows_clip_starts():
    vals = np.array([[1, 2], [3, 4], [5, 6]])
    np.testing.assert_array_equal(metrics.per_frame(vals, [0, 2, 3], 5),
                                  [[1, 1, 3, 5, 5], [2, 2, 4, 6, 6]])


def test_partner_distance_is_horizontal():
    pair = np.zeros((3, 2, NUM_JOINTS, 3))
    pair[:, 0, PELVIS] = [0.0, 0.9, 0.0]
    pair[:, 1, PELVIS] = [3.0, 0.5, 4.0]
    pair[2, 1, PELVIS] = [0.0, 0.9, 2.0]
    assert metrics.partner_distance(pair) == pytest.approx((5 + 5 + 2) / 3)


# --- foot skating and bone lengths ----------------------------------------------------------

def _feet(frames, left_step_m, right_step_m, right_height_m=0.0):
    """Rest pose with feet on the floor; each side slides along x by a step per frame."""
    pos = _still(frames)
    t = np.arange(frames)
    heights = (0.08, 0.02, 0.08 + right_height_m, 0.02 + right_height_m)
    for joint, h in zip(FOOT_JOINTS, heights):
        step = left_step_m if joint in FOOT_JOINTS[:2] else right_step_m
        pos[:, joint, 1] = h
        pos[:, joint, 0] = pos[0, joint, 0] + step * t
    return pos


def test_foot_skate_planted_vs_sliding():
    fps = 30.0
    assert metrics.foot_skate(_feet(10, 0.0, 0.0), fps) == 0.0
    # Both feet slide 1 cm per frame: 0.3 m/s; one of them: half the contact steps.
    assert metrics.foot_skate(_feet(10, 0.01, 0.01), fps) == pytest.approx(0.3)
    assert metrics.foot_skate(_feet(10, 0.0, 0.01), fps) == pytest.approx(0.15)
    # The right foot moves while lifted (0.5 m up): not in contact, does not count.
    assert metrics.foot_skate(_feet(10, 0.0, 0.01, right_height_m=0.5), fps) == 0.0
    # Vertical motion below the threshold is not skating.
    pos = _feet(10, 0.0, 0.0)
    pos[:, FOOT_JOINTS[0], 1] = 0.05 + 0.005 * np.arange(10)
    assert metrics.foot_skate(pos, fps) == 0.0
    # Leading dimensions are pooled; nothing in contact is NaN.
    both = np.stack([_feet(10, 0.0, 0.0), _feet(10, 0.01, 0.01)])
    assert metrics.foot_skate(both, fps) == pytest.approx(0.15)
    assert math.isnan(metrics.foot_skate(_still(10) + np.array([0.0, 1.0, 0.0]), fps))


def test_bone_length_cv_zero_for_rigid_fk_and_hand_value():
    rng = np.random.default_rng(0)
    sk = Skeleton(default_offsets_m())
    rot = axis_angle_to_matrix(rng.normal(scale=0.5, size=(2, 12, NUM_JOINTS, 3)))
    pos = forward_kinematics(sk, rng.normal(size=(2, 12, 3)), rot)
    assert metrics.bone_length_cv(pos) < 1e-12
    lengths = metrics.bone_lengths(pos)
    np.testing.assert_allclose(lengths, np.broadcast_to(sk.bone_lengths_m, lengths.shape))
    # Stretch the head (a leaf) to 3x its length in one of two frames: CV 0.5 for one bone.
    head = 15
    assert head not in PARENTS
    two = _still(2)
    two[1, head] = two[1, PARENTS[head]] + 3 * (REST[head] - REST[PARENTS[head]])
    assert metrics.bone_length_cv(two) == pytest.approx(0.5 / 21)


# --- Fréchet distance -------------------------------------------------------------------------

def test_frechet_distance_identical_and_shifted():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(400, 6)) @ rng.normal(size=(6, 6))
    assert metrics.frechet_distance(a, a) == pytest.approx(0.0, abs=1e-9)
    shift = np.array([1.0, -2.0, 0.5, 0.0, 0.0, 3.0])
    # Same covariance: the trace term vanishes and FD is the squared shift.
    assert metrics.frechet_distance(a, a + shift) == pytest.approx(shift @ shift, rel=1e-9)


def test_frechet_distance_trace_term_exact():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(300, 4))
    x -= x.mean(0)
    x = x @ np.linalg.inv(np.linalg.cholesky(np.cov(x, rowvar=False)).T)  # sample cov = I
    np.testing.assert_allclose(np.cov(x, rowvar=False), np.eye(4), atol=1e-12)
    scale = np.array([1.0, 2.0, 0.5, 3.0])
    shift = np.array([0.0, 1.0, 1.0, -1.0])
    # ||shift||^2 + tr(I + diag(s^2) - 2 diag(s)) = 3 + sum (1 - s)^2 = 3 + 5.25
    assert metrics.frechet_distance(x, x * scale + shift) == pytest.approx(8.25, rel=1e-9)
    # One dimension: (mu_a - mu_b)^2 + (sigma_a - sigma_b)^2.
    assert metrics.gaussian_frechet_distance(1.0, 4.0, 3.0, 9.0) == pytest.approx(4 + 1)


def test_frechet_distance_matches_eigenvalues_of_the_product():
    rng = np.random.default_rng(3)
    ma, mb = rng.normal(size=(5, 5)), rng.normal(size=(5, 5))
    sa, sb = ma @ ma.T, mb @ mb.T
    # tr sqrt(S_a S_b) = sum of the square roots of the (real, >= 0) eigenvalues of S_a S_b.
    ref = np.sum(np.sqrt(np.abs(np.linalg.eigvals(sa @ sb).real)))
    assert metrics.trace_sqrt_product(sa, sb) == pytest.approx(ref, rel=1e-9)
    root = metrics.sqrtm_psd(sa)
    np.testing.assert_allclose(root @ root, sa, atol=1e-9)
    mu = rng.normal(size=5)
    expect = mu @ mu + np.trace(sa) + np.trace(sb) - 2 * ref
    assert metrics.gaussian_frechet_distance(mu, sa, 0 * mu, sb) == pytest.approx(expect)
    # Fewer samples than dimensions: singular covariances, still finite and >= 0.
    fd = metrics.frechet_distance(rng.normal(size=(4, 10)), rng.normal(size=(6, 10)))
    assert np.isfinite(fd) and fd >= 0.0
    with pytest.raises(ValueError):
        metrics.frechet_distance(rng.normal(size=(4, 3)), rng.normal(size=(4, 2)))


# --- kinematic features -----------------------------------------------------------------------

def _pair_windows(batch=3, frames=16, seed=4):
    rng = np.random.default_rng(seed)
    sk = Skeleton(default_offsets_m())
    rot = axis_angle_to_matrix(rng.normal(scale=0.3, size=(batch, frames, 2, NUM_JOINTS, 3)))
    root = np.cumsum(rng.normal(scale=0.02, size=(batch, frames, 2, 3)), axis=1)
    root += np.array([[0.0, 0.9, 0.0], [0.8, 0.9, 0.3]])
    return forward_kinematics(sk, root, rot)  # (B, T, 2, 22, 3)


def test_kinematic_features_shape_and_invariances():
    w = _pair_windows()
    f = metrics.kinematic_features(w, 30.0)
    assert f.shape == (3, len(metrics.KINEMATIC_FEATURE_NAMES)) == (3, 22)
    assert np.all(np.isfinite(f))
    np.testing.assert_allclose(metrics.kinematic_features(w[:, :, ::-1], 30.0), f, atol=1e-12)
    moved = w @ yaw_matrix(np.array(0.7)).T + np.array([3.0, 0.0, -2.0])
    np.testing.assert_allclose(metrics.kinematic_features(moved, 30.0), f, atol=1e-9)
    mirrored = mirror_positions(w)
    np.testing.assert_allclose(metrics.kinematic_features(mirrored, 30.0), f, atol=1e-9)


def test_kinematic_features_of_a_walking_pair():
    frames = 10
    t = np.arange(frames)
    w = np.broadcast_to(REST, (1, frames, 2, NUM_JOINTS, 3)).copy()
    w[:, :, 1] += np.array([0.0, 0.0, 1.5])  # B 1.5 m in front of A, facing the same way
    w += (0.02 * t)[None, :, None, None, None] * np.array([1.0, 0.0, 0.0])  # 0.6 m/s along x
    f = dict(zip(metrics.KINEMATIC_FEATURE_NAMES, metrics.kinematic_features(w, 30.0)[0]))
    assert f['root_speed_mean'] == pytest.approx(0.6)
    assert f['root_speed_std'] == pytest.approx(0.0, abs=1e-12)
    assert f['arms_speed_mean'] == pytest.approx(0.6)
    assert f['pelvis_height_mean'] == pytest.approx(0.95)
    assert f['yaw_rate_mean'] == pytest.approx(0.0, abs=1e-12)
    assert f['partner_dist_mean'] == pytest.approx(1.5)
    assert f['approach_speed_mean'] == pytest.approx(0.0, abs=1e-12)
    assert f['relative_facing_cos_mean'] == pytest.approx(1.0)
    # A faces +Z towards B (cos 1); B has A behind it (cos -1).
    assert f['facing_partner_cos_mean'] == pytest.approx(0.0, abs=1e-12)
    assert f['facing_partner_cos_std'] == pytest.approx(0.0, abs=1e-12)
