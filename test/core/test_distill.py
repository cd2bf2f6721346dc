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

"""Distillation of the DDIM sampler (mcis train distill): a tiny random teacher, real runs."""

import csv
import dataclasses
import json

from mcis_ros.cli.main import main
from mcis_ros.core import paths
from mcis_ros.core.config import (
    ClipConfig, ConfigError, DiffusionConfig, DistillConfig, ModelConfig, TrainConfig)
from mcis_ros.core.model.checkpoint import load_bundle, ModelBundle, save_bundle
from mcis_ros.core.model.denoiser import InterDenoiser
from mcis_ros.core.model.distill import (
    Distiller, file_sha256, generated_mse, run_sampler, student_inputs)
from mcis_ros.core.motion import dataset
from mcis_ros.core.motion.representation import heading_frame
from mcis_ros.core.sampler.clips import PairClipSampler
from mcis_ros.core.sampler.ddim import expand_mask
from mcis_ros.core.sampler.schedule import ddim_step, NoiseSchedule
import numpy as np
import pytest
from safetensors.torch import load_file
import torch

TRAIN_TAKE, VAL_TAKE = '60_01+61_01', '60_11+61_11'


@pytest.fixture(scope='module')
def sets():
    """One training take and the validation take of the shipped data (a tiny slice)."""
    data = dataset.load_motion_set(paths.find(paths.DEFAULT_DATA))
    return data.subset([TRAIN_TAKE]), data.subset([VAL_TAKE])


@pytest.fixture(scope='module')
def teacher(sets, tmp_path_factory):
    """Return the stem of a saved random tiny model: 8 new + 4 prefix frames per window."""
    train_set, _ = sets
    clip = ClipConfig(clip_frames=8, prefix_frames=4)
    cfg = ModelConfig(latent_dim=16, num_layers=1, num_heads=2, ff_dim=32, dropout=0.0)
    normalizer = dataset.compute_normalizer(dataset.WindowSampler(train_set, clip.window),
                                            stride=50)
    torch.manual_seed(0)
    model = InterDenoiser(cfg)
    with torch.no_grad():  # the output layer starts at zero: perturb so that it does something
        for param in model.parameters():
            param.add_(0.1 * torch.randn_like(param))
    bundle = ModelBundle(model, cfg, DiffusionConfig(sample_steps=4, sample_spacing='quadratic'),
                         clip, normalizer, train_set.data_version, {'note': 'tiny teacher'})
    return save_bundle(bundle, tmp_path_factory.mktemp('teacher') / 'teacher')


def _cfg(student_steps=1, iterations=40, **train):
    train = {'batch_size': 16, 'lr': 3e-3, 'iterations': iterations, 'warmup_iterations': 5,
             'ema_decay': 0.8, 'log_every': 10, 'val_every': 20, 'checkpoint_every': 20,
             'threads': 1, **train}
    return DistillConfig(student_steps=student_steps, teacher_steps=4, chunk_size=32,
                         pool_chunks=2, refresh_every=10, teacher_batch=64, val_windows=32,
                         train=TrainConfig(**train))


def _distiller(teacher, sets, out, cfg):
    train_set, val_set = sets
    return Distiller(load_bundle(teacher), cfg, train_set, val_set, out,
                     teacher.with_suffix('.safetensors'))


def test_the_one_step_student_gets_closer_to_the_teacher_than_the_teacher_itself(
        teacher, sets, tmp_path):
    d = _distiller(teacher, sets, tmp_path / 'run', _cfg())
    bundle = d.run(progress=False)
    rows = list(csv.DictReader(open(tmp_path / 'run' / 'log.csv')))
    val = [float(r['val_mse']) for r in rows if r['val_mse']]
    assert [int(r['iteration']) for r in rows if r['val_mse']] == [0, 20, 40]
    # Held out: the student's 1-step run against the teacher's 4-step run, from the same
    # noise and prefix. Iteration 0 is the teacher itself at 1 step.
    assert val[-1] < 0.7 * val[0], val
    assert bundle.distilled['val_mse'] == pytest.approx(val[-1], rel=1e-5)
    start = bundle.distilled['val_mse_teacher_at_student_steps']
    assert start == pytest.approx(val[0], rel=1e-5)
    # The same on fresh windows of the training take, through the sampler the scene uses.
    t = load_bundle(teacher)
    schedule = NoiseSchedule()
    sampler = dataset.WindowSampler(sets[0], t.clip_cfg.window, seed=99)
    x0 = t.normalizer.normalize(torch.from_numpy(sampler.sample(48)))
    mask = torch.zeros(48, t.clip_cfg.window, dtype=torch.bool)
    mask[::2, :t.clip_cfg.prefix_frames] = True
    noise = torch.randn(x0.shape, generator=torch.Generator().manual_seed(5))
    target = run_sampler(t.model, schedule, 4, 'quadratic', noise, x0, mask, 64)
    one = {name: run_sampler(m, schedule, 1, 'quadratic', noise, x0, mask, 64)
           for name, m in (('teacher', t.model), ('student', bundle.model))}
    err = {k: float(generated_mse(v, target, mask)) for k, v in one.items()}
    assert err['student'] < 0.7 * err['teacher'], err
    # Observed frames are the data's in every run (inpainting).
    assert torch.equal(one['student'][mask], x0[mask])


def test_killed_run_resumes_at_the_saved_iteration_with_identical_state(teacher, sets, tmp_path):
    cfg = _cfg(iterations=40)
    whole = _distiller(teacher, sets, tmp_path / 'whole', cfg)
    whole.run(progress=False)

    class Killed(Exception):
        pass

    def kill_at_30(row):
        if row['iteration'] == 30:
            raise Killed

    first = _distiller(teacher, sets, tmp_path / 'killed', cfg)
    with pytest.raises(Killed):
        first.run(progress=False, on_log=kill_at_30)
    assert json.loads((tmp_path / 'killed' / 'state.json').read_text())['iteration'] == 20
    saved = load_file(str(tmp_path / 'killed' / 'state.safetensors'))
    again = _distiller(teacher, sets, tmp_path / 'killed', cfg)
    assert again.load_state() and again.iteration == 20 and again.chunks_made == 2
    for k, v in again.model.state_dict().items():  # what was saved is what is loaded
        assert torch.equal(v, saved[f'model.{k}']), k
    again.run(progress=False)
    a = load_file(str(tmp_path / 'whole' / 'state.safetensors'))
    b = load_file(str(tmp_path / 'killed' / 'state.safetensors'))
    assert set(a) == set(b)
    for k in a:  # weights, EMA, AdamW moments, RNG, target pool: as if never killed
        assert torch.equal(a[k], b[k]), k
    ja = json.loads((tmp_path / 'whole' / 'state.json').read_text())
    jb = json.loads((tmp_path / 'killed' / 'state.json').read_text())
    for key in ('iteration', 'chunks_made', 'rng_numpy', 'opt_scalars', 'val_mse_last'):
        assert ja[key] == jb[key], key
    # The log is the uninterrupted run's: rows past the saved iteration are dropped.
    logs = [list(csv.DictReader(open(tmp_path / run / 'log.csv')))
            for run in ('whole', 'killed')]
    assert [r['iteration'] for r in logs[1]] == ['0', '10', '20', '30', '40']
    for key in ('iteration', 'mse', 'val_mse', 'targets_made'):
        assert [r[key] for r in logs[0]] == [r[key] for r in logs[1]], key
    # A changed setting is not resumed silently.
    other = _distiller(teacher, sets, tmp_path / 'killed', _cfg(iterations=50))
    with pytest.raises(ValueError, match='other distillation settings'):
        other.load_state()


def test_two_step_student_trains_on_the_ideal_ddim_path(teacher, sets, tmp_path):
    schedule = NoiseSchedule()
    ts = schedule.timesteps(2, 'quadratic')
    assert ts == [999, 250]  # t_i = 999 (i/n)^2, rounded: 999 * 0.25 = 249.75
    noise = torch.randn(3, 12, 2, 262)
    target = torch.randn(3, 12, 2, 262)
    mask = torch.zeros(3, 12, dtype=torch.bool)
    mask[:2, :4] = True
    x, t = student_inputs(schedule, ts, noise, mask, target)
    assert x.shape == (6, 12, 2, 262) and t.tolist() == [999] * 3 + [250] * 3
    x2 = ddim_step(schedule, noise, target, 999, 250)
    assert torch.equal(x[3:], torch.where(mask[:, :, None, None], target, x2))
    assert torch.equal(x[:3][~mask], noise[~mask]) and torch.equal(x[:3][mask], target[mask])
    d = _distiller(teacher, sets, tmp_path / 'two', _cfg(student_steps=2, iterations=20))
    bundle = d.run(progress=False)
    assert bundle.distilled['timesteps'] == [999, 250]
    assert bundle.diffusion_cfg.sample_steps == 2
    assert bundle.distilled['val_mse'] < bundle.distilled['val_mse_teacher_at_student_steps']


def test_bundle_describes_the_student_and_the_sampler_runs_it_at_its_timesteps(
        teacher, sets, tmp_path):
    d = _distiller(teacher, sets, tmp_path / 'run', _cfg(iterations=10))
    d.run(progress=False)
    stem = tmp_path / 'run' / 'model'
    meta = json.loads(stem.with_suffix('.json').read_text())
    assert meta['diffusion']['sample_steps'] == 1
    assert meta['diffusion']['sample_spacing'] == 'quadratic'
    dist = meta['distilled']
    assert dist['teacher'] == 'teacher.safetensors'
    assert dist['teacher_sha256'] == file_sha256(teacher.with_suffix('.safetensors'))
    assert len(dist['teacher_sha256']) == 64
    assert (dist['teacher_steps'], dist['spacing'], dist['student_steps']) == (4, 'quadratic', 1)
    assert dist['iterations'] == 10 and dist['timesteps'] == [999] and dist['seconds'] >= 0
    bundle = load_bundle(stem)  # the ordinary strict safetensors path
    assert bundle.distilled == dist and bundle.diffusion_cfg.sample_steps == 1
    assert load_bundle(teacher).distilled == {}
    # The sampler's 1 step is the training timestep, whatever spacing a caller asks for.
    seen = []

    class Spy(torch.nn.Module):

        def __init__(self, model):
            super().__init__()
            self.inner = model

        def forward(self, x, t, cond=None, mask=None):
            seen.append(sorted(set(t.tolist())))
            return self.inner(x, t, cond, mask)

    for spacing in (None, 'quadratic', 'trailing', 'leading'):
        sampler = PairClipSampler(bundle, spacing=spacing)
        assert sampler.steps == 1 and sampler.spacing_for(1) == 'quadratic'
        sampler.model = Spy(sampler.model)
        frame = heading_frame(np.zeros((2, 3)), np.zeros(2))
        feats = sampler.first_clip(frame, torch.Generator().manual_seed(0))
        hist = feats[:, -4:]
        nxt = sampler.next_clip(hist[:, :, 0], hist[:, :, 1], torch.Generator().manual_seed(1))
        assert feats.shape == (2, 12, 2, 262) and nxt.shape == (2, 8, 2, 262)
        assert np.isfinite(nxt).all()
    assert seen == [[999]] * 8
    # Other step counts keep the asked spacing (leading at 2 steps: 500, 0).
    assert PairClipSampler(bundle, spacing='leading').spacing_for(2) == 'leading'


def test_cli_distils_ships_and_refuses_bad_arguments(teacher, tmp_path, monkeypatch, capsys):
    data = paths.find(paths.DEFAULT_DATA)
    monkeypatch.setattr(paths, 'PACKAGE_DIR', tmp_path / 'pkg')  # --ship writes here
    split = tmp_path / 'split.json'
    split.write_text(json.dumps({'train': [TRAIN_TAKE], 'val': [VAL_TAKE], 'test': []}))
    argv = ['train', 'distill', '--teacher', str(teacher), '--data', str(data),
            '--split', str(split),
            '--student-steps', '1', '--teacher-steps', '3', '--iterations', '3',
            '--batch-size', '4',
            '--chunk-size', '8', '--threads', '1', '--quiet', '--out', str(tmp_path / 'run')]
    assert main(argv + ['--ship']) == 0
    out = capsys.readouterr().out
    assert '1-step student of 3 quadratic teacher steps, 3 iterations' in out
    shipped = tmp_path / 'pkg' / 'assets' / paths.DEFAULT_FAST_MODEL
    bundle = load_bundle(shipped)
    assert bundle.distilled['iterations'] == 3 and bundle.diffusion_cfg.sample_steps == 1
    # The run is resumed: nothing left to do, the same model again.
    assert main(argv) == 0
    assert '3 iterations' in capsys.readouterr().out
    for bad, said in ((['--student-steps', '3'], '--student-steps 3: must be one of 1, 2'),
                      (['--teacher-steps', '1'], '--teacher-steps 1: must be an integer > '
                                                 'student_steps (1)'),
                      (['--student-steps', '2', '--teacher-steps', '2'], '--teacher-steps 2'),
                      (['--teacher', str(tmp_path / 'nope')], 'nope.json: cannot read model '
                                                              'config')):
        assert main(argv + bad) == 2, bad
        err = capsys.readouterr().err
        assert said in err and err.count('\n') == 1, err
    with pytest.raises(SystemExit) as exc:
        main(argv + ['--spacing', 'cubic'])
    assert exc.value.code == 2


def test_config_refuses_what_cannot_be_distilled():
    with pytest.raises(ConfigError, match='student_steps'):
        DistillConfig(student_steps=3)
    with pytest.raises(ConfigError, match='teacher_steps'):
        DistillConfig(student_steps=2, teacher_steps=2)
    with pytest.raises(ConfigError, match='loss'):
        DistillConfig(loss='l1')
    assert dataclasses.replace(DistillConfig(), student_steps=2).train.lr == 3e-4


def test_a_batch_wide_mask_covers_both_persons():
    """expand_mask took (B, T) for both persons in its docstring but refused it."""
    like = torch.zeros(2, 5, 2, 3)
    mask = torch.zeros(2, 5, dtype=torch.bool)
    mask[0, :2] = True
    full = expand_mask(mask, like)
    assert full.shape == like.shape
    assert full[0, :2].all() and not full[0, 2:].any() and not full[1].any()


def test_shipped_fast_model_is_a_two_step_student_of_the_shipped_model():
    try:
        stem = paths.find(paths.DEFAULT_FAST_MODEL)
    except FileNotFoundError:
        pytest.skip('no shipped model_fast')
    bundle = load_bundle(stem)
    assert bundle.diffusion_cfg.sample_steps == 2
    assert bundle.distilled['timesteps'] == [999, 250]
    teacher = paths.find(paths.DEFAULT_MODEL).with_suffix('.safetensors')
    assert bundle.distilled['teacher_sha256'] == file_sha256(teacher)
    assert stem.with_suffix('.safetensors').stat().st_size <= 25e6
