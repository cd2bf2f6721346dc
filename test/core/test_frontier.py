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

"""The frontier report (mcis eval frontier) and the shipped planners it places."""

import json
import shutil

from mcis_ros.bench import frontier
from mcis_ros.cli.main import main
from mcis_ros.core import paths
from mcis_ros.core.planner.policy import (
    load_learned, PlannerLoadError, resolve_planner, shipped_planners)
import numpy as np
import pytest


def _point(setting, label, ts, rate, **kw):
    runs = [{'ts': t, 'ts_regroup': t, 'ts_keep': None, 'regroup_rate': r, 'hd': 1.0,
             'partner_distance_mean_m': 0.9} for t, r in zip(ts, rate)]
    p = {'setting': setting, 'label': label, 'policy': kw.pop('policy', 'random'),
         'per_seed': runs}
    p.update(frontier.summarise(runs), **kw)
    return p


def test_compare_pairs_by_seed_and_the_target_needs_rate_and_ratio_in_every_setting():
    learned = _point('seed', 'a', [0.030, 0.020, 0.040], [0.4, 0.5, 0.3], policy='learned')
    random = _point('seed', 'r', [0.040, 0.030, 0.035], [0.45, 0.4, 0.35])
    c = frontier.compare(learned, random)
    assert c['matched'] and c['rate_gap'] == pytest.approx(0.0)
    assert c['ts_ratio'] == pytest.approx(0.030 / 0.035)
    assert c['paired_diff_mean'] == pytest.approx(np.mean([-0.01, -0.01, 0.005]))
    assert c['seeds_learned_smoother'] == 2 and c['seeds'] == 3
    far = frontier.compare(learned, _point('seed', 'r', [0.05] * 3, [0.9] * 3))
    assert not far['matched']
    c.update(setting='seed', planner='a')
    other = dict(c, setting='continuity', ts_ratio=0.9)
    assert frontier.default_target([c], 'a')['ts_met'] is False  # ratio 0.857 > 0.8
    good = dict(c, ts_ratio=0.7)
    t = frontier.default_target([good, dict(other, ts_ratio=0.75)], 'a')
    assert t['rate_met'] and t['ts_met']
    assert not frontier.default_target([good, other], 'a')['ts_met']
    assert not frontier.default_target([dict(good, rate_learned=0.9)], 'a')['rate_met']
    assert not frontier.default_target([], 'a')['rate_met']


def test_a_rate_per_seed_needs_one_rate_for_every_seed():
    with pytest.raises(ValueError, match='2 regroup rates for 3 seeds'):
        frontier.run_point('random', [0, 1, 2], 2, 'seed', regroup_rate=[0.1, 0.2])


def test_settings_switch_only_the_boundary_continuity():
    seed, ours = frontier.setting_config('seed'), frontier.setting_config('continuity')
    assert seed.guidance.continuity_frames == 0 and ours.guidance.continuity_frames > 0
    assert seed.guidance.enabled and seed.guidance.smooth_scale == ours.guidance.smooth_scale
    with pytest.raises(ValueError, match='unknown guidance setting'):
        frontier.setting_config('off')


def test_a_small_frontier_run_places_every_policy_and_writes_its_section(tmp_path):
    results = tmp_path / 'results.md'
    results.write_text('# R\n\n## Discussion\n\nmine\n\n## Smoothness against partner-change '
                       'rate\n\nold table\n\n## Later\n\nkept\n')
    record = frontier.run_frontier({'default': 'default'}, seeds=1, clips=2, rates=(0.0, 1.0),
                                   settings=('continuity', 'seed'), threads=1,
                                   default='default', log=lambda m: None)
    for setting in ('continuity', 'seed'):  # every setting places the same policies
        assert [p['label'] for p in record['points'] if p['setting'] == setting] == [
            'keep', 'random R=0', 'random R=1', 'default', "random at default's rate per seed"]
    by_label = {p['label']: p for p in record['points'] if p['setting'] == 'seed'}
    assert by_label['keep']['regroup_rate'] == 0.0 and by_label['keep']['ts_regroup'] is None
    assert by_label['random R=1']['regroup_rate'] == 1.0
    assert by_label['random R=1']['ts_keep'] is None
    matched = [p for p in record['points'] if p.get('matched_to') == 'default']
    assert len(matched) == 2
    assert matched[0]['regroup_probability'] == [pytest.approx(
        by_label['default']['per_seed'][0]['regroup_rate'], abs=1e-3)]
    assert record['comparisons'][0]['rate_gap_seed_max'] >= 0.0
    assert record['seeds'] == [frontier.SEED_BASE]
    assert record['machine']['matmul_gflop_per_s_2threads'] > 0
    png = tmp_path / 'img' / 'frontier.png'
    frontier.write_frontier(record, results, png, 'mcis eval frontier --seeds 1')
    text = results.read_text()
    assert png.stat().st_size > 0 and '](img/frontier.png)' in text
    assert 'old table' not in text and text.count('## Smoothness against') == 1
    assert '## Discussion\n\nmine\n' in text and text.endswith('## Later\n\nkept\n')
    assert '| seed | keep | 0.000 ± 0.000 |' in text
    assert '| continuity | random R=1 | 1.000 ± 0.000 |' in text
    json.loads(frontier.dump(record))


def test_shipped_planners_are_found_by_name(tmp_path, monkeypatch, capsys):
    share = tmp_path / 'share'
    (share / 'weights').mkdir(parents=True)
    src = paths.find(paths.DEFAULT_PLANNER)
    for suffix in ('.json', '.safetensors'):
        shutil.copyfile(src.with_suffix(suffix), share / 'weights' / f'planner{suffix}')
        shutil.copyfile(src.with_suffix(suffix), share / 'weights' / f'planner_calm{suffix}')
    (share / 'weights' / 'planner_Bad-Name.json').write_text('{}')
    monkeypatch.setenv('MCIS_ROS_SHARE', str(share))
    found = shipped_planners()
    assert list(found) == ['default', 'calm']
    assert resolve_planner('calm') == share / 'weights' / 'planner_calm'
    assert resolve_planner('') == resolve_planner('default') == share / 'weights' / 'planner'
    assert load_learned('calm').cfg == load_learned(None).cfg
    with pytest.raises(PlannerLoadError, match="no shipped planner named 'nope'.*default, calm"):
        resolve_planner('nope')
    # a path is a path, even where its name looks like a shipped one
    assert resolve_planner(str(share / 'weights' / 'planner_calm')).name == 'planner_calm'
    assert main(['model', 'planners', '--json']) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [(r['name'], r['same_as']) for r in listed] == [
        ('default', ['calm']), ('calm', ['default'])]


def test_frontier_and_planners_commands_refuse_bad_arguments(capsys):
    for argv in (['eval', 'frontier', '--planner', 'nolabel'],
                 ['eval', 'frontier', '--rates', '0,2'], ['eval', 'frontier', '--settings', 'off'],
                 ['train', 'planner', '--ship-as', 'default'],
                 ['train', 'planner', '--ship-as', 'Bad-Name'],
                 ['train', 'planner', '--threads', '0']):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
    assert main(['eval', 'frontier', '--default', 'missing']) == 2
    assert "--default 'missing' is not among the planners" in capsys.readouterr().err
    assert main(['model', 'planners', '--json']) == 0
    listed = json.loads(capsys.readouterr().out)
    assert listed[0]['name'] == 'default' and listed[0]['smooth_weight'] >= 0


def test_the_report_names_the_command_that_measured_it_not_the_files_it_wrote():
    import argparse
    from mcis_ros.cli.eval import _frontier_command
    args = argparse.Namespace(planner=[('a', 'smooth5')], default='a', seeds=5, clips=20,
                              rates=(0.0, 0.5), settings=('seed',))
    assert _frontier_command(args) == ('mcis eval frontier --planner a=smooth5 --default a '
                                       '--rates 0,0.5 --settings seed')
    plain = argparse.Namespace(planner=None, default='default', seeds=3, clips=20, rates=None,
                               settings=('continuity', 'seed'))
    assert _frontier_command(plain) == 'mcis eval frontier --seeds 3'
