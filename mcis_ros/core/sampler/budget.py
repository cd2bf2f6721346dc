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
The live step budget: the DDIM steps and the model of the next clip; when joins are refused.

Kept apart from ``clips.py`` (which needs torch) so that the synthesis node, which only
decides, never imports the model's libraries: its own start, and its restart after a crash,
take about a second less.
"""

from typing import NamedTuple, Optional, Sequence, Tuple


class Rung(NamedTuple):
    """One setting of the live clips: DDIM steps, and whether the fast model runs them."""

    steps: int
    fast: bool = False

    def describe(self) -> str:
        """Return e.g. '4 DDIM steps' or '1 DDIM step of the fast model'."""
        return (f'{self.steps} DDIM step{"s" if self.steps != 1 else ""}'
                + (' of the fast model' if self.fast else ''))


def ladder(most: int, fewest: int, fast_steps: Optional[int] = None) -> Tuple[Rung, ...]:
    """
    Return the live clip settings from the most work to the least.

    The scene's model at ``most`` down to ``min(fewest, most)`` DDIM steps, then the fast
    model (a distilled student) at its ``fast_steps`` where there is one and it needs fewer
    network calls than the last of those.
    """
    fewest = min(fewest, most)
    rungs = tuple(Rung(s) for s in range(most, fewest - 1, -1))
    if fast_steps is not None and fast_steps < fewest:
        rungs += (Rung(int(fast_steps), True),)
    return rungs


def rung_index(rungs: Sequence[Rung], now: Rung) -> int:
    """Return the index in ``rungs`` of the setting ``now`` (the nearest one if absent)."""
    if now in rungs:
        return list(rungs).index(now)
    if now.fast:
        return len(rungs) - 1
    own = [i for i, r in enumerate(rungs) if not r.fast]
    return min(own, key=lambda i: abs(rungs[i].steps - now.steps))


def adapt_rung(rungs: Sequence[Rung], now: Rung, last_ms: float, budget_ms: float) -> Rung:
    """
    Return the setting of the next clip from the time the last one (at ``now``) took.

    One rung down while the last clip took longer than ``budget_ms``; one rung up when the
    last clip's time per network call says the rung above would still take under 60 % of the
    budget (the fast model has the model's architecture: a call costs the same).
    """
    i = rung_index(rungs, now)
    if last_ms > budget_ms and i < len(rungs) - 1:
        return rungs[i + 1]
    if i > 0 and last_ms * rungs[i - 1].steps / max(rungs[i].steps, 1) < 0.6 * budget_ms:
        return rungs[i - 1]
    return rungs[i]


def capacity_refusal(real: int, capacity: int, floor: Optional[Rung],
                     recent_ms: Sequence[float], clip_ms: float) -> Optional[str]:
    """
    Return why a join is refused at capacity, or None while one more character fits.

    At capacity: ``capacity`` > 0 and ``real`` characters reach it; or (``capacity`` 0) the
    clips are at the ladder's last rung ``floor`` (None: above it) and each of the last three
    took longer than a clip's duration ``clip_ms``: generation falls behind the stream, and
    one more would make it worse.
    """
    if capacity > 0:
        return (f'at capacity: {real} characters (capacity_characters {capacity})'
                if real >= capacity else None)
    last = list(recent_ms)[-3:]
    if floor is not None and len(last) == 3 and min(last) > clip_ms:
        return (f'at capacity: {real} characters (the last clips took {min(last):.0f}-'
                f'{max(last):.0f} ms of their {clip_ms:.0f} ms at {floor.describe()})')
    return None
