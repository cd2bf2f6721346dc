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
Measurement and reports: timings of the parts and of the live graph, and the documents.

``timing`` (model, training, backends, planner, scene steps, the machine), ``messages``
(stream message serialization, needs ROS), ``live`` (the real node graph under the scene
runner), ``report`` (``docs/performance.md``), ``docs`` (``docs/model.md``,
``docs/interaction.md``), ``paper`` (``docs/results.md``), ``markdown`` (tables and
hand-written sections of the generated documents).
"""

from mcis_ros.core.errors import UserError

STEPS_TABLE = (2, 4, 6, 8, 10, 16, 25, 50)  # DDIM step counts of the steps/quality table
SIZES = (4, 8, 16, 32, 64, 128, 256)        # characters of the scene and live tables
BACKEND_PAIRS = (2, 8, 32, 64, 128)         # batches of pairs of the backend table


class BenchError(UserError):
    """A benchmark that cannot run: a missing model or package, a failed live run."""
