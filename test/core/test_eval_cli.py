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

import contextlib
import io
import json
import math

from mcis_ros.cli.main import main
from mcis_ros.core import metrics, paths
from mcis_ros.core.config import ClipConfig, DiffusionConfig, ModelConfig
from mcis_ros.core.model.checkpoint import ModelBundle, save_bundle
from mcis_ros.core.model.denoiser import InterDenoiser
from mcis_ros.core.motion import dataset
import numpy as np
import pytest
import torch

METRICS = ('foot_skate', 'bone_length_cv', 'bone_length_cv_raw', 'penetration_rate',
           'partner_distance_mean_m', 'partner_distance_p5_m', 'partner_capsule_depth_mean_m',
           'partner_capsule_depth_p95_m', 'partner_contact_share', 'partner_deep_share',
           'hip_distance_m2', 'transition_smoothness', 'frechet_distance')
ARGS = ['--pairs', '2', '--seconds', '1', '--fd-seconds', '0.5', '--seed', '3',
        '--threads', '1', '--json']


@pytest.fixture(scope='module')
def data():
    motion_set = dataset.load_motion_set(paths.find(paths.DEFAULT_DATA))
    split = dataset.load_split(paths.find(paths.DEFAULT_SPLIT))
    return motion_set, split


def _tiny_bundle(path, motion_set, seed):
    """Save a random tiny model (window 12 = 8 new + 4 prefix frames); seed picks weights."""
    clip = ClipConfig(clip_frames=8, prefix_frames=4)
    cfg = ModelConfig(latent_dim=16, num_layers=1, num_heads=2, ff_dim=32)
    sampler = dataset.WindowSampler(motion_set.subset([motion_set.takes[0].name]), clip.window)
    normalizer = dataset.compute_normalizer(sampler, stride=50)
    torch.manual_seed(seed)
    model = InterDenoiser(cfg)
    with torch.no_grad():  # the output layer starts at zero: perturb so that models differ
        for param in model.parameters():
            param.add_(0.05 * torch.randn_like(param))
    bundle = ModelBundle(model, cfg, DiffusionConfig(sample_steps=2), clip,
                         normalizer, motion_set.data_version)
    return save_bundle(bundle, path)


def _run(argv):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(argv)
    return rc, out.getvalue()


@pytest.fixture(scope='module')
def reports(tmp_path_factory, data):
    motion_set, _ = data
    root = tmp_path_factory.mktemp('eval')
    out = []
    for seed in (0, 1):
        stem = _tiny_bundle(root / f'model{seed}', motion_set, seed)
        rc, text = _run(['eval', 'model', '--model', str(stem)] + ARGS)
        assert rc == 0
        out.append(json.loads(text))
    return out


def test_report_keys_and_finite_numbers(reports):
    report = reports[0]
    for name in METRICS:
        assert set(report[name]) == {'model', 'data'}
        for side in ('model', 'data'):
            assert isinstance(report[name][side], float) and math.isfinite(report[name][side])
    assert report['frechet_distance']['model'] >= 0.0
    assert 0.0 <= report['penetration_rate']['model'] <= 1.0


def test_model_side_is_rigid(reports):
    """Issue 16: the evaluated skeletons keep their bone lengths; the decoded ones did not."""
    for report in reports:
        assert report['bone_length_cv']['model'] <= 1e-6
        # A random model stretches its bones: what the projection fixed stays visible.
        assert report['bone_length_cv_raw']['model'] > 0.005
        assert report['bone_length_cv_raw']['data'] == report['bone_length_cv']['data']


def test_metadata(reports, data):
    _, split = data
    meta = reports[0]['meta']
    assert meta['frames'] == 30 and meta['fps'] == 30.0 and meta['pairs'] == 2
    # 1 s = 30 frames: a 12-frame first clip and three 8-frame clips, cut at 12, 20, 28.
    assert meta['clips'] == 4 and meta['clip_boundaries'] == [12, 20, 28]
    assert meta['steps'] == 2 and meta['seeds'] == {'generation': 3, 'train_windows': 3}
    assert meta['data_version'] == 'cmu-salsa-v1'
    assert meta['test_takes'] == split['test']
    assert meta['model'].endswith('model0')
    fd = meta['frechet']
    assert fd['window_frames'] == 15 and fd['stride_frames'] == 7
    # Starts 0, 7, 14 in each 30-frame sequence; the train draw matches the model's count.
    assert fd['model_windows'] == 6 and fd['train_windows'] == 6
    assert len(fd['features']) == len(metrics.KINEMATIC_FEATURE_NAMES)


def test_data_side_is_the_test_takes(reports, data):
    motion_set, split = data
    frames = 30
    windows, starts = [], {}
    for take in motion_set.subset(split['test']).takes:
        n = -(-take.num_frames // frames)  # ceil: windows evenly spread, every frame covered
        starts[take.name] = [int(round(s)) for s in np.linspace(0, take.num_frames - frames, n)]
        windows += [take.positions[:, s:s + frames] for s in starts[take.name]]
    persons = np.stack(windows)  # (W, 2, T, 22, 3)
    pairs = np.swapaxes(persons, 1, 2)  # (W, T, 2, 22, 3)
    meta = reports[0]['meta']
    assert meta['data_window_starts'] == starts and meta['data_windows'] == len(windows)
    assert starts['60_04+61_04'][:2] == [0, 30] and starts['60_04+61_04'][-1] == 771 - 30
    depth = metrics.pair_capsule_depth(pairs)  # (W, T)
    p95 = np.percentile(depth, 95)
    assert meta['capsules']['deep_threshold_m'] == pytest.approx(p95, rel=1e-12)
    expect = {
        'foot_skate': metrics.foot_skate(persons, 30.0),
        'penetration_rate': metrics.pair_penetration_rate(pairs),
        'partner_distance_mean_m': metrics.partner_distance(pairs),
        'partner_distance_p5_m': np.percentile(metrics.partner_distances(pairs), 5),
        'partner_capsule_depth_mean_m': np.mean(depth),
        'partner_capsule_depth_p95_m': p95,
        'partner_contact_share': np.mean(depth > 0),
        'partner_deep_share': np.mean(depth > p95),
        'hip_distance_m2': np.mean([metrics.hip_distance(p) for p in persons]),
        'transition_smoothness': np.mean(np.concatenate([
            metrics.transition_smoothness(p, [12, 20, 28]).per_transition for p in persons])),
    }
    data_side = {k: v['data'] for k, v in reports[0].items() if k != 'meta'}
    for name, value in expect.items():
        assert data_side[name] == pytest.approx(value, rel=1e-12), name
    # Data positions are forward kinematics of rigid skeletons.
    assert data_side['bone_length_cv'] < 1e-9
    # Plausible real-data levels: partners ~0.65 m apart, they almost never overlap.
    assert 0.4 < data_side['partner_distance_mean_m'] < 1.0
    assert data_side['penetration_rate'] < 0.05
    # Salsa partners touch: some frames overlap a little, few by much.
    assert 0.0 < data_side['partner_contact_share'] < 1.0
    assert data_side['partner_deep_share'] <= 0.05
    assert data_side['partner_distance_p5_m'] < data_side['partner_distance_mean_m']
    # Another model changes the model side only.
    other = reports[1]
    assert {k: v['data'] for k, v in other.items() if k != 'meta'} == data_side
    assert other['foot_skate']['model'] != reports[0]['foot_skate']['model']


def test_table_output(tmp_path, data):
    stem = _tiny_bundle(tmp_path / 'model', data[0], 0)
    rc, text = _run(['eval', 'model', '--model', str(stem)] + ARGS[:-1])
    assert rc == 0
    lines = text.splitlines()
    assert lines[1].split() == ['metric', 'model', 'data']
    assert [line.split()[0] for line in lines[2:]] == list(METRICS)


def test_errors_exit_2(tmp_path, data, capsys):
    assert main(['eval', 'model', '--model', str(tmp_path / 'missing')]) == 2
    assert 'cannot read model config' in capsys.readouterr().err
    stem = _tiny_bundle(tmp_path / 'model', data[0], 0)
    assert main(['eval', 'model', '--model', str(stem), '--seconds', '1',
                 '--fd-seconds', '2']) == 2
    assert main(['eval', 'model', '--model', str(stem), '--seconds', '60']) == 2
    assert 'longer than every test take' in capsys.readouterr().err
    bad = tmp_path / 'bad.json'
    bad.write_text('{"train": [], "val": [], "test": []}')
    assert main(['eval', 'model', '--model', str(stem), '--split', str(bad)]) == 2
    assert main(['eval', 'model', '--model', str(stem), '--data', str(tmp_path / 'x.npz')]) == 2
    for argv in (['--pairs', '0'], ['--seconds', '-1'], ['--steps', 'x']):
        with pytest.raises(SystemExit) as exc:
            main(['eval', 'model', '--model', str(stem)] + argv)
        assert exc.value.code == 2
