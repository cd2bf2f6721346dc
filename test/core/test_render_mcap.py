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
``mcis render rec.mcap``: recorded visualizer markers back to pictures.

The recording is written here with ``mcap_ros2``'s writer from markers that
``mcis_ros.ros.markers`` built for a small synthetic scene, with the full MarkerArray message
definition (as ``ros2 bag record`` stores it) generated from the installed ``.msg`` files.
"""

import os
from pathlib import Path
import re
import sys

import imageio.v3 as iio
from mcis_ros.cli.main import main
from mcis_ros.core.config import VisualizerConfig
from mcis_ros.core.motion.skeleton import default_offsets_m, PARENTS
from mcis_ros.ros.markers import MarkerBuilder, SceneView
from mcis_ros.viz.mcap_reader import McapReadError, read_marker_mcap
from mcis_ros.viz.render import character_colour, GHOST_COLOUR
import numpy as np
import pytest

FPS = 10.0
PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
              'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}
SEPARATOR = '=' * 80


def _msg_file(pkg: str, name: str) -> Path:
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for prefix in prefixes + [sys.prefix]:
        path = Path(prefix) / 'share' / pkg / 'msg' / f'{name}.msg'
        if path.is_file():
            return path
    pytest.skip(f'no {pkg}/msg/{name}.msg installed')


def message_definition(type_name: str) -> str:
    """Return the concatenated ROS 2 message definition of ``pkg/msg/Name`` (rosbag2 style)."""
    pkg, _, name = type_name.split('/')
    todo, seen, parts = [(pkg, name)], set(), []
    while todo:
        pkg, name = todo.pop(0)
        if (pkg, name) in seen:
            continue
        seen.add((pkg, name))
        text = _msg_file(pkg, name).read_text()
        parts.append(text if not parts else f'{SEPARATOR}\nMSG: {pkg}/{name}\n{text}')
        for line in text.splitlines():
            line = line.split('#', 1)[0].strip()
            if not line or '=' in line.split()[0]:
                continue
            base = re.sub(r'(\[.*\]|<=\d+)$', '', line.split()[0])
            base = re.sub(r'<=\d+', '', base)
            if base in PRIMITIVES:
                continue
            if base == 'Header':
                todo.append(('std_msgs', 'Header'))
            elif '/' in base:
                bits = base.split('/')
                todo.append((bits[0], bits[-1]))
            else:
                todo.append((pkg, base))
    return '\n'.join(parts)


def _rest_pose() -> np.ndarray:
    off = default_offsets_m()
    pos = np.zeros((22, 3))
    for j in range(1, 22):
        pos[j] = pos[PARENTS[j]] + off[j]
    pos[:, 1] -= pos[:, 1].min()
    return pos


def _scene_positions(frames: int) -> dict:
    """Motion-frame joint positions (T, 22, 3) of c0, c1 (a pair) and virtual v0, v1."""
    t = np.arange(frames) / FPS
    out = {}
    for k, (cid, x0, z0) in enumerate((('c0', -0.6, 0.0), ('c1', 0.6, 0.0),
                                       ('v0', -0.6, 2.5), ('v1', 0.6, 2.5))):
        p = np.repeat(_rest_pose()[None], frames, axis=0)
        p[..., 0] += x0
        p[..., 2] += z0 + 0.2 * np.sin(2 * np.pi * 0.5 * t + k)[:, None]
        out[cid] = p
    return out


def write_recording(path: Path, frames: int = 15, v1_leaves_at: int = 10,
                    topic: str = '/mcis/markers') -> dict:
    """Write a recording of ``frames`` MarkerArrays at FPS; return the positions drawn."""
    from mcap_ros2.writer import Writer
    from rclpy.serialization import serialize_message  # noqa: F401 (type support loads)
    pos = _scene_positions(frames)
    slots = {'c0': 0, 'c1': 1, 'v0': 2, 'v1': 3}
    partners = {'c0': 'c1', 'c1': 'c0', 'v0': 'v1', 'v1': 'v0'}
    builder = MarkerBuilder(lifetime_s=1.0)
    t0 = 1_700_000_000 * 10**9
    with open(path, 'wb') as f:
        writer = Writer(f)
        schema = writer.register_msgdef('visualization_msgs/msg/MarkerArray',
                                        message_definition('visualization_msgs/msg/MarkerArray'))
        for i in range(frames):
            ids = [c for c in ('c0', 'c1', 'v0', 'v1') if not (c == 'v1' and i >= v1_leaves_at)]
            view = SceneView(ids, np.stack([pos[c][i] for c in ids]),
                             [c.startswith('v') for c in ids], slots, partners,
                             {5: ('c0', 'c1', 'v0', 'v1')})
            stamp = t0 + int(round(i * 1e9 / FPS))
            array = builder.build(view, VisualizerConfig(), stamp)
            writer.write_message(topic, schema, array, log_time=stamp + 3_000_000)
        writer.finish()
    return pos


def _count_near(img: np.ndarray, rgb, tol: float = 40.0) -> int:
    target = np.array(rgb) * 255.0
    return int(np.sum(np.linalg.norm(img[..., :3].astype(np.float64) - target, axis=-1) < tol))


def test_recording_reads_back_as_the_scene(tmp_path):
    rec = tmp_path / 'run.mcap'
    pos = write_recording(rec)
    seq = read_marker_mcap(rec)
    assert seq.character_ids == ['c0', 'c1', 'v0', 'v1']
    assert seq.fps == pytest.approx(FPS)
    assert seq.num_frames == 15
    assert list(seq.virtual) == [False, False, True, True]
    for i, cid in enumerate(seq.character_ids):
        frames = 10 if cid == 'v1' else 15
        # Positions survive REP-103 and back (float32 in the sequence).
        np.testing.assert_allclose(seq.positions[i, :frames], pos[cid][:frames], atol=1e-5)
    # One clip until v1 leaves, one after; partners and the cluster of each clip.
    assert list(seq.clip_starts) == [0, 10]
    assert seq.active.tolist() == [[True] * 4, [True, True, True, False]]
    assert seq.partners[0].tolist() == [1, 0, 3, 2]
    assert seq.partners[1].tolist() == [1, 0, -1, -1]
    assert seq.clusters[0].tolist() == [5, 5, 5, 5]
    assert seq.meta['source'] == 'mcap'


def test_cli_renders_a_recording_in_the_character_colours(tmp_path, capsys):
    rec = tmp_path / 'run.mcap'
    write_recording(rec)
    out = tmp_path / 'run.gif'
    assert main(['render', str(rec), '--out', str(out), '--fps', '5', '--duration-s', '1',
                 '--trail-s', '0']) == 0
    assert str(out) in capsys.readouterr().out
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == 5
    grey = tuple(int(GHOST_COLOUR[k:k + 2], 16) / 255.0 for k in (1, 3, 5))
    for img in (frames[0], frames[-1]):
        assert _count_near(img, character_colour(0)) > 50    # c0
        assert _count_near(img, character_colour(1)) > 50    # c1
        # The virtual pair is ghosted (grey over white), not in a character colour.
        assert _count_near(img, character_colour(2)) == 0
        assert _count_near(img, grey, tol=90.0) > 50


def test_cli_rejects_unreadable_and_markerless_recordings(tmp_path, capsys):
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'\x89MCAP0\r\n but then nothing useful')
    other = tmp_path / 'other.mcap'
    write_recording(other, frames=3, topic='/elsewhere/markers_a')
    with open(other, 'rb') as f:
        data = f.read()
    two = tmp_path / 'two.mcap'
    from mcap_ros2.writer import Writer
    with open(two, 'wb') as f:
        writer = Writer(f)
        schema = writer.register_msgdef('std_msgs/msg/String',
                                        message_definition('std_msgs/msg/String'))
        writer.write_message('/chatter', schema, {'data': 'hello'}, log_time=1)
        writer.finish()
    errors = []
    for path in (junk, two):
        assert main(['render', str(path), '--out', str(tmp_path / 'x.gif')]) == 2
        errors.append(capsys.readouterr().err.strip())
        assert errors[-1].startswith('mcis render: error:') and '\n' not in errors[-1]
    assert 'not a readable MCAP' in errors[0]
    assert 'no /mcis/markers MarkerArray topic' in errors[1]
    assert not (tmp_path / 'x.gif').exists()
    # A single MarkerArray topic under another name is taken; a wrong explicit one is not.
    assert data and read_marker_mcap(other).num_frames == 3
    with pytest.raises(McapReadError, match='/elsewhere/markers_a'):
        read_marker_mcap(other, topic='/mcis/markers')
