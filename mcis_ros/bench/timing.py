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
Timings of the parts, and the machine they ran on (the records of ``mcis bench``).

One pair's clip, a training step, the denoiser's forward per backend and thread count, a
planner decision, scene steps with the batched IK, a profile, and quality at live settings.
"""

import cProfile
import io
import json
import os
from pathlib import Path
import platform
import pstats
import statistics
import sys
import tempfile
import time
from typing import Dict, List, Optional, Tuple

from mcis_ros.bench import BACKEND_PAIRS, BenchError, STEPS_TABLE
from mcis_ros.core import paths
from mcis_ros.core.config import (
    ClipConfig, DiffusionConfig, GuidanceConfig, LossConfig, ModelConfig, SceneConfig,
    TrainConfig)
from mcis_ros.core.evaluation import data_contact_reference, model_report, scene_metrics
from mcis_ros.core.interaction.factory import build_scene, make_policy, run_scene
from mcis_ros.core.interaction.guidance import InteractionGuidance
from mcis_ros.core.model.checkpoint import CheckpointError, load_bundle, ModelBundle
from mcis_ros.core.model.onnx_backend import (
    BackendError, inference_model, onnxruntime_available, resolve_backend)
from mcis_ros.core.model.train import Trainer, TrainSetup
from mcis_ros.core.motion.dataset import load_motion_set, load_split
from mcis_ros.core.motion.kinematics import inverse_kinematics_batch
from mcis_ros.core.motion.representation import heading_frame
from mcis_ros.core.motion.urdf import pose_to_joint_positions
from mcis_ros.core.planner.policy import load_planner, PlannerLoadError
from mcis_ros.core.sampler.clips import (
    pair_bone_lengths, PairClipSampler, rigid_pairs, run_spacing)
import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode


def machine() -> Dict[str, object]:
    """
    Return a description of this machine for benchmark reports.

    With its speed: ``matmul_gflop_per_s_2threads``, a 2-thread fp32 1024 x 1024 matmul
    measured now, the figure to read every timing of the report against (hosts differ by 3x).
    """
    info = {'cpus': os.cpu_count(), 'platform': platform.platform(),
            'python': platform.python_version(), 'torch': torch.__version__,
            'torch_threads': torch.get_num_threads()}
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        info['matmul_gflop_per_s_2threads'] = matmul_rate()
    finally:
        torch.set_num_threads(threads)
    try:
        with open('/proc/cpuinfo') as fh:
            for line in fh:
                if line.startswith('model name'):
                    info['cpu'] = line.split(':', 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        import psutil  # optional outside the live benchmark
        info['memory_gb'] = round(psutil.virtual_memory().total / 2 ** 30, 1)
    except ImportError:
        pass
    return info


def time_pair_clips(bundle, steps: Optional[int], clips: int, warmup: int,
                    seed: int = 0, spacing: Optional[str] = None,
                    backend: str = 'torch') -> List[float]:
    """Return the wall ms of each timed next clip of one pair (live protocol, rigid decoding)."""
    sampler = PairClipSampler(bundle, steps=steps, spacing=spacing, backend=backend)
    k = sampler.clip.prefix_frames
    guide = InteractionGuidance(GuidanceConfig(), bundle.normalizer, k)

    def guidance(x0, i, t, ctx):
        free = torch.from_numpy((~ctx.observed_mask).astype(np.float32))
        return guide.apply(x0, None, None, free, ctx.steps, step=i)  # as the scene calls it

    gen = torch.Generator().manual_seed(seed)
    feats = sampler.first_clip(heading_frame(np.zeros((1, 3)), np.zeros(1)), gen)
    lengths = pair_bone_lengths(feats)  # the scene's rigid decoding is part of a clip
    feats = rigid_pairs(feats, lengths)
    times = []
    for n in range(warmup + clips):
        hist = feats[:, -k:]
        t0 = time.perf_counter()
        feats = rigid_pairs(sampler.next_clip(hist[:, :, 0], hist[:, :, 1], gen, guidance),
                            lengths)
        dt = (time.perf_counter() - t0) * 1000.0
        if n >= warmup:
            times.append(dt)
    return times


def load_model(stem=None) -> Tuple[ModelBundle, str]:
    """Return the model bundle of ``stem`` (default: the shipped model) and its stem."""
    try:
        return load_bundle(stem or paths.find(paths.DEFAULT_MODEL)), str(
            stem or paths.find(paths.DEFAULT_MODEL))
    except (CheckpointError, FileNotFoundError) as exc:
        raise BenchError(str(exc)) from exc


def concrete_backend(name: str) -> str:
    """Return the concrete backend for ``name``; a missing package is a BenchError."""
    try:
        return resolve_backend(name)
    except BackendError as exc:
        raise BenchError(str(exc)) from exc


def model_timing(bundle, steps, clips, warmup, spacing=None,
                 backend='torch') -> Dict[str, object]:
    """Return the ``mcis bench model`` record for one step count."""
    times = time_pair_clips(bundle, steps, clips, warmup, spacing=spacing, backend=backend)
    clip = bundle.clip_cfg
    ms = statistics.median(times)
    steps = int(steps or bundle.diffusion_cfg.sample_steps)
    spacing = run_spacing(bundle, steps, spacing or bundle.diffusion_cfg.sample_spacing)
    return {'clip_frames': clip.clip_frames, 'prefix_frames': clip.prefix_frames,
            'steps': steps, 'spacing': spacing,
            'ms_per_pair_clip': round(ms, 3),
            'ms_per_pair_clip_p90': round(float(np.percentile(times, 90)), 3),
            'realtime_factor_pair': round((clip.clip_frames / clip.fps) / (ms / 1000.0), 2),
            'clips_timed': len(times), 'backend': backend}


def model_table(bundle, clips: int, warmup: int, threads: int,
                spacing: Optional[str] = None) -> List[Dict[str, object]]:
    """Return ``mcis bench model --table``: a timing and quality row per STEPS_TABLE count."""
    data = load_motion_set(paths.find(paths.DEFAULT_DATA))
    split = load_split(paths.find(paths.DEFAULT_SPLIT))
    rows = []
    for steps in STEPS_TABLE:
        row = model_timing(bundle, steps, max(5, clips // 2), warmup, spacing)
        report, _ = model_report(bundle, data, split, pairs=16, seconds=10.0, steps=steps,
                                 threads=threads, spacing=spacing)
        for key in ('frechet_distance', 'foot_skate', 'transition_smoothness',
                    'penetration_rate', 'partner_distance_mean_m', 'bone_length_cv'):
            row[key] = report[key]['model']
            row[f'{key}_data'] = report[key]['data']
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def train_timing(iterations: int, threads: int) -> Dict[str, object]:
    """Return the median seconds per training iteration of the default setup, and projection."""
    torch.set_num_threads(threads)
    data = load_motion_set(paths.find(paths.DEFAULT_DATA))
    split = load_split(paths.find(paths.DEFAULT_SPLIT))
    train_cfg = TrainConfig(threads=threads)
    setup = TrainSetup(ModelConfig(), DiffusionConfig(), ClipConfig(), LossConfig(), train_cfg)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(setup, data.subset(split['train'][:2]), None, tmp)
        for _ in range(5):
            trainer.step()
        times = []
        for _ in range(iterations):
            t0 = time.perf_counter()
            trainer.step()
            times.append(time.perf_counter() - t0)
    s = statistics.median(times)
    return {'seconds_per_iteration': round(s, 4), 'iterations_timed': len(times),
            'default_iterations': train_cfg.iterations,
            'projected_minutes': round(s * train_cfg.iterations / 60.0, 1),
            'batch_size': train_cfg.batch_size, 'threads': threads}


def forward_flops(model, pairs: int = 1, frames: int = 40) -> int:
    """Return the FLOPs torch counts in one denoiser forward of ``pairs`` pairs."""
    x = torch.zeros(pairs, frames, 2, model.cfg.feature_dim)
    mask = torch.zeros(pairs, frames, 2)
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(x, torch.full((pairs,), 500), None, mask)
    return int(counter.get_total_flops())


def matmul_rate(repeats: int = 5, n: int = 1024) -> float:
    """Return the GFLOP/s of an n x n fp32 matmul on torch's current threads (the roof)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(5):
            torch.mm(a, b)
        times.append((time.perf_counter() - t0) / 5)
    return round(2 * n ** 3 / statistics.median(times) / 1e9, 1)


def backend_timing(bundle, pairs=BACKEND_PAIRS, threads=(1, 2), repeats: int = 5,
                   frames: int = 40) -> Dict[str, object]:
    """Return ``mcis bench backends``: forward ms per backend, threads and batch."""
    backends = ['torch'] + (['onnxruntime'] if onnxruntime_available() else [])
    flops = forward_flops(bundle.model, 1, frames)
    rows = []
    before = torch.get_num_threads()
    try:
        for n_threads in threads:
            torch.set_num_threads(n_threads)
            models = {b: inference_model(bundle.model, b, n_threads) for b in backends}
            roof = matmul_rate(repeats)
            for b in pairs:
                g = torch.Generator().manual_seed(b)
                x = torch.randn(b, frames, 2, bundle.model.cfg.feature_dim, generator=g)
                t = torch.full((b,), 500)
                mask = torch.zeros(b, frames, 2)
                mask[:, :frames // 4] = 1.0
                calls = max(3, 200 // b)
                row = {'pairs': b, 'threads': n_threads, 'matmul_gflop_per_s': roof}
                with torch.no_grad():
                    times = {name: [] for name in backends}
                    for name, model in models.items():
                        model(x, t, None, mask)  # warm-up
                    for _ in range(repeats):  # interleaved, so drift hits both alike
                        for name, model in models.items():
                            t0 = time.perf_counter()
                            for _ in range(calls):
                                model(x, t, None, mask)
                            times[name].append((time.perf_counter() - t0) * 1e3 / calls)
                for name in backends:
                    ms = statistics.median(times[name])
                    row[f'{name}_ms'] = round(ms, 2)
                    row[f'{name}_gflop_per_s'] = round(flops * b / ms / 1e6, 1)
                if 'onnxruntime' in backends:
                    row['torch_over_onnxruntime'] = round(row['torch_ms'] /
                                                          row['onnxruntime_ms'], 2)
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)  # progress
    finally:
        torch.set_num_threads(before)
    return {'gflop_per_pair_forward': round(flops / 1e9, 4), 'frames': frames,
            'backends': backends, 'repeats': repeats, 'rows': rows}


def planner_timing(stem, repeats: int) -> Dict[str, object]:
    """Return the act-time record of ``mcis bench planner``."""
    try:
        planner = load_planner(stem or paths.find(paths.DEFAULT_PLANNER))
    except (PlannerLoadError, FileNotFoundError) as exc:
        raise BenchError(str(exc)) from exc
    rng = np.random.default_rng(0)
    xz = np.cumsum(rng.normal(0, 0.02, (4, 30, 2)), axis=1)
    hd = np.cumsum(rng.normal(0, 0.05, (4, 30)), axis=1)
    times = []
    for n in range(repeats + 50):
        t0 = time.perf_counter()
        planner.decide('bench', xz, hd, 30.0, n % 3)
        if n >= 50:
            times.append((time.perf_counter() - t0) * 1000.0)
    return {'act_ms_p50': round(statistics.median(times), 4),
            'act_ms_p99': round(float(np.percentile(times, 99)), 4), 'repeats': len(times)}


def _scene_clip_ms(n: int, generation: str, clips: int, seed: int, steps=None,
                   guidance: bool = True, backend: str = 'torch', spacing=None,
                   scene_cfg=None, model=None) -> Tuple[List[float], object]:
    """Return the ms of ``clips`` scene steps + batched IK (after one untimed) and the scene."""
    scene = build_scene(model, steps=steps, spacing=spacing, generation=generation,
                        guidance=guidance, seed=seed, backend=backend, scene_cfg=scene_cfg)
    scene.reset(n)
    scene.step()
    per_clip = []
    for _ in range(clips):
        t0 = time.perf_counter()
        result = scene.step()
        ids = list(result.positions)
        root, rot = inverse_kinematics_batch([scene.characters[c].skeleton for c in ids],
                                             np.stack([result.positions[c] for c in ids]))
        pose_to_joint_positions(scene.characters[ids[0]].skeleton, root, rot)
        per_clip.append((time.perf_counter() - t0) * 1000.0)
    return per_clip, scene


def _scene_row(n, generation, clips, repeats, per_clip, scene) -> Dict[str, object]:
    ms = statistics.median(per_clip)
    sampler = scene.sampler
    clip_s = sampler.clip.clip_frames / sampler.clip.fps
    return {'characters': n, 'generation': generation, 'steps': sampler.steps,
            'spacing': sampler.spacing_for(sampler.steps), 'ms_per_clip': round(ms, 1),
            'ms_per_character_clip': round(ms / n, 3),
            'capacity_realtime_factor': round(clip_s / (ms / 1000.0), 2),
            'groups': len(scene.groups), 'repeats': repeats, 'clips': clips,
            'backend': scene.sampler.backend}


def scene_timing(n: int, generation: str, clips: int, repeats: int, steps=None,
                 guidance: bool = True, backend: str = 'torch', spacing=None,
                 scene_cfg=None, model=None) -> Dict[str, object]:
    """Return the median ms per clip (and per character) of scene steps + batched IK."""
    per_clip: List[float] = []
    for r in range(repeats):
        ms, scene = _scene_clip_ms(n, generation, clips, r, steps, guidance, backend, spacing,
                                   scene_cfg, model)
        per_clip += ms
    return _scene_row(n, generation, clips, repeats, per_clip, scene)


def scene_timing_versus(n: int, generation: str, clips: int, repeats: int, base_cfg,
                        other_cfg, steps=None, backend: str = 'torch',
                        spacing=None, model=None) -> Dict[str, object]:
    """
    Time scene steps with two scene configurations, interleaved repeat by repeat.

    Returns ``{'base': row, 'versus': row, 'versus_over_base': ratio of the medians}``: one
    sitting, the host's drift shared by both sides.
    """
    times: Dict[str, List[float]] = {'base': [], 'versus': []}
    scenes = {}
    for r in range(repeats):
        for side, cfg in (('base', base_cfg), ('versus', other_cfg)):
            ms, scenes[side] = _scene_clip_ms(n, generation, clips, r, steps, True, backend,
                                              spacing, cfg, model)
            times[side] += ms
    rows = {side: _scene_row(n, generation, clips, repeats, times[side], scenes[side])
            for side in times}
    rows['versus_over_base'] = round(statistics.median(times['versus']) /
                                     statistics.median(times['base']), 3)
    return rows


def profile_step(n: int = 64, clips: int = 2) -> str:
    """Return a cProfile summary (top functions by cumulative time) of scene steps."""
    scene = build_scene(seed=0)
    scene.reset(n)
    scene.step()
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(clips):
        scene.step()
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats('cumulative').print_stats(18)
    lines = [ln for ln in out.getvalue().splitlines() if ln.strip()]
    start = next(i for i, ln in enumerate(lines) if ln.strip().startswith('ncalls'))
    keep = []
    for ln in lines[start:start + 19]:
        # relative paths only: the package's from the working folder, libraries' from the
        # environment (sys.prefix: a venv anywhere on this machine)
        keep.append(ln.replace(str(Path.cwd()) + '/', '')
                    .replace(str(Path(sys.prefix)) + '/', '<env>/').rstrip())
    return '\n'.join(keep)


# The quality of a scene configuration (the quality table of docs/performance.md, mcis bench
# quality): the seed's TS, HD and pelvis-point penetration, and the bodies and partners of
# mcis eval scene (capsule overlaps deeper than the data's partner p95, partners' distance).
QUALITY_KEYS = ('ts', 'hd', 'penetration_rate', 'partner_deep_share', 'nonpartner_deep_share',
                'partner_close_share', 'settled_partner_distance_mean_m')


def shipped_contact_reference() -> Dict[str, object]:
    """Return the shipped held-out data's partner capsule depths and distances (evaluation)."""
    return data_contact_reference(load_motion_set(paths.find(paths.DEFAULT_DATA)),
                                  load_split(paths.find(paths.DEFAULT_SPLIT)))


def contact_threshold_m() -> float:
    """Return the data's partner capsule-depth p95 (m), the threshold of the deep shares."""
    return float(shipped_contact_reference()['partner_capsule_depth_p95_m'])


def quality_at(n: int, clips: int, seeds: int, generation: str, steps,
               spacing: Optional[str] = None, model: Optional[Path] = None,
               deep_threshold_m: Optional[float] = None, policy: str = 'random',
               scene_cfg: Optional[SceneConfig] = None) -> Dict[str, Optional[float]]:
    """
    Return the mean (and std) over seeds of the QUALITY_KEYS of an n-character scene.

    ``model``: a model stem (None: the shipped one); ``deep_threshold_m``: the deep shares'
    threshold (None: :func:`contact_threshold_m`); ``scene_cfg``: the scene settings (None:
    the defaults; its generation is replaced by ``generation``). A key no seed has a value
    for is None.
    """
    deep_m = contact_threshold_m() if deep_threshold_m is None else deep_threshold_m
    vals: Dict[str, List[float]] = {k: [] for k in QUALITY_KEYS}
    for seed in range(seeds):
        scene = build_scene(model, steps=steps, generation=generation, seed=seed,
                            spacing=spacing, scene_cfg=scene_cfg)
        run_scene(scene, n, clips, make_policy(policy, seed))
        m = scene_metrics(scene.to_sequence(), deep_threshold_m=deep_m)
        for k in vals:
            if m.get(k) is not None:
                vals[k].append(float(m[k]))
    out: Dict[str, Optional[float]] = {k: float(np.mean(v)) if v else None
                                       for k, v in vals.items()}
    out.update({f'{k}_std': float(np.std(v)) if v else None for k, v in vals.items()})
    return out
