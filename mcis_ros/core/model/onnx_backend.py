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
The denoiser on ONNX Runtime, an optional inference backend (``pip install .[onnx]``).

:class:`OnnxDenoiser` is called as the torch :class:`InterDenoiser` is (``model(x_t, t,
cond, mask)``, tensors in and out) and gives the same x0 within float rounding. The network's
transformer runs in ONNX Runtime; the timestep and condition modulations (one small matmul,
cached per timestep) stay in torch. The graph is exported from the loaded weights when the
backend is built and kept in a cache (``$MCIS_CACHE_DIR``, else ``$XDG_CACHE_HOME/mcis_ros``
or ``~/.cache/mcis_ros``; ``onnx/<key>.onnx``), its key the SHA-256 of the weights, the model
config and the exporter's versions, so that a restarted generation process starts about a
second sooner (the export and the ``onnx`` import it needs); ``MCIS_ONNX_CACHE=off`` exports
every time. Cached or not, the graph is checked against the torch forward before it is used:
one that differs (a damaged file) is exported again and replaced. An ONNX graph is data
(protobuf), no code, and it is never unpickled.

Backends: ``'torch'``; ``'onnxruntime'`` (fails with a clear error when the package is not
installed); ``'auto'``: ONNX Runtime where it is installed, else torch.
"""

import hashlib
import importlib.util
import io
import json
import os
from pathlib import Path
from typing import Optional, Union
import warnings

from mcis_ros.core.config import MODEL_BACKENDS as BACKENDS
from mcis_ros.core.model.denoiser import InterDenoiser
import numpy as np
import torch
from torch import nn

OPSET = 17
CHECK_TOLERANCE = 1e-3  # max |x0 difference| to the torch forward (normalised units)
_EXPORT_BATCH = 2
_EXPORT_FRAMES = 16


class BackendError(RuntimeError):
    """The requested inference backend cannot run here."""


def onnxruntime_available() -> bool:
    """Return whether ONNX Runtime and the ONNX exporter's package are installed."""
    # found, not imported: importing onnx takes half a second that a cached graph never needs
    return all(importlib.util.find_spec(name) is not None for name in ('onnx', 'onnxruntime'))


def cache_dir() -> Path:
    """Return the folder of mcis_ros's caches (see the module docstring)."""
    if os.environ.get('MCIS_CACHE_DIR'):
        return Path(os.environ['MCIS_CACHE_DIR']).expanduser()
    base = os.environ.get('XDG_CACHE_HOME') or str(Path.home() / '.cache')
    return Path(base).expanduser() / 'mcis_ros'


def _cache_key(model: InterDenoiser) -> str:
    """Return the cache key of ``model``'s exported graph: weights, config, versions."""
    h = hashlib.sha256()
    h.update(json.dumps([OPSET, _EXPORT_BATCH, _EXPORT_FRAMES, torch.__version__,
                         repr(model.cfg)]).encode())
    for name, tensor in model.state_dict().items():
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:32]


def resolve_backend(name: str) -> str:
    """Return the concrete backend for ``name`` ('auto' becomes what is installed)."""
    if name not in BACKENDS:
        raise ValueError(f'backend must be one of {", ".join(BACKENDS)}, got {name!r}')
    if name == 'auto':
        return 'onnxruntime' if onnxruntime_available() else 'torch'
    if name == 'onnxruntime' and not onnxruntime_available():
        raise BackendError("backend 'onnxruntime' needs the onnxruntime and onnx packages "
                           "(pip install 'mcis_ros[onnx]'), or use backend 'torch'")
    return name


class _Transformer(nn.Module):
    """The denoiser after its modulations, (x_t, mods, mask) -> x0: what is exported."""

    def __init__(self, model: InterDenoiser):
        super().__init__()
        self.model = model

    def forward(self, x_t: torch.Tensor, mods: torch.Tensor,
                mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        return self.model.transformer(x_t, mods, mask)


class OnnxDenoiser:
    """An :class:`InterDenoiser`'s inference on ONNX Runtime; call it as the model."""

    backend = 'onnxruntime'

    def __init__(self, model: InterDenoiser, threads: Optional[int] = None):
        resolve_backend('onnxruntime')
        import onnxruntime as ort
        self.model = model.eval()
        self.cfg = model.cfg
        self._masked = model.obs_embed is not None
        self.cache_path = None if os.environ.get('MCIS_ONNX_CACHE', '').lower() == 'off' \
            else cache_dir() / 'onnx' / f'{_cache_key(model)}.onnx'
        self.from_cache = False
        try:
            self._start(ort, threads, cached=True)
        except Exception:  # noqa: B902 - ONNX Runtime raises its own kinds on a bad graph
            if not self.from_cache:
                raise
            self._start(ort, threads, cached=False)  # a cached graph that does not fit

    def _start(self, ort, threads: Optional[int], cached: bool) -> None:
        """Build the session from the cached graph (``cached``, if there is one) or anew."""
        graph = None
        if cached and self.cache_path is not None and self.cache_path.is_file():
            graph = self.cache_path.read_bytes()
            self.from_cache = True
        else:
            self.from_cache = False
            graph = self._export()
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads or torch.get_num_threads())
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        # Idle pool threads sleep instead of spinning: on two cores a spinning pool takes the
        # core the streams and the other nodes need.
        opts.add_session_config_entry('session.intra_op.allow_spinning', '0')
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.session = ort.InferenceSession(graph, opts, providers=['CPUExecutionProvider'])
        self.max_difference = self._check()
        if not self.from_cache and self.cache_path is not None:
            _write_atomically(self.cache_path, graph)

    def _export(self) -> bytes:
        """Return the transformer's ONNX graph, exported from the loaded weights."""
        f = self.cfg.feature_dim
        x = torch.zeros(_EXPORT_BATCH, _EXPORT_FRAMES, 2, f)
        mods = self._modulations(torch.zeros(_EXPORT_BATCH, dtype=torch.long), None)
        args = (x, mods) + ((torch.zeros(_EXPORT_BATCH, _EXPORT_FRAMES, 2),)
                            if self._masked else ())
        names = ['x_t', 'mods'] + (['mask'] if self._masked else [])
        axes = {'x_t': {0: 'batch', 1: 'frames'}, 'mods': {0: 'mod_batch'},
                'x0': {0: 'batch', 1: 'frames'}}
        if self._masked:
            axes['mask'] = {0: 'batch', 1: 'frames'}
        buf = io.BytesIO()
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter('ignore')  # the exporter's deprecation and tracer notes
            # The wrapper in eval mode: the exporter restores the module's mode afterwards,
            # and a fresh module's train mode would switch the denoiser's dropout on.
            torch.onnx.export(_Transformer(self.model).eval(), args, buf, dynamo=False,
                              opset_version=OPSET, input_names=names, output_names=['x0'],
                              dynamic_axes=axes)
        return buf.getvalue()

    def _check(self) -> float:
        """Compare with the torch forward on a seeded batch; raise if they differ."""
        g = torch.Generator().manual_seed(0)
        b, tf = 3, min(40, self.cfg.max_frames)
        x = torch.randn(b, tf, 2, self.cfg.feature_dim, generator=g)
        t = torch.tensor([999, 500, 1])
        mask = (torch.arange(tf) < tf // 4)[None, :, None].expand(b, tf, 2).float()
        cond = (torch.randn(b, self.cfg.cond_dim, generator=g) if self.cfg.cond_dim
                else None)
        with torch.no_grad():
            want = self.model(x, t, cond, mask)
        diff = float((self(x, t, cond, mask) - want).abs().max())
        if not diff <= CHECK_TOLERANCE:
            raise BackendError(f'the ONNX Runtime denoiser differs from torch by {diff:.3g} '
                               f'(> {CHECK_TOLERANCE}); use backend torch')
        return diff

    def _modulations(self, t: torch.Tensor, cond: Optional[torch.Tensor]) -> torch.Tensor:
        with torch.no_grad():
            return self.model.conditioning(t, cond)

    def __call__(self, x_t: torch.Tensor, t: torch.Tensor, cond: Optional[torch.Tensor] = None,
                 mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Return the predicted x0 (B, T, 2, F), as :meth:`InterDenoiser.forward`."""
        self.model.check_inputs(x_t, t)
        feeds = {'x_t': _array(x_t), 'mods': _array(self._modulations(t, cond))}
        if self._masked:
            b, tf = x_t.shape[:2]
            if mask is None:
                feeds['mask'] = np.zeros((b, tf, 2), np.float32)
            else:  # (B, T) for both persons, or (B, T, 2): the graph takes (B, T, 2)
                feeds['mask'] = _array(mask if mask.dim() == 3 else
                                       mask[..., None].expand(b, tf, 2))
        return torch.from_numpy(self.session.run(None, feeds)[0])


def _write_atomically(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` (a temporary name renamed over it); a failure is ignored."""
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.tmp')
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError:
        pass  # a cache that cannot be written only costs the next start its export
    finally:
        if tmp.exists():
            tmp.unlink()


def _array(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().to(torch.float32).numpy())


def inference_model(model: InterDenoiser, backend: str = 'torch',
                    threads: Optional[int] = None) -> Union[InterDenoiser, OnnxDenoiser]:
    """Return ``model`` on ``backend`` (see the module text); torch returns it unchanged."""
    if resolve_backend(backend) == 'torch':
        return model
    return OnnxDenoiser(model, threads)


def backend_name(model) -> str:
    """Return 'onnxruntime' for an :class:`OnnxDenoiser`, else 'torch'."""
    return getattr(model, 'backend', 'torch')
