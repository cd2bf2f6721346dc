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


def test_model_option_times_that_model_at_its_own_steps(tmp_path, capsys):
    from mcis_ros.core import paths
    from mcis_ros.core.config import DiffusionConfig, ModelConfig
    from mcis_ros.core.model.checkpoint import load_bundle, ModelBundle, save_bundle
    from mcis_ros.core.model.denoiser import InterDenoiser
    shipped = load_bundle(paths.find(paths.DEFAULT_MODEL))
    cfg = ModelConfig(latent_dim=16, num_layers=1, num_heads=2, ff_dim=32)
    stem = save_bundle(ModelBundle(InterDenoiser(cfg), cfg, DiffusionConfig(sample_steps=3),
                                   shipped.clip_cfg, shipped.normalizer), tmp_path / 'tiny')
    argv = ['bench', 'scene', '--characters', '4', '--clips', '1', '--repeats', '1',
            '--sequential-max', '1', '--json']
    assert main(argv + ['--model', str(stem)]) == 0
    out = capsys.readouterr().out
    doc = json.loads(out[out.index('{\n'):])
    assert doc['model'] == str(stem)
    (row,) = doc['rows']
    assert (row['steps'], row['spacing']) == (3, 'trailing')  # the tiny model's own
    assert main(argv + ['--model', str(tmp_path / 'missing')]) == 2
    err = capsys.readouterr().err
    assert 'missing.json: cannot read model config' in err and err.count('\n') == 1


def _quality(capsys, *extra):
    argv = ['bench', 'quality', '--characters', '4', '--clips', '2', '--seeds', '1',
            '--threads', '1', '--json', *extra]
    assert main(argv) == 0
    out = capsys.readouterr().out
    return json.loads(out[out.index('{\n'):])


def test_quality_of_the_fast_model_against_the_full_step_reference(capsys):
    from mcis_ros.core import paths
    fast = str(paths.find(paths.DEFAULT_FAST_MODEL))
    doc = _quality(capsys, '--model', fast, '--steps', '2', '--reference')
    assert (doc['model'], doc['steps'], doc['generation']) == (fast, 2, 'batched')
    assert 0.0 < doc['deep_threshold_m'] < 0.2  # the data's partner p95 capsule depth
    q, ref = doc['quality'], doc['reference']
    for key in ('ts', 'hd', 'penetration_rate', 'partner_deep_share', 'nonpartner_deep_share',
                'partner_close_share'):
        assert q[key] is not None and ref[key] is not None, key
        if ref[key]:
            assert doc['difference'][key] == pytest.approx((q[key] - ref[key]) / ref[key],
                                                           abs=1e-4), key
    assert q['hd'] > 0 and q['ts'] > 0 and q['ts_std'] == 0.0  # one seed
    # the student and the reference make different clips; the same seed the same clips
    assert q['ts'] != ref['ts']
    again = _quality(capsys, '--model', fast, '--steps', '2')
    assert again['quality'] == q and 'reference' not in again


def test_quality_names_a_model_that_does_not_load(capsys, tmp_path):
    assert main(['bench', 'quality', '--characters', '4', '--model',
                 str(tmp_path / 'missing')]) == 2
    assert 'missing' in capsys.readouterr().err
