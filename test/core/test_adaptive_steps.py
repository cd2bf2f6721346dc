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

"""The live step controller: fewer DDIM steps under load, then the fast model; back up."""

from mcis_ros.core.sampler.budget import adapt_rung, capacity_refusal, ladder, Rung, rung_index

SCENE = ladder(8, 4)              # the scene's model at 8 ... 4 steps
WITH_FAST = ladder(8, 4, 2)       # then a 2-step student


def _steps(rungs, start, last_ms, budget_ms=700.0, clips=10):
    now, seen = start, []
    for _ in range(clips):
        now = adapt_rung(rungs, now, last_ms, budget_ms)
        seen.append(now)
    return seen


def test_the_ladder_goes_from_the_most_work_to_the_fast_model():
    assert SCENE == tuple(Rung(s) for s in (8, 7, 6, 5, 4))
    assert WITH_FAST == SCENE + (Rung(2, True),)
    # a fast model that needs as many calls as the fewest steps is no rung
    assert ladder(8, 4, 4) == SCENE
    # the floor is capped by the configured most: sample_steps 2, min_sample_steps 4
    assert ladder(2, 4) == (Rung(2),)
    assert ladder(2, 4, 1) == (Rung(2), Rung(1, True))
    assert Rung(4).describe() == '4 DDIM steps'
    assert Rung(1, True).describe() == '1 DDIM step of the fast model'


def test_steps_drop_one_at_a_time_while_over_budget_and_stop_at_the_floor():
    seen = _steps(SCENE, Rung(8), last_ms=900.0)
    assert [r.steps for r in seen[:5]] == [7, 6, 5, 4, 4]
    assert not any(r.fast for r in seen)
    seen = _steps(WITH_FAST, Rung(8), last_ms=900.0)
    assert seen[:6] == [Rung(7), Rung(6), Rung(5), Rung(4), Rung(2, True), Rung(2, True)]


def test_steps_climb_back_only_when_the_rung_above_fits_in_60_percent_of_the_budget():
    # 5 steps took 300 ms: 6 steps would take 360 ms < 0.6 * 700 ms = 420 ms -> climb
    assert adapt_rung(SCENE, Rung(5), 300.0, 700.0) == Rung(6)
    # 5 steps took 400 ms: 6 would take 480 ms > 420 ms -> hold
    assert adapt_rung(SCENE, Rung(5), 400.0, 700.0) == Rung(5)
    # never above the configured most
    assert adapt_rung(SCENE, Rung(8), 10.0, 700.0) == Rung(8)
    # the fast model at 2 steps took 200 ms: the model at 4 would take 400 ms < 420 -> climb
    assert adapt_rung(WITH_FAST, Rung(2, True), 200.0, 700.0) == Rung(4)
    # 220 ms: 440 ms > 420 -> the fast model stays
    assert adapt_rung(WITH_FAST, Rung(2, True), 220.0, 700.0) == Rung(2, True)


def test_a_setting_off_the_ladder_maps_to_the_nearest_rung():
    # the parameters changed under the controller: sample_steps 8 -> 6
    assert rung_index(ladder(6, 4), Rung(8)) == 0
    assert rung_index(SCENE, Rung(3)) == len(SCENE) - 1
    # the fast model went away (a restarted child without one): the floor
    assert rung_index(SCENE, Rung(2, True)) == len(SCENE) - 1
    assert adapt_rung(SCENE, Rung(2, True), 900.0, 700.0) == Rung(4)


def test_capacity_is_forced_by_the_parameter_or_measured_at_the_floor():
    clip = 1000.0
    # forced: refused from the capacity on, whatever the clips took
    assert capacity_refusal(3, 4, None, [10.0] * 3, clip) is None
    assert capacity_refusal(4, 4, None, [10.0] * 3, clip) == \
        'at capacity: 4 characters (capacity_characters 4)'
    # measured: only at the floor, and only when each of the last 3 clips ran over
    slow = [1100.0, 1300.0, 1200.0]
    assert capacity_refusal(64, 0, Rung(4), slow, clip) == \
        'at capacity: 64 characters (the last clips took 1100-1300 ms of their 1000 ms at ' \
        '4 DDIM steps)'
    assert capacity_refusal(64, 0, Rung(1, True), slow, clip) == \
        'at capacity: 64 characters (the last clips took 1100-1300 ms of their 1000 ms at ' \
        '1 DDIM step of the fast model)'
    assert capacity_refusal(64, 0, None, slow, clip) is None             # rungs left to give
    assert capacity_refusal(64, 0, Rung(4), slow[:2], clip) is None      # too few clips yet
    assert capacity_refusal(64, 0, Rung(4), [900.0] + slow[1:], clip) is None  # one in time
    assert capacity_refusal(64, 0, Rung(4), [900.0] + slow, clip) is not None  # the last 3
