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
Where a subscriber waits for a core: the kernel's scheduler trace of a live run, summarised.

``mcis bench live --sched-trace S`` records ``perf sched record -a`` for S seconds of the
measured window and hands the text of ``perf sched timehist`` to :func:`summarize`: for every
thread of the latency probe, each time it became runnable and how long it then waited for a
CPU (the scheduling delay); for the waits longer than a threshold, what ran on the CPUs
meanwhile, as shares of that waiting time per process (named by node where the pid is one of
the graph's) and the share during which a CPU was idle. A share near 1 for one process says
that the probe waited while that process held a core; an idle share says that a core was
free and the kernel did not move the waiting thread there.

Needs ``perf`` and the right to record scheduler tracepoints (root, or
``kernel.perf_event_paranoid`` <= -1); :func:`record` says which is missing.
"""

import bisect
import re
import shutil
import subprocess
from typing import Dict, List, NamedTuple, Optional, Tuple

import numpy as np

IDLE = '<idle>'

# time  [cpu]  comm[tid/pid] or comm[pid] or <idle>  wait  sch-delay  run  (ms)
_ROW = re.compile(r'^\s*(\d+\.\d+)\s+\[(\d+)\]\s+(<idle>|.*?\[(\d+)(?:/(\d+))?\])'
                  r'\s+(\d+\.\d+)\s+(\d+\.\d+)\s+(\d+\.\d+)\s*$')


class Slice(NamedTuple):
    """One stretch of a thread on a CPU, as ``perf sched timehist`` prints it."""

    start_s: float
    end_s: float
    cpu: int
    comm: str
    tid: int      # 0 for idle
    pid: int      # 0 for idle
    delay_ms: float  # the scheduling delay before this stretch (runnable, not running)


def parse_timehist(text: str) -> List[Slice]:
    """Return the rows of ``perf sched timehist`` output (headers and other lines skipped)."""
    out = []
    for line in text.splitlines():
        m = _ROW.match(line)
        if not m:
            continue
        end, cpu, task, tid, pid, _wait, delay, run = m.groups()
        end_s, run_s = float(end), float(run) / 1e3
        if task == IDLE:
            comm, tid_i, pid_i = IDLE, 0, 0
        else:
            comm = task[:task.rindex('[')]
            tid_i = int(tid)
            pid_i = int(pid) if pid is not None else tid_i
        out.append(Slice(end_s - run_s, end_s, int(cpu), comm, tid_i, pid_i, float(delay)))
    return out


def summarize(slices: List[Slice], probe_pid: int, names: Dict[int, str],
              threshold_ms: float = 1.0) -> Dict[str, object]:
    """
    Return the probe's scheduling delays and, for those above ``threshold_ms``, who ran.

    ``names`` maps pids to what they are (node names); other processes are named by their
    command. Shares are fractions of the summed long-wait time; they can add up to more than
    1, as there is more than one CPU.
    """
    mine = [s for s in slices if s.pid == probe_pid]
    delays = np.array([s.delay_ms for s in mine], dtype=float)
    waits = [(s.start_s - s.delay_ms / 1e3, s.start_s, s.tid) for s in mine
             if s.delay_ms > threshold_ms]
    ordered = sorted(slices, key=lambda s: s.end_s)
    ends = [s.end_s for s in ordered]
    longest = max((s.end_s - s.start_s for s in ordered), default=0.0)
    held: Dict[str, float] = {}
    total = 0.0
    for w0, w1, tid in waits:
        total += w1 - w0
        lo = bisect.bisect_left(ends, w0)
        hi = bisect.bisect_right(ends, w1 + longest)
        for s in ordered[lo:hi]:
            overlap = min(s.end_s, w1) - max(s.start_s, w0)
            if overlap <= 0 or (s.tid == tid and s.comm != IDLE):
                continue
            if s.comm == IDLE:
                who = 'cpu idle'
            elif s.pid == probe_pid:
                who = 'probe (its other threads)'
            else:
                who = names.get(s.pid, s.comm)
            held[who] = held.get(who, 0.0) + overlap

    def pct(q):
        return round(float(np.percentile(delays, q)), 3) if len(delays) else None

    shares = {k: round(v / total, 3) for k, v in
              sorted(held.items(), key=lambda kv: -kv[1])} if total > 0 else {}
    return {
        'wakeups': int(len(delays)),
        'delay_ms_p50': pct(50), 'delay_ms_p99': pct(99),
        'delay_ms_max': round(float(delays.max()), 3) if len(delays) else None,
        'threshold_ms': threshold_ms,
        'long_waits': len(waits),
        'long_wait_ms': round(total * 1e3, 1),
        'share_of_long_waits': shares,
    }


def perf_missing() -> Optional[str]:
    """Return why ``perf sched record`` cannot run here, or None."""
    if shutil.which('perf') is None:
        return 'perf is not installed (linux-perf / linux-tools)'
    return None


def record(seconds: float, out_path: str) -> Tuple[Optional[subprocess.Popen], Optional[str]]:
    """Start ``perf sched record -a`` for ``seconds``; return (process, None) or (None, why)."""
    why = perf_missing()
    if why:
        return None, why
    try:
        proc = subprocess.Popen(['perf', 'sched', 'record', '-a', '-o', out_path, '--',
                                 'sleep', f'{seconds:g}'],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    except OSError as exc:
        return None, f'perf sched record: {exc}'
    return proc, None


def finish(proc: subprocess.Popen, data_path: str, timeout_s: float) -> Tuple[str, str]:
    """Wait for a :func:`record`; return (timehist text, '') or ('', why it failed)."""
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return '', 'perf sched record did not finish'
    if proc.returncode != 0:
        lines = (err or b'').decode(errors='replace').strip().splitlines()
        reason = lines[-1] if lines else f'exit status {proc.returncode}'
        return '', (f'perf sched record failed ({reason}); it needs root or '
                    'kernel.perf_event_paranoid <= -1')
    done = subprocess.run(['perf', 'sched', 'timehist', '-i', data_path],
                          capture_output=True, timeout=timeout_s)
    if done.returncode != 0:
        return '', f'perf sched timehist: exit status {done.returncode}'
    return done.stdout.decode(errors='replace'), ''
