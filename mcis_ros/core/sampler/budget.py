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
The live step budget: how many DDIM steps the next clip gets, and when joins are refused.

Kept apart from ``clips.py`` (which needs torch) so that the synthesis node, which only
decides, never imports the model's libraries: its own start, and its restart after a crash,
take about a second less.
"""

from typing import Optional, Sequence


def capacity_refusal(real: int, capacity: int, steps: int, fewest: int,
                     recent_ms: Sequence[float], clip_ms: float) -> Optional[str]:
    """
    Return why a join is refused at capacity, or None while one more character fits.

    At capacity: ``capacity`` > 0 and ``real`` characters reach it; or (``capacity`` 0) the
    steps are down to ``fewest`` and each of the last three clips took longer than a clip's
    duration ``clip_ms``: generation falls behind the stream, and one more would make it worse.
    """
    if capacity > 0:
        return (f'at capacity: {real} characters (capacity_characters {capacity})'
                if real >= capacity else None)
    last = list(recent_ms)[-3:]
    if steps <= fewest and len(last) == 3 and min(last) > clip_ms:
        return (f'at capacity: {real} characters (the last clips took {min(last):.0f}-'
                f'{max(last):.0f} ms of their {clip_ms:.0f} ms at {steps} DDIM steps)')
    return None


def adapt_steps(steps: int, last_ms: float, budget_ms: float, fewest: int, most: int) -> int:
    """
    Return the DDIM steps of the next clip from the time the last one took.

    One step fewer while the last clip took longer than ``budget_ms``; one step more when
    the last clip's per-step time says one more step would still take under 60 % of the
    budget; always within ``[min(fewest, most), most]``.
    """
    fewest = min(fewest, most)
    if last_ms > budget_ms and steps > fewest:
        steps -= 1
    elif last_ms * (steps + 1) / max(steps, 1) < 0.6 * budget_ms and steps < most:
        steps += 1
    return max(fewest, min(most, steps))
