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

"""``mcis bench endpoints``: one record per run, every kind measured, bad arguments refused."""

import math

from mcis_ros.bench.endpoints import endpoints_bench
from mcis_ros.cli.main import main
import pytest

pytestmark = pytest.mark.ros


def test_a_short_run_measures_every_kind_of_endpoint():
    out = endpoints_bench(20, 75)
    assert out['count'] == 20 and out['domain'] == 75
    assert set(out['kib_per_endpoint']) == {
        'subscription_same_name', 'subscription_new_names',
        'subscription_new_names_latched_events', 'publisher_new_names'}
    assert all(math.isfinite(v) for v in out['kib_per_endpoint'].values())


@pytest.mark.parametrize('argv, message', [
    (['--count', '0'], 'must be >= 1, got 0'),
    (['--domain', '300'], 'must be a ROS domain id in [0, 232], got 300'),
    (['--count', '200000'], '--count 200000: at most 100000')])
def test_bad_arguments_are_refused_by_name(capsys, argv, message):
    try:
        code = main(['bench', 'endpoints'] + argv)
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    assert code == 2
    assert message in capsys.readouterr().err
