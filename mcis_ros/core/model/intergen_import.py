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
Convert the official InterGen checkpoint (spec section 6) into an mcis-model bundle.

The InterGen file is a PyTorch Lightning checkpoint; its ``state_dict`` holds 346 tensors
under ``model.``: the frozen CLIP text tower, a 2-layer text adapter and the denoiser
``decoder.net.*``. The conversion is a strict key mapping:

* every ``decoder.net.<name>`` tensor maps to exactly one tensor ``<name>`` of
  :class:`InterDenoiser` (whose module names are InterGen's), with the same shape, and every
  tensor of ours must be provided;
* the two ``pe`` buffers (the same table stored twice) are *checked* against the
  deterministic sinusoidal table that our model regenerates, then dropped;
* the CLIP pieces (``token_embedding``, ``positional_embedding``, ``clip_transformer.*``,
  ``ln_final``, ``clipTransEncoder.*``, ``clip_ln``) are checked for completeness and shape
  and written unchanged to ``text_encoder.safetensors`` (+ ``text_encoder.json``);
* any other key, any missing key and any wrong shape is an error that lists them.

Reading the file never runs pickled code. ``torch.load(weights_only=True)`` is tried first.
If it refuses (Lightning puts non-tensor objects in the checkpoint, e.g. numpy scalars in the
LR-scheduler state), the pickle is read by :class:`RestrictedUnpickler`, which resolves only
``collections.OrderedDict``, the tensor rebuild functions and the ``torch.*Storage`` type
names, and turns every other global into an inert placeholder that is never imported or run.
Only ``state_dict`` is then materialised, and only from plain tensors.
"""

from collections import OrderedDict
from dataclasses import dataclass, field
import hashlib
import json
import math
from pathlib import Path
import pickle
import re
import sys
from typing import Any, Dict, List, Mapping, Optional, Tuple, Union
import zipfile

from mcis_ros.core.config import ClipConfig, DiffusionConfig, ModelConfig
from mcis_ros.core.model.checkpoint import load_state_strict, ModelBundle, save_bundle
from mcis_ros.core.model.denoiser import InterDenoiser, MAX_TIMESTEPS, sinusoidal_table
from mcis_ros.core.motion.representation import FEATURE_DIM, Normalizer
import numpy as np
from safetensors.torch import save_file
import torch

PREFIX = 'model.'
DENOISER_PREFIX = 'decoder.net.'
PE_KEYS = ('decoder.net.sequence_pos_encoder.pe',
           'decoder.net.embed_timestep.sequence_pos_encoder.pe')
PE_ATOL = 1e-5  # pe check: absolute tolerance, plus PE_ULPS float32 ulps of the argument
PE_ULPS = 8

# InterGen's released configuration (spec sections 4.3, 5.1, 5.2, 6.4).
INTERGEN_MODEL = ModelConfig(
    feature_dim=FEATURE_DIM, latent_dim=1024, num_layers=8, num_heads=8, ff_dim=2048,
    dropout=0.1, attn_dropout=0.1, cond_dim=768, max_frames=5000, obs_embedding=False,
    add_zero_attn=True)
INTERGEN_SPACING = 'leading'   # DDIM-50 keeps steps {0, 20, ..., 980}
INTERGEN_DIFFUSION = DiffusionConfig(train_steps=1000, schedule='cosine', sample_steps=50,
                                     eta=0.0, sample_spacing=INTERGEN_SPACING)
INTERGEN_CFG_WEIGHT = 3.5
INTERGEN_MAX_WINDOW = 300      # longest training window (frames)
# Live protocol for the imported model: 1 s observed prefix + 3 s new motion = 4 s window,
# well inside InterGen's training lengths (<= 300 frames). See docs/intergen_import.md.
INTERGEN_CLIP = ClipConfig(clip_frames=90, prefix_frames=30, fps=30.0)
DATA_VERSION = 'interhuman-intergen'

TEXT_FORMAT = 'mcis-intergen-text-encoder'
TEXT_FORMAT_VERSION = 1
_TEXT_SINGLE = ('token_embedding.weight', 'positional_embedding', 'ln_final.weight',
                'ln_final.bias', 'clip_ln.weight', 'clip_ln.bias')
_CLIP_BLOCK = ('attn.in_proj_weight', 'attn.in_proj_bias', 'attn.out_proj.weight',
               'attn.out_proj.bias', 'ln_1.weight', 'ln_1.bias', 'mlp.c_fc.weight',
               'mlp.c_fc.bias', 'mlp.c_proj.weight', 'mlp.c_proj.bias', 'ln_2.weight',
               'ln_2.bias')
_ADAPTER_LAYER = ('self_attn.in_proj_weight', 'self_attn.in_proj_bias',
                  'self_attn.out_proj.weight', 'self_attn.out_proj.bias', 'linear1.weight',
                  'linear1.bias', 'linear2.weight', 'linear2.bias', 'norm1.weight',
                  'norm1.bias', 'norm2.weight', 'norm2.bias')
_CLIP_RE = re.compile(r'clip_transformer\.resblocks\.(\d+)\.(.+)')
_ADAPTER_RE = re.compile(r'clipTransEncoder\.layers\.(\d+)\.(.+)')
_BLOCK_RE = re.compile(r'decoder\.net\.blocks\.(\d+)\.')
_LIST_MAX = 20


class IntergenImportError(ValueError):
    """The file is not a readable InterGen checkpoint of the expected layout."""


# ---------------------------------------------------------------------------------------------
# Safe reading of the Lightning checkpoint

_STORAGE_DTYPES = {
    'FloatStorage': torch.float32, 'DoubleStorage': torch.float64,
    'HalfStorage': torch.float16, 'BFloat16Storage': torch.bfloat16,
    'LongStorage': torch.int64, 'IntStorage': torch.int32, 'ShortStorage': torch.int16,
    'CharStorage': torch.int8, 'ByteStorage': torch.uint8, 'BoolStorage': torch.bool,
}


class _NoState:
    """Refuse BUILD: a pickle may not change allow-listed stand-ins or lazy records."""

    __slots__ = ()

    def __setstate__(self, state):
        raise pickle.UnpicklingError(f'refusing to set the state of {type(self).__name__}')


@dataclass(frozen=True)
class _StorageType(_NoState):
    """Stand-in for a ``torch.<X>Storage`` global: only its dtype is kept."""

    dtype: torch.dtype


@dataclass(frozen=True)
class _LazyStorage(_NoState):
    key: str
    dtype: torch.dtype
    numel: int


@dataclass(frozen=True)
class _LazyTensor(_NoState):
    storage: _LazyStorage
    offset: int
    size: Tuple[int, ...]
    stride: Tuple[int, ...]


class _Allowed(_NoState):
    """An allow-listed callable: calls ``fn``; its state cannot be set by the pickle."""

    __slots__ = ('fn',)

    def __init__(self, fn):
        object.__setattr__(self, 'fn', fn)

    def __call__(self, *args):
        return self.fn(*args)


class _Opaque:
    """Inert placeholder for a global the restricted unpickler does not resolve."""

    origin = '?'

    def __new__(cls, *args, **kwargs):  # NEWOBJ / REDUCE: arguments are dropped
        return object.__new__(cls)

    def __init__(self, *args, **kwargs):
        pass

    def __call__(self, *args, **kwargs):
        return self

    def __setstate__(self, state):  # BUILD: state is dropped
        pass

    def __setitem__(self, key, value):
        pass

    def append(self, value):
        """Drop the value (APPEND on a placeholder)."""

    def extend(self, values):
        """Drop the values (APPENDS on a placeholder)."""


def _int_tuple(value, what: str) -> Tuple[int, ...]:
    if not isinstance(value, (tuple, list)) or not all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value):
        raise pickle.UnpicklingError(f'tensor {what} must be a tuple of integers >= 0')
    return tuple(value)


def _rebuild_tensor(storage, storage_offset, size, stride, *unused):
    """Record a tensor view; tensors on anything but a plain storage become placeholders."""
    if not isinstance(storage, _LazyStorage):
        return _Opaque()
    if not isinstance(storage_offset, int) or storage_offset < 0:
        raise pickle.UnpicklingError('tensor storage offset must be an integer >= 0')
    size = _int_tuple(size, 'size')
    stride = _int_tuple(stride, 'stride')
    if len(size) != len(stride):
        raise pickle.UnpicklingError('tensor size and stride differ in length')
    return _LazyTensor(storage, storage_offset, size, stride)


def _rebuild_parameter(data, *unused):
    """Return the data of an ``nn.Parameter`` (the parameter wrapper is not needed)."""
    return data


class RestrictedUnpickler(pickle.Unpickler):
    """
    Unpickle a torch zip checkpoint's ``data.pkl`` without importing or calling anything.

    Resolved globals: ``collections.OrderedDict``; ``torch._utils._rebuild_tensor_v2``,
    ``_rebuild_tensor`` and ``_rebuild_parameter`` (replaced by local functions that only
    record the storage key, offset, size and stride); ``torch.<X>Storage`` for the plain dtypes
    (replaced by a dtype marker); these stand-ins and the lazy records refuse BUILD. Every
    other global becomes a distinct subclass of an inert placeholder whose construction and
    state setting drop their arguments; its dotted name is recorded in :attr:`ignored`.
    Persistent ids must be torch's ``('storage', <X>Storage, key, location, numel)``; storage
    bytes are not read here.
    """

    def __init__(self, file):
        super().__init__(file)
        self.ignored = set()
        self._storages: Dict[str, _LazyStorage] = {}
        self._opaque_types: Dict[str, type] = {}

    def find_class(self, module: str, name: str):
        """Return an allow-listed stand-in or an inert placeholder; never import."""
        if (module, name) == ('collections', 'OrderedDict'):
            return OrderedDict
        if module == 'torch._utils' and name in ('_rebuild_tensor_v2', '_rebuild_tensor'):
            return _Allowed(_rebuild_tensor)
        if module == 'torch._utils' and name == '_rebuild_parameter':
            return _Allowed(_rebuild_parameter)
        if module == 'torch' and name in _STORAGE_DTYPES:
            return _StorageType(_STORAGE_DTYPES[name])
        origin = f'{module}.{name}'
        self.ignored.add(origin)
        if origin not in self._opaque_types:
            self._opaque_types[origin] = type('Opaque', (_Opaque,), {'origin': origin})
        return self._opaque_types[origin]

    def persistent_load(self, pid):
        """Return a lazy handle for torch's storage persistent id."""
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == 'storage'
                and isinstance(pid[1], _StorageType) and isinstance(pid[1].dtype, torch.dtype)
                and isinstance(pid[2], str)
                and isinstance(pid[4], int) and not isinstance(pid[4], bool) and pid[4] >= 0):
            raise pickle.UnpicklingError('unsupported persistent id (not a plain torch storage)')
        key, dtype, numel = pid[2], pid[1].dtype, pid[4]
        known = self._storages.get(key)
        if known is None:
            known = self._storages[key] = _LazyStorage(key, dtype, numel)
        elif known.dtype != dtype or known.numel != numel:
            raise pickle.UnpicklingError(f'storage {key} is declared twice differently')
        return known


def _zip_root(zf: zipfile.ZipFile) -> str:
    roots = [n[:-len('data.pkl')] for n in zf.namelist()
             if n.endswith('/data.pkl') and n.count('/') == 1]
    if len(roots) != 1:
        raise IntergenImportError('not a torch zip checkpoint (no single <root>/data.pkl)')
    return roots[0]


def restricted_load(path: Union[str, Path]) -> Tuple[Any, List[str], '_StorageReader']:
    """
    Unpickle a torch zip checkpoint with :class:`RestrictedUnpickler`.

    Return the object (tensors still lazy), the sorted ignored global names and a reader that
    materialises lazy tensors from the archive.
    """
    try:
        zf = zipfile.ZipFile(path)
    except (OSError, zipfile.BadZipFile) as exc:
        raise IntergenImportError(f'{path}: not a torch zip checkpoint ({exc})') from exc
    root = _zip_root(zf)
    if f'{root}byteorder' in zf.namelist():
        order = zf.read(f'{root}byteorder').decode('ascii', 'replace').strip()
        if order != sys.byteorder:
            raise IntergenImportError(f'{path}: {order}-endian tensors are not supported')
    unpickler = RestrictedUnpickler(zf.open(f'{root}data.pkl'))
    try:
        obj = unpickler.load()
    except (pickle.UnpicklingError, EOFError, TypeError, ValueError, AttributeError,
            IndexError, KeyError) as exc:
        raise IntergenImportError(f'{path}: cannot read the pickle safely ({exc})') from exc
    return obj, sorted(unpickler.ignored), _StorageReader(zf, root)


class _StorageReader:
    """Read storages of a torch zip archive on demand (each once)."""

    def __init__(self, zf: zipfile.ZipFile, root: str):
        self.zf = zf
        self.root = root
        self._cache: Dict[str, torch.Tensor] = {}

    def tensor(self, lazy: _LazyTensor, name: str) -> torch.Tensor:
        """Return an independent tensor for ``lazy`` (``name`` is used in errors)."""
        st = lazy.storage
        base = self._cache.get(st.key)
        if base is None:
            itemsize = torch.empty((), dtype=st.dtype).element_size()
            try:
                raw = self.zf.read(f'{self.root}data/{st.key}')
            except KeyError as exc:
                raise IntergenImportError(f'{name}: storage {st.key} missing') from exc
            if len(raw) < st.numel * itemsize:
                raise IntergenImportError(f'{name}: storage {st.key} is truncated')
            base = torch.frombuffer(bytearray(raw), dtype=st.dtype, count=st.numel) \
                if st.numel else torch.empty(0, dtype=st.dtype)
            del raw
            self._cache[st.key] = base
        numel = math.prod(lazy.size)
        if numel > 0:
            last = lazy.offset + sum((s - 1) * d for s, d in zip(lazy.size, lazy.stride))
            if last >= st.numel:
                raise IntergenImportError(f'{name}: tensor view exceeds its storage')
        view = base.as_strided(lazy.size, lazy.stride, lazy.offset)
        # A view of a whole storage (the usual case) needs no copy; its memory is not shared
        # with any other tensor unless the checkpoint itself shared it.
        whole = lazy.offset == 0 and numel == st.numel and view.is_contiguous()
        return view if whole else view.clone()


@dataclass
class LoadedCheckpoint:
    """The state dict of a Lightning checkpoint and how it was read."""

    state_dict: Dict[str, torch.Tensor]
    loader: str
    ignored_globals: List[str] = field(default_factory=list)
    lightning: Dict[str, Any] = field(default_factory=dict)


def _plain_info(obj: Mapping) -> Dict[str, Any]:
    info = {}
    for key in ('epoch', 'global_step', 'pytorch-lightning_version'):
        v = obj.get(key)
        if isinstance(v, (int, str)) and not isinstance(v, bool):
            info[key] = v
    return info


def load_lightning_state_dict(path: Union[str, Path]) -> LoadedCheckpoint:
    """
    Read ``state_dict`` of a Lightning checkpoint without running pickled code.

    First ``torch.load(path, map_location='cpu', weights_only=True)`` (memory-mapped for zip
    files); if that refuses non-allow-listed objects, :func:`restricted_load`. Never
    ``weights_only=False``.
    """
    path = Path(path)
    is_zip = zipfile.is_zipfile(path)
    ignored: List[str] = []
    try:
        obj = torch.load(path, map_location='cpu', weights_only=True, mmap=is_zip)
        loader = 'torch.load(weights_only=True)'
        reader = None
    except pickle.UnpicklingError as exc:
        if not is_zip:
            raise IntergenImportError(
                f'{path}: torch.load(weights_only=True) refused it and it is not a zip '
                f'checkpoint that the restricted reader could read ({str(exc)[:200]})') from exc
        obj, ignored, reader = restricted_load(path)
        loader = 'restricted unpickler (tensors only)'
    except (RuntimeError, OSError, EOFError, ValueError) as exc:
        raise IntergenImportError(f'{path}: cannot read checkpoint ({str(exc)[:200]})') from exc
    if not isinstance(obj, Mapping) or not isinstance(obj.get('state_dict'), Mapping):
        if reader is not None:
            reader.zf.close()
        raise IntergenImportError(f'{path}: not a Lightning checkpoint (no "state_dict" dict)')
    state: Dict[str, torch.Tensor] = {}
    bad = []
    try:
        for key, value in obj['state_dict'].items():
            if reader is not None and isinstance(value, _LazyTensor):
                value = reader.tensor(value, str(key))
            if not isinstance(key, str) or not isinstance(value, torch.Tensor):
                bad.append(str(key))
                continue
            state[key] = value
    finally:
        if reader is not None:
            reader.zf.close()
    if bad:
        raise IntergenImportError(f'{path}: state_dict entries that are not plain tensors: '
                                  + _names(bad))
    return LoadedCheckpoint(state, loader, ignored, _plain_info(obj))


# ---------------------------------------------------------------------------------------------
# Layout and strict mapping

@dataclass(frozen=True)
class TextEncoderSizes:
    """Sizes of InterGen's text side: CLIP text tower and the trainable adapter."""

    width: int = 768
    vocab_size: int = 49408
    context_length: int = 77
    clip_layers: int = 12
    clip_mlp_dim: int = 3072
    adapter_layers: int = 2
    adapter_ff_dim: int = 2048


INTERGEN_TEXT = TextEncoderSizes()


def _names(keys, limit: int = _LIST_MAX) -> str:
    keys = sorted(keys)
    shown = ', '.join(keys[:limit])
    return shown + (f' ... and {len(keys) - limit} more' if len(keys) > limit else '')


def is_text_key(key: str) -> bool:
    """Return whether ``key`` (without ``model.``) names a known text-encoder tensor."""
    if key in _TEXT_SINGLE:
        return True
    m = _CLIP_RE.fullmatch(key)
    if m:
        return m.group(2) in _CLIP_BLOCK
    m = _ADAPTER_RE.fullmatch(key)
    return bool(m) and m.group(2) in _ADAPTER_LAYER


def text_key_shapes(t: TextEncoderSizes) -> Dict[str, Tuple[int, ...]]:
    """Return every text-encoder key (without ``model.``) and its shape."""
    w = t.width
    shapes = {'token_embedding.weight': (t.vocab_size, w),
              'positional_embedding': (t.context_length, w),
              'ln_final.weight': (w,), 'ln_final.bias': (w,),
              'clip_ln.weight': (w,), 'clip_ln.bias': (w,)}
    clip_block = {'attn.in_proj_weight': (3 * w, w), 'attn.in_proj_bias': (3 * w,),
                  'attn.out_proj.weight': (w, w), 'attn.out_proj.bias': (w,),
                  'ln_1.weight': (w,), 'ln_1.bias': (w,), 'ln_2.weight': (w,), 'ln_2.bias': (w,),
                  'mlp.c_fc.weight': (t.clip_mlp_dim, w), 'mlp.c_fc.bias': (t.clip_mlp_dim,),
                  'mlp.c_proj.weight': (w, t.clip_mlp_dim), 'mlp.c_proj.bias': (w,)}
    adapter = {'self_attn.in_proj_weight': (3 * w, w), 'self_attn.in_proj_bias': (3 * w,),
               'self_attn.out_proj.weight': (w, w), 'self_attn.out_proj.bias': (w,),
               'linear1.weight': (t.adapter_ff_dim, w), 'linear1.bias': (t.adapter_ff_dim,),
               'linear2.weight': (w, t.adapter_ff_dim), 'linear2.bias': (w,),
               'norm1.weight': (w,), 'norm1.bias': (w,), 'norm2.weight': (w,),
               'norm2.bias': (w,)}
    for i in range(t.clip_layers):
        shapes.update({f'clip_transformer.resblocks.{i}.{k}': s for k, s in clip_block.items()})
    for j in range(t.adapter_layers):
        shapes.update({f'clipTransEncoder.layers.{j}.{k}': s for k, s in adapter.items()})
    return shapes


def our_key_shapes(cfg: ModelConfig) -> Dict[str, Tuple[int, ...]]:
    """Return the persistent tensors of ``InterDenoiser(cfg)`` and their shapes (no memory)."""
    with torch.device('meta'):
        model = InterDenoiser(cfg)
    return {k: tuple(v.shape) for k, v in model.state_dict().items()}


def denoiser_key_map(cfg: ModelConfig) -> Dict[str, str]:
    """Return {InterGen key (without ``model.``): our key}, one-to-one, for ``cfg``."""
    mapping = {DENOISER_PREFIX + k: k for k in our_key_shapes(cfg)}
    if len(set(mapping.values())) != len(mapping) or set(mapping) & set(PE_KEYS):
        raise AssertionError('denoiser key map is not one-to-one')  # guards future edits
    return mapping


def intergen_key_shapes(cfg: ModelConfig = INTERGEN_MODEL,
                        text: TextEncoderSizes = INTERGEN_TEXT) -> Dict[str, Tuple[int, ...]]:
    """Return InterGen's full state_dict layout (without ``model.``) for these sizes."""
    shapes = dict(text_key_shapes(text))
    pe_rows = max(cfg.max_frames, MAX_TIMESTEPS)
    shapes.update({k: (pe_rows, cfg.latent_dim) for k in PE_KEYS})
    ours = our_key_shapes(cfg)
    shapes.update({ig: ours[k] for ig, k in denoiser_key_map(cfg).items()})
    return shapes


def _shape(state: Mapping[str, torch.Tensor], key: str, ndim: int) -> Tuple[int, ...]:
    if key not in state:
        raise IntergenImportError(f'missing key {PREFIX}{key} (needed to read the model size)')
    shape = tuple(state[key].shape)
    if len(shape) != ndim:
        raise IntergenImportError(f'{PREFIX}{key}: expected {ndim} dimensions, got {shape}')
    return shape


def _count(state: Mapping[str, torch.Tensor], regex: re.Pattern) -> int:
    idx = [int(m.group(1)) for m in (regex.match(k) for k in state) if m]
    return max(idx) + 1 if idx else 0


def infer_sizes(state: Mapping[str, torch.Tensor], num_heads: int = 8
                ) -> Tuple[ModelConfig, TextEncoderSizes]:
    """
    Read the architecture from tensor shapes (keys without ``model.``).

    latent_dim: ``decoder.net.motion_embed.weight`` rows; cond_dim: ``text_embed`` columns;
    ff_dim: block 0's ``ffn.linear1``; num_layers: highest block index + 1; max_frames: rows of
    the ``pe`` table; feature_dim is fixed at 262. ``num_heads`` is not in any shape.
    """
    d = _shape(state, 'decoder.net.motion_embed.weight', 2)[0]
    cond = _shape(state, 'decoder.net.text_embed.weight', 2)[1]
    ff = _shape(state, 'decoder.net.blocks.0.ffn.linear1.weight', 2)[0]
    pe_rows = _shape(state, PE_KEYS[0], 2)[0]
    try:
        cfg = ModelConfig(feature_dim=FEATURE_DIM, latent_dim=d,
                          num_layers=_count(state, _BLOCK_RE), num_heads=num_heads, ff_dim=ff,
                          dropout=0.1, attn_dropout=0.1, cond_dim=cond, max_frames=pe_rows,
                          obs_embedding=False, add_zero_attn=True)
    except ValueError as exc:
        raise IntergenImportError(f'inferred architecture is invalid: {exc}') from exc
    vocab, width = _shape(state, 'token_embedding.weight', 2)
    text = TextEncoderSizes(
        width=width, vocab_size=vocab,
        context_length=_shape(state, 'positional_embedding', 2)[0],
        clip_layers=_count(state, _CLIP_RE),
        clip_mlp_dim=_shape(state, 'clip_transformer.resblocks.0.mlp.c_fc.weight', 2)[0],
        adapter_layers=_count(state, _ADAPTER_RE),
        adapter_ff_dim=_shape(state, 'clipTransEncoder.layers.0.linear1.weight', 2)[0])
    if cond != width:
        raise IntergenImportError(f'{PREFIX}decoder.net.text_embed.weight takes {cond} inputs '
                                  f'but the CLIP width is {width}')
    return cfg, text


def check_layout(state: Mapping[str, torch.Tensor], cfg: ModelConfig,
                 text: TextEncoderSizes) -> None:
    """Raise :class:`IntergenImportError` listing unknown, missing and misshaped keys."""
    expected = intergen_key_shapes(cfg, text)
    unknown = [k for k in state if k not in expected]
    missing = [k for k in expected if k not in state]
    shapes = [f'{PREFIX}{k}: checkpoint {tuple(state[k].shape)} vs expected {expected[k]}'
              for k in sorted(expected) if k in state and tuple(state[k].shape) != expected[k]]
    problems = []
    if unknown:
        problems.append(f'{len(unknown)} unknown keys (neither denoiser nor text encoder): '
                        + _names(PREFIX + k for k in unknown))
    if missing:
        problems.append(f'{len(missing)} missing keys: ' + _names(PREFIX + k for k in missing))
    if shapes:
        problems.append(f'{len(shapes)} shape mismatches: ' + '; '.join(shapes[:_LIST_MAX]))
    if problems:
        raise IntergenImportError(
            'not an InterGen checkpoint of the inferred size (latent_dim '
            f'{cfg.latent_dim}, {cfg.num_layers} layers, ff_dim {cfg.ff_dim}, CLIP width '
            f'{text.width}, {text.clip_layers} CLIP blocks, {text.adapter_layers} adapter '
            'layers): ' + '; '.join(problems))
    bad = [PREFIX + k for k, v in state.items() if not v.is_floating_point()]
    if bad:
        raise IntergenImportError('non-floating-point tensors: ' + _names(bad))


def check_positional_tables(state: Mapping[str, torch.Tensor], cfg: ModelConfig) -> float:
    """
    Check both ``pe`` buffers against our sinusoidal table; return the max abs difference.

    Row p may differ by ``PE_ATOL + PE_ULPS * eps32 * p``: the float32 rounding of the argument
    p * div (and a one-ulp difference of ``exp`` between maths libraries) grows with p. A
    different table (base, sin/cos order, shifted rows) differs by O(1) and is rejected.
    """
    rows = max(cfg.max_frames, MAX_TIMESTEPS)
    ours = sinusoidal_table(rows, cfg.latent_dim).double()
    tol = PE_ATOL + PE_ULPS * torch.finfo(torch.float32).eps * torch.arange(rows).double()
    worst = 0.0
    for key in PE_KEYS:
        diff = (state[key].double() - ours).abs()
        excess = (diff - tol[:, None]).amax(dim=1)
        if bool((excess > 0).any()):
            row = int(excess.argmax())
            raise IntergenImportError(
                f'{PREFIX}{key} is not the sinusoidal table our model regenerates (row {row} '
                f'differs by {float(diff[row].max()):.3g}, allowed {float(tol[row]):.2g})')
        worst = max(worst, float(diff.max()))
    return worst


def load_normalizer_files(mean_path: Union[str, Path], std_path: Union[str, Path]
                          ) -> Normalizer:
    """Load InterGen's ``global_mean.npy`` / ``global_std.npy`` (float, shape (262,))."""
    arrays = []
    for what, p in (('mean', mean_path), ('std', std_path)):
        try:
            a = np.load(p, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise IntergenImportError(f'{p}: cannot read the {what} .npy ({exc})') from exc
        if not isinstance(a, np.ndarray) or a.shape != (FEATURE_DIM,) \
                or not np.issubdtype(a.dtype, np.floating):
            raise IntergenImportError(
                f'{p}: the {what} must be a float array of shape ({FEATURE_DIM},), got '
                f'{getattr(a, "dtype", type(a).__name__)} {getattr(a, "shape", "")}')
        arrays.append(a)
    try:
        return Normalizer(arrays[0], arrays[1])
    except ValueError as exc:
        raise IntergenImportError(f'{mean_path} / {std_path}: {exc}') from exc


# ---------------------------------------------------------------------------------------------
# Conversion

@dataclass
class ImportResult:
    """The converted model and text encoder, and what was checked."""

    bundle: ModelBundle
    text_tensors: Dict[str, torch.Tensor]
    text_meta: Dict[str, Any]
    mapped: Dict[str, str]          # InterGen key (with model.) -> our key
    dropped: List[str]              # checked and dropped (the pe buffers)
    pe_max_abs_diff: float
    official: bool                  # sizes equal InterGen's release


def _text_meta(text: TextEncoderSizes, tensors: Mapping[str, torch.Tensor],
               source: Dict[str, Any]) -> Dict[str, Any]:
    return {
        'format': TEXT_FORMAT,
        'format_version': TEXT_FORMAT_VERSION,
        'weights': 'text_encoder.safetensors',
        'description': "InterGen's text condition: frozen CLIP ViT-L/14@336px text tower "
                       '(token + positional embedding, pre-LN transformer, ln_final; no '
                       'text_projection) -> 2-layer nn.TransformerEncoder adapter '
                       '(clipTransEncoder) -> LayerNorm (clip_ln) -> the EOT token '
                       '(argmax of the token ids) = the cond vector fed to text_embed.',
        'clip': {'width': text.width, 'vocab_size': text.vocab_size,
                 'context_length': text.context_length, 'layers': text.clip_layers,
                 'heads': text.width // 64 if text.width % 64 == 0 else None,
                 'mlp_dim': text.clip_mlp_dim, 'activation': 'quick_gelu',
                 'attention_mask': 'causal', 'layer_norm_eps': 1e-5},
        'adapter': {'layers': text.adapter_layers, 'heads': 8, 'ff_dim': text.adapter_ff_dim,
                    'activation': 'gelu', 'norm_first': False, 'batch_first': True,
                    'dropout': 0.1, 'layer_norm_eps': 1e-5, 'attention_mask': None},
        'tokenizer': {'kind': 'openai-clip-bpe', 'context_length': text.context_length,
                      'truncate': True, 'included': False},
        'pooling': 'eot_argmax',
        'output_dim': text.width,
        'null_condition': 'zeros',
        'cfg_weight': INTERGEN_CFG_WEIGHT,
        'keys': {k: list(v.shape) for k, v in sorted(tensors.items())},
        'source': source,
    }


def convert_state_dict(state_dict: Mapping[str, torch.Tensor], normalizer: Normalizer,
                       num_heads: int = 8, clip: ClipConfig = INTERGEN_CLIP,
                       source: Optional[Dict[str, Any]] = None) -> ImportResult:
    """
    Map an InterGen ``state_dict`` (keys under ``model.``) onto our denoiser, strictly.

    Sizes come from the tensor shapes (:func:`infer_sizes`); ``num_heads`` is InterGen's 8
    unless given. Raises :class:`IntergenImportError` naming every offending key.
    """
    if clip.window > INTERGEN_MAX_WINDOW:
        raise IntergenImportError(f'clip window {clip.window} frames exceeds the '
                                  f'{INTERGEN_MAX_WINDOW} frames InterGen was trained on')
    outside = [k for k in state_dict if not k.startswith(PREFIX)]
    if outside:
        raise IntergenImportError(f'{len(outside)} keys outside "{PREFIX}" (unknown): '
                                  + _names(outside))
    state = {k[len(PREFIX):]: v for k, v in state_dict.items()}
    cfg, text = infer_sizes(state, num_heads)
    check_layout(state, cfg, text)
    pe_diff = check_positional_tables(state, cfg)
    mapping = denoiser_key_map(cfg)
    model = InterDenoiser(cfg)
    load_state_strict(model, {ours: state[ig] for ig, ours in mapping.items()},
                      source='InterGen denoiser')
    model.eval()
    text_tensors = {k: v.detach().cpu().contiguous().clone()
                    for k, v in state.items() if is_text_key(k)}
    official = cfg == INTERGEN_MODEL and text == INTERGEN_TEXT
    info = {
        'source': 'intergen',
        'intergen': {
            'checkpoint': dict(source or {}),
            'official_sizes': official,
            'prediction': 'x0',
            'sample_spacing': INTERGEN_SPACING,
            'cfg_weight': INTERGEN_CFG_WEIGHT,
            'null_condition': 'zeros (cond=None)',
            'mapped_tensors': len(mapping),
            'dropped_tensors': {PREFIX + k: 'sinusoidal table, checked and regenerated'
                                for k in PE_KEYS},
            'pe_max_abs_diff': pe_diff,
            'text_encoder': 'text_encoder.json',
            'licence': 'InterGen material: CC BY-NC-SA 4.0 (non-commercial); embedded CLIP '
                       'weights: MIT',
        },
    }
    bundle = ModelBundle(model, cfg, INTERGEN_DIFFUSION, clip, normalizer, DATA_VERSION, info)
    return ImportResult(bundle, text_tensors, _text_meta(text, text_tensors, dict(source or {})),
                        {PREFIX + ig: ours for ig, ours in mapping.items()},
                        [PREFIX + k for k in PE_KEYS], pe_diff, official)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open('rb') as f:
        for chunk in iter(lambda: f.read(1 << 22), b''):
            h.update(chunk)
    return h.hexdigest()


def import_intergen(ckpt: Union[str, Path], out_dir: Union[str, Path],
                    mean: Union[str, Path], std: Union[str, Path], num_heads: int = 8,
                    clip: ClipConfig = INTERGEN_CLIP) -> Tuple[ImportResult, LoadedCheckpoint]:
    """
    Convert ``ckpt`` and write ``out_dir``/model.{json,safetensors} and text_encoder.*.

    Return the result and how the checkpoint was read.
    """
    ckpt, out_dir = Path(ckpt), Path(out_dir)
    normalizer = load_normalizer_files(mean, std)
    loaded = load_lightning_state_dict(ckpt)
    source = {'file': ckpt.name, 'bytes': ckpt.stat().st_size, 'sha256': _sha256(ckpt),
              'loader': loaded.loader, 'ignored_globals': loaded.ignored_globals,
              'lightning': loaded.lightning, 'mean_file': Path(mean).name,
              'std_file': Path(std).name}
    result = convert_state_dict(loaded.state_dict, normalizer, num_heads, clip, source)
    out_dir.mkdir(parents=True, exist_ok=True)
    save_bundle(result.bundle, out_dir / 'model')
    save_file(result.text_tensors, str(out_dir / 'text_encoder.safetensors'),
              metadata={'format': TEXT_FORMAT, 'format_version': str(TEXT_FORMAT_VERSION)})
    (out_dir / 'text_encoder.json').write_text(json.dumps(result.text_meta, indent=1))
    return result, loaded
