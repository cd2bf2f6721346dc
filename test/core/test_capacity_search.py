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

"""The capacity search of `mcis bench capacity` against graphs of known capacity."""

from mcis_ros.bench import BenchError
from mcis_ros.bench.capacity import find_capacity, holds
from mcis_ros.cli.main import main
import pytest


def _graph(capacity: int):
    """Return a measure that keeps real time up to ``capacity`` characters, and its sizes."""
    ran = []

    def measure(n):
        ran.append(n)
        return {'realtime_factor': 1.0 if n <= capacity else 0.9,
                'underruns': 0 if n <= capacity else 12}
    return measure, ran


@pytest.mark.parametrize('capacity', [4, 5, 37, 64, 100, 255])
def test_the_search_finds_the_capacity_within_the_resolution(capacity):
    measure, ran = _graph(capacity)
    out = find_capacity(measure, lowest=4, highest=512, resolution=0.1)
    found = out['capacity_characters']
    assert found <= capacity < out['first_failing']
    assert capacity - found <= max(1, int(0.1 * found)), out
    assert [r['characters'] for r in out['runs']] == ran and len(ran) <= 12
    assert not out['bounded']


def test_below_the_first_size_and_above_the_last():
    measure, _ = _graph(2)
    assert find_capacity(measure, lowest=4)['capacity_characters'] == 0
    measure, ran = _graph(10_000)
    out = find_capacity(measure, lowest=4, highest=100)
    assert out['capacity_characters'] == 100 and out['bounded'] and ran[-1] == 100


def test_a_size_holds_only_in_real_time_and_without_underruns():
    assert holds({'realtime_factor': 1.0, 'underruns': 0})
    assert not holds({'realtime_factor': 1.02, 'underruns': 1})
    assert not holds({'realtime_factor': 0.99, 'underruns': 0})
    with pytest.raises(BenchError):
        find_capacity(_graph(8)[0], lowest=8, highest=4)


def test_bad_flags_are_refused_before_anything_runs(capsys):
    assert main(['bench', 'capacity', '--duration', '10', '--warmup', '10']) == 2
    assert '--warmup 10 leaves nothing' in capsys.readouterr().err
    assert main(['bench', 'capacity', '--min', '64', '--max', '8']) == 2
    assert '--min 64 is above --max 8' in capsys.readouterr().err
    for bad in (['--resolution', '0'], ['--resolution', '1.5'], ['--min', '0']):
        with pytest.raises(SystemExit):
            main(['bench', 'capacity', *bad])
