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
A little-endian plain-CDR writer, and a strict reader, for messages whose big arrays are numpy's.

rclpy converts a message field by field into C structures before it serializes it; for a
MarkerArray of some 200 markers and 5000 points that is most of the visualizer's time. This
writer appends the CDR encoding (the encapsulation header ``00 01 00 00``, then each field
aligned to its size relative to the payload) straight into one buffer: point arrays as one
``tobytes()`` each. Fields the caller does not write itself are written generically from a
message instance, by the type's own field list (``get_fields_and_field_types``), so the same
code follows the message definitions of the installed distribution. What a caller writes by
hand must be checked against rclpy once (``mcis_ros.ros.markers`` does, field by field).

:class:`CdrReader` reads received bytes back field by field (the raw subscriptions of
``clip_roots`` and ``clip_motion``), every refusal a ``wire.MessageError`` of the message's
kind: no rclpy message of thousands of elements is built.
"""

import functools
import struct
from typing import Callable, List, Sequence, Tuple

from mcis_ros.core.interaction.wire import MessageError
import numpy as np

ENCAPSULATION = b'\x00\x01\x00\x00'  # little-endian plain CDR
NS_PER_S = 1_000_000_000

_PRIMITIVES = {
    'boolean': ('?', 1), 'octet': ('B', 1), 'char': ('B', 1), 'byte': ('B', 1),
    'uint8': ('B', 1), 'int8': ('b', 1), 'uint16': ('H', 2), 'int16': ('h', 2),
    'uint32': ('I', 4), 'int32': ('i', 4), 'uint64': ('Q', 8), 'int64': ('q', 8),
    'float': ('f', 4), 'double': ('d', 8)}


def encoded_string(text: str) -> bytes:
    """Return a CDR string (uint32 length with the NUL, the UTF-8 bytes, NUL), unaligned."""
    data = text.encode('utf-8') + b'\x00'
    return struct.pack('<I', len(data)) + data


@functools.lru_cache(maxsize=None)
def fields(cls) -> List[Tuple[str, str]]:
    """Return ``[(name, type)]`` of a message class, in wire order."""
    return list(cls.get_fields_and_field_types().items())


class ChunkCache:
    """
    The bytes of constant runs (:meth:`CdrWriter.chunk`), kept while they are used.

    Two generations: a lookup finds the current one, then the previous one (and moves the
    entry up); :meth:`tick` (once per message) makes the current generation the previous one
    every ``generation`` messages and drops the older one. An entry unused for two
    generations is gone, so the cache holds what recent messages used, whatever came and
    went before (characters that left, groups re-formed: docs/reliability.md, "Churn").
    """

    def __init__(self, generation: int = 30):
        if generation < 1:
            raise ValueError(f'generation {generation}: at least 1 message')
        self.generation = int(generation)
        self._new: dict = {}
        self._old: dict = {}
        self._ticks = 0

    def get(self, key):
        data = self._new.get(key)
        if data is None:
            data = self._old.pop(key, None)
            if data is not None:
                self._new[key] = data
        return data

    def __setitem__(self, key, data: bytes) -> None:
        self._new[key] = data

    def __len__(self) -> int:
        return len(self._new) + len(self._old)

    def tick(self) -> None:
        """Count one message; start a new generation every ``generation`` of them."""
        self._ticks += 1
        if self._ticks >= self.generation:
            self._old, self._new, self._ticks = self._new, {}, 0


def point_times_ns(frames: int, fps: float) -> List[int]:
    """Return each point's time_from_start in ns (as conversions.joint_trajectory rounds it)."""
    return [int(round(i * NS_PER_S / fps)) for i in range(frames)]


class CdrWriter:
    """Appends CDR-encoded values to one buffer; :meth:`data` returns the message bytes."""

    def __init__(self):
        self.buf = bytearray(ENCAPSULATION)

    def align(self, size: int) -> None:
        pad = -(len(self.buf) - 4) % size
        if pad:
            self.buf += bytes(pad)

    def pack(self, fmt: str, size: int, *values) -> None:
        """Append ``values`` as ``struct`` format ``fmt``, aligned to ``size`` bytes."""
        self.align(size)
        self.buf += struct.pack('<' + fmt, *values)

    def uint32(self, value: int) -> None:
        self.pack('I', 4, value)

    def string(self, text: str) -> None:
        self.align(4)
        self.buf += encoded_string(text)

    def structs(self, array: np.ndarray, dtype: str, size: int) -> None:
        """Append a sequence of fixed-size records, one row of an (M, k) array each."""
        array = np.ascontiguousarray(array, dtype=dtype)
        self.uint32(len(array))
        if array.size:
            self.align(size)
            self.buf += array.tobytes()

    def points(self, rows, times_ns: Sequence[int], empty: int) -> None:
        """
        Append the points of a trajectory message (``JointTrajectory``, ``MultiDOF...``).

        Point i: ``rows[i]`` as its first sequence of float64 records (positions: a 1-D row;
        a MultiDOF point's transforms: an (N, 7) array), then ``empty`` empty sequences (the
        velocities ... it leaves out), then ``time_from_start`` of ``times_ns[i]``.
        """
        self.uint32(len(times_ns))
        for row, t_ns in zip(rows, times_ns):
            self.structs(row, '<f8', 8)
            for _ in range(empty):
                self.uint32(0)
            self.pack('iI', 4, t_ns // NS_PER_S, t_ns % NS_PER_S)

    def value(self, type_name: str, value) -> None:
        """Append one field's value of ROS type ``type_name`` (generic, field by field)."""
        if type_name in _PRIMITIVES:
            fmt, size = _PRIMITIVES[type_name]
            self.pack(fmt, size, value)
        elif type_name.startswith('sequence<'):
            inner = type_name[len('sequence<'):-1].split(',')[0].strip()
            self.uint32(len(value))
            self._elements(inner, value)
        elif type_name.endswith(']'):
            self._elements(type_name[:type_name.index('[')], value)
        elif type_name.startswith('string'):
            self.string(value)
        elif '/' in type_name:
            self.message(value)
        else:
            raise ValueError(f'CDR writer: unsupported type {type_name!r}')

    def _elements(self, inner: str, values) -> None:
        if inner in _PRIMITIVES:
            if len(values):
                fmt, size = _PRIMITIVES[inner]
                self.pack(f'{len(values)}{fmt}', size, *values)
        else:
            for v in values:
                self.value(inner, v)

    def chunk(self, key, cache, write: Callable[..., None], *args) -> None:
        """
        Append what ``write(writer, *args)`` appends, through ``cache``.

        For constant fields: their bytes depend only on the values and on the offset mod 8
        (the largest alignment), so they are written once per key and offset.
        """
        at = (len(self.buf) - 4) % 8
        data = cache.get((key, at))
        if data is None:
            sub = CdrWriter()
            sub.buf += bytes(at)
            write(sub, *args)
            data = cache[(key, at)] = bytes(sub.buf[4 + at:])
        self.buf += data

    def message(self, msg) -> None:
        """Append every field of ``msg`` by its type's field list."""
        for name, type_name in fields(type(msg)):
            self.value(type_name, getattr(msg, name))

    def data(self) -> bytes:
        return bytes(self.buf)


class CdrReader:
    """Reads plain CDR (XCDR1) fields in order, aligned from the payload's start."""

    def __init__(self, data: bytes, kind: str):
        self.kind = kind
        if len(data) < 4 or data[:2] not in (b'\x00\x01', b'\x00\x00'):
            raise self.bad('not plain CDR (encapsulation)', bytes(data[:2]).hex() or 'missing')
        self.data = memoryview(data)
        self.order = '<' if data[1] == 1 else '>'
        self.at = 4

    def bad(self, reason: str, detail: str = '') -> MessageError:
        """Return the refusal of this message (raise it)."""
        return MessageError(self.kind, reason, detail)

    def _take(self, size: int, align: int) -> int:
        self.at += -(self.at - 4) % align
        start, self.at = self.at, self.at + size
        if size < 0 or self.at > len(self.data):
            raise self.bad('message truncated')
        return start

    def uint32(self) -> int:
        start = self._take(4, 4)
        return struct.unpack_from(self.order + 'I', self.data, start)[0]

    def time_ns(self) -> int:
        """Return a builtin_interfaces Time or Duration (int32 sec, uint32 nanosec) in ns."""
        start = self._take(8, 4)
        sec, nsec = struct.unpack_from(self.order + 'iI', self.data, start)
        return sec * NS_PER_S + nsec

    def string(self) -> str:
        size = self.uint32()
        start = self._take(size, 1)
        raw = bytes(self.data[start:self.at])
        if not raw or raw[-1] != 0:
            raise self.bad('malformed string')
        return raw[:-1].decode('utf-8', errors='replace')

    def doubles(self, count: int) -> np.ndarray:
        start = self._take(8 * count, 8 if count else 1)
        return np.frombuffer(self.data, self.order + 'f8', count, start)
