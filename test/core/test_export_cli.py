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

import xml.etree.ElementTree as ET

from mcis_ros.cli.main import main
from mcis_ros.core.motion.sequence import MotionSequence
from mcis_ros.core.motion.skeleton import default_offsets_m, Skeleton
from mcis_ros.core.motion.urdf import NUM_JOINT_STATES
import numpy as np
import pytest


@pytest.fixture()
def sequence_file(tmp_path):
    """Write a small two-character sequence (a T-pose drifting forward) and return its path."""
    off = default_offsets_m()
    rest = Skeleton(off).rest_positions()
    t = np.arange(12)
    pos = rest[None, None] + np.array([0.0, 0.95, 0.0])
    pos = np.repeat(pos, 12, axis=1) + (0.02 * t)[None, :, None, None] * np.array([0, 0, 1.0])
    pos = np.concatenate([pos, pos + np.array([1.0, 0.0, 0.0])])
    seq = MotionSequence(positions=pos, fps=30.0, character_ids=['ann', 'bob'],
                         skeleton_offsets=np.stack([off, off * 1.1]))
    path = tmp_path / 'seq.npz'
    seq.save(path)
    return path


def _frames(path):
    lines = path.read_text().splitlines()
    return int(next(line for line in lines if line.startswith('Frames:')).split()[1])


def test_bvh_per_character_folder(tmp_path, sequence_file, capsys):
    out = tmp_path / 'bvh'
    assert main(['export', 'bvh', str(sequence_file), str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ['ann.bvh', 'bob.bvh']
    assert _frames(out / 'ann.bvh') == 12
    assert 'wrote' in capsys.readouterr().out


def test_bvh_per_character_from_bvh_name(tmp_path, sequence_file):
    out = tmp_path / 'scene.bvh'
    assert main(['export', 'bvh', str(sequence_file), str(out), '--per-character',
                 '--units', 'm']) == 0
    assert (tmp_path / 'scene_ann.bvh').is_file() and (tmp_path / 'scene_bob.bvh').is_file()
    assert not out.exists()


def test_bvh_single_file(tmp_path, sequence_file):
    out = tmp_path / 'scene.bvh'
    assert main(['export', 'bvh', str(sequence_file), str(out), '--single-file']) == 0
    text = out.read_text()
    assert text.count('\nROOT ') == 2 and 'ROOT ann_pelvis' in text
    assert _frames(out) == 12


def test_bvh_from_data_take(tmp_path):
    out = tmp_path / 'take'
    assert main(['export', 'bvh', '--take', '60_10+61_10', str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ['cmu60.bvh', 'cmu61.bvh']
    assert _frames(out / 'cmu60.bvh') == 431
    # The take may also come after OUT.
    assert main(['export', 'bvh', str(tmp_path / 'x.bvh'), '--take', '60_10+61_10']) == 0
    assert (tmp_path / 'x_cmu61.bvh').is_file()


@pytest.mark.parametrize('argv', [
    ['export', 'bvh', 'missing.npz', 'out'],
    ['export', 'bvh', 'out'],
    ['export', 'bvh', '--take', 'no_such_take', 'out'],
])
def test_bvh_errors_exit_2(tmp_path, monkeypatch, capsys, argv):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith('mcis export: error: ') and '\n' not in err
    assert not (tmp_path / 'out').exists()


def test_bvh_rejects_non_sequence_and_bad_single_file(tmp_path, sequence_file, capsys):
    junk = tmp_path / 'junk.npz'
    junk.write_text('not a zip')
    assert main(['export', 'bvh', str(junk), str(tmp_path / 'o')]) == 2
    assert main(['export', 'bvh', str(sequence_file), str(tmp_path / 'o'), '--single-file']) == 2
    assert main(['export', 'bvh', str(sequence_file), str(tmp_path / 'o'),
                 '--take', '60_01+61_01']) == 2
    assert 'error' in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # argparse: bad choice
        main(['export', 'bvh', str(sequence_file), 'o', '--units', 'inch'])
    assert exc.value.code == 2


def test_urdf_default_and_data_skeleton(tmp_path, capsys):
    out = tmp_path / 'a.urdf'
    assert main(['export', 'urdf', '--out', str(out)]) == 0
    robot = ET.parse(out).getroot()
    movable = [j for j in robot.findall('joint') if j.get('type') != 'fixed']
    assert len(movable) == NUM_JOINT_STATES
    assert robot.find('link').get('name') == 'world'
    out_b = tmp_path / 'b.urdf'
    assert main(['export', 'urdf', '--out', str(out_b), '--prefix', 'b/', '--skeleton',
                 'cmu61', '--parent-frame', 'map', '--list-joints']) == 0
    text = out_b.read_text()
    assert 'name="b/left_knee_y"' in text and '<link name="map"' in text
    printed = capsys.readouterr().out.splitlines()
    assert printed[-NUM_JOINT_STATES] == 'b/pelvis_tx'


def test_urdf_from_sequence_and_stdout(tmp_path, sequence_file, capsys):
    assert main(['export', 'urdf', '--out', '-', '--skeleton', f'{sequence_file}:bob']) == 0
    text = capsys.readouterr().out
    root = ET.fromstring(text)
    assert root.tag == 'robot'
    assert main(['export', 'urdf', '--out', '-', '--skeleton', f'{sequence_file}:1']) == 0
    assert capsys.readouterr().out == text


@pytest.mark.parametrize('skeleton', ['nobody', 'missing.npz:a', 'SEQ:zed'])
def test_urdf_bad_skeleton_exits_2(tmp_path, sequence_file, capsys, skeleton):
    skeleton = skeleton.replace('SEQ', str(sequence_file))
    assert main(['export', 'urdf', '--out', str(tmp_path / 'x.urdf'),
                 '--skeleton', skeleton]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith('mcis export: error: ') and '\n' not in err
    assert not (tmp_path / 'x.urdf').exists()


def test_urdf_bad_prefix_exits_2(tmp_path):
    assert main(['export', 'urdf', '--out', str(tmp_path / 'x.urdf'), '--prefix', 'a b']) == 2
