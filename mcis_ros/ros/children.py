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
The synthesis node's two child processes, started together and joined by the clip pipe.

Kept apart from :mod:`mcis_ros.ros.stream` so that the stream process, which imports that
module when it starts, never loads the model's libraries (torch) that the scene process
needs: the stream stays a small process (about 90 MB resident).
"""

import threading
from typing import Callable, Dict, List, Optional, Tuple

from mcis_ros.core import paths
from mcis_ros.core.config import LiveConfig, sampler_spacing, SceneConfig
from mcis_ros.core.interaction.remote import SceneProcess, SceneProcessError
from mcis_ros.core.processes import clip_pipe, forkserver_available, forkserver_pid
from mcis_ros.ros.stream import StreamProcess, StreamProcessError, StreamSettings


def start_children(namespace: str, name: str, live: LiveConfig, model: str,
                   scene_cfg: SceneConfig, settings: StreamSettings,
                   on_stream: Optional[Callable[[StreamProcess], None]] = None
                   ) -> Tuple[SceneProcess, StreamProcess]:
    """
    Start the synthesis node's scene process and stream process (``name``), joined by a pipe.

    The scene process sends each clip's joint values over the pipe, the stream yields to it
    (``generation_yield_ms``, while a whole clip is buffered). ``on_stream(stream)`` is
    called as soon as the stream process runs, while the scene process may still be
    starting (a resumed node hands it the tail then); a StreamProcessError in it is left
    for the caller to find (the stream is gone). ValueError if either fails or the model's
    frame rate is not ``live.fps``.
    """
    receiver, sender = clip_pipe()
    # Both start at once (the stream in a thread of its own): the scene process's start
    # (torch and the model) takes longest, and a restart waits for both.
    started: Dict[str, object] = {}

    def start_stream() -> None:
        try:
            started['stream'] = StreamProcess(namespace, name, live.fps, receiver,
                                              live.stream_priority, settings)
        except StreamProcessError as exc:
            started['error'] = str(exc)
            return
        if on_stream is not None:
            try:
                on_stream(started['stream'])
            except StreamProcessError:
                pass  # the stream died: the node finds out (StreamProcess.alive)
    thread = threading.Thread(target=start_stream, name='mcis-stream-start', daemon=True)
    thread.start()
    try:
        scene = start_scene(live, model, scene_cfg, sender)
    except ValueError:
        thread.join()
        if 'stream' in started:
            started['stream'].close()
        raise
    thread.join()
    try:
        if 'error' in started:
            raise ValueError(started['error'])
        stream = started['stream']
        if abs(scene.clip_cfg['fps'] - live.fps) > 1e-6:
            stream.close()
            raise ValueError(f'fps {live.fps} differs from the model frame rate '
                             f'{scene.clip_cfg["fps"]}')
    except ValueError:
        scene.close()
        raise
    yield_to_scene(stream, scene, live)
    return scene, stream


def start_scene(live: LiveConfig, model: str, scene_cfg: SceneConfig, sender) -> SceneProcess:
    """Start the scene process with the sending end of a clip pipe; ValueError if it fails."""
    try:
        return SceneProcess(model, scene_cfg, live.seed, live.sample_steps, live.threads,
                            niceness=live.generation_niceness, policy=live.generation_policy,
                            backend=live.model_backend,
                            spacing=sampler_spacing(live.sample_spacing), clips=sender,
                            fast=_fast_model(live), method=scene_start_method(live))
    except SceneProcessError as exc:
        raise ValueError(str(exc)) from exc


def yield_to_scene(stream: StreamProcess, scene: SceneProcess, live: LiveConfig) -> None:
    """Have the stream yield to the scene process (``generation_yield_ms``; 0: never)."""
    if live.generation_yield_ms > 0:
        stream.yield_to(scene.pid, live.generation_yield_ms, int(scene.clip_cfg['clip_frames']),
                        via=forkserver_pid() if scene.method == 'forkserver' else None)


def scene_start_method(live: LiveConfig) -> str:
    """Return how the scene process starts: from the fork server where asked and possible."""
    return 'forkserver' if live.fork_server and forkserver_available() else 'spawn'


def _fast_model(live: LiveConfig) -> Optional[Tuple[str, bool]]:
    """Return the scene process's fast model (LiveConfig.fast), None if there is none."""
    try:
        shipped = str(paths.find(paths.DEFAULT_FAST_MODEL))
    except FileNotFoundError:
        shipped = ''
    return live.fast(shipped) if shipped or live.fast_model else None


def startup_notes(scene: SceneProcess, stream: StreamProcess,
                  live: LiveConfig) -> List[Tuple[str, str]]:
    """Return what the node logs once its children run: ``(level, text)`` pairs."""
    notes = [('info', f'denoiser on {scene.backend} (model_backend {live.model_backend})')]
    if scene.fast_note:
        notes.append(scene.fast_note)
    if scene.policy_refused:
        notes.append(('warn', f'generation_policy {scene.policy_refused}; the generation '
                              'process runs with normal scheduling'))
    if stream.fifo_refused:
        notes.append(('warn', f'stream_priority {live.stream_priority}: SCHED_FIFO refused '
                              f'({stream.fifo_refused}); the stream runs with normal '
                              'scheduling (docs/ros_interfaces.md, "Stream timing")'))
    elif live.stream_priority:
        notes.append(('info', f'stream on SCHED_FIFO priority {live.stream_priority}'))
    return notes
