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
The clustering node: answers every scene snapshot with its rebalance plan.

Step 2 of the per-clip loop in docs/ros_interfaces.md: each ``scene_state`` (JSON
``balance.SceneSnapshot``, ``clip`` = n) is answered on the latched ``clusters`` topic with
``balance.plan_rebalance(snapshot, scene)`` (JSON ``balance.RebalancePlan``, ``clip`` = n),
the same function the synthesis node falls back to. Parameters are the ``SceneConfig`` fields
under ``scene.``, named as on the synthesis node so one YAML section serves both. The node is
stateless: the snapshot carries the previous clusters, so a restart loses nothing.
"""

import time
from typing import List, Optional

from diagnostic_msgs.msg import DiagnosticArray
from mcis_ros.core.config import SceneConfig
from mcis_ros.core.interaction.balance import plan_rebalance, RebalancePlan, SceneSnapshot
from mcis_ros.ros import conversions as conv
from mcis_ros.ros import qos, topics
from mcis_ros.ros.intake import Intake
from mcis_ros.ros.params import ConfigParameters
from mcis_ros.ros.spin import run_node
from rclpy.node import Node
from std_msgs.msg import String


class ClusteringNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('clustering', **kwargs)
        self.scene_params = ConfigParameters(self, SceneConfig(), prefix='scene.')
        self.stats = {'plans': 0, 'bad_messages': 0}
        self.intake = Intake(self, self.stats)
        self.last_plan: Optional[RebalancePlan] = None
        self.last_characters = 0
        self.last_virtual = 0
        self.last_compute_ms = 0.0
        self.cluster_pub = self.create_publisher(String, topics.CLUSTERS, qos.latched())
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self.create_subscription(String, topics.SCENE_STATE, self._on_scene_state, qos.events())
        self.create_timer(1.0, self._diagnostics)

    def _on_scene_state(self, msg: String) -> None:
        """Compute and publish the plan of one snapshot; count and skip a malformed one."""
        t0 = time.perf_counter()
        snap = self.intake.parse(SceneSnapshot.from_json, msg.data, 'scene_state message')
        if snap is None:
            return
        plan = plan_rebalance(snap, self.scene_params.config)
        self.cluster_pub.publish(conv.string(plan.to_json()))
        self.last_compute_ms = (time.perf_counter() - t0) * 1000.0
        self.last_plan = plan
        spawned = sum(len(g) for g, _ in plan.spawn)
        virtual = sum(s.virtual for c, s in snap.characters.items() if c not in plan.drop)
        self.last_characters = len(snap.characters) - len(plan.drop) + spawned
        self.last_virtual = virtual + spawned
        self.stats['plans'] += 1

    def _diagnostics(self) -> None:
        plan = self.last_plan
        values = dict(self.stats, **self.intake.values(), clip=plan.clip if plan else -1,
                      clusters=len(plan.clusters) if plan else 0,
                      characters=self.last_characters, virtual=self.last_virtual,
                      last_compute_ms=round(self.last_compute_ms, 3))
        self.diag_pub.publish(conv.diagnostics(
            self.get_clock().now().to_msg(), 'clustering', 'ok',
            f'{values["clusters"]} clusters, {self.last_characters} characters', values))


def main(args: Optional[List[str]] = None) -> int:
    """Run the clustering node until shut down."""
    return run_node(ClusteringNode, 'clustering', args=args)


if __name__ == '__main__':
    raise SystemExit(main())
