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

"""``mcis model import-intergen`` on small fake InterGen checkpoints with the real key names."""

import json
import os
import pickle
import zipfile

from mcis_ros.cli.main import main
from mcis_ros.core.model.checkpoint import load_bundle
from mcis_ros.core.model.intergen_import import (
    intergen_key_shapes, IntergenImportError, load_lightning_state_dict, restricted_load)
from mcis_ros.core.sampler.schedule import NoiseSchedule
import numpy as np
import pytest
from safetensors.torch import load_file
import torch

# Reduced sizes; OFFICIAL are InterGen's release (spec section 6.2).
SMALL = {'latent': 32, 'layers': 2, 'ff': 64, 'width': 16, 'vocab': 50, 'ctx': 8,
         'clip_layers': 1, 'clip_mlp': 64, 'adapter_layers': 2, 'adapter_ff': 32,
         'pe_rows': 5000}
OFFICIAL = {'latent': 1024, 'layers': 8, 'ff': 2048, 'width': 768, 'vocab': 49408, 'ctx': 77,
            'clip_layers': 12, 'clip_mlp': 3072, 'adapter_layers': 2, 'adapter_ff': 2048,
            'pe_rows': 5000}
FEATURES = 262
DENOISER = 'decoder.net.'
PE_KEYS = ('decoder.net.sequence_pos_encoder.pe',
           'decoder.net.embed_timestep.sequence_pos_encoder.pe')


def spec_layout(s):
    """Return the InterGen state_dict layout of spec section 6.2 (keys without ``model.``)."""
    w, d = s['width'], s['latent']
    out = {'token_embedding.weight': (s['vocab'], w), 'positional_embedding': (s['ctx'], w),
           'ln_final.weight': (w,), 'ln_final.bias': (w,),
           'clip_ln.weight': (w,), 'clip_ln.bias': (w,)}
    m = s['clip_mlp']
    for i in range(s['clip_layers']):
        p = f'clip_transformer.resblocks.{i}.'
        out.update({p + 'attn.in_proj_weight': (3 * w, w), p + 'attn.in_proj_bias': (3 * w,),
                    p + 'attn.out_proj.weight': (w, w), p + 'attn.out_proj.bias': (w,),
                    p + 'ln_1.weight': (w,), p + 'ln_1.bias': (w,),
                    p + 'ln_2.weight': (w,), p + 'ln_2.bias': (w,),
                    p + 'mlp.c_fc.weight': (m, w), p + 'mlp.c_fc.bias': (m,),
                    p + 'mlp.c_proj.weight': (w, m), p + 'mlp.c_proj.bias': (w,)})
    for j in range(s['adapter_layers']):
        p = f'clipTransEncoder.layers.{j}.'
        f = s['adapter_ff']
        out.update({p + 'self_attn.in_proj_weight': (3 * w, w),
                    p + 'self_attn.in_proj_bias': (3 * w,),
                    p + 'self_attn.out_proj.weight': (w, w), p + 'self_attn.out_proj.bias': (w,),
                    p + 'linear1.weight': (f, w), p + 'linear1.bias': (f,),
                    p + 'linear2.weight': (w, f), p + 'linear2.bias': (w,),
                    p + 'norm1.weight': (w,), p + 'norm1.bias': (w,),
                    p + 'norm2.weight': (w,), p + 'norm2.bias': (w,)})
    n = DENOISER
    out.update({k: (s['pe_rows'], d) for k in PE_KEYS})
    for i in (0, 2):
        out.update({f'{n}embed_timestep.time_embed.{i}.weight': (d, d),
                    f'{n}embed_timestep.time_embed.{i}.bias': (d,)})
    out.update({n + 'motion_embed.weight': (d, FEATURES), n + 'motion_embed.bias': (d,),
                n + 'text_embed.weight': (d, w), n + 'text_embed.bias': (d,),
                n + 'out.linear.weight': (FEATURES, d), n + 'out.linear.bias': (FEATURES,)})
    for k in range(s['layers']):
        b = f'{n}blocks.{k}.'
        for norm in ('sa_block.norm', 'ca_block.norm', 'ca_block.xf_norm', 'ffn.norm'):
            out.update({f'{b}{norm}.emb_layers.1.weight': (2 * d, d),
                        f'{b}{norm}.emb_layers.1.bias': (2 * d,)})
        for att in ('sa_block', 'ca_block'):
            out.update({f'{b}{att}.attention.in_proj_weight': (3 * d, d),
                        f'{b}{att}.attention.in_proj_bias': (3 * d,),
                        f'{b}{att}.attention.out_proj.weight': (d, d),
                        f'{b}{att}.attention.out_proj.bias': (d,)})
        out.update({b + 'ffn.linear1.weight': (s['ff'], d), b + 'ffn.linear1.bias': (s['ff'],),
                    b + 'ffn.linear2.weight': (d, s['ff']), b + 'ffn.linear2.bias': (d,)})
    return out


def sinusoid(rows, dim):
    """Return the sinusoidal table computed independently in float64."""
    pos = np.arange(rows)[:, None]
    div = np.exp(np.arange(0, dim, 2) * (-np.log(10000.0) / dim))
    pe = np.zeros((rows, dim))
    pe[:, 0::2] = np.sin(pos * div)
    pe[:, 1::2] = np.cos(pos * div)
    return torch.from_numpy(pe).float()


def fake_state_dict(sizes=SMALL, seed=0):
    """Return a Lightning state_dict (keys under ``model.``) of random weights."""
    gen = torch.Generator().manual_seed(seed)
    pe = sinusoid(sizes['pe_rows'], sizes['latent'])
    sd = {}
    for key, shape in spec_layout(sizes).items():
        sd['model.' + key] = pe if key in PE_KEYS else 0.1 * torch.randn(shape, generator=gen)
    return sd


def _touch(path):
    """Stand-in for pickled code: would create ``path`` if it were ever run."""
    with open(path, 'w') as f:
        f.write('ran')


class _Evil:
    """An object whose unpickling would run ``_touch`` (as a malicious file could)."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (_touch, (self.path,))


class _Shell:
    """An object whose unpickling would run a shell command."""

    def __init__(self, command):
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


def _zip_pickle(path, payload: bytes):
    """Write ``payload`` as the data.pkl of a torch-style zip archive."""
    with zipfile.ZipFile(path, 'w') as zf:
        zf.writestr('archive/data.pkl', payload)
        zf.writestr('archive/byteorder', 'little')
        zf.writestr('archive/version', '3\n')
    return path


@pytest.fixture()
def norm_files(tmp_path):
    """Write InterGen-style mean/std .npy files (float32, (262,)); return their paths."""
    rng = np.random.default_rng(1)
    mean, std = tmp_path / 'global_mean.npy', tmp_path / 'global_std.npy'
    np.save(mean, rng.normal(size=FEATURES).astype(np.float32))
    np.save(std, rng.uniform(0.01, 1.0, size=FEATURES).astype(np.float32))
    return mean, std


def _save_ckpt(path, sd, **extra):
    torch.save({'state_dict': sd, 'epoch': 3, 'global_step': 10, **extra}, path)
    return path


def _run(ckpt, out, norm_files, *more):
    mean, std = norm_files
    return main(['model', 'import-intergen', str(ckpt), str(out), '--mean', str(mean),
                 '--std', str(std), *more])


def test_spec_layout_matches_the_converter_at_official_size():
    layout = spec_layout(OFFICIAL)
    assert len(layout) == 346
    assert intergen_key_shapes() == layout  # our denoiser's keys + text keys + both pe


def test_import_roundtrip(tmp_path, norm_files, capsys):
    sd = fake_state_dict()
    ckpt = _save_ckpt(tmp_path / 'intergen.ckpt', sd)
    out = tmp_path / 'out'
    assert _run(ckpt, out, norm_files) == 0
    printed = capsys.readouterr().out
    assert 'pe buffers checked' in printed and 'differ from InterGen' in printed
    assert sorted(p.name for p in out.iterdir()) == [
        'model.json', 'model.safetensors', 'text_encoder.json', 'text_encoder.safetensors']

    bundle = load_bundle(out / 'model')  # strict load
    cfg = bundle.model_cfg
    assert (cfg.latent_dim, cfg.num_layers, cfg.num_heads, cfg.ff_dim, cfg.cond_dim,
            cfg.max_frames, cfg.feature_dim) == (32, 2, 8, 64, 16, 5000, FEATURES)
    assert (cfg.obs_embedding, cfg.add_zero_attn, cfg.dropout, cfg.attn_dropout) == (
        False, True, 0.1, 0.1)
    d = bundle.diffusion_cfg
    assert (d.train_steps, d.schedule, d.sample_steps, d.eta) == (1000, 'cosine', 50, 0.0)
    assert (bundle.clip_cfg.prefix_frames, bundle.clip_cfg.clip_frames) == (30, 90)
    assert bundle.clip_cfg.window <= 300
    mean, std = (np.load(p) for p in norm_files)
    np.testing.assert_array_equal(bundle.normalizer.mean, mean)
    np.testing.assert_array_equal(bundle.normalizer.std, std)
    ig = bundle.train_info['intergen']
    assert ig['sample_spacing'] == 'leading' and ig['cfg_weight'] == 3.5
    assert ig['checkpoint']['lightning'] == {'epoch': 3, 'global_step': 10}
    assert ig['checkpoint']['loader'] == 'torch.load(weights_only=True)'
    assert sorted(ig['dropped_tensors']) == sorted('model.' + k for k in PE_KEYS)
    # InterGen's DDIM-50 respacing: {0, 20, ..., 980}
    steps = NoiseSchedule(d.train_steps, d.schedule).timesteps(d.sample_steps, 'leading')
    assert steps == list(range(980, -1, -20))

    # Every denoiser tensor of InterGen except the two pe buffers maps one-to-one, unchanged.
    ours = bundle.model.state_dict()
    source = {k[len('model.' + DENOISER):]: v for k, v in sd.items()
              if k.startswith('model.' + DENOISER) and k[len('model.'):] not in PE_KEYS}
    assert set(ours) == set(source)
    assert ig['mapped_tensors'] == len(source)
    for key, value in source.items():
        assert torch.equal(ours[key], value), key
    # The float64 test table differs from our float32 one by the argument's rounding only.
    assert ig['pe_max_abs_diff'] < 1e-3
    assert torch.allclose(bundle.model.sequence_pos_encoder.pe[:1000],
                          sd['model.' + PE_KEYS[0]][:1000], atol=1e-4)

    x = torch.randn(2, 12, 2, FEATURES, generator=torch.Generator().manual_seed(0))
    t = torch.tensor([0, 980])
    with torch.no_grad():
        uncond = bundle.model(x, t)                      # null condition (zeros)
        zero = bundle.model(x, t, torch.zeros(2, 16))
        cond = bundle.model(x, t, torch.randn(2, 16))
    assert uncond.shape == x.shape and torch.isfinite(uncond).all()
    assert torch.equal(uncond, zero) and not torch.allclose(uncond, cond)

    text = load_file(str(out / 'text_encoder.safetensors'))
    text_keys = {k for k in spec_layout(SMALL) if not k.startswith(DENOISER)}
    assert set(text) == text_keys and len(text) == 6 + 12 * 1 + 12 * 2
    for key in text_keys:
        assert torch.equal(text[key], sd['model.' + key]), key
    meta = json.loads((out / 'text_encoder.json').read_text())
    assert meta['format'] == 'mcis-intergen-text-encoder'
    assert set(meta['keys']) == text_keys and meta['pooling'] == 'eot_argmax'
    assert (meta['clip']['width'], meta['clip']['layers'], meta['adapter']['layers']) == (16, 1, 2)


def _bad(kind):
    sd = fake_state_dict()
    if kind == 'extra':
        sd['model.decoder.net.extra_head.weight'] = torch.zeros(3)
        return sd, 'model.decoder.net.extra_head.weight'
    if kind == 'missing':
        key = 'model.decoder.net.blocks.1.ca_block.xf_norm.emb_layers.1.bias'
    elif kind == 'missing_text':
        key = 'model.clip_transformer.resblocks.0.ln_2.bias'
    elif kind == 'missing_pe':
        key = 'model.' + PE_KEYS[1]
    elif kind == 'shape':
        key = 'model.decoder.net.blocks.1.ffn.linear2.weight'
        sd[key] = torch.zeros(32, 65)
        return sd, key
    elif kind == 'feature_dim':
        key = 'model.decoder.net.motion_embed.weight'
        sd[key] = torch.zeros(32, 263)
        return sd, key
    elif kind == 'pe_values':
        key = 'model.' + PE_KEYS[0]
        sd[key] = sd[key] + 0.01
        return sd, key
    elif kind == 'pe_sin_cos_swapped':
        key = 'model.' + PE_KEYS[1]
        pe = sd[key].clone()
        pe[:, 0::2], pe[:, 1::2] = sd[key][:, 1::2], sd[key][:, 0::2]
        sd[key] = pe
        return sd, key
    elif kind == 'no_prefix':
        sd['decoder.net.motion_embed.bias'] = sd['model.decoder.net.motion_embed.bias']
        return sd, 'decoder.net.motion_embed.bias'
    del sd[key]
    return sd, key


@pytest.mark.parametrize('kind', ['extra', 'missing', 'missing_text', 'missing_pe', 'shape',
                                  'feature_dim', 'pe_values', 'pe_sin_cos_swapped',
                                  'no_prefix'])
def test_bad_checkpoints_are_rejected_naming_the_key(tmp_path, norm_files, capsys, kind):
    sd, key = _bad(kind)
    ckpt = _save_ckpt(tmp_path / 'bad.ckpt', sd)
    out = tmp_path / 'out'
    assert _run(ckpt, out, norm_files) == 2
    err = capsys.readouterr().err
    assert err.startswith('mcis model: error:') and key in err, err
    assert len(err.strip().splitlines()) == 1
    assert not (out / 'model.json').exists()


def test_non_allowlisted_objects_are_never_run(tmp_path, norm_files, capsys):
    marker = tmp_path / 'marker'
    sd = fake_state_dict(seed=3)
    ckpt = _save_ckpt(tmp_path / 'lightning.ckpt', sd,
                      lr_schedulers=[{'_last_lr': [np.float64(1e-4)]}],
                      hyper_parameters=_Evil(str(marker)))
    with pytest.raises(pickle.UnpicklingError):
        torch.load(ckpt, map_location='cpu', weights_only=True)
    assert _run(ckpt, tmp_path / 'out', norm_files) == 0
    assert not marker.exists()
    printed = capsys.readouterr().out
    assert 'restricted unpickler' in printed and '_touch' in printed
    bundle = load_bundle(tmp_path / 'out' / 'model')
    src = bundle.train_info['intergen']['checkpoint']
    assert src['loader'] == 'restricted unpickler (tensors only)'
    assert any(g.endswith('multiarray.scalar') for g in src['ignored_globals'])
    for key, value in bundle.model.state_dict().items():
        assert torch.equal(value, sd['model.' + DENOISER + key]), key
    # The restricted reader on its own: the state_dict is lazy, the rest are placeholders.
    obj, ignored, _ = restricted_load(ckpt)
    assert any(name.endswith('._touch') for name in ignored)
    assert type(obj['hyper_parameters']).__name__ == 'Opaque' and not marker.exists()


def test_crafted_pickles(tmp_path):
    marker = tmp_path / 'shell_ran'
    evil = _zip_pickle(tmp_path / 'evil.ckpt', pickle.dumps(
        {'state_dict': {}, 'evil': _Shell(f'touch {marker}')}, protocol=2))
    loaded = load_lightning_state_dict(evil)
    assert not marker.exists() and loaded.state_dict == {}
    assert any(g.endswith('.system') for g in loaded.ignored_globals)
    # BUILD on an allow-listed stand-in (trying to alter it) is refused.
    build = _zip_pickle(tmp_path / 'build.ckpt',
                        b'\x80\x02ctorch._utils\n_rebuild_tensor_v2\n}b.')
    with pytest.raises(IntergenImportError, match='refusing to set the state'):
        restricted_load(build)
    # A persistent id that is not a plain torch storage is refused.
    pid = _zip_pickle(tmp_path / 'pid.ckpt', b'\x80\x02X\x03\x00\x00\x00abcQ.')
    with pytest.raises(IntergenImportError, match='persistent id'):
        restricted_load(pid)


def test_restricted_reader_matches_torch_load(tmp_path):
    sd = fake_state_dict(seed=5)
    sd['model.clip_ln.bias'] = sd['model.clip_ln.bias'].half()  # another storage dtype
    ckpt = _save_ckpt(tmp_path / 'x.ckpt', sd, lr_schedulers=[{'lr': np.float64(0.5)}])
    loaded = load_lightning_state_dict(ckpt)
    assert loaded.loader.startswith('restricted')
    assert loaded.lightning == {'epoch': 3, 'global_step': 10}
    assert set(loaded.state_dict) == set(sd)
    for key, value in sd.items():
        got = loaded.state_dict[key]
        assert got.dtype == value.dtype and torch.equal(got, value), key


@pytest.mark.parametrize('which, array', [
    ('mean', np.zeros(261, np.float32)), ('std', np.zeros(FEATURES, np.float32)),
    ('std', np.array(['a'] * FEATURES))])
def test_bad_normaliser_files(tmp_path, norm_files, capsys, which, array):
    ckpt = _save_ckpt(tmp_path / 'intergen.ckpt', fake_state_dict())
    mean, std = norm_files
    bad = tmp_path / f'bad_{which}.npy'
    np.save(bad, array)
    files = (bad, std) if which == 'mean' else (mean, bad)
    assert _run(ckpt, tmp_path / 'out', files) == 2
    err = capsys.readouterr().err
    assert 'bad_' + which in err


def test_cli_argument_errors(tmp_path, norm_files, capsys):
    ckpt = _save_ckpt(tmp_path / 'intergen.ckpt', fake_state_dict(dict(SMALL, pe_rows=1200)))
    with pytest.raises(SystemExit) as exc:  # --mean/--std are required
        main(['model', 'import-intergen', str(ckpt), str(tmp_path / 'o')])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        main(['model', 'import-intergen', str(tmp_path / 'none.ckpt'), str(tmp_path / 'o'),
              '--mean', str(norm_files[0]), '--std', str(norm_files[1])])
    assert exc.value.code == 2
    assert _run(ckpt, tmp_path / 'o', norm_files, '--clip-frames', '280') == 2
    assert 'exceeds the 300 frames' in capsys.readouterr().err
    assert _run(ckpt, tmp_path / 'o', norm_files) == 0
    assert _run(ckpt, tmp_path / 'o', norm_files) == 2  # no silent overwrite
    assert '--force' in capsys.readouterr().err
    assert _run(ckpt, tmp_path / 'o', norm_files, '--force', '--num-heads', '4',
                '--clip-frames', '60', '--prefix-frames', '20') == 0
    bundle = load_bundle(tmp_path / 'o' / 'model')
    assert bundle.model_cfg.num_heads == 4 and bundle.clip_cfg.window == 80
    assert bundle.model_cfg.max_frames == 1200  # read from the pe table's rows
