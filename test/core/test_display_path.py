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

"""Generated documents name files relative to the repo, never by a machine's absolute path."""

from pathlib import Path

from mcis_ros.bench.markdown import display_path


def test_paths_inside_the_package_are_relative_and_others_keep_only_their_name(tmp_path):
    root = Path(__file__).resolve().parents[2]
    assert display_path(root / 'mcis_ros' / 'assets' / 'weights' / 'model') == \
        'mcis_ros/assets/weights/model'
    outside = tmp_path / 'elsewhere' / 'model'
    assert display_path(outside) == 'model'
