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
``mcis bench robustness``: a seeded, time-bounded fuzz run of bad inputs against the live graph.

The scene runner (:mod:`mcis_ros.ros.runner`) starts and supervises the four nodes as ``mcis
scene`` does; a latency probe (:mod:`mcis_ros.ros.probe`, started as ``mcis bench live``
starts it) takes c0's joint states. After the warm-up a fuzzer (a node of its own, in a
private context) sends bad inputs (:mod:`mcis_ros.bench.bad_inputs`) at a steady rate on
thirteen channels (twelve with ``--source trajectory`` or ``joint_states``), each with a
generator seeded from ``--seed`` and the channel's name, taken in turn:

- the synthesis node's services (two channels: two requests in flight at a time, beside the
  node's own parameter channel): ``add_character`` with ids that are
  not character ids, non-string ids, duplicates of real and of virtual ids, bad spawn poses
  (inf, nan, 1e308, beyond ``scene.spawn_radius_m``, incomplete, not numbers), value types that
  are no ``ParameterType`` and unknown parameters; ``remove_character`` with unknown, invalid
  and virtual ids;
- ``set_parameters`` (and ``set_parameters_atomically``) of each node (one request in flight
  per node) on its writable parameters: value types that are no ``ParameterType``, wrong
  types; for numbers inf and nan, +-1e308 (an integer: +-2^63, where its range ends on that
  side) and values beyond the descriptor's range; for strings a value near one of the
  choices but none of them (``virtual``: ``'GHOST'``, ``'ghost '``, ``''`` ...), blanks where
  one must not be blank; and 2-4 such values in one request (``param_several``);
- each JSON topic the nodes take (``scene_state``, ``clusters``, ``decisions``,
  ``characters/tracked``, ``skeletons``): ``[]``, ``1e999``, non-JSON and lists beyond the
  limits (a spoofed tracked list of 3000 ids, 5000 groups, 5000 decisions, 5000 skeletons),
  then the texts of
  :func:`mcis_ros.core.interaction.fuzz.fuzz_texts` (the generator of
  ``test/core/test_wire.py``) that the topic's parser refuses; one per topic every 0.2 s
  (0.3 s on a latched one, and then only where no message of the graph's own follows it
  closely: a depth-1 reader keeps one of two messages that arrive together; see
  :data:`CLIP_MIDDLE_S`);
- ``clip_roots`` (``trajectory_msgs/MultiDOFJointTrajectory``, sent and read as serialized
  bytes): well-formed messages with bad content (no ids, more than a message may have,
  duplicate or empty ids, one point, non-finite poses, rotations that are no unit
  quaternions, points not increasing in time), then the bytes of a real one truncated,
  overwritten, grown or replaced by noise, where the planner's reader refuses them
  (:func:`mcis_ros.bench.bad_inputs.roots_inputs`); one every 0.2 s;
- ``clip_motion`` (``trajectory_msgs/JointTrajectory``, the same way): no names, names that
  are not 69 joints of a valid id in order, an id twice, points without one position per
  name, non-finite values, times not increasing, no points, more ids than a message may hold,
  then mutated bytes of a real one (:func:`mcis_ros.bench.bad_inputs.motion_inputs`);
- with ``--source trajectory`` or ``joint_states`` (the visualizer's ``source``: it then
  subscribes to that topic of each character, and not to ``clip_motion`` and ``skeletons``,
  which are not sent then), c1's ``trajectory`` or ``joint_states``: too
  few or too many positions, names that are not c1's, non-finite values, no points, times
  that go back (:func:`mcis_ros.bench.bad_inputs.character_inputs`; serialized messages,
  since the visualizer's subscriptions are typed); a joint state only 2-10 ms after one of
  the stream's (:data:`FRAME_AFTER_S`).

Valid joins and leaves run meanwhile (the runner's join and leave events, every 20 s). The
record counts per input kind what was sent, refused, taken (``unrefused``: a bad request
answered as successful) and unanswered; per node the messages it should have dropped (sent
on the topics it subscribes to, from the graph) against the growth of its ``bad_messages``
on ``/diagnostics``; crashes (node exits, and the synthesis node's worker or stream process
reported stopped) and restarts; the valid requests that failed; the joint-state stream's
messages per 1 s window at the probe after the warm-up (its minimum) and the underruns.
"""

import math
import os
from pathlib import Path
import random
import tempfile
import threading
import time
from typing import Any, Callable, Dict, Iterator, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from mcis_ros.bench import BenchError
from mcis_ros.bench.bad_inputs import (
    all_kinds, fuzzed_topics, id_param, LATCHED, message_kind, parameter_inputs, ParamInfo,
    SceneIds, service_requests, SOURCES, topic_texts)
from mcis_ros.bench.live import pct, probe_rows, run_probed, start_probes
from mcis_ros.ros import runner as scene_runner
from mcis_ros.ros import topics
from mcis_ros.ros.param_file import node_leaves
from mcis_ros.ros.params import INT64_MAX, INT64_MIN
from mcis_ros.ros.spin import background_node
import numpy as np
from rcl_interfaces.msg import Parameter
from rcl_interfaces.srv import DescribeParameters, SetParameters, SetParametersAtomically
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

NAMESPACE = 'mcis'
MIN_RATE_HZ = 29.0          # the target: joint states per 1 s window at a subscriber
SETTLE_S = 8.0              # the run's last seconds: no input; the drop counters catch up
ANSWER_TIMEOUT_S = 20.0     # a request unanswered this long counts as unanswered
TOPIC_GAP_S = 0.2           # between two texts on one topic (a latched one: 0.3 s)
# A latched topic's reader keeps one message (depth 1): a text of ours that the graph's own
# message follows before the node took it is lost, not dropped. So the clusters texts go out
# in the middle of a clip, 0.35-0.65 s after a scene state (the clustering node answers each
# within cluster_timeout_s), and neither latched topic takes a text just before or after a
# valid join or leave (the synthesis node publishes the plan at once; the tracked list
# changes at a clip within lookahead_clips + 1 clips).
CLIP_MIDDLE_S = (0.35, 0.65)
LATCHED_QUIET_S = {topics.CLUSTERS: (0.3, 1.5), topics.TRACKED: (0.3, 4.5),
                   topics.SKELETONS: (0.3, 1.5)}
# A character's joint states (source joint_states): sent just after one of the stream's, so
# that the visualizer's depth-1 reader takes it before the next frame replaces it.
FRAME_AFTER_S = (0.002, 0.010)
VALID_PERIOD_S = 20.0       # a valid join, and its leave half a period later
EXAMPLES = 10               # unrefused inputs kept in the record
CLEANUP = 'cleanup'         # not an input: the leave of a wrongly taken join


# ---------------------------------------------------------------------- the counts
class _Tally:
    """Inputs by kind: sent, refused, unrefused (taken), unanswered; examples of the taken."""

    def __init__(self, source: str = 'clip_motion'):
        # a text's fate is in the drop counters of the nodes that take it (dropped_messages)
        self.kinds = {k: dict.fromkeys(('sent',) if k.startswith('msg_') else
                                       ('sent', 'refused', 'unrefused', 'unanswered'), 0)
                      for k in all_kinds(source)}
        self.examples: List[Dict[str, str]] = []

    def answer(self, kind: str, ok: Optional[bool], what: str, reason: str = '') -> None:
        """Count the answer to one request (``ok`` None: none came)."""
        row = self.kinds[kind]
        key = 'unanswered' if ok is None else 'unrefused' if ok else 'refused'
        row[key] += 1
        if ok and len(self.examples) < EXAMPLES:
            self.examples.append({'kind': kind, 'input': what[:300], 'answer': reason[:200]})


def _describe(params: List[Parameter]) -> str:
    """Return the parameters of a request in short (for the examples of the record)."""
    out = []
    for p in params:
        v = p.value
        value = {1: v.bool_value, 2: v.integer_value, 3: v.double_value, 4: v.string_value}.get(
            v.type, '...')
        out.append(f'{p.name}=<type {v.type}> {value!r}'[:80])
    return ', '.join(out)


class _Channel:
    """One stream of inputs: the next one when ready (a free slot, a topic's gap passed)."""

    def __init__(self, name: str, make: Iterator[Any], gap_s: float = 0.0):
        self.name = name
        self.make = make
        self.gap_s = gap_s
        self.last = -math.inf
        self.pending: Optional[Tuple[Any, float, str, str]] = None  # future, t, kind, what


class _Fuzzer:
    """The node that sends the bad inputs (a thread of the bench; see the module docstring)."""

    def __init__(self, seed: int, rate_hz: float, window: Tuple[float, float],
                 runner: scene_runner.SceneRunner, diags: '_Diagnostics',
                 spawn_radius_m: float, source: str = 'clip_motion'):
        self.seed = seed
        self.topics = fuzzed_topics(source)
        self.rate_hz = rate_hz
        self.window = window          # (start, stop) in runner seconds: inputs are sent inside
        self.runner = runner
        self.diags = diags
        self.scene = SceneIds()
        self.scene.spawn_radius_m = spawn_radius_m
        self.tally = _Tally(source)
        self.expected: Dict[str, int] = {}     # node: messages it should have dropped
        self.expected_kinds: Dict[str, Dict[str, int]] = {}   # node: {message kind: count}
        self.base_kinds: Dict[str, Dict[str, int]] = {}
        self.counted_kinds: Dict[str, Dict[str, int]] = {}
        self.subscribers: Dict[str, List[str]] = {}
        self.base: Dict[str, int] = {}
        self.counted: Dict[str, Optional[int]] = {}
        self.last_real: Dict[str, float] = {}  # topic: monotonic time of the graph's own
        self.event_times: List[float] = []     # monotonic times of the valid joins and leaves
        self.parameters: Dict[str, List[str]] = {}   # node: the parameters fuzzed
        self.sent_s: Tuple[float, float] = (0.0, 0.0)
        self.skipped = 0                       # ticks where no channel was ready
        self.error: Optional[str] = None
        self.done_at: Dict[int, float] = {}    # id(future): when its answer came
        self.answer_ms: Dict[str, List[float]] = {'services': [], 'parameters': []}
        self.kind_ms: Dict[str, List[float]] = {}   # service requests: input kind: answer ms

    # -------------------------------------------------------------- the thread
    def run(self) -> None:
        """Wait for the warm-up, send until the window ends, then let the counters settle."""
        try:
            while self.runner.t0 is None or self.runner.elapsed() < self.window[0] - 5.0:
                if self.runner.stop_event.wait(0.1):
                    return
            self._session()
        except Exception as exc:  # noqa: B902 - a bench that cannot fuzz says why and stops
            self.error = f'{type(exc).__name__}: {exc}'
            self.runner.stop('fuzzer failed')

    def _session(self) -> None:
        with background_node('mcis_fuzz', f'/{NAMESPACE}') as node:
            self._fuzz(node)

    def _fuzz(self, node) -> None:
        for topic, (_, profile, kind) in self.topics.items():
            node.create_subscription(kind, topic, self._watcher(topic), profile(),
                                     raw=kind is not String)
        pubs = {t: node.create_publisher(kind, t, profile())
                for t, (_, profile, kind) in self.topics.items()}
        services = {'add': node.create_client(SetParameters, topics.ADD_CHARACTER),
                    'remove': node.create_client(SetParameters, topics.REMOVE_CHARACTER)}
        setters = {n: (node.create_client(SetParameters, f'{n}/set_parameters'),
                       node.create_client(SetParametersAtomically,
                                          f'{n}/set_parameters_atomically'))
                   for n in scene_runner.NODES}
        for client in list(services.values()) + [c for pair in setters.values() for c in pair]:
            if not client.wait_for_service(timeout_sec=30.0):
                raise BenchError(f'service {client.srv_name} not available')
        params = {n: self._writable(node, n) for n in scene_runner.NODES}
        self.parameters = {n: sorted(p.name for p in params[n]) for n in params}
        t0 = self.runner.t0
        self.scene.busy = [(t0 + at - 1.0, t0 + at + 3.0) for at, _, _ in self.runner.events]
        self.event_times = [t0 + at for at, _, _ in self.runner.events]
        while self.runner.elapsed() < self.window[0]:
            if self.runner.stop_event.wait(0.1):
                return
        self._subscribers(node)
        missing = self.diags.wait_all(scene_runner.NODES, 15.0)
        if missing:
            raise BenchError(f'no diagnostics from {", ".join(missing)}')
        self.base = {n: self.diags.bad(n) for n in scene_runner.NODES}
        self.base_kinds = {n: self.diags.reasons(n) for n in scene_runner.NODES}
        self.expected = dict.fromkeys(scene_runner.NODES, 0)

        def rng(channel: str) -> random.Random:
            return random.Random(f'{self.seed}:{channel}')
        # two service channels: two requests in flight to the synthesis node at a time
        channels = [_Channel(name, service_requests(rng(name), self.scene))
                    for name in ('services', 'services:2')]
        for n in scene_runner.NODES:
            if params[n]:
                channels.append(_Channel(f'params:{n}', parameter_inputs(rng(n), params[n])))
        for t in self.topics:
            channels.append(_Channel(f'topic:{t}', topic_texts(rng(t), t),
                                     TOPIC_GAP_S * (1.5 if t in LATCHED else 1.0)))
        start = time.monotonic()
        self.sent_s = (self.runner.elapsed(), self.runner.elapsed())
        tick, turn = start, 0
        while self.runner.elapsed() < self.window[1] and not self.runner.stop_event.is_set():
            now = time.monotonic()
            if now < tick:
                time.sleep(min(tick - now, 0.05))
                continue
            tick = max(tick + 1.0 / self.rate_hz, now - 1.0)
            for i in range(len(channels)):
                ch = channels[(turn + i) % len(channels)]
                if self._ready(ch, now):
                    turn = (turn + i + 1) % len(channels)
                    self._send(ch, now, services, setters, pubs)
                    break
            else:
                self.skipped += 1
        self.sent_s = (self.sent_s[0], self.runner.elapsed())
        # the answers still to come, then the drop counters (diagnostics come once a second)
        deadline = time.monotonic() + ANSWER_TIMEOUT_S
        while any(ch.pending for ch in channels) and time.monotonic() < deadline:
            for ch in channels:
                self._ready(ch, time.monotonic())
            time.sleep(0.05)
        for ch in channels:
            if ch.pending:
                self._ready(ch, math.inf)
        end = self.runner.t0 + self.runner.duration_s - 1.5
        while time.monotonic() < end and not self.runner.stop_event.is_set():
            if all(self.diags.bad(n) - self.base[n] >= self.expected[n] for n in self.base):
                time.sleep(1.5)  # one more diagnostics round: nothing counted twice
                break
            time.sleep(0.1)
        self.counted = {n: self.diags.bad(n) - self.base[n] for n in self.base}
        for n in self.base:
            now = self.diags.reasons(n)
            self.counted_kinds[n] = {k: v - self.base_kinds[n].get(k, 0) for k, v in now.items()
                                     if v != self.base_kinds[n].get(k, 0)}

    # -------------------------------------------------------------- setup
    def _watcher(self, topic: str) -> Callable[[Any], None]:
        parser, _, kind = self.topics[topic]

        def on_message(msg) -> None:  # a String, or the bytes of another message
            try:
                value = parser(msg.data if kind is String else msg)
            except ValueError:
                return  # one of ours
            self.last_real[topic] = time.monotonic()
            if topic == topics.SCENE_STATE:
                chars = value.characters
                self.scene.update(sorted(c for c, s in chars.items() if not s.virtual),
                                  sorted(c for c, s in chars.items() if s.virtual))
        return on_message

    def _call(self, client, request, timeout: float = 10.0):
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        if not future.done():
            client.remove_pending_request(future)
            raise BenchError(f'no answer from {client.srv_name} within {timeout:g} s')
        return future.result()

    def _writable(self, node, name: str) -> List[ParamInfo]:
        """Return the node's writable parameters (numbers with their ranges, strings, bools)."""
        leaves = node_leaves(name)
        kinds = {k: leaf.kind for k, leaf in leaves.items()
                 if leaf.kind in (float, int, str, bool)}
        client = node.create_client(DescribeParameters, f'{name}/describe_parameters')
        if not client.wait_for_service(timeout_sec=30.0):
            raise BenchError(f'service {client.srv_name} not available')
        names = sorted(kinds)
        described = self._call(client, DescribeParameters.Request(names=names)).descriptors
        out = []
        for key, d in zip(names, described):
            if d.read_only:
                continue
            if kinds[key] in (str, bool):
                spec = leaves[key].spec
                out.append(ParamInfo(key, kinds[key], choices=spec.choices,
                                     non_empty=spec.non_empty))
            elif kinds[key] is float and d.floating_point_range:
                r = d.floating_point_range[0]
                out.append(ParamInfo(key, float, r.from_value, r.to_value))
            elif kinds[key] is float:
                out.append(ParamInfo(key, float, -math.inf, math.inf))
            elif d.integer_range:
                r = d.integer_range[0]
                out.append(ParamInfo(key, int, r.from_value, r.to_value))
            else:
                out.append(ParamInfo(key, int, INT64_MIN, INT64_MAX))
        node.destroy_client(client)
        return out

    def _subscribers(self, node) -> None:
        """Find which of the four nodes take each topic (the graph's subscriptions)."""
        for topic in self.topics:
            full = f'/{NAMESPACE}/{topic}'
            names = sorted({i.node_name for i in node.get_subscriptions_info_by_topic(full)
                            if i.node_name in scene_runner.NODES
                            and i.node_namespace == f'/{NAMESPACE}'})
            if not names:
                raise BenchError(f'no node of the graph subscribes to {full}')
            self.subscribers[topic] = names

    # -------------------------------------------------------------- sending
    def _ready(self, ch: _Channel, now: float) -> bool:
        """Take a channel's answer if it came; return whether it can send now."""
        if ch.pending is not None:
            future, t, kind, what = ch.pending
            if future.done():
                ch.pending = None
                done = self.done_at.pop(id(future), now)
                if kind != CLEANUP:
                    group = 'services' if ch.name.startswith('services') else 'parameters'
                    self.answer_ms[group].append((min(done, now) - t) * 1000.0)
                    if group == 'services':
                        self.kind_ms.setdefault(kind, []).append((min(done, now) - t) * 1000.0)
                self._answered(kind, what, future.result())
            elif now - t > ANSWER_TIMEOUT_S:
                ch.pending = None
                if kind != CLEANUP:
                    self.tally.answer(kind, None, what)
            else:
                return False
        if ch.name.startswith('topic:'):
            topic = ch.name[len('topic:'):]
            if now - ch.last < ch.gap_s:
                return False
            if topic in LATCHED:
                before, after = LATCHED_QUIET_S[topic]
                if now - self.last_real.get(topic, -math.inf) < before or \
                        any(at - before <= now <= at + after for at in self.event_times):
                    return False
            if topic == topics.CLUSTERS:
                since = now - self.last_real.get(topics.SCENE_STATE, -math.inf)
                if not CLIP_MIDDLE_S[0] <= since <= CLIP_MIDDLE_S[1]:
                    return False
            if topic.endswith('/joint_states'):
                since = now - self.last_real.get(topic, -math.inf)
                if not FRAME_AFTER_S[0] <= since <= FRAME_AFTER_S[1]:
                    return False
        return True

    def _answered(self, kind: str, what: str, response) -> None:
        if kind == CLEANUP:
            return
        if isinstance(response, SetParametersAtomically.Response):
            results = [response.result]
        else:
            results = list(response.results)
        if kind.startswith('param_'):  # one result per parameter: any taken is unrefused
            ok = any(r.successful for r in results)
        else:
            ok = bool(results) and all(r.successful for r in results)
        reason = '; '.join(r.reason for r in results)
        self.tally.answer(kind, ok, what, reason)
        if ok and kind.startswith('add') and reason.startswith('id='):
            self.scene.cleanups.append(reason[3:])

    def _send(self, ch: _Channel, now: float, services, setters, pubs) -> None:
        ch.last = now
        if ch.name.startswith('services') and self.scene.cleanups:
            # not an input: a wrongly taken join leaves again (it was counted when taken)
            params = [id_param(self.scene.cleanups.pop(0))]
            ch.pending = (services['remove'].call_async(SetParameters.Request(parameters=params)),
                          now, CLEANUP, '')
            return
        if ch.name.startswith('services'):
            kind, target, params = next(ch.make)
            request = SetParameters.Request(parameters=params)
            ch.pending = (services[target].call_async(request), now, kind,
                          f'{target}_character({_describe(params)})')
        elif ch.name.startswith('params:'):
            node = ch.name[len('params:'):]
            kind, atomic, params = next(ch.make)
            if atomic:
                future = setters[node][1].call_async(
                    SetParametersAtomically.Request(parameters=params))
            else:
                future = setters[node][0].call_async(SetParameters.Request(parameters=params))
            ch.pending = (future, now, kind, f'{node}: {_describe(params)}')
        else:
            topic = ch.name[len('topic:'):]
            payload = next(ch.make)
            pubs[topic].publish(String(data=payload) if self.topics[topic][2] is String
                                else payload)
            for n in self.subscribers[topic]:
                self.expected[n] += 1
                by_kind = self.expected_kinds.setdefault(n, {})
                leaf = topic.rsplit('/', 1)[-1]
                by_kind[leaf] = by_kind.get(leaf, 0) + 1
            kind = message_kind(topic)
        self.tally.kinds[kind]['sent'] += 1
        if ch.pending is not None:
            key = id(ch.pending[0])
            ch.pending[0].add_done_callback(
                lambda _: self.done_at.__setitem__(key, time.monotonic()))


class _Diagnostics:
    """Each node's ``bad_messages`` (kept over a restart) and the synthesis node's health."""

    def __init__(self):
        self.lock = threading.Lock()
        self.latest: Dict[str, Dict[str, str]] = {}
        self.folded: Dict[str, Dict[str, int]] = {}
        self.stopped: Dict[str, int] = {'worker': 0, 'stream': 0}
        self.synthesis_marks: Dict[str, Dict[str, str]] = {}

    def on_message(self, topic: str, data: bytes, elapsed: float, window: Tuple[float, float]):
        """Take one ``/diagnostics`` message (the runner's on_message hook)."""
        for status in deserialize_message(data, DiagnosticArray).status:
            if not status.name.startswith('mcis: '):
                continue
            node = status.name[len('mcis: '):]
            values = {kv.key: kv.value for kv in status.values}
            with self.lock:
                old = self.latest.get(node, {})
                fold = self.folded.setdefault(node, {})
                for key in ('bad_messages', 'underruns'):
                    before, now = _int(old.get(key)), _int(values.get(key))
                    if now < before:  # a restarted node counts from zero
                        fold[key] = fold.get(key, 0) + before
                self.latest[node] = values
                if node == 'synthesis':
                    for flag, name in (('worker_alive', 'worker'), ('stream_alive', 'stream')):
                        if values.get(flag) == 'False' and old.get(flag) != 'False':
                            self.stopped[name] += 1
                    if elapsed >= window[0]:
                        self.synthesis_marks.setdefault('start', values)
                        if elapsed <= window[1] + 1.5:
                            self.synthesis_marks['end'] = values

    def total(self, node: str, key: str) -> int:
        """Return a counter of a node, over its restarts."""
        with self.lock:
            return self.folded.get(node, {}).get(key, 0) + \
                _int(self.latest.get(node, {}).get(key))

    def reasons(self, node: str) -> Dict[str, int]:
        """Return a node's dropped messages by kind (its ``dropped: <kind>: ...`` values)."""
        with self.lock:
            values = dict(self.latest.get(node, {}))
        out: Dict[str, int] = {}
        for key, value in values.items():
            if key.startswith('dropped: '):
                kind = key[len('dropped: '):].split(':', 1)[0]
                out[kind] = out.get(kind, 0) + _int(value)
        return out

    def bad(self, node: str) -> int:
        """Return the messages a node has dropped (its ``bad_messages``, over restarts)."""
        return self.total(node, 'bad_messages')

    def wait_all(self, nodes, timeout: float) -> List[str]:
        """Wait for a status of every node; return those still missing."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                missing = [n for n in nodes if n not in self.latest]
            if not missing:
                return []
            time.sleep(0.1)
        return missing


def _int(text: Optional[str]) -> int:
    try:
        return int(text or 0)
    except ValueError:
        return 0


def _valid_events(warmup_s: float, stop_s: float) -> List[Tuple[float, str, Optional[str]]]:
    """Return the valid joins and leaves: one pair every VALID_PERIOD_S inside the window."""
    events = []
    k, at = 0, warmup_s + 2.0
    while at + VALID_PERIOD_S / 2 <= stop_s:
        cid = f'fz_valid_{k}'
        events += [(at, 'join', cid), (at + VALID_PERIOD_S / 2, 'leave', cid)]
        k, at = k + 1, at + VALID_PERIOD_S
    return events


def rate_windows(rows: np.ndarray, t0: float, window: Tuple[float, float]) -> np.ndarray:
    """Return the messages per whole 1 s window of ``window`` (runner seconds) at the probe."""
    n = int(window[1] - window[0])
    if n <= 0:
        return np.zeros(0, np.int64)
    epoch_offset_ns = time.time_ns() - time.monotonic_ns()
    start_ns = int((t0 + window[0]) * 1e9) + epoch_offset_ns
    idx = (rows[:, 2] - start_ns) // 1_000_000_000 if len(rows) else np.zeros(0, np.int64)
    idx = idx[(idx >= 0) & (idx < n)]
    return np.bincount(idx.astype(np.int64), minlength=n)


def robustness_bench(seed: int, duration_s: int, warmup_s: int, characters: int,
                     rate_hz: float, source: str = 'clip_motion') -> Dict[str, object]:
    """Run the graph, fuzz it (see the module docstring) and return the record."""
    if duration_s - warmup_s < SETTLE_S + 5.0:
        raise BenchError(f'--duration {duration_s}: leaves less than {SETTLE_S + 5.0:g} s '
                         f'after --warmup {warmup_s}')
    if source not in SOURCES:
        raise BenchError(f'--source {source!r}: one of {", ".join(SOURCES)}')
    if source != 'clip_motion' and characters < 2:
        raise BenchError(f'--source {source} fuzzes the {source} of c1: needs --characters '
                         f'2 or more, got {characters}')
    params_file, overrides, resolved = scene_runner.configure(
        namespace=NAMESPACE, characters=characters, seed=seed,
        parameters=[('visualizer', 'source', source)])
    fps = float(resolved['synthesis']['fps'])
    window = (float(warmup_s), float(duration_s) - SETTLE_S)
    diags = _Diagnostics()
    events = _valid_events(warmup_s, window[1])
    load_start = os.getloadavg()
    holder: Dict[str, scene_runner.SceneRunner] = {}

    def accept(topic: str) -> bool:
        if topic.endswith('/joint_states'):
            return topic.split('/')[-2] == 'c0'  # until the first: the start of streaming
        return topic == topics.DIAGNOSTICS or topic.endswith(topics.TRACKED)

    def on_message(topic: str, type_name: str, data: bytes, t_ns: int) -> None:
        runner = holder.get('runner')
        if runner is None or runner.t0 is None:
            return
        if topic.endswith('/joint_states'):
            runner.drop_topic(topic)  # the probe takes the joint states
        elif topic == topics.DIAGNOSTICS:
            diags.on_message(topic, data, runner.elapsed(), (warmup_s, duration_s))

    with tempfile.TemporaryDirectory(prefix='mcis_fuzz_') as tmp:
        overrides_file = scene_runner.write_overrides(overrides, NAMESPACE, Path(tmp), resolved)
        runner = scene_runner.SceneRunner(
            params_file, overrides_file, NAMESPACE, scene_runner.NODES, float(duration_s),
            events, None, 300.0, 3, fps, on_message=on_message, topic_filter=accept)
        holder['runner'] = runner
        fuzzer = _Fuzzer(seed, rate_hz, window, runner, diags,
                         float(resolved['synthesis']['scene.spawn_radius_m']), source)
        thread = threading.Thread(target=fuzzer.run, name='mcis-fuzz', daemon=True)
        probes = start_probes(NAMESPACE, ['c0'], Path(tmp), duration_s, 0)
        thread.start()
        summary = run_probed(runner, probes)
        thread.join(timeout=ANSWER_TIMEOUT_S + 10.0)
        rows = probe_rows(probes, 'normal', runner.t0, (warmup_s, duration_s))
    if fuzzer.error:
        raise BenchError(f'the fuzzer failed: {fuzzer.error}')
    if runner.t0 is None:
        raise BenchError(f'the graph did not stream: {summary.get("error")}')
    return _record(seed, duration_s, warmup_s, characters, rate_hz, source, fuzzer, diags,
                   summary,
                   rate_windows(rows if rows is not None else np.zeros((0, 3), np.int64),
                                runner.t0, (warmup_s, duration_s)),
                   (load_start, os.getloadavg()))


def _record(seed, duration_s, warmup_s, characters, rate_hz, source, fuzzer: _Fuzzer,
            diags: _Diagnostics, summary, windows: np.ndarray, loads) -> Dict[str, object]:
    """Return the bench record from what the run kept."""
    crashes_by_node = {}
    for name, n in summary['nodes'].items():
        codes = list(n['exit_codes'])
        # every exit but the last (the stop), and the last too unless it was a clean stop
        crashes_by_node[name] = len(codes[:-1]) + (
            1 if codes and codes[-1] not in scene_runner.CLEAN_EXITS else 0)
    crashes_by_node['synthesis/worker'] = diags.stopped['worker']
    crashes_by_node['synthesis/stream'] = diags.stopped['stream']
    restarts = {name: n['restarts'] for name, n in summary['nodes'].items()}
    kinds = fuzzer.tally.kinds
    requests_taken = sum(k.get('unrefused', 0) for k in kinds.values())
    # per node, and by message kind from its 'dropped: <kind>: <reason>' values ('other':
    # the reasons beyond the 32 a node names)
    drops = {n: {'expected': fuzzer.expected.get(n, 0), 'counted': fuzzer.counted.get(n),
                 'by_kind': {k: {'expected': fuzzer.expected_kinds.get(n, {}).get(k, 0),
                                 'counted': fuzzer.counted_kinds.get(n, {}).get(k, 0)}
                             for k in sorted(set(fuzzer.expected_kinds.get(n, {}))
                                             | set(fuzzer.counted_kinds.get(n, {})))}}
             for n in scene_runner.NODES}
    missed = sum(max(0, d['expected'] - (d['counted'] or 0)) for d in drops.values())
    for topic in fuzzer.topics:
        kinds[message_kind(topic)]['taken_by'] = fuzzer.subscribers.get(topic, [])
    valid = summary['events']
    seen = {c for _, ids in summary['tracked'] for c in ids}
    joins = [e for e in valid if e['kind'] == 'join' and e['accepted']]
    start, end = diags.synthesis_marks.get('start', {}), diags.synthesis_marks.get('end', {})

    def delta(key):
        if key not in start or key not in end:
            return None
        return _int(end[key]) - _int(start[key])
    crashes = sum(crashes_by_node.values())
    unrefused = requests_taken + missed
    min_rate = int(windows.min()) if len(windows) else None
    targets = {'crashes': crashes == 0, 'restarts': sum(restarts.values()) == 0,
               'unrefused': unrefused == 0,
               'min_rate_hz': min_rate is not None and min_rate >= MIN_RATE_HZ}
    targets['all'] = all(targets.values())
    inputs = sum(k['sent'] for k in kinds.values())
    fuzz_s = fuzzer.sent_s[1] - fuzzer.sent_s[0]
    return {
        'seed': seed, 'characters': characters, 'duration_s': duration_s,
        'warmup_s': warmup_s, 'rate_hz': rate_hz, 'visualizer_source': source,
        'fuzz_s': round(fuzz_s, 1), 'inputs': inputs,
        'inputs_per_s': round(inputs / fuzz_s, 1) if fuzz_s > 0 else None,
        'kinds': kinds,
        # the writable float and integer parameters fuzzed, per node
        'parameters': fuzzer.parameters,
        'crashes': crashes, 'crashes_by_node': crashes_by_node,
        'restarts': sum(restarts.values()), 'restarts_by_node': restarts,
        'unrefused': unrefused, 'unrefused_requests': requests_taken,
        'unrefused_messages': missed, 'dropped_messages': drops,
        'unrefused_examples': fuzzer.tally.examples,
        'unanswered': sum(k.get('unanswered', 0) for k in kinds.values()),
        # how long a refusal took to come (the services wait for the scene between clips)
        'answer_ms': {group: {'p50': pct(np.array(ms), 50), 'p99': pct(np.array(ms), 99),
                              'max': round(max(ms), 1) if ms else None}
                      for group, ms in fuzzer.answer_ms.items()},
        # per request kind: those refused by their shape do not wait for the scene's lock
        'answer_ms_by_kind': {kind: {'p50': pct(np.array(ms), 50), 'p99': pct(np.array(ms), 99),
                                     'max': round(max(ms), 1)}
                              for kind, ms in sorted(fuzzer.kind_ms.items())},
        'valid_requests': {
            'sent': len(valid), 'ok': sum(1 for e in valid if e['accepted']),
            'failed': sum(1 for e in valid if not e['accepted']),
            'joins_streamed': sum(1 for e in joins if e['id'] in seen), 'results': valid},
        'joint_state_rate_hz_min': min_rate,
        'joint_state_rate_hz_median': float(np.median(windows)) if len(windows) else None,
        'rate_windows': int(len(windows)),
        'rate_windows_below_target': int((windows < MIN_RATE_HZ).sum()),
        'underruns': delta('underruns'), 'cluster_fallbacks': delta('cluster_fallbacks'),
        'undecided': delta('undecided'),
        'load_average_1m': [round(loads[0][0], 2), round(loads[1][0], 2)],
        'targets_met': targets,
        'graph_ok': bool(summary['ok']), 'graph_error': summary.get('error'),
    }
