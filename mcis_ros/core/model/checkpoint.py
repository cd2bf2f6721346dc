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
Self-describing model checkpoints: ``<stem>.safetensors`` + ``<stem>.json``.

The JSON holds everything needed to rebuild and use the network: ``format``/``format_version``,
the architecture (``model``), the diffusion and clip settings, the normaliser statistics,
``data_version``, free-form ``train`` metadata and, for a distilled few-step student
(``mcis_ros.core.model.distill``), a ``distilled`` block (its teacher and timesteps). Loading
is strict: every tensor of the architecture must be in the file with the same shape and nothing
else may be; weights are read with safetensors only (no pickle anywhere).
"""

from dataclasses import dataclass, field
import hashlib
import json
from pathlib import Path
from typing import Any, Dict, Optional, Union

from mcis_ros.core.config import (
    ClipConfig, ConfigError, DiffusionConfig, from_dict, ModelConfig, to_dict)
from mcis_ros.core.model.denoiser import InterDenoiser
from mcis_ros.core.motion.representation import Normalizer
import numpy as np
from safetensors.torch import load_file, save_file
import torch

FORMAT = 'mcis-model'
FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """The checkpoint is missing, malformed, or does not match its configuration."""


@dataclass
class ModelBundle:
    """A denoiser with what it needs at inference: configs and normaliser."""

    model: InterDenoiser
    model_cfg: ModelConfig
    diffusion_cfg: DiffusionConfig
    clip_cfg: ClipConfig
    normalizer: Normalizer
    data_version: str = 'unknown'
    train_info: Dict[str, Any] = field(default_factory=dict)
    # A distilled student's teacher and timesteps (empty for a model trained on data).
    distilled: Dict[str, Any] = field(default_factory=dict)


def file_sha256(path: Union[str, Path]) -> str:
    """Return the hex SHA-256 of a file."""
    digest = hashlib.sha256()
    with open(path, 'rb') as fh:
        for block in iter(lambda: fh.read(1 << 20), b''):
            digest.update(block)
    return digest.hexdigest()


def student_mismatch(teacher: ModelBundle, student: ModelBundle) -> Optional[str]:
    """
    Return why ``student`` cannot stand in for ``teacher`` clip by clip, or None if it can.

    It can when it is a distilled few-step student (a ``distilled`` block) with the teacher's
    clip layout, frame rate and normaliser: the same features in and out, so that a scene
    may generate any clip with either (the live graph's fast model under load). Whether it
    was distilled from this very teacher is :func:`student_of`.
    """
    if not student.distilled:
        return 'it is not a distilled student (no "distilled" block in its JSON)'
    if to_dict(student.clip_cfg) != to_dict(teacher.clip_cfg):
        return (f"its clip layout {to_dict(student.clip_cfg)} differs from the model's "
                f'{to_dict(teacher.clip_cfg)}')
    ours, theirs = teacher.normalizer, student.normalizer
    if ours.mean.shape != theirs.mean.shape or not (
            np.allclose(ours.mean, theirs.mean) and np.allclose(ours.std, theirs.std)):
        return "its feature normaliser differs from the model's (another data set)"
    return None


def student_of(student: ModelBundle, teacher_file: Union[str, Path]) -> bool:
    """Return whether ``student`` was distilled from the weights file ``teacher_file``."""
    return student.distilled.get('teacher_sha256') == file_sha256(teacher_file)


def _stem(path: Union[str, Path]) -> Path:
    p = Path(path)
    return p.with_suffix('') if p.suffix in ('.json', '.safetensors') else p


def weights_file(path: Union[str, Path]) -> Path:
    """Return the ``.safetensors`` file of a checkpoint stem (or of either of its files)."""
    return Path(f'{_stem(path)}.safetensors')


def save_bundle(bundle: ModelBundle, path: Union[str, Path]) -> Path:
    """Write ``<stem>.safetensors`` and ``<stem>.json``; return the stem."""
    stem = _stem(path)
    stem.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous().cpu() for k, v in bundle.model.state_dict().items()}
    save_file(tensors, str(stem.with_suffix('.safetensors')),
              metadata={'format': FORMAT, 'format_version': str(FORMAT_VERSION)})
    meta = {
        'format': FORMAT,
        'format_version': FORMAT_VERSION,
        'model': to_dict(bundle.model_cfg),
        'diffusion': to_dict(bundle.diffusion_cfg),
        'clip': to_dict(bundle.clip_cfg),
        'normalizer': {'mean': bundle.normalizer.mean.tolist(),
                       'std': bundle.normalizer.std.tolist()},
        'data_version': bundle.data_version,
        'train': bundle.train_info,
        'num_parameters': bundle.model.num_parameters(),
    }
    if bundle.distilled:
        meta['distilled'] = bundle.distilled
    stem.with_suffix('.json').write_text(json.dumps(meta, indent=1))
    return stem


def read_config(path: Union[str, Path]) -> Dict[str, Any]:
    """Read and check the JSON half of a checkpoint."""
    stem = _stem(path)
    jpath = stem.with_suffix('.json')
    try:
        meta = json.loads(jpath.read_text())
    except OSError as exc:
        raise CheckpointError(f'{jpath}: cannot read model config ({exc.strerror})') from exc
    except ValueError as exc:
        raise CheckpointError(f'{jpath}: not valid JSON ({exc})') from exc
    if meta.get('format') != FORMAT:
        raise CheckpointError(f'{jpath}: not an {FORMAT} config')
    if meta.get('format_version') != FORMAT_VERSION:
        raise CheckpointError(f'{jpath}: format version {meta.get("format_version")}, '
                              f'this code reads {FORMAT_VERSION}')
    return meta


def load_bundle(path: Union[str, Path], diffusion_overrides: Optional[Dict[str, Any]] = None
                ) -> ModelBundle:
    """
    Load a checkpoint strictly; the model is returned in eval mode.

    ``diffusion_overrides`` replaces sampler settings (e.g. ``{'sample_steps': 6}``).
    """
    stem = _stem(path)
    meta = read_config(stem)
    try:
        model_cfg = from_dict(ModelConfig, meta['model'])
        diff = dict(meta.get('diffusion', {}))
        diff.update(diffusion_overrides or {})
        diffusion_cfg = from_dict(DiffusionConfig, diff)
        clip_cfg = from_dict(ClipConfig, meta.get('clip', {}))
        normalizer = Normalizer(np.asarray(meta['normalizer']['mean']),
                                np.asarray(meta['normalizer']['std']))
        distilled = dict(meta.get('distilled') or {})
    except (KeyError, ConfigError, ValueError) as exc:
        raise CheckpointError(f'{stem}.json: invalid config: {exc}') from exc
    wpath = stem.with_suffix('.safetensors')
    try:
        tensors = load_file(str(wpath))
    except (OSError, RuntimeError, ValueError) as exc:
        raise CheckpointError(f'{wpath}: cannot read weights ({exc})') from exc
    model = InterDenoiser(model_cfg)
    load_state_strict(model, tensors, source=str(wpath))
    model.eval()
    return ModelBundle(model, model_cfg, diffusion_cfg, clip_cfg, normalizer,
                       meta.get('data_version', 'unknown'), meta.get('train', {}), distilled)


def load_state_strict(model: torch.nn.Module, tensors: Dict[str, torch.Tensor],
                      source: str = 'weights') -> None:
    """Copy ``tensors`` into ``model``; any missing, unexpected or misshaped key is an error."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    shapes = sorted(f'{k}: file {tuple(tensors[k].shape)} vs model {tuple(v.shape)}'
                    for k, v in expected.items()
                    if k in tensors and tuple(tensors[k].shape) != tuple(v.shape))
    problems = []
    if missing:
        problems.append(f'missing {len(missing)} keys (e.g. {", ".join(missing[:3])})')
    if unexpected:
        problems.append(f'unexpected {len(unexpected)} keys (e.g. {", ".join(unexpected[:3])})')
    if shapes:
        problems.append(f'{len(shapes)} shape mismatches (e.g. {"; ".join(shapes[:3])})')
    if problems:
        raise CheckpointError(f'{source} does not match the configured architecture: '
                              + '; '.join(problems))
    model.load_state_dict(tensors, strict=True)
