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


"""``docs/model.md`` and ``docs/interaction.md``: measured, written by ``mcis docs``."""

import json
from pathlib import Path
import shutil
import time
from typing import Optional

from mcis_ros.bench import STEPS_TABLE
from mcis_ros.bench.markdown import display_path, md_table, preserved_section
from mcis_ros.bench.timing import (
    load_model, machine, model_timing, train_timing)
from mcis_ros.core import paths
from mcis_ros.core.config import GuidanceConfig, SceneConfig, to_dict
from mcis_ros.core.evaluation import model_report, scene_metrics
from mcis_ros.core.interaction.factory import build_scene, make_policy, run_scene
from mcis_ros.core.motion.dataset import load_motion_set, load_split
from mcis_ros.core.motion.representation import heading_frame
from mcis_ros.core.motion.sequence import MotionSequence
from mcis_ros.viz.render import render, RenderConfig
import numpy as np
import torch

ASSESSMENT = '## Assessment'
COMPARE_ROWS = (4, 8, 50)  # steps/quality rows also run with the quadratic spacing


def side_by_side(generated: np.ndarray, real: np.ndarray, fps: float, spacing_m: float = 3.5):
    """Return a MotionSequence: generated pairs (N, T, 2, 22, 3) in a row, real ones behind."""
    rows = []
    ids = []
    partners = []
    for r, (label, pairs) in enumerate((('gen', generated), ('real', real))):
        for i, pair in enumerate(pairs):
            # Centre each pair on its first-frame pelvis midpoint, then place it on the grid.
            centre = pair[0, :, 0].mean(0) * np.array([1.0, 0.0, 1.0])
            frame = heading_frame(centre, np.array(0.0))
            for p in range(2):
                local = frame.to_canonical(pair[:, p].reshape(-1, 3)).reshape(pair[:, p].shape)
                local = local + np.array([i * spacing_m, 0.0, -r * spacing_m])
                rows.append(local)
                ids.append(f'{label}{i}_{"ab"[p]}')
            n = len(rows)
            partners += [n - 1, n - 2]
    return MotionSequence(np.stack(rows), fps, ids, partners=np.array([partners]),
                          meta={'name': 'front row: generated pairs; back row: real test pairs'})


def write_model_doc(out: Path = Path('docs/model.md'), run: Path = Path('runs/model_v1'),
                    model: Optional[Path] = None, threads: int = 2) -> None:
    """
    Measure the model ``model`` (default: shipped) and write ``out`` (docs/model.md).

    Speed, the steps/quality table, model vs. held-out data and a GIF of generated pairs next
    to real ones; the loss curve of the training run folder ``run`` where it has one.
    """
    torch.set_num_threads(threads)
    bundle, stem = load_model(model)
    data = load_motion_set(paths.find(paths.DEFAULT_DATA))
    split = load_split(paths.find(paths.DEFAULT_SPLIT))
    img = out.parent / 'img'
    img.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    default_steps = bundle.diffusion_cfg.sample_steps
    speed = model_timing(bundle, None, 20, 3)
    train_speed = train_timing(200, threads)
    table = []
    # Every step count with the model's spacing, and the quadratic spacing (the live graph's)
    # at a few for comparison (same model, same seed).
    rows = [(s, None) for s in STEPS_TABLE] + [
        (s, 'quadratic') for s in COMPARE_ROWS
        if bundle.diffusion_cfg.sample_spacing != 'quadratic']
    for steps, spacing in rows:
        row = model_timing(bundle, steps, 10, 2, spacing)
        rep, _ = model_report(bundle, data, split, pairs=16, seconds=10.0, steps=steps,
                              spacing=spacing)
        for key in ('frechet_distance', 'foot_skate', 'transition_smoothness',
                    'penetration_rate', 'partner_distance_mean_m', 'partner_distance_p5_m',
                    'partner_deep_share', 'bone_length_cv'):
            row[key] = rep[key]['model']
        table.append(row)
    report, model_pos = model_report(bundle, data, split, pairs=16, seconds=10.0)
    # GIF: 4 generated 10 s pairs next to 4 real test windows.
    test = data.subset(split['test'])
    frames = model_pos.shape[1]
    real = []
    for take in test.takes:
        for s in np.linspace(0, take.num_frames - frames, 2).astype(int):
            real.append(np.swapaxes(take.positions[:, s:s + frames], 0, 1))
    seq = side_by_side(model_pos[:4], np.stack(real[:4]), bundle.clip_cfg.fps)
    cfg = RenderConfig(render_fps=10.0, colour='by_group', trail_s=0.0, width_px=800,
                       height_px=480)
    render(seq, img / 'model_pairs.gif', cfg)
    curve = ''
    train_info = bundle.train_info
    if (run / 'loss.png').is_file():
        shutil.copyfile(run / 'loss.png', img / 'model_loss.png')
        curve = '![loss curves](img/model_loss.png)\n'
    mcfg = to_dict(bundle.model_cfg)
    size_mb = Path(str(stem) + '.safetensors').stat().st_size / 1e6
    quality_rows = [{'metric': k, 'model': v['model'], 'data': v['data']}
                    for k, v in report.items() if k != 'meta']
    md = f"""# The two-person diffusion model

Measured by `mcis docs model` (this file is written by it) on {machine().get('cpu', '?')},
{machine()['cpus']} cores, torch {machine()['torch']}, {time.strftime('%Y-%m-%d')};
model `{display_path(stem)}` ({bundle.model.num_parameters():,} parameters,
{size_mb:.1f} MB safetensors), data `{bundle.data_version}`. Timings on a shared 2-core
machine are noisy: read ratios.

## Architecture (InterGen's design, small)

Per-person input and output projections of the 262-d features, shared by both persons (swap
symmetry); {mcfg['num_layers']} blocks of self-attention, attention to the partner and a
feed-forward layer, every sub-layer on an adaptive LayerNorm driven by the diffusion-timestep
embedding; both persons are updated from the previous layer's features; the network predicts
x0. Width {mcfg['latent_dim']}, {mcfg['num_heads']} heads, feed-forward {mcfg['ff_dim']},
dropout {mcfg['dropout']} (attention {mcfg['attn_dropout']}), `add_zero_attn` as InterGen.
Addition: a learned embedding marks observed (inpainted prefix) frames, which enter clean.
Cosine schedule, {bundle.diffusion_cfg.train_steps} steps, DDIM with
{bundle.diffusion_cfg.sample_spacing} timestep spacing, {default_steps} steps by default. The
live graph samples with the quadratic spacing (the DDIM paper's t_i = 999 (i/n)^2, for 4 steps
999, 562, 250, 62: the last prediction sees a nearly clean input), which keeps clips at 4-8
steps as smooth as the full-step reference; the rows marked quadratic below show its price
on the raw model.

Clip protocol: each clip generates w = {bundle.clip_cfg.clip_frames} new frames (1 s) after an
inpainted prefix of k = {bundle.clip_cfg.prefix_frames} frames of each person's own motion;
the model window is k + w = {bundle.clip_cfg.window} frames. k = 10 covers the seed's
ten-frame smoothness term (velocity and acceleration across the boundary are observed); w = 30
is short enough for a re-grouping decision every second and long enough that the model's
cost (one window per pair per clip) stays far below real time.

## Training

{train_info.get('iterations')} iterations of batch {train_info.get('train_config', {}).get(
        'batch_size')} on random windows of the training takes (mirroring and person-order
swap), AdamW, EMA of the weights (shipped), seed {train_info.get('seed')}:
{train_info.get('train_seconds', 0) / 60:.0f} min of training wall time on this machine
(while other jobs shared its two cores). Undisturbed, measured here by `mcis bench train
--iterations 200` (median of 200 iterations, {train_speed['threads']} threads):
{train_speed['seconds_per_iteration'] * 1000:.0f} ms per iteration, so the default
{train_speed['default_iterations']:,} iterations take {train_speed['projected_minutes']:.0f} min
plus checkpoints and validation. Command: `mcis train model --out runs/model_v1 --ship`.

{curve}
Losses as InterGen (weights: {json.dumps(train_info.get('loss_config', {}))}); changes: frames
of the observed prefix are excluded from the simple loss and the geometric terms use the
composite clip (observed frames from data), so the velocity term also sees the boundary.

## Speed: one pair, one clip (`mcis bench model --json`)

```json
{json.dumps(speed, indent=1)}
```

## Steps / quality trade-off (`mcis bench model --table`)

Quality columns: `mcis eval model` with 16 pairs x 10 s at that step count (data side in the
next table).

{md_table(table, ['steps', 'spacing', 'ms_per_pair_clip', 'realtime_factor_pair',
                   'frechet_distance', 'foot_skate', 'transition_smoothness', 'penetration_rate',
                   'partner_distance_mean_m', 'partner_distance_p5_m', 'partner_deep_share',
                   'bone_length_cv'])}

## Model vs. held-out data (`mcis eval model --json`, {default_steps} steps)

{md_table(quality_rows, ['metric', 'model', 'data'])}

Test takes: {', '.join(report['meta']['test_takes'])}; {report['meta']['pairs']} generated
pairs of {report['meta']['seconds']:g} s; Fréchet distance on {len(
        report['meta']['frechet']['features'])} kinematic features of 2 s windows (data side:
train windows vs test windows).

## Generated pairs next to real ones

![4 generated 10 s pairs (front) and 4 real test windows (back)](img/model_pairs.gif)

Front row: 4 generated 10-second pairs (chained clips, seed 0); back row: 4 windows of the
held-out test takes. Partners share a colour.

(Measured in {time.time() - t_start:.0f} s.)
"""
    out.write_text(md + preserved_section(out, ASSESSMENT))
    print(f'wrote {out}, {img}/model_pairs.gif')


def _mean_std(values) -> str:
    v = np.asarray([x for x in values if x is not None], dtype=np.float64)
    if not v.size:
        return 'n/a'
    return f'{v.mean():.4g} ± {v.std():.2g}'


def run_modes(modes, sizes, seeds, clips, threads=2):
    """Return {(mode, n): [metrics per seed]} of named scene modes (write_interaction_doc)."""
    out = {}
    for name, (mode, policy, generation) in modes.items():
        for n in sizes:
            rows = []
            for seed in range(seeds):
                scene = build_scene(generation=generation, mode=mode, seed=seed,
                                    threads=threads)
                wall = run_scene(scene, n, clips, make_policy(policy, seed))
                m = scene_metrics(scene.to_sequence())
                m['seconds_per_clip'] = wall / (clips + 1)
                rows.append(m)
            out[(name, n)] = rows
            print(name, n, _mean_std([r['ts'] for r in rows]),
                  _mean_std([r['hd'] for r in rows]), flush=True)
    return out


def write_interaction_doc(out: Path = Path('docs/interaction.md'), seeds: int = 5,
                          clips: int = 10, threads: int = 2) -> None:
    """Generate scenes in every mode over ``seeds`` seeds and write ``out`` (interaction.md)."""
    torch.set_num_threads(threads)
    t_start = time.time()
    modes = {'intergen (no space, no re-grouping)': ('intergen', 'keep', None),
             'space + random re-grouping (InterGen-dagger)': ('space', 'random', None),
             'space + keep groups': ('space', 'keep', None)}
    res = run_modes(modes, (8, 32), seeds, clips, threads)
    gen_modes = {'batched': ('space', 'random', 'batched'),
                 'sequential (Algorithm 1 order)': ('space', 'random', 'sequential')}
    gen = run_modes(gen_modes, (8, 32), seeds, clips, threads)

    def table(results, names):
        rows = ['| mode | N | TS (m/frame^3) | TS at re-groupings | HD (m^2) | penetration '
                '| foot skate (m/s) | s per clip |', '|---|---|---|---|---|---|---|---|']
        for name in names:
            for n in (8, 32):
                r = results[(name, n)]
                rows.append(f'| {name} | {n} | ' + ' | '.join(_mean_std([x[k] for x in r])
                            for k in ('ts', 'ts_regroup', 'hd', 'penetration_rate',
                                      'foot_skate', 'seconds_per_clip')) + ' |')
        return '\n'.join(rows)

    img = out.parent / 'img'
    img.mkdir(parents=True, exist_ok=True)
    scene = build_scene(seed=0, threads=threads)
    run_scene(scene, 8, 14, make_policy('random', 0))
    seq = scene.to_sequence({'name': '8 characters, random re-grouping, seed 0'})
    render(seq, img / 'interaction_8.gif',
           RenderConfig(render_fps=10.0, colour='by_group', partner_lines=True, trail_s=1.0,
                        virtual='hide'))
    g = to_dict(GuidanceConfig())
    sc = to_dict(SceneConfig())
    m = machine()
    md = f"""# The coordinatable interaction space

Written by `mcis docs interaction --seeds {seeds} --clips {clips}` on {m.get('cpu')},
{m['cpus']} cores, {time.strftime('%Y-%m-%d')} (shipped model, default sampler steps). Each run:
`mcis generate --characters N --clips {clips} --policy P --mode M --seed S`, then
`mcis eval scene` (definitions: `mcis eval scene --help`); mean ± std over seeds
0..{seeds - 1}.

## Baselines (the seed's Table 1 rows, at 8 and 32 characters)

{table(res, list(modes))}

- *intergen*: every pair in its own canonical frame (all at the origin), no guidance, no
  re-grouping (the seed's "InterGen" row).
- *space + random*: the interaction space with uniformly random pairings per cluster and clip
  (the seed's "InterGen-dagger" row).
- *space + keep*: the interaction space, partners never change.

## Batched vs. sequential generation

{table(gen, list(gen_modes))}

*sequential* is Algorithm 1 literally: groups one after another, each guided by the groups
already generated in this clip (the first group of a clip has no social term). *batched*
generates all groups in one batch; each group is guided by the other groups' x0 estimates of
the previous denoising step (before the first step: their prefix, held). The default is
`{sc['generation']}`.

## Guidance

Analytic gradients (no autograd), per denoising step on the x0 estimate:
- social term `min(|h - q|^2 - tau, 0)` on horizontal hip distances to the other characters
  within 2 sqrt(tau), tau = {g['tau_m2']} m^2, step {g['social_scale']}, capped at
  {g['max_step_m']} m per step; the per-frame pushes are projected onto one smooth drift per
  person (its mean push, ramped in from the clip boundary), so they cannot shake the body;
- partner floor (an addition): the same push between the two partners when their pelvises
  come closer than {g['partner_min_m']} m;
- body collision (an addition): the gradient of the partners' bone-capsule overlap beyond
  {g['collision_tolerance_m']} m (the capsules of `mcis eval`) moves their joints apart, and
  each person's overlap with other characters near it moves its whole body on one smooth
  drift; step {g['collision_scale']}, on the denoising steps from {g['collision_start']} of
  the run on, computed on one generated frame in {g['collision_stride']} and interpolated
  between them (`mcis_ros/core/interaction/collision.py`);
- acceleration term over {g['smooth_window']} frames around the boundary, step
  {g['smooth_scale']}, {g['smooth_iterations']} iterations (explicit steps on the
  4th-difference operator are stable below 1/16);
- boundary continuity (an addition): the first generated frame is moved onto the prefix's
  constant-velocity extrapolation, fading out over {g['continuity_frames']} frames.
See `mcis_ros/core/interaction/guidance.py`.

## Clustering and virtual characters

Greedy rule (`mcis_ros/core/interaction/clustering.py`): units are the current groups at the
mean pelvis of their two members; repeatedly the two closest unclustered groups form a
cluster; the previous clusters are kept unless the greedy candidate saves more than
{sc['cluster_hysteresis_m']} m of summed within-cluster distance per changed cluster; ids follow
the largest member overlap. Virtual characters (`balance.py`): real characters with virtual
partners are paired with each other within {sc['max_pair_distance_m']} m; surplus all-virtual
groups are dropped, a missing one is generated {sc['spawn_distance_m']} m beyond the loneliest
group. A leaving character continues as a virtual one (its partner's motion stays
continuous); a joining character without a pose takes over a virtual character.

## Eight characters with partner changes

![8 characters, random re-grouping](img/interaction_8.gif)

Partners share a colour; the thin line joins partners. (Measured in
{time.time() - t_start:.0f} s.)
"""
    out.write_text(md + preserved_section(out, ASSESSMENT))
    print(f'wrote {out}, {img}/interaction_8.gif')
