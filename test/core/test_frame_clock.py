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

"""The frame clock: due times, the grid, the quiet and yield windows (exact arithmetic)."""

from mcis_ros.core.config import TRAJECTORY_LEAD_MS
from mcis_ros.core.frame_clock import FrameClock
import numpy as np

MS = 1_000_000
T0 = 1_000_000_000


def test_due_times_round_each_frame_from_t0():
    clock = FrameClock.at_fps(T0, 30.0)
    assert clock.period_ns == 1e9 / 30.0 and clock.lead_ns == TRAJECTORY_LEAD_MS * 1e6
    assert [clock.due_ns(f) - T0 for f in range(4)] == [0, 33_333_333, 66_666_667, 100_000_000]
    assert clock.due_ns(30) == T0 + 1_000_000_000
    # An underrun moves the grid on by a whole (rounded) period; windows stay.
    later = clock.with_windows(6.0, 5.0).delayed()
    assert later.t0_ns == T0 + 33_333_333 and later.quiet_ns == 6 * MS
    assert later.yield_ns == 5 * MS and later.due_ns(2) == clock.due_ns(3)
    assert clock.delayed(3).t0_ns == T0 + 3 * 33_333_333


def test_next_on_grid_is_the_first_instant_at_the_phase():
    clock = FrameClock(T0, 1e9 / 30.0)
    assert clock.next_on_grid(T0) == T0                                  # a due frame itself
    assert clock.next_on_grid(T0 + 1) == T0 + 33_333_334                 # the next one (ceil)
    assert clock.next_on_grid(T0, 8 * MS) == T0 + 8 * MS
    assert clock.next_on_grid(T0 + 9 * MS, 8 * MS) == T0 + 33_333_334 + 8 * MS
    assert clock.next_on_grid(T0 - 30 * MS, 8 * MS) == T0 - 25_333_333   # before t0 too
    # From any instant: at or after it, within a period, at the phase.
    rng = np.random.default_rng(0)
    for t in T0 + rng.integers(-int(5e9), int(5e9), 500):
        got = clock.next_on_grid(int(t), 8 * MS)
        assert int(t) <= got < int(t) + clock.period_ns + 1
        assert abs(((got - T0 - 8 * MS) + 1) % clock.period_ns - 1) <= 1


def test_integer_periods_keep_integer_arithmetic():
    """The visualizer's clock, read from trajectory stamps: period in whole ns."""
    clock = FrameClock(T0, 33_333_333)
    target = clock.next_on_grid(T0 + 40 * MS, 8 * MS)
    assert isinstance(target, int) and target == T0 + 33_333_333 + 8 * MS


def test_time_to_open_waits_past_the_closed_part_of_each_frame():
    period, lead, quiet = 1e9 / 30.0, 3e6, 6e6
    clock = FrameClock(T0, period, quiet_ns=quiet, lead_ns=lead)
    assert clock.time_to_open(T0) == 6 * MS                   # at a due frame
    assert clock.time_to_open(T0 + 2 * MS) == 4 * MS
    assert clock.time_to_open(T0 + 6 * MS) == 0               # open from here
    assert clock.time_to_open(T0 + 30 * MS) == 0              # until 3 ms ahead
    wait = clock.time_to_open(T0 + 31 * MS)                   # of the next
    assert abs(wait - (period - 31 * MS + quiet)) <= 1
    assert FrameClock(T0, period, quiet_ns=0.0).time_to_open(T0 + 5 * MS) == 0  # no quiet
    # From any instant, the wait ends in the open part of a frame.
    rng = np.random.default_rng(0)
    for now in T0 + rng.integers(0, int(10 * period), 500):
        end = int(now) + clock.time_to_open(int(now))
        assert quiet - 1 <= (end - T0) % period <= period - lead + 1
        assert clock.is_open(end) and clock.is_open(int(now)) == (end == int(now))


def test_the_default_lead_is_the_configured_one():
    clock = FrameClock.at_fps(T0, 30.0, quiet_ms=6.0)
    due = clock.due_ns(1)
    lead = int(TRAJECTORY_LEAD_MS * MS)
    assert clock.is_open(due - lead - 1) and not clock.is_open(due - lead + 1)
    assert not clock.is_open(due + 6 * MS - 2) and clock.is_open(due + 6 * MS + 1)  # (rounding)


def test_windows_agree_with_is_open_and_yield_runs_from_each_due_frame():
    clock = FrameClock.at_fps(T0, 30.0, quiet_ms=6.0, yield_ms=5.0)
    for frame in (0, 1, 7, 100):
        start, end = clock.quiet_window(frame)
        due = clock.due_ns(frame)
        assert (start, end) == (due - 3 * MS, due + 6 * MS)
        for t in (start + 2, due, end - 2):
            assert not clock.is_open(t)
        assert clock.is_open(start - 2) and clock.is_open(end + 1)
        assert clock.yield_window(frame) == (due, due + 5 * MS)
    quiet_off = FrameClock.at_fps(T0, 30.0)
    assert quiet_off.quiet_window(3)[0] == quiet_off.quiet_window(3)[1]   # empty
    assert quiet_off.yield_window(3) == (quiet_off.due_ns(3),) * 2
    # generation_yield_ms as the stream always took it: whole ns, truncated
    assert FrameClock.at_fps(T0, 30.0, yield_ms=2.5000001).yield_ns == 2_500_000


def test_aim_keeps_a_periodic_task_at_its_offset_after_a_due_frame():
    """The visualizer's marker timer: each run is aimed offset after a due frame."""
    clock = FrameClock(T0, 33_333_333)   # whole ns, as the visualizer takes it from stamps
    interval, offset = int(round(1e9 / 7.0)), 8 * MS
    rng = np.random.default_rng(1)
    for now in T0 + rng.integers(0, int(3e9), 300):
        target = clock.aim(int(now), interval, offset)
        assert (target - T0) % clock.period_ns == offset        # on the grid, offset after
        # the aligned instant nearest to one interval on: within half a frame of it
        assert abs(target - (int(now) + interval)) <= clock.period_ns // 2 + offset
        assert target > now
    # never before not_before (the cpu_budget's rest), and still on the grid
    late = T0 + 10 * interval
    target = clock.aim(T0, interval, offset, not_before_ns=late)
    assert target >= late and (target - T0) % clock.period_ns == offset
    assert target - late < clock.period_ns


def test_aim_free_of_drift_where_a_free_running_timer_drifts():
    """7 Hz against 30 fps: aimed runs keep one phase; a free-running timer's phase moves."""
    clock = FrameClock(T0, 33_333_333)
    interval, offset = int(round(1e9 / 7.0)), 8 * MS
    now, aimed = T0, []
    for _ in range(20):
        now = clock.aim(now, interval, offset)
        aimed.append((now - T0) % clock.period_ns)
    free = [(k * interval) % clock.period_ns for k in range(20)]
    assert set(aimed) == {offset}
    assert max(free) - min(free) > 15 * MS
