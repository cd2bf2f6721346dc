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

from mcis_ros.core.metrics.density import density_modes, kde, silverman_bandwidth
import numpy as np
import pytest


def test_two_separated_clusters_are_two_modes_with_a_deep_dip_between():
    rng = np.random.default_rng(1)
    v = np.concatenate([rng.normal(0.4, 0.08, 3000), rng.normal(1.4, 0.2, 3000)])
    d = density_modes(v)
    assert d['modes'] == 2 and d['bimodal']
    assert [round(p['x'], 1) for p in d['peaks']] == [0.4, 1.4]
    assert 0.6 < d['dip_x'] < 1.1 and d['dip_ratio'] < 0.2


def test_one_cluster_and_a_pile_up_at_zero_are_one_mode():
    rng = np.random.default_rng(2)
    d = density_modes(rng.normal(1.0, 0.3, 5000) ** 2)
    assert d['modes'] == 1 and not d['bimodal'] and d['dip_ratio'] is None
    # squared distances of overlapping characters: the mode is at the bound itself, and the
    # reflection keeps the KDE from falling towards 0 (which would make a false peak above it)
    pile = density_modes(rng.exponential(0.1, 5000), lower=0.0)
    assert pile['modes'] == 1 and pile['peaks'][0]['x'] == 0.0
    unreflected = density_modes(rng.exponential(0.1, 5000), lower=None)
    assert unreflected['peaks'][0]['x'] > 0.0


def test_close_overlapping_clusters_with_a_shallow_dip_are_not_called_bimodal():
    rng = np.random.default_rng(3)
    v = np.concatenate([rng.normal(1.0, 0.3, 20000), rng.normal(1.75, 0.3, 20000)])
    d = density_modes(v, bandwidth=0.05)
    assert d['modes'] == 2 and d['dip_ratio'] > 0.9 and not d['bimodal'], d


def test_kde_integrates_to_one_and_bandwidth_follows_silverman():
    rng = np.random.default_rng(4)
    v = rng.normal(0.0, 2.0, 4000)
    h = silverman_bandwidth(v)
    assert h == pytest.approx(0.9 * 2.0 * 4000 ** -0.2, rel=0.05)
    grid = np.linspace(-12, 12, 4001)
    assert np.trapezoid(kde(v, grid, h), grid) == pytest.approx(1.0, abs=1e-3)
    # reflected at 0, the mass of non-negative values stays on [0, inf)
    g0 = np.linspace(0.0, 12, 4001)
    assert np.trapezoid(kde(np.abs(v), g0, h, lower=0.0), g0) == pytest.approx(1.0, abs=1e-3)


def test_too_few_values_are_refused():
    with pytest.raises(ValueError, match='at least 2 finite'):
        density_modes(np.array([1.0, np.nan]))
