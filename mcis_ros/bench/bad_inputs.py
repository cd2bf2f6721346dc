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
The bad inputs of ``mcis bench robustness`` as ROS requests and texts, from seeded generators.

Requests to the synthesis node's services (:func:`service_requests`), bad parameter values
(:func:`parameter_inputs`), the texts of each JSON topic (:func:`topic_texts`), built from
the plain values of :mod:`mcis_ros.core.interaction.fuzz` (the generator that the parser
tests use too), and the serialized ``clip_roots`` messages the planner refuses and
``clip_motion`` messages the visualizer refuses (:func:`roots_inputs`,
:func:`motion_inputs`: well-formed ones with bad content, then mutated bytes of a real one),
and, where the visualizer is run with another ``source``, one character's ``joint_states`` or
``trajectory`` with bad content (:func:`character_inputs`);
:mod:`mcis_ros.bench.robustness` sends them to a live graph. Each
generator is endless and takes its own ``random.Random``: a seed gives the same inputs.
"""

import math
import random
import time
from typing import Any, Callable, Dict, Iterator, List, Optional, Tuple

from mcis_ros.core.interaction import fuzz
from mcis_ros.core.interaction.balance import RebalancePlan, SceneSnapshot
from mcis_ros.core.interaction.ids import MAX_IDS
from mcis_ros.core.interaction.wire import parse_decisions, parse_skeletons, parse_tracked
from mcis_ros.core.motion.urdf import joint_state_names, NUM_JOINT_STATES
from mcis_ros.ros import qos, topics
from mcis_ros.ros.cdr import CdrWriter
from mcis_ros.ros.clip_motion import clip_motion_bytes, clip_motion_from_cdr, \
    DEPTH as MOTION_DEPTH
from mcis_ros.ros.markers import joint_state_values, trajectory_track
from mcis_ros.ros.params import INT64_MAX, INT64_MIN
from mcis_ros.ros.roots import clip_roots_bytes, clip_roots_from_cdr, MAX_CHARACTERS
import numpy as np
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

INVALID_TYPES = (10, 11, 42, 255)   # value types that are no ParameterType
REQUEST_KINDS = ('add_bad_id', 'add_non_string_id', 'add_duplicate_real_id',
                 'add_duplicate_virtual_id', 'add_bad_pose', 'add_pose_beyond_radius',
                 'add_invalid_type', 'add_unknown_parameter', 'remove_unknown_id',
                 'remove_bad_id', 'remove_virtual_id')
VIRTUAL_KINDS = ('add_duplicate_virtual_id', 'remove_virtual_id')
PARAM_KINDS = ('param_invalid_type', 'param_wrong_type', 'param_non_finite', 'param_huge',
               'param_out_of_range', 'param_bad_choice', 'param_blank_string', 'param_several')
SEVERAL = (2, 4)   # bad parameters in one 'param_several' request (the fewest, the most)
# topic: (its parser, its QoS, its message type); the nodes that take it come from the graph.
# std_msgs/String topics carry JSON texts (the parser takes the text); the others are sent
# and read as serialized bytes (the parser takes those). The fuzzer's writers keep 8 samples
# (a writer of depth 1 replaces a sample that a reader under load has not acknowledged yet:
# lost on the way, it would show as unrefused).
TOPICS: Dict[str, Tuple[Callable[[Any], Any], Callable[[], Any], type]] = {
    topics.SCENE_STATE: (SceneSnapshot.from_json, qos.events, String),
    topics.CLUSTERS: (RebalancePlan.from_json, qos.latched_reader, String),
    topics.DECISIONS: (parse_decisions, qos.events, String),
    topics.TRACKED: (parse_tracked, qos.latched_reader, String),
    topics.SKELETONS: (parse_skeletons, qos.latched_reader, String),
    topics.CLIP_ROOTS: (clip_roots_from_cdr, lambda: qos.events(8), MultiDOFJointTrajectory),
    topics.CLIP_MOTION: (clip_motion_from_cdr, lambda: qos.events(MOTION_DEPTH), JointTrajectory),
}
LATCHED = (topics.CLUSTERS, topics.TRACKED, topics.SKELETONS)
Request = Tuple[str, str, List[Parameter]]   # (kind, target, parameters)
# The visualizer's ``source`` (VisualizerConfig): with one but the default it subscribes to
# each character's topic of that name, and the bench fuzzes that topic of one character (not
# c0: the probe counts c0's joint states).
SOURCES = ('clip_motion', 'trajectory', 'joint_states')
FUZZED_CHARACTER = 'c1'


def _character_names() -> List[str]:
    return joint_state_names(f'{FUZZED_CHARACTER}/')


def _joint_state_check(data: bytes) -> Any:
    """Read a JointState's bytes as the visualizer reads them (ValueError: it drops it)."""
    return joint_state_values(deserialize_message(data, JointState), _character_names())


def _trajectory_check(data: bytes) -> Any:
    """Read a JointTrajectory's bytes as the visualizer reads them (ValueError: dropped)."""
    return trajectory_track(deserialize_message(data, JointTrajectory), _character_names())


def fuzzed_topics(source: str = 'clip_motion'
                  ) -> Dict[str, Tuple[Callable[[Any], Any], Callable[[], Any], type]]:
    """
    Return the topics the bench sends bad messages on, as :data:`TOPICS`, for a ``source``.

    ``trajectory`` or ``joint_states``: that topic of :data:`FUZZED_CHARACTER` instead of
    ``clip_motion`` and ``skeletons`` (the visualizer's only, which it then does not read).
    """
    if source not in SOURCES:
        raise ValueError(f'visualizer source {source!r}: one of {", ".join(SOURCES)}')
    out = dict(TOPICS)
    if source != 'clip_motion':
        del out[topics.CLIP_MOTION], out[topics.SKELETONS]
    if source == 'trajectory':
        out[topics.character(FUZZED_CHARACTER, 'trajectory')] = (
            _trajectory_check, lambda: qos.events(8), JointTrajectory)
    elif source == 'joint_states':
        out[topics.character(FUZZED_CHARACTER, 'joint_states')] = (
            _joint_state_check, lambda: qos.stream(8), JointState)
    return out


def message_kind(topic: str) -> str:
    """Return the input kind of a text on ``topic`` (``msg_scene_state``, ``msg_tracked``...)."""
    return 'msg_' + topic.rsplit('/', 1)[-1]


def all_kinds(source: str = 'clip_motion') -> Tuple[str, ...]:
    """Return every input kind the bench sends (the keys of the record's ``kinds``)."""
    return REQUEST_KINDS + PARAM_KINDS + tuple(message_kind(t) for t in fuzzed_topics(source))


# ---------------------------------------------------------------------- the inputs
def _value(type_: int, value: Any = None) -> ParameterValue:
    """Return a ParameterValue of ``type_`` holding ``value`` (none for a type that is not one)."""
    v = ParameterValue(type=type_)
    field = {ParameterType.PARAMETER_BOOL: 'bool_value',
             ParameterType.PARAMETER_INTEGER: 'integer_value',
             ParameterType.PARAMETER_DOUBLE: 'double_value',
             ParameterType.PARAMETER_STRING: 'string_value',
             ParameterType.PARAMETER_BYTE_ARRAY: 'byte_array_value',
             ParameterType.PARAMETER_BOOL_ARRAY: 'bool_array_value',
             ParameterType.PARAMETER_INTEGER_ARRAY: 'integer_array_value',
             ParameterType.PARAMETER_DOUBLE_ARRAY: 'double_array_value',
             ParameterType.PARAMETER_STRING_ARRAY: 'string_array_value'}.get(type_)
    if field is not None:
        setattr(v, field, value)
    return v


def _typed(value: Any) -> ParameterValue:
    """Return ``value`` (a Python value of :data:`fuzz.NON_STRING_IDS`) as its ParameterValue."""
    if value is None:
        return _value(ParameterType.PARAMETER_NOT_SET)
    if isinstance(value, bool):
        return _value(ParameterType.PARAMETER_BOOL, value)
    if isinstance(value, int):
        return _value(ParameterType.PARAMETER_INTEGER, value)
    if isinstance(value, float):
        return _value(ParameterType.PARAMETER_DOUBLE, value)
    if all(isinstance(v, str) for v in value):
        return _value(ParameterType.PARAMETER_STRING_ARRAY, list(value))
    return _value(ParameterType.PARAMETER_INTEGER_ARRAY, list(value))


def _param(name: str, value: ParameterValue) -> Parameter:
    return Parameter(name=name, value=value)


def _string(name: str, text: str) -> Parameter:
    return _param(name, _value(ParameterType.PARAMETER_STRING, text))


def id_param(cid: str) -> Parameter:
    """Return the ``id`` parameter of a request (a string)."""
    return _string('id', cid)


def _double(name: str, x: float) -> Parameter:
    return _param(name, _value(ParameterType.PARAMETER_DOUBLE, float(x)))


class SceneIds:
    """
    What the fuzzer knows of the scene, from its scene states.

    ``real``: the real ids of the first scene state that are still there (the valid joins
    come and go); ``virtual``: the ids virtual in the last two scene states, none near a valid
    join or leave (a join takes a virtual character over, a leave makes one: a request
    naming it then may be valid).
    """

    def __init__(self):
        self.first: Optional[List[str]] = None
        self.real: List[str] = ['c0']
        self.stable: List[str] = []
        self.last_virtual: List[str] = []
        self.spawn_radius_m = 100.0
        self.fresh = 0
        self.busy: List[Tuple[float, float]] = []   # monotonic spans around valid events
        self.cleanups: List[str] = []               # ids a wrongly taken add_character gave

    def update(self, real: List[str], virtual: List[str]) -> None:
        """Take the ids of a scene state."""
        if self.first is None:
            self.first = real
        self.real = [c for c in self.first if c in real] or self.real
        self.stable = [c for c in virtual if c in self.last_virtual]
        self.last_virtual = virtual

    @property
    def virtual(self) -> List[str]:
        """Return the virtual ids a bad request may name now (none near a valid event)."""
        now = time.monotonic()
        return [] if any(a <= now <= b for a, b in self.busy) else self.stable

    def fresh_id(self, prefix: str) -> str:
        """Return an id that no character has (a valid one: the request's defect is elsewhere)."""
        self.fresh += 1
        return f'{prefix}{self.fresh}'


def service_requests(rng: random.Random, scene: SceneIds) -> Iterator[Request]:
    """
    Yield bad add_character and remove_character requests (without end).

    The kinds in rounds, each once per round in a shuffled order; one that names a virtual id
    waits for one within its round (then falls back to a real or an unknown id).
    """
    queue: List[str] = []
    while True:
        if not queue:
            queue = list(REQUEST_KINDS)
            rng.shuffle(queue)
        kind = queue.pop(0)
        virtual = scene.virtual
        if kind in VIRTUAL_KINDS and not virtual:
            if any(k not in VIRTUAL_KINDS for k in queue):
                queue.append(kind)  # later in the round: no virtual id to name now
                continue
            kind = 'add_duplicate_real_id' if kind.startswith('add') else 'remove_unknown_id'
        pose = [_double(k, v) for k, v in zip(('x', 'y', 'yaw'), (1.0, -1.0, 0.5))]
        if kind == 'add_bad_id':
            params = [_string('id', rng.choice(fuzz.BAD_IDS))] + pose * rng.randrange(2)
        elif kind == 'add_non_string_id':
            params = [_param('id', _typed(rng.choice(fuzz.NON_STRING_IDS)))]
        elif kind == 'add_duplicate_real_id':
            params = [_string('id', rng.choice(scene.real))]
        elif kind == 'add_duplicate_virtual_id':
            params = [_string('id', rng.choice(virtual))]
        elif kind == 'add_bad_pose':
            values = [1.0, -1.0, 0.5]
            for i in rng.sample(range(3), rng.randrange(1, 4)):
                values[i] = rng.choice(fuzz.BAD_NUMBERS)
            params = [_string('id', scene.fresh_id('fz_pose_'))]
            roll = rng.random()
            if roll < 0.6:
                params += [_double(k, v) for k, v in zip(('x', 'y', 'yaw'), values)]
            elif roll < 0.8:  # incomplete
                params += [_double(k, 1.0) for k in rng.sample(('x', 'y', 'yaw'), 2)]
            else:  # not numbers
                params += [_string('x', 'north'), _double('y', 0.0),
                           _param('yaw', _value(ParameterType.PARAMETER_BOOL, True))]
        elif kind == 'add_pose_beyond_radius':
            r = scene.spawn_radius_m * (1.0 + 2.0 * rng.random()) + 1.0
            angle = rng.uniform(-math.pi, math.pi)
            params = [_string('id', scene.fresh_id('fz_far_')), _double('x', r * math.cos(angle)),
                      _double('y', r * math.sin(angle)), _double('yaw', 0.0)]
        elif kind == 'add_invalid_type':
            name = rng.choice(('id', 'x'))
            params = [_param(name, _value(rng.choice(INVALID_TYPES)))]
            if name == 'x':
                params += [_double('y', 0.0), _double('yaw', 0.0)]
        elif kind == 'add_unknown_parameter':
            params = [_string('id', scene.fresh_id('fz_unknown_')),
                      _double(rng.choice(('z', 'name', 'speed', '')), 1.0)]
        elif kind == 'remove_unknown_id':
            params = [_string('id', scene.fresh_id('nobody_'))]
        elif kind == 'remove_bad_id':
            roll = rng.random()
            params = [_string('id', rng.choice(fuzz.BAD_IDS))] if roll < 0.4 else \
                [_param('id', _typed(rng.choice(fuzz.NON_STRING_IDS)))] if roll < 0.7 else \
                [_param('id', _value(rng.choice(INVALID_TYPES)))] if roll < 0.85 else \
                [] if roll < 0.93 else [_string('id', 'c0'), _double('x', 1.0)]
        else:  # remove_virtual_id
            params = [_string('id', rng.choice(virtual))]
        yield kind, 'add' if kind.startswith('add') else 'remove', params


class ParamInfo:
    """
    A writable parameter of a node: its type and what it takes.

    A number's range (from its descriptor); a string's choices and whether it may be blank
    (from its field spec); a bool takes true and false.
    """

    def __init__(self, name: str, kind: type, lo: float = 0.0, hi: float = 0.0,
                 choices: Tuple[str, ...] = (), non_empty: bool = False):
        self.name, self.kind, self.lo, self.hi = name, kind, lo, hi
        self.choices, self.non_empty = tuple(choices), non_empty


def _bounded(p: ParamInfo) -> Tuple[bool, bool]:
    """Return whether ``p``'s range ends below and above (an integer's type range: no end)."""
    lowest, highest = (INT64_MIN, INT64_MAX) if p.kind is int else (-math.inf, math.inf)
    return p.lo > lowest, p.hi < highest


def applies(kind: str, p: ParamInfo) -> bool:
    """Return whether a bad value of ``kind`` exists for ``p``."""
    if kind == 'param_non_finite':
        return p.kind is float
    if kind in ('param_huge', 'param_out_of_range'):
        return p.kind in (float, int) and (p.kind is float or any(_bounded(p)))
    if kind == 'param_bad_choice':
        return p.kind is str and bool(p.choices)
    if kind == 'param_blank_string':
        return p.kind is str and p.non_empty and not p.choices
    return True


def _bad_choice(rng: random.Random, choices: Tuple[str, ...]) -> str:
    """Return a string close to one of ``choices`` and none of them."""
    c = rng.choice(choices)
    near = [c.upper(), c + ' ', ' ' + c, c[:-1], c + c, '', 'none_of_these', '\u00e9' + c,
            'x' * 5000]
    return rng.choice([v for v in near if v not in choices])


def bad_parameter(rng: random.Random, p: ParamInfo, kind: str) -> ParameterValue:
    """Return a value of ``kind`` that ``p`` must refuse (``applies(kind, p)``)."""
    t = ParameterType
    if kind == 'param_invalid_type':
        return _value(rng.choice(INVALID_TYPES))
    if kind == 'param_wrong_type':
        wrong = [(t.PARAMETER_NOT_SET, None), (t.PARAMETER_BYTE_ARRAY, [b'\x01']),
                 (t.PARAMETER_DOUBLE_ARRAY, [1.0]), (t.PARAMETER_STRING_ARRAY, ['1']),
                 (t.PARAMETER_INTEGER_ARRAY, [1]), (t.PARAMETER_BOOL_ARRAY, [True])]
        if p.kind is not str:
            wrong.append((t.PARAMETER_STRING, 'true' if p.kind is bool else '1'))
        if p.kind is not bool:
            wrong.append((t.PARAMETER_BOOL, True))
        if p.kind in (str, bool):
            wrong += [(t.PARAMETER_INTEGER, 1), (t.PARAMETER_DOUBLE, 0.0)]
        if p.kind is int:
            wrong.append((t.PARAMETER_DOUBLE, float(max(p.lo, min(p.hi, 1))) + 0.5))
        return _value(*rng.choice(wrong))
    if kind == 'param_bad_choice':
        return _value(t.PARAMETER_STRING, _bad_choice(rng, p.choices))
    if kind == 'param_blank_string':
        return _value(t.PARAMETER_STRING, rng.choice(('', ' ', '\t', '   \n')))
    if kind == 'param_non_finite':
        return _value(t.PARAMETER_DOUBLE, rng.choice((math.inf, -math.inf, math.nan)))
    below, above = _bounded(p)
    if kind == 'param_huge':
        if p.kind is float:
            return _value(t.PARAMETER_DOUBLE, rng.choice((1e308, -1e308)))
        return _value(t.PARAMETER_INTEGER,
                      rng.choice([INT64_MAX] * above + [INT64_MIN] * below))
    # out of range: beyond the descriptor's closed range (an open bound shows as its limit)
    side = rng.choice([1] * above + [-1] * below)
    edge = p.hi if side > 0 else p.lo
    if p.kind is float:
        return _value(t.PARAMETER_DOUBLE,
                      edge + side * max(1.0, abs(edge)) * (0.01 + rng.random()))
    return _value(t.PARAMETER_INTEGER,
                  max(INT64_MIN, min(INT64_MAX, int(edge) + side * (1 + rng.randrange(1000)))))


def parameter_inputs(rng: random.Random,
                     params: List[ParamInfo]) -> Iterator[Tuple[str, bool, List[Parameter]]]:
    """
    Yield (kind, atomically, parameters) of bad values for ``params`` (without end).

    The kinds in rounds (each once per round, in a shuffled order), each on a parameter it
    applies to; one in four through ``set_parameters_atomically``. ``param_several``: from
    :data:`SEVERAL` bad values of other kinds in one request, on distinct parameters.
    """
    single = [k for k in PARAM_KINDS if k != 'param_several']
    while True:
        kinds = list(PARAM_KINDS)
        rng.shuffle(kinds)
        for kind in kinds:
            atomic = rng.random() < 0.25
            if kind == 'param_several':
                picked = rng.sample(params, min(len(params), rng.randint(*SEVERAL)))
                out = []
                for p in picked:
                    fits = [k for k in single if applies(k, p)]
                    out.append(_param(p.name, bad_parameter(rng, p, rng.choice(fits))))
                if len(out) >= 2:
                    yield kind, atomic, out
                continue
            fits = [p for p in params if applies(kind, p)]
            if fits:
                p = rng.choice(fits)
                yield kind, atomic, [_param(p.name, bad_parameter(rng, p, kind))]


def roots_inputs(rng: random.Random) -> Iterator[bytes]:
    """
    Yield serialized ``clip_roots`` messages that the planner must refuse, in turn by kind.

    Well-formed ones with bad content (no ids, more than it reads, duplicate or empty ids,
    one point, non-finite poses, rotations that are no unit quaternions, points not
    increasing in time), then bytes of a real message truncated, overwritten in places,
    grown in the middle or replaced by noise; a mutation that still parses is not sent.
    """
    ids = ['c0', 'c1', 'c2']
    poses = np.zeros((3, 30, 7))
    poses[..., 6] = 1.0
    poses[..., 0] = np.linspace(0.0, 1.0, 30)
    good = clip_roots_bytes(ids, poses, 10 ** 9, 30.0, 'world')
    at = good.index(len(ids).to_bytes(4, 'little'), 12)  # the id count, after the header

    def nan(p):
        p = p.copy()
        p[1, 3, 0] = math.nan
        return p

    def huge(p):
        p = p.copy()
        p[0, 0, 2] = math.inf
        return p

    def unnormed(p):
        p = p.copy()
        p[2, :, 3:] = 0.4  # norm 0.8
        return p
    built = [
        clip_roots_bytes([], poses[:0], 10 ** 9, 30.0, 'world'),
        clip_roots_bytes(['c0', 'c0', 'c2'], poses, 10 ** 9, 30.0, 'world'),
        clip_roots_bytes(['c0', '', 'c2'], poses, 10 ** 9, 30.0, 'world'),
        clip_roots_bytes(ids, poses[:, :1], 10 ** 9, 30.0, 'world'),
        clip_roots_bytes(ids, nan(poses), 10 ** 9, 30.0, 'world'),
        clip_roots_bytes(ids, huge(poses), 10 ** 9, 30.0, 'world'),
        clip_roots_bytes(ids, unnormed(poses), 10 ** 9, 30.0, 'world'),
        clip_roots_bytes(ids, poses, 10 ** 9, -30.0, 'world'),
        good[:at] + (MAX_CHARACTERS + 1).to_bytes(4, 'little') + good[at + 4:],
    ]
    yield from built
    yield from _mutated(rng, good, clip_roots_from_cdr)


def _mutated(rng: random.Random, good: bytes, parser: Callable[[bytes], Any]) -> Iterator[bytes]:
    """Yield ``good`` truncated, overwritten, grown or noise, where ``parser`` refuses it."""
    while True:
        data = bytearray(good)
        how = rng.randrange(4)
        if how == 0:
            data = data[:rng.randrange(len(data))]
        elif how == 1:
            for _ in range(rng.randint(1, 8)):
                data[rng.randrange(len(data))] = rng.randrange(256)
        elif how == 2:
            at = rng.randrange(len(data))
            data[at:at] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
        else:
            data = bytearray(rng.randrange(256) for _ in range(rng.randint(0, 200)))
        try:
            parser(bytes(data))
        except ValueError:
            yield bytes(data)


def _trajectory_bytes(names: List[str], rows, times_ns: List[int]) -> bytes:
    """
    Return a JointTrajectory's CDR bytes with any names, positions and times (bad ones too).

    ``rows``: an (F, k) array, or F 1-D rows of any lengths (a ragged trajectory).
    """
    w = CdrWriter()
    w.pack('iI', 4, 1, 0)
    w.string('world')
    w.uint32(len(names))
    for name in names:
        w.string(name)
    w.points(rows, times_ns, 3)
    return w.data()


def motion_inputs(rng: random.Random) -> Iterator[bytes]:
    """
    Yield serialized ``clip_motion`` messages that the visualizer must refuse, in turn by kind.

    Well-formed JointTrajectories with bad content (no names, names that are not 69 joints of
    a valid id in order, an id twice, more ids than a message may hold, points without one
    position per name, non-finite values, times not increasing, no points), then mutated
    bytes of a real message (as :func:`roots_inputs`).
    """
    ids = ['c0', 'c1']
    names = joint_state_names('c0/') + joint_state_names('c1/')
    rows = np.zeros((30, 2 * NUM_JOINT_STATES))
    times = [int(round(i * 1e9 / 30)) for i in range(30)]
    good = clip_motion_bytes(ids, rows.reshape(30, 2, -1), 10 ** 9, 30.0, 'world')
    nan, inf = rows.copy(), rows.copy()
    nan[3, 5] = math.nan
    inf[7, 70] = -math.inf
    swapped = list(names)
    swapped[3], swapped[4] = swapped[4], swapped[3]
    at = good.index((2 * NUM_JOINT_STATES).to_bytes(4, 'little'), 12)  # the name count
    yield from [
        _trajectory_bytes([], rows[:, :0], times),
        _trajectory_bytes(names[:100], rows[:, :100], times),
        _trajectory_bytes(['7-x' + n[2:] for n in names[:69]] + names[69:], rows, times),
        _trajectory_bytes(joint_state_names('/') + names[69:], rows, times),
        _trajectory_bytes(swapped, rows, times),
        _trajectory_bytes(names[:69] * 2, rows, times),
        _trajectory_bytes(names, rows[:, :-1], times),
        _trajectory_bytes(names, nan, times),
        _trajectory_bytes(names, inf, times),
        _trajectory_bytes(names, rows, times[::-1]),
        _trajectory_bytes(names, rows[:0], []),
        good[:at] + (NUM_JOINT_STATES * (MAX_IDS + 1)).to_bytes(4, 'little') + good[at + 4:],
    ]
    yield from _mutated(rng, good, clip_motion_from_cdr)


def character_inputs(rng: random.Random, leaf: str) -> Iterator[bytes]:
    """
    Yield serialized ``joint_states`` or ``trajectory`` messages of one character, all bad.

    Endless, in turn by kind, with the joint, the count and the value drawn from ``rng``: a
    JointState with too few or too many positions, names that are not the character's (one
    replaced, another character's, one twice, none), a non-finite position; a
    JointTrajectory with another character's or a permuted name, no points, a point without
    69 positions, a non-finite value, times that go back. Each is built as a message and
    serialized (the visualizer's subscriptions are typed; the middleware reads the bytes).
    """
    names = _character_names()
    other = joint_state_names('c2/')
    n = NUM_JOINT_STATES
    while True:
        j = rng.randrange(n)
        bad = rng.choice((math.nan, math.inf, -math.inf))
        if leaf == 'joint_states':
            values = [rng.uniform(-1.0, 1.0) for _ in range(n)]
            wrong = list(names)
            wrong[j] = rng.choice(('', 'pelvis_tx', other[j], names[(j + 1) % n]))
            poisoned = list(values)
            poisoned[j] = bad
            count = rng.choice((0, 1, n - 1, n + 1, 2 * n))  # positions: never 69
            for msg_names, positions in (
                    (names[:count], (values * 2)[:count]),
                    (wrong, values), (other, values), ([], values), (names, poisoned)):
                msg = JointState(name=msg_names, position=positions)
                msg.header.frame_id = 'world'
                yield serialize_message(msg)
        else:
            rows = np.array([[rng.uniform(-1.0, 1.0) for _ in range(n)] for _ in range(30)])
            times = [int(round(i * 1e9 / 30)) for i in range(30)]
            poisoned = rows.copy()
            poisoned[rng.randrange(30), j] = bad
            back = list(times)
            k = rng.randrange(1, 30)
            back[k] = back[k - 1] - rng.randint(1, 10 ** 7)
            swapped = list(names)
            swapped[j], swapped[(j + 1) % n] = swapped[(j + 1) % n], swapped[j]
            ragged = list(rows)  # one point of 0, 1, 68 or 70 positions
            ragged[rng.randrange(30)] = np.zeros(rng.choice((0, 1, n - 1, n + 1)))
            yield from [_trajectory_bytes(other, rows, times),
                        _trajectory_bytes(swapped, rows, times),
                        _trajectory_bytes(names, rows[:0], []),
                        _trajectory_bytes(names, poisoned, times),
                        _trajectory_bytes(names, rows, back),
                        _trajectory_bytes(names, ragged, times)]


def topic_texts(rng: random.Random, topic: str) -> Iterator[Any]:
    """
    Yield the texts to send on ``topic``: bad by construction, then generated ones it refuses.

    (The serialized messages of :func:`roots_inputs` or :func:`motion_inputs` on a topic that
    is not a String one.)

    First :data:`fuzz.LIMIT_TEXTS` (beyond the limits of every kind: sent whatever the parser
    says, so that a parser that takes one shows as an unrefused message), then the texts of
    :func:`fuzz.fuzz_texts` that the topic's parser refuses and a ROS string carries as they are.
    """
    leaf = topic.rsplit('/', 1)[-1]
    if topic == topics.character(FUZZED_CHARACTER, leaf):
        yield from character_inputs(rng, leaf)
        return
    parser, _, kind = TOPICS[topic]
    if kind is not String:
        yield from (motion_inputs if topic == topics.CLIP_MOTION else roots_inputs)(rng)
        return
    yield from fuzz.LIMIT_TEXTS
    for text in fuzz.fuzz_texts(rng):
        if '\x00' in text:
            continue  # a ROS string ends at a NUL: not the text that was checked
        try:
            text.encode('utf-8')
        except UnicodeEncodeError:
            continue  # no ROS string holds it (rclpy refuses it before sending)
        try:
            parser(text)
        except ValueError:
            yield text
