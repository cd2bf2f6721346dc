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
The learned transition planner at inference: a small MLP, weights in safetensors + JSON.

Only the actor of the PPO policy is kept (SB3's ``mlp_extractor.policy_net`` and
``action_net``, tanh activations, SB3's defaults). Loading reads tensors with safetensors and
the architecture from JSON: no pickle, no SB3 needed at inference. The same object serves
``mcis generate --policy learned`` and the planner node; it keeps a per-cluster memory of
recent decisions (for the observation), which is all a restart loses.
"""

import json
from pathlib import Path
import re
from typing import Dict, List, Mapping, Sequence, Union

from mcis_ros.core import paths
from mcis_ros.core.config import ConfigError, from_dict, PlannerConfig, to_dict
from mcis_ros.core.planner import features
import numpy as np
from safetensors.numpy import load_file, save_file

FORMAT = 'mcis-planner'
FORMAT_VERSION = 1


class PlannerLoadError(ValueError):
    """The planner files are missing, malformed or do not match each other."""


class MlpActor:
    """Deterministic actor: tanh MLP -> logits over the three pairings."""

    def __init__(self, weights: Sequence[np.ndarray], biases: Sequence[np.ndarray]):
        if len(weights) != len(biases) or not weights:
            raise PlannerLoadError('actor needs matching weight/bias lists')
        self.weights = [np.asarray(w, dtype=np.float32) for w in weights]
        self.biases = [np.asarray(b, dtype=np.float32) for b in biases]

    def logits(self, obs: np.ndarray) -> np.ndarray:
        """Return the (..., 3) action scores of (..., D) observations."""
        h = np.asarray(obs, dtype=np.float32)
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = h @ w.T + b
            if i < len(self.weights) - 1:
                h = np.tanh(h)
        return h

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Return the argmax action(s)."""
        return np.argmax(self.logits(obs), axis=-1)


class LearnedPlanner:
    """Pick a pairing per cluster from the cluster's last clip."""

    def __init__(self, actor: MlpActor, cfg: PlannerConfig, meta: Dict[str, object] = None):
        self.actor = actor
        self.cfg = cfg
        self.meta = dict(meta or {})
        self.memory: Dict[object, List[int]] = {}

    def decide(self, key, pelvis_xz: np.ndarray, heading: np.ndarray, fps: float,
               current_pairing: int) -> int:
        """Return the pairing for one cluster (``key`` identifies its decision memory)."""
        hist = self.memory.setdefault(key, [current_pairing])
        obs = features.cluster_observation(pelvis_xz, heading, fps, current_pairing, hist,
                                           self.cfg.obs_frames, self.cfg.memory)
        action = int(self.actor.act(obs))
        hist.append(action)
        del hist[:-self.cfg.memory]
        return action

    def plan(self, scene) -> Dict[int, int]:
        """
        Return ``{cluster_id: pairing}`` for the clusters of an InteractionScene.

        A cluster with a member that joined since the last step (no motion until the next
        step generates its first window) is left out: it keeps its pairing for that clip, as
        the planner node leaves a cluster it has no recent clips of.
        """
        from mcis_ros.core.planner.env import scene_cluster_arrays
        w = scene.sampler.clip.clip_frames
        out = {}
        for cid, members in scene.clusters.items():
            if any(scene.characters[m].pending for m in members):
                continue
            xz, hd = scene_cluster_arrays(scene, cid, w)
            out[cid] = self.decide(frozenset(members), xz, hd, scene.sampler.clip.fps,
                                   scene.current_pairing(cid))
        live = {frozenset(m) for m in scene.clusters.values()}
        for key in [k for k in self.memory if k not in live]:
            del self.memory[key]
        return out


def save_planner(actor: MlpActor, cfg: PlannerConfig, path: Union[str, Path],
                 meta: Mapping[str, object] = None) -> Path:
    """Write ``<stem>.safetensors`` (actor layers) and ``<stem>.json``; return the stem."""
    stem = Path(path)
    stem = stem.with_suffix('') if stem.suffix in ('.json', '.safetensors') else stem
    stem.parent.mkdir(parents=True, exist_ok=True)
    tensors = {}
    for i, (w, b) in enumerate(zip(actor.weights, actor.biases)):
        tensors[f'layer{i}.weight'] = np.ascontiguousarray(w)
        tensors[f'layer{i}.bias'] = np.ascontiguousarray(b)
    save_file(tensors, str(stem.with_suffix('.safetensors')))
    doc = {'format': FORMAT, 'format_version': FORMAT_VERSION, 'layers': len(actor.weights),
           'observation_size': int(actor.weights[0].shape[1]), 'actions': 3,
           'activation': 'tanh', 'planner': to_dict(cfg), 'meta': dict(meta or {})}
    stem.with_suffix('.json').write_text(json.dumps(doc, indent=1))
    return stem


def load_planner(path: Union[str, Path]) -> LearnedPlanner:
    """Load a planner strictly (shapes checked against the JSON); never unpickles."""
    stem = Path(path)
    stem = stem.with_suffix('') if stem.suffix in ('.json', '.safetensors') else stem
    try:
        doc = json.loads(stem.with_suffix('.json').read_text())
    except OSError as exc:
        raise PlannerLoadError(f'{stem}.json: cannot read ({exc.strerror})') from exc
    except ValueError as exc:
        raise PlannerLoadError(f'{stem}.json: not valid JSON ({exc})') from exc
    if doc.get('format') != FORMAT or doc.get('format_version') != FORMAT_VERSION:
        raise PlannerLoadError(f'{stem}.json: not an {FORMAT} v{FORMAT_VERSION} file')
    try:
        cfg = from_dict(PlannerConfig, doc['planner'])
        tensors = load_file(str(stem.with_suffix('.safetensors')))
    except (KeyError, ConfigError) as exc:
        raise PlannerLoadError(f'{stem}.json: invalid planner config ({exc})') from exc
    except (OSError, RuntimeError, ValueError) as exc:
        raise PlannerLoadError(f'{stem}.safetensors: cannot read ({exc})') from exc
    n = int(doc['layers'])
    expected = {f'layer{i}.{k}' for i in range(n) for k in ('weight', 'bias')}
    if set(tensors) != expected:
        raise PlannerLoadError(f'{stem}.safetensors: keys {sorted(tensors)} do not match the '
                               f'{n} layers in the JSON')
    weights = [tensors[f'layer{i}.weight'] for i in range(n)]
    biases = [tensors[f'layer{i}.bias'] for i in range(n)]
    obs_n = features.observation_size(cfg.obs_frames, cfg.memory)
    dims = [obs_n] + list(cfg.hidden) + [3]
    shapes_ok = all(w.shape == (dims[i + 1], dims[i]) and b.shape == (dims[i + 1],)
                    for i, (w, b) in enumerate(zip(weights, biases)))
    if n != len(dims) - 1 or not shapes_ok:
        raise PlannerLoadError(f'{stem}: layer shapes do not match the configured network '
                               f'{dims}')
    return LearnedPlanner(MlpActor(weights, biases), cfg, doc.get('meta', {}))


DEFAULT_PLANNER_NAME = 'default'
SHIPPED_NAME = re.compile(r'[a-z][a-z0-9_]{0,39}')


def shipped_planners() -> Dict[str, Path]:
    """
    Return name -> stem of every planner shipped with the package, ``default`` first.

    ``default`` is ``weights/planner``; any ``weights/planner_<name>.json`` beside it is the
    shipped planner ``<name>`` (docs/results.md, "Smoothness against partner-change rate",
    gives each one's measured re-grouping rate and TS). Empty where none is shipped.
    """
    try:
        default = paths.find(paths.DEFAULT_PLANNER)
    except FileNotFoundError:
        return {}
    out = {DEFAULT_PLANNER_NAME: default}
    for doc in sorted(default.parent.glob(default.name + '_*.json')):
        name = doc.stem[len(default.name) + 1:]
        if SHIPPED_NAME.fullmatch(name) and name != DEFAULT_PLANNER_NAME:
            out[name] = doc.with_suffix('')
    return out


def resolve_planner(stem: Union[str, Path, None]) -> Path:
    """
    Return the planner stem that ``stem`` names.

    Empty or ``default``: the shipped default; a shipped planner's name
    (:func:`shipped_planners`): that one; anything else: a file stem.

    PlannerLoadError where a bare name (no folder, no suffix) is neither shipped nor a file.
    """
    text = str(stem or '')
    shipped = shipped_planners()
    if not text or text in shipped:
        return shipped.get(text or DEFAULT_PLANNER_NAME) or paths.find(paths.DEFAULT_PLANNER)
    path = Path(text)
    bare = SHIPPED_NAME.fullmatch(text) is not None
    if bare and not (path.with_suffix('.json').exists() or path.exists()):
        raise PlannerLoadError(
            f'no shipped planner named {text!r} and no file {text}.json; shipped: '
            f'{", ".join(shipped) or "none"} (mcis model planners lists them)')
    return path


def load_learned(stem: Union[str, Path, None] = None,
                 how: str = "pass a planner stem, or use the policy 'random' or 'keep'"
                 ) -> LearnedPlanner:
    """
    Return the learned planner that ``stem`` names (:func:`resolve_planner`).

    None or empty: the shipped default.

    PlannerLoadError (a ValueError) names the file, or says how to go on without one
    (``how``: in the words of the caller's command line).
    """
    try:
        stem = resolve_planner(stem)
    except FileNotFoundError as exc:
        raise PlannerLoadError(f"policy 'learned' needs planner weights, but {exc}. "
                               f"Train them with 'mcis train planner', {how}") from exc
    return load_planner(stem)
