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

"""The benches' CPU hog: its busy processes run while the block does, and end with it."""

import sys

from mcis_ros.bench.hog import cpu_hog, main, MAX_PROCESSES
import psutil
import pytest


def _spinners():
    return [p for p in psutil.Process().children()
            if 'while True' in ' '.join(p.cmdline())]


def test_the_hog_runs_its_processes_inside_the_block_only():
    assert not _spinners()
    with cpu_hog(2) as rate:
        inside = _spinners()
        assert len(inside) == 2 and all(p.is_running() for p in inside)
        assert rate > 0
    assert not _spinners()
    for p in inside:
        assert not p.is_running() or p.status() == psutil.STATUS_ZOMBIE


def test_no_hog_and_bad_sizes():
    with cpu_hog(0) as rate:
        assert rate is None and not _spinners()
    for bad in (-1, MAX_PROCESSES + 1):
        with pytest.raises(ValueError, match='0 to 16'):
            with cpu_hog(bad):
                pass


def test_the_command_runs_beside_the_hog_and_gives_its_exit_status(capsys):
    check = ('import psutil, sys; p = psutil.Process().parent(); '
             'n = sum("while " + "True" in " ".join(c.cmdline()) for c in p.children()); '
             'sys.exit(10 + n)')
    assert main(['2', sys.executable, '-c', check]) == 12  # its status; both spinners ran
    assert 'GFLOP/s' in capsys.readouterr().err
    assert not _spinners()
    assert main(['0', sys.executable, '-c', check]) == 10
    for bad in ([], ['2'], ['x', 'true'], [str(MAX_PROCESSES + 1), 'true']):
        assert main(bad) == 2, bad
    assert main(['0', '/nonexistent/command']) == 127
