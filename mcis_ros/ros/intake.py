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
Where a node takes its text messages: parse with the kind's parser, drop and count the bad.

Every subscription callback that receives a JSON message (or the tracked list) calls
:meth:`Intake.parse` with the one parser of that message kind (``core.interaction.wire``,
``balance.SceneSnapshot.from_json``, ``balance.RebalancePlan.from_json``). Only the parser's
ValueError is caught: the message is dropped, counted in the node's ``bad_messages`` and by
its reason (``dropped: <kind>: <reason>`` values on ``/diagnostics``), and logged at most every
5 s. Nothing a node receives makes it exit.
"""

from typing import Any, Callable, Dict, Optional, TypeVar

from mcis_ros.core.interaction.wire import MessageError, Rejections
from rclpy.node import Node

T = TypeVar('T')


class Intake:
    """Parse, drop and count the messages of one node (see the module docstring)."""

    def __init__(self, node: Node, stats: Dict[str, Any]):
        """Count into ``stats['bad_messages']`` and log on ``node``'s logger."""
        self.node = node
        self.stats = stats
        self.rejections = Rejections()

    def parse(self, parser: Callable[[str], T], text: str, what: str) -> Optional[T]:
        """Return ``parser(text)``, or None (dropped and counted) if it raises ValueError."""
        try:
            return parser(text)
        except ValueError as exc:
            self.drop(what, exc, what.split()[0])
            return None

    def drop(self, what: str, exc: ValueError, kind: str = 'message') -> None:
        """Count and log one dropped message (``kind`` where the error does not say it)."""
        self.stats['bad_messages'] = self.stats.get('bad_messages', 0) + 1
        self.rejections.count(exc, kind)
        self.node.get_logger().warn(f'ignoring {what}: {exc}', throttle_duration_sec=5.0)

    def refuse(self, kind: str, reason: str, detail: str = '') -> None:
        """Count and log a parsed message that does not fit the node's state."""
        self.drop(f'{kind} message', MessageError(kind, reason, detail))

    def values(self) -> Dict[str, int]:
        """Return the counts by reason, for the node's diagnostics values."""
        return self.rejections.values()
