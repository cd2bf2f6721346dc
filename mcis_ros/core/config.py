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
Frozen configuration dataclasses: the only place where defaults live.

Every config validates itself on construction and raises ``ConfigError`` naming the field.
Build variants with ``dataclasses.replace`` (which re-validates) or ``from_dict`` (which
rejects unknown keys).

The fields of the node configs (LiveConfig, SceneConfig with GuidanceConfig, PlannerNodeConfig,
VisualizerConfig) are declared with :func:`param`: the default and a :class:`FieldSpec`
(description, bounds, choices, read-only), the one source of their validation
(:func:`check_fields`), their ROS parameter descriptors (mcis_ros/ros/params.py) and the
comments of config/scene.yaml (mcis_ros/ros/param_file.py). Rules across fields that a bound
cannot say stay in ``__post_init__``.
"""

import dataclasses
from dataclasses import dataclass, field
import math
import typing
from typing import Any, Callable, Dict, Mapping, Optional, Sequence, Tuple, Type, TypeVar, Union

from mcis_ros.core.interaction.ids import MAX_REAL_CHARACTERS
from mcis_ros.core.processes import POLICIES

T = TypeVar('T')
MAX_SEED = 2 ** 32 - 1  # the largest seed every generator takes (numpy's legacy seeding too)


class ConfigError(ValueError):
    """A configuration value is out of range or of the wrong type; the message names it."""


def _check(cond: bool, name: str, msg: str) -> None:
    if not cond:
        raise ConfigError(f'{name}: {msg}')


Bound = Union[int, float, Callable[[Any], float]]
Note = Union[str, Callable[[Any], str]]
KINDS = (bool, int, float, str, tuple)


def _num(v: Any) -> str:
    return f'{v:g}' if isinstance(v, float) else str(v)


def _either(names: Sequence[str]) -> str:
    quoted = [f"'{n}'" for n in names]
    return quoted[0] if len(quoted) == 1 else ', '.join(quoted[:-1]) + ' or ' + quoted[-1]


def _bound(inclusive: Optional['Bound'], exclusive: Optional['Bound'],
           cfg: Any) -> Optional[Tuple[float, bool]]:
    """Return ``(bound, inclusive)`` of a field's bounds on one side, or None."""
    for bound, closed in ((inclusive, True), (exclusive, False)):
        if bound is not None:
            return (bound(cfg) if callable(bound) else bound), closed
    return None


@dataclass(frozen=True)
class FieldSpec:
    """
    What a config field accepts, and how it is offered as a ROS parameter.

    One spec per field, declared with :func:`param`; the config checks itself against it
    (:func:`check_fields`), the nodes turn it into parameter descriptors (ranges, read-only,
    description: ``mcis_ros.ros.params``) and config/scene.yaml shows it as comments. ``ge``,
    ``gt``, ``le``, ``lt`` bound a number (a bound may be a function of the config, where it
    depends on a read-only field); a float must also be finite, and takes an integer (ROS and
    YAML read ``30`` as an integer), nothing else is converted (:func:`coerce`). ``choices``
    lists the values of a string, ``non_empty`` refuses a blank one, ``read_only`` fixes the
    value while a node runs, ``note`` is added to the refusal (a function of the config too).
    """

    description: str
    ge: Optional[Bound] = None
    gt: Optional[Bound] = None
    le: Optional[Bound] = None
    lt: Optional[Bound] = None
    choices: Tuple[str, ...] = ()
    non_empty: bool = False
    read_only: bool = False
    note: Note = ''

    def lower(self, cfg: Any) -> Optional[Tuple[float, bool]]:
        """Return ``(bound, inclusive)`` of the smallest value for ``cfg``, or None."""
        return _bound(self.ge, self.gt, cfg)

    def upper(self, cfg: Any) -> Optional[Tuple[float, bool]]:
        """Return ``(bound, inclusive)`` of the largest value for ``cfg``, or None."""
        return _bound(self.le, self.lt, cfg)

    def rule(self, kind: type, cfg: Any) -> str:
        """Return what the field accepts in words (``must be <rule>`` refuses a value)."""
        if kind is bool:
            return 'true or false'
        if kind is str:
            if self.choices:
                return _either(self.choices)
            return 'a non-empty string' if self.non_empty else 'a string'
        if kind is tuple:
            return 'a list'
        lo, hi = self.lower(cfg), self.upper(cfg)
        if lo and hi:
            text = (f'in {"[" if lo[1] else "("}{_num(lo[0])}, {_num(hi[0])}'
                    f'{"]" if hi[1] else ")"}')
        elif lo or hi:
            bound, inclusive = lo or hi
            text = f'{">" if lo else "<"}{"=" if inclusive else ""} {_num(bound)}'
        else:
            text = 'finite' if kind is float else ''
        if kind is int:
            text = f'an integer {text}'.rstrip()
        note = self.note(cfg) if callable(self.note) else self.note
        return f'{text} {note}' if note else text

    def accepts(self, kind: type, cfg: Any) -> str:
        """Return :meth:`rule` as a noun phrase (``a number >= 0``), for files and descriptors."""
        rule = self.rule(kind, cfg)
        return f'a {rule} number' if rule == 'finite' else \
            f'a number {rule}' if kind is float else rule

    def violation(self, kind: type, value: Any, cfg: Any) -> Optional[str]:
        """Return why ``value`` breaks this spec (``must be ...``), or None if it keeps it."""
        if kind is bool:
            ok = isinstance(value, bool)
        elif kind is str:
            ok = isinstance(value, str) and (not self.choices or value in self.choices) and \
                not (self.non_empty and not value.strip())
        elif kind is tuple:
            ok = isinstance(value, tuple)
        else:
            number = (int, float) if kind is float else (int,)
            if isinstance(value, bool) or not isinstance(value, number):
                return 'must be a number' if kind is float else 'must be an integer'
            if kind is float and not math.isfinite(value):
                return 'must be finite'
            lo, hi = self.lower(cfg), self.upper(cfg)
            ok = not (lo and (value < lo[0] or (value == lo[0] and not lo[1]))) and \
                not (hi and (value > hi[0] or (value == hi[0] and not hi[1])))
        return None if ok else f'must be {self.rule(kind, cfg)}'


def param(default: Any, description: str, **rules: Any) -> Any:
    """Return a dataclass field with a default and its :class:`FieldSpec` (description, rules)."""
    return field(default=default, metadata={'spec': FieldSpec(description, **rules)})


def field_kind(ftype: Any) -> Optional[type]:
    """Return the parameter kind of a field type (bool, int, float, str, tuple) or None."""
    if ftype in KINDS:
        return ftype
    return tuple if typing.get_origin(ftype) is tuple else None


@dataclass(frozen=True)
class Leaf:
    """A leaf field of a (nested) config class: its kind, default, spec and owning class."""

    kind: type
    default: Any
    spec: Optional[FieldSpec]
    owner: type

    def accepts(self) -> str:
        """Return what the field accepts in words, for the owner's defaults."""
        return self.spec.accepts(self.kind, self.owner()) if self.spec else ''


def _nested(ftype: Any) -> bool:
    return isinstance(ftype, type) and dataclasses.is_dataclass(ftype)


def leaves(cls: Type[Any], prefix: str = '') -> Dict[str, Leaf]:
    """Return ``{dotted name: Leaf}`` of every non-config field of ``cls``, nested ones too."""
    out: Dict[str, Leaf] = {}
    for f in dataclasses.fields(cls):
        if _nested(f.type):
            out.update(leaves(f.type, f'{prefix}{f.name}.'))
            continue
        kind = field_kind(f.type)
        if kind is None:
            raise TypeError(f'{cls.__name__}.{f.name}: unsupported field type {f.type!r}')
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        out[prefix + f.name] = Leaf(kind, default, f.metadata.get('spec'), cls)
    return out


def field_spec(cls: Type[Any], dotted: str) -> FieldSpec:
    """Return the spec of a dotted field of ``cls``; KeyError if it has none."""
    spec = leaves(cls)[dotted].spec
    if spec is None:
        raise KeyError(f'{cls.__name__}.{dotted} has no FieldSpec')
    return spec


def flatten(cfg: Any, prefix: str = '') -> Dict[str, Any]:
    """Return ``{dotted name: value}`` of a (nested) config dataclass instance."""
    out = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            out.update(flatten(v, f'{prefix}{f.name}.'))
        else:
            out[prefix + f.name] = v
    return out


def coerce(kind: type, name: str, value: Any) -> Any:
    """
    Return ``value`` as a field of ``kind`` takes it; ConfigError naming ``name`` if it cannot.

    The one conversion of parameter values (ROS, YAML): an integer becomes a float for a float
    field (``30`` for ``30.0``), a list a tuple; any other type mismatch is an error, and so is
    a float that is not finite (any field: those without a spec too).
    """
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        if abs(value) > 2 ** 53:
            raise ConfigError(f'{name}: must be finite and within 2**53 as an integer')
        return float(value)
    if kind is tuple and isinstance(value, list):
        return tuple(value)
    if type(value) is not kind:
        raise ConfigError(f'{name}: expected {kind.__name__}, got {type(value).__name__} '
                          f'{value!r}')
    if kind is float and not math.isfinite(value):
        raise ConfigError(f'{name}: must be finite')
    return value


def check_fields(cfg: Any) -> None:
    """Raise ConfigError naming the first field of ``cfg`` whose value breaks its spec."""
    for f in dataclasses.fields(cfg):
        spec = f.metadata.get('spec')
        if spec is not None:
            why = spec.violation(field_kind(f.type), getattr(cfg, f.name), cfg)
            _check(why is None, f.name, str(why))


def from_dict(cls: Type[T], values: Mapping[str, Any]) -> T:
    """Build ``cls`` from a mapping; unknown keys are an error, missing keys take defaults."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f'{cls.__name__}: unknown keys {", ".join(unknown)}')
    kwargs = {}
    for key, value in values.items():
        ftype = fields[key].type
        sub = ftype if isinstance(ftype, type) and dataclasses.is_dataclass(ftype) else None
        if sub is not None and isinstance(value, Mapping):
            value = from_dict(sub, value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[key] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f'{cls.__name__}: {exc}') from exc


def to_dict(cfg: Any) -> Dict[str, Any]:
    """Plain-dict form of a config dataclass (tuples become lists), for JSON."""
    out = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            v = to_dict(v)
        elif isinstance(v, tuple):
            v = list(v)
        out[f.name] = v
    return out


@dataclass(frozen=True)
class ClipConfig:
    """
    Live clip protocol.

    Each step generates ``clip_frames`` new frames after an inpainted prefix of the last
    ``prefix_frames`` frames; the model window is their sum.
    """

    clip_frames: int = 30
    prefix_frames: int = 10
    fps: float = 30.0

    def __post_init__(self):
        _check(isinstance(self.clip_frames, int) and self.clip_frames >= 1, 'clip_frames',
               'must be an integer >= 1')
        _check(isinstance(self.prefix_frames, int) and self.prefix_frames >= 0,
               'prefix_frames', 'must be an integer >= 0')
        _check(self.fps > 0, 'fps', 'must be > 0')

    @property
    def window(self) -> int:
        """Frames the model sees per person."""
        return self.clip_frames + self.prefix_frames


@dataclass(frozen=True)
class ModelConfig:
    """Denoiser architecture (InterGen's design at a configurable size)."""

    feature_dim: int = 262
    latent_dim: int = 128
    num_layers: int = 4
    num_heads: int = 4
    ff_dim: int = 256
    dropout: float = 0.1        # feed-forward dropout (InterGen: 0.1)
    attn_dropout: float = 0.0   # attention dropout (InterGen: 0.1; 0 here: 25 % faster on CPU)
    cond_dim: int = 0          # 0: no condition input; InterGen's text path uses 768
    max_frames: int = 512      # positional table size
    obs_embedding: bool = True  # tell the network which frames are observed (inpainting)
    add_zero_attn: bool = True  # as InterGen's nn.MultiheadAttention

    def __post_init__(self):
        for name in ('feature_dim', 'latent_dim', 'num_layers', 'num_heads', 'ff_dim',
                     'max_frames'):
            v = getattr(self, name)
            _check(isinstance(v, int) and v >= 1, name, 'must be an integer >= 1')
        _check(self.latent_dim % self.num_heads == 0, 'num_heads', 'must divide latent_dim')
        _check(0.0 <= self.dropout < 1.0, 'dropout', 'must be in [0, 1)')
        _check(0.0 <= self.attn_dropout < 1.0, 'attn_dropout', 'must be in [0, 1)')
        _check(isinstance(self.cond_dim, int) and self.cond_dim >= 0, 'cond_dim',
               'must be an integer >= 0')


SPACINGS = ('quadratic', 'trailing', 'leading')


@dataclass(frozen=True)
class DiffusionConfig:
    """Noise schedule and sampler."""

    train_steps: int = 1000
    schedule: str = 'cosine'
    sample_steps: int = 8    # DDIM steps at inference (bench model: RTF >= 30 at 8)
    eta: float = 0.0         # DDIM stochasticity (0 = deterministic)
    # DDIM timesteps: 'trailing' (closest to the data, docs/model.md), 'quadratic' (the DDIM
    # paper's quadratic selection: more steps at low noise, smoother clips with few steps;
    # the live graph's default, LiveConfig.sample_spacing) or 'leading' (InterGen's).
    sample_spacing: str = 'trailing'

    def __post_init__(self):
        _check(isinstance(self.train_steps, int) and self.train_steps >= 2, 'train_steps',
               'must be an integer >= 2')
        _check(self.schedule in ('cosine', 'linear'), 'schedule', "must be 'cosine' or 'linear'")
        _check(isinstance(self.sample_steps, int) and 1 <= self.sample_steps <= self.train_steps,
               'sample_steps', f'must be an integer in [1, {self.train_steps}]')
        _check(0.0 <= self.eta <= 1.0, 'eta', 'must be in [0, 1]')
        _check(self.sample_spacing in SPACINGS, 'sample_spacing',
               f'must be one of {", ".join(SPACINGS)}')


@dataclass(frozen=True)
class LossConfig:
    """InterGen's loss weights (spec section 5.4); see docs/model.md where changed."""

    simple: float = 1.0
    velocity: float = 30.0
    bone_length: float = 10.0
    foot_contact: float = 30.0
    distance_map: float = 3.0
    joint_affinity: float = 3.0
    relative_orientation: float = 0.01
    t_bar: int = 700            # geometric terms only for t <= t_bar
    dm_threshold_m: float = 1.0
    ja_threshold_m: float = 0.1

    def __post_init__(self):
        for f in dataclasses.fields(self):
            _check(getattr(self, f.name) >= 0, f.name, 'must be >= 0')


@dataclass(frozen=True)
class TrainConfig:
    """Model training run."""

    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 2e-5
    grad_clip: float = 0.5
    iterations: int = 20000
    warmup_iterations: int = 500
    obs_prob: float = 0.8        # fraction of samples trained with an observed prefix
    ema_decay: float = 0.999     # EMA of weights (0 disables); the EMA weights are shipped
    seed: int = 0
    log_every: int = 50
    val_every: int = 1000
    checkpoint_every: int = 1000
    threads: int = 2

    def __post_init__(self):
        for name in ('batch_size', 'iterations', 'log_every', 'val_every', 'checkpoint_every',
                     'threads'):
            v = getattr(self, name)
            _check(isinstance(v, int) and v >= 1, name, 'must be an integer >= 1')
        _check(self.lr > 0, 'lr', 'must be > 0')
        _check(0.0 <= self.obs_prob <= 1.0, 'obs_prob', 'must be in [0, 1]')
        _check(0.0 <= self.ema_decay < 1.0, 'ema_decay', 'must be in [0, 1)')
        _check(self.warmup_iterations >= 0, 'warmup_iterations', 'must be >= 0')


DISTILL_LOSSES = ('simple', 'intergen')
STUDENT_STEPS = (1, 2)


def _distill_train() -> 'TrainConfig':
    """Return the optimiser settings of a distillation run (a fine-tune of the teacher)."""
    return TrainConfig(lr=3e-4, iterations=4000, warmup_iterations=100, log_every=25,
                       val_every=250, checkpoint_every=250)


@dataclass(frozen=True)
class DistillConfig:
    """
    Distillation of the teacher's DDIM sampler into a few-step student (mcis train distill).

    Targets are the teacher's ``teacher_steps`` deterministic DDIM runs (``spacing``, eta 0,
    unguided, prefix inpainted) from noise; the student learns to reach them in
    ``student_steps`` steps of the same spacing. Targets come in chunks of ``chunk_size``; a
    pool keeps the last ``pool_chunks`` chunks and the oldest is replaced every
    ``refresh_every`` iterations, so that each target is seen a few times and the student
    keeps meeting fresh noise. ``loss`` 'simple' is the MSE on the generated frames;
    'intergen' adds LossConfig's geometric and interaction terms against the target.
    """

    student_steps: int = 2       # the shipped student (docs/distill.md: 1 step is faster, worse)
    teacher_steps: int = 8
    spacing: str = 'quadratic'
    loss: str = 'intergen'       # docs/distill.md: smoother and stiller than 'simple'
    chunk_size: int = 256
    pool_chunks: int = 4
    refresh_every: int = 50
    teacher_batch: int = 256     # teacher DDIM runs per forward batch
    val_windows: int = 128       # fixed held-out (val takes) noise, masks and targets
    train: TrainConfig = field(default_factory=_distill_train)

    def __post_init__(self):
        _check(self.student_steps in STUDENT_STEPS, 'student_steps',
               f'must be one of {", ".join(map(str, STUDENT_STEPS))}')
        _check(isinstance(self.teacher_steps, int) and self.teacher_steps > self.student_steps,
               'teacher_steps', f'must be an integer > student_steps ({self.student_steps})')
        _check(self.spacing in SPACINGS, 'spacing', f'must be one of {", ".join(SPACINGS)}')
        _check(self.loss in DISTILL_LOSSES, 'loss', f'must be one of {", ".join(DISTILL_LOSSES)}')
        for name in ('chunk_size', 'pool_chunks', 'refresh_every', 'teacher_batch',
                     'val_windows'):
            v = getattr(self, name)
            _check(isinstance(v, int) and v >= 1, name, 'must be an integer >= 1')


@dataclass(frozen=True)
class GuidanceConfig:
    """
    Classifier guidance of the seed's interaction space (Section 3.3, Algorithm 1).

    Per denoising step x0 <- x0 + grad d with d = social_scale * d_social - smooth_scale *
    d_smooth (d_social <= 0 penalises hips closer than sqrt(tau) to other groups; d_smooth is
    the squared joint acceleration across the clip boundary). Gradients are analytic.
    """

    enabled: bool = param(True, 'apply classifier guidance while denoising')
    tau_m2: float = param(1.0, 'social threshold tau on the SQUARED hip distance (m^2)', gt=0.0,
                          le=100.0)
    social_scale: float = param(0.15, 'step on the social-distance term per denoising step',
                                ge=0.0, le=10.0)
    # The step x <- x - s * grad(sum |D2 x|^2) is stable for s < 1/16 (|D2| <= 4).
    smooth_scale: float = param(0.05, 'step on the acceleration term per denoising step (< 1/16)',
                                ge=0.0, lt=1.0 / 16.0,
                                note='(larger steps make the smoothing oscillate)')
    smooth_window: int = param(10, 'frames around the clip boundary of the acceleration term',
                               ge=3, le=1000)
    smooth_iterations: int = param(4, 'gradient steps of the acceleration term per denoising '
                                      'step', ge=1, le=100)
    max_step_m: float = param(0.25, 'cap of one social push per frame and denoising step (m)',
                              ge=0.0, le=10.0)
    partner_min_m: float = param(0.5, 'partners whose pelvises come closer are pushed apart '
                                      '(m; 0: off; not in the seed)', ge=0.0, le=10.0)
    collision_scale: float = param(
        0.3, 'step on the body-collision term of partners per denoising step: each joint of '
             'two overlapping bone capsules moves by this times the overlap (0: off; not in '
             'the seed; mcis_ros/core/interaction/collision.py)', ge=0.0, le=1.0)
    collision_tolerance_m: float = param(
        0.02, 'capsule overlap between partners the collision term leaves alone (m; salsa '
              'partners touch: the held-out takes overlap by up to 0.04 m in most contact '
              'frames)', ge=0.0, le=1.0)
    collision_start: float = param(
        0.5, 'the collision term acts on the denoising steps from this share of the run on '
             '(0: every step; the first x0 estimates are coarse, and the term costs a few % '
             'of a step)', ge=0.0, lt=1.0)
    collision_stride: int = param(
        3, 'the collision term is computed on every this many generated frames and '
           'interpolated between them', ge=1, le=1000)
    continuity_frames: int = param(15, 'generated frames over which a jump at the clip boundary '
                                       'is blended away (0: off; not in the seed)', ge=0, le=1000)
    calibration_steps: int = param(
        8, 'DDIM steps social_scale is set for: a run of S < this steps scales each social '
           'push by sqrt(calibration_steps / S), so that fewer pushes still keep groups apart '
           '(the live graph lowers S under load; 0: off)', ge=0, le=1000)
    neighbour_margin_m: float = param(
        4.0, 'batched generation: characters farther than 2 sqrt(tau) + this from both of a '
             'group at the clip start are left out of its social term (m), which only reaches '
             '2 sqrt(tau); dancers cover at most 1.5 m in 1 s in the data', ge=0.0, le=1.0e4)

    def __post_init__(self):
        check_fields(self)


GENERATIONS = ('batched', 'sequential')


@dataclass(frozen=True)
class SceneConfig:
    """The coordinatable interaction space: groups, clusters, virtual characters, layout."""

    max_characters: int = param(256, 'most real characters the scene accepts', ge=1,
                                le=MAX_REAL_CHARACTERS)
    generation: str = param('batched', "group generation: 'batched' or 'sequential' "
                                       '(Algorithm 1)', choices=GENERATIONS)
    cluster_hysteresis_m: float = param(0.75, 'a re-clustering must save this much per cluster '
                                              '(m)', ge=0.0, le=100.0)
    max_pair_distance_m: float = param(4.0, 'real characters with virtual partners farther '
                                            'apart are not paired (m)', ge=0.0, le=1000.0)
    cluster_spacing_m: float = param(4.0, 'initial layout: distance between cluster centres (m)',
                                     ge=0.0, le=100.0)
    group_offset_m: float = param(1.1, 'initial layout: group offset from its cluster centre '
                                       '(m)', ge=0.0, le=100.0)
    spawn_distance_m: float = param(2.0, 'automatic placement distance beyond the scene (m)',
                                    ge=0.0, le=100.0)
    spawn_radius_m: float = param(100.0, 'add_character refuses a spawn pose farther than this '
                                         "from the origin (m; at most 900: the URDF's root "
                                         'joints are limited to +-1000 m)', gt=0.0, le=900.0)
    history_frames: int = param(120, 'frames of motion history kept per character (0: all)',
                                ge=0, le=1_000_000)
    guidance: GuidanceConfig = GuidanceConfig()

    def __post_init__(self):
        check_fields(self)
        _check(isinstance(self.guidance, GuidanceConfig), 'guidance', 'must be a GuidanceConfig')


@dataclass(frozen=True)
class PlannerConfig:
    """Transition planner: MDP settings, policy network and PPO training."""

    obs_frames: int = 8             # frames sampled from the last clip per member
    memory: int = 1                 # 'novel' = not among the last K decisions (K=1: a change)
    smooth_scale_ms2: float = 6.0   # r_smooth = exp(-|acc_t - acc_t+1|^2 / scale^2); data: ~6
    smooth_weight: float = 1.0      # r = smooth_weight * r_smooth + r_div (the seed: 1)
    episode_clips: int = 12         # decisions per training episode
    train_sample_steps: int = 4     # DDIM steps of the environment while training
    hidden: Tuple[int, ...] = (64, 64)
    total_timesteps: int = 24000
    learning_rate: float = 3e-4
    n_steps: int = 240
    batch_size: int = 60
    n_epochs: int = 10
    gamma: float = 0.9
    ent_coef: float = 0.05
    eval_every: int = 960           # timesteps between held-out evaluations
    eval_episodes: int = 4
    seed: int = 0

    def __post_init__(self):
        for name in ('obs_frames', 'memory', 'episode_clips', 'train_sample_steps',
                     'total_timesteps', 'n_steps', 'batch_size', 'n_epochs', 'eval_every',
                     'eval_episodes'):
            v = getattr(self, name)
            _check(isinstance(v, int) and v >= 1, name, 'must be an integer >= 1')
        _check(self.obs_frames >= 2, 'obs_frames', 'must be >= 2')
        _check(self.smooth_scale_ms2 > 0, 'smooth_scale_ms2', 'must be > 0')
        _check(isinstance(self.smooth_weight, (int, float)) and
               0.0 <= self.smooth_weight <= 1000.0, 'smooth_weight', 'must be in [0, 1000]')
        _check(len(self.hidden) >= 1 and all(isinstance(h, int) and h >= 1
                                             for h in self.hidden),
               'hidden', 'must be a non-empty tuple of positive integers')
        _check(0.0 < self.gamma <= 1.0, 'gamma', 'must be in (0, 1]')
        _check(self.learning_rate > 0, 'learning_rate', 'must be > 0')


# trajectory_quiet_ms: bursts are also held this long before a due frame (their readers take
# about this long over one), and at least this much of each frame stays open to them.
TRAJECTORY_LEAD_MS = 3.0
TRAJECTORY_ROOM_MS = 5.0
GENERATION_POLICIES = ('other',) + tuple(POLICIES)  # 'other': the normal policy
MODEL_BACKENDS = ('auto', 'torch', 'onnxruntime')  # mcis_ros.core.model.onnx_backend
MODEL_SPACING = 'model'  # LiveConfig.sample_spacing: the model's own (DiffusionConfig)


def sampler_spacing(sample_spacing: str) -> Optional[str]:
    """Return the sampler's ``spacing`` for a ``LiveConfig.sample_spacing`` (None: the model's)."""
    return None if sample_spacing == MODEL_SPACING else sample_spacing


def _quiet_room_ms(cfg: 'LiveConfig') -> float:
    """Return the longest trajectory hold after a due frame that leaves the frame its room."""
    return 1000.0 / cfg.fps - TRAJECTORY_LEAD_MS - TRAJECTORY_ROOM_MS


@dataclass(frozen=True)
class LiveConfig:
    """The live synthesis node: stream timing, model settings, frames."""

    characters: int = param(8, 'real characters at start', ge=1, le=MAX_REAL_CHARACTERS,
                            read_only=True)
    seed: int = param(0, 'random seed of the scene (noise, layout)', ge=0,
                      le=MAX_SEED, read_only=True)
    fps: float = param(30.0, 'joint-state stream rate (Hz); must equal the model frame rate',
                       ge=1.0, le=60.0, read_only=True)
    model: str = param('', 'model checkpoint stem (empty: the shipped model)', read_only=True)
    sample_steps: int = param(8, 'DDIM steps per clip (the most; see adaptive_steps)', ge=1,
                              le=1000)
    adaptive_steps: bool = param(True, 'use fewer steps (down to min_sample_steps) while clips '
                                       'take longer than step_budget of their duration')
    min_sample_steps: int = param(4, 'fewest DDIM steps adaptive_steps may use (capped at '
                                     'sample_steps)', ge=1, le=1000)
    fast_model: str = param('', 'distilled few-step student that generates the clips while '
                                'they run over step_budget at min_sample_steps (docs/'
                                "distill.md): a checkpoint stem; '' the shipped student, used "
                                "only with the model it was distilled from; 'none': no fast "
                                'model', read_only=True)
    step_budget: float = param(0.7, 'fraction of a clip duration that generating it may take',
                               gt=0.0, le=1.0)
    capacity_characters: int = param(
        0, 'refuse joins once this many real characters stream ("at capacity"; 0: once the '
           'last clips took longer than their duration at min_sample_steps, i.e. generation '
           'cannot keep up; docs/ros_interfaces.md)', ge=0, le=1024)
    sample_spacing: str = param('quadratic', 'DDIM timestep spacing of the live clips: '
                                             "'quadratic' keeps clips at the few steps the graph "
                                             'runs under load as smooth as the full-step '
                                             "reference (docs/performance.md); 'trailing', "
                                             "'leading', or 'model' (the model's own)",
                                choices=SPACINGS + (MODEL_SPACING,), read_only=True)
    lookahead_clips: int = param(2, 'clips generated ahead of playback (the stream plays them '
                                    'while a dead child or node restarts; 3 on a machine a '
                                    'third as fast: docs/reliability.md, faults run 13)',
                                 ge=1, le=100)
    cluster_timeout_s: float = param(0.15, 'wait this long for the clustering node (s)', ge=0.0,
                                     le=10.0)
    decision_timeout_s: float = param(0.3, 'wait this long for planner decisions (s)', ge=0.0,
                                      le=10.0)
    frame_id: str = param('world', 'fixed frame of all published poses', non_empty=True)
    threads: int = param(1, 'torch threads of the generation process (1 leaves a core to the '
                            'streams and the other nodes)', ge=1, le=256,
                            read_only=True)
    model_backend: str = param('auto', "the denoiser's inference backend: 'auto' (ONNX "
                                       "Runtime where installed, else torch), 'torch' or "
                                       "'onnxruntime' (pip install mcis_ros[onnx]); the same "
                                       'clips within float rounding, ONNX Runtime 1.1-1.5x '
                                       'faster on the one thread of the generation process '
                                       '(docs/performance.md)',
                               choices=MODEL_BACKENDS, read_only=True)
    publish_virtual: bool = param(True, 'publish the trajectories of virtual characters (the '
                                        'visualizer ghosts them; clip_roots has them anyway)')
    fork_server: bool = param(True, 'start the generation process from a fork server that '
                                    'has torch loaded (started with the node): a dead '
                                    'generation process is replaced about 1.4 s sooner, for '
                                    'one more process of about 550 MB resident, most of it '
                                    'shared with the generation process (docs/reliability.md)',
                              read_only=True)
    generation_niceness: int = param(0, 'nice increment of the generation process (0-19) so '
                                        'that the streams and the other nodes get the CPU first '
                                        '(no gain measured on the 2-core VM, '
                                        'docs/performance.md)', ge=0, le=19, read_only=True)
    generation_policy: str = param('other', 'Linux scheduling policy of the generation process: '
                                            "'other' (normal), 'batch' or 'idle' (preempted "
                                            'at once by any other task that wakes; unprivileged; '
                                            'no gain for subscribers measured with the default '
                                            'transports, docs/performance.md)',
                                   choices=GENERATION_POLICIES, read_only=True)
    generation_yield_ms: float = param(
        5.0, 'the stream process stops the generation process (SIGSTOP, then SIGCONT) for this '
             'long from each due frame while more than a clip is buffered ahead, so that the '
             'subscribers of the frame get the cores; never while generation is behind (0: off; '
             'below half a frame; docs/performance.md)',
        ge=0.0, lt=lambda c: 500.0 / c.fps, note=lambda c: f'ms (half a frame at fps {c.fps:g})',
        read_only=True)
    trajectory_quiet_ms: float = param(
        6.0, f'per-clip trajectory bursts are held back from {TRAJECTORY_LEAD_MS:g} ms before '
             'each due frame until this long after it, so that their readers (planner, '
             "visualizer) never take a core from the frame's subscribers (0: no hold; "
             'docs/performance.md)',
        ge=0.0, le=_quiet_room_ms,
        note=lambda c: f'ms (at fps {c.fps:g}, {TRAJECTORY_ROOM_MS:g} ms of each frame must '
                       'stay open to the bursts)')
    stream_priority: int = param(50, 'SCHED_FIFO priority of the stream process (1-99; 0: '
                                     'normal scheduling); needs CAP_SYS_NICE or an rtprio '
                                     'limit (as ros2_control, which asks for 50 too), a refusal '
                                     'is logged once and the stream runs normally',
                                 ge=0, le=99, read_only=True)
    resume_file: str = param('', 'resume file: the scene as its playing clip ends, written as '
                                 'each clip starts playing and read at start, so that a node '
                                 'restarted after a crash (or a restarted child) goes on with '
                                 'the same characters, partners and clip counter (empty: '
                                 '$ROS_HOME/mcis/domain<ROS_DOMAIN_ID>_<namespace>_<node>'
                                 '.resume, ROS_HOME defaulting to ~/.ros; removed when the '
                                 'node stops cleanly; '
                                 'docs/ros_interfaces.md, "Faults")', read_only=True)
    resume_max_age_s: float = param(30.0, 'resume only from a resume file written at most this '
                                          'long ago (s; an older one is from an earlier run); '
                                          '0: never resume and write no file', ge=0.0,
                                    le=3600.0, read_only=True)

    def __post_init__(self):
        check_fields(self)

    def fast(self, shipped_stem: str) -> Optional[Tuple[str, bool]]:
        """
        Return the fast model as ``(stem, own_only)`` for the scene process, or None.

        None with ``fast_model`` 'none'; the shipped student (``shipped_stem``) for '' with
        ``own_only`` (used only with its own teacher). Loaded whatever adaptive_steps says
        (a dynamic parameter); only adaptive clips use it.
        """
        if self.fast_model == 'none':
            return None
        return (self.fast_model, False) if self.fast_model else (shipped_stem, True)


# The planner's re-grouping policies (the planner node, mcis generate/scene/bench --policy).
PLANNER_POLICIES = ('learned', 'random', 'keep')
_PLANNER_POLICIES_TEXT = (', '.join(f"'{p}'" for p in PLANNER_POLICIES[:-1])
                          + f" or '{PLANNER_POLICIES[-1]}'")


@dataclass(frozen=True)
class PlannerNodeConfig:
    """The planner node: which policy decides the re-grouping of each cluster."""

    policy: str = param('learned', f're-grouping policy: {_PLANNER_POLICIES_TEXT}',
                        choices=PLANNER_POLICIES, read_only=True)
    planner: str = param('', 'a shipped planner by name (mcis model planners) or a weights '
                         'stem (empty: the shipped default)', read_only=True)
    seed: int = param(0, 'seed of the random policy', ge=0, le=MAX_SEED, read_only=True)
    decision_wait_s: float = param(0.2, 'publish the decided clusters after this wait (s)',
                                   ge=0.001, le=10.0)

    def __post_init__(self):
        check_fields(self)


@dataclass(frozen=True)
class VisualizerConfig:
    """The RViz marker node."""

    rate_hz: float = param(15.0, 'marker publishing rate (Hz); the most, see cpu_budget',
                           ge=0.1, le=1000.0)
    cpu_budget: float = param(0.25, 'largest share of one core that drawing and publishing '
                                    'markers may take: ticks are skipped to stay within it, so '
                                    'large scenes get fewer marker updates, never a slower '
                                    'graph (0: no limit)', ge=0.0, le=1.0)
    frame_id: str = param('world', 'frame of the markers', non_empty=True)
    virtual: str = param('ghost', "virtual characters: 'ghost', 'hide' or 'show'",
                         choices=('ghost', 'hide', 'show'))
    labels: bool = param(True, 'draw name labels')
    partner_lines: bool = param(True, 'draw a line between partners')
    cluster_outlines: bool = param(True, 'draw an outline around each 4-cluster')
    source: str = param('clip_motion', "motion and skeletons: 'clip_motion' (the scene-wide "
                                       'clip_motion and skeletons messages, no subscription per '
                                       "character), 'trajectory' (each character's trajectory "
                                       "per clip and robot_description) or 'joint_states' (a "
                                       "real character's 30 Hz stream)",
                        choices=('clip_motion', 'trajectory', 'joint_states'), read_only=True)
    frame_offset_ms: float = param(8.0, "draw markers this long after a frame's due time (from "
                                        'the trajectory stamps), so that drawing never takes a '
                                        'core while the frame goes out to its subscribers; '
                                        'not with source joint_states (0: a free-running timer; '
                                        'docs/performance.md)', ge=0.0, lt=100.0, note='ms')

    def __post_init__(self):
        check_fields(self)
