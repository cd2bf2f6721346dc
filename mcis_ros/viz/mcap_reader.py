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
Recorded visualizer markers (MCAP) back to a ``MotionSequence``, for ``mcis render``.

The recording (``ros2 bag record -s mcap /mcis/markers``, or any MCAP writer with the ``ros2``
profile) is decoded with ``mcap`` + ``mcap_ros2`` alone: no ROS installation is needed. Each
MarkerArray is applied to the set of live markers as RViz does (ADD/MODIFY replaces a
(ns, id), DELETE removes it, DELETEALL clears everything, ``lifetime`` expires), and the
live set after each message is read with ``marker_layout``: a character per joints (or bones)
marker, its id and partner from the marker's tag, virtual from the namespace, clusters from
the outline markers. Points are REP-103 and go back to the motion frame through
``frames.from_rep103``.

The frame rate is that of the messages (median stamp interval); the sequence is sampled on a
regular grid at that rate, each frame showing the last message at or before its time. A new
clip starts wherever the set of characters, the partners or the clusters change.
"""

from dataclasses import dataclass
from pathlib import Path
import struct
from typing import Dict, Iterator, List, Optional, Tuple

from mcis_ros.core.motion.frames import from_rep103
from mcis_ros.core.motion.sequence import MotionSequence, SequenceError
from mcis_ros.core.motion.skeleton import NUM_JOINTS, Skeleton
from mcis_ros.viz import marker_layout as layout
import numpy as np

MARKER_ARRAY = 'visualization_msgs/msg/MarkerArray'
DEFAULT_FPS = 15.0
ADD, DELETE, DELETEALL = 0, 2, 3


class McapReadError(ValueError):
    """The file is not a readable MCAP of visualizer markers; the message says why."""


@dataclass
class _Character:
    joints: np.ndarray          # (22, 3) REP-103
    partner: Optional[str]
    virtual: bool
    slot: int


@dataclass
class _Frame:
    t_ns: int
    characters: Dict[str, _Character]
    clusters: Dict[int, Tuple[str, ...]]


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _points(marker) -> np.ndarray:
    return np.array([(p.x, p.y, p.z) for p in marker.points], dtype=np.float64).reshape(-1, 3)


def _frame(live: Dict[Tuple[str, int], object], t_ns: int) -> _Frame:
    """Read characters and clusters off the live markers."""
    chars: Dict[str, _Character] = {}
    clusters: Dict[int, Tuple[str, ...]] = {}
    # Joints markers first, so that a bones marker only fills in what has no joints marker.
    order = sorted(live.items(), key=lambda kv: kv[0][0] not in layout.JOINT_NAMESPACES)
    for (ns, mid), m in order:
        try:
            if ns in layout.JOINT_NAMESPACES or ns in layout.BONE_NAMESPACES:
                cid, partner = layout.parse_tag(m.text)
                if cid in chars:
                    continue
                pts = _points(m)
                if ns in layout.JOINT_NAMESPACES:
                    if pts.shape != (NUM_JOINTS, 3):
                        raise ValueError(f'{NUM_JOINTS} points expected')
                    joints = pts
                else:
                    joints = layout.joints_from_bone_points(pts)
                chars[cid] = _Character(joints, partner, ns in layout.VIRTUAL_NAMESPACES, mid)
            elif ns == layout.NS_CLUSTERS:
                clusters[int(mid)] = tuple(str(m.text).split())
        except ValueError:
            continue  # not one of ours: drawn by RViz, ignored here
    return _Frame(t_ns, chars, clusters)


def _why(exc: Exception) -> str:
    return str(exc) or type(exc).__name__


def _open(path: Path):
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    try:
        stream = open(path, 'rb')
    except OSError as exc:
        raise McapReadError(f'{path}: cannot open ({exc})') from exc
    try:
        return stream, make_reader(stream, decoder_factories=[DecoderFactory()]), McapError
    except (McapError, OSError, struct.error, ValueError, EOFError) as exc:
        stream.close()
        raise McapReadError(f'{path}: not a readable MCAP file ({_why(exc)})') from exc


def _choose_topic(reader, topic: Optional[str], path: Path) -> str:
    summary = reader.get_summary()
    if summary is None:
        return topic or layout.TOPIC
    schemas = summary.schemas
    found = sorted(ch.topic for ch in summary.channels.values()
                   if ch.schema_id in schemas and schemas[ch.schema_id].name == MARKER_ARRAY)
    if topic is not None:
        if topic not in found:
            raise McapReadError(f'{path}: no MarkerArray topic {topic!r} (has: '
                                f'{", ".join(found) or "none"})')
        return topic
    if layout.TOPIC in found:
        return layout.TOPIC
    if len(found) == 1:
        return found[0]
    raise McapReadError(f'{path}: no {layout.TOPIC} MarkerArray topic (MarkerArray topics: '
                        f'{", ".join(found) or "none"})')


def read_frames(path, topic: Optional[str] = None) -> Iterator[_Frame]:
    """Yield the scene after each MarkerArray message of ``topic`` (in log-time order)."""
    path = Path(path)
    stream, reader, mcap_error = _open(path)
    try:
        try:
            topic = _choose_topic(reader, topic, path)
            messages = reader.iter_decoded_messages(topics=[topic])
            live: Dict[Tuple[str, int], object] = {}
            expiry: Dict[Tuple[str, int], int] = {}
            for _schema, _channel, message, array in messages:
                stamps = [_stamp_ns(m.header.stamp) for m in array.markers]
                t_ns = max(stamps) if stamps and max(stamps) > 0 else int(message.log_time)
                for m in array.markers:
                    key = (str(m.ns), int(m.id))
                    if m.action == DELETEALL:
                        if m.ns:
                            for k in [k for k in live if k[0] == m.ns]:
                                del live[k]
                        else:
                            live.clear()
                    elif m.action == DELETE:
                        live.pop(key, None)
                    elif m.action == ADD:
                        live[key] = m
                        life = _stamp_ns(m.lifetime)
                        expiry[key] = t_ns + life if life > 0 else -1
                for k in [k for k in live if 0 <= expiry.get(k, -1) < t_ns]:
                    del live[k]
                yield _frame(live, t_ns)
        except McapReadError:
            raise
        except (mcap_error, OSError, struct.error, EOFError, KeyError, AttributeError,
                ValueError) as exc:
            raise McapReadError(f'{path}: not a readable MCAP of markers ({_why(exc)})') \
                from exc
    finally:
        stream.close()


def read_marker_mcap(path, topic: Optional[str] = None) -> MotionSequence:
    """Return the sequence drawn by a recording of the visualizer's markers."""
    path = Path(path)
    frames = list(read_frames(path, topic))
    drawn = [i for i, f in enumerate(frames) if f.characters]
    if not drawn:
        raise McapReadError(f'{path}: no character markers on '
                            f'{topic or layout.TOPIC} ({len(frames)} messages)')
    frames = frames[drawn[0]:drawn[-1] + 1]     # from the first to the last drawn character
    times = np.array([f.t_ns for f in frames], dtype=np.int64)
    order = np.argsort(times, kind='stable')
    frames = [frames[i] for i in order]
    times = times[order]
    steps = np.diff(times)
    steps = steps[steps > 0]
    fps = 1e9 / float(np.median(steps)) if steps.size else DEFAULT_FPS
    count = int(np.floor((times[-1] - times[0]) * fps / 1e9 + 0.5)) + 1
    grid = times[0] + np.round(np.arange(count) * 1e9 / fps).astype(np.int64)
    pick = np.clip(np.searchsorted(times, grid, side='right') - 1, 0, len(frames) - 1)
    sampled = [frames[i] for i in pick]

    first_seen: Dict[str, Tuple[int, int]] = {}
    for t, f in enumerate(sampled):
        for cid, ch in f.characters.items():
            first_seen.setdefault(cid, (t, ch.slot))
    ids = sorted(first_seen, key=lambda c: first_seen[c])
    col = {c: i for i, c in enumerate(ids)}
    n_chars, n_frames = len(ids), len(sampled)
    pos = np.full((n_chars, n_frames, NUM_JOINTS, 3), np.nan)
    present = np.zeros((n_frames, n_chars), bool)
    partner = np.full((n_frames, n_chars), -1, np.int64)
    cluster = np.full((n_frames, n_chars), -1, np.int64)
    virtual = np.zeros(n_chars, bool)
    for t, f in enumerate(sampled):
        for cid, ch in f.characters.items():
            i = col[cid]
            pos[i, t] = from_rep103(ch.joints)
            present[t, i] = True
            virtual[i] |= ch.virtual
            if ch.partner in f.characters:
                partner[t, i] = col[ch.partner]
        for k, members in f.clusters.items():
            for c in members:
                if c in f.characters:
                    cluster[t, col[c]] = k
    rows = np.concatenate([present, partner, cluster], axis=1)
    change = np.flatnonzero(np.any(rows[1:] != rows[:-1], axis=1)) + 1
    starts = np.concatenate([[0], change]).astype(np.int64)
    offsets = []
    for i in range(n_chars):
        seen = present[:, i]
        offsets.append(Skeleton.from_positions(pos[i, seen]).offsets_m)
        # Hold the nearest drawn pose where the character is absent (it is not drawn there).
        idx = np.where(seen, np.arange(n_frames), -1)
        idx = np.maximum.accumulate(idx)
        first = int(np.argmax(seen))
        idx[idx < 0] = first
        pos[i] = pos[i, idx]
    try:
        return MotionSequence(
            positions=pos, fps=fps, character_ids=ids, virtual=virtual,
            skeleton_offsets=np.stack(offsets), clip_starts=starts, partners=partner[starts],
            clusters=cluster[starts], active=present[starts],
            meta={'source': 'mcap', 'name': path.stem, 'messages': len(frames)})
    except SequenceError as exc:
        raise McapReadError(f'{path}: {exc}') from exc


__all__: List[str] = ['McapReadError', 'read_frames', 'read_marker_mcap']
