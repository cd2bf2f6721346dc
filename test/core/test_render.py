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

"""Rendering of motion sequences to GIF / PNG / MP4, and the ``mcis render`` command."""

import imageio.v3 as iio
from mcis_ros.cli.main import main
from mcis_ros.core.config import ConfigError
from mcis_ros.core.motion.sequence import MotionSequence
from mcis_ros.core.motion.skeleton import default_offsets_m, PARENTS
from mcis_ros.viz.render import (character_colour, character_styles, frame_indices, render,
                                 RenderConfig, RenderError)
import numpy as np
import pytest

FPS = 30.0
W, H = 320, 240


def _rest_pose() -> np.ndarray:
    off = default_offsets_m()
    pos = np.zeros((22, 3))
    for j in range(1, 22):
        pos[j] = pos[PARENTS[j]] + off[j]
    pos[:, 1] -= pos[:, 1].min()        # feet on the floor
    return pos


def _pair(virtual=(False, False), seconds=2.0) -> MotionSequence:
    """Two characters 1.2 m apart facing each other, swaying and walking sideways."""
    t = np.arange(int(seconds * FPS)) / FPS
    rest = _rest_pose()
    pos = np.zeros((2, t.size, 22, 3))
    for c, x0 in enumerate((-0.6, 0.6)):
        p = np.repeat(rest[None], t.size, axis=0)
        if c == 1:
            p[..., 0] *= -1.0
            p[..., 2] *= -1.0
        p[:, :, 0] += x0
        p[:, :, 2] += 0.3 * np.sin(2 * np.pi * 0.5 * t)[:, None]
        p[:, 18:, 1] += 0.1 * np.sin(2 * np.pi * t)[:, None]   # arms
        pos[c] = p
    return MotionSequence(pos, FPS, ['lead', 'follow'], virtual=np.array(virtual),
                          partners=np.array([[1, 0]]), meta={'name': 'pair'})


def _count_near(img: np.ndarray, rgb, tol: float = 40.0) -> int:
    target = np.array(rgb) * 255.0
    dist = np.linalg.norm(img[..., :3].astype(np.float64) - target, axis=-1)
    return int(np.sum(dist < tol))


def _config(**kw) -> RenderConfig:
    base = {'render_fps': 10.0, 'width_px': W, 'height_px': H, 'dpi': 50}
    base.update(kw)
    return RenderConfig(**base)


def test_gif_has_one_frame_per_tick_and_draws_both_characters(tmp_path):
    seq = _pair()
    out = tmp_path / 'pair.gif'
    result = render(seq, out, _config(duration_s=1.5, partner_lines=True))
    assert out.is_file() and result.size_bytes == out.stat().st_size > 0
    frames = iio.imread(out, index=None)
    assert frames.shape[:3] == (15, H, W)              # 1.5 s x 10 fps
    assert result.frames == 15 and result.size == (W, H)
    assert iio.immeta(out, index=0)['loop'] == 0
    for rgb in (character_colour(0), character_colour(1)):
        assert _count_near(frames[0], rgb) > 100
        assert _count_near(frames[-1], rgb) > 100
    assert not np.array_equal(frames[0], frames[-1])  # it moves


def test_gif_frame_delays_keep_the_frame_rate(tmp_path):
    out = tmp_path / 'rate.gif'
    render(_pair(), out, _config(render_fps=15.0, duration_s=2.0))
    delays = [iio.immeta(out, index=i)['duration'] for i in range(30)]
    assert set(delays) <= {60, 70}
    assert sum(delays) == 2000


def test_png_contact_sheet_and_single_frame(tmp_path):
    seq = _pair()
    sheet = tmp_path / 'sheet.png'
    render(seq, sheet, _config(sheet_frames=4, sheet_columns=2))
    img = iio.imread(sheet)
    assert img.shape[:2] == (2 * H, 2 * W)
    for tile in (img[:H, :W], img[H:, W:]):
        assert _count_near(tile, character_colour(0)) > 100
    single = tmp_path / 'one.png'
    result = render(seq, single, _config(sheet_frames=1, start_s=1.0))
    assert iio.imread(single).shape[:2] == (H, W) and result.frames == 1


def test_hidden_virtual_character_is_not_drawn(tmp_path):
    seq = _pair(virtual=(False, True))
    shown, hidden, ghost = (tmp_path / f'{m}.png' for m in ('show', 'hide', 'ghost'))
    render(seq, shown, _config(virtual='show', sheet_frames=1))
    render(seq, hidden, _config(virtual='hide', sheet_frames=1))
    render(seq, ghost, _config(virtual='ghost', sheet_frames=1))
    follow = character_colour(1)
    assert _count_near(iio.imread(shown), follow) > 100
    assert _count_near(iio.imread(hidden), follow) == 0
    assert _count_near(iio.imread(ghost), follow) == 0
    assert _count_near(iio.imread(hidden), character_colour(0)) > 100


def test_styles_by_group_inactive_and_virtual():
    pos = np.zeros((4, 20, 22, 3))
    seq = MotionSequence(pos, FPS, list('abcd'), virtual=np.array([0, 0, 0, 1], bool),
                         clip_starts=np.array([0, 10]),
                         partners=np.array([[2, -1, 0, -1], [-1, -1, -1, -1]]),
                         active=np.array([[1, 1, 1, 1], [1, 1, 0, 1]], bool))
    by_group = character_styles(seq, 5, 'by_group', 'ghost')
    assert by_group[0][:3] == by_group[2][:3] == character_colour(0)
    assert by_group[1][:3] == character_colour(1)
    assert by_group[3][3] < 1.0                        # ghost: semi-transparent grey
    later = character_styles(seq, 15, 'by_group', 'hide')
    assert later[2] is None and later[3] is None       # inactive, hidden virtual
    assert character_styles(seq, 5)[2][:3] == character_colour(2)


def test_frame_indices_and_config_checks():
    seq = _pair(seconds=2.0)
    idx = frame_indices(seq, 15.0, start_s=0.5, duration_s=1.0)
    assert idx.size == 15 and idx[0] == 15 and idx[-1] == 15 + 28
    assert frame_indices(seq, 15.0, start_s=1.5).size == 8   # cut at the end
    with pytest.raises(RenderError):
        frame_indices(seq, 15.0, start_s=5.0)
    with pytest.raises(ConfigError, match='colour'):
        RenderConfig(colour='rainbow')
    with pytest.raises(RenderError, match='format'):
        render(seq, '/tmp/x.bmp', _config())


def test_mp4(tmp_path):
    pytest.importorskip('imageio_ffmpeg')
    import imageio.v2 as iio2
    out = tmp_path / 'pair.mp4'
    render(_pair(), out, _config(duration_s=1.0))
    reader = iio2.get_reader(out, 'ffmpeg')
    try:
        assert reader.count_frames() == 10
        assert reader.get_meta_data()['size'] == (W, H)
    finally:
        reader.close()


def test_cli_renders_a_sequence_file(tmp_path, capsys):
    seq_path = tmp_path / 'pair.npz'
    _pair().save(seq_path)
    out = tmp_path / 'out' / 'pair.png'
    assert main(['render', str(seq_path), '--out', str(out), '--sheet-frames', '2']) == 0
    assert out.is_file() and str(out) in capsys.readouterr().out


def test_cli_errors_exit_2(tmp_path, capsys):
    seq_path = tmp_path / 'pair.npz'
    _pair().save(seq_path)
    junk = tmp_path / 'junk.npz'
    junk.write_bytes(b'not a zip file')
    record = tmp_path / 'run.mcap'
    record.write_bytes(b'')
    cases = [
        [str(tmp_path / 'missing.npz'), '--out', str(tmp_path / 'x.gif')],
        [str(seq_path), '--out', str(tmp_path / 'x.bmp')],
        [str(junk), '--out', str(tmp_path / 'x.gif')],
        [str(tmp_path / 'seq.txt'), '--out', str(tmp_path / 'x.gif')],
        [str(record), '--out', str(tmp_path / 'x.gif')],
        ['--take', 'no_such_take', '--out', str(tmp_path / 'x.gif')],
        [str(seq_path), '--start-s', '10', '--out', str(tmp_path / 'x.gif')],
        ['--out', str(tmp_path / 'x.gif')],
    ]
    errors = []
    for argv in cases:
        assert main(['render'] + argv) == 2, argv
        errors.append(capsys.readouterr().err.strip())
        assert errors[-1].startswith('mcis render: error:') and '\n' not in errors[-1]
    assert 'not a readable MCAP' in errors[4]
    assert not (tmp_path / 'x.gif').exists()
