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
The scene factory: an :class:`InteractionScene`, a re-grouping policy, a scene run.

One place that turns a model stem and a few choices into a ready scene, shared by
``mcis generate``, ``mcis eval``, ``mcis docs`` and the benchmarks.
"""

import dataclasses
from pathlib import Path
import time
from typing import Callable, Dict, Optional, Union

from mcis_ros.core import paths
from mcis_ros.core.config import (
    ConfigError, GuidanceConfig, PLANNER_POLICIES, SceneConfig)
from mcis_ros.core.errors import UserError
from mcis_ros.core.interaction.scene import (
    InteractionScene, plan_keep, plan_random, SceneError)
from mcis_ros.core.model.checkpoint import CheckpointError, load_bundle
from mcis_ros.core.model.onnx_backend import BackendError
from mcis_ros.core.planner.policy import load_learned
from mcis_ros.core.sampler.clips import PairClipSampler
import numpy as np

PlanFn = Callable[[InteractionScene], Dict[int, int]]


class FactoryError(UserError, ValueError):
    """A scene, a policy or a run that cannot be set up from the given choices."""


def build_scene(model: Optional[Union[str, Path]] = None, *, steps: Optional[int] = None,
                spacing: Optional[str] = None, generation: Optional[str] = None,
                guidance: bool = True, mode: str = 'space', seed: int = 0, threads: int = 0,
                backend: str = 'torch', scene_cfg: Optional[SceneConfig] = None,
                record: bool = True) -> InteractionScene:
    """
    Return an InteractionScene of the model ``model`` (default: the shipped one).

    ``scene_cfg`` (default ``SceneConfig()``) is the base; ``generation`` replaces its
    generation order; ``guidance=False`` switches guidance off. ``mode`` 'space' lays the
    characters out on a grid; 'intergen' (the seed's baseline) places every pair at the
    origin, without guidance. ``steps``, ``spacing``, ``threads``
    and ``backend`` configure the sampler (None: the model's own; ``threads`` 0 leaves
    torch's thread count as it is). ``record=False`` keeps no clips (the live scene
    process). Raises FactoryError.
    """
    try:
        bundle = load_bundle(model or paths.find(paths.DEFAULT_MODEL))
    except (CheckpointError, FileNotFoundError) as exc:
        raise FactoryError(str(exc)) from exc
    cfg = scene_cfg if scene_cfg is not None else SceneConfig()
    try:
        if generation:
            cfg = dataclasses.replace(cfg, generation=generation)
        if not guidance or mode == 'intergen':
            cfg = dataclasses.replace(cfg, guidance=GuidanceConfig(enabled=False))
    except ConfigError as exc:
        raise FactoryError(str(exc)) from exc
    try:
        sampler = PairClipSampler(bundle, steps=steps, spacing=spacing, threads=threads,
                                  backend=backend)
    except (BackendError, ValueError) as exc:
        raise FactoryError(str(exc)) from exc
    return InteractionScene(sampler, cfg, seed=seed,
                            layout='origin' if mode == 'intergen' else 'grid', record=record)


def make_policy(name: str, seed: int = 0, planner: Optional[Union[str, Path]] = None,
                regroup_rate: Optional[float] = None) -> PlanFn:
    """
    Return ``plan(scene) -> {cluster: pairing}`` for a policy of PLANNER_POLICIES.

    ``regroup_rate`` (random only): the probability that a cluster changes its pairing per
    clip (``plan_random``); None: a uniform pairing among the three.
    """
    if regroup_rate is not None and name != 'random':
        raise FactoryError(f'a regroup rate is for the policy random, not {name!r}')
    if regroup_rate is not None and not 0.0 <= regroup_rate <= 1.0:
        raise FactoryError(f'regroup rate must be in [0, 1], got {regroup_rate!r}')
    if name == 'keep':
        return plan_keep
    if name == 'random':
        rng = np.random.default_rng(seed + 7919)
        return lambda scene: plan_random(scene, rng, regroup_rate)
    if name == 'learned':
        try:
            return load_learned(planner).plan
        except (OSError, ValueError) as exc:  # PlannerLoadError is a ValueError
            raise FactoryError(str(exc)) from exc
    raise FactoryError(f'unknown policy {name!r} (use {", ".join(PLANNER_POLICIES)})')


def run_scene(scene: InteractionScene, characters: int, clips: int, plan_fn: PlanFn) -> float:
    """Reset the scene to ``characters`` and step it ``clips`` times; return the seconds."""
    t0 = time.perf_counter()
    try:
        scene.reset(characters)
        for _ in range(clips):
            scene.step(plan_fn(scene))
    except SceneError as exc:
        raise FactoryError(str(exc)) from exc
    return time.perf_counter() - t0
