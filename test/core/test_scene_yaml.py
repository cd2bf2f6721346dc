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
config/scene.yaml holds every node parameter once, with its default, description and rule.

The expectations are built from the config dataclasses here (``dataclasses.fields`` and each
field's ``FieldSpec``), not from the YAML writer, so the file can drift from neither.
Regenerate the file with ``mcis scene --print-params > config/scene.yaml`` after changing a
config.
"""

import dataclasses
from pathlib import Path
import re

from mcis_ros.core.config import (
    ConfigError, LiveConfig, PlannerNodeConfig, SceneConfig, VisualizerConfig)
from mcis_ros.ros.param_file import (
    NODE_CONFIGS, read_params_file, resolve, scene_yaml, yaml_scalar)
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
SCENE_YAML = ROOT / 'config' / 'scene.yaml'
# What each node declares (docs/ros_interfaces.md; the nodes' ConfigParameters calls).
NODE_DECLARES = {
    'synthesis': ((LiveConfig, ''), (SceneConfig, 'scene.')),
    'clustering': ((SceneConfig, 'scene.'),),
    'planner': ((PlannerNodeConfig, ''),),
    'visualizer': ((VisualizerConfig, ''),),
}


def _fields(cls, prefix=''):
    """Return ``{dotted name: (default, description)}`` of a config class, recursively."""
    return {k: (default, spec.description)
            for k, (default, spec, _) in _specs(cls, prefix).items()}


def _specs(cls, prefix=''):
    """Return ``{dotted name: (default, FieldSpec, rule comment)}`` of a config class."""
    out = {}
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if dataclasses.is_dataclass(default):
            out.update(_specs(type(default), f'{prefix}{f.name}.'))
        else:
            spec = f.metadata['spec']
            rule = spec.accepts(type(default), cls())
            rule += '; read-only while the node runs' if spec.read_only else ''
            out[prefix + f.name] = (default, spec, f'accepts: {rule}')
    return out


def _declared_specs(node):
    out = {}
    for cls, prefix in NODE_DECLARES[node]:
        out.update(_specs(cls, prefix))
    return out


def _declared(node):
    out = {}
    for cls, prefix in NODE_DECLARES[node]:
        out.update(_fields(cls, prefix))
    return out


def _flat(mapping, prefix=''):
    out = {}
    for k, v in mapping.items():
        if isinstance(v, dict):
            out.update(_flat(v, f'{prefix}{k}.'))
        else:
            out[prefix + k] = v
    return out


def _sections():
    """Return ``{section: {dotted key: value}}`` of the shipped file."""
    doc = yaml.safe_load(SCENE_YAML.read_text())
    assert isinstance(doc, dict)
    out = {}
    for section, body in doc.items():
        assert set(body) == {'ros__parameters'}, section
        out[section] = _flat(body['ros__parameters'])
    return out


def _comments():
    """Return ``{(section, dotted key): [comment, ...]}``: the comment lines right above keys."""
    out = {}
    section, stack, comment = None, [], []
    for line in SCENE_YAML.read_text().splitlines():
        if not line.strip():
            comment = []
            continue
        indent = len(line) - len(line.lstrip())
        text = line.strip()
        if text.startswith('#'):
            comment = comment + [text[1:].strip()]
            continue
        m = re.match(r'^(\S+):\s*(.*)$', text)
        assert m, line
        key, value = m.groups()
        if indent == 0:
            section, stack = key, []
        elif key != 'ros__parameters':
            depth = indent // 2 - 2
            stack = stack[:depth]
            if value:
                out[(section, '.'.join(stack + [key]))] = comment
            else:
                stack.append(key)
        comment = []
    return out


def test_every_node_parameter_is_in_the_file_once_with_its_default():
    sections = _sections()
    assert set(sections) == {'/**', '/**/synthesis', '/**/planner', '/**/visualizer'}
    # The scene config is shared by synthesis and clustering: one '/**' section holds it.
    assert sections['/**'] == {k: v for k, (v, _) in _fields(SceneConfig, 'scene.').items()}
    for node, section in (('synthesis', '/**/synthesis'), ('planner', '/**/planner'),
                          ('visualizer', '/**/visualizer')):
        own = {k: v for k, (v, _) in _declared(node).items() if not k.startswith('scene.')}
        assert sections[section] == own, node
    # Typed as the defaults are (ROS would declare 30 as an integer, 30.0 as a double).
    for section, values in sections.items():
        for key, value in values.items():
            node = 'synthesis' if section == '/**' else section.split('/')[-1]
            assert type(value) is type(_declared(node)[key][0]), (section, key)


def test_every_key_is_commented_with_its_description_and_rule():
    comments = _comments()
    sections = _sections()
    assert set(comments) == {(s, k) for s, values in sections.items() for k in values}
    for (section, key), comment in comments.items():
        node = 'synthesis' if section == '/**' else section.split('/')[-1]
        _, spec, rule = _declared_specs(node)[key]
        assert spec.description, f'{key} has no description in mcis_ros/core/config.py'
        assert comment == [spec.description, rule], (section, key)
    # for example
    assert comments[('/**/synthesis', 'step_budget')][1] == 'accepts: a number in (0, 1]'
    assert comments[('/**/synthesis', 'fps')][1] == \
        'accepts: a number in [1, 60]; read-only while the node runs'
    assert comments[('/**', 'scene.history_frames')][1] == 'accepts: an integer in [0, 1000000]'


def test_node_configs_match_what_the_nodes_declare():
    assert {n: tuple((c, p) for p, c in v) for n, v in NODE_CONFIGS.items()} == NODE_DECLARES
    for node in ('synthesis', 'clustering', 'planner', 'visualizer'):
        source = (ROOT / 'mcis_ros' / 'nodes' / f'{node}.py').read_text()
        for cls, prefix in NODE_DECLARES[node]:
            call = re.search(rf'ConfigParameters\(\s*self,\s*{cls.__name__}\(\)([^)]*)\)',
                             source)
            assert call, f'{node} does not declare {cls.__name__}'
            declared_prefix = re.search(r"prefix='([^']*)'", call.group(1))
            assert (declared_prefix.group(1) if declared_prefix else '') == prefix, node


def test_the_file_is_the_generated_one():
    assert SCENE_YAML.read_text() == scene_yaml(), \
        'config/scene.yaml is stale: mcis scene --print-params > config/scene.yaml'


def test_resolve_applies_sections_and_overrides_like_rcl():
    sections = read_params_file(SCENE_YAML.read_text())
    values = resolve(sections, 'mcis', {'synthesis': {'characters': 3}})
    assert values['synthesis']['characters'] == 3
    assert values['clustering']['scene.guidance.tau_m2'] == 1.0
    assert 'characters' not in values['clustering']
    extra = read_params_file(yaml.safe_dump({
        '/mcis/clustering': {'ros__parameters': {'scene': {'guidance': {'tau_m2': 2.5}}}},
        'other_ns': {'synthesis': {'ros__parameters': {'characters': 99}}}}))
    values = resolve(sections + extra, '/mcis/')
    assert values['clustering']['scene.guidance.tau_m2'] == 2.5
    assert values['synthesis']['scene.guidance.tau_m2'] == 1.0
    assert values['synthesis']['characters'] == 8  # /other_ns/synthesis is another node


@pytest.mark.parametrize('section, params, match', [
    ('/**/synthesis', {'charactrs': 3}, "unknown parameter 'charactrs'"),
    ('/**', {'scene': {'tau_m2': 1.0}}, "unknown parameter 'scene.tau_m2'"),
    ('/**/synthesis', {'fps': 'fast'}, 'fps: expected float'),
    ('/**/planner', {'policy': 'clever'}, 'policy'),
    ('/**', {'scene': {'guidance': {'smooth_scale': 0.5}}}, 'smooth_scale'),
])
def test_resolve_rejects_what_a_node_would_ignore_or_reject(section, params, match):
    sections = read_params_file(SCENE_YAML.read_text())
    bad = read_params_file(yaml.safe_dump({section: {'ros__parameters': params}}))
    with pytest.raises(ConfigError, match=re.escape(match)):
        resolve(sections + bad, 'mcis')


def test_yaml_scalars_read_back_as_the_same_typed_value():
    for value in (True, False, 0, 8, 0.15, 30.0, 1e-05, 3e20, '', 'world', "it's"):
        assert yaml.safe_load(yaml_scalar(value)) == value
        assert type(yaml.safe_load(yaml_scalar(value))) is type(value)
