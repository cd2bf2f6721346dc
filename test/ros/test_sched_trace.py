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

"""The scheduler trace of `mcis bench live --sched-trace`: who ran while the probe waited."""

import subprocess

from mcis_ros.cli.main import main
from mcis_ros.ros import sched_trace
import pytest

# perf sched timehist output: the probe (pid 100; threads 100 and 101) waits 2 ms on CPU 1
# while generation (pid 200) runs on CPU 0 and the visualizer (300) on CPU 1; then 1.5 ms
# while CPU 0 is idle and CPU 1 runs the visualizer; a 0.2 ms wait is below the threshold.
TIMEHIST = """\
           time    cpu  task name                       wait time  sch delay   run time
                        [tid/pid]                          (msec)     (msec)     (msec)
--------------- ------  ------------------------------  ---------  ---------  ---------
       10.010000 [0000]  python[200]                        0.000      0.000     10.000
       10.010000 [0001]  python[300]                        0.000      0.000     10.000
       10.010500 [0001]  python[100]                       30.000      2.000      0.500
       10.020000 [0000]  <idle>                             0.000      0.000      9.500
       10.020000 [0001]  python[300]                        0.000      0.000      9.500
       10.020300 [0001]  dds.shm.7413[101/100]             20.000      1.500      0.300
       10.020400 [0000]  kworker/u8:0-ev[55]                0.000      0.200      0.100
"""


def test_timehist_rows_are_parsed_with_threads_and_idle():
    rows = sched_trace.parse_timehist(TIMEHIST)
    assert len(rows) == 7  # the three header lines are skipped
    probe = [r for r in rows if r.pid == 100]
    assert [(r.comm, r.tid, r.delay_ms) for r in probe] == [('python', 100, 2.0),
                                                            ('dds.shm.7413', 101, 1.5)]
    assert probe[0].start_s == pytest.approx(10.010)  # 10.0105 minus 0.5 ms run
    idle = [r for r in rows if r.comm == sched_trace.IDLE]
    assert len(idle) == 1 and idle[0].cpu == 0 and idle[0].pid == 0
    assert rows[-1].comm == 'kworker/u8:0-ev' and rows[-1].pid == 55


def test_summary_says_who_held_the_cpus_while_the_probe_waited():
    rows = sched_trace.parse_timehist(TIMEHIST)
    s = sched_trace.summarize(rows, 100, {200: 'synthesis/generation', 300: 'visualizer'})
    assert s['wakeups'] == 2
    assert s['long_waits'] == 2
    assert s['long_wait_ms'] == pytest.approx(3.5)
    assert s['delay_ms_max'] == pytest.approx(2.0)
    shares = s['share_of_long_waits']
    # wait 1 (10.008-10.010): generation 2 ms, visualizer 2 ms; wait 2 (10.0185-10.020):
    # CPU 0 idle 1.5 ms, the visualizer 1.5 ms; of 3.5 ms waited in all
    assert shares['synthesis/generation'] == pytest.approx(2.0 / 3.5, abs=1e-3)
    assert shares['visualizer'] == pytest.approx(3.5 / 3.5, abs=1e-3)
    assert shares['cpu idle'] == pytest.approx(1.5 / 3.5, abs=1e-3)
    assert 'kworker/u8:0-ev' not in shares  # ran after both waits
    # a higher threshold leaves only the first wait
    s2 = sched_trace.summarize(rows, 100, {}, threshold_ms=1.8)
    assert s2['long_waits'] == 1 and set(s2['share_of_long_waits']) == {'python'}


def test_summary_of_a_trace_without_the_probe_is_empty_not_zero():
    s = sched_trace.summarize(sched_trace.parse_timehist(TIMEHIST), 999, {})
    assert s['wakeups'] == 0 and s['delay_ms_p99'] is None and s['share_of_long_waits'] == {}


def test_bench_live_refuses_a_trace_longer_than_the_measured_window(capsys):
    rc = main(['bench', 'live', '--characters', '4', '--duration', '5', '--warmup', '2',
               '--sched-trace', '9'])
    assert rc == 2
    assert '--sched-trace 9: longer than the measured window (3 s' in capsys.readouterr().err


def test_bench_live_refuses_a_trace_without_perf(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv('PATH', str(tmp_path))  # a PATH on which there is no perf
    rc = main(['bench', 'live', '--characters', '4', '--duration', '5', '--warmup', '2',
               '--sched-trace', '2'])
    assert rc == 2
    assert 'perf is not installed' in capsys.readouterr().err


def _perf_can_record(tmp_path) -> bool:
    if sched_trace.perf_missing():
        return False
    done = subprocess.run(['perf', 'sched', 'record', '-a', '-o', str(tmp_path / 'x.data'),
                           '--', 'true'], capture_output=True)
    return done.returncode == 0


def test_a_real_trace_finds_a_busy_process(tmp_path):
    """Record the real scheduler while a child spins; the summary sees the child run."""
    if not _perf_can_record(tmp_path):
        pytest.skip('perf sched record is not available or not permitted here')
    data = str(tmp_path / 'sched.data')
    spin = subprocess.Popen(['python3', '-c', 'import time\nt = time.time()\n'
                             'while time.time() - t < 4: pass'])
    try:
        proc, why = sched_trace.record(2, data)
        assert why is None
        text, err = sched_trace.finish(proc, data, 60.0)
    finally:
        spin.kill()
        spin.wait()
    assert err == ''
    rows = sched_trace.parse_timehist(text)
    ran = sum(r.end_s - r.start_s for r in rows if r.pid == spin.pid)
    assert ran > 0.5  # the spinning child held a CPU for most of the 2 s
    s = sched_trace.summarize(rows, spin.pid, {})
    assert s['wakeups'] >= 1 and s['delay_ms_p99'] is not None
