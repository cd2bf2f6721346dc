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
Numerical compatibility of our denoiser modules with InterGen's definitions (spec 4.3).

The reference modules below are written from the spec with torch.nn building blocks
(nn.MultiheadAttention with add_zero_attn, LayerNorm without affine): the same weights must
give the same outputs in our modules, so an imported InterGen checkpoint behaves as InterGen.
"""

import math

from mcis_ros.core.config import ModelConfig
from mcis_ros.core.model.denoiser import AdaLN, Attention
from mcis_ros.core.model.intergen_import import (
    convert_state_dict, text_key_shapes, TextEncoderSizes)
from mcis_ros.core.motion.representation import Normalizer
import numpy as np
import pytest
import torch
from torch import nn

F = 262


def _randomise(module: nn.Module, seed: int, scale: float = 0.2) -> None:
    """Overwrite every parameter (zero-initialised ones included) with seeded noise."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(scale * torch.randn(p.shape, generator=gen, dtype=torch.float64))


@pytest.mark.parametrize('zero_attn', [True, False])
@pytest.mark.parametrize('cross', [False, True])
def test_attention_matches_multihead_attention(zero_attn, cross):
    d, heads = 32, 4
    mha = nn.MultiheadAttention(d, heads, dropout=0.1, batch_first=True,
                                add_zero_attn=zero_attn).double().eval()
    _randomise(mha, 0)
    ours = Attention(d, heads, dropout=0.1, add_zero_attn=zero_attn).double().eval()
    ours.load_state_dict(mha.state_dict(), strict=True)  # same names: in_proj_*, out_proj.*
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(3, 7, d, generator=gen, dtype=torch.float64)
    y = torch.randn(3, 5, d, generator=gen, dtype=torch.float64) if cross else x
    valid = torch.zeros(3, y.shape[1], dtype=torch.bool)  # InterGen's all-valid padding mask
    with torch.no_grad():
        ref = mha(x, y, y, key_padding_mask=valid, need_weights=False)[0]
        got = ours(x, y)
    torch.testing.assert_close(got, ref, rtol=1e-12, atol=1e-12)
    if zero_attn:  # the zero key/value changes the result: the test is not vacuous
        plain = nn.MultiheadAttention(d, heads, batch_first=True).double().eval()
        plain.load_state_dict(mha.state_dict())
        with torch.no_grad():
            assert not torch.allclose(plain(x, y, y, need_weights=False)[0], ref, atol=1e-6)


def test_attention_matches_in_float32():
    d, heads = 64, 8
    mha = nn.MultiheadAttention(d, heads, batch_first=True, add_zero_attn=True).eval()
    ours = Attention(d, heads, dropout=0.0, add_zero_attn=True).eval()
    _randomise(mha, 2)
    ours.load_state_dict(mha.state_dict())
    x = torch.randn(2, 30, d, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        torch.testing.assert_close(ours(x, x), mha(x, x, x, need_weights=False)[0],
                                   rtol=1e-5, atol=1e-5)


class RefAdaLN(nn.Module):
    """InterGen's AdaLN: SiLU -> Linear(2D) on emb; LayerNorm(no affine, 1e-6); scale, shift."""

    def __init__(self, d):
        super().__init__()
        self.emb_layers = nn.Sequential(nn.SiLU(), nn.Linear(d, 2 * d))
        self.norm = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)

    def forward(self, h, emb):
        """Return norm(h) * (1 + scale) + shift; scale is the first half."""
        scale, shift = self.emb_layers(emb).chunk(2, dim=-1)
        return self.norm(h) * (1 + scale[:, None]) + shift[:, None]


def test_adaln_matches_intergen_definition():
    d = 16
    ref = RefAdaLN(d).double()
    _randomise(ref, 4, scale=0.5)
    ours = AdaLN(d, d).double()
    ours.load_state_dict(ref.state_dict(), strict=True)  # emb_layers.1.{weight,bias}
    gen = torch.Generator().manual_seed(5)
    h = 3.0 + 2.0 * torch.randn(2, 9, d, generator=gen, dtype=torch.float64)
    emb = torch.randn(2, d, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        got, want = ours(h, ours.modulation(emb)), ref(h, emb)
        # By hand: biased variance, eps 1e-6 inside the root, scale first, then shift.
        lin = ref.emb_layers[1]
        e = nn.functional.linear(emb * torch.sigmoid(emb), lin.weight, lin.bias)
        scale, shift = e[:, None, :d], e[:, None, d:]
        mu = h.mean(-1, keepdim=True)
        var = ((h - mu) ** 2).mean(-1, keepdim=True)
        manual = (h - mu) / torch.sqrt(var + 1e-6) * (1 + scale) + shift
        swapped = (h - mu) / torch.sqrt(var + 1e-6) * (1 + shift) + scale
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(got, manual, rtol=1e-10, atol=1e-10)
    assert not torch.allclose(got, swapped, atol=1e-3)
    fresh = AdaLN(d, d).double()  # zero-initialised modulation = plain normalisation
    torch.testing.assert_close(fresh(h, fresh.modulation(emb)), (h - mu) / torch.sqrt(var + 1e-6))


# A reference InterGen denoiser (spec 4.3) with InterGen's module names and layout:
# x is (B, T, 2 * 262), persons concatenated on the feature axis.

def _table(rows, d):
    pos = torch.arange(rows, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, d, 2).float() * (-math.log(10000.0) / d))
    pe = torch.zeros(rows, d)
    pe[:, 0::2], pe[:, 1::2] = torch.sin(pos * div), torch.cos(pos * div)
    return pe


class RefPE(nn.Module):
    """Hold the sinusoidal table as a persistent buffer."""

    def __init__(self, d, rows):
        super().__init__()
        self.register_buffer('pe', _table(rows, d))  # persistent, as in InterGen's file


class RefTimestep(nn.Module):
    """Embed timesteps: table lookup, Linear, SiLU, Linear."""

    def __init__(self, d, pe):
        super().__init__()
        self.sequence_pos_encoder = pe
        self.time_embed = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))


class RefSelf(nn.Module):
    """Hold the self-attention sub-layer (AdaLN + zero-attn MHA)."""

    def __init__(self, d, heads):
        super().__init__()
        self.norm = RefAdaLN(d)
        self.attention = nn.MultiheadAttention(d, heads, dropout=0.1, batch_first=True,
                                               add_zero_attn=True)


class RefCross(nn.Module):
    """Hold the partner-attention sub-layer (two AdaLNs + zero-attn MHA)."""

    def __init__(self, d, heads):
        super().__init__()
        self.norm = RefAdaLN(d)
        self.xf_norm = RefAdaLN(d)
        self.attention = nn.MultiheadAttention(d, heads, dropout=0.1, batch_first=True,
                                               add_zero_attn=True, kdim=d, vdim=d)


class RefFFN(nn.Module):
    """Hold the feed-forward sub-layer."""

    def __init__(self, d, ff):
        super().__init__()
        self.norm = RefAdaLN(d)
        self.linear1 = nn.Linear(d, ff)
        self.linear2 = nn.Linear(ff, d)
        self.dropout = nn.Dropout(0.1)


class RefBlock(nn.Module):
    """Apply one cooperative block."""

    def __init__(self, d, heads, ff):
        super().__init__()
        self.sa_block = RefSelf(d, heads)
        self.ca_block = RefCross(d, heads)
        self.ffn = RefFFN(d, ff)

    def forward(self, x, y, emb, pad):
        """Apply self-attention, partner attention and FFN, each residual."""
        h = self.sa_block.norm(x, emb)
        h1 = x + self.sa_block.attention(h, h, h, key_padding_mask=pad, need_weights=False)[0]
        q, kv = self.ca_block.norm(h1, emb), self.ca_block.xf_norm(y, emb)
        h2 = h1 + self.ca_block.attention(q, kv, kv, key_padding_mask=pad,
                                          need_weights=False)[0]
        f = self.ffn
        return h2 + f.linear2(f.dropout(nn.functional.gelu(f.linear1(f.norm(h2, emb)))))


class RefOut(nn.Module):
    """Hold the output projection."""

    def __init__(self, d):
        super().__init__()
        self.linear = nn.Linear(d, F)


class RefInterDenoiser(nn.Module):
    """Predict x0 as InterGen does, from (B, T, 524) input."""

    def __init__(self, d, layers, heads, ff, cond, rows):
        super().__init__()
        self.sequence_pos_encoder = RefPE(d, rows)
        self.embed_timestep = RefTimestep(d, self.sequence_pos_encoder)
        self.motion_embed = nn.Linear(F, d)
        self.text_embed = nn.Linear(cond, d)
        self.blocks = nn.ModuleList(RefBlock(d, heads, ff) for _ in range(layers))
        self.out = RefOut(d)

    def forward(self, x, t, cond):
        """Return the x0 prediction (B, T, 524)."""
        b, tf = x.shape[:2]
        pe = self.sequence_pos_encoder.pe
        emb = self.embed_timestep.time_embed(pe[t]) + self.text_embed(cond)
        h_a = self.motion_embed(x[..., :F]) + pe[None, :tf]
        h_b = self.motion_embed(x[..., F:]) + pe[None, :tf]
        pad = ~(torch.ones(b, tf) > 0.5)
        for block in self.blocks:
            h_a, h_b = block(h_a, h_b, emb, pad), block(h_b, h_a, emb, pad)
        return torch.cat([self.out.linear(h_a), self.out.linear(h_b)], dim=-1)


def test_imported_weights_reproduce_intergen_outputs():
    d, layers, heads, ff, cond, rows = 32, 2, 4, 48, 16, 1000
    ref = RefInterDenoiser(d, layers, heads, ff, cond, rows).eval()
    _randomise(ref, 6, scale=0.15)
    gen = torch.Generator().manual_seed(7)
    sd = {'model.decoder.net.' + k: v for k, v in ref.state_dict().items()}
    text = TextEncoderSizes(width=cond, vocab_size=20, context_length=6, clip_layers=1,
                            clip_mlp_dim=32, adapter_layers=2, adapter_ff_dim=24)
    sd.update({'model.' + k: torch.randn(s, generator=gen)
               for k, s in text_key_shapes(text).items()})
    result = convert_state_dict(sd, Normalizer(np.zeros(F), np.ones(F)), num_heads=heads)
    assert result.bundle.model_cfg == ModelConfig(
        latent_dim=d, num_layers=layers, num_heads=heads, ff_dim=ff, dropout=0.1,
        attn_dropout=0.1, cond_dim=cond, max_frames=rows, obs_embedding=False,
        add_zero_attn=True)
    ours = result.bundle.model.eval()
    x = torch.randn(2, 11, 2, F, generator=gen)
    t = torch.tensor([3, 960])
    c = torch.randn(2, cond, generator=gen)
    with torch.no_grad():
        want = ref(x.reshape(2, 11, 2 * F), t, c).reshape(2, 11, 2, F)
        got = ours(x, t, c)
        want_null = ref(x.reshape(2, 11, 2 * F), t, torch.zeros(2, cond)).reshape(2, 11, 2, F)
        got_null = ours(x, t)
    assert want.abs().mean() > 0.1  # random weights: a non-trivial output
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(got_null, want_null, rtol=1e-4, atol=1e-5)
