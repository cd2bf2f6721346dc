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
Where the shipped data, weights and config files are, in a checkout or an install.

Search order: ``$MCIS_ROS_SHARE``; the source checkout (``mcis_ros/assets`` next to this
package, repo root for ``config``/``launch``/``rviz``); ``share/mcis_ros`` of a colcon install
(four levels above the installed package) or of the Python prefix (pip).
"""

import os
from pathlib import Path
import sys
from typing import List

PACKAGE_DIR = Path(__file__).resolve().parents[1]
ASSET_FOLDERS = ('data', 'weights')

DEFAULT_DATA = 'data/salsa_v1.npz'
DEFAULT_SPLIT = 'data/salsa_split.json'
DEFAULT_MODEL = 'weights/model'
DEFAULT_FAST_MODEL = 'weights/model_fast'  # the distilled 2-step student (mcis train distill)
DEFAULT_PLANNER = 'weights/planner'
DEFAULT_SCENE_CONFIG = 'config/scene.yaml'


def candidates(relative: str) -> List[Path]:
    """Every place a shipped file may be, in search order."""
    rel = Path(relative)
    out = []
    env = os.environ.get('MCIS_ROS_SHARE')
    if env:
        out.append(Path(env) / rel)
    if rel.parts and rel.parts[0] in ASSET_FOLDERS:
        out.append(PACKAGE_DIR / 'assets' / rel)
    else:
        out.append(PACKAGE_DIR.parent / rel)
    if len(PACKAGE_DIR.parents) > 3:  # colcon: <prefix>/lib/pythonX.Y/site-packages/mcis_ros
        out.append(PACKAGE_DIR.parents[3] / 'share' / 'mcis_ros' / rel)
    out.append(Path(sys.prefix) / 'share' / 'mcis_ros' / rel)
    return out


def find(relative: str) -> Path:
    """
    Return the first existing location of a shipped file or file stem.

    ``weights/model`` matches ``weights/model.json``. Raises FileNotFoundError listing the
    places searched.
    """
    paths = candidates(relative)
    for p in paths:
        if p.exists() or p.with_name(p.name + '.json').exists():
            return p
    raise FileNotFoundError(
        f'shipped file {relative} not found; looked in: {", ".join(str(p) for p in paths)}')
