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


"""`mcis generate` end to end: a scene file that `mcis eval scene` reads, and bad flags."""

import json

from mcis_ros.cli.main import main
import pytest


def _generate(tmp_path, *argv) -> int:
    return main(['generate', '--characters', '4', '--clips', '3', '--steps', '2', '--seed', '1',
                 '--out', str(tmp_path / 'scene.npz'), *argv])


def test_regroup_rate_reaches_the_scene_and_its_metrics(tmp_path, capsys):
    rates = {}
    for rate in ('0', '1'):
        assert _generate(tmp_path, '--policy', 'random', '--regroup-rate', rate) == 0
        capsys.readouterr()
        assert main(['eval', 'scene', str(tmp_path / 'scene.npz'), '--json']) == 0
        doc = json.loads(capsys.readouterr().out)
        rates[rate] = doc['regroup_rate']
        # body contact: partners and non-partners, against the test takes' reference
        ref = doc['data']
        assert ref['takes'] == ['60_04+61_04', '60_13+61_13'] and ref['frames'] == 1777
        assert ref['partner_capsule_depth_p95_m'] == pytest.approx(0.04162, abs=1e-5)
        assert ref['partner_distance_mean_m'] == pytest.approx(0.6528, abs=1e-4)
        for key in ('partner_capsule_depth_mean_m', 'partner_deep_share',
                    'partner_distance_p5_m', 'nonpartner_contact_share'):
            assert 0.0 <= doc[key] < 2.0, key
    # four real characters, one cluster: at rate 1 every partner changes at every boundary
    assert rates == {'0': 0.0, '1': 1.0}, rates


def test_bad_regroup_rates_are_refused_with_the_reason(tmp_path, capsys):
    for bad in ('1.5', '-0.1', 'x', 'nan'):
        with pytest.raises(SystemExit) as exc:
            _generate(tmp_path, '--regroup-rate', bad)
        assert exc.value.code == 2
        assert '--regroup-rate' in capsys.readouterr().err
    assert _generate(tmp_path, '--policy', 'keep', '--regroup-rate', '0.5') == 2
    assert '--regroup-rate is for --policy random, not keep' in capsys.readouterr().err
    assert not (tmp_path / 'scene.npz').exists()


def test_scene_settings_reach_the_scene_and_bad_ones_are_refused(tmp_path, capsys):
    from mcis_ros.core.motion.sequence import MotionSequence
    positions = {}
    for scale in ('0', '0.3'):
        assert _generate(tmp_path, '--set', f'guidance.collision_scale={scale}',
                         '--set', 'cluster_spacing_m=5') == 0
        seq = MotionSequence.load(tmp_path / 'scene.npz')
        assert seq.meta['settings'] == {'guidance.collision_scale': float(scale),
                                        'cluster_spacing_m': 5.0}
        positions[scale] = seq.positions
    assert positions['0'].shape == positions['0.3'].shape
    assert not (positions['0'] == positions['0.3']).all()  # the setting changed the motion
    capsys.readouterr()
    for bad, said in (('guidance.colision_scale=1', 'expected KEY=VALUE'),
                      ('collision_scale=1', 'guidance.collision_scale'),
                      ('guidance.collision_scale=abc', 'expected float'),
                      ('guidance.collision_stride=1.5', 'expected int')):
        with pytest.raises(SystemExit) as exc:
            _generate(tmp_path, '--set', bad)
        assert exc.value.code == 2
        assert said in capsys.readouterr().err, bad
    (tmp_path / 'scene.npz').unlink()
    assert _generate(tmp_path, '--set', 'guidance.collision_scale=5') == 2
    assert 'collision_scale' in capsys.readouterr().err
    assert not (tmp_path / 'scene.npz').exists()
