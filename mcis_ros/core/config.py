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
"""

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Tuple, Type, TypeVar

from mcis_ros.core.processes import POLICIES

T = TypeVar('T')


class ConfigError(ValueError):
    """A configuration value is out of range or of the wrong type; the message names it."""


def _check(cond: bool, name: str, msg: str) -> None:
    if not cond:
        raise ConfigError(f'{name}: {msg}')


def doc(default: Any, help_text: str) -> Any:
    """Return a dataclass field with a default and a one-line description (ROS, YAML, CLI)."""
    return field(default=default, metadata={'help': help_text})


def field_help(cls: Type[Any], name: str) -> str:
    """Return the description of a config field ('' if it has none)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return str(f.metadata.get('help', ''))
    raise KeyError(name)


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


@dataclass(frozen=True)
class GuidanceConfig:
    """
    Classifier guidance of the seed's interaction space (Section 3.3, Algorithm 1).

    Per denoising step x0 <- x0 + grad d with d = social_scale * d_social - smooth_scale *
    d_smooth (d_social <= 0 penalises hips closer than sqrt(tau) to other groups; d_smooth is
    the squared joint acceleration across the clip boundary). Gradients are analytic.
    """

    enabled: bool = doc(True, 'apply classifier guidance while denoising')
    tau_m2: float = doc(1.0, 'social threshold tau on the SQUARED hip distance (m^2)')
    social_scale: float = doc(0.15, 'step on the social-distance term per denoising step')
    smooth_scale: float = doc(0.05, 'step on the acceleration term per denoising step (< 1/16)')
    smooth_window: int = doc(10, 'frames around the clip boundary of the acceleration term')
    smooth_iterations: int = doc(4, 'gradient steps of the acceleration term per denoising step')
    max_step_m: float = doc(0.25, 'cap of one social push per frame and denoising step (m)')
    partner_min_m: float = doc(0.4, 'partners whose pelvises come closer are pushed apart '
                                    '(m; 0: off; not in the seed)')
    continuity_frames: int = doc(15, 'generated frames over which a jump at the clip boundary is '
                                     'blended away (0: off; not in the seed)')
    calibration_steps: int = doc(
        8, 'DDIM steps social_scale is set for: a run of S < this steps scales each social '
           'push by sqrt(calibration_steps / S), so that fewer pushes still keep groups apart '
           '(the live graph lowers S under load; 0: off)')
    neighbour_margin_m: float = doc(
        4.0, 'batched generation: characters farther than 2 sqrt(tau) + this from both of a '
             'group at the clip start are left out of its social term (m), which only reaches '
             '2 sqrt(tau); dancers cover at most 1.5 m in 1 s in the data')

    def __post_init__(self):
        _check(self.tau_m2 > 0, 'tau_m2', 'must be > 0')
        for name in ('social_scale', 'smooth_scale', 'max_step_m', 'partner_min_m',
                     'neighbour_margin_m'):
            _check(getattr(self, name) >= 0, name, 'must be >= 0')
        # The step x <- x - s * grad(sum |D2 x|^2) is stable for s < 1/16 (|D2| <= 4).
        _check(self.smooth_scale < 1.0 / 16.0, 'smooth_scale',
               'must be < 1/16 (larger steps make the smoothing oscillate)')
        _check(isinstance(self.smooth_iterations, int) and self.smooth_iterations >= 1,
               'smooth_iterations', 'must be an integer >= 1')
        _check(isinstance(self.calibration_steps, int) and self.calibration_steps >= 0,
               'calibration_steps', 'must be an integer >= 0')
        _check(isinstance(self.continuity_frames, int) and self.continuity_frames >= 0,
               'continuity_frames', 'must be an integer >= 0')
        _check(isinstance(self.smooth_window, int) and self.smooth_window >= 3,
               'smooth_window', 'must be an integer >= 3')


@dataclass(frozen=True)
class SceneConfig:
    """The coordinatable interaction space: groups, clusters, virtual characters, layout."""

    max_characters: int = doc(256, 'most real characters the scene accepts')
    generation: str = doc('batched', "group generation: 'batched' or 'sequential' (Algorithm 1)")
    cluster_hysteresis_m: float = doc(0.75, 'a re-clustering must save this much per cluster (m)')
    max_pair_distance_m: float = doc(4.0, 'real characters with virtual partners farther '
                                          'apart are not paired (m)')
    cluster_spacing_m: float = doc(4.0, 'initial layout: distance between cluster centres (m)')
    group_offset_m: float = doc(1.1, 'initial layout: group offset from its cluster centre (m)')
    spawn_distance_m: float = doc(2.0, 'automatic placement distance beyond the scene (m)')
    history_frames: int = doc(120, 'frames of motion history kept per character (0: all)')
    guidance: GuidanceConfig = GuidanceConfig()

    def __post_init__(self):
        _check(isinstance(self.max_characters, int) and self.max_characters >= 1,
               'max_characters', 'must be an integer >= 1')
        _check(self.generation in ('batched', 'sequential'), 'generation',
               "must be 'batched' or 'sequential'")
        for name in ('cluster_hysteresis_m', 'max_pair_distance_m', 'cluster_spacing_m',
                     'group_offset_m', 'spawn_distance_m'):
            _check(getattr(self, name) >= 0, name, 'must be >= 0')
        _check(isinstance(self.history_frames, int) and self.history_frames >= 0,
               'history_frames', 'must be an integer >= 0')
        _check(isinstance(self.guidance, GuidanceConfig), 'guidance', 'must be a GuidanceConfig')


@dataclass(frozen=True)
class PlannerConfig:
    """Transition planner: MDP settings, policy network and PPO training."""

    obs_frames: int = 8             # frames sampled from the last clip per member
    memory: int = 1                 # 'novel' = not among the last K decisions (K=1: a change)
    smooth_scale_ms2: float = 6.0   # r_smooth = exp(-|acc_t - acc_t+1|^2 / scale^2); data: ~6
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
        _check(len(self.hidden) >= 1 and all(isinstance(h, int) and h >= 1
                                             for h in self.hidden),
               'hidden', 'must be a non-empty tuple of positive integers')
        _check(0.0 < self.gamma <= 1.0, 'gamma', 'must be in (0, 1]')
        _check(self.learning_rate > 0, 'learning_rate', 'must be > 0')


# trajectory_quiet_ms: bursts are also held this long before a due frame (their readers take
# about this long over one), and at least this much of each frame stays open to them.
TRAJECTORY_LEAD_MS = 3.0
TRAJECTORY_ROOM_MS = 5.0


@dataclass(frozen=True)
class LiveConfig:
    """The live synthesis node: stream timing, model settings, frames."""

    characters: int = doc(8, 'real characters at start')
    seed: int = doc(0, 'random seed of the scene (noise, layout)')
    fps: float = doc(30.0, 'joint-state stream rate (Hz); must equal the model frame rate')
    model: str = doc('', 'model checkpoint stem (empty: the shipped model)')
    sample_steps: int = doc(8, 'DDIM steps per clip (the most; see adaptive_steps)')
    adaptive_steps: bool = doc(True, 'use fewer steps (down to min_sample_steps) while clips '
                                     'take longer than step_budget of their duration')
    min_sample_steps: int = doc(4, 'fewest DDIM steps adaptive_steps may use (capped at '
                                   'sample_steps)')
    step_budget: float = doc(0.7, 'fraction of a clip duration that generating it may take')
    sample_spacing: str = doc('quadratic', 'DDIM timestep spacing of the live clips: '
                                           "'quadratic' keeps clips at the few steps the graph "
                                           'runs under load as smooth as the full-step '
                                           "reference (docs/performance.md); 'trailing', "
                                           "'leading', or 'model' (the model's own)")
    lookahead_clips: int = doc(2, 'clips generated ahead of playback')
    cluster_timeout_s: float = doc(0.15, 'wait this long for the clustering node (s)')
    decision_timeout_s: float = doc(0.3, 'wait this long for planner decisions (s)')
    frame_id: str = doc('world', 'fixed frame of all published poses')
    threads: int = doc(1, 'torch threads of the generation process (1 leaves a core to the '
                          'streams and the other nodes)')
    model_backend: str = doc('auto', "the denoiser's inference backend: 'auto' (ONNX "
                                     "Runtime where installed, else torch), 'torch' or "
                                     "'onnxruntime' (pip install mcis_ros[onnx]); the same "
                                     'clips within float rounding, ONNX Runtime 1.1-1.5x '
                                     'faster on the one thread of the generation process '
                                     '(docs/performance.md)')
    publish_virtual: bool = doc(True, 'publish the clips of virtual characters (for the planner)')
    generation_niceness: int = doc(0, 'nice increment of the generation process (0-19) so that '
                                      'the streams and the other nodes get the CPU first (no '
                                      'gain measured on the 2-core VM, docs/performance.md)')
    generation_policy: str = doc('other', 'Linux scheduling policy of the generation process: '
                                          "'other' (normal), 'batch' or 'idle' (preempted "
                                          'at once by any other task that wakes; unprivileged; '
                                          'no gain for subscribers measured with the default '
                                          'transports, docs/performance.md)')
    generation_yield_ms: float = doc(5.0, 'the stream process stops the generation process '
                                          '(SIGSTOP, then SIGCONT) for this long from each due '
                                          'frame while more than a clip is buffered ahead, so '
                                          'that the subscribers of the frame get the cores; '
                                          'never while generation is behind (0: off; below '
                                          'half a frame; docs/performance.md)')
    trajectory_quiet_ms: float = doc(6.0, 'per-clip trajectory bursts are held back from '
                                          f'{TRAJECTORY_LEAD_MS:g} ms before each due frame '
                                          'until this long after it, so that their readers '
                                          '(planner, visualizer) never take a core from the '
                                          "frame's subscribers (0: no hold; "
                                          'docs/performance.md)')
    stream_priority: int = doc(50, 'SCHED_FIFO priority of the stream process (1-99; 0: '
                                   'normal scheduling); needs CAP_SYS_NICE or an rtprio '
                                   'limit (as ros2_control, which asks for 50 too), a refusal '
                                   'is logged once and the stream runs normally')

    def __post_init__(self):
        _check(isinstance(self.characters, int) and self.characters >= 1, 'characters',
               'must be an integer >= 1')
        _check(isinstance(self.seed, int) and self.seed >= 0, 'seed', 'must be an integer >= 0')
        _check(self.fps > 0, 'fps', 'must be > 0')
        _check(isinstance(self.sample_steps, int) and self.sample_steps >= 1, 'sample_steps',
               'must be an integer >= 1')
        _check(isinstance(self.min_sample_steps, int) and self.min_sample_steps >= 1,
               'min_sample_steps', 'must be an integer >= 1')
        _check(0.0 < self.step_budget <= 1.0, 'step_budget', 'must be in (0, 1]')
        _check(self.sample_spacing in SPACINGS + ('model',), 'sample_spacing',
               f'must be one of {", ".join(SPACINGS)}, model')
        _check(isinstance(self.lookahead_clips, int) and self.lookahead_clips >= 1,
               'lookahead_clips', 'must be an integer >= 1')
        for name in ('cluster_timeout_s', 'decision_timeout_s'):
            _check(getattr(self, name) >= 0, name, 'must be >= 0')
        _check(isinstance(self.frame_id, str) and bool(self.frame_id.strip()), 'frame_id',
               'must be a non-empty string')
        _check(isinstance(self.threads, int) and self.threads >= 1, 'threads',
               'must be an integer >= 1')
        _check(self.model_backend in MODEL_BACKENDS, 'model_backend',
               f'must be one of {", ".join(MODEL_BACKENDS)}')
        _check(isinstance(self.generation_niceness, int) and 0 <= self.generation_niceness <= 19,
               'generation_niceness', 'must be an integer in [0, 19]')
        _check(self.generation_policy in GENERATION_POLICIES, 'generation_policy',
               f'must be one of {", ".join(GENERATION_POLICIES)}')
        _check(0.0 <= self.generation_yield_ms < 500.0 / self.fps, 'generation_yield_ms',
               f'must be in [0, {500.0 / self.fps:g}) ms (half a frame at fps {self.fps:g})')
        room = 1000.0 / self.fps - TRAJECTORY_LEAD_MS - TRAJECTORY_ROOM_MS
        _check(0.0 <= self.trajectory_quiet_ms <= room, 'trajectory_quiet_ms',
               f'must be in [0, {room:g}] ms (at fps {self.fps:g}, {TRAJECTORY_ROOM_MS:g} ms '
               'of each frame must stay open to the bursts)')
        _check(isinstance(self.stream_priority, int) and 0 <= self.stream_priority <= 99,
               'stream_priority', 'must be an integer in [0, 99]')


GENERATION_POLICIES = ('other',) + tuple(POLICIES)  # 'other': the normal policy
MODEL_BACKENDS = ('auto', 'torch', 'onnxruntime')  # mcis_ros.core.model.onnx_backend


# The planner's re-grouping policies (the planner node, mcis generate/scene/bench --policy).
PLANNER_POLICIES = ('learned', 'random', 'keep')
_PLANNER_POLICIES_TEXT = (', '.join(f"'{p}'" for p in PLANNER_POLICIES[:-1])
                          + f" or '{PLANNER_POLICIES[-1]}'")


@dataclass(frozen=True)
class PlannerNodeConfig:
    """The planner node: which policy decides the re-grouping of each cluster."""

    policy: str = doc('learned', f're-grouping policy: {_PLANNER_POLICIES_TEXT}')
    planner: str = doc('', 'planner weights stem (empty: the shipped planner)')
    seed: int = doc(0, 'seed of the random policy')
    decision_wait_s: float = doc(0.2, 'publish the decided clusters after this wait (s)')

    def __post_init__(self):
        _check(self.decision_wait_s > 0, 'decision_wait_s', 'must be > 0')
        _check(self.policy in PLANNER_POLICIES, 'policy', f'must be {_PLANNER_POLICIES_TEXT}')
        _check(isinstance(self.seed, int) and self.seed >= 0, 'seed', 'must be an integer >= 0')


@dataclass(frozen=True)
class VisualizerConfig:
    """The RViz marker node."""

    rate_hz: float = doc(15.0, 'marker publishing rate (Hz); the most, see cpu_budget')
    cpu_budget: float = doc(0.25, 'largest share of one core that drawing and publishing '
                                  'markers may take: ticks are skipped to stay within it, so '
                                  'large scenes get fewer marker updates, never a slower '
                                  'graph (0: no limit)')
    frame_id: str = doc('world', 'frame of the markers')
    virtual: str = doc('ghost', "virtual characters: 'ghost', 'hide' or 'show'")
    labels: bool = doc(True, 'draw name labels')
    partner_lines: bool = doc(True, 'draw a line between partners')
    cluster_outlines: bool = doc(True, 'draw an outline around each 4-cluster')
    source: str = doc('trajectory', "motion of real characters: 'trajectory' (one message per "
                                    "clip, played by its stamps) or 'joint_states' (30 Hz)")
    frame_offset_ms: float = doc(8.0, "draw markers this long after a frame's due time (from "
                                      'the trajectory stamps), so that drawing never takes a '
                                      'core while the frame goes out to its subscribers; '
                                      'source trajectory only (0: a free-running timer; '
                                      'docs/performance.md)')

    def __post_init__(self):
        _check(self.rate_hz > 0, 'rate_hz', 'must be > 0')
        _check(0.0 <= self.frame_offset_ms < 100.0, 'frame_offset_ms', 'must be in [0, 100) ms')
        _check(0.0 <= self.cpu_budget <= 1.0, 'cpu_budget', 'must be in [0, 1]')
        _check(isinstance(self.frame_id, str) and bool(self.frame_id.strip()), 'frame_id',
               'must be a non-empty string')
        _check(self.virtual in ('ghost', 'hide', 'show'), 'virtual',
               "must be 'ghost', 'hide' or 'show'")
        _check(self.source in ('trajectory', 'joint_states'), 'source',
               "must be 'trajectory' or 'joint_states'")
