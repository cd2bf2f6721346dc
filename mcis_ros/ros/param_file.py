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
The parameters of the four scene nodes as the core configs define them, and their file.

``NODE_CONFIGS`` says which config each node declares under which prefix (the nodes'
``ConfigParameters`` calls, mcis_ros/ros/params.py); the names, defaults and specs are the
configs' own (``mcis_ros.core.config``: ``flatten``, ``leaves``). ``scene_yaml`` writes the ROS
parameter file ``config/scene.yaml`` from the dataclass defaults and specs (so the shipped file
is generated, never hand-maintained: ``mcis scene --print-params``), and ``read_params_file`` /
``resolve`` read such a file back the way a node would see it, rejecting keys that no node
declares (ROS itself ignores them silently). No rclpy here: the CLI reads files without ROS.
"""

import math
import re
from typing import Any, Dict, List, Mapping, Optional, Tuple, Type

from mcis_ros.core.config import (
    coerce, ConfigError, field_spec, flatten, from_dict, Leaf, leaves, LiveConfig,
    PlannerNodeConfig, SceneConfig, VisualizerConfig)

# node name -> ((parameter prefix, config class), ...), as the nodes declare them.
NODE_CONFIGS: Dict[str, Tuple[Tuple[str, Type[Any]], ...]] = {
    'synthesis': (('', LiveConfig), ('scene.', SceneConfig)),
    'clustering': (('scene.', SceneConfig),),
    'planner': (('', PlannerNodeConfig),),
    'visualizer': (('', VisualizerConfig),),
}
NODES = tuple(NODE_CONFIGS)
# The scene config is shared: synthesis' fallback plan must equal the clustering node's, so
# the parameter file holds it once, in a section every node matches.
SHARED_PREFIX = 'scene.'
SHARED_SECTION = '/**'
SECTION_OF = {name: f'/**/{name}' for name in NODES}
PARAMS_KEY = 'ros__parameters'


def nest(flat: Mapping[str, Any]) -> Dict[str, Any]:
    """Return the nested-dict form of ``{dotted name: value}`` (as a YAML file nests it)."""
    out: Dict[str, Any] = {}
    for key, value in flat.items():
        *heads, leaf = key.split('.')
        d = out
        for h in heads:
            d = d.setdefault(h, {})
        d[leaf] = value
    return out


def flatten_mapping(values: Mapping[str, Any], prefix: str = '') -> Dict[str, Any]:
    """Return ``{dotted name: value}`` of nested mappings (a parameter file section)."""
    out = {}
    for key, value in values.items():
        if isinstance(value, Mapping):
            out.update(flatten_mapping(value, f'{prefix}{key}.'))
        else:
            out[f'{prefix}{key}'] = value
    return out


def field_description(cls: Type[Any], dotted: str) -> str:
    """Return the description of a dotted field of ``cls``."""
    return field_spec(cls, dotted).description


def node_defaults(node: str) -> Dict[str, Any]:
    """Return ``{parameter: default}`` of every parameter a node declares."""
    out = {}
    for prefix, cls in NODE_CONFIGS[node]:
        out.update(flatten(cls(), prefix))
    return out


def node_leaves(node: str) -> Dict[str, Leaf]:
    """Return ``{parameter: Leaf}`` (kind, default, spec) of every parameter a node declares."""
    out = {}
    for prefix, cls in NODE_CONFIGS[node]:
        out.update(leaves(cls, prefix))
    return out


def node_descriptions(node: str) -> Dict[str, str]:
    """Return ``{parameter: description}`` of every parameter a node declares."""
    return {name: leaf.spec.description for name, leaf in node_leaves(node).items()}


def expected_sections() -> Dict[str, Dict[str, Leaf]]:
    """Return ``{section: {parameter: Leaf}}`` of the shipped file (defaults and specs)."""
    shared: Dict[str, Leaf] = {}
    out: Dict[str, Dict[str, Leaf]] = {}
    for node in NODES:
        own = {}
        for name, leaf in node_leaves(node).items():
            target = shared if name.startswith(SHARED_PREFIX) else own
            target[name] = leaf
        if own:
            out[SECTION_OF[node]] = own
    return {SHARED_SECTION: shared, **out}


RULE_PREFIX = 'accepts: '
READ_ONLY_NOTE = '; read-only while the node runs'


def rule_comment(leaf: Leaf) -> str:
    """Return the second comment line of a parameter: what it accepts, whether read-only."""
    return RULE_PREFIX + leaf.accepts() + (READ_ONLY_NOTE if leaf.spec.read_only else '')


def yaml_scalar(value: Any) -> str:
    """Return a YAML scalar that ROS parses back to the same typed value."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f'cannot write {value!r} as a ROS parameter')
        text = repr(value)
        if 'e' in text or 'E' in text:  # YAML 1.1 reads 1e-05 as a string: write it plainly
            text = f'{value:.17f}'.rstrip('0')
            text = text + '0' if text.endswith('.') else text
        return text
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    if isinstance(value, (tuple, list)):
        return '[' + ', '.join(yaml_scalar(v) for v in value) + ']'
    raise TypeError(f'unsupported parameter type {type(value).__name__}')


_HEADER = """\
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
#
# Parameters of the mcis_ros scene nodes (ROS 2 parameter file; any namespace matches).
# Generated from the defaults in mcis_ros/core/config.py: `mcis scene --print-params`.
# test/core/test_scene_yaml.py fails when this file and the configs disagree.
# Use it with `ros2 launch mcis_ros scene.launch.py params_file:=<copy>` or
# `mcis scene --params <copy>`. Above each parameter: its description, then what it accepts
# (the nodes refuse anything else, at start-up and when set while running).
"""


def scene_yaml() -> str:
    """Return the text of ``config/scene.yaml``: every parameter, its default and its spec."""
    titles = {SHARED_SECTION: 'every node: the scene, shared by synthesis and clustering (both '
                              'must plan alike)'}
    titles.update({SECTION_OF[n]: f'the {n} node' for n in NODES})
    lines = [_HEADER.rstrip('\n')]
    for section, params in expected_sections().items():
        lines += ['', f'# {titles[section]}', f'{section}:', f'  {PARAMS_KEY}:']
        opened: List[str] = []
        for dotted, leaf in params.items():
            *heads, name = dotted.split('.')
            common = 0
            while common < min(len(opened), len(heads)) and opened[common] == heads[common]:
                common += 1
            opened = opened[:common]
            for h in heads[common:]:
                lines.append('  ' * (2 + len(opened)) + f'{h}:')
                opened.append(h)
            indent = '  ' * (2 + len(heads))
            lines.append(f'{indent}# {leaf.spec.description}')
            lines.append(f'{indent}# {rule_comment(leaf)}')
            lines.append(f'{indent}{name}: {yaml_scalar(leaf.default)}')
    return '\n'.join(lines) + '\n'


# ---------------------------------------------------------------------- reading a params file
def _pattern_regex(pattern: str) -> 're.Pattern':
    """Return a regex for a node-name pattern of a ROS parameter file (``/**``, ``*``)."""
    if not pattern.startswith('/'):
        pattern = '/' + pattern
    out = ''
    i = 0
    while i < len(pattern):
        if pattern.startswith('/**', i):
            out += '(/[^/]+)*'
            i += 3
        elif pattern[i] == '*':
            out += '[^/]*'
            i += 1
        else:
            out += re.escape(pattern[i])
            i += 1
    return re.compile(out + r'\Z')


def _sections(doc: Mapping[str, Any], prefix: str = '') -> List[Tuple[str, Dict[str, Any]]]:
    """Return ``[(node pattern, flat parameters)]`` of a parameter file document, in order."""
    out = []
    for key, value in doc.items():
        name = f'{prefix}/{key}' if prefix else str(key)
        if not isinstance(value, Mapping):
            raise ConfigError(f'{name}: expected a mapping with {PARAMS_KEY}')
        for sub, body in value.items():
            if sub == PARAMS_KEY:
                if not isinstance(body, Mapping):
                    raise ConfigError(f'{name}.{PARAMS_KEY}: expected a mapping')
                out.append((name, flatten_mapping(body)))
            else:
                out += _sections({sub: body}, name)
    return out


def read_params_file(text: str) -> List[Tuple[str, Dict[str, Any]]]:
    """Parse a ROS parameter file; return ``[(node pattern, {parameter: value})]``."""
    import yaml
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f'not a YAML document: {exc}') from exc
    if not isinstance(doc, Mapping):
        raise ConfigError('a ROS parameter file is a mapping of node names')
    return _sections(doc)


def resolve(sections: List[Tuple[str, Dict[str, Any]]], namespace: str,
            overrides: Optional[Mapping[str, Mapping[str, Any]]] = None
            ) -> Dict[str, Dict[str, Any]]:
    """
    Return ``{node: {parameter: value}}`` as each node in ``namespace`` would receive them.

    Sections are applied in file order, then ``overrides[node]``. Raises ConfigError when a
    section sets a parameter that none of the nodes it matches declares, or when a node's
    values do not build a valid config (the config's own message).
    """
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    fqns = {node: f'{ns}/{node}' for node in NODES}
    declared = {node: set(node_defaults(node)) for node in NODES}
    values: Dict[str, Dict[str, Any]] = {node: {} for node in NODES}
    for pattern, params in sections:
        rx = _pattern_regex(pattern)
        matched = [n for n in NODES if rx.match(fqns[n])]
        for key, value in params.items():
            takers = [n for n in matched if key in declared[n]]
            if matched and not takers:
                raise ConfigError(f'{pattern}: unknown parameter {key!r} (not declared by '
                                  f'{", ".join(matched)})')
            for n in takers:
                values[n][key] = value
    for node, extra in (overrides or {}).items():
        for key, value in extra.items():
            if key not in declared[node]:
                raise ConfigError(f'{node}: unknown parameter {key!r}')
            values[node][key] = value
    for node in NODES:
        build_configs(node, values[node])
    return values


def build_configs(node: str, values: Mapping[str, Any]) -> List[Any]:
    """Return the node's configs built from ``{parameter: value}``; ConfigError if invalid."""
    out = []
    for prefix, cls in NODE_CONFIGS[node]:
        fields = leaves(cls)
        mine = {}
        for key, value in values.items():
            name = key[len(prefix):]
            if key.startswith(prefix) and name in fields:
                try:
                    mine[name] = coerce(fields[name].kind, key, value)
                except ConfigError as exc:
                    raise ConfigError(f'{node}: {exc}') from exc
        try:
            out.append(from_dict(cls, nest(mine)))
        except ConfigError as exc:
            what = f'{prefix.rstrip(".")} config' if prefix else 'config'
            raise ConfigError(f'{node} ({what}): {exc}') from exc
    return out
