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


"""The stream messages from joint values to bytes: plain rclpy vs. the pre-serialized writers."""

import statistics
import time
from typing import Dict

from mcis_ros.bench import BenchError
from mcis_ros.core.config import VisualizerConfig
from mcis_ros.core.motion.urdf import joint_state_names
from mcis_ros.ros import conversions as conv
from mcis_ros.ros import markers
from mcis_ros.ros.serialized import JointStateBytes, TrajectoryBytes
import numpy as np
from rclpy.serialization import serialize_message


def message_timing(repeats: int) -> Dict[str, object]:
    """Return median microseconds of plain vs. pre-serialized stream messages."""
    names = joint_state_names('c0/')
    rng = np.random.default_rng(0)
    row, clip = rng.normal(size=len(names)), rng.normal(size=(30, len(names)))
    state = conv.joint_state(names, row, 0, 'world')
    fast_state, fast_clip = JointStateBytes(names, 'world'), TrajectoryBytes(
        names, 30, 30.0, 'world')
    cases = {
        'joint_state_plain_us': lambda: serialize_message(
            conv.update_joint_state(state, row, 123, 'world')),
        'joint_state_preserialized_us': lambda: fast_state.serialize(row, 123),
        'trajectory_plain_us': lambda: serialize_message(
            conv.joint_trajectory(names, clip, 123, 30.0, 'world')),
        'trajectory_preserialized_us': lambda: fast_clip.serialize(clip, 123),
    }
    # One marker update of 64 characters in 16 clusters, labels, partner lines and outlines
    # on (the visualizer's defaults): plain MarkerArray vs. the CDR writer.
    ids = [f'c{i}' for i in range(64)]
    view = markers.SceneView(ids, rng.normal(size=(64, 22, 3)), [False] * 64,
                             {c: i for i, c in enumerate(ids)},
                             {ids[i]: ids[i ^ 1] for i in range(64)},
                             {k: ids[4 * k:4 * k + 4] for k in range(16)})
    cfg = VisualizerConfig()
    plain_builder, fast_builder = markers.MarkerBuilder(1.0), markers.MarkerBuilder(1.0)
    for _ in range(2):
        fast_builder.serialize(view, cfg, 123)
    if fast_builder.fallback:
        raise BenchError(f'marker CDR writer refused: {fast_builder.fallback}')
    cases['markers64_plain_us'] = lambda: serialize_message(
        plain_builder.build(view, cfg, 123))
    cases['markers64_cdr_us'] = lambda: fast_builder.serialize(view, cfg, 123)
    out: Dict[str, object] = {}
    for key, fn in cases.items():
        n = repeats if 'joint_state' in key else max(1, repeats // 20)
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            fn()
            times.append((time.perf_counter() - t0) * 1e6)
        out[key] = round(statistics.median(times), 2)
    out['repeats'] = repeats
    return out
