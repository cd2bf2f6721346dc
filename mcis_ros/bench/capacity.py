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
``mcis bench capacity``: the most characters the live graph holds, and per GFLOP/s.

The figure travels between machines: hosts differ by 3x in speed, and with them the number of
characters the graph keeps in real time, so the capacity comes with the host's 2-thread fp32
1024 x 1024 matmul rate measured in the same run and their ratio, ``characters_per_gflops``.
A size holds when its live run (``mcis bench live``) keeps real time (realtime factor >= 1.0)
with no underrun in the measured window. The search doubles N from ``lowest`` until a size
fails (or ``highest``), then bisects between the last size that held and the first that did
not, down to ``resolution`` (a fraction of N): a handful of runs, each of its own graph.
"""

from typing import Callable, Dict, List, Optional

from mcis_ros.bench import BenchError

Record = Dict[str, object]


def holds(record: Record) -> bool:
    """Return whether a live run kept real time: realtime factor >= 1.0 and no underruns."""
    return float(record['realtime_factor']) >= 1.0 and int(record['underruns']) == 0


def find_capacity(measure: Callable[[int], Record], lowest: int = 4, highest: int = 512,
                  resolution: float = 0.1) -> Dict[str, object]:
    """
    Return the largest N with ``holds(measure(N))``, searched as the module says.

    ``capacity_characters`` is 0 when even ``lowest`` fails; ``bounded`` says that ``highest``
    held (the capacity is at least that). Every run's N, realtime factor and underruns are in
    ``runs``, in the order they ran.
    """
    if not 1 <= lowest <= highest:
        raise BenchError(f'need 1 <= lowest <= highest, got {lowest} and {highest}')
    if not 0.0 < resolution < 1.0:
        raise BenchError(f'resolution must be in (0, 1), got {resolution}')
    runs: List[Record] = []

    def ok(n: int) -> bool:
        record = measure(n)
        runs.append({'characters': n, 'realtime_factor': record['realtime_factor'],
                     'underruns': record['underruns'], 'holds': holds(record),
                     # how the node kept up: its DDIM steps and the fast model's clips
                     **{k: record[k] for k in ('steps_median', 'fast_clips', 'clips')
                        if k in record}})
        return runs[-1]['holds']

    good, bad, n = 0, None, lowest
    while True:
        if ok(n):
            good = n
            if n >= highest:
                break
            n = min(2 * n, highest)
        else:
            bad = n
            break
    while bad is not None and good and bad - good > max(1, int(resolution * good)):
        mid = (good + bad) // 2
        if ok(mid):
            good = mid
        else:
            bad = mid
    return {'capacity_characters': good, 'bounded': bad is None, 'first_failing': bad,
            'runs': runs}


def capacity_bench(duration_s: int = 60, warmup_s: int = 10, lowest: int = 4,
                   highest: int = 512, resolution: float = 0.1,
                   params: Optional[List[str]] = None) -> Dict[str, object]:
    """Run the search on the real graph; return the ``mcis bench capacity`` record."""
    from mcis_ros.bench.live import live_bench
    from mcis_ros.bench.timing import machine
    host = machine()  # with the host's speed, on the idle machine before the runs
    gflops = host['matmul_gflop_per_s_2threads']
    found = find_capacity(lambda n: live_bench(n, duration_s, warmup_s, params=params),
                          lowest, highest, resolution)
    return dict(found, matmul_gflop_per_s_2threads=gflops,
                characters_per_gflops=round(found['capacity_characters'] / gflops, 3),
                duration_s=duration_s, warmup_s=warmup_s, resolution=resolution,
                params=list(params or []), machine=host)
