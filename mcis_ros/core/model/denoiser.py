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
Two-person denoiser in InterGen's design (spec section 4.3), at a configurable size.

Both persons go through the SAME weights (swap symmetry): every block updates person A from
(A, B) and person B from (B, A), both from the previous layer's features. A block is three
residual sub-layers: self-attention, attention to the partner, and a feed-forward layer, each
on an adaptive layer norm driven by the diffusion-timestep embedding (plus an optional
condition vector). The network predicts x0, the clean normalised motion.

One addition to InterGen, switchable with ``ModelConfig.obs_embedding``: a learned vector is
added to the tokens of *observed* frames (the inpainted prefix of the live clip protocol), and
those frames enter the network clean. Module and parameter names follow InterGen's so that an
InterGen checkpoint maps onto this module key for key (see ``intergen_import.py``).
"""

import math
from typing import Dict, Optional, Tuple

from mcis_ros.core.config import ModelConfig
import torch
from torch import nn
import torch.nn.functional as F

MAX_TIMESTEPS = 1000


def sinusoidal_table(length: int, dim: int) -> torch.Tensor:
    """Return the (length, dim) sinusoidal table: even columns sin, odd cos, base 10000."""
    pos = torch.arange(length, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    pe = torch.zeros(length, dim)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div)
    return pe


class PositionalEncoding(nn.Module):
    """Add the sinusoidal frame encoding to (N, T, D) features."""

    def __init__(self, dim: int, max_len: int):
        super().__init__()
        self.register_buffer('pe', sinusoidal_table(max_len, dim), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Add the encoding of frames 0..T-1."""
        return x + self.pe[None, :x.shape[1]]


class TimestepEmbedder(nn.Module):
    """Embed integer diffusion timesteps: sinusoidal lookup, Linear, SiLU, Linear."""

    def __init__(self, dim: int, table: PositionalEncoding):
        super().__init__()
        self.sequence_pos_encoder = table
        self.time_embed = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        """Map (B,) timesteps to (B, D)."""
        return self.time_embed(self.sequence_pos_encoder.pe[t.long()])


class AdaLN(nn.Module):
    """LayerNorm without affine (eps 1e-6) modulated as norm(h) * (1 + scale) + shift."""

    def __init__(self, dim: int, emb_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.emb_layers = nn.Sequential(nn.SiLU(), nn.Linear(emb_dim, 2 * dim))
        nn.init.zeros_(self.emb_layers[1].weight)
        nn.init.zeros_(self.emb_layers[1].bias)

    def modulation(self, emb: torch.Tensor) -> torch.Tensor:
        """Return the (N, 2D) scale-and-shift of (N, D) conditioning."""
        return self.emb_layers(emb)

    def forward(self, h: torch.Tensor, mod: torch.Tensor) -> torch.Tensor:
        """Normalise (N, T, D) features with a (N, 2D) modulation (scale first, then shift)."""
        scale, shift = mod[:, None].chunk(2, dim=-1)
        return self.norm(h) * (1.0 + scale) + shift


class Attention(nn.Module):
    """
    Multi-head attention with nn.MultiheadAttention's parameter names and packed q/k/v.

    ``add_zero_attn`` appends one all-zero key and value after projection (never masked),
    as InterGen's modules do.
    """

    def __init__(self, dim: int, heads: int, dropout: float, add_zero_attn: bool):
        super().__init__()
        self.heads = heads
        self.dropout = dropout
        self.add_zero_attn = add_zero_attn
        self.in_proj_weight = nn.Parameter(torch.empty(3 * dim, dim))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * dim))
        self.out_proj = nn.Linear(dim, dim)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def forward(self, q_in: torch.Tensor, kv_in: torch.Tensor) -> torch.Tensor:
        """Attend from (N, Tq, D) queries to (N, Tk, D) keys/values."""
        n, tq, d = q_in.shape
        if q_in is kv_in:
            q, k, v = F.linear(q_in, self.in_proj_weight, self.in_proj_bias).chunk(3, dim=-1)
        else:
            # Row slices of the packed projection are views: q rows [0, d), k and v [d, 3d).
            q = F.linear(q_in, self.in_proj_weight[:d], self.in_proj_bias[:d])
            k, v = F.linear(kv_in, self.in_proj_weight[d:], self.in_proj_bias[d:]).chunk(2, -1)
        if self.add_zero_attn:
            zero = k.new_zeros(n, 1, d)
            k = torch.cat([k, zero], dim=1)
            v = torch.cat([v, zero], dim=1)
        hd = d // self.heads
        q = q.view(n, tq, self.heads, hd).transpose(1, 2)  # (N, H, Tq, hd)
        k = k.view(n, -1, self.heads, hd).transpose(1, 2)
        v = v.view(n, -1, self.heads, hd).transpose(1, 2)
        out = F.scaled_dot_product_attention(
            q, k, v, dropout_p=self.dropout if self.training else 0.0)
        return self.out_proj(out.transpose(1, 2).reshape(n, tq, d))


class SelfAttentionBlock(nn.Module):
    """Residual self-attention sub-layer on AdaLN."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.norm = AdaLN(cfg.latent_dim, cfg.latent_dim)
        self.attention = Attention(cfg.latent_dim, cfg.num_heads, cfg.attn_dropout,
                                   cfg.add_zero_attn)

    def forward(self, x: torch.Tensor, mod: torch.Tensor) -> torch.Tensor:
        """Return x + SelfAttn(AdaLN(x))."""
        h = self.norm(x, mod)
        return x + self.attention(h, h)


class CrossAttentionBlock(nn.Module):
    """Residual attention to the partner: queries AdaLN(x), keys/values AdaLN'(y)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.norm = AdaLN(cfg.latent_dim, cfg.latent_dim)
        self.xf_norm = AdaLN(cfg.latent_dim, cfg.latent_dim)
        self.attention = Attention(cfg.latent_dim, cfg.num_heads, cfg.attn_dropout,
                                   cfg.add_zero_attn)

    def forward(self, x: torch.Tensor, y: torch.Tensor, mod_x: torch.Tensor,
                mod_y: torch.Tensor) -> torch.Tensor:
        """Return x + Attn(AdaLN(x), AdaLN'(y))."""
        return x + self.attention(self.norm(x, mod_x), self.xf_norm(y, mod_y))


class FeedForward(nn.Module):
    """Residual FFN on AdaLN: Linear, GELU, Dropout, zero-initialised Linear."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.norm = AdaLN(cfg.latent_dim, cfg.latent_dim)
        self.linear1 = nn.Linear(cfg.latent_dim, cfg.ff_dim)
        self.dropout = nn.Dropout(cfg.dropout)
        self.linear2 = nn.Linear(cfg.ff_dim, cfg.latent_dim)
        nn.init.zeros_(self.linear2.weight)
        nn.init.zeros_(self.linear2.bias)

    def forward(self, x: torch.Tensor, mod: torch.Tensor) -> torch.Tensor:
        """Return x + FFN(AdaLN(x))."""
        return x + self.linear2(self.dropout(F.gelu(self.linear1(self.norm(x, mod)))))


class TransformerBlock(nn.Module):
    """One cooperative block: self-attention, partner attention, feed-forward."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.sa_block = SelfAttentionBlock(cfg)
        self.ca_block = CrossAttentionBlock(cfg)
        self.ffn = FeedForward(cfg)

    def norms(self) -> Tuple[AdaLN, AdaLN, AdaLN, AdaLN]:
        """Return the block's four adaptive norms in modulation order."""
        return (self.sa_block.norm, self.ca_block.norm, self.ca_block.xf_norm, self.ffn.norm)

    def forward(self, x: torch.Tensor, y: torch.Tensor, mods: torch.Tensor) -> torch.Tensor:
        """Update x given the partner's previous-layer features y; mods (N, 4, 2D)."""
        x = self.sa_block(x, mods[:, 0])
        x = self.ca_block(x, y, mods[:, 1], mods[:, 2])
        return self.ffn(x, mods[:, 3])


class FinalLayer(nn.Module):
    """Zero-initialised output projection to the feature size."""

    def __init__(self, dim: int, out_dim: int):
        super().__init__()
        self.linear = nn.Linear(dim, out_dim)
        nn.init.zeros_(self.linear.weight)
        nn.init.zeros_(self.linear.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Project (N, T, D) to (N, T, out_dim)."""
        return self.linear(x)


class InterDenoiser(nn.Module):
    """
    Predict clean normalised two-person motion x0 from noisy x_t.

    Tensors are (B, T, 2, F): batch, frames, person, feature (F = 262).
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.latent_dim
        # One table serves frames and diffusion timesteps (as InterGen's); it must cover both.
        self.sequence_pos_encoder = PositionalEncoding(d, max(cfg.max_frames, MAX_TIMESTEPS))
        self.embed_timestep = TimestepEmbedder(d, self.sequence_pos_encoder)
        self.motion_embed = nn.Linear(cfg.feature_dim, d)
        self.text_embed = nn.Linear(cfg.cond_dim, d) if cfg.cond_dim > 0 else None
        self.obs_embed = nn.Parameter(torch.zeros(d)) if cfg.obs_embedding else None
        self.blocks = nn.ModuleList(TransformerBlock(cfg) for _ in range(cfg.num_layers))
        self.out = FinalLayer(d, cfg.feature_dim)
        self._mod_cache: Dict[int, torch.Tensor] = {}
        self._mod_cache_key: Optional[Tuple[int, ...]] = None
        self._fused: Optional[Tuple[torch.Tensor, torch.Tensor]] = None

    def _weights_version(self) -> Tuple[int, ...]:
        """Return the in-place version counters of every tensor the modulations depend on."""
        params = list(self.embed_timestep.parameters())
        for block in self.blocks:
            for norm in block.norms():
                params += list(norm.emb_layers.parameters())
        return tuple(p._version for p in params) + (id(self.blocks),)

    def modulations(self, emb: torch.Tensor) -> torch.Tensor:
        """
        Return every AdaLN's scale-and-shift, (N, layers, 4, 2D), from (N, D) conditioning.

        At inference one fused matmul replaces the 4 x layers small ones (the weights are
        concatenated once and rebuilt whenever they change).
        """
        norms = [n for block in self.blocks for n in block.norms()]
        if self.training or torch.is_grad_enabled():
            mods = torch.stack([n.modulation(emb) for n in norms], dim=1)
        else:
            key = self._weights_version()
            if self._fused is None or self._mod_cache_key != key:
                self._fused = (torch.cat([n.emb_layers[1].weight for n in norms]),
                               torch.cat([n.emb_layers[1].bias for n in norms]))
                self._mod_cache = {}
                self._mod_cache_key = key
            mods = F.linear(F.silu(emb), *self._fused)
        return mods.view(emb.shape[0], len(self.blocks), 4, -1)

    def _cached_modulations(self, t: torch.Tensor) -> Optional[torch.Tensor]:
        """Return (1, layers, 4, 2D) modulations for a batch sharing one timestep, cached."""
        if self.training or torch.is_grad_enabled() or self.text_embed is not None:
            return None
        t0 = int(t[0])
        if not bool((t == t0).all()):
            return None
        mods = self._mod_cache.get(t0) if self._mod_cache_key == self._weights_version() \
            else None
        if mods is None:
            mods = self.modulations(self.embed_timestep(t[:1]))
            self._mod_cache[t0] = mods
        return mods

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, cond: Optional[torch.Tensor] = None,
                mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        """
        Return the predicted x0 (B, T, 2, F).

        ``t``: (B,) integer timesteps in the training scale. ``cond``: (B, cond_dim) or None
        (the null condition, a zero vector, as InterGen's). ``mask``: (B, T) or (B, T, 2)
        observed-frame mask (1 = given; those frames of x_t are expected clean), or None.
        The three steps are public so that an inference backend can run the transformer
        alone (``mcis_ros.core.model.onnx_backend``).
        """
        self.check_inputs(x_t, t)
        return self.transformer(x_t, self.conditioning(t, cond), mask)

    def check_inputs(self, x_t: torch.Tensor, t: torch.Tensor) -> None:
        """Raise ValueError unless x_t is (B, T <= max_frames, 2, F) and t is in range."""
        _, tf, p, f = x_t.shape
        if p != 2 or f != self.cfg.feature_dim:
            raise ValueError(f'x_t must be (B, T, 2, {self.cfg.feature_dim}), got '
                             f'{tuple(x_t.shape)}')
        if tf > self.cfg.max_frames:
            raise ValueError(f'{tf} frames exceed max_frames={self.cfg.max_frames}')
        if int(t.max()) >= self.sequence_pos_encoder.pe.shape[0] or int(t.min()) < 0:
            raise ValueError(f'timesteps must be in [0, {self.sequence_pos_encoder.pe.shape[0]})')

    def conditioning(self, t: torch.Tensor, cond: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Return the AdaLN modulations, (1 or B, L, 4, 2D), of timesteps t and ``cond``."""
        mods = None if cond is not None else self._cached_modulations(t)
        if mods is None:
            emb = self.embed_timestep(t)  # (B, D)
            if self.text_embed is not None:
                if cond is None:
                    cond = emb.new_zeros(t.shape[0], self.cfg.cond_dim)
                emb = emb + self.text_embed(cond)
            elif cond is not None:
                raise ValueError('this model has no condition input (cond_dim = 0)')
            mods = self.modulations(emb)  # (B, L, 4, 2D)
        return mods

    def transformer(self, x_t: torch.Tensor, mods: torch.Tensor,
                    mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Return x0 (B, T, 2, F) from x_t and :meth:`conditioning`'s modulations."""
        b, tf, _, f = x_t.shape
        mods = mods.expand(b, -1, -1, -1).repeat(2, 1, 1, 1)  # both persons: (2B, L, 4, 2D)
        # Persons stacked on the batch axis: rows [0, B) are A, [B, 2B) are B.
        h = self.motion_embed(x_t.permute(2, 0, 1, 3).reshape(2 * b, tf, f))  # (2B, T, D)
        if self.obs_embed is not None and mask is not None:
            m = mask.to(h.dtype)
            # (B, T) for both persons, or (B, T, 2) per person -> (2B, T)
            m = m.repeat(2, 1) if m.dim() == 2 else m.permute(2, 0, 1).reshape(2 * b, tf)
            h = h + m[..., None] * self.obs_embed
        h = self.sequence_pos_encoder(h)
        for i, block in enumerate(self.blocks):
            partner = torch.cat([h[b:], h[:b]], dim=0)
            h = block(h, partner, mods[:, i])
        out = self.out(h)  # (2B, T, F)
        return out.view(2, b, tf, f).permute(1, 2, 0, 3)

    def num_parameters(self) -> int:
        """Return the number of trainable parameters."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)
