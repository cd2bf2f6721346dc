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
The frame grid of the live stream: when each frame is due, and which parts of a frame are quiet.

Frame k is due at ``t0_ns + round(k * period_ns)`` on the wall clock. Around each due frame
the grid is *closed* to bulk traffic (the per-clip trajectory bursts) from ``lead_ns`` before
it (``TRAJECTORY_LEAD_MS``) to ``quiet_ns`` after it (``trajectory_quiet_ms``), so that the
frame's subscribers get the cores; the generation process is stopped for ``yield_ns``
(``generation_yield_ms``) from each due frame. The stream process owns the one clock of the
graph (an underrun moves it on by a frame, :meth:`FrameClock.delayed`); the visualizer aims
its marker updates with a clock read from the trajectory stamps.
"""

from dataclasses import dataclass, replace
import math
from typing import Tuple

from mcis_ros.core.config import TRAJECTORY_LEAD_MS


@dataclass(frozen=True)
class FrameClock:
    """Due times of a frame grid and its quiet and yield windows (all times in ns)."""

    t0_ns: int                                # frame 0's due time
    period_ns: float                          # 1e9 / fps
    quiet_ns: float = 0.0                     # closed this long after each due frame (0: open)
    yield_ns: float = 0.0                     # generation stopped this long from each one
    lead_ns: float = TRAJECTORY_LEAD_MS * 1e6  # closed this long before each (with quiet_ns)

    @classmethod
    def at_fps(cls, t0_ns: int, fps: float, quiet_ms: float = 0.0,
               yield_ms: float = 0.0) -> 'FrameClock':
        """Return the clock of frames at ``fps`` from ``t0_ns`` (windows in ms)."""
        return cls(int(t0_ns), 1e9 / fps, quiet_ms * 1e6, float(int(yield_ms * 1e6)))

    def with_windows(self, quiet_ms: float, yield_ms: float) -> 'FrameClock':
        """Return the same grid with other quiet and yield windows (ms)."""
        return replace(self, quiet_ns=quiet_ms * 1e6, yield_ns=float(int(yield_ms * 1e6)))

    def delayed(self, frames: int = 1) -> 'FrameClock':
        """Return the grid moved on by ``frames`` whole (rounded) periods: a stream that waits."""
        return replace(self, t0_ns=self.t0_ns + frames * int(round(self.period_ns)))

    def due_ns(self, frame: int) -> int:
        """Return the wall time at which ``frame`` is due."""
        return self.t0_ns + int(round(frame * self.period_ns))

    def next_on_grid(self, t_ns: int, phase_ns: float = 0.0) -> int:
        """Return the first instant >= ``t_ns`` that lies ``phase_ns`` after a due frame."""
        k = -((self.t0_ns + phase_ns - t_ns) // self.period_ns)   # ceil((t - t0 - phase) / T)
        return self.t0_ns + int(math.ceil(k * self.period_ns + phase_ns))

    def aim(self, now_ns: int, interval_ns: int, offset_ns: float, not_before_ns: int = 0) -> int:
        """
        Return the instant ``offset_ns`` after a due frame nearest to one interval from now.

        A periodic task (the visualizer's marker timer) that calls this at each run keeps its
        runs that far after a due frame; never before ``not_before_ns``.
        """
        earliest = max(now_ns + interval_ns - int(self.period_ns) // 2, not_before_ns)
        return self.next_on_grid(earliest, offset_ns)

    def quiet_window(self, frame: int) -> Tuple[int, int]:
        """Return [start, end) of the closed part around ``frame`` (empty without quiet_ns)."""
        due = self.due_ns(frame)
        if self.quiet_ns <= 0:
            return due, due
        return due - int(math.ceil(self.lead_ns)), due + int(math.ceil(self.quiet_ns))

    def yield_window(self, frame: int) -> Tuple[int, int]:
        """Return [start, end) of the generation process's stop at ``frame``."""
        due = self.due_ns(frame)
        return due, due + int(self.yield_ns)

    def time_to_open(self, now_ns: int) -> int:
        """
        Return how long (ns) to wait until the grid is open to bulk traffic again.

        0 when it is open now, or with no quiet time.
        """
        if self.quiet_ns <= 0:
            return 0
        phase = (now_ns - self.t0_ns) % self.period_ns   # since the last due frame
        if self.quiet_ns <= phase <= self.period_ns - self.lead_ns:
            return 0
        return self.next_on_grid(now_ns, self.quiet_ns) - now_ns

    def is_open(self, now_ns: int) -> bool:
        """Return whether bulk traffic may go now."""
        return self.time_to_open(now_ns) == 0
