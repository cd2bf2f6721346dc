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

"""The ``mcis`` command: one entry point, one module per subcommand group."""

import argparse
import importlib
import sys
from typing import List, Optional

from mcis_ros.core.errors import UserError

# Subcommand modules, each with ``register(subparsers)`` adding its parsers; every parser
# sets ``func`` to a callable taking the parsed args and returning an exit code.
COMMANDS = (
    'demo', 'data', 'train', 'generate', 'render', 'export', 'model',
    'eval', 'bench', 'docs', 'scene',
)


def build_parser() -> argparse.ArgumentParser:
    """Build the argparse tree of every subcommand."""
    parser = argparse.ArgumentParser(
        prog='mcis',
        description='Live multi-character interaction synthesis (mcis_ros) tools.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f'mcis_ros.cli.{name}').register(sub)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """Run ``mcis``; exit 2 with a one-line reason on bad arguments or unreadable files."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:  # CliError and every library's user-facing error
        print(f'mcis {args.command}: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
