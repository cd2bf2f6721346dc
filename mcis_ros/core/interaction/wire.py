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
Strict readers of the graph's text messages: one parser per message kind, all checks here.

Every message a node receives is parsed by its kind's parser before anything uses it: the
decisions (:func:`parse_decisions`), the tracked list (:func:`parse_tracked`), the skeletons
(:func:`parse_skeletons`), and through the
readers of this module the scene snapshot and the rebalance plan (``balance.SceneSnapshot``,
``balance.RebalancePlan``). A parser returns a valid object or raises :class:`MessageError`
(a ValueError) with the reason, and nothing else: a JSON object at the top, integers that
are JSON integers in range (a clip below 2**31), finite numbers within
:data:`MAX_COORDINATE_M`, ids per the id rule (``ids.py``), at most :data:`ids.MAX_IDS` ids in
a message, no NaN or Infinity literal, no nesting deeper than the interpreter's recursion limit.
The nodes drop a failing message and count it by its reason (:class:`Rejections`) on
``/diagnostics``. Plain Python: no ROS here.
"""

import json
import math
import re
from typing import Any, Dict, List, Mapping, Optional, Tuple

from mcis_ros.core.interaction.ids import id_problem, MAX_IDS, MAX_REAL_CHARACTERS
from mcis_ros.core.motion.skeleton import NUM_JOINTS
import numpy as np

MAX_CLIP = 2 ** 31 - 1          # clip indices, cluster ids and ranks are in [0, MAX_CLIP]
MAX_COORDINATE_M = 1.0e6        # |x|, |z| of a position in a message (m)
MAX_TEXT = 4_000_000            # characters of one message
MAX_OFFSET_M = 10.0             # |x|, |y|, |z| of a bone offset in a skeletons message (m)
MAX_REASONS = 32                # distinct reasons counted per node (the rest: 'other')
_INT_KEY = re.compile(r'0|[1-9][0-9]{0,9}')


class MessageError(ValueError):
    """A message that its parser refuses; ``reason`` says what is wrong, without values."""

    def __init__(self, kind: str, reason: str, detail: str = ''):
        super().__init__(f'{kind}: {reason}' + (f' ({detail[:200]})' if detail else ''))
        self.kind = kind
        self.reason = reason


def _no_constant(name: str) -> Any:
    raise ValueError(f'{name} is not a number')


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError('number out of range')
    return value


def _integer(text: str) -> int:
    if len(text.lstrip('-')) > 19:
        raise ValueError('integer out of range')
    return int(text)


def load_object(kind: str, text: Any) -> Dict[str, Any]:
    """Return the JSON object of a message; MessageError if it is not one."""
    if not isinstance(text, str):
        raise MessageError(kind, 'not text')
    if len(text) > MAX_TEXT:
        raise MessageError(kind, f'longer than {MAX_TEXT} characters')
    try:
        value = json.loads(text, parse_constant=_no_constant, parse_float=_finite,
                           parse_int=_integer)
    except RecursionError:
        raise MessageError(kind, 'nested too deeply') from None
    except ValueError as exc:  # json.JSONDecodeError too
        raise MessageError(kind, 'not JSON', str(exc)) from None
    if not isinstance(value, dict):
        raise MessageError(kind, 'not a JSON object', type(value).__name__)
    return value


class Reader:
    """Typed access to the fields of one message; every refusal is a MessageError."""

    def __init__(self, kind: str):
        self.kind = kind

    def fail(self, reason: str, detail: str = '') -> MessageError:
        """Return the error of a field (raise it)."""
        return MessageError(self.kind, reason, detail)

    def field(self, obj: Mapping[str, Any], key: str, default: Any = ...) -> Any:
        """Return ``obj[key]`` (``default`` if given and missing)."""
        if not isinstance(obj, dict):
            raise self.fail(f'{key}: not inside an object')
        if key not in obj:
            if default is ...:
                raise self.fail(f'{key}: missing')
            return default
        return obj[key]

    def obj(self, value: Any, name: str, most: int = MAX_IDS) -> Dict[str, Any]:
        """Return ``value`` if it is an object of at most ``most`` keys."""
        if not isinstance(value, dict):
            raise self.fail(f'{name}: not an object')
        if len(value) > most:
            raise self.fail(f'{name}: more than {most} entries')
        return value

    def seq(self, value: Any, name: str, most: int = MAX_IDS,
            length: Optional[int] = None) -> List[Any]:
        """Return ``value`` if it is a list of at most ``most`` (exactly ``length``) items."""
        if not isinstance(value, list):
            raise self.fail(f'{name}: not a list')
        if len(value) > most or (length is not None and len(value) != length):
            raise self.fail(f'{name}: must have {length if length is not None else most}'
                            f'{"" if length is not None else " items at most"}')
        return value

    def integer(self, value: Any, name: str, lo: int = 0, hi: int = MAX_CLIP) -> int:
        """Return ``value`` if it is an int, not a bool, from ``lo`` to ``hi``."""
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise self.fail(f'{name}: not an integer in [{lo}, {hi}]', repr(value)[:40])
        return value

    def key_integer(self, key: str, name: str) -> int:
        """Return an object key that spells an integer in [0, MAX_CLIP]."""
        if not _INT_KEY.fullmatch(key) or int(key) > MAX_CLIP:
            raise self.fail(f'{name}: key not an integer in [0, {MAX_CLIP}]', key[:40])
        return int(key)

    def number(self, value: Any, name: str, bound: float = MAX_COORDINATE_M) -> float:
        """Return ``value`` as a float if it is a finite number within [-bound, bound]."""
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not abs(value) <= bound:
            raise self.fail(f'{name}: not a number in [-{bound:g}, {bound:g}]',
                            repr(value)[:40])
        return float(value)

    def boolean(self, value: Any, name: str) -> bool:
        """Return ``value`` if it is true or false."""
        if not isinstance(value, bool):
            raise self.fail(f'{name}: not true or false')
        return value

    def char_id(self, value: Any, name: str) -> str:
        """Return ``value`` if it is a valid character id (``ids.py``)."""
        why = id_problem(value)
        if why is not None:
            raise self.fail(f'{name}: not a valid id', why)
        return value

    def ids(self, value: Any, name: str, most: int = MAX_IDS,
            length: Optional[int] = None) -> Tuple[str, ...]:
        """Return a list of distinct valid ids as a tuple."""
        out = tuple(self.char_id(c, name) for c in self.seq(value, name, most, length))
        if len(set(out)) != len(out):
            raise self.fail(f'{name}: an id twice')
        return out


def parse_decisions(text: Any) -> Tuple[int, Dict[int, int]]:
    """Return (clip, {cluster id: pairing index}) of a decisions message; MessageError if bad."""
    r = Reader('decisions')
    d = load_object(r.kind, text)
    clip = r.integer(r.field(d, 'clip'), 'clip')
    policy = r.field(d, 'policy', '')
    if not isinstance(policy, str) or len(policy) > 64:
        raise r.fail('policy: not a string of 64 characters at most')
    out = {}
    for key, value in r.obj(r.field(d, 'decisions'), 'decisions').items():
        out[r.key_integer(key, 'decisions')] = r.integer(value, 'decisions: pairing index',
                                                         0, 2)
    return clip, out


def parse_tracked(text: Any) -> List[str]:
    """Return the ids of a tracked list (space-separated, distinct); MessageError if bad."""
    r = Reader('tracked')
    if not isinstance(text, str):
        raise r.fail('not text')
    if len(text) > MAX_REAL_CHARACTERS * 80:
        raise r.fail('too long')
    return list(r.ids(text.split(), 'ids', MAX_REAL_CHARACTERS))


def skeletons_text(offsets: Mapping[str, np.ndarray]) -> str:
    """
    Return the skeletons message of ``{id: (22, 3) rest offsets}`` (m, the motion frame).

    ``{"skeletons": {"<id>": [[x, y, z], ...]}}``, each offset to 0.1 mm (the URDF's
    precision); :func:`parse_skeletons` reads it.
    """
    return json.dumps({'skeletons': {
        cid: np.round(np.asarray(o, dtype=np.float64), 4).tolist()
        for cid, o in offsets.items()}}, separators=(',', ':'))


def parse_skeletons(text: Any) -> Dict[str, np.ndarray]:
    """Return ``{id: (22, 3) offsets}`` of a skeletons message; MessageError if it is bad."""
    r = Reader('skeletons')
    d = load_object(r.kind, text)
    out = {}
    for cid, rows in r.obj(r.field(d, 'skeletons'), 'skeletons').items():
        r.char_id(cid, 'skeletons')
        rows = r.seq(rows, 'skeletons: offsets', length=NUM_JOINTS)
        out[cid] = np.array([[r.number(v, 'skeletons: offset', MAX_OFFSET_M)
                              for v in r.seq(row, 'skeletons: offset', length=3)]
                             for row in rows])
    return out


class Rejections:
    """Messages a node dropped, counted by kind and reason (for its ``/diagnostics``)."""

    def __init__(self):
        self.total = 0
        self.by_reason: Dict[str, int] = {}

    def count(self, exc: ValueError, kind: str = 'message') -> str:
        """Count one dropped message (of ``kind`` unless a MessageError says); return its key."""
        key = f'{exc.kind}: {exc.reason}' if isinstance(exc, MessageError) else \
            f'{kind}: malformed'
        if key not in self.by_reason and len(self.by_reason) >= MAX_REASONS:
            key = 'other'
        self.total += 1
        self.by_reason[key] = self.by_reason.get(key, 0) + 1
        return key

    def values(self) -> Dict[str, int]:
        """Return ``{'dropped: <kind>: <reason>': count}`` of every reason seen."""
        return {f'dropped: {k}': n for k, n in sorted(self.by_reason.items())}
