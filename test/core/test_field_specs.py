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
The field specs of the node configs: one per parameter, and the configs keep to them.

Every field a node declares as a parameter has a ``FieldSpec`` (description, bounds, choices,
read-only); the config's own validation is the spec's (a value just past a bound is refused,
the bound itself only where it is closed), and ``coerce`` is the one conversion of parameter
values.
"""

import dataclasses
import math

from mcis_ros.core import config as config_module
from mcis_ros.core.config import (
    coerce, ConfigError, field_spec, FieldSpec, flatten, GuidanceConfig, leaves, LiveConfig,
    MODEL_SPACING, param, PlannerNodeConfig, sampler_spacing, SceneConfig, VisualizerConfig)
from mcis_ros.ros.param_file import NODE_CONFIGS, node_leaves
import pytest

NODE_CLASSES = (LiveConfig, SceneConfig, GuidanceConfig, PlannerNodeConfig, VisualizerConfig)


def _cases():
    for cls in (LiveConfig, SceneConfig, PlannerNodeConfig, VisualizerConfig):
        for name, leaf in leaves(cls).items():
            yield cls, name, leaf


def _replace(cls, dotted, value):
    cfg = cls()
    head, _, rest = dotted.partition('.')
    if rest:
        return dataclasses.replace(cfg, **{head: dataclasses.replace(getattr(cfg, head),
                                                                     **{rest: value})})
    return dataclasses.replace(cfg, **{dotted: value})


def test_every_field_of_every_node_config_has_a_spec():
    for node, configs in NODE_CONFIGS.items():
        for name, leaf in node_leaves(node).items():
            assert isinstance(leaf.spec, FieldSpec), f'{node}: {name} has no FieldSpec'
            assert leaf.spec.description, f'{node}: {name} has no description'
            assert leaf.kind in (bool, int, float, str), (node, name)
    for cls in NODE_CLASSES:
        for f in dataclasses.fields(cls):
            assert 'spec' in f.metadata or dataclasses.is_dataclass(f.type), (cls, f.name)


def test_read_only_parameters_are_the_ones_the_nodes_fixed_at_start():
    read_only = {cls.__name__: sorted(n for n, leaf in leaves(cls).items()
                                      if leaf.spec.read_only)
                 for cls in (LiveConfig, SceneConfig, PlannerNodeConfig, VisualizerConfig)}
    assert read_only == {
        'LiveConfig': sorted(['characters', 'seed', 'fps', 'model', 'fast_model', 'threads',
                              'generation_niceness', 'generation_policy', 'stream_priority',
                              'sample_spacing', 'model_backend', 'generation_yield_ms',
                              'resume_file', 'resume_max_age_s', 'fork_server']),
        'SceneConfig': [],
        'PlannerNodeConfig': ['planner', 'policy', 'seed'],
        'VisualizerConfig': ['source'],
    }


@pytest.mark.parametrize('cls, name, leaf', list(_cases()),
                         ids=[f'{c.__name__}.{n}' for c, n, _ in _cases()])
def test_the_config_keeps_to_its_spec(cls, name, leaf):
    owner = cls()
    for head in name.split('.')[:-1]:
        owner = getattr(owner, head)
    lo, hi = leaf.spec.lower(owner), leaf.spec.upper(owner)
    leaf_name = name.split('.')[-1]
    if leaf.kind in (int, float):
        step = 1 if leaf.kind is int else 1e-6 * max(1.0, abs((lo or hi or (1.0,))[0]))
        for bound, sign in ((lo, -1), (hi, 1)):
            if bound is None:
                continue
            edge = leaf.kind(bound[0])
            if bound[1]:
                assert flatten(_replace(cls, name, edge))[name] == edge
            else:
                with pytest.raises(ConfigError, match=leaf_name):
                    _replace(cls, name, edge)
            with pytest.raises(ConfigError, match=f'{leaf_name}: must be'):
                _replace(cls, name, edge + sign * step)
        if leaf.kind is float:
            for bad in (math.inf, -math.inf, math.nan):
                with pytest.raises(ConfigError, match=f'{leaf_name}: must be finite'):
                    _replace(cls, name, bad)
        with pytest.raises(ConfigError, match=leaf_name):
            _replace(cls, name, True)  # a bool is not a number here
        with pytest.raises(ConfigError, match=leaf_name):
            _replace(cls, name, 'x')
    elif leaf.kind is str:
        for choice in leaf.spec.choices:
            assert flatten(_replace(cls, name, choice))[name] == choice
        if leaf.spec.choices or leaf.spec.non_empty:
            with pytest.raises(ConfigError, match=f'{leaf_name}: must be'):
                _replace(cls, name, ' ')
        with pytest.raises(ConfigError, match=leaf_name):
            _replace(cls, name, 3)
    else:
        with pytest.raises(ConfigError, match=leaf_name):
            _replace(cls, name, 1)


def test_refusals_name_the_field_and_the_bound():
    with pytest.raises(ConfigError, match=r'^step_budget: must be in \(0, 1\]$'):
        LiveConfig(step_budget=0.0)
    with pytest.raises(ConfigError, match=r'^cpu_budget: must be in \[0, 1\]$'):
        VisualizerConfig(cpu_budget=1.5)
    with pytest.raises(ConfigError, match=r'^stream_priority: must be an integer in \[0, 99\]$'):
        LiveConfig(stream_priority=100)
    with pytest.raises(ConfigError, match=r"^virtual: must be 'ghost', 'hide' or 'show'$"):
        VisualizerConfig(virtual='all')
    with pytest.raises(ConfigError, match=r'^smooth_scale: must be in \[0, 0.0625\) \(larger'):
        GuidanceConfig(smooth_scale=0.07)
    with pytest.raises(ConfigError, match=r'^rate_hz: must be finite$'):
        VisualizerConfig(rate_hz=math.inf)


def test_bounds_that_depend_on_another_field_follow_it():
    spec = field_spec(LiveConfig, 'generation_yield_ms')
    assert spec.upper(LiveConfig()) == (pytest.approx(500.0 / 30.0), False)
    assert spec.upper(LiveConfig(fps=60.0, generation_yield_ms=1.0)) == \
        (pytest.approx(500.0 / 60.0), False)
    assert spec.accepts(float, LiveConfig(fps=60.0, generation_yield_ms=1.0)) == \
        'a number in [0, 8.33333) ms (half a frame at fps 60)'


def test_coerce_turns_integers_into_floats_and_nothing_else():
    assert coerce(float, 'fps', 30) == 30.0 and type(coerce(float, 'fps', 30)) is float
    assert coerce(tuple, 'hidden', [64, 64]) == (64, 64)
    assert coerce(int, 'seed', 3) == 3
    for kind, value in ((int, 3.0), (int, True), (float, True), (float, '1'), (bool, 1),
                        (str, 1)):
        with pytest.raises(ConfigError, match=r'^x: expected'):
            coerce(kind, 'x', value)


def test_the_model_spacing_sentinel_means_the_models_own():
    assert sampler_spacing(MODEL_SPACING) is None
    assert sampler_spacing('quadratic') == 'quadratic'
    assert MODEL_SPACING in field_spec(LiveConfig, 'sample_spacing').choices


def test_a_spec_helper_declares_default_and_rules_once():
    @dataclasses.dataclass(frozen=True)
    class Toy:
        rate: float = param(2.0, 'a rate', gt=0.0, le=10.0)

    spec = field_spec(Toy, 'rate')
    assert spec.description == 'a rate'
    assert (spec.lower(Toy()), spec.upper(Toy())) == ((0.0, False), (10.0, True))
    assert spec.violation(float, 0.0, Toy()) == 'must be in (0, 10]'
    assert spec.violation(float, 10.0, Toy()) is None


def _config_classes():
    """Return every config dataclass of mcis_ros.core.config (node configs and offline ones)."""
    return [v for v in vars(config_module).values()
            if isinstance(v, type) and dataclasses.is_dataclass(v) and v.__module__ ==
            config_module.__name__ and v.__name__.endswith('Config')]


def test_every_float_field_refuses_non_finite_and_huge_values():
    """Issue 15: inf, 1e308 and the like passed the float parameters and killed generation."""
    classes = _config_classes()
    assert {LiveConfig, SceneConfig, GuidanceConfig, PlannerNodeConfig, VisualizerConfig,
            config_module.TrainConfig} <= set(classes)
    checked = 0
    for cls in classes:
        for name, leaf in leaves(cls).items():
            if leaf.kind is not float:
                continue
            leaf_name = name.split('.')[-1]
            for bad in (math.inf, -math.inf, math.nan):  # the one conversion refuses them
                with pytest.raises(ConfigError, match=f'^{name}: must be finite$'):
                    coerce(float, name, bad)
            if leaf.spec is None:
                continue  # an offline config: not a parameter, no bounds to show
            owner = cls()
            for head in name.split('.')[:-1]:
                owner = getattr(owner, head)
            hi = leaf.spec.upper(owner)
            assert hi is not None and math.isfinite(hi[0]), f'{cls.__name__}.{name}: no bound'
            assert hi[0] <= 1e4, (cls.__name__, name, hi)
            for bad in (math.inf, -math.inf, math.nan, 1e308, -1e308):
                with pytest.raises(ConfigError, match=f'^{leaf_name}: must be'):
                    _replace(cls, name, bad)
            checked += 1
    assert checked >= 20, checked


def test_the_reported_values_are_refused_naming_the_bound():
    with pytest.raises(ConfigError, match=r'^cluster_timeout_s: must be in \[0, 10\]$'):
        LiveConfig(cluster_timeout_s=1e308)
    with pytest.raises(ConfigError, match=r'^social_scale: must be in \[0, 10\]$'):
        GuidanceConfig(social_scale=1e308)
    with pytest.raises(ConfigError, match=r'^rate_hz: must be in \[0.1, 1000\]$'):
        VisualizerConfig(rate_hz=1e-300)
    with pytest.raises(ConfigError, match=r'^spawn_radius_m: must be in \(0, 900\]$'):
        SceneConfig(spawn_radius_m=0.0)
    with pytest.raises(ConfigError, match=r'^max_characters: must be an integer in \[1, 1024\]'):
        SceneConfig(max_characters=3000)
    assert SceneConfig().spawn_radius_m == 100.0
    with pytest.raises(ConfigError, match=r'^x: must be finite and within 2\*\*53'):
        coerce(float, 'x', 10 ** 400)


def test_every_number_parameter_is_bounded_on_both_sides():
    for cls, name, leaf in _cases():
        if leaf.kind not in (int, float):
            continue
        owner = cls()
        for head in name.split('.')[:-1]:
            owner = getattr(owner, head)
        lo, hi = leaf.spec.lower(owner), leaf.spec.upper(owner)
        assert lo is not None and hi is not None, f'{cls.__name__}.{name}'
        assert math.isfinite(lo[0]) and math.isfinite(hi[0]), f'{cls.__name__}.{name}'
