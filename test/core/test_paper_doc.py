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

from mcis_ros.bench.paper import _paper_row, _write_results
from mcis_ros.core.metrics.density import density_modes
import numpy as np


def test_results_doc_has_the_body_contact_table_and_keeps_the_discussion(tmp_path):
    runs = [{'ts': 0.03, 'hd': 1.5, 'penetration_rate': 0.01, 'ts_regroup': 0.03,
             'foot_skate': 0.2, 'regroup_rate': 0.5, 'regroupings': 3,
             'partner_capsule_depth_p95_m': p95, 'partner_deep_share': share,
             'partner_distance_mean_m': 1.0, 'nonpartner_contact_share': 0.02}
            for p95, share in ((0.05, 0.06), (0.07, 0.08))]
    rows = [_paper_row(name, runs, [0, 1]) for name in ('intergen', 'intergen_dagger', 'ours')]
    rows.append({'row': 'other_motion_type', 'seeds': [], 'note': 'not run'})
    reference = {'partner_capsule_depth_p95_m': 0.0416, 'partner_deep_share': 0.05,
                 'partner_distance_mean_m': 0.65, 'takes': ['a', 'b']}
    out = tmp_path / 'results.md'
    out.write_text('old\n## Discussion\n\nhand-written\n')
    _write_results(out, 2, 3, 8, None, rows, {'cpu': 'x', 'cpus': 2}, 60.0, None, reference)
    text = out.read_text()
    assert '| ours | 0.06 ± 0.01 | 0.07 ± 0.01 | 1 ± 0 | 0.02 ± 0 |' in text
    assert '| held-out data (a, b) | 0.0416 | 0.05 | 0.65 | (no non-partners) |' in text
    assert text.endswith('## Discussion\n\nhand-written\n') and 'old' not in text


def test_results_doc_says_in_numbers_which_hd_density_is_bimodal(tmp_path):
    rng = np.random.default_rng(0)
    runs = [{'ts': 0.03, 'hd': 1.5, 'penetration_rate': 0.01, 'regroupings': 3}]
    rows = [_paper_row(name, runs, [0]) for name in ('intergen', 'intergen_dagger', 'ours')]
    rows[0]['hd_density'] = density_modes(rng.exponential(0.1, 4000))
    rows[2]['hd_density'] = density_modes(np.concatenate([rng.normal(0.4, 0.08, 4000),
                                                          rng.normal(1.4, 0.2, 4000)]))
    out = tmp_path / 'results.md'
    _write_results(out, 1, 3, 8, None, rows, {'cpu': 'x', 'cpus': 2}, 60.0)
    lines = {line.split(' | ')[0]: line for line in out.read_text().splitlines()
             if line.startswith('| intergen |') or line.startswith('| ours |')}
    assert lines['| ours'].count(' at ') == 2 and '| 2 |' in lines['| ours']
    assert lines['| ours'].split(' | ')[5] == 'yes', lines['| ours']
    intergen = [v for k, v in lines.items() if 'intergen' in k and '0.00 at' in v]
    assert '| 1 | n/a | n/a | no |' in intergen[0], lines
