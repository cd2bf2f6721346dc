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

"""The live step controller: fewer DDIM steps under load, back up when there is room."""

from mcis_ros.core.sampler.clips import adapt_steps, capacity_refusal


def test_steps_drop_one_at_a_time_while_over_budget_and_stop_at_the_floor():
    steps, seen = 8, []
    for _ in range(10):
        steps = adapt_steps(steps, last_ms=900.0, budget_ms=700.0, fewest=4, most=8)
        seen.append(steps)
    assert seen[:5] == [7, 6, 5, 4, 4]
    assert min(seen) == 4


def test_steps_climb_back_only_when_one_more_step_fits_in_60_percent_of_the_budget():
    # 5 steps took 300 ms: 6 steps would take 360 ms < 0.6 * 700 ms = 420 ms -> climb
    assert adapt_steps(5, 300.0, 700.0, 4, 8) == 6
    # 5 steps took 400 ms: 6 would take 480 ms > 420 ms -> hold
    assert adapt_steps(5, 400.0, 700.0, 4, 8) == 5
    # never above the configured most
    assert adapt_steps(8, 10.0, 700.0, 4, 8) == 8


def test_floor_is_capped_by_the_configured_most():
    # sample_steps 2 with min_sample_steps 4: the controller stays at 2
    assert adapt_steps(2, 5000.0, 700.0, 4, 2) == 2
    assert adapt_steps(2, 1.0, 700.0, 4, 2) == 2


def test_capacity_is_forced_by_the_parameter_or_measured_at_the_fewest_steps():
    clip = 1000.0
    # forced: refused from the capacity on, whatever the clips took
    assert capacity_refusal(3, 4, 8, 4, [10.0] * 3, clip) is None
    assert capacity_refusal(4, 4, 8, 4, [10.0] * 3, clip) == \
        'at capacity: 4 characters (capacity_characters 4)'
    # measured: only at the fewest steps, and only when each of the last 3 clips ran over
    slow = [1100.0, 1300.0, 1200.0]
    assert capacity_refusal(64, 0, 4, 4, slow, clip) == \
        'at capacity: 64 characters (the last clips took 1100-1300 ms of their 1000 ms at ' \
        '4 DDIM steps)'
    assert capacity_refusal(64, 0, 5, 4, slow, clip) is None       # steps left to give
    assert capacity_refusal(64, 0, 4, 4, slow[:2], clip) is None   # too few clips yet
    assert capacity_refusal(64, 0, 4, 4, [900.0] + slow[1:], clip) is None  # one in time
    assert capacity_refusal(64, 0, 4, 4, [900.0] + slow, clip) is not None  # the last 3
