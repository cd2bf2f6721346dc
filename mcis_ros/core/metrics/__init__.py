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
Evaluation metrics: functions of numpy arrays (metres, Y up, frames), never of data sets.

``kinematic``: jerk, transition smoothness (TS), foot skating, bone-length variation.
``interaction``: hip distance (HD), penetration rate, partner distance.
``distribution``: Fréchet distance and the kinematic feature set it is computed on.
``contact``: body-volume interpenetration (one capsule per bone), per pair and per scene.
"""

from mcis_ros.core.metrics.contact import (
    BODY_PART_RADII_M, body_reach, BONE_RADII_M, capsule_depth, capsules, depth_summary,
    pair_capsule_depth, scene_contact, segment_distance)
from mcis_ros.core.metrics.distribution import (
    feature_statistics, frechet_distance, gaussian_frechet_distance, KINEMATIC_FEATURE_NAMES,
    kinematic_features, sqrtm_psd, standardize, trace_sqrt_product)
from mcis_ros.core.metrics.interaction import (
    groups_from_partners, hip_distance, hip_distance_per_frame, pair_penetration_rate,
    pairwise_hip_distances, partner_distance, partner_distances, penetration_rate,
    PENETRATION_THRESHOLD_M, per_frame)
from mcis_ros.core.metrics.kinematic import (
    bone_length_cv, bone_lengths, changed_partners, DEFAULT_TS_WINDOW, foot_skate, jerk,
    transition_jerk_offsets, transition_smoothness, TransitionSmoothness)

__all__ = [
    'BODY_PART_RADII_M', 'body_reach', 'bone_length_cv', 'bone_lengths', 'BONE_RADII_M',
    'capsule_depth', 'capsules', 'changed_partners', 'DEFAULT_TS_WINDOW', 'depth_summary',
    'feature_statistics', 'foot_skate', 'frechet_distance', 'gaussian_frechet_distance',
    'groups_from_partners', 'hip_distance', 'hip_distance_per_frame', 'jerk',
    'KINEMATIC_FEATURE_NAMES', 'kinematic_features', 'pair_capsule_depth',
    'pair_penetration_rate', 'pairwise_hip_distances', 'partner_distance', 'partner_distances',
    'penetration_rate', 'PENETRATION_THRESHOLD_M', 'per_frame', 'scene_contact',
    'segment_distance', 'sqrtm_psd', 'standardize', 'trace_sqrt_product',
    'transition_jerk_offsets', 'transition_smoothness', 'TransitionSmoothness',
]
