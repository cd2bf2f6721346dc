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
ROS parameters from the core config dataclasses (the only place defaults live).

Every field of a config becomes a parameter with its default and its description (nested
configs become dotted names, e.g. ``guidance.tau_m2``). Changes are validated by rebuilding the
config with ``dataclasses.replace``: an out-of-range value is rejected with the config's own
message and the running node keeps its old config.
"""

import dataclasses
from typing import Any, Callable, Dict, Optional, Type, TypeVar

from mcis_ros.core.config import ConfigError, field_help
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node

T = TypeVar('T')


def flatten(cfg: Any, prefix: str = '') -> Dict[str, Any]:
    """Return ``{dotted name: value}`` of a (nested) config dataclass."""
    out = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            out.update(flatten(v, f'{prefix}{f.name}.'))
        else:
            out[prefix + f.name] = v
    return out


def _help(cls: Type[Any], dotted: str) -> str:
    parts = dotted.split('.')
    for name in parts[:-1]:
        cls = {f.name: f.type for f in dataclasses.fields(cls)}[name]
        if isinstance(cls, str):
            raise TypeError('nested config types must be real classes')
    return field_help(cls, parts[-1])


def replace_dotted(cfg: T, values: Dict[str, Any]) -> T:
    """Return ``cfg`` with dotted-name values replaced (re-validated); ConfigError if invalid."""
    direct = {}
    nested: Dict[str, Dict[str, Any]] = {}
    names = {f.name for f in dataclasses.fields(cfg)}
    for key, value in values.items():
        head, _, rest = key.partition('.')
        if head not in names:
            raise ConfigError(f'unknown parameter {key!r}')
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            current = getattr(cfg, head)
            if isinstance(current, float) and isinstance(value, int) and \
                    not isinstance(value, bool):
                value = float(value)
            if type(current) is not type(value):
                raise ConfigError(f'{key}: expected {type(current).__name__}, got '
                                  f'{type(value).__name__}')
            direct[head] = value
    for head, sub in nested.items():
        direct[head] = replace_dotted(getattr(cfg, head), sub)
    try:
        return dataclasses.replace(cfg, **direct)
    except TypeError as exc:
        raise ConfigError(str(exc)) from exc


class ConfigParameters:
    """Declare a config's parameters on a node and keep a validated config up to date."""

    def __init__(self, node: Node, cfg: T, prefix: str = '',
                 on_change: Optional[Callable[[Any], None]] = None,
                 read_only: tuple = ()):
        self.node = node
        self.prefix = prefix
        self.cls = type(cfg)
        self.on_change = on_change
        self.read_only = set(read_only)
        for name, default in flatten(cfg).items():
            node.declare_parameter(
                prefix + name, default,
                ParameterDescriptor(description=_help(self.cls, name),
                                    read_only=name in self.read_only,
                                    dynamic_typing=True))
        values = {name: node.get_parameter(prefix + name).value for name in flatten(cfg)}
        self.config = replace_dotted(cfg, values)  # ConfigError: bad values at start-up
        node.add_on_set_parameters_callback(self._on_set)

    def _on_set(self, params) -> SetParametersResult:
        mine = {p.name[len(self.prefix):]: p.value for p in params
                if p.name.startswith(self.prefix) and p.name[len(self.prefix):]
                in flatten(self.config)}
        if not mine:
            return SetParametersResult(successful=True)
        try:
            new = replace_dotted(self.config, mine)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.config = new
        if self.on_change:
            self.on_change(new)
        return SetParametersResult(successful=True)
