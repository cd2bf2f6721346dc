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


"""Topic and service names of the graph, relative to the node namespace (``/mcis``)."""

TRACKED = 'characters/tracked'
SCENE_STATE = 'scene_state'
CLUSTERS = 'clusters'
CLIP_ROOTS = 'clip_roots'
CLIP_MOTION = 'clip_motion'
SKELETONS = 'skeletons'
DECISIONS = 'decisions'
MARKERS = 'markers'
ADD_CHARACTER = 'add_character'
REMOVE_CHARACTER = 'remove_character'
DIAGNOSTICS = '/diagnostics'


def character(cid: str, leaf: str, virtual: bool = False) -> str:
    """Return the per-character topic ``characters/<id>/<leaf>`` (``virtual/...`` if so)."""
    return f'{"virtual" if virtual else "characters"}/{cid}/{leaf}'
