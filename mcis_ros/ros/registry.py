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
Per-character ROS entities that follow a wanted set: joins and leaves by set difference.

Every node that keeps something per character (publishers, subscriptions, their state) holds
a :class:`CharacterRegistry`: ``sync(wanted)`` takes ``{id: key}`` (the key says what the
handle depends on, such as the virtual flag that picks the topic), creates a handle with the
factory for each new id, ``close()``-s the handle of each id that is no longer wanted, and
treats a changed key as a leave plus a join. Leaves go first, so that a topic is never served
twice. As ROS4HRI's ``_update_trackers``; teardown proven in test/ros/test_registry.py.
"""

from typing import Callable, Dict, Generic, Hashable, Iterable, Iterator, List, Mapping, \
    Optional, Tuple, TypeVar

H = TypeVar('H')


def forget_destroyed(node) -> int:
    """
    Drop the references to destroyed entities from ``node``'s default callback group.

    rclpy's callback groups keep a weak reference to every subscription, timer, client and
    service ever added to them, also once it is destroyed and gone (ros2/rclpy#1356, open):
    a node that creates and destroys per-character subscriptions grows by one dead
    reference for each (with the set's own slot; docs/reliability.md, "Churn"). Call after
    destroying entities; a reference whose entity the executor still holds is dropped by a
    later call. Returns how many were dropped. Never loses an entity added meanwhile by
    another thread: the dead ones are discarded one by one from the live set.
    """
    group = node.default_callback_group
    entities = getattr(group, 'entities', None)
    if not isinstance(entities, set):
        return 0  # another rclpy's layout: nothing to do
    dead = [ref for ref in list(entities) if ref() is None]
    for ref in dead:
        entities.discard(ref)
    return len(dead)


def newest_keys(clips: Iterable[Mapping[str, Hashable]]) -> Dict[str, Hashable]:
    """
    Return ``{id: key}`` of every character of ``clips`` (oldest first).

    The newest clip that has a character decides its key: the wanted set of a node that keeps
    something per character while the clips from the playing one on are queued.
    """
    wanted: Dict[str, Hashable] = {}
    for clip in clips:
        wanted.update(clip)
    return wanted


class CharacterRegistry(Generic[H]):
    """Handles per character id, created by ``factory(id, key)`` and closed on removal."""

    def __init__(self, factory: Callable[[str, Hashable], H],
                 on_error: Optional[Callable[[str, Exception], None]] = None):
        """
        Keep handles made by ``factory``; each has a ``close()``.

        With ``on_error``, a factory that raises for an id (say, one that makes no topic name)
        is reported as ``on_error(id, exception)`` and the id stays out; without, it raises.
        """
        self.factory = factory
        self.on_error = on_error
        self._handles: Dict[str, H] = {}
        self._keys: Dict[str, Hashable] = {}

    def sync(self, wanted: Mapping[str, Hashable]) -> Tuple[List[str], List[str]]:
        """Make the handles follow ``wanted`` ({id: key}); return (added, removed) ids, sorted."""
        removed = sorted(c for c in self._handles
                         if c not in wanted or self._keys[c] != wanted[c])
        for cid in removed:
            self._drop(cid)
        added = []
        for cid in sorted(c for c in wanted if c not in self._handles):
            try:
                handle = self.factory(cid, wanted[cid])
            except Exception as exc:  # noqa: B902 - the caller decides what a bad id is
                if self.on_error is None:
                    raise
                self.on_error(cid, exc)
                continue
            self._handles[cid] = handle
            self._keys[cid] = wanted[cid]
            added.append(cid)
        return added, removed

    def _drop(self, cid: str) -> None:
        handle = self._handles.pop(cid)
        del self._keys[cid]
        handle.close()

    def close_all(self) -> None:
        """Close every handle."""
        for cid in sorted(self._handles):
            self._drop(cid)

    def key(self, cid: str) -> Hashable:
        """Return the key the handle of ``cid`` was made for (KeyError if none)."""
        return self._keys[cid]

    def get(self, cid: str, default: Optional[H] = None) -> Optional[H]:
        """Return the handle of ``cid``, or ``default``."""
        return self._handles.get(cid, default)

    def __getitem__(self, cid: str) -> H:
        return self._handles[cid]

    def __contains__(self, cid: object) -> bool:
        return cid in self._handles

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._handles))

    def __len__(self) -> int:
        return len(self._handles)

    def items(self) -> List[Tuple[str, H]]:
        """Return (id, handle) pairs (a list: safe while the registry changes)."""
        return list(self._handles.items())

    def values(self) -> List[H]:
        """Return the handles (a list)."""
        return list(self._handles.values())
