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

As a command, ``python -m mcis_ros.bench.hog N COMMAND...`` runs COMMAND beside N such
processes and exits with its exit status (``make test-hog``: the test suite beside two, so
that no test depends on having the cores to itself; issue 15, item 5).
"""

from contextlib import contextmanager
import subprocess
import sys
import time
from typing import Iterator, List, Optional, Sequence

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


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run a command beside a CPU hog (see the module docstring); return its exit status."""
    args: List[str] = list(sys.argv[1:] if argv is None else argv)
    usage = 'usage: python -m mcis_ros.bench.hog N COMMAND [ARG ...]'
    if len(args) < 2 or not args[0].isdigit():
        print(f'{usage}\n  N: busy processes, 0 to {MAX_PROCESSES}', file=sys.stderr)
        return 2
    processes = int(args[0])
    if processes > MAX_PROCESSES:
        print(f'{usage}\n  N = {processes}: 0 to {MAX_PROCESSES}', file=sys.stderr)
        return 2
    with cpu_hog(processes) as rate:
        beside = f'{rate:.1f}' if rate is not None else 'not measured (no hog)'
        print(f'hog: {processes} busy processes; 2-thread fp32 matmul beside them: {beside} '
              'GFLOP/s', file=sys.stderr, flush=True)
        try:
            return subprocess.call(args[1:])
        except OSError as exc:
            print(f'hog: cannot run {args[1]!r}: {exc}', file=sys.stderr)
            return 127


if __name__ == '__main__':
    sys.exit(main())
