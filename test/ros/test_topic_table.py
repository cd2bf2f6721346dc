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


"""The README's topic table lists exactly what the running graph offers (rclpy graph API)."""

from pathlib import Path
import re

from mcis_ros.ros import qos, topics
from std_msgs.msg import String
from test_loop import loop_model

README = Path(__file__).resolve().parents[2] / 'README.md'


def readme_rows():
    """Return [(name pattern, type, is_service)] of the README topic table."""
    text = README.read_text()
    block = text[text.index('<!-- topic-table -->'):text.index('<!-- /topic-table -->')]
    rows = []
    for line in block.splitlines():
        cells = [c.strip().strip('`') for c in line.strip().strip('|').split('|')]
        if len(cells) >= 3 and cells[0].startswith('/'):
            rows.append((cells[0], cells[1], cells[2] == 'service'))
    return rows


def _pattern(name: str) -> re.Pattern:
    return re.compile('^' + re.escape(name).replace(re.escape('<id>'), '[^/]+') + '$')


def test_readme_topic_table_matches_the_running_graph(start_node, probe):
    model = loop_model()
    tracked = probe.collect(String, topics.TRACKED, qos.latched())
    # Five characters: four real in one cluster, one with a virtual partner and a virtual group.
    start_node('synthesis', {'model': model, 'characters': 5, 'threads': 1})
    start_node('clustering')
    start_node('planner', {'policy': 'random'})
    start_node('visualizer')
    rows = readme_rows()
    assert len(rows) >= 10

    def ours(names_types):
        return {n: t for n, t in names_types
                if n.startswith('/mcis/') or n == '/diagnostics'}

    def graph():
        tops = ours(probe.node.get_topic_names_and_types())
        srvs = {n: t for n, t in probe.node.get_service_names_and_types()
                if n in ('/mcis/add_character', '/mcis/remove_character')}
        return tops, srvs

    def complete():
        tops, srvs = graph()
        needed = [name for name, _, svc in rows if not svc]
        return tracked and len(srvs) == 2 and all(
            any(_pattern(name).match(t) for t in tops) for name in needed)

    assert probe.spin_until(complete, 120.0), graph()
    probe.spin_for(2.0)
    tops, srvs = graph()
    # Every README row is in the graph with the listed type ...
    for name, type_name, svc in rows:
        found = srvs if svc else tops
        matches = [n for n in found if _pattern(name).match(n)]
        assert matches, f'{name} is in the README but not in the graph'
        for n in matches:
            assert type_name in found[n], f'{n}: README says {type_name}, graph {found[n]}'
    # ... and every topic of the graph is described by a README row (parameter services and
    # /rosout, /parameter_events are ROS infrastructure).
    infra = {'/rosout', '/parameter_events'}
    for n in tops:
        if n in infra:
            continue
        assert any(_pattern(name).match(n) for name, _, svc in rows if not svc), \
            f'{n} is in the graph but not in the README topic table'
    # The ids: the real ones from the tracked list, virtual ones under /mcis/virtual.
    real = tracked[-1].data.split()
    assert len(real) == 5
    for cid in real:
        assert f'/mcis/characters/{cid}/joint_states' in tops
    assert any(n.startswith('/mcis/virtual/') for n in tops)
