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


"""Errors that a library call reports to its user: the ``mcis`` command prints them as one line."""


class UserError(Exception):
    """A user-facing error (bad input, a missing file): one line of text, exit code 2."""


class SceneError(ValueError):
    """A request the interaction scene cannot carry out; the scene is unchanged when raised."""
