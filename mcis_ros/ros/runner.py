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
The scene runner: the live scene without ``ros2 launch`` (the pip path of ``mcis scene``).

The four nodes (synthesis, clustering, planner, visualizer) run as child processes of this
Python (``python -m mcis_ros.ros.child NODE``), each with ``--ros-args --params-file
<scene.yaml> --params-file <overrides> -r __ns:=/<namespace>``. The parameter file is the
one ``ros2 launch`` uses (defaults live once); command-line options become a second file
keyed by each node's full name, which rcl applies after the first (a plain ``-p
name:=value`` would lose against the file's ``/**/<node>`` section). The runner:

- checks the parameter file first (a key that no node declares, or a value its config
  rejects, is an error here; ROS would ignore or crash on it);
- supervises the children: one that dies is restarted after a back-off (0.25 s doubling to
  8 s; counted); a restarted synthesis node goes on from the run's resume file (same
  characters, partners and clip counter), and the joins and leaves it lacks are replayed into
  it, asked again while unanswered; exit code 2
  (bad parameters) or more than ``--max-restarts`` restarts of one node stops the scene;
- counts time from the first joint state (``--duration``, ``--join-at``, ``--leave-at``);
  joins and leaves go through the ``add_character`` / ``remove_character`` services;
- records every topic of the namespace and ``/diagnostics`` to MCAP (``--record``);
- stops every child with SIGINT on SIGINT/SIGTERM or at the end (SIGTERM, then SIGKILL,
  if one hangs) and prints a summary (synthesis counters from ``/diagnostics``, restarts,
  joins and leaves, rates, files); exit code 0 after a clean stop, 1 if the scene failed;
- calls ``on_message(topic, type_name, data, t_ns)`` (if given) after its own bookkeeping
  of every message it takes, so a caller (the live benchmark) can watch the run.

Rendering the recording is ``mcis scene``'s own (``mcis_ros/cli/scene.py``).
"""

import faulthandler
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from mcis_ros.core import paths
from mcis_ros.core.config import ConfigError
from mcis_ros.core.errors import UserError
from mcis_ros.core.interaction.wire import parse_tracked
from mcis_ros.ros.child import CHILD_MODULE, NODES, PARENT_ENV
from mcis_ros.ros.param_file import (
    nest, node_defaults, PARAMS_KEY, read_params_file, resolve)
from mcis_ros.ros.qos import transport_environment
from mcis_ros.ros.recorder import GraphRecorder, McapRecorder
from mcis_ros.ros.spin import spin_in_background
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String
import yaml

CONFIG_ERROR_EXIT = 2                       # a node's exit code for bad parameters
CLEAN_EXITS = (0, -signal.SIGINT, -signal.SIGTERM)
BACKOFF_S = (0.25, 8.0)                     # first and longest wait before a restart
STABLE_S = 20.0                             # a child up this long resets its back-off
SERVICE_TIMEOUT_S = 15.0
REPLAY_ATTEMPT_S = 2.0    # a replayed join or leave is asked again after this long unanswered
TRACKED_WAIT_S = 2.0      # after a restart, wait this long for the new node's tracked list
RUNNER_TEARDOWN_S = 30.0  # the runner's own middleware teardown, at most
STOP_TIMEOUT_S = 15.0                       # SIGINT -> SIGTERM -> SIGKILL
SYNTHESIS_STATUS = 'mcis: synthesis'
COUNTERS = ('underruns', 'late_frames', 'clips', 'cluster_fallbacks', 'undecided', 'ignored',
            'bad_messages', 'child_restarts')


class RunnerError(UserError):
    """A scene that cannot start: a bad parameter, a missing model or planner file."""


def parse_param(text: str) -> Tuple[Optional[str], str, Any]:
    """Parse ``[NODE:]NAME=VALUE`` with a YAML value (as ``-p`` takes it); ValueError if not."""
    name, sep, value = text.partition('=')
    if not sep or not name:
        raise ValueError(f'expected [NODE:]NAME=VALUE, got {text!r}')
    node, _, param = name.rpartition(':')
    if node and node not in NODES:
        raise ValueError(f'unknown node {node!r} (use {", ".join(NODES)})')
    try:
        parsed = yaml.safe_load(value) if value.strip() else ''
    except yaml.YAMLError:
        parsed = value
    return (node or None), param, parsed


def _exists_stem(stem: str) -> bool:
    p = Path(stem)
    return any(c.is_file() for c in (p, p.with_suffix('.json'), Path(f'{stem}.json')))


def configure(*, params_file: Optional[Path] = None, namespace: str = 'mcis',
              characters: Optional[int] = None, seed: Optional[int] = None,
              fps: Optional[float] = None, model: Optional[str] = None,
              policy: Optional[str] = None, planner: bool = True,
              parameters: Sequence[Tuple[Optional[str], str, Any]] = ()
              ) -> Tuple[Path, Dict[str, Dict[str, Any]], Dict[str, Dict[str, Any]]]:
    """
    Return (params file, per-node overrides, per-node resolved parameters) of a scene.

    ``params_file`` defaults to the shipped config/scene.yaml; ``characters``, ``seed``,
    ``fps``, ``model`` (empty: the shipped model) and ``policy`` override it where given, and
    so does every ``(node or None, name, value)`` of ``parameters`` (None: every node that
    declares ``name``). ``planner=False``: the planner node is not run, so its files are not
    checked. Raises RunnerError naming what is wrong.
    """
    if params_file is not None:
        params_file = Path(params_file).resolve()
    else:
        try:
            params_file = paths.find(paths.DEFAULT_SCENE_CONFIG).resolve()
        except FileNotFoundError as exc:
            raise RunnerError(str(exc)) from exc
    overrides: Dict[str, Dict[str, Any]] = {n: {} for n in NODES}
    if characters is not None:
        overrides['synthesis']['characters'] = characters
    if seed is not None:
        overrides['synthesis']['seed'] = seed
        overrides['planner']['seed'] = seed
    if fps is not None:
        overrides['synthesis']['fps'] = fps
    if model is not None:
        overrides['synthesis']['model'] = str(Path(model).expanduser().resolve()) \
            if model else ''
    if policy is not None:
        overrides['planner']['policy'] = policy
    for node, name, value in parameters:
        targets = [node] if node else [n for n in NODES if name in node_defaults(n)]
        if not targets or name not in node_defaults(targets[0]):
            raise RunnerError(f'--param {name}: no such parameter'
                              + (f' on {node}' if node else ' on any node'))
        for n in targets:
            overrides[n][name] = value
    try:
        resolved = resolve(read_params_file(params_file.read_text()), namespace, overrides)
    except ConfigError as exc:
        raise RunnerError(f'{params_file}: {exc}') from exc
    model = resolved['synthesis']['model']
    if model and not _exists_stem(model):
        raise RunnerError(f'model {model}: no such checkpoint (<stem>.json + .safetensors)')
    if not model:
        try:
            paths.find(paths.DEFAULT_MODEL)
        except FileNotFoundError:
            raise RunnerError('no model: the shipped model (weights/model.json) is not there; '
                              'pass --model STEM') from None
    planner_params = resolved['planner']
    if planner and planner_params['policy'] == 'learned':
        if planner_params['planner'] and not _exists_stem(planner_params['planner']):
            raise RunnerError(f'planner {planner_params["planner"]}: no such planner file')
        if not planner_params['planner']:
            try:
                paths.find(paths.DEFAULT_PLANNER)
            except FileNotFoundError:
                raise RunnerError("policy 'learned' needs the shipped planner "
                                  '(weights/planner.json), which is not there; use '
                                  '--policy random or pass --param planner:planner=STEM'
                                  ) from None
    return params_file, overrides, resolved


def write_overrides(overrides: Dict[str, Dict[str, Any]], namespace: str,
                    folder: Path, resolved: Optional[Dict[str, Dict[str, Any]]] = None) -> Path:
    """
    Write the per-node overrides as a parameter file keyed by full node names.

    With the ``resolved`` parameters: a synthesis node whose ``resume_file`` is not set keeps
    it in ``folder`` (this run's own), so that a restarted one goes on with this run's scene
    and no other run ever resumes it.
    """
    if resolved is not None and not resolved.get('synthesis', {}).get('resume_file'):
        overrides = dict(overrides, synthesis=dict(overrides.get('synthesis', {}),
                                                   resume_file=str(folder / 'synthesis.resume')))
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    doc = {f'{ns}/{node}': {PARAMS_KEY: nest(values)} for node, values in overrides.items()
           if values}
    path = folder / 'overrides.yaml'
    path.write_text(yaml.safe_dump(doc, sort_keys=False) if doc else '{}\n')
    return path


# ---------------------------------------------------------------------- children
class _Child:
    """One supervised node process."""

    def __init__(self, name: str, argv: List[str], env: Dict[str, str]):
        self.name = name
        self.argv = argv
        self.env = env
        self.proc: Optional[subprocess.Popen] = None
        self.started = 0.0
        self.restarts = 0
        self.failures = 0       # consecutive short-lived runs (back-off exponent)
        self.exits: List[int] = []
        self.restart_at: Optional[float] = None

    def start(self) -> None:
        # Own session: a terminal's Ctrl-C reaches the runner only, which stops the children.
        self.proc = subprocess.Popen(self.argv, env=self.env, start_new_session=True)
        self.started = time.monotonic()
        self.restart_at = None

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.running:
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass


# ---------------------------------------------------------------------- the runner
class SceneRunner:
    """Start, supervise, record and stop the scene nodes (see the module docstring)."""

    def __init__(self, params_file: Path, overrides_file: Path, namespace: str,
                 nodes: Tuple[str, ...], duration_s: Optional[float],
                 events: List[Tuple[float, str, Optional[str]]], record: Optional[Path],
                 startup_timeout_s: float, max_restarts: int, fps: float, *,
                 on_message: Optional[Callable[[str, str, bytes, int], None]] = None,
                 topic_filter: Optional[Callable[[str], bool]] = None):
        """
        Set up a run of ``nodes`` (children start in :meth:`run`).

        ``on_message(topic, type_name, data, t_ns)`` is called in the executor thread after
        the runner's own bookkeeping of each message; ``topic_filter(topic)`` False: the
        runner does not subscribe to that topic (fewer subscriptions load the graph less).
        Without a filter it subscribes to every topic of the namespace where it records, and
        only to what its bookkeeping reads where it does not (:meth:`bookkeeping_topic`): a
        subscriber to each clip's trajectories and clip_motion is work for the stream and
        the middleware that nothing uses.
        """
        self.namespace = namespace.strip('/')
        self.duration_s = duration_s
        self.events = sorted(events, key=lambda e: e[0])
        self.record = record
        self.startup_timeout_s = startup_timeout_s
        self.max_restarts = max_restarts
        self.fps = fps
        env = transport_environment(dict(os.environ, PYTHONUNBUFFERED='1'))
        env[PARENT_ENV] = str(os.getpid())
        ros_args = ['--ros-args', '--params-file', str(params_file), '--params-file',
                    str(overrides_file), '-r', f'__ns:=/{self.namespace}']
        self.children = {n: _Child(n, [sys.executable, '-m', CHILD_MODULE, n]
                                   + ros_args, env) for n in nodes}
        self.stop_event = threading.Event()
        self.stop_reason = ''
        self.fatal: Optional[str] = None
        self.lock = threading.Lock()
        self.t_start = time.monotonic()
        self.t0: Optional[float] = None          # monotonic time of the first joint state
        self.joint_states: Dict[str, List[float]] = {}   # id -> [count, first t, last t]
        self.tracked: List[Tuple[float, List[str]]] = []
        self.statuses: Dict[str, Dict[str, str]] = {}
        self.synthesis_base = dict.fromkeys(COUNTERS, 0)
        self.synthesis_fresh = threading.Event()
        self.results: List[Dict[str, Any]] = []
        self.accepted: List[Tuple[str, str]] = []    # ('join'|'leave', id) in order
        self.replay_after: Optional[float] = None    # synthesis restarted at (monotonic)
        self.last_tracked: Optional[Tuple[float, List[str]]] = None  # (monotonic, ids)
        self.last_joint_state = 0.0
        self.on_message = on_message
        self.topic_filter = topic_filter if topic_filter is not None or record is not None \
            else self.bookkeeping_topic
        self.graph: Optional[GraphRecorder] = None  # while run() runs

    def bookkeeping_topic(self, topic: str) -> bool:
        """Return whether the runner reads ``topic`` (joint states, tracked list, diagnostics)."""
        prefix = f'/{self.namespace}/characters/'
        return topic == '/diagnostics' or topic == f'{prefix}tracked' or \
            (topic.startswith(prefix) and topic.endswith('/joint_states'))

    # ------------------------------------------------------------ messages (executor thread)
    def elapsed(self) -> float:
        """Return the seconds since the first joint state (0 before it)."""
        return 0.0 if self.t0 is None else time.monotonic() - self.t0

    def synthesis_status(self) -> Dict[str, str]:
        """Return the synthesis node's last diagnostic values ({} before the first)."""
        with self.lock:
            return dict(self.statuses.get(SYNTHESIS_STATUS) or {})

    def node_pids(self) -> Dict[str, int]:
        """Return {node name: pid} of the children that run now."""
        return {name: child.proc.pid for name, child in self.children.items() if child.running}

    def drop_topic(self, topic: str) -> None:
        """Unsubscribe from ``topic`` while the run goes on (a topic no longer needed)."""
        if self.graph is not None:
            self.graph.drop(topic)

    def _on_message(self, topic: str, type_name: str, data: bytes, t_ns: int) -> None:
        prefix = f'/{self.namespace}/characters/'
        now = time.monotonic()
        if topic.startswith(prefix) and topic.endswith('/joint_states'):
            self.last_joint_state = now
            if self.t0 is None:
                self.t0 = now
                print(f'mcis scene: streaming ({now - self.t_start:.1f} s after start)',
                      flush=True)
            if self.duration_s is None or now - self.t0 <= self.duration_s:
                cid = topic[len(prefix):-len('/joint_states')]
                entry = self.joint_states.setdefault(cid, [0, now, now])
                entry[0] += 1
                entry[2] = now
        elif topic == f'{prefix}tracked':
            try:
                ids = parse_tracked(deserialize_message(data, String).data)
            except ValueError:
                return  # not the stream's (the nodes count such messages)
            with self.lock:
                self.tracked.append((round(self.elapsed(), 3), ids))
                self.last_tracked = (now, list(ids))
        elif topic == '/diagnostics':
            for status in deserialize_message(data, DiagnosticArray).status:
                values = {kv.key: kv.value for kv in status.values}
                with self.lock:
                    self.statuses[status.name] = values
                if status.name == SYNTHESIS_STATUS:
                    self.synthesis_fresh.set()
        if self.on_message is not None:
            self.on_message(topic, type_name, data, t_ns)

    def _synthesis_counters(self) -> Dict[str, int]:
        last = self.statuses.get(SYNTHESIS_STATUS, {})
        out = {}
        for k in COUNTERS:
            try:
                out[k] = self.synthesis_base[k] + int(last.get(k, 0))
            except ValueError:
                out[k] = self.synthesis_base[k]
        return out

    def _fold_synthesis(self) -> None:
        """Keep a dead synthesis node's counters (a restarted one counts from zero)."""
        with self.lock:
            self.synthesis_base = self._synthesis_counters()
            self.statuses.pop(SYNTHESIS_STATUS, None)

    # ------------------------------------------------------------ joins and leaves
    def _call(self, client, params, wait_s: float = SERVICE_TIMEOUT_S) -> Tuple[bool, str]:
        if not client.wait_for_service(timeout_sec=SERVICE_TIMEOUT_S):
            return False, f'service {client.srv_name} not available'
        future = client.call_async(SetParameters.Request(parameters=params))
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(wait_s):
            client.remove_pending_request(future)
            return False, f'no answer from {client.srv_name} within {wait_s:g} s'
        results = future.result().results
        if not results:
            return False, 'empty answer'
        return bool(results[0].successful), str(results[0].reason)

    @staticmethod
    def _id_param(cid: str):
        return Parameter(name='id', value=ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value=cid))

    def _do(self, kind: str, cid: Optional[str],
            wait_s: float = SERVICE_TIMEOUT_S) -> Tuple[bool, str]:
        params = [self._id_param(cid)] if cid else []
        client = self.add_client if kind == 'join' else self.remove_client
        return self._call(client, params, wait_s)

    def _replay(self, kind: str, cid: str) -> Tuple[bool, str]:
        """
        Repeat an accepted join or leave (it has an id) into a restarted synthesis node.

        The killed node's service stays matched until its participant's lease runs out, and
        the new node's may not be matched yet when it first streams: a request sent then
        reaches no live server and is never answered. So an unanswered request is sent again,
        every REPLAY_ATTEMPT_S up to SERVICE_TIMEOUT_S. Since it carries the id, one the node
        has already carried out (a repeat that did get through, or a node that resumed the
        scene from its resume file) is recognised by the answer (the id exists already, or has
        gone already) and counts as done: replaying gives the scene what it lacks.
        """
        deadline = time.monotonic() + SERVICE_TIMEOUT_S
        attempts = 0
        while True:
            attempts += 1
            ok, reason = self._do(kind, cid, REPLAY_ATTEMPT_S)
            if not ok and ((kind == 'join' and 'already exists' in reason) or
                           (kind == 'leave' and reason.startswith('unknown id'))):
                ok, reason = True, 'already done'
            if ok or not reason.startswith('no answer') or self.stop_event.is_set():
                break
            if time.monotonic() + REPLAY_ATTEMPT_S > deadline:
                reason = f'no answer from the synthesis node within {SERVICE_TIMEOUT_S:g} s'
                break
        said = 'ok' if ok else reason
        return ok, f'{said} ({attempts} attempts)' if attempts > 1 else said

    def _events(self) -> None:
        """Run the joins and leaves at their times; replay them into a restarted synthesis."""
        pending = list(self.events)
        while not self.stop_event.is_set():
            # A restarted synthesis node goes on from the run's resume file (or, without one,
            # from the initial characters): once it streams again, and its tracked list is in,
            # give it what it lacks of the joins and leaves accepted so far (with their ids).
            restarted = self.replay_after
            if restarted is not None and self.last_joint_state > restarted:
                tracked = self.last_tracked
                if (tracked is None or tracked[0] <= restarted) and \
                        time.monotonic() - self.last_joint_state < TRACKED_WAIT_S:
                    self.stop_event.wait(0.05)
                    continue
                self.replay_after = None
                self._give_back(set(tracked[1]) if tracked and tracked[0] > restarted
                                else None)
            if self.t0 is None or not pending or self.elapsed() < pending[0][0]:
                self.stop_event.wait(0.05)
                continue
            at, kind, cid = pending.pop(0)
            t = self.elapsed()
            ok, reason = self._do(kind, cid)
            new_id = reason[3:] if ok and reason.startswith('id=') else cid
            if ok:
                self.accepted.append((kind, new_id))
            self.results.append({'at_s': at, 'called_s': round(t, 3), 'kind': kind,
                                 'id': new_id, 'accepted': ok, 'reason': reason})
            print(f'mcis scene: {t:6.2f} s {kind} {cid or "(new)"}: '
                  f'{"accepted, " + reason if ok else "REJECTED: " + reason}', flush=True)

    def _give_back(self, present: Optional[set]) -> None:
        """
        Replay into a restarted synthesis node what its scene lacks of the accepted events.

        ``present``: the real ids it streams (None: unknown, then every event is replayed in
        order). Per id the last accepted event counts: a join whose id streams, or a leave
        whose id does not, is in the scene already.
        """
        final: Dict[str, str] = {}
        for kind, cid in self.accepted:
            final[cid] = kind
        events = list(self.accepted) if present is None else [
            (kind, cid) for cid, kind in final.items()]
        for kind, cid in events:
            if present is not None and (kind == 'join') == (cid in present):
                print(f'mcis scene: {kind} {cid}: in the resumed scene already', flush=True)
                continue
            _, said = self._replay(kind, cid)
            print(f'mcis scene: replayed {kind} {cid} into the restarted synthesis: {said}',
                  flush=True)

    # ------------------------------------------------------------ supervision (main thread)
    def _supervise(self, child: _Child, now: float) -> None:
        if child.running or self.stop_event.is_set():
            return
        if child.restart_at is None:  # it has just exited
            code = child.proc.returncode
            child.exits.append(code)
            up = now - child.started
            child.failures = 0 if up >= STABLE_S else child.failures + 1
            if child.name == 'synthesis':
                self._fold_synthesis()
            if code == CONFIG_ERROR_EXIT:
                self._fail(f'{child.name} exited with code {code} (bad parameters?)')
                return
            if child.restarts >= self.max_restarts:
                self._fail(f'{child.name} exited with code {code}; restarted '
                           f'{child.restarts} times already (--max-restarts)')
                return
            wait = min(BACKOFF_S[1], BACKOFF_S[0] * 2 ** max(0, child.failures - 1))
            child.restart_at = now + wait
            print(f'mcis scene: {child.name} exited with code {code} after {up:.1f} s; '
                  f'restarting in {wait:.1f} s', flush=True)
        elif now >= child.restart_at:
            child.restarts += 1
            child.start()
            if child.name == 'synthesis' and self.accepted:
                self.replay_after = time.monotonic()

    def _fail(self, reason: str) -> None:
        if self.fatal is None:
            self.fatal = reason
            print(f'mcis scene: error: {reason}', file=sys.stderr, flush=True)
        self.stop('failed')

    def stop(self, reason: str) -> None:
        """Ask the run to end (any thread, signal handlers included)."""
        if not self.stop_reason:
            self.stop_reason = reason
        self.stop_event.set()

    def _stop_children(self) -> None:
        running = [c for c in self.children.values() if c.running]
        for sig, wait in ((signal.SIGINT, STOP_TIMEOUT_S), (signal.SIGTERM, 5.0),
                          (signal.SIGKILL, 5.0)):
            for c in running:
                c.signal(sig)
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(c.running for c in running):
                time.sleep(0.05)
            running = [c for c in running if c.running]
            if not running:
                break
            print(f'mcis scene: {", ".join(c.name for c in running)} did not stop on '
                  f'{signal.Signals(sig).name}', file=sys.stderr, flush=True)
        for c in self.children.values():
            if c.proc is not None and c.proc.poll() is not None and c.restart_at is None:
                c.exits.append(c.proc.returncode)

    # ------------------------------------------------------------ run
    def run(self) -> Dict[str, Any]:
        """Run the scene until the duration, a signal or a failure; return the summary."""
        handlers = {s: signal.signal(s, lambda *_: self.stop('signal'))
                    for s in (signal.SIGINT, signal.SIGTERM)}
        # This process's participant uses the graph's transport too (set before it exists).
        for key, value in transport_environment(dict(os.environ)).items():
            os.environ.setdefault(key, value)
        context = rclpy.Context()
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node('mcis_scene_runner', namespace=f'/{self.namespace}',
                                 context=context)
        recorder = McapRecorder(self.record) if self.record else None
        graph = self.graph = GraphRecorder(node, self.namespace, recorder,
                                           on_message=self._on_message,
                                           accept=self.topic_filter)
        self.add_client = node.create_client(SetParameters, 'add_character')
        self.remove_client = node.create_client(SetParameters, 'remove_character')
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)

        spinner = spin_in_background(executor, 'mcis-scene-ros')
        events = threading.Thread(target=self._events, name='mcis-scene-events', daemon=True)
        events.start()
        try:
            for child in self.children.values():
                child.start()
            while not self.stop_event.is_set():
                now = time.monotonic()
                for child in self.children.values():
                    self._supervise(child, now)
                if self.t0 is None and now - self.t_start > self.startup_timeout_s:
                    self._fail(f'no joint states within {self.startup_timeout_s:g} s')
                elif self.t0 is not None and self.duration_s is not None and \
                        now - self.t0 >= self.duration_s:
                    self.stop('duration')
                self.stop_event.wait(0.1)
            streamed = self.elapsed()
            graph.active = False  # the recording ends with the run
            if self.t0 is not None and self.fatal is None and \
                    self.children.get('synthesis') and self.children['synthesis'].running:
                self.synthesis_fresh.clear()  # the counters of the very end
                self.synthesis_fresh.wait(1.5)
        finally:
            self.stop_event.set()
            self._stop_children()
            events.join(timeout=SERVICE_TIMEOUT_S + 1.0)
            # The spinner ends before the node is destroyed, so that no entity is destroyed
            # under a wait in another thread. A teardown that still hangs (seen once: the
            # middleware under a call holding the interpreter lock) ends the process after
            # RUNNER_TEARDOWN_S with every thread's stack on stderr, not hours later.
            faulthandler.dump_traceback_later(RUNNER_TEARDOWN_S, exit=True)
            executor.shutdown(timeout_sec=2.0)
            spinner.join(timeout=5.0)
            node.destroy_node()
            context.try_shutdown()
            faulthandler.cancel_dump_traceback_later()
            if recorder is not None:
                recorder.close()
            for s, h in handlers.items():
                signal.signal(s, h)
        return self._summary(streamed, recorder)

    def _summary(self, streamed: float, recorder) -> Dict[str, Any]:
        nodes = {}
        clean = True
        for name, c in self.children.items():
            final = c.exits[-1] if c.exits else None
            clean &= final in CLEAN_EXITS
            nodes[name] = {'restarts': c.restarts, 'exit_codes': c.exits,
                           'clean_stop': final in CLEAN_EXITS}
        rates = {}
        for cid, (count, first, last) in sorted(self.joint_states.items()):
            rates[cid] = {'messages': int(count),
                          'rate_hz': round((count - 1) / (last - first), 2)
                          if last > first else 0.0}
        files = {}
        if recorder is not None:
            files['mcap'] = {'path': str(recorder.path), 'bytes': recorder.path.stat().st_size,
                             'messages': sum(recorder.counts.values()),
                             'topics': len(recorder.counts)}
        ok = self.fatal is None and clean
        return {
            'ok': ok, 'stop_reason': self.stop_reason, 'error': self.fatal,
            'namespace': f'/{self.namespace}', 'streamed_s': round(streamed, 2),
            'startup_s': None if self.t0 is None else round(self.t0 - self.t_start, 2),
            'synthesis': self._synthesis_counters(), 'nodes': nodes, 'events': self.results,
            'tracked': self.tracked, 'joint_states': rates, 'diagnostics': self.statuses,
            'files': files,
        }
