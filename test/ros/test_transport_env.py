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


"""The graph's DDS settings: the participant profile, and how soon a new publisher is matched."""

from pathlib import Path

from mcis_ros.bench.discovery import discovery_bench
from mcis_ros.ros.qos import transport_environment
import pytest

pytestmark = pytest.mark.ros


def test_the_profile_is_set_for_the_distribution_unless_the_user_set_one():
    env = transport_environment({})
    profile = Path(env['FASTDDS_DEFAULT_PROFILES_FILE'])
    assert profile.name == 'fastdds.xml' and profile.is_file()
    text = profile.read_text()
    assert '<leaseAnnouncement>' in text and '<healthy_check_timeout_ms>90<' in text
    # Fast DDS 2 (Jazzy) reads the older variable (and Fast DDS 3 warns about it: never both).
    jazzy = transport_environment({'ROS_DISTRO': 'jazzy'})
    assert jazzy['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(profile)
    assert 'FASTDDS_DEFAULT_PROFILES_FILE' not in jazzy
    # The user's profile, under either name, or another middleware: nothing added.
    for own in ({'FASTDDS_DEFAULT_PROFILES_FILE': '/x.xml'},
                {'FASTRTPS_DEFAULT_PROFILES_FILE': '/x.xml'},
                {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}):
        assert transport_environment(own) == own


def test_the_discovery_bench_reaches_every_publisher_with_both_profiles():
    out = discovery_bench(2, 79, joins=2)
    for key in ('default_profile', 'graph_profile'):
        assert out[key]['lost'] == 0 and len(out[key]['latency_s']) == 2, out
        assert all(v > 0 for v in out[key]['latency_s'])
        # the subscriber took frames through every join (a wait is measured for each), and
        # the publisher's calls were timed
        stall = out[key]['stall']
        assert len(stall['gap_s']) == 2 and all(g > 0 for g in stall['gap_s']), stall
        assert len(stall['publish_s_max']) == 2 and stall['gap_s_max'] == max(stall['gap_s'])


def test_the_discovery_bench_refuses_an_empty_run(capsys):
    from mcis_ros.cli.main import main
    assert main(['bench', 'discovery', '--trials', '0', '--joins', '0']) == 2
    assert '--trials 0 --joins 0: nothing to measure' in capsys.readouterr().err
