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


"""``docs/results.md``: the seed's evaluation (Tables 1-2, HD density) on our model."""

import csv
import json
from pathlib import Path
import shutil
import time
from typing import Dict, List, Optional

from mcis_ros.bench.markdown import preserved_section
from mcis_ros.bench.timing import machine, shipped_contact_reference
from mcis_ros.core.errors import UserError
from mcis_ros.core.evaluation import scene_metrics
from mcis_ros.core.interaction.factory import (
    build_scene, FactoryError, make_policy, run_scene)
from mcis_ros.core.interaction.scene import SceneError
from mcis_ros.core.metrics import pairwise_hip_distances
from mcis_ros.core.metrics.density import density_modes, MAX_DIP_RATIO, MIN_PEAK_HEIGHT
from mcis_ros.viz.render import render, RenderConfig
import numpy as np
import torch


class PaperError(UserError):
    """A planner training run folder without the files the report needs."""


def _paper_row(name: str, runs: List[Dict[str, object]], seeds: List[int],
               note: str = '') -> Dict[str, object]:
    def ms(key):
        v = np.array([r[key] for r in runs if r.get(key) is not None], dtype=np.float64)
        return (float(v.mean()), float(v.std())) if v.size else (None, None)
    row = {'row': name, 'seeds': seeds, 'note': note}
    for key, out in (('ts', 'ts'), ('hd', 'hd'), ('penetration_rate', 'penetration_rate'),
                     ('ts_regroup', 'ts_regroup'), ('foot_skate', 'foot_skate'),
                     ('regroup_rate', 'regroup_rate'),
                     ('partner_capsule_depth_p95_m', 'partner_capsule_depth_p95_m'),
                     ('partner_deep_share', 'partner_deep_share'),
                     ('partner_distance_mean_m', 'partner_distance_mean_m'),
                     ('nonpartner_contact_share', 'nonpartner_contact_share')):
        mean, std = ms(key)
        row[out] = mean
        row[f'{out}_std'] = std
    row['regroupings_per_run'] = float(np.mean([r['regroupings'] for r in runs]))
    return row


def run_paper(out: Path = Path('docs/results.md'), seeds: int = 5, clips: int = 20,
              large: int = 32, planner: Optional[Path] = None,
              planner_run: Optional[Path] = None, threads: int = 2) -> List[Dict[str, object]]:
    """
    Reproduce the seed's Tables 1-2 and HD density; write ``out`` and return its rows.

    ``planner``: the planner stem (default: shipped); ``planner_run``: its training run folder
    (``mcis train planner --out``), whose learning curve and held-out returns are reported.
    """
    torch.set_num_threads(threads)
    t_start = time.time()
    training = planner_training(planner_run) if planner_run else None
    reference = shipped_contact_reference()
    deep_m = reference['partner_capsule_depth_p95_m']
    seed_list = list(range(seeds))
    methods = {'intergen': ('intergen', 'keep'), 'intergen_dagger': ('space', 'random'),
               'ours': ('space', 'learned')}
    rows, densities = [], {}
    for name, (mode, policy) in methods.items():
        runs, hd_vals = [], []
        for seed in seed_list:
            scene = build_scene(mode=mode, seed=seed, threads=threads)
            run_scene(scene, 4, clips, make_policy(policy, seed, planner))
            seq = scene.to_sequence()
            runs.append(scene_metrics(seq, deep_m))
            real = ~seq.virtual
            d2, _ = pairwise_hip_distances(seq.positions[real])
            hd_vals.append(np.asarray(d2).ravel())
        densities[name] = np.concatenate(hd_vals)
        rows.append(_paper_row(name, runs, seed_list, f'4 characters, {clips} clips'))
        rows[-1]['hd_density'] = density_modes(densities[name], lower=0.0)
        print(json.dumps(rows[-1]), flush=True)

    # Table 2: adding characters while running (4 -> 12, one per clip, learned planner).
    runs = []
    for seed in seed_list:
        scene = build_scene(seed=seed, threads=threads)
        plan = make_policy('learned', seed, planner)
        try:
            scene.reset(4)
            for clip in range(clips):
                if len(scene.real_ids) < 12:
                    scene.add_character()
                scene.step(plan(scene))
        except SceneError as exc:
            raise FactoryError(str(exc)) from exc
        runs.append(scene_metrics(scene.to_sequence(), deep_m))
    rows.append(_paper_row('adding_characters', runs, seed_list,
                           f'start with 4, one more per clip up to 12, {clips} clips'))
    print(json.dumps(rows[-1]), flush=True)
    runs = []
    for seed in seed_list:
        scene = build_scene(seed=seed, threads=threads)
        run_scene(scene, large, clips, make_policy('learned', seed, planner))
        runs.append(scene_metrics(scene.to_sequence(), deep_m))
    rows.append(_paper_row('large_scene', runs, seed_list,
                           f'{large} characters at once, planner per cluster'))
    print(json.dumps(rows[-1]), flush=True)
    rows.append({'row': 'other_motion_type', 'seeds': [], 'ts': None, 'hd': None,
                 'penetration_rate': None,
                 'note': 'not run: no open two-person data of another motion type is available '
                         'here (CMU pairs 18-23 are not in ../shared; InterHuman is CC BY-NC-SA '
                         'and not shipped). `mcis data import-interhuman --captions` + '
                         '`mcis train model` would give such a model.'})

    img = out.parent / 'img'
    img.mkdir(parents=True, exist_ok=True)
    _plot_density(densities, img / 'results_hd_density.png')
    for n, render_clips in ((4, 16), (16, 16)):
        scene = build_scene(seed=0, threads=threads)
        run_scene(scene, n, render_clips, make_policy('learned', 0, planner))
        render(scene.to_sequence({'name': f'{n} characters, learned planner, seed 0'}),
               img / f'results_{n}.gif',
               RenderConfig(render_fps=10.0, colour='by_group', partner_lines=True,
                            trail_s=1.0, virtual='hide'))
    if training:
        shutil.copyfile(planner_run / 'learning.png', img / 'planner_learning.png')
    _write_results(out, seeds, clips, large, planner_run, rows, machine(),
                   time.time() - t_start, training, reference)
    return rows


def planner_training(run: Path) -> Dict[str, float]:
    """Return first/final held-out returns of a planner run (its eval.csv); checks files."""
    for name in ('eval.csv', 'learning.png'):
        if not (run / name).is_file():
            raise PaperError(f'--planner-run {run}: no {name} '
                             '(a mcis train planner --out folder?)')
    with open(run / 'eval.csv', newline='') as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise PaperError(f'--planner-run {run}: eval.csv has no rows')
    try:
        first, last = rows[0], rows[-1]
        return {'first_return': float(first['return_mean']),
                'final_return': float(last['return_mean']),
                'final_r_smooth': float(last['r_smooth']), 'final_r_div': float(last['r_div']),
                'random_return': float(last['random_return_mean']),
                'timesteps': int(float(last['timesteps'])), 'seconds': float(last['seconds'])}
    except (KeyError, ValueError) as exc:
        raise PaperError(f'--planner-run {run}: eval.csv: bad column or value ({exc})') from exc


def _plot_density(densities: Dict[str, np.ndarray], out: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    hi = max(float(np.percentile(v, 99)) for v in densities.values())
    bins = np.linspace(0.0, hi, 80)
    for name, values in densities.items():
        hist, edges = np.histogram(values, bins=bins, density=True)
        centres = (edges[1:] + edges[:-1]) / 2
        kernel = np.exp(-0.5 * np.linspace(-2, 2, 9) ** 2)
        ax.plot(centres, np.convolve(hist, kernel / kernel.sum(), mode='same'), label=name)
    ax.set_xlabel('squared hip distance between two characters (m^2)')
    ax.set_ylabel('density')
    ax.set_title('HD density, 4 characters (all pairs, all frames, all seeds)')
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def _fmt(row, key):
    v, s = row.get(key), row.get(f'{key}_std')
    if v is None:
        return 'n/a'
    return f'{v:.4g} ± {s:.2g}' if s is not None else f'{v:.4g}'


def _write_results(out: Path, seeds: int, clips: int, large: int,
                   planner_run: Optional[Path], rows, m, seconds, training=None,
                   reference=None) -> None:
    t1 = ['| method | TS (m/frame^3) ↓ | HD (m^2) | penetration rate | TS at re-groupings | '
          're-grouping rate |', '|---|---|---|---|---|---|']
    for r in rows[:3]:
        t1.append(f"| {r['row']} | {_fmt(r, 'ts')} | {_fmt(r, 'hd')} | "
                  f"{_fmt(r, 'penetration_rate')} | {_fmt(r, 'ts_regroup')} | "
                  f"{_fmt(r, 'regroup_rate')} |")
    t2 = ['| application | TS (m/frame^3) | HD (m^2) | penetration rate | setting |',
          '|---|---|---|---|---|']
    for r in rows[3:]:
        t2.append(f"| {r['row']} | {_fmt(r, 'ts')} | {_fmt(r, 'hd')} | "
                  f"{_fmt(r, 'penetration_rate')} | {r['note']} |")
    contact = ['| row | partner depth p95 (m) | partner deep share | partner distance (m) | '
               'non-partner contact share |', '|---|---|---|---|---|']
    for r in rows:
        if r.get('seeds'):
            contact.append(f"| {r['row']} | {_fmt(r, 'partner_capsule_depth_p95_m')} | "
                           f"{_fmt(r, 'partner_deep_share')} | "
                           f"{_fmt(r, 'partner_distance_mean_m')} | "
                           f"{_fmt(r, 'nonpartner_contact_share')} |")
    if reference:
        contact.append(f"| held-out data ({', '.join(reference['takes'])}) | "
                       f"{reference['partner_capsule_depth_p95_m']:.4g} | "
                       f"{reference['partner_deep_share']:.4g} | "
                       f"{reference['partner_distance_mean_m']:.4g} | (no non-partners) |")
    t1_s, t2_s, contact_s = '\n'.join(t1), '\n'.join(t2), '\n'.join(contact)
    modes = ['| method | peaks: HD (m^2) at density | modes | dip (m^2) | dip / lower peak | '
             'bimodal | bandwidth (m^2) |', '|---|---|---|---|---|---|---|']
    for r in rows[:3]:
        d = r.get('hd_density')
        if not d:
            continue
        peaks = ', '.join(f"{p['x']:.2f} at {p['density']:.2f}" for p in d['peaks'])
        dip = 'n/a' if d['dip_x'] is None else f"{d['dip_x']:.2f}"
        ratio = 'n/a' if d['dip_ratio'] is None else f"{d['dip_ratio']:.2f}"
        modes.append(f"| {r['row']} | {peaks} | {d['modes']} | {dip} | {ratio} | "
                     f"{'yes' if d['bimodal'] else 'no'} | {d['bandwidth']:.3f} |")
    modes_s = '\n'.join(modes)
    if training:
        planner_s = (
            f'From `{planner_run}/eval.csv` (`mcis train planner`): PPO over '
            f"{training['timesteps']} clips in {training['seconds'] / 60:.0f} min (the run's own "
            'clock; the run folder does not record the GFLOP/s of its host then). Held-out '
            'return per 12-clip episode (deterministic policy, 4 held-out seeds): '
            f"{training['first_return']:.2f} untrained, {training['final_return']:.2f} "
            f"trained (r_smooth {training['final_r_smooth']:.2f} + r_div "
            f"{training['final_r_div']:.2f}); a uniformly random choice gets "
            f"{training['random_return']:.2f}.\n\n"
            '![planner learning curve](img/planner_learning.png)\n')
    else:
        planner_s = '(not reported: run with `--planner-run` to include the learning curve)\n'
    gflops, minutes = m.get('matmul_gflop_per_s_2threads'), seconds / 60
    speed = (f' (2-thread fp32 1024 x 1024 matmul {gflops:.0f} GFLOP/s at its end)'
             if gflops else '')
    md = f"""# The seed's evaluation, reproduced on our model

Written by `mcis eval paper --seeds {seeds} --clips {clips} --large {large}`
on {m.get('cpu')}, {m['cpus']} cores, {time.strftime('%Y-%m-%d')}, in {minutes:.0f} min{speed};
shipped diffusion model and planner, seeds {', '.join(map(str, range(seeds)))}. Each run
is `mcis generate` + `mcis eval scene` (definitions: `mcis eval scene --help`): TS is the
peak jerk around each clip boundary (per-frame units), HD the seed's squared hip distance,
penetration the fraction of (frame, pair in different groups) with pelvises < 0.3 m.

## Table 1 (4 characters, {clips} clips, mean ± std over seeds)

{t1_s}

## Table 2: extended applications

{t2_s}

## Body contact (capsules per bone, `mcis eval scene --help`)

Deep share: (frame, partner pair) entries deeper than the held-out data's 95th percentile of
partner capsule depth; non-partner contact share: (frame, pair of different groups) entries
whose capsules overlap at all.

{contact_s}

## The planner's training

{planner_s}
## HD density

![HD density](img/results_hd_density.png)

The same in numbers (`mcis_ros.core.metrics.density`): a Gaussian KDE of every (frame, pair)
squared hip distance of the rows above (Silverman's bandwidth, reflected at 0), its peaks of
at least {MIN_PEAK_HEIGHT:g} of the highest, and the deepest dip between two of them (the
lowest density between two peaks over the lower of the two, smallest over the pairs);
bimodal: two peaks with a dip ratio of at most {MAX_DIP_RATIO:g}.
The seed's figure: two modes for ours, one for InterGen-dagger and InterGen, InterGen's at a
much smaller distance.

{modes_s}

## Renders

![4 characters](img/results_4.gif) ![16 characters](img/results_16.gif)

Partners share a colour and are joined by a thin line; colours change when the planner
re-groups a cluster.
"""
    out.write_text(md + preserved_section(out, '## Discussion'))
