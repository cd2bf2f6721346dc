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

"""The ONNX Runtime backend: the torch denoiser's x0 and clips, and clear refusals."""

import contextlib
import io
import json
import sys

from mcis_ros.cli.main import main
from mcis_ros.core import paths
from mcis_ros.core.config import ConfigError, LiveConfig, ModelConfig, SceneConfig
from mcis_ros.core.interaction.remote import SceneProcess
from mcis_ros.core.model.denoiser import InterDenoiser
from mcis_ros.core.model.onnx_backend import (
    BackendError, inference_model, OnnxDenoiser, onnxruntime_available, resolve_backend)
from mcis_ros.core.motion.representation import heading_frame
from mcis_ros.core.sampler.clips import PairClipSampler
import numpy as np
import pytest
import torch

needs_ort = pytest.mark.skipif(not onnxruntime_available(),
                               reason='onnxruntime / onnx not installed (mcis_ros[onnx])')


def _x0(model, x, t, cond=None, mask=None):
    with torch.no_grad():
        return model(x, t, cond, mask)


@needs_ort
@pytest.mark.parametrize('batch, frames', [(1, 40), (7, 40), (5, 12)])
def test_x0_equals_the_torch_forward(shipped_bundle, batch, frames):
    model = shipped_bundle.model
    onnx = OnnxDenoiser(model, threads=1)
    g = torch.Generator().manual_seed(batch)
    x = torch.randn(batch, frames, 2, model.cfg.feature_dim, generator=g)
    per_pair = torch.randint(0, 1000, (batch,), generator=g)
    shared = torch.full((batch,), 333)
    mask3 = torch.rand(batch, frames, 2, generator=g) < 0.3
    for t in (per_pair, shared):
        for mask in (None, mask3[..., 0], mask3):
            want = _x0(model, x, t, mask=mask)
            got = onnx(x, t, None, mask)
            assert got.shape == want.shape and got.dtype == torch.float32
            dims = None if mask is None else mask.dim()
            assert float((got - want).abs().max()) < 1e-4, (t[:3], dims)
    assert not model.training  # building the backend leaves the module in eval mode


@needs_ort
def test_a_conditioned_model_without_observation_embedding():
    torch.manual_seed(0)
    cfg = ModelConfig(latent_dim=32, num_layers=2, num_heads=4, ff_dim=64, cond_dim=8,
                      obs_embedding=False, max_frames=64)
    model = InterDenoiser(cfg).eval()
    with torch.no_grad():
        for p in model.parameters():  # the output layer starts at zero: make it say something
            p.normal_(0.0, 0.1)
    onnx = OnnxDenoiser(model, threads=1)
    x = torch.randn(3, 20, 2, cfg.feature_dim)
    t = torch.tensor([10, 500, 999])
    cond = torch.randn(3, 8)
    want = _x0(model, x, t, cond)
    assert float(want.abs().max()) > 0.1
    assert float((onnx(x, t, cond) - want).abs().max()) < 1e-4
    assert float((onnx(x, t) - _x0(model, x, t)).abs().max()) < 1e-4  # the null condition


@needs_ort
def test_clips_match_the_torch_backend(shipped_bundle):
    frame = heading_frame(np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 1.0]]), np.array([0.0, 1.0]))
    clips = {}
    for backend in ('torch', 'onnxruntime'):
        sampler = PairClipSampler(shipped_bundle, steps=4, spacing='quadratic',
                                  backend=backend)
        assert sampler.backend == backend
        gen = torch.Generator().manual_seed(3)
        first = sampler.first_clip(frame, gen)
        k = sampler.clip.prefix_frames
        clips[backend] = sampler.next_clip(first[:, -k:, 0], first[:, -k:, 1], gen)
    diff = np.abs(clips['torch'] - clips['onnxruntime']).max()
    assert diff < 1e-3, diff
    assert np.abs(clips['torch']).max() > 0.1


@needs_ort
def test_the_scene_process_reports_its_backend():
    scene = SceneProcess(str(paths.find(paths.DEFAULT_MODEL)), SceneConfig(), seed=0, steps=2,
                         threads=1, backend='onnxruntime')
    try:
        assert scene.backend == 'onnxruntime'
        assert sorted(scene.reset(2)['ids'])
    finally:
        scene.close()


def test_auto_takes_what_is_installed(monkeypatch, shipped_bundle):
    want = 'onnxruntime' if onnxruntime_available() else 'torch'
    assert resolve_backend('auto') == want
    assert resolve_backend('torch') == 'torch'
    assert inference_model(shipped_bundle.model, 'torch') is shipped_bundle.model
    monkeypatch.setitem(sys.modules, 'onnxruntime', None)  # as if it were not installed
    assert resolve_backend('auto') == 'torch'
    with pytest.raises(BackendError, match=r'onnxruntime.*pip install'):
        resolve_backend('onnxruntime')
    with pytest.raises(BackendError, match='onnxruntime'):
        PairClipSampler(shipped_bundle, backend='onnxruntime')


def test_unknown_backends_are_refused_by_name():
    with pytest.raises(ValueError, match="'tensorrt'"):
        resolve_backend('tensorrt')
    with pytest.raises(ConfigError, match='model_backend'):
        LiveConfig(model_backend='tensorrt')


def test_bench_backends_times_both_in_one_run(shipped_bundle):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(['bench', 'backends', '--pairs', '2', '--threads', '1', '--repeats', '1',
                   '--json'])
    assert rc == 0
    report = json.loads(out.getvalue())
    # 4 layers over 80 tokens of width 128 are about 0.15 GFLOP (brief: 2.8 ms per call)
    assert 0.1 < report['gflop_per_pair_forward'] < 0.2
    (row,) = report['rows']
    assert (row['pairs'], row['threads']) == (2, 1)
    assert row['torch_ms'] > 0 and row['matmul_gflop_per_s'] > 0
    if onnxruntime_available():
        assert report['backends'] == ['torch', 'onnxruntime']
        assert row['torch_over_onnxruntime'] == pytest.approx(
            row['torch_ms'] / row['onnxruntime_ms'], rel=0.02)


@needs_ort
def test_the_exported_graph_is_cached_and_a_damaged_cache_is_replaced(monkeypatch, tmp_path):
    monkeypatch.setenv('MCIS_CACHE_DIR', str(tmp_path))
    torch.manual_seed(1)
    cfg = ModelConfig(latent_dim=32, num_layers=2, num_heads=4, ff_dim=64, max_frames=64)
    model = InterDenoiser(cfg).eval()
    first = OnnxDenoiser(model, threads=1)
    assert not first.from_cache and first.cache_path.parent == tmp_path / 'onnx'
    graph = first.cache_path.read_bytes()
    second = OnnxDenoiser(model, threads=1)
    assert second.from_cache and second.cache_path == first.cache_path
    x = torch.randn(2, 12, 2, cfg.feature_dim)
    t = torch.tensor([10, 900])
    assert torch.equal(first(x, t), second(x, t))
    # Other weights, another key: never the graph of the first model.
    with torch.no_grad():
        next(model.parameters()).add_(0.01)
    other = OnnxDenoiser(model, threads=1)
    assert other.cache_path != first.cache_path and not other.from_cache
    # A damaged file is exported again and replaced; it never reaches a session.
    other.cache_path.write_bytes(b'\x08\x07garbage')
    again = OnnxDenoiser(model, threads=1)
    assert not again.from_cache and again.cache_path.read_bytes() != b'\x08\x07garbage'
    assert OnnxDenoiser(model, threads=1).from_cache
    # Off: exported every time, nothing written.
    monkeypatch.setenv('MCIS_ONNX_CACHE', 'off')
    first.cache_path.unlink()
    assert OnnxDenoiser(model, threads=1).cache_path is None
    assert graph and not first.cache_path.exists()
