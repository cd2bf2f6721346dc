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
``mcis eval frontier``: transition smoothness against the partner-change rate.

The seed's claim is that the learned planner picks smoother transitions than random
re-grouping. TS depends on how often characters change partners as well as on how smoothly
they do it, so one (policy, TS) point mixes the two. This report places every policy on the
(regroup_rate, TS) plane instead: ``keep``, ``random`` at fixed re-grouping probabilities,
and learned planners trained with different smoothness weights (``mcis train planner
--smooth-weight L``), and compares each planner with random re-grouping *at the planner's own
measured rate* (a matched point: the same held-out seeds, so the comparison is paired). Per
policy it also splits TS into the boundaries where characters changed partner and those where
they kept one (does a planner pick smoother re-groupings, or just fewer of them?).

Two guidance settings: ``continuity`` (the package's default guidance, with the boundary
continuity term that is not in the seed) and ``seed`` (the seed's guidance: social distance
and acceleration smoothing, ``continuity_frames`` 0). Scenes have four real characters (one
cluster); seeds start at :data:`SEED_BASE`, which no planner training uses (training
episodes use ``seed * 100003 + k``, its held-out returns ``1_000_000 + k``).
"""

import dataclasses
import json
import os
from pathlib import Path
import time
from typing import Dict, List, Optional, Sequence, Union

from mcis_ros.bench.markdown import replace_section
from mcis_ros.bench.timing import machine
from mcis_ros.core.config import GuidanceConfig, SceneConfig
from mcis_ros.core.evaluation import scene_metrics
from mcis_ros.core.interaction.factory import build_scene, make_policy, run_scene
from mcis_ros.core.planner.policy import load_learned
import numpy as np
import torch

SEED_BASE = 3_000_000
RANDOM_RATES = (0.0, 0.25, 0.5, 0.67, 1.0)
MATCH_TOLERANCE = 0.05      # |rate difference| at which two points count as matched
TARGET_RATE = (0.2, 0.6)    # the default planner's partner-change rate (issue 17)
TARGET_TS_RATIO = 0.8       # ... and its TS at most this times random's at that rate
HEADING = '## Smoothness against partner-change rate'
KEYS = ('ts', 'ts_regroup', 'ts_keep', 'regroup_rate', 'hd', 'partner_distance_mean_m')


def setting_config(setting: str) -> SceneConfig:
    """Return the scene config of a guidance setting ('continuity' or 'seed')."""
    if setting == 'continuity':
        return SceneConfig()
    if setting == 'seed':
        return dataclasses.replace(
            SceneConfig(), guidance=dataclasses.replace(GuidanceConfig(), continuity_frames=0))
    raise ValueError(f"unknown guidance setting {setting!r} (use 'continuity' or 'seed')")


def summarise(runs: Sequence[Dict[str, object]]) -> Dict[str, object]:
    """Return mean and std over seeds of each key of KEYS (None where no run has it)."""
    out: Dict[str, object] = {}
    for key in KEYS:
        v = np.array([r[key] for r in runs if r.get(key) is not None], dtype=np.float64)
        out[key] = float(v.mean()) if v.size else None
        out[f'{key}_std'] = float(v.std()) if v.size else None
    return out


def run_point(policy: str, seeds: Sequence[int], clips: int, setting: str,
              planner: Optional[str] = None,
              regroup_rate: Union[None, float, Sequence[float]] = None,
              threads: int = 0) -> Dict[str, object]:
    """
    Run one policy on every seed; return its per-seed metrics and their summary.

    ``regroup_rate`` (random only): one probability for every seed, or one per seed.
    """
    per_seed = (list(regroup_rate) if isinstance(regroup_rate, (list, tuple))
                else [regroup_rate] * len(seeds))
    if len(per_seed) != len(seeds):
        raise ValueError(f'{len(per_seed)} regroup rates for {len(seeds)} seeds')
    runs = []
    for seed, rate in zip(seeds, per_seed):
        scene = build_scene(seed=seed, threads=threads, scene_cfg=setting_config(setting))
        run_scene(scene, 4, clips, make_policy(policy, seed, planner, rate))
        m = scene_metrics(scene.to_sequence())
        runs.append({k: m[k] for k in KEYS})
    point = {'policy': policy, 'setting': setting, 'regroup_probability': regroup_rate,
             'planner': planner, 'per_seed': runs}
    point.update(summarise(runs))
    return point


def compare(learned: Dict[str, object], matched: Dict[str, object]) -> Dict[str, object]:
    """Return the paired comparison of a planner point with random at its rate."""
    ts_l = np.array([r['ts'] for r in learned['per_seed']], dtype=np.float64)
    ts_r = np.array([r['ts'] for r in matched['per_seed']], dtype=np.float64)
    diff = ts_l - ts_r
    ratio = float(ts_l.mean() / ts_r.mean())
    rate_gap = abs(learned['regroup_rate'] - matched['regroup_rate'])
    seed_gaps = [abs(a['regroup_rate'] - b['regroup_rate'])
                 for a, b in zip(learned['per_seed'], matched['per_seed'])]
    return {'rate_learned': learned['regroup_rate'], 'rate_random': matched['regroup_rate'],
            'rate_gap': rate_gap, 'rate_gap_seed_max': float(max(seed_gaps)),
            'matched': rate_gap <= MATCH_TOLERANCE,
            'ts_learned': float(ts_l.mean()), 'ts_learned_std': float(ts_l.std()),
            'ts_random': float(ts_r.mean()), 'ts_random_std': float(ts_r.std()),
            'ts_ratio': ratio, 'paired_diff_mean': float(diff.mean()),
            'paired_diff_std': float(diff.std()),
            'seeds_learned_smoother': int((diff < 0).sum()), 'seeds': int(diff.size)}


def run_frontier(planners: Dict[str, str], seeds: int = 5, clips: int = 20,
                 rates: Sequence[float] = RANDOM_RATES,
                 settings: Sequence[str] = ('continuity', 'seed'), threads: int = 2,
                 default: Optional[str] = None, log=print) -> Dict[str, object]:
    """
    Measure the frontier; return the record (points, comparisons, machine, seconds).

    ``planners``: label -> planner (a shipped name or a stem); ``default``: the label of the
    shipped default planner, whose target (rate in TARGET_RATE, TS ratio at most
    TARGET_TS_RATIO in every setting) the record reports.
    """
    torch.set_num_threads(threads)
    t0 = time.time()
    seed_list = [SEED_BASE + s for s in range(seeds)]
    weights = {label: load_learned(p).cfg.smooth_weight for label, p in planners.items()}
    points: List[Dict[str, object]] = []
    comparisons: List[Dict[str, object]] = []
    for setting in settings:
        def point(policy, label, **kw):
            p = run_point(policy, seed_list, clips, setting, threads=threads, **kw)
            p['label'] = label
            points.append(p)
            log(f"[{setting}] {label}: rate {p['regroup_rate']:.3f} ts {p['ts']:.4f} "
                f'({time.time() - t0:.0f} s)')
            return p
        point('keep', 'keep')
        for r in rates:
            point('random', f'random R={r:g}', regroup_rate=float(r))
        for label, stem in planners.items():
            p = point('learned', label, planner=str(stem))
            p['smooth_weight'] = weights[label]
            # matched seed by seed: random at each seed's own rate of the planner (one rate
            # for all seeds would let a planner whose rate differs between seeds look smoother
            # only because TS is concave in the rate)
            seed_rates = [float(np.clip(round(r['regroup_rate'], 3), 0.0, 1.0))
                          for r in p['per_seed']]
            m = point('random', f"random at {label}'s rate per seed", regroup_rate=seed_rates)
            m['matched_to'] = label
            c = compare(p, m)
            c.update(setting=setting, planner=label, smooth_weight=weights[label])
            comparisons.append(c)
    record = {'seeds': seed_list, 'clips': clips, 'characters': 4, 'planners': planners,
              'smooth_weights': weights, 'points': points, 'comparisons': comparisons,
              'machine': machine(), 'seconds': round(time.time() - t0, 1)}
    if default is not None:
        record['default_target'] = default_target(comparisons, default)
    return record


def default_target(comparisons: Sequence[Dict[str, object]], label: str) -> Dict[str, object]:
    """Return whether the planner ``label`` meets issue 17's target in every setting."""
    rows = [c for c in comparisons if c['planner'] == label]
    ok_rate = all(TARGET_RATE[0] <= c['rate_learned'] <= TARGET_RATE[1] for c in rows)
    ok_ts = all(c['matched'] and c['ts_ratio'] <= TARGET_TS_RATIO for c in rows)
    return {'planner': label, 'rate_range': list(TARGET_RATE), 'ts_ratio_max': TARGET_TS_RATIO,
            'rate_met': bool(rows) and ok_rate, 'ts_met': bool(rows) and ok_ts,
            'per_setting': {c['setting']: {'rate': c['rate_learned'], 'ts_ratio': c['ts_ratio'],
                                           'matched': c['matched']} for c in rows}}


def plot_frontier(record: Dict[str, object], out: Path) -> None:
    """Draw TS against regroup_rate per setting (random curve, keep, planners, matches)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    settings = list(dict.fromkeys(p['setting'] for p in record['points']))
    fig, axes = plt.subplots(1, len(settings), figsize=(6 * len(settings), 4.5), sharey=True,
                             squeeze=False)
    for ax, setting in zip(axes[0], settings):
        pts = [p for p in record['points'] if p['setting'] == setting]
        named = set()

        def once(label):  # one legend entry per kind of point
            if label in named:
                return None
            named.add(label)
            return label
        rnd = sorted((p for p in pts if p['policy'] == 'random' and 'matched_to' not in p),
                     key=lambda p: p['regroup_rate'])
        ax.errorbar([p['regroup_rate'] for p in rnd], [p['ts'] for p in rnd],
                    yerr=[p['ts_std'] for p in rnd], fmt='o-', color='grey', capsize=3,
                    label='random at R (0, 0.25, 0.5, 0.67, 1)')
        for p in pts:
            if p['policy'] == 'keep':
                ax.errorbar(p['regroup_rate'], p['ts'], yerr=p['ts_std'], fmt='s',
                            color='black', capsize=3, label='keep')
            elif 'matched_to' in p:
                ax.errorbar(p['regroup_rate'], p['ts'], yerr=p['ts_std'], fmt='o',
                            mfc='none', color='tab:blue', capsize=3,
                            label=once("random at a planner's rate, seed by seed"))
            elif p['policy'] == 'learned':
                ax.errorbar(p['regroup_rate'], p['ts'], yerr=p['ts_std'], fmt='D',
                            color='tab:red', capsize=3,
                            label=once('learned planner (L: smooth weight)'))
                ax.annotate(f"L={p['smooth_weight']:g}", (p['regroup_rate'], p['ts']),
                            textcoords='offset points', xytext=(5, 6), fontsize=8)
        ax.set_xlabel('partner changes per character per clip boundary (regroup_rate)')
        ax.set_title({'continuity': 'guidance with boundary continuity (default)',
                      'seed': "the seed's guidance (continuity off)"}.get(setting, setting))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel('TS, peak jerk at clip boundaries (m/frame^3)')
    fig.suptitle(f"4 characters, {record['clips']} clips, mean ± std over "
                 f"{len(record['seeds'])} held-out seeds")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)


def _ms(p, key, digits='.4f'):
    v, s = p.get(key), p.get(f'{key}_std')
    return 'n/a' if v is None else f'{v:{digits}} ± {s:{digits}}'


def frontier_markdown(record: Dict[str, object], png: str, command: str) -> str:
    """Return the section of docs/results.md (from HEADING; ``png`` relative to it)."""
    m = record['machine']
    lines = [HEADING, '',
             f'Written by `{command}` on {m.get("cpu")}, {m["cpus"]} cores '
             f'(2-thread fp32 1024 x 1024 matmul {m["matmul_gflop_per_s_2threads"]:.0f} '
             f'GFLOP/s at the end of the run), {time.strftime("%Y-%m-%d")}, in '
             f'{record["seconds"] / 60:.0f} min; {len(record["seeds"])} held-out seeds '
             f'({record["seeds"][0]}...), {record["characters"]} characters, '
             f'{record["clips"]} clips, the shipped diffusion model at its default steps. '
             'Settings: `continuity` = the default guidance (with the boundary continuity '
             "term), `seed` = the seed's guidance (continuity_frames 0). Planners: "
             + ', '.join(f'`{k}` (L = {v:g})' for k, v in record['smooth_weights'].items())
             + '. TS at re-groupings / keeps: TS over the boundaries where characters '
             'changed / kept their partner only.', '',
             f'![TS against partner-change rate]({png})', '',
             '| setting | policy | regroup_rate | TS | TS at re-groupings | TS at keeps | '
             'partner distance (m) |', '|---|---|---|---|---|---|---|']
    for p in record['points']:
        lines.append(f"| {p['setting']} | {p['label']} | {_ms(p, 'regroup_rate', '.3f')} | "
                     f"{_ms(p, 'ts')} | {_ms(p, 'ts_regroup')} | {_ms(p, 'ts_keep')} | "
                     f"{_ms(p, 'partner_distance_mean_m', '.3f')} |")
    lines += ['', '### Learned against random at the same rate', '',
              'Random re-grouping run on the same seeds, each at the rate the planner had '
              f'on that seed; matched: mean rates within {MATCH_TOLERANCE} (the largest gap '
              'of one seed in brackets); paired difference: learned - random TS per seed.', '',
              '| setting | planner (L) | rate learned / random | matched | TS learned | '
              'TS random | ratio | paired difference | seeds where learned is smoother |',
              '|---|---|---|---|---|---|---|---|---|']
    for c in record['comparisons']:
        lines.append(
            f"| {c['setting']} | {c['planner']} ({c['smooth_weight']:g}) | "
            f"{c['rate_learned']:.3f} / {c['rate_random']:.3f} | "
            f"{'yes' if c['matched'] else 'no'} ({c['rate_gap_seed_max']:.2f}) | "
            f"{c['ts_learned']:.4f} ± "
            f"{c['ts_learned_std']:.4f} | {c['ts_random']:.4f} ± {c['ts_random_std']:.4f} | "
            f"{c['ts_ratio']:.3f} | {c['paired_diff_mean']:+.4f} ± "
            f"{c['paired_diff_std']:.4f} | {c['seeds_learned_smoother']} of {c['seeds']} |")
    target = record.get('default_target')
    if target:
        lines += ['', f"Target for the shipped default planner (`{target['planner']}`): "
                  f're-grouping rate in [{TARGET_RATE[0]}, {TARGET_RATE[1]}]: '
                  f"{'met' if target['rate_met'] else 'not met'}; TS at most "
                  f"{TARGET_TS_RATIO} x random's at that rate in every setting: "
                  f"{'met' if target['ts_met'] else 'not met'}."]
    return '\n'.join(lines) + '\n'


def write_frontier(record: Dict[str, object], results: Path, png: Path, command: str) -> None:
    """Write the plot and replace (or append) the section of ``results``."""
    plot_frontier(record, png)
    rel = os.path.relpath(Path(png).resolve(), Path(results).resolve().parent)
    replace_section(results, HEADING, frontier_markdown(record, rel, command))


def dump(record: Dict[str, object]) -> str:
    """Return the record as one JSON document."""
    return json.dumps(record, indent=1)
