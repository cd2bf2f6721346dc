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

"""`mcis bench scene`: its settings and the interleaved before/after of one setting."""

import json
import math

from mcis_ros.cli.main import main
import pytest


def test_versus_times_both_sides_in_one_run(capsys):
    argv = ['bench', 'scene', '--characters', '4', '--clips', '1', '--repeats', '2',
            '--steps', '2', '--spacing', 'quadratic', '--set', 'guidance.smooth_iterations=2',
            '--versus', 'guidance.collision_scale=0', '--json']
    assert main(argv) == 0
    out = capsys.readouterr().out
    doc = json.loads(out[out.index('{\n'):])
    assert doc['settings'] == {'guidance.smooth_iterations': 2}
    assert 'matmul_gflop_per_s_2threads' in doc['machine']
    (row,) = doc['rows']
    for side in ('base', 'versus'):
        assert row[side]['characters'] == 4 and row[side]['steps'] == 2
        assert row[side]['repeats'] == 2 and row[side]['ms_per_clip'] > 0
    assert row['versus']['settings'] == {'guidance.collision_scale': 0.0}
    assert math.isfinite(row['versus_over_base']) and row['versus_over_base'] > 0


def test_bad_settings_are_refused_before_anything_runs(capsys):
    for bad, said in (('guidance.nothing=1', 'expected KEY=VALUE'),
                      ('guidance.collision_scale=x', 'expected float')):
        with pytest.raises(SystemExit) as exc:
            main(['bench', 'scene', '--characters', '4', '--versus', bad])
        assert exc.value.code == 2
        assert said in capsys.readouterr().err, bad
