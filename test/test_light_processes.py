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
The processes of the live graph that run no model never load torch.

Every node but the synthesis node's generation process (its child).

torch costs a process about 680 MB resident: a redesign once made the stream process and
the planner node import it through a module-level import chain (stream -> the scene process
proxy -> the scene; the planner -> the scene factory), and the 64-character graph grew from
2.1 to 3.5 GB with no change in what it did.
"""

import subprocess
import sys

import pytest

# The synthesis node too: only its generation process runs the model, and a node that does
# not load torch starts (and restarts after a crash) about a second sooner.
LIGHT = ['mcis_ros.ros.stream', 'mcis_ros.nodes.planner', 'mcis_ros.nodes.clustering',
         'mcis_ros.nodes.visualizer', 'mcis_ros.ros.child', 'mcis_ros.nodes.synthesis']


@pytest.mark.parametrize('module', LIGHT)
def test_module_of_a_light_process_does_not_import_torch(module):
    code = (f'import sys, {module}; '
            "print(sorted(m for m in ('torch', 'onnxruntime') if m in sys.modules))")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == '[]', f'{module} loads {out.stdout.strip()}'
