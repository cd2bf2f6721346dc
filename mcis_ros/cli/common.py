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
from typing import Any

from mcis_ros.core.errors import UserError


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


def positive_int(value: str) -> int:
    """Argparse type: an integer >= 1."""
    try:
        v = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not an integer: {value!r}') from None
    if v < 1:
        raise argparse.ArgumentTypeError(f'must be >= 1, got {v}')
    return v


def non_negative_int(value: str) -> int:
    """Argparse type: an integer >= 0."""
    try:
        v = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not an integer: {value!r}') from None
    if v < 0:
        raise argparse.ArgumentTypeError(f'must be >= 0, got {v}')
    return v


def fifo_priority(value: str) -> int:
    """Argparse type: a SCHED_FIFO priority, 0 (normal scheduling) to 99."""
    v = non_negative_int(value)
    if v > 99:
        raise argparse.ArgumentTypeError(f'must be <= 99, got {v}')
    return v


def positive_float(value: str) -> float:
    """Argparse type: a finite number > 0."""
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {value!r}') from None
    if not v > 0 or v == float('inf'):
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {value}')
    return v


def unit_float(value: str) -> float:
    """Argparse type: a number in [0, 1] (a probability)."""
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {value!r}') from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f'must be in [0, 1], got {value}')
    return v


def unit_fraction(value: str) -> float:
    """Argparse type: a number strictly between 0 and 1."""
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {value!r}') from None
    if not 0.0 < v < 1.0:
        raise argparse.ArgumentTypeError(f'must be in (0, 1), got {value}')
    return v


def print_json(obj: Any) -> None:
    """Print one JSON document on stdout."""
    json.dump(obj, sys.stdout, indent=2, sort_keys=False)
    sys.stdout.write('\n')
