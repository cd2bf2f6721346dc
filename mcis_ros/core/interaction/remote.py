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
The interaction scene in a child process, so that generation never competes for the GIL.

The live synthesis node streams 30 frames a second for every character while the next clip
is being generated; both in one Python process means the stream waits for the interpreter lock
between the model's small tensor operations, and the model waits for the stream.
:class:`SceneProcess` runs an :class:`InteractionScene` in a ``spawn``-ed child and offers the
calls the node needs over a pipe. The child also does the batched IK and unwraps the joint
values over time (it keeps each character's last row), and sends each clip's values straight
to the stream process over the clip pipe (``mcis_ros/core/processes.py``) when it has one:
``reset`` and ``step`` return only the clip's metadata (index, start frame, ids, virtual
flags, skeletons for the URDFs, counts, timings), so no process relays values it does not use.

Resume files (``resume.py``): with a ``checkpoint`` argument, ``reset`` and ``step`` have a
thread of the child write the scene at the new clip's end and the tail to disk before the
clip goes to the stream, and ``restore`` makes a new child go on from such a file instead of
a reset.

The pipe carries plain Python values and numpy arrays between this process and the child it
started itself (multiprocessing pickles them): nothing from outside is ever unpickled.
"""

import dataclasses
import os
from pathlib import Path
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

from mcis_ros.core.config import from_dict, SceneConfig, to_dict
from mcis_ros.core.errors import SceneError
from mcis_ros.core.interaction import resume
from mcis_ros.core.interaction.balance import RebalancePlan, SceneSnapshot
from mcis_ros.core.interaction.resume import ResumeState
from mcis_ros.core.processes import (
    ClipSender, ClipValues, ignore_interrupts, set_policy, start_child, stop_child)
import numpy as np

_STEP_KEYS = ('clip_index', 'start_frame', 'groups', 'clusters', 'virtual', 'model_seconds',
              'regrouped', 'ignored_decisions', 'undecided_clusters')
RESUME_RING = 8  # recent clips the child keeps for the resume file's tail
# What a fork server for scene processes imports once (processes.warm_forkserver): torch and
# the modules the child's start needs (onnxruntime is imported by the backend if installed).
PRELOAD = ('torch', 'onnxruntime', 'mcis_ros.core.interaction.factory',
           'mcis_ros.core.model.onnx_backend')


class SceneProcessError(RuntimeError):
    """The child process failed or stopped answering."""


class _ClipOutput:
    """Joint values of each clip to the stream process; the metadata to the node."""

    def __init__(self, clips):
        self.sender = ClipSender(clips) if clips is not None else None
        self.last: Dict[str, np.ndarray] = {}  # id -> last row sent (to unwrap the next clip)
        self.sent: Dict[int, ClipValues] = {}  # index -> the recent clips (resume file's tail)

    def clip_values(self, scene, result, send: bool = True) -> Dict[str, Any]:
        """
        Send a step result's joint values (one batched IK); return its metadata.

        ``send`` False: only build them (``self.sent[index]``; :meth:`send` later).
        """
        from mcis_ros.core.motion.kinematics import inverse_kinematics_batch
        from mcis_ros.core.motion.urdf import pose_to_joint_positions, unwrap_continuous
        ids = [c for c in result.positions if c in scene.characters]
        t0 = time.perf_counter()
        root, rot = inverse_kinematics_batch([scene.characters[c].skeleton for c in ids],
                                             np.stack([result.positions[c] for c in ids]))
        rows = pose_to_joint_positions(scene.characters[ids[0]].skeleton, root, rot)
        values = {c: unwrap_continuous(rows[n], self.last.get(c)) for n, c in enumerate(ids)}
        self.last = {c: v[-1] for c, v in values.items()}
        out = {k: getattr(result, k) for k in _STEP_KEYS}
        out['ids'] = ids
        out['frames'] = int(rows.shape[1])
        out['skeletons'] = {c: (scene.characters[c].skeleton.offsets_m,
                                scene.characters[c].skeleton.hinge_axes) for c in ids}
        out['ik_seconds'] = time.perf_counter() - t0
        out['counts'] = _counts(scene)
        t0 = time.perf_counter()
        clip = ClipValues(int(result.clip_index), int(result.start_frame), out['frames'],
                          values, {c: bool(result.virtual.get(c, False)) for c in ids})
        self.sent[clip.index] = clip
        for old in [k for k in self.sent if k <= clip.index - RESUME_RING]:
            del self.sent[old]
        if send:
            self.send(clip)
        out['send_seconds'] = time.perf_counter() - t0
        return out

    def send(self, clip: ClipValues) -> None:
        """Send one clip's values to the stream process (nothing once it is gone)."""
        if self.sender is not None:
            try:
                self.sender.send(clip)
            except OSError:  # the stream process is gone (the node finds out and stops)
                self.sender = None


class _Writer:
    """
    A thread of the scene process that writes the resume file, then sends the clip.

    In that order, job by job: every clip the stream process has is in the file (a node
    started after a crash never makes a clip again that the old stream still plays). The
    node's step call returns once the clip is made; the file and the clip follow (about 20
    ms at 136 characters, the node waiting for the clip's root tracks meanwhile).
    :meth:`close` does what waits.
    """

    def __init__(self):
        self.cond = threading.Condition()
        self.jobs: List[Tuple[Callable[[], None], Callable[[], None]]] = []
        self.closed = False
        self.error: Optional[str] = None  # the last write that failed, for the node's log
        self.thread = threading.Thread(target=self._run, name='mcis-resume-writer',
                                       daemon=True)
        self.thread.start()

    def put(self, write: Callable[[], None], send: Callable[[], None]) -> None:
        with self.cond:
            self.jobs.append((write, send))
            self.cond.notify()

    def _run(self) -> None:
        while True:
            with self.cond:
                while not self.jobs and not self.closed:
                    self.cond.wait()
                if not self.jobs:
                    return
                write, send = self.jobs.pop(0)
            try:
                write()
                self.error = None
            except (OSError, ValueError) as exc:  # a full disk, a path gone: the next tries
                self.error = f'{type(exc).__name__}: {exc}'
            send()

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify()
        self.thread.join(timeout=10.0)


# A resume file to write with a clip: (path, playing clip, stream's t0_ns, stream identity)
Checkpoint = Tuple[Path, int, Optional[int], Optional[Tuple[int, int]]]


def _checkpoint_args(checkpoint: Optional[Checkpoint]):
    if checkpoint is None:
        return None
    path, playing, t0_ns, stream = checkpoint
    return (str(path), int(playing), None if t0_ns is None else int(t0_ns),
            None if stream is None else [int(v) for v in stream])


def _counts(scene) -> Tuple[int, int, int]:
    """Return (real characters, virtual characters, next clip index)."""
    return len(scene.real_ids), len(scene.virtual_ids), scene.clip_index


def _fast_sampler(fast: Optional[Tuple[str, bool]], main, model: str,
                  spacing: Optional[str], backend: str):
    """
    Return the fast model's sampler (or None) and a ``(level, text)`` note for the node's log.

    ``fast``: ``(stem, own_only)``; with ``own_only`` (the shipped student, taken by default)
    it is used only if it was distilled from the scene's model file ``model`` (a stem; empty:
    the shipped model), else with a warning if it was not. Never fatal: a fast model that
    does not load or fit leaves the graph running on the scene's model at its fewest steps,
    and the note says why.
    """
    if fast is None:
        return None, None
    from mcis_ros.core import paths
    from mcis_ros.core.model.checkpoint import (
        CheckpointError, load_bundle, student_mismatch, student_of, weights_file)
    from mcis_ros.core.model.onnx_backend import BackendError
    from mcis_ros.core.sampler.clips import PairClipSampler
    stem, own_only = fast
    try:
        bundle = load_bundle(stem)
        why = student_mismatch(main.bundle, bundle)
        ours = why is None and student_of(
            bundle, weights_file(model or paths.find(paths.DEFAULT_MODEL)))
        if why is None and own_only and not ours:
            return None, ('info', f'fast_model: the shipped student {stem} was distilled from '
                                  'another model than this one; none is used (set fast_model '
                                  'to a student of this model: mcis train distill --teacher)')
        if why is None:  # the denoiser (an ONNX Runtime session) only for a student in use
            sampler = PairClipSampler(bundle, steps=int(bundle.distilled['student_steps']),
                                      spacing=spacing, backend=backend)
    except (CheckpointError, OSError, BackendError, ValueError, KeyError) as exc:
        why = f'{type(exc).__name__}: {exc}'
    if why is not None:
        return None, ('warn', f'fast_model {stem}: not used ({why})')
    return sampler, ('info' if ours else 'warn',
                     f'fast model {stem} ({sampler.steps} DDIM steps) takes over below '
                     'min_sample_steps while clips run over the budget'
                     + ('' if ours else '; it was distilled from another model than this one'))


def _serve(conn, model: str, scene_cfg: Dict[str, Any], seed: int, steps: int,
           threads: int, niceness: int = 0, spacing: Optional[str] = None,
           policy: str = 'other', backend: str = 'torch', clips=None,
           fast: Optional[Tuple[str, bool]] = None) -> None:
    """Child main loop: build the scene, then answer (method, args) requests."""
    ignore_interrupts()  # the parent decides when we stop (Ctrl-C reaches us too)
    if niceness > 0:
        # Generation is throughput work with a second of slack; the streams of the parent
        # and the other nodes must get a core within a millisecond when they wake.
        os.nice(niceness)
    # Before torch starts its threads, so that they inherit it. SCHED_IDLE: any task of
    # another policy that wakes preempts the model at once (unprivileged on Linux).
    refused = set_policy(policy) if policy != 'other' else None
    import torch
    from mcis_ros.core.interaction.factory import build_scene
    try:
        torch.set_num_threads(threads)
        scene = build_scene(model or None, steps=steps, spacing=spacing, seed=seed,
                            backend=backend, scene_cfg=from_dict(SceneConfig, scene_cfg),
                            record=False)
        sampler = scene.sampler
        fast_sampler, fast_note = _fast_sampler(fast, sampler, model, spacing, backend)
        conn.send(('ok', {'clip': to_dict(sampler.bundle.clip_cfg), 'pid': os.getpid(),
                          'policy_refused': refused, 'backend': sampler.backend,
                          'fast_steps': fast_sampler.steps if fast_sampler else None,
                          'fast_note': fast_note}))
    except Exception as exc:  # noqa: B902 - report any start-up failure to the parent
        conn.send(('error', f'{type(exc).__name__}: {exc}'))
        return

    output = _ClipOutput(clips)
    writer = _Writer()

    def _clip_values(result, checkpoint=None):
        # checkpoint: (path, playing clip, stream grid t0_ns, stream identity) or None
        out = output.clip_values(scene, result, send=checkpoint is None)
        if checkpoint is not None:  # the scene as this clip ends, with the tail
            index = int(result.clip_index)
            path, playing, t0_ns, stream = checkpoint
            state = scene.resume_state()
            arrays = dict(state.arrays, **{f'joints/{c}': v for c, v in output.last.items()})
            tail = [output.sent[k] for k in sorted(output.sent) if playing <= k <= index]
            clip = output.sent[index]
            # (none of these arrays changes after this: the thread writes them as they are)
            writer.put(lambda: resume.save(Path(path), resume.with_tail(
                ResumeState(state.meta, arrays), tail, t0_ns, stream)),
                lambda: output.send(clip))
        out['checkpoint_error'] = writer.error
        return out

    def reset(n, checkpoint=None):
        output.sent.clear()
        return _clip_values(scene.reset(n), checkpoint)

    def step(plan, steps_now, use_fast=False, checkpoint=None):
        if use_fast and fast_sampler is None:
            raise SceneError('this scene has no fast model')
        result = scene.step(plan, steps=fast_sampler.steps if use_fast else steps_now,
                            rebalance=False, sampler=fast_sampler if use_fast else None)
        return dict(_clip_values(result, checkpoint), steps=result.steps, fast=bool(use_fast))

    def restore(path, max_age_s):
        state = resume.load(Path(path), max_age_s)
        scene.restore(state)
        output.sent.clear()
        output.last = {k[len('joints/'):]: np.asarray(v, dtype=np.float64)
                       for k, v in state.arrays.items()
                       if k.startswith('joints/') and k[len('joints/'):] in scene.characters}
        return {'clip': scene.clip_index, 'frame': scene.frame, 'ids': state.ids,
                'counts': _counts(scene)}

    def apply_rebalance(text):
        scene.apply_rebalance(RebalancePlan.from_json(text))

    def rebalance():
        return scene.rebalance().to_json()

    handlers = {
        'reset': reset, 'step': step, 'snapshot': lambda: scene.snapshot().to_json(),
        'apply_rebalance': apply_rebalance, 'rebalance': rebalance,
        'add_character': scene.add_character, 'remove_character': scene.remove_character,
        'counts': lambda: _counts(scene), 'restore': restore,
        'set_config': lambda cfg: scene.set_config(from_dict(SceneConfig, cfg)),
    }
    while True:
        try:
            method, args = conn.recv()
        except (EOFError, OSError):
            return
        if method == 'stop':
            writer.close()
            conn.send(('ok', None))
            return
        try:
            reply = ('ok', handlers[method](*args))
        except (SceneError, ValueError) as exc:
            reply = ('refused', str(exc))
        except Exception as exc:  # noqa: B902 - report, keep serving
            reply = ('error', f'{type(exc).__name__}: {exc}')
        try:
            conn.send(reply)
        except OSError:  # the node is gone (killed while this call ran): end quietly
            return


class SceneProcess:
    """Proxy of an InteractionScene living in a child process (see the module docstring)."""

    def __init__(self, model: str, scene_cfg: SceneConfig, seed: int, steps: int,
                 threads: int, start_timeout_s: float = 120.0, niceness: int = 0,
                 spacing: Optional[str] = None, policy: str = 'other', backend: str = 'torch',
                 clips=None, fast: Optional[Tuple[str, bool]] = None, method: str = 'spawn'):
        """
        Start the child; ``clips``: the sending end of a clip pipe (core/processes.py).

        The child takes that end over (this process's copy is closed once it runs); without
        one the clips' values go nowhere (``reset`` and ``step`` return metadata only).
        ``fast``: ``(stem, own_only)`` of a distilled student that ``step(..., fast=True)``
        generates with (see ``_fast_sampler``); :attr:`fast_steps` is None where there is
        none, and :attr:`fast_note` says what became of it. ``method``: how the child
        starts (``processes.start_child``; ``'forkserver'`` after ``warm_forkserver`` with
        :data:`PRELOAD`: torch is loaded already).
        """
        try:
            self.proc, self.conn, value = start_child(
                _serve, (model, to_dict(scene_cfg), seed, steps, threads, niceness, spacing,
                         policy, backend, clips, fast),
                'scene', start_timeout_s, SceneProcessError, method)
        finally:
            if clips is not None:
                clips.close()
        self.cfg = scene_cfg
        self.method = method
        self.clip_cfg = value['clip']
        self.pid = value['pid']
        self.policy_refused: Optional[str] = value['policy_refused']
        self.backend: str = value['backend']  # the denoiser's, 'torch' or 'onnxruntime'
        self.fast_steps: Optional[int] = value['fast_steps']  # the fast model's DDIM steps
        self.fast_note: Optional[Tuple[str, str]] = value['fast_note']

    def _call(self, method: str, *args) -> Any:
        if not self.proc.is_alive():
            raise SceneProcessError('the scene process has stopped')
        try:
            self.conn.send((method, args))
            status, value = self.conn.recv()
        except (EOFError, OSError, BrokenPipeError) as exc:
            raise SceneProcessError(f'the scene process stopped answering ({exc})') from exc
        if status == 'refused':
            raise SceneError(value)
        if status == 'error':
            raise SceneProcessError(value)
        return value

    def reset(self, n: int, checkpoint: Optional[Checkpoint] = None) -> Dict[str, Any]:
        """Start the scene; return the first clip's metadata (see ``_ClipOutput``, ``step``)."""
        return self._call('reset', int(n), _checkpoint_args(checkpoint))

    def step(self, plan: Dict[int, int], steps: int, fast: bool = False,
             checkpoint: Optional[Checkpoint] = None) -> Dict[str, Any]:
        """
        Generate the next clip (no rebalance) with ``steps`` DDIM steps; its metadata.

        ``fast``: with the fast model (at its own steps; SceneError where there is none).
        ``checkpoint``: the resume file to write first, ``(path, playing, t0_ns, stream)``:
        the scene at the clip's end and the tail, the clips from ``playing`` (the one the
        stream plays) to this one, on the stream's frame grid ``t0_ns``, and the stream
        process that has them (``stream``: processes.process_identity; resume.with_tail).
        The clip goes to the stream once the file is written, by a thread of the child
        (``_Writer``); ``checkpoint_error`` in the result: the last write that failed.
        """
        return self._call('step', dict(plan), int(steps), bool(fast),
                          _checkpoint_args(checkpoint))

    def snapshot(self) -> SceneSnapshot:
        """Return the scene snapshot."""
        return SceneSnapshot.from_json(self._call('snapshot'))

    def apply_rebalance(self, plan: RebalancePlan) -> None:
        """Carry out a plan (raises SceneError if it does not fit)."""
        self._call('apply_rebalance', plan.to_json())

    def rebalance(self) -> RebalancePlan:
        """Rebalance with the scene's own plan and return it."""
        return RebalancePlan.from_json(self._call('rebalance'))

    def add_character(self, cid: Optional[str], pose: Optional[Sequence[float]]) -> str:
        """Add a character (SceneError on a bad request)."""
        return self._call('add_character', cid, None if pose is None else tuple(pose))

    def remove_character(self, cid: str) -> None:
        """Remove a character (SceneError on a bad request)."""
        self._call('remove_character', cid)

    def counts(self) -> Tuple[int, int, int]:
        """Return (real characters, virtual characters, next clip index)."""
        return tuple(self._call('counts'))

    def restore(self, path: Path, max_age_s: float) -> Dict[str, Any]:
        """
        Go on from the resume file ``path`` instead of a reset (no clip generated yet).

        Return ``{'clip', 'frame', 'ids': {id: virtual}, 'counts'}``; SceneError naming the
        problem (and the scene unchanged) if the file is missing, stale or does not fit.
        """
        return self._call('restore', str(path), float(max_age_s))

    def set_config(self, cfg: SceneConfig) -> None:
        """Use a new scene config from the next call on."""
        self._call('set_config', to_dict(cfg))
        self.cfg = dataclasses.replace(cfg)

    def close(self) -> None:
        """Stop the child (politely, then for good; a stopped child is continued first)."""
        stop_child(self.proc, self.conn)
