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

"""mcis_ros.core must stay importable without ROS: no rclpy, no message packages."""

import ast
from pathlib import Path
import subprocess
import sys

CORE = Path(__file__).resolve().parents[1] / 'mcis_ros' / 'core'
ROS_MODULES = ('rclpy', 'rosidl', 'launch', 'launch_ros', 'ament_index_python', 'rcl_interfaces',
               'builtin_interfaces', 'tf2_ros')


def _is_ros(module: str) -> bool:
    top = module.split('.')[0]
    return top in ROS_MODULES or top.endswith('_msgs') or top.endswith('_srvs')


def test_core_sources_import_no_ros_module():
    offenders = []
    for path in sorted(CORE.rglob('*.py')):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            offenders += [f'{path.relative_to(CORE.parent)}:{node.lineno} {n}'
                          for n in names if _is_ros(n)]
    assert not offenders, 'ROS imports in mcis_ros/core:\n' + '\n'.join(offenders)


def test_importing_every_core_module_loads_no_ros():
    modules = sorted('mcis_ros.' + '.'.join(p.relative_to(CORE.parent).with_suffix('').parts)
                     for p in CORE.rglob('*.py') if p.name != '__init__.py')
    code = ('import importlib, sys\n'
            f'for m in {modules!r}: importlib.import_module(m)\n'
            'print(",".join(sorted(m for m in sys.modules)))')
    out = subprocess.run([sys.executable, '-c', code], check=True, capture_output=True,
                         text=True).stdout.strip().split(',')
    loaded = [m for m in out if _is_ros(m)]
    assert not loaded, f'importing mcis_ros.core loaded ROS modules: {loaded}'
