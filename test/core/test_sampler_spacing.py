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

"""DDIM timestep spacings, and why the live graph samples with the quadratic one."""

import dataclasses

from mcis_ros.core import metrics
from mcis_ros.core.config import ConfigError, DiffusionConfig
from mcis_ros.core.motion.representation import feature_positions
from mcis_ros.core.sampler.clips import generate_pair_sequences, PairClipSampler
from mcis_ros.core.sampler.schedule import NoiseSchedule
import numpy as np
import pytest


def test_quadratic_timesteps_follow_the_ddim_paper_and_stay_distinct():
    schedule = NoiseSchedule(1000)
    assert schedule.timesteps(4, 'quadratic') == [999, 562, 250, 62]
    assert schedule.timesteps(1, 'quadratic') == [999]
    for n in (2, 3, 8, 50, 200, 999, 1000):
        ts = schedule.timesteps(n, 'quadratic')
        assert len(ts) == n and ts[0] == 999
        assert all(a > b for a, b in zip(ts, ts[1:])), n   # strictly descending
        assert ts[-1] >= 0
    # The last step of a short run sees much less noise than with trailing spacing.
    last_q = schedule.timesteps(4, 'quadratic')[-1]
    last_t = schedule.timesteps(4, 'trailing')[-1]
    assert schedule.alphas_cumprod[last_q] > 0.98 > 0.9 > schedule.alphas_cumprod[last_t]


def test_unknown_spacing_is_refused_by_name():
    with pytest.raises(ValueError, match="spacing 'cubic'"):
        NoiseSchedule(1000).timesteps(4, 'cubic')
    with pytest.raises(ConfigError, match='sample_spacing'):
        DiffusionConfig(sample_spacing='cubic')


def test_sampler_takes_the_bundle_spacing_unless_given_one(shipped_bundle):
    assert shipped_bundle.diffusion_cfg.sample_spacing == 'trailing'
    assert PairClipSampler(shipped_bundle).spacing == 'trailing'
    assert PairClipSampler(shipped_bundle, spacing='quadratic').spacing == 'quadratic'
    other = dataclasses.replace(
        shipped_bundle, diffusion_cfg=dataclasses.replace(shipped_bundle.diffusion_cfg,
                                                          sample_spacing='leading'))
    assert PairClipSampler(other).spacing == 'leading'


def _mean_jerk(bundle, spacing: str) -> float:
    sampler = PairClipSampler(bundle, steps=4, spacing=spacing)
    feats = generate_pair_sequences(sampler, num_pairs=6, num_clips=3, seed=3)
    pos = feature_positions(feats)  # (B, T, 2, 22, 3)
    return float(metrics.jerk(np.swapaxes(pos, 1, 2)).mean())


def test_four_quadratic_steps_give_far_smoother_motion_than_four_trailing(shipped_bundle):
    # With trailing spacing the last of 4 steps predicts x0 from t = 249 (noise std 0.39) and
    # the clips jitter; quadratic ends at t = 62 (std 0.11). The live graph runs 4-8 steps
    # under load (docs/performance.md compares it with the 50-step reference).
    quadratic, trailing = _mean_jerk(shipped_bundle, 'quadratic'), _mean_jerk(
        shipped_bundle, 'trailing')
    assert quadratic < 0.75 * trailing, (quadratic, trailing)


def test_live_spacing_setting_is_checked():
    from mcis_ros.core.config import LiveConfig
    assert LiveConfig().sample_spacing == 'quadratic'
    assert LiveConfig(sample_spacing='model').sample_spacing == 'model'
    with pytest.raises(ConfigError, match='sample_spacing'):
        LiveConfig(sample_spacing='cubic')
