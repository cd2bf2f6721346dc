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
A CPU hog beside a bench (``--cpu-hog N``): N busy processes at normal priority.

What a graph meets on a shared or slower machine, made on this one: each process spins in
Python without end, so the graph's processes get the cores' time only in turn with them. The
2-thread matmul is measured beside the hog once it runs (what the machine then gives a
2-thread job: the figure to read the bench's timings against) and the hog ends with the
block, killed.
"""

from contextlib import contextmanager
import subprocess
import sys
import time
from typing import Iterator, Optional

MAX_PROCESSES = 16
_SPIN = 'while True:\n    pass\n'


@contextmanager
def cpu_hog(processes: int) -> Iterator[Optional[float]]:
    """Run ``processes`` busy processes while the block runs; yield the matmul beside them."""
    if not 0 <= processes <= MAX_PROCESSES:
        raise ValueError(f'cpu hog of {processes} processes: 0 to {MAX_PROCESSES}')
    if not processes:
        yield None
        return
    procs = [subprocess.Popen([sys.executable, '-c', _SPIN], stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for _ in range(processes)]
    try:
        time.sleep(0.5)
        from mcis_ros.bench.timing import machine
        yield machine()['matmul_gflop_per_s_2threads']
    finally:
        for proc in procs:
            proc.kill()
        for proc in procs:
            proc.wait()
