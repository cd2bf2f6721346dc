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
A joint-state latency probe: a process of its own that subscribes like an avatar controller.

``python -m mcis_ros.ros.probe --namespace mcis --ids c0,c8 --out FILE.npy`` subscribes
(raw; the stream QoS with a deep queue) to ``characters/<id>/joint_states`` of each id and
records, per message, ``(header.stamp, middleware receive time, callback time)`` in ns since
the epoch (the receive time is rmw's ``received_timestamp`` from the message info). It stops
on SIGINT/SIGTERM, when the process that started it is gone, or after ``--max-seconds`` and
writes an (M, 3) int64 array. ``mcis bench live`` runs it next to the graph: the synthesis
node stamps each frame with its due time, so the columns give the delivery latency
(receive - stamp) and what a subscriber's callback sees (callback - stamp). ``--priority N``
runs the whole probe on ``SCHED_FIFO`` priority N (set before the middleware starts, so its
receive threads have it too), as a real-time controller would run; where that is refused it
says so and exits with status 3.
"""

import argparse
import os
import signal
import struct
import sys
import threading
import time
from typing import List, Optional

from mcis_ros.core.processes import set_fifo
import numpy as np


def stamp_ns(data: bytes) -> Optional[int]:
    """Return ``header.stamp`` (ns) of serialized CDR bytes of a stamped message, or None."""
    if len(data) < 12:
        return None
    fmt = '<iI' if data[1] == 1 else '>iI'
    sec, nsec = struct.unpack_from(fmt, data, 4)
    return sec * 1_000_000_000 + nsec


def _save_atomically(path: str, rows: np.ndarray) -> None:
    """Write ``rows`` to ``path`` whole: a reader never sees a half-written file."""
    part = f'{path}.part'
    with open(part, 'wb') as f:
        np.save(f, rows)
    os.replace(part, path)


def main(argv: Optional[List[str]] = None) -> int:
    """Run the probe (see the module docstring)."""
    p = argparse.ArgumentParser(prog='python -m mcis_ros.ros.probe', description=__doc__)
    p.add_argument('--namespace', default='mcis')
    p.add_argument('--ids', required=True, help='comma-separated character ids')
    p.add_argument('--out', required=True, help='output .npy')
    p.add_argument('--max-seconds', type=float, default=3600.0)
    p.add_argument('--priority', type=int, default=0,
                   help='SCHED_FIFO priority of the probe (1-99; 0: normal scheduling)')
    args = p.parse_args(argv)
    if not 0 <= args.priority <= 99:
        p.error(f'--priority {args.priority}: must be in [0, 99]')
    ids = [c for c in args.ids.split(',') if c]
    if not ids:
        p.error('--ids names no character')

    refused = set_fifo(args.priority) if args.priority else None
    if refused:
        print(f'probe: SCHED_FIFO {args.priority} refused ({refused})', file=sys.stderr)
        return 3
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    from mcis_ros.ros import qos, topics

    rows: List[tuple] = []
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    context = rclpy.Context()
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('mcis_latency_probe', namespace=f'/{args.namespace}',
                             context=context)

    def on_state(data: bytes, info) -> None:
        now = time.time_ns()
        stamp = stamp_ns(data)
        if stamp is not None:
            rows.append((stamp, int(info['received_timestamp']), now))

    for cid in ids:
        # A deep reader queue: a probe that falls behind must show it as latency, not drop
        # the late samples unmeasured (the stream itself is depth 1).
        node.create_subscription(JointState, topics.character(cid, 'joint_states'), on_state,
                                 qos.stream(depth=100), raw=True)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    deadline = time.monotonic() + args.max_seconds
    parent = os.getppid()  # a probe whose benchmark was killed must not load the next one
    try:
        while not stop.is_set() and time.monotonic() < deadline and os.getppid() == parent:
            executor.spin_once(timeout_sec=0.1)
    except ExternalShutdownException:
        pass
    finally:
        _save_atomically(args.out, np.array(rows, dtype=np.int64).reshape(-1, 3))
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
    return 0


if __name__ == '__main__':
    sys.exit(main())
