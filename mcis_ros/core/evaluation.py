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
Motion against data: the metrics of ``mcis eval`` as functions of sequences and bundles.

``scene_metrics`` measures a multi-character :class:`MotionSequence` (the seed's TS, HD,
penetration); ``model_report`` generates chained two-person sequences with a model and
compares them with the held-out test takes window by window (``mcis eval model --help``
says exactly which windows each side uses).
"""

import math
import time
from typing import Dict, List, Optional, Sequence

from mcis_ros.core import metrics
from mcis_ros.core.errors import UserError
from mcis_ros.core.metrics.kinematic import JERK_STENCIL
from mcis_ros.core.motion.representation import feature_positions
import numpy as np

DEFAULT_PAIRS = 16
DEFAULT_SECONDS = 10.0
DEFAULT_FD_SECONDS = 2.0


class EvaluationError(UserError, ValueError):
    """An evaluation that the given data, split or lengths cannot support."""


def scene_metrics(seq, deep_threshold_m: Optional[float] = None) -> Dict[str, object]:
    """
    Return the ``mcis eval scene`` metrics of a MotionSequence (real characters only).

    ``deep_threshold_m``: the capsule depth (m) above which a (frame, pair) counts in the
    ``*_deep_share`` keys, the data's partner 95th percentile (:func:`data_contact_reference`);
    those keys are None without it.
    """
    real = ~np.asarray(seq.virtual, dtype=bool)
    pos = seq.positions[real]
    active_clip = seq.active[:, real]
    frames = seq.num_frames
    active = metrics.per_frame(active_clip.astype(np.int64), seq.clip_starts,
                               frames).astype(bool)  # (C, T)
    bounds = [int(b) for b in seq.clip_starts[1:]]
    both = active_clip[1:] & active_clip[:-1]  # present on both sides of each boundary
    changed = metrics.changed_partners(seq.partners, seq.active)[:, real] & both
    jk = metrics.jerk(pos) if bounds else None  # one jerk for the three selections

    def ts_of(selected):
        return (metrics.transition_smoothness(pos, bounds, characters=selected, jerk_values=jk)
                if bounds and selected.any() else None)
    ts, ts_r, ts_k = ts_of(both), ts_of(changed), ts_of(both & ~changed)
    groups = metrics.per_frame(metrics.groups_from_partners(seq.partners), seq.clip_starts,
                               frames)[real]
    out = {
        'ts': finite(ts.mean) if ts else None,
        'ts_regroup': finite(ts_r.mean) if ts_r else None,
        'ts_keep': finite(ts_k.mean) if ts_k else None,
        'hd': finite(metrics.hip_distance(pos, active)),
        'penetration_rate': finite(metrics.penetration_rate(pos, groups, active=active)),
        'foot_skate': finite(metrics.foot_skate(pos, seq.fps)),
        'bone_length_cv': finite(metrics.bone_length_cv(pos)),
        'transitions': len(bounds),
        'regroupings': int(changed.any(axis=1).sum()) if bounds else 0,
        # partner changes per real character per clip boundary (of those on both sides)
        'regroup_rate': finite(changed.sum() / both.sum()) if bounds and both.any() else None,
        'characters': int(real.sum()),
        'frames': frames,
    }
    out.update(scene_contact_metrics(pos, groups, active, deep_threshold_m,
                                     settled_frames=int(round(seq.fps))))
    return out


def _distance_summary(dist_m, prefix: str = 'partner_') -> Dict[str, Optional[float]]:
    d = np.asarray(dist_m, dtype=np.float64).ravel()
    if d.size == 0:
        return {f'{prefix}distance_mean_m': None, f'{prefix}distance_p5_m': None,
                f'{prefix}close_share': None}
    return {f'{prefix}distance_mean_m': float(d.mean()),
            f'{prefix}distance_p5_m': float(np.percentile(d, 5)),
            # the pelvis-point measure of mcis eval model's penetration_rate, for partners
            f'{prefix}close_share': float(np.mean(d < metrics.PENETRATION_THRESHOLD_M))}


def scene_contact_metrics(positions, groups, active, deep_threshold_m: Optional[float] = None,
                          settled_frames: int = 30) -> Dict[str, object]:
    """
    Return the capsule-depth and partner-distance keys of ``mcis eval scene``.

    From positions (C, T, 22, 3), per-frame ``groups`` and ``active`` (C, T): partners are
    (frame, pair) entries of one group, non-partners the other entries with both members
    active (:func:`metrics.scene_contact`). ``settled_partner_distance_*``: partners that
    have been together for more than ``settled_frames`` frames (1 s at the scene's rate in
    :func:`scene_metrics`), past a re-grouping's approach.
    """
    con = metrics.scene_contact(positions, groups, active, settled_frames=settled_frames)
    out = metrics.depth_summary(con['partner_depth_m'], deep_threshold_m, 'partner_')
    out.update(_distance_summary(con['partner_distance_m']))
    out.update(_distance_summary(con['settled_partner_distance_m'], 'settled_partner_'))
    out.update(metrics.depth_summary(con['nonpartner_depth_m'], deep_threshold_m,
                                     'nonpartner_'))
    return {k: finite(v) for k, v in out.items()}


def data_contact_reference(data, split) -> Dict[str, object]:
    """
    Return the held-out data's partner capsule depths and distances (scene keys' reference).

    Every frame of the split's test takes, both persons partners: ``partner_capsule_depth_*``,
    ``partner_contact_share``, ``partner_deep_share`` (above its own 95th percentile),
    ``partner_distance_mean_m`` / ``_p5_m``, and the takes used.
    """
    try:
        test_set = data.subset(split['test'])
    except (KeyError, ValueError) as exc:
        raise EvaluationError(f'the split has no usable test takes: {exc}') from exc
    if not test_set.takes:
        raise EvaluationError('the split has no test takes')
    pairs = [np.swapaxes(t.positions, 0, 1) for t in test_set.takes]  # (L, 2, 22, 3) each
    depth = np.concatenate([metrics.pair_capsule_depth(p) for p in pairs])
    p95 = float(np.percentile(depth, 95))
    out = metrics.depth_summary(depth, p95, 'partner_')
    out.update(_distance_summary(np.concatenate([metrics.partner_distances(p)
                                                 for p in pairs])))
    out['takes'] = [t.name for t in test_set.takes]
    out['frames'] = int(depth.shape[0])
    out['data_version'] = data.data_version
    return out


def spread_starts(length: int, frames: int) -> List[int]:
    """Return ceil(length / frames) window starts evenly spread over [0, length - frames]."""
    if length < frames:
        return []
    n = max(1, math.ceil(length / frames))
    return [int(s) for s in np.round(np.linspace(0, length - frames, n))]


def sliding_windows(sequences: Sequence, frames: int, stride: int):
    """Cut sequences of pair positions (T, 2, 22, 3) into windows (N, frames, 2, 22, 3)."""
    out = [seq[s:s + frames] for seq in sequences
           for s in range(0, seq.shape[0] - frames + 1, stride)]
    return np.stack(out) if out else np.zeros((0, frames, 2, 22, 3))


def sequence_metrics(pos, fps: float, boundaries: Sequence[int],
                     deep_threshold_m: Optional[float] = None) -> Dict[str, float]:
    """
    Compute the per-sequence metrics of pair positions (B, T, 2, 22, 3).

    ``partner_deep_share`` counts frames deeper than ``deep_threshold_m`` (default: these
    positions' own 95th percentile of the capsule depth, i.e. the data side's reference).
    """
    persons = np.swapaxes(pos, 1, 2)  # (B, 2, T, 22, 3)
    peaks = [metrics.transition_smoothness(p, boundaries).per_transition for p in persons] \
        if len(boundaries) else []
    depth = metrics.pair_capsule_depth(pos)  # (B, T)
    if deep_threshold_m is None:
        deep_threshold_m = float(np.percentile(depth, 95))
    contact = metrics.depth_summary(depth, deep_threshold_m, 'partner_')
    return {
        'foot_skate': metrics.foot_skate(persons, fps),
        'bone_length_cv': metrics.bone_length_cv(persons),
        'penetration_rate': metrics.pair_penetration_rate(pos),
        'partner_distance_mean_m': metrics.partner_distance(pos),
        'partner_distance_p5_m': float(np.percentile(metrics.partner_distances(pos), 5)),
        'partner_capsule_depth_mean_m': contact['partner_capsule_depth_mean_m'],
        'partner_capsule_depth_p95_m': contact['partner_capsule_depth_p95_m'],
        'partner_contact_share': contact['partner_contact_share'],
        'partner_deep_share': contact['partner_deep_share'],
        'hip_distance_m2': float(np.mean([metrics.hip_distance(p) for p in persons])),
        'transition_smoothness': float(np.mean(np.concatenate(peaks))) if peaks else math.nan,
    }


def finite(x) -> Optional[float]:
    """Return a float, or None for None, NaN and the infinities."""
    return float(x) if x is not None and math.isfinite(x) else None


def model_report(bundle, data, split, pairs: int = DEFAULT_PAIRS,
                 seconds: float = DEFAULT_SECONDS, fd_seconds: float = DEFAULT_FD_SECONDS,
                 seed: int = 0, steps=None, threads: int = 0, spacing=None):
    """
    Return the report of ``mcis eval model`` and the generated positions (B, T, 2, 22, 3).

    Raises EvaluationError on bad input.
    """
    # The sampler loads torch (seconds): only this function generates, so the metrics above
    # stay importable without it.
    from mcis_ros.core.sampler.clips import chain_pair_clips, PairClipSampler
    try:
        test_set = data.subset(split['test'])
        train_set = data.subset(split['train'])
    except ValueError as exc:
        raise EvaluationError(str(exc)) from exc
    clip = bundle.clip_cfg
    fps = float(clip.fps)
    if abs(fps - data.fps) > 1e-6:
        raise EvaluationError(f'the model runs at {fps:g} fps but the data set at '
                              f'{data.fps:g} fps')
    frames = int(round(seconds * fps))
    fd_frames = int(round(fd_seconds * fps))
    if frames < JERK_STENCIL:
        raise EvaluationError(f'--seconds {seconds:g} is {frames} frames; need at least 4')
    if not 2 <= fd_frames <= frames:
        raise EvaluationError(f'--fd-seconds {fd_seconds:g} is {fd_frames} frames; need 2 to '
                              f'{frames} (--seconds)')
    if not test_set.takes or not train_set.takes:
        raise EvaluationError('the split needs test and train takes')
    longest = max(t.num_frames for t in test_set.takes)
    if longest < frames:
        raise EvaluationError(f'--seconds {seconds:g} ({frames} frames) is longer than every '
                              f'test take (longest {longest} frames)')
    num_clips = 1 + max(0, math.ceil((frames - clip.window) / clip.clip_frames))
    if num_clips > 1 and clip.prefix_frames < 1:
        raise EvaluationError(f'a model without prefix frames cannot chain clips; '
                              f'--seconds must be at most {clip.window / fps:g}')
    boundaries = [clip.window + k * clip.clip_frames for k in range(num_clips - 1)]

    # Model side: chained sequences, trimmed to the requested length.
    t0 = time.monotonic()
    try:
        sampler = PairClipSampler(bundle, steps=steps, spacing=spacing, threads=threads)
        chained = chain_pair_clips(sampler, pairs, num_clips, seed=seed, rigid=True)
    except ValueError as exc:
        raise EvaluationError(str(exc)) from exc
    gen_s = time.monotonic() - t0
    # Rigid decoding, as every scene output: each person on its own bone lengths.
    model_pos = feature_positions(chained.features[:, :frames])  # (B, T, 2, 22, 3)
    raw_pos = feature_positions(chained.raw_features[:, :frames])  # as decoded

    # Data side: the test takes as windows of the same length.
    takes = [np.swapaxes(t.positions, 0, 1) for t in test_set.takes]  # (L, 2, 22, 3) each
    starts = {t.name: spread_starts(t.num_frames, frames) for t in test_set.takes}
    data_pos = np.stack([seq[s:s + frames] for seq, t in zip(takes, test_set.takes)
                         for s in starts[t.name]])

    # The data's 95th percentile of partner capsule depth is the "deep" threshold of both.
    data_m = sequence_metrics(data_pos, fps, boundaries)
    deep_m = data_m['partner_capsule_depth_p95_m']
    model_m = sequence_metrics(model_pos, fps, boundaries, deep_threshold_m=deep_m)
    # What the rigid decoding fixed: the bone-length variation of the clips as decoded
    # (the data's skeletons are rigid: forward kinematics).
    model_m['bone_length_cv_raw'] = metrics.bone_length_cv(np.swapaxes(raw_pos, 1, 2))
    data_m['bone_length_cv_raw'] = data_m['bone_length_cv']

    # Frechet distance on kinematic features of shorter sliding windows.
    stride = max(1, fd_frames // 2)
    win_model = sliding_windows(list(model_pos), fd_frames, stride)
    win_test = sliding_windows(takes, fd_frames, stride)
    win_train = sliding_windows([np.swapaxes(t.positions, 0, 1) for t in train_set.takes],
                                fd_frames, stride)
    rng = np.random.default_rng(seed)
    if win_train.shape[0] > win_model.shape[0]:
        pick = np.sort(rng.choice(win_train.shape[0], win_model.shape[0], replace=False))
        win_train = win_train[pick]
    counts = {'model_windows': int(win_model.shape[0]), 'test_windows': int(win_test.shape[0]),
              'train_windows': int(win_train.shape[0])}
    if min(counts.values()) < 2:
        raise EvaluationError(f'the Frechet distance needs at least 2 windows per side, got '
                              f'{counts}; use more --pairs or a shorter --fd-seconds')
    f_test = metrics.kinematic_features(win_test, fps)
    f_model = metrics.standardize(metrics.kinematic_features(win_model, fps), f_test)
    f_train = metrics.standardize(metrics.kinematic_features(win_train, fps), f_test)
    f_test = metrics.standardize(f_test, f_test)
    model_m['frechet_distance'] = metrics.frechet_distance(f_model, f_test)
    data_m['frechet_distance'] = metrics.frechet_distance(f_train, f_test)

    names = [n for n in model_m if n != 'bone_length_cv_raw']
    names.insert(names.index('bone_length_cv') + 1, 'bone_length_cv_raw')
    report = {name: {'model': finite(model_m[name]), 'data': finite(data_m[name])}
              for name in names}
    report['meta'] = {
        'model_data_version': bundle.data_version,
        'model_parameters': int(bundle.model.num_parameters()),
        'data_version': data.data_version,
        'test_takes': [t.name for t in test_set.takes],
        'fps': fps,
        'pairs': int(pairs),
        'seconds': frames / fps,
        'frames': frames,
        'clips': num_clips,
        'clip_frames': clip.clip_frames,
        'prefix_frames': clip.prefix_frames,
        'clip_boundaries': boundaries,
        'steps': int(sampler.steps), 'spacing': sampler.spacing_for(sampler.steps),
        'rigid_decoding': 'each person projected onto the median bone lengths of its first '
                          'window as decoded, clip by clip before it is the next prefix '
                          '(bone_length_cv_raw: the clips as decoded)',
        'eta': float(sampler.eta),
        'seeds': {'generation': int(seed), 'train_windows': int(seed)},
        'generation_s': round(gen_s, 3),
        'data_windows': int(data_pos.shape[0]),
        'data_window_starts': starts,
        'transition_window': metrics.DEFAULT_TS_WINDOW,
        'capsules': {'radii_m': dict(metrics.BODY_PART_RADII_M),
                     'deep_threshold_m': float(deep_m),
                     'deep_threshold': "the data side's partner_capsule_depth_p95_m"},
        'frechet': dict(counts, window_frames=fd_frames, stride_frames=stride,
                        features=list(metrics.KINEMATIC_FEATURE_NAMES),
                        standardized_by='test windows',
                        data_side='train windows (as many as the model has) vs test windows'),
    }
    return report, model_pos
