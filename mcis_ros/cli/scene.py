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
``mcis scene``: run the live scene without ``ros2 launch`` (the pip path), record, render.

The scene runner (:mod:`mcis_ros.ros.runner`) starts, supervises, records and stops the four
nodes; this command turns the options into its configuration, prints its summary, and
renders: ``--render x.gif`` runs ``mcis render`` on the recording (the visualizer's markers,
as RViz shows them); if that fails (no marker reader, no markers) it writes the recorded
joint states as a ``MotionSequence`` next to it (``x.npz``: forward kinematics on each
character's recorded URDF skeleton) and renders that. ``--sequence`` writes the sequence
anyway. Without ``--record`` the recording goes to a temporary file.
"""

import argparse
import json
from pathlib import Path
import sys
import tempfile
from typing import Any, Dict, Optional, Tuple

from mcis_ros.cli.common import (
    CliError, existing_file, non_negative_int, positive_float, positive_int)
from mcis_ros.core.config import PLANNER_POLICIES
from mcis_ros.ros.child import NODES
from mcis_ros.ros.param_file import scene_yaml


def register(sub) -> None:
    """Add ``mcis scene``."""
    p = sub.add_parser(
        'scene', help='run the live scene (four nodes), record it, render it',
        description='Start the synthesis, clustering, planner and visualizer nodes as '
                    'supervised child processes (the pip path of `ros2 launch mcis_ros '
                    'scene.launch.py`), with the parameters of config/scene.yaml and the '
                    'overrides below; join and leave characters at given times, record '
                    'every topic to MCAP, print a summary, optionally render a GIF. Times '
                    'count from the first joint state.')
    p.add_argument('--characters', type=positive_int, default=None,
                   help='real characters at start (default: the parameter file)')
    p.add_argument('--duration', type=positive_float, default=None, metavar='S',
                   help='seconds to stream, then stop (default: until Ctrl-C)')
    p.add_argument('--params', type=existing_file, default=None, metavar='YAML',
                   help='ROS parameter file of the nodes (default: the shipped '
                        'config/scene.yaml)')
    p.add_argument('--namespace', default='mcis', help='namespace of the scene (default mcis)')
    p.add_argument('--record', type=Path, default=None, metavar='OUT.mcap',
                   help='record every topic of the namespace and /diagnostics to MCAP')
    p.add_argument('--render', type=Path, default=None, metavar='OUT.gif',
                   help='render the streamed characters (.gif, .mp4 or .png) via '
                        '`mcis render` on the sequence OUT.npz written next to it')
    p.add_argument('--sequence', type=Path, default=None, metavar='OUT.npz',
                   help='write the streamed characters as a motion sequence')
    p.add_argument('--join-at', type=_join_spec, action='append', default=[],
                   metavar='S[:ID]', help='add a character S seconds in (repeatable)')
    p.add_argument('--leave-at', type=_leave_spec, action='append', default=[],
                   metavar='S:ID', help='remove character ID S seconds in (repeatable)')
    p.add_argument('--seed', type=non_negative_int, default=None,
                   help='seed of the scene and of the random policy')
    p.add_argument('--fps', type=positive_float, default=None,
                   help='joint-state rate (Hz); must equal the model frame rate')
    p.add_argument('--model', default=None, metavar='STEM',
                   help='model checkpoint stem (default: the parameter file; empty there: '
                        'the shipped model)')
    planner = p.add_mutually_exclusive_group()
    planner.add_argument('--policy', choices=PLANNER_POLICIES, default=None,
                         help='re-grouping policy of the planner node')
    planner.add_argument('--no-planner', action='store_true',
                         help='do not start the planner (clusters keep their groups)')
    p.add_argument('--param', '-p', type=_param_spec, action='append', default=[],
                   metavar='[NODE:]NAME=VALUE',
                   help='set a parameter (YAML value) on NODE, or on every node declaring '
                        'it, e.g. synthesis:threads=1 or scene.guidance.tau_m2=1.5')
    p.add_argument('--startup-timeout', type=positive_float, default=180.0, metavar='S',
                   help='give up if no joint state arrives within S seconds (default 180)')
    p.add_argument('--max-restarts', type=non_negative_int, default=5,
                   help='restarts of one node before the scene stops (default 5)')
    p.add_argument('--summary-json', type=Path, default=None, metavar='OUT.json',
                   help='also write the summary as JSON')
    p.add_argument('--print-params', action='store_true',
                   help='print the default parameter file (config/scene.yaml) and exit')
    p.set_defaults(func=_scene)


# ---------------------------------------------------------------------- argument types
def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a time in seconds: {text!r}') from None
    if not 0 <= v < float('inf'):
        raise argparse.ArgumentTypeError(f'time must be a finite number >= 0, got {text}')
    return v


def _join_spec(text: str) -> Tuple[float, Optional[str]]:
    """Argparse type: ``S`` or ``S:ID``."""
    at, _, cid = text.partition(':')
    return _seconds(at), (cid or None)


def _leave_spec(text: str) -> Tuple[float, str]:
    """Argparse type: ``S:ID``."""
    at, _, cid = text.partition(':')
    if not cid:
        raise argparse.ArgumentTypeError(f'expected S:ID, got {text!r}')
    return _seconds(at), cid


def _param_spec(text: str) -> Tuple[Optional[str], str, Any]:
    """Argparse type: ``[NODE:]NAME=VALUE`` with a YAML value (as ``-p`` takes it)."""
    from mcis_ros.ros.runner import parse_param
    try:
        return parse_param(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


# ---------------------------------------------------------------------- summary text
def _print_summary(s: Dict[str, Any]) -> None:
    syn = s['synthesis']
    print(f'mcis scene: {"done" if s["ok"] else "FAILED"} ({s["stop_reason"]}): '
          f'{s["streamed_s"]:.1f} s streamed, {syn["underruns"]} underruns')
    print('  synthesis: ' + ', '.join(f'{k} {v}' for k, v in syn.items()))
    print('  nodes: ' + ', '.join(
        f'{n} {v["restarts"]} restart(s){"" if v["clean_stop"] else " NOT STOPPED CLEANLY"}'
        f' (exit {v["exit_codes"][-1] if v["exit_codes"] else "-"})'
        for n, v in s['nodes'].items()))
    for e in s['events']:
        print(f'  {e["kind"]} at {e["at_s"]:g} s ({e["id"] or "new"}): '
              + ('accepted' if e['accepted'] else f'rejected: {e["reason"]}'))
    if s['tracked']:
        print(f'  tracked at the end: {" ".join(s["tracked"][-1][1])}')
    if s['joint_states']:
        rates = [v['rate_hz'] for v in s['joint_states'].values()]
        print(f'  joint states: {len(rates)} characters, {min(rates):.1f}-{max(rates):.1f} Hz')
    for kind, f in s['files'].items():
        if isinstance(f, dict):
            print(f'  {kind}: {f["path"]} ({f["bytes"] / 1e6:.2f} MB, {f["messages"]} '
                  f'messages on {f["topics"]} topics)')
        else:
            print(f'  {kind}: {f}')


# ---------------------------------------------------------------------- command
def _scene(args) -> int:
    if args.print_params:
        sys.stdout.write(scene_yaml())
        return 0
    # the runner loads rclpy and the message packages: imported when a scene runs
    from mcis_ros.ros.runner import configure, SceneRunner, write_overrides
    duration = args.duration
    events = [(at, 'join', cid) for at, cid in args.join_at] + \
        [(at, 'leave', cid) for at, cid in args.leave_at]
    late = [at for at, _, _ in events if duration is not None and at >= duration]
    if late:
        raise CliError(f'--join-at/--leave-at {late[0]:g} s is not before --duration '
                       f'{duration:g} s')
    for path, suffixes in ((args.record, ('.mcap',)), (args.sequence, ('.npz',)),
                           (args.render, ('.gif', '.mp4', '.png'))):
        if path is not None and path.suffix.lower() not in suffixes:
            raise CliError(f'{path}: expected a {" or ".join(suffixes)} file')
    params_file, overrides, resolved = configure(
        params_file=args.params, namespace=args.namespace, characters=args.characters,
        seed=args.seed, fps=args.fps, model=args.model, policy=args.policy,
        planner=not args.no_planner, parameters=args.param)
    nodes = tuple(n for n in NODES if not (args.no_planner and n == 'planner'))
    with tempfile.TemporaryDirectory(prefix='mcis_scene_') as tmp:
        record = args.record or (Path(tmp) / 'scene.mcap'
                                 if args.sequence or args.render else None)
        overrides_file = write_overrides(overrides, args.namespace, Path(tmp), resolved)
        print(f'mcis scene: {", ".join(nodes)} in /{args.namespace.strip("/")} with '
              f'{params_file}' + (f' and {overrides_file.name} '
                                  f'{json.dumps({k: v for k, v in overrides.items() if v})}'
                                  if any(overrides.values()) else ''), flush=True)
        runner = SceneRunner(params_file, overrides_file, args.namespace, nodes, duration,
                             events, record, args.startup_timeout, args.max_restarts,
                             float(resolved['synthesis']['fps']))
        summary = runner.run()
        if not args.record:
            summary['files'].pop('mcap', None)
        rc = 0 if summary['ok'] else 1
        if runner.t0 is not None:
            if args.sequence is not None:
                rc = max(rc, _write_sequence(record, args.sequence, args.namespace,
                                             runner.fps, summary))
            if args.render is not None:
                rc = max(rc, _render(record, args, runner.fps, summary))
    _print_summary(summary)
    if args.summary_json is not None:
        args.summary_json.parent.mkdir(parents=True, exist_ok=True)
        args.summary_json.write_text(json.dumps(summary, indent=2) + '\n')
    return rc


def _render(record: Path, args, fps: float, summary: Dict[str, Any]) -> int:
    """
    Render the recording: its markers (``mcis render x.mcap``), else its joint states.

    The markers show what RViz shows (virtual characters ghosted, groups); without a marker
    reader or markers, the joint states are written as a sequence next to the output
    (``x.npz``) and rendered from there.
    """
    from mcis_ros.cli.main import main  # in the function: main imports this module
    title = ['--title', args.render.stem]
    rc = main(['render', str(record), '--out', str(args.render)] + title)
    if rc != 0:
        sequence = args.sequence or args.render.with_suffix('.npz')
        print(f'mcis scene: no render from the recorded markers; rendering the streamed '
              f'joint states ({sequence}) instead', flush=True)
        if 'sequence' not in summary['files']:
            rc = _write_sequence(record, sequence, args.namespace, fps, summary)
            if rc != 0:
                return rc
        rc = main(['render', str(sequence), '--out', str(args.render)] + title)
    if rc == 0:
        summary['files']['render'] = str(args.render)
    return rc


def _write_sequence(record: Path, out: Path, namespace: str, fps: float,
                    summary: Dict[str, Any]) -> int:
    from mcis_ros.ros.recorder import sequence_from_mcap  # rclpy, as the runner
    try:
        seq = sequence_from_mcap(record, namespace, fps)
    except ValueError as exc:
        print(f'mcis scene: no sequence written: {exc}', file=sys.stderr)
        return 1
    out.parent.mkdir(parents=True, exist_ok=True)
    seq.save(out)
    summary['files']['sequence'] = str(out)
    return 0
