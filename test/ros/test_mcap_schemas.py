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

"""
The recorder's ``ros2msg`` schemas, read as Foxglove reads them (no nodes, no DDS).

A schema is the type's ``.msg`` text, then each dependency after a line of 80 ``=`` and a
``MSG: <name>`` line. A reader finds a field's type by its name as the field writes it
(``std_msgs/Header``; a bare name is of the section's own package, ``Header`` is
``std_msgs/Header``): :func:`schema_problems` checks that every complex field type has
exactly one section of that spelling. Foxglove's parser failed on every schema headed
``MSG: std_msgs/msg/Header`` ("Expected 1 top level type definition for 'std_msgs/Header' but
found 0"). The recording of every message type of the graph (README topic table) is also
decoded with Foxglove's npm packages where npm is available (``foxglove.py``).
"""

import re
from typing import Dict, List

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from foxglove import foxglove_decode
from geometry_msgs.msg import Point
from mcap.reader import make_reader
from mcis_ros.core.motion.urdf import joint_state_names
from mcis_ros.ros import conversions as conv
from mcis_ros.ros.recorder import McapRecorder
from mcis_ros.ros.roots import clip_roots_message
import numpy as np
from rclpy.serialization import serialize_message
from std_msgs.msg import String
from test_topic_table import readme_rows
from visualization_msgs.msg import Marker, MarkerArray

SEPARATOR = '=' * 80
PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
              'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}


def split_schema(text: str) -> List[tuple]:
    """Return [(section name or None for the top level, body)] of a ``ros2msg`` schema."""
    chunks = text.split(f'\n{SEPARATOR}\n')
    out = [(None, chunks[0])]
    for chunk in chunks[1:]:
        head, _, body = chunk.partition('\n')
        assert head.startswith('MSG: '), head
        out.append((head[len('MSG: '):].strip(), body))
    return out


def field_types(body: str, package: str) -> List[str]:
    """Return the complex field types of one section, resolved as a ROS 2 reader does."""
    out = []
    for line in body.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        type_token, name = line.split()[:2]
        if '=' in name or '=' in type_token.split('<=')[0]:
            continue  # a constant
        base = re.sub(r'\[[^\]]*\]$', '', type_token).split('<=')[0]
        if base in PRIMITIVES:
            continue
        if '/' not in base:
            base = 'std_msgs/Header' if base == 'Header' else f'{package}/{base}'
        out.append(base)
    return out


def schema_problems(type_name: str, text: str) -> List[str]:
    """Return what a reader would not resolve in the schema of ``type_name`` (pkg/msg/Name)."""
    sections = split_schema(text)
    names: Dict[str, int] = {}
    for name, _ in sections[1:]:
        names[name] = names.get(name, 0) + 1
    problems = [f'{type_name}: {n} sections headed MSG: {name}'
                for name, n in names.items() if n != 1]
    for name, body in sections:
        package = (name or type_name).split('/')[0]
        for wanted in field_types(body, package):
            if names.get(wanted) != 1:
                problems.append(f'{type_name}: field type {wanted} (in {name or "the top"}) '
                                f'has {names.get(wanted, 0)} sections headed MSG: {wanted}; '
                                f'there are {sorted(names)}')
    return problems


def recording_schemas(path) -> Dict[str, str]:
    """Return ``{schema name: text}`` of an MCAP file."""
    with open(path, 'rb') as f:
        summary = make_reader(f).get_summary()
    return {s.name: s.data.decode() for s in summary.schemas.values()}


def _one_of_each(path) -> Dict[str, int]:
    """Record one message of every type of the README topic table; return {topic: count}."""
    names = joint_state_names('c0/')
    values = np.linspace(-1.0, 1.0, len(names))
    marker = Marker(ns='c0', id=1, type=Marker.LINE_STRIP, points=[Point(x=1.0), Point(y=2.0)])
    marker.header.frame_id = 'world'
    samples = {
        'sensor_msgs/msg/JointState': conv.joint_state(names, values, 5, 'world'),
        'trajectory_msgs/msg/JointTrajectory': conv.joint_trajectory(
            names, np.stack([values, values]), 7, 30.0, 'world'),
        'trajectory_msgs/msg/MultiDOFJointTrajectory': clip_roots_message(
            ['c0', 'v1'], np.tile([1.0, 2.0, 0.9, 0.0, 0.0, 0.6, 0.8], (2, 3, 1)), 9, 30.0,
            'world'),
        'std_msgs/msg/String': String(data='c0 c1'),
        'visualization_msgs/msg/MarkerArray': MarkerArray(markers=[marker]),
        'diagnostic_msgs/msg/DiagnosticArray': DiagnosticArray(status=[DiagnosticStatus(
            name='mcis: synthesis', values=[KeyValue(key='clips', value='3')])]),
    }
    types = sorted({t for _, t, service in readme_rows() if not service})
    assert set(types) <= set(samples), set(types) - set(samples)
    recorder = McapRecorder(path)
    counts = {}
    for n, type_name in enumerate(types):
        topic = f'/mcis/topic{n}'
        recorder.channel(topic, type_name)
        recorder.write(topic, serialize_message(samples[type_name]), log_time_ns=n + 1)
        counts[topic] = 1
    recorder.close()
    return counts


def test_every_field_type_has_one_section_of_its_spelling(tmp_path):
    path = tmp_path / 'types.mcap'
    _one_of_each(path)
    schemas = recording_schemas(path)
    assert 'std_msgs/Header' in schemas['sensor_msgs/msg/JointState']
    problems = [p for name, text in schemas.items() for p in schema_problems(name, text)]
    assert not problems, '\n'.join(problems)
    # The check itself: the spelling rosbag2's document shows is what Foxglove rejected.
    text = schemas['sensor_msgs/msg/JointState']
    assert schema_problems('sensor_msgs/msg/JointState',
                           text.replace('MSG: std_msgs/Header', 'MSG: std_msgs/msg/Header'))


def test_foxglove_decodes_one_message_of_every_type(tmp_path):
    path = tmp_path / 'types.mcap'
    counts = _one_of_each(path)
    got = foxglove_decode(path)
    assert got['errors'] == []
    assert got['topics'] == counts and got['decoded'] == got['messages'] == len(counts)
    first = {m.get('header', {}).get('frame_id') for m in got['first'].values()}
    assert 'world' in first
    state = next(m for m in got['first'].values() if 'position' in m)
    assert state['name'][0] == 'c0/pelvis_tx'
    np.testing.assert_allclose(state['position'], np.linspace(-1.0, 1.0, len(state['name'])))
