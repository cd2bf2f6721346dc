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
One node process of the scene runner: ``python -m mcis_ros.ros.child NODE --ros-args ...``.

Kept to the standard library: the synthesis node's ``spawn``-ed children import the main
module of their parent again, so this module costs them nothing.
"""

import ctypes
import importlib
import os
import signal
import sys
from typing import List

NODES = ('synthesis', 'clustering', 'planner', 'visualizer')
PARENT_ENV = 'MCIS_SCENE_PARENT'  # the runner's pid, as its children see it
CHILD_MODULE = 'mcis_ros.ros.child'


def _die_with_parent() -> None:
    """Ask Linux to SIGTERM this process when the runner dies (rclpy stops cleanly on it)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    parent = os.environ.get(PARENT_ENV)
    if parent and os.getppid() != int(parent):
        sys.exit(0)  # the runner is already gone


def child_main(argv: List[str]) -> int:
    """Run one node (``argv[0]``) with the ROS arguments that follow; used by the runner."""
    if not argv or argv[0] not in NODES:
        print(f'usage: python -m {CHILD_MODULE} {{{",".join(NODES)}}} --ros-args ...',
              file=sys.stderr)
        return 2
    _die_with_parent()
    module = importlib.import_module(f'mcis_ros.nodes.{argv[0]}')
    sys.argv = [argv[0]] + argv[1:]
    return int(module.main() or 0)


if __name__ == '__main__':
    sys.exit(child_main(sys.argv[1:]))
