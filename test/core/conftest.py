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

"""Shared fixtures of the pure-Python tests."""

from mcis_ros.core import paths
from mcis_ros.core.model.checkpoint import load_bundle
import pytest
import torch


@pytest.fixture(scope='session')
def shipped_bundle():
    """Return the shipped model (one load per session), or skip where it is not shipped."""
    try:
        bundle = load_bundle(paths.find(paths.DEFAULT_MODEL))
    except FileNotFoundError:
        pytest.skip('no shipped model (mcis_ros/assets/weights/model.*)')
    torch.set_num_threads(1)
    return bundle
