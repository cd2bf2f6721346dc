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


"""The denoiser: shapes, swap symmetry, the fused inference path and its cache."""

from mcis_ros.core.config import ModelConfig
from mcis_ros.core.model.denoiser import InterDenoiser
import pytest
import torch

CFG = ModelConfig(latent_dim=32, num_layers=2, num_heads=4, ff_dim=64, dropout=0.0)


def _model(seed=0):
    torch.manual_seed(seed)
    m = InterDenoiser(CFG)
    with torch.no_grad():
        for p in m.parameters():  # the output layers start at zero; make them matter
            p.add_(0.1 * torch.randn_like(p))
    return m.eval()


def _inputs(b=3, t=12, seed=1):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(b, t, 2, CFG.feature_dim, generator=g)
    mask = torch.zeros(b, t, dtype=torch.bool)
    mask[:, :4] = True
    return x, mask


def test_shapes_and_person_swap_symmetry():
    m = _model()
    x, mask = _inputs()
    t = torch.tensor([5, 500, 999])
    with torch.no_grad():
        out = m(x, t, None, mask)
        swapped = m(x.flip(2), t, None, mask)
    assert out.shape == x.shape
    # The same weights serve both persons: swapping the inputs swaps the outputs.
    torch.testing.assert_close(swapped, out.flip(2), rtol=1e-5, atol=1e-6)


def test_fused_and_cached_inference_equals_the_training_path():
    m = _model()
    x, mask = _inputs()
    for t in (torch.tensor([7, 7, 7]), torch.tensor([3, 400, 999])):
        with torch.enable_grad():
            ref = m(x, t, None, mask).detach()
        with torch.inference_mode():
            fused = m(x, t, None, mask)
            again = m(x, t, None, mask)  # second call: from the per-timestep cache
        torch.testing.assert_close(fused, ref, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(again, ref, rtol=1e-5, atol=1e-6)


def test_cache_follows_weight_changes():
    m = _model()
    x, mask = _inputs()
    t = torch.tensor([100, 100, 100])
    with torch.inference_mode():
        before = m(x, t, None, mask).clone()
    with torch.no_grad():
        m.blocks[0].sa_block.norm.emb_layers[1].bias.add_(0.5)  # in place, as an optimiser
    with torch.enable_grad():
        ref = m(x, t, None, mask).detach()
    with torch.inference_mode():
        after = m(x, t, None, mask)
    assert not torch.allclose(before, after)
    torch.testing.assert_close(after, ref, rtol=1e-5, atol=1e-6)


def test_bad_inputs_are_refused():
    m = _model()
    x, mask = _inputs()
    with pytest.raises(ValueError, match='timesteps'):
        m(x, torch.tensor([1000, 0, 0]), None, mask)
    with pytest.raises(ValueError, match='x_t'):
        m(x[..., :10], torch.tensor([1, 2, 3]), None, mask)
    with pytest.raises(ValueError, match='condition'):
        m(x, torch.tensor([1, 2, 3]), torch.zeros(3, 4), mask)
