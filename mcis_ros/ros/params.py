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

Every field of a config becomes a parameter with its default, and its ``FieldSpec``
(``mcis_ros.core.config``) becomes the descriptor: the description, ``read_only``, the range
of a number (``FloatingPointRange`` / ``IntegerRange``, so ``ros2 param describe`` shows it)
and the rule in words (``additional_constraints``). Nested configs become dotted names, e.g.
``guidance.tau_m2``. rclpy refuses a value outside a descriptor's range or a read-only change
itself; everything else (types, an integer for a float, finiteness, open bounds, choices, rules
across fields) is checked by rebuilding the config with ``dataclasses.replace``: a bad value is
refused with the config's own message, naming the parameter and the bound, and the running node
keeps its old config. A descriptor's range is closed: an open bound (``> 0``) shows as its
limit, and the config refuses the limit itself.

rclpy's parameter services turn a request into ``Parameter`` objects before any callback runs,
and raise (ending the node) on a value type that is not a ``ParameterType``;
:func:`guard_parameter_services` answers such a parameter with a refusal instead, and any
``ParameterException`` of rclpy too: a node never exits on a parameter request.
"""

import dataclasses
import math
from typing import Any, Callable, Dict, Optional, TypeVar

from mcis_ros.core.config import coerce, ConfigError, flatten, leaves
from rcl_interfaces.msg import (
    FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult)
from rcl_interfaces.srv import SetParameters, SetParametersAtomically
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

T = TypeVar('T')
INT64_MIN, INT64_MAX = -2 ** 63, 2 ** 63 - 1
VALID_TYPES = frozenset(t.value for t in Parameter.Type)


def descriptors(cfg: Any) -> Dict[str, ParameterDescriptor]:
    """Return ``{dotted name: descriptor}`` of a config's fields, from their specs."""
    out = {}
    for name, leaf in leaves(type(cfg)).items():
        spec = leaf.spec
        if spec is None:
            raise TypeError(f'{type(cfg).__name__}.{name} has no FieldSpec (config.param)')
        d = ParameterDescriptor(description=spec.description, read_only=spec.read_only,
                                dynamic_typing=True,
                                additional_constraints=spec.accepts(leaf.kind, _owner(cfg, name)))
        lo, hi = spec.lower(_owner(cfg, name)), spec.upper(_owner(cfg, name))
        if leaf.kind is float:
            d.floating_point_range = [FloatingPointRange(
                from_value=float(lo[0]) if lo else -math.inf,
                to_value=float(hi[0]) if hi else math.inf, step=0.0)]
        elif leaf.kind is int and (lo or hi):
            d.integer_range = [IntegerRange(
                from_value=(math.ceil(lo[0]) if lo[1] else math.floor(lo[0]) + 1) if lo
                else INT64_MIN,
                to_value=(math.floor(hi[0]) if hi[1] else math.ceil(hi[0]) - 1) if hi
                else INT64_MAX, step=0)]
        out[name] = d
    return out


def _owner(cfg: Any, dotted: str) -> Any:
    """Return the (nested) config instance that holds a dotted field (its bounds' argument)."""
    for head in dotted.split('.')[:-1]:
        cfg = getattr(cfg, head)
    return cfg


def replace_dotted(cfg: T, values: Dict[str, Any]) -> T:
    """Return ``cfg`` with dotted-name values replaced (re-validated); ConfigError if invalid."""
    direct = {}
    nested: Dict[str, Dict[str, Any]] = {}
    kinds = {name: leaf.kind for name, leaf in leaves(type(cfg)).items()}
    names = {f.name for f in dataclasses.fields(cfg)}
    for key, value in values.items():
        head, _, rest = key.partition('.')
        if head not in names or (not rest and key not in kinds):
            raise ConfigError(f'unknown parameter {key!r}')
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            direct[head] = coerce(kinds[key], key, value)
    for head, sub in nested.items():
        try:
            direct[head] = replace_dotted(getattr(cfg, head), sub)
        except ConfigError as exc:
            raise ConfigError(f'{head}.{exc}') from exc
    try:
        return dataclasses.replace(cfg, **direct)
    except TypeError as exc:
        raise ConfigError(str(exc)) from exc


class ConfigParameters:
    """Declare a config's parameters on a node and keep a validated config up to date."""

    def __init__(self, node: Node, cfg: T, prefix: str = '',
                 on_change: Optional[Callable[[Any], None]] = None):
        self.node = node
        self.prefix = prefix
        self.on_change = on_change
        full = descriptors(cfg)
        for name, default in flatten(cfg).items():
            node.declare_parameter(prefix + name, default, ParameterDescriptor(
                description=full[name].description, dynamic_typing=True))
        values = {name: node.get_parameter(prefix + name).value for name in full}
        try:  # bad values at start-up: the config's message, not rclpy's range check
            self.config = replace_dotted(cfg, values)
        except ConfigError as exc:
            raise ConfigError(f'{prefix}{exc}') from exc
        # The full descriptors once the values passed: ranges from the started config (a bound
        # that depends on another field depends on a read-only one), read-only from now on.
        for name, descriptor in descriptors(self.config).items():
            node.set_descriptor(prefix + name, descriptor)
        node.add_on_set_parameters_callback(self._on_set)
        guard_parameter_services(node)

    def _on_set(self, params) -> SetParametersResult:
        names = flatten(self.config)
        mine = {p.name[len(self.prefix):]: p.value for p in params
                if p.name.startswith(self.prefix) and p.name[len(self.prefix):] in names}
        if not mine:
            return SetParametersResult(successful=True)
        try:
            new = replace_dotted(self.config, mine)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=f'{self.prefix}{exc}')
        self.config = new
        if self.on_change:
            self.on_change(new)
        return SetParametersResult(successful=True)


def _type_problem(p) -> Optional[str]:
    """Return why a rcl_interfaces/Parameter cannot be taken at all, or None."""
    if p.value.type not in VALID_TYPES:
        return f'{p.name}: invalid parameter type {p.value.type} (not a ParameterType)'
    return None


def _guarded(set_one: Callable[[Any], SetParametersResult]) -> Callable[[Any], Any]:
    """Wrap a call that sets parameter messages: a bad type or a ParameterException refuses."""
    def call(params) -> SetParametersResult:
        why = next((w for w in map(_type_problem, params) if w), None)
        if why is not None:
            return SetParametersResult(successful=False, reason=why)
        try:
            return set_one(params)
        except (ParameterException, TypeError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc) or repr(exc))
    return call


def guard_parameter_services(node: Node) -> None:
    """Make the node's set_parameters(_atomically) services refuse what rclpy would raise on."""
    for srv in list(node.services):
        name = str(getattr(srv, 'srv_name', '')).rsplit('/', 1)[-1]
        if getattr(srv, '_mcis_guarded', False) or \
                name not in ('set_parameters', 'set_parameters_atomically'):
            continue
        original = srv.callback
        if srv.srv_type is SetParameters:
            def one(params, original=original):
                return original(SetParameters.Request(parameters=params),
                                SetParameters.Response()).results[0]
            guarded = _guarded(one)

            def callback(request, response, guarded=guarded):
                response.results = [guarded([p]) for p in request.parameters]
                return response
        elif srv.srv_type is SetParametersAtomically:
            def whole(params, original=original):
                return original(SetParametersAtomically.Request(parameters=params),
                                SetParametersAtomically.Response()).result
            guarded = _guarded(whole)

            def callback(request, response, guarded=guarded):
                response.result = guarded(list(request.parameters))
                return response
        else:
            continue
        srv.callback = callback
        srv._mcis_guarded = True
