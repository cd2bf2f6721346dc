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
The live clip protocol for one or many pairs at once.

A character's history is kept as 262-d feature rows in the WORLD frame (positions and
velocities in world coordinates; rotations and contacts as they are). To generate the next
clip of a pair, the window of ``prefix_frames + clip_frames`` frames is set up in person A's
canonical frame at the first prefix frame, each person's OWN last ``prefix_frames`` rows are
the observed (inpainted) frames, and the model fills the rest; the result is mapped back to
world. A first clip (no history) generates the whole window from noise and places it with a
given world frame. Both are batched over pairs.

The DDIM step count is an argument of every call (``steps``; None: the sampler's default,
:attr:`PairClipSampler.steps`), never state that a caller changes between calls; the guidance
callback finds the count it runs under in its :class:`ClipContext`. A distilled student
(``bundle.distilled``, mcis_ros.core.model.distill) runs its own step count at the timesteps
it was trained at, whatever spacing is asked (:meth:`PairClipSampler.spacing_for`).
"""

from dataclasses import dataclass
from typing import Callable, Optional

from mcis_ros.core.metrics.kinematic import bone_lengths
from mcis_ros.core.model.checkpoint import ModelBundle
from mcis_ros.core.model.onnx_backend import backend_name, inference_model
from mcis_ros.core.motion.representation import (
    canonical_frame, CanonicalFrame, feature_positions, heading_frame, rigid_features,
    transform_features)
from mcis_ros.core.sampler.ddim import sample
from mcis_ros.core.sampler.schedule import NoiseSchedule
import numpy as np
import torch

# guidance(x0_norm (B,T,2,F), step, t, context) -> x0_norm; context describes the batch.
ClipGuidance = Callable[[torch.Tensor, int, int, 'ClipContext'], torch.Tensor]


@dataclass
class ClipContext:
    """What a guidance callback needs to know about the batch being generated."""

    frame: CanonicalFrame      # per-pair canonical frame, batch (B,)
    observed_mask: np.ndarray  # (B, T, 2) bool
    prefix_frames: int
    bundle: ModelBundle
    steps: int                 # DDIM steps of this run (the guidance is scaled for them)


def run_spacing(bundle: ModelBundle, steps: int, spacing: str) -> str:
    """Return the spacing a run of ``steps`` steps asked for ``spacing`` uses (spacing_for)."""
    distilled = bundle.distilled
    if distilled and int(steps) == int(distilled.get('student_steps', -1)):
        return str(distilled.get('spacing', spacing))
    return spacing


class PairClipSampler:
    """Generate clips for batches of pairs with a trained model bundle."""

    def __init__(self, bundle: ModelBundle, steps: Optional[int] = None,
                 spacing: Optional[str] = None, eta: Optional[float] = None, threads: int = 0,
                 backend: str = 'torch'):
        self.bundle = bundle
        dcfg = bundle.diffusion_cfg
        self._steps = self._checked(int(steps or dcfg.sample_steps))
        self.spacing = spacing or dcfg.sample_spacing
        self.eta = dcfg.eta if eta is None else float(eta)
        self.schedule = NoiseSchedule(dcfg.train_steps, dcfg.schedule)
        self.clip = bundle.clip_cfg
        if threads:
            torch.set_num_threads(threads)
        # The denoiser the sampler calls: the torch module, or its ONNX Runtime twin
        # (mcis_ros.core.model.onnx_backend; 'auto' takes ONNX Runtime where installed).
        self.model = inference_model(bundle.model, backend, threads or None)

    @property
    def backend(self) -> str:
        """Return the inference backend in use, 'torch' or 'onnxruntime'."""
        return backend_name(self.model)

    @property
    def window(self) -> int:
        """Return the frames per person in one model window."""
        return self.clip.window

    @property
    def steps(self) -> int:
        """Return the default DDIM steps of a clip (a call's ``steps=None``)."""
        return self._steps

    def spacing_for(self, steps: int) -> str:
        """
        Return the timestep spacing of a run of ``steps`` DDIM steps.

        :attr:`spacing`, except for a distilled student at its student step count: its
        weights were trained at the timesteps of its distillation spacing (for one step, t =
        999 with quadratic or trailing, where leading would give t = 0), so that spacing.
        """
        return run_spacing(self.bundle, steps, self.spacing)

    def steps_for(self, steps: Optional[int]) -> int:
        """Return the DDIM steps a call with ``steps`` runs (None: the default)."""
        return self._steps if steps is None else self._checked(int(steps))

    @staticmethod
    def _checked(steps: int) -> int:
        if steps < 1:
            raise ValueError(f'DDIM steps must be at least 1, got {steps}')
        return steps

    def _run(self, observed_c: Optional[np.ndarray], mask: Optional[np.ndarray],
             frame: CanonicalFrame, generator: torch.Generator,
             guidance: Optional[ClipGuidance], steps: Optional[int]) -> np.ndarray:
        nz = self.bundle.normalizer
        b = frame.origin_m.shape[0]
        shape = (b, self.window, 2, nz.mean.shape[0])
        obs_t = mask_t = None
        if observed_c is not None:
            obs_t = nz.normalize(torch.from_numpy(observed_c.astype(np.float32)))
            mask_t = torch.from_numpy(mask)
        steps = self.steps_for(steps)
        ctx = ClipContext(frame, mask if mask is not None else np.zeros((b, self.window, 2),
                                                                        bool),
                          self.clip.prefix_frames, self.bundle, steps)
        gfn = None if guidance is None else (lambda x0, i, t: guidance(x0, i, t, ctx))
        with torch.inference_mode():
            x0 = sample(self.model, self.schedule, shape, steps, self.spacing_for(steps),
                        self.eta, None, obs_t, mask_t, gfn, generator)
        feats_c = nz.denormalize(x0).double().numpy()  # (B, T, 2, F) canonical
        # Back to world: persons share their pair's frame.
        return np.stack([transform_features(feats_c[:, :, p], frame, to_world=True)
                         for p in range(2)], axis=2)

    def first_clip(self, frame: CanonicalFrame, generator: torch.Generator,
                   guidance: Optional[ClipGuidance] = None,
                   steps: Optional[int] = None) -> np.ndarray:
        """
        Generate whole windows with no history; return world features (B, T, 2, 262).

        ``frame`` (batch B) places each generated pair: canonical origin/heading of A.
        ``steps``: DDIM steps (None: the default, :attr:`steps`).
        """
        return self._run(None, None, frame, generator, guidance, steps)

    def next_clip(self, history_a: np.ndarray, history_b: np.ndarray,
                  generator: torch.Generator, guidance: Optional[ClipGuidance] = None,
                  has_history: Optional[np.ndarray] = None,
                  steps: Optional[int] = None) -> np.ndarray:
        """
        Generate the next ``clip_frames`` frames of B pairs; return world features (B, w, 2, F).

        ``history_a``/``history_b``: (B, k, 262) each person's own last k world-frame rows.
        ``has_history`` (B, 2) bool marks persons without a usable history (e.g. a partner
        that just joined): their prefix is generated rather than observed. ``steps``: DDIM
        steps (None: the default, :attr:`steps`).
        """
        k = self.clip.prefix_frames
        if k < 1:
            raise ValueError('continuing a clip needs prefix_frames >= 1')
        b = history_a.shape[0]
        if history_a.shape[1] != k or history_b.shape[1] != k:
            raise ValueError(f'history must hold the last {k} frames of each person')
        hist = np.stack([history_a, history_b], axis=2)  # (B, k, 2, F) world
        present = np.ones((b, 2), bool) if has_history is None else np.asarray(has_history)
        # Canonical frame from person A's first prefix pose (B if A has no history).
        ref = np.where(present[:, 0, None, None], feature_positions(hist[:, 0, 0]),
                       feature_positions(hist[:, 0, 1]))
        frame = canonical_frame(ref)
        observed = np.zeros((b, self.window, 2, hist.shape[-1]))
        for p in range(2):
            observed[:, :k, p] = transform_features(hist[:, :, p], frame, to_world=False)
        mask = np.zeros((b, self.window, 2), bool)
        mask[:, :k] = present[:, None, :]
        feats = self._run(observed, mask, frame, generator, guidance, steps)
        return feats[:, k:]


@dataclass
class PairSequences:
    """Chained two-person sequences: world features as output and as decoded."""

    features: np.ndarray       # (B, T, 2, 262) world; rigid if generated with rigid=True
    raw_features: np.ndarray   # (B, T, 2, 262) each clip as the model decoded it
    bone_lengths_m: Optional[np.ndarray]  # (B, 2, 21) each person's lengths (rigid only)


def chain_pair_clips(sampler: PairClipSampler, num_pairs: int, num_clips: int,
                     seed: int = 0, rigid: bool = True) -> PairSequences:
    """
    Chain clips into long two-person sequences, as the interaction scene does.

    The first clip is a whole window placed at the origin facing +Z; each following clip is
    inpainted from the last ``prefix_frames`` rows. T = window + (num_clips - 1) * clip_frames.
    With ``rigid`` (rigid decoding, as in the scene), each person's bone lengths are the
    median over its first window as decoded, and every clip is projected onto them
    (``rigid_features``) before its frames become the next clip's prefix.
    """
    gen = torch.Generator().manual_seed(int(seed))
    k = sampler.clip.prefix_frames
    frame = heading_frame(np.zeros((num_pairs, 3)), np.zeros(num_pairs))
    raw = sampler.first_clip(frame, gen)  # (B, T, 2, F)
    lengths = pair_bone_lengths(raw) if rigid else None
    feats = rigid_pairs(raw, lengths)
    raws = [raw]
    outs = [feats]
    for _ in range(num_clips - 1):
        hist = feats[:, -k:] if k else feats[:, :0]
        raw = sampler.next_clip(hist[:, :, 0], hist[:, :, 1], gen)
        raws.append(raw)
        outs.append(rigid_pairs(raw, lengths))
        feats = outs[-1]
    return PairSequences(np.concatenate(outs, axis=1), np.concatenate(raws, axis=1), lengths)


def pair_bone_lengths(feats: np.ndarray) -> np.ndarray:
    """Return each person's median bone lengths (B, 2, 21) over pair features (B, T, 2, F)."""
    return np.median(bone_lengths(np.swapaxes(feature_positions(feats), 1, 2)), axis=-2)


def rigid_pairs(feats: np.ndarray, lengths: Optional[np.ndarray]) -> np.ndarray:
    """
    Return pair features (B, T, 2, F) projected onto bone lengths (B, 2, 21) (rigid decoding).

    ``representation.rigid_features`` per person; the features as they are without lengths.
    """
    if lengths is None:
        return feats
    return np.swapaxes(rigid_features(np.swapaxes(feats, 1, 2), lengths), 1, 2)


def generate_pair_sequences(sampler: PairClipSampler, num_pairs: int, num_clips: int,
                            seed: int = 0, rigid: bool = False) -> np.ndarray:
    """
    Chain clips into long two-person sequences; return world features (B, T, 2, 262).

    :func:`chain_pair_clips`'s features; without ``rigid`` the clips as the model decoded
    them (the prefix of each clip the previous one's frames as decoded).
    """
    return chain_pair_clips(sampler, num_pairs, num_clips, seed, rigid).features
