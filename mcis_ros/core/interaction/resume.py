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
Resume files: everything a live scene needs to go on after its process died.

A :class:`ResumeState` holds the state of an :class:`~mcis_ros.core.interaction.scene.
InteractionScene` at the end of one clip (``InteractionScene.resume_state``): every character
(id, virtual flag, rank, skeleton, the last frames of its history that the next clip inpaints),
the groups and clusters, the clip and frame counters, the id counters and both random
generators, so that a scene restored from it (``InteractionScene.restore``) generates the same
next clip as the scene it was taken from, bit for bit. The live stream adds the last joint
values it sent per character (``joints/<id>``), so that continuous joints stay unwrapped.

On disk it is one safetensors file (the arrays; the rest as JSON in its metadata), written to
a temporary name and renamed over the old one, so that a reader sees the old file or the new
one, never half of one. Nothing in it is unpickled; a file that does not parse, or does not
fit the scene, raises :class:`ResumeError` naming the problem.

The live node also keeps the clips it has generated from the one playing on (the *tail*:
:func:`with_tail`, joint values as float32 ``tail/<clip>/<id>``, their frames, the stream's
frame grid and the stream process that has them in the metadata) and the state at the end of
the newest of them. After a crash, the old stream process plays the tail itself if it still
runs (it drains), else the new node sends the part still ahead of the wall clock to its new
stream (:func:`tail_clips`) while its generation process starts; either way on the old frame
grid, so that the subscribers get every frame that was made, as if the stream had paused,
and the new scene goes on from the end of the tail.
"""

from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path
import time
from typing import Any, Dict, List, Optional, Sequence

from mcis_ros.core.processes import ClipValues
import numpy as np

FORMAT = 'mcis-resume'
VERSION = 1
MAX_FILE_BYTES = 256 * 1024 * 1024


class ResumeError(ValueError):
    """A resume file that is missing, stale, malformed or made for another scene."""


@dataclass
class ResumeState:
    """A scene's state at the end of one clip: JSON-able ``meta`` and named ``arrays``."""

    meta: Dict[str, Any]
    arrays: Dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def clip(self) -> int:
        """Return the index of the next clip the restored scene generates."""
        return int(self.meta['clip_index'])

    @property
    def ids(self) -> Dict[str, bool]:
        """Return ``{id: virtual}`` of every character."""
        return {c['id']: bool(c['virtual']) for c in self.meta['characters']}


def resume_path(resume_file: str, max_age_s: float, namespace: str,
                node: str) -> Optional[Path]:
    """
    Return the resume file of node ``node`` in ``namespace`` (None: resuming is off).

    ``resume_file`` when given, else ``$ROS_HOME/mcis/domain<ROS_DOMAIN_ID>_<namespace>_
    <node>.resume`` (ROS_HOME defaults to ``~/.ros``, as for ROS logs; the domain 0), the
    namespace's slashes turned into underscores: two graphs on one host, in other domains or
    namespaces, never resume each other's scene.
    """
    if max_age_s <= 0:
        return None
    if resume_file:
        return Path(resume_file).expanduser()
    home = Path(os.environ.get('ROS_HOME') or Path.home() / '.ros').expanduser()
    domain = os.environ.get('ROS_DOMAIN_ID', '').strip() or '0'
    stem = '_'.join([f'domain{domain}'] + [part for part in namespace.split('/') if part]
                    + [node])
    return home / 'mcis' / f'{stem}.resume'


def save(path: Path, state: ResumeState) -> None:
    """Write ``state`` to ``path`` atomically (a temporary file renamed over it)."""
    from safetensors.numpy import save_file
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(state.meta, format=FORMAT, version=VERSION, saved_unix=time.time())
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.tmp')
    arrays = {k: np.ascontiguousarray(v) for k, v in state.arrays.items()}
    try:
        save_file(arrays, str(tmp), metadata={'state': json.dumps(meta)})
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def load(path: Path, max_age_s: Optional[float] = None) -> ResumeState:
    """
    Read a resume file; ResumeError naming the problem if it cannot be used.

    ``max_age_s``: refuse a file written longer ago than this (a scene from another run).
    """
    from safetensors import safe_open
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise ResumeError(f'{path}: cannot read ({exc.strerror or exc})') from None
    if size > MAX_FILE_BYTES:
        raise ResumeError(f'{path}: {size} bytes, more than a resume file holds '
                          f'({MAX_FILE_BYTES})')
    try:
        with safe_open(str(path), framework='numpy') as f:
            header = f.metadata() or {}
            arrays = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as exc:  # noqa: B902 - safetensors raises several kinds on bad files
        raise ResumeError(f'{path}: not a safetensors file ({exc})') from None
    try:
        meta = json.loads(header['state'])
    except (KeyError, TypeError, ValueError):
        raise ResumeError(f'{path}: no resume state in its metadata') from None
    if not isinstance(meta, dict) or meta.get('format') != FORMAT:
        raise ResumeError(f'{path}: not an {FORMAT} file')
    if meta.get('version') != VERSION:
        raise ResumeError(f'{path}: version {meta.get("version")!r}, this build reads '
                          f'{VERSION}')
    saved = meta.get('saved_unix')
    if not isinstance(saved, (int, float)):
        raise ResumeError(f'{path}: saved_unix missing')
    age = time.time() - float(saved)
    if max_age_s is not None and age > max_age_s:
        raise ResumeError(f'{path}: written {age:.0f} s ago, more than resume_max_age_s '
                          f'= {max_age_s:g} s (a scene of an earlier run)')
    return ResumeState(meta, arrays)


def discard(path: Optional[Path]) -> None:
    """Remove a resume file (a scene that stopped cleanly is not resumed); never raises."""
    if not path:
        return
    try:
        Path(path).unlink()
    except OSError:
        pass


def with_tail(state: ResumeState, clips: Sequence, t0_ns: Optional[int],
              stream: Optional[Sequence[int]] = None) -> ResumeState:
    """
    Return ``state`` with the generated clips ``clips`` (ClipValues) that end where it is.

    ``t0_ns``: the stream's frame 0 wall time (its grid; None before it has one: the tail
    is kept without a grid and never played). ``stream``: ``(pid, start ticks)`` of the
    stream process that has the clips (processes.process_identity): a stream that outlives
    its node plays them itself (it drains), and the next node's stream starts after them.
    """
    arrays = dict(state.arrays)
    tail = []
    for clip in clips:
        for cid, values in clip.values.items():
            arrays[f'tail/{int(clip.index)}/{cid}'] = np.asarray(values, dtype=np.float32)
        tail.append({'clip': int(clip.index), 'start': int(clip.start),
                     'frames': int(clip.frames),
                     'virtual': {c: bool(v) for c, v in clip.virtual.items()}})
    meta = dict(state.meta, tail=tail, tail_t0_ns=None if t0_ns is None else int(t0_ns),
                tail_stream=None if stream is None else [int(v) for v in stream])
    return ResumeState(meta, arrays)


def tail_clips(state: ResumeState, fps: float, from_ns: int) -> List[ClipValues]:
    """
    Return the tail's frames due from ``from_ns`` on the saved frame grid, as whole clips.

    The first clip is cut to start at the first frame due at or after ``from_ns``; clips
    already over are left out, and so is the whole tail when its grid is unknown or it
    ends before ``from_ns`` (the new scene then starts where the tail ends, on a new grid).
    ResumeError if the tail does not fit the state (clips not contiguous, not ending at the
    state's frame, a character's values missing or of the wrong length).
    """
    tail, t0 = state.meta.get('tail') or [], state.meta.get('tail_t0_ns')
    if not tail or not isinstance(t0, int):
        return []
    period = 1e9 / fps
    first = max(0, math.ceil((from_ns - t0) / period - 1e-6))  # the first frame due then
    out, frame = [], None
    try:
        for entry in tail:
            index, start, frames = int(entry['clip']), int(entry['start']), int(entry['frames'])
            virtual = {str(c): bool(v) for c, v in dict(entry['virtual']).items()}
            if frame is not None and start != frame:
                raise ResumeError(f'tail clip {index} starts at frame {start}, not {frame}')
            frame = start + frames
            values = {c: state.arrays[f'tail/{index}/{c}'] for c in virtual}
            if any(len(v) != frames for v in values.values()):
                raise ResumeError(f'tail clip {index}: values of another length than '
                                  f'{frames} frames')
            cut = max(0, first - start)
            if cut < frames:
                out.append(ClipValues(index, start + cut, frames - cut,
                                      {c: np.asarray(v[cut:], dtype=np.float64)
                                       for c, v in values.items()}, virtual))
    except ResumeError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise ResumeError(f'a tail that does not parse ({type(exc).__name__}: {exc})') from None
    if frame != int(state.meta.get('frame', -1)):
        raise ResumeError(f'the tail ends at frame {frame}, the state is at '
                          f'{state.meta.get("frame")}')
    return out
