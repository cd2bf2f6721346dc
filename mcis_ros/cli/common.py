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

"""Helpers shared by the ``mcis`` subcommands."""

import argparse
import json
from pathlib import Path
import sys
from typing import Any, Sequence, Tuple

from mcis_ros.core.config import coerce, ConfigError, from_dict, leaves, SceneConfig, to_dict
from mcis_ros.core.errors import UserError
import yaml


class CliError(UserError):
    """A user-facing error of a command's arguments: printed as one line, exit code 2."""


def existing_file(value: str) -> Path:
    """Argparse type: a path to a readable file."""
    p = Path(value)
    if not p.is_file():
        raise argparse.ArgumentTypeError(f'no such file: {value}')
    return p


def existing_dir(value: str) -> Path:
    """Argparse type: a path to an existing folder."""
    p = Path(value)
    if not p.is_dir():
        raise argparse.ArgumentTypeError(f'no such folder: {value}')
    return p


def _checked(value: str, kind, ok, rule: str):
    """Parse ``value`` as ``kind`` (int or float) and check ``ok(v)``; ArgumentTypeError else."""
    try:
        v = kind(value)
    except ValueError:
        what = 'an integer' if kind is int else 'a number'
        raise argparse.ArgumentTypeError(f'not {what}: {value!r}') from None
    if not ok(v):
        raise argparse.ArgumentTypeError(f'must be {rule}, got {value}')
    return v


def positive_int(value: str) -> int:
    """Argparse type: an integer >= 1."""
    return _checked(value, int, lambda v: v >= 1, '>= 1')


def non_negative_int(value: str) -> int:
    """Argparse type: an integer >= 0."""
    return _checked(value, int, lambda v: v >= 0, '>= 0')


def ros_domain(value: str) -> int:
    """Argparse type: a ROS domain id, 0 to 232."""
    return _checked(value, int, lambda v: 0 <= v <= 232, 'a ROS domain id in [0, 232]')


def fifo_priority(value: str) -> int:
    """Argparse type: a SCHED_FIFO priority, 0 (normal scheduling) to 99."""
    return _checked(value, int, lambda v: 0 <= v <= 99, 'in [0, 99]')


def positive_float(value: str) -> float:
    """Argparse type: a finite number > 0."""
    return _checked(value, float, lambda v: 0 < v < float('inf'), 'a finite number > 0')


def unit_float(value: str) -> float:
    """Argparse type: a number in [0, 1] (a probability)."""
    return _checked(value, float, lambda v: 0.0 <= v <= 1.0, 'in [0, 1]')


def unit_fraction(value: str) -> float:
    """Argparse type: a number strictly between 0 and 1."""
    return _checked(value, float, lambda v: 0.0 < v < 1.0, 'in (0, 1)')


def print_json(obj: Any) -> None:
    """Print one JSON document on stdout."""
    json.dump(obj, sys.stdout, indent=2, sort_keys=False)
    sys.stdout.write('\n')


def scene_setting(text: str) -> Tuple[str, Any]:
    """Parse KEY=VALUE of --set: a known SceneConfig leaf and a value of its kind."""
    key, sep, value = text.partition('=')
    known = leaves(SceneConfig)
    if not sep or key not in known:
        near = ', '.join(k for k in known if k.split('.')[-1] == key.split('.')[-1]) or \
            'see config/scene.yaml, synthesis: scene.*'
        raise argparse.ArgumentTypeError(f'{text!r}: expected KEY=VALUE with a scene setting '
                                         f'as KEY ({near})')
    try:
        parsed = yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise argparse.ArgumentTypeError(f'{text!r}: not a YAML value ({exc})') from exc
    try:
        return key, coerce(known[key].kind, key, parsed)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def scene_config(settings: Sequence[Tuple[str, Any]]) -> SceneConfig:
    """Return SceneConfig() with dotted ``settings`` applied (checked); CliError if bad."""
    values = to_dict(SceneConfig())
    for key, value in settings:
        *path, leaf = key.split('.')
        node = values
        for part in path:
            node = node[part]
        node[leaf] = list(value) if isinstance(value, tuple) else value
    try:
        return from_dict(SceneConfig, values)
    except (ConfigError, TypeError, ValueError) as exc:
        raise CliError(f'--set: {exc}') from exc
