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
Character ids: the one rule for every id that names a character (real or virtual).

An id becomes a ROS name token (``characters/<id>/joint_states``, ``<id>/pelvis`` frames), so it
follows the ROS 2 rules for a token (design.ros2.org, topic and service names): ASCII letters,
digits and underscores, starting with a letter, without a repeated or trailing underscore; and
at most :data:`MAX_ID_LENGTH` characters. Uniqueness among the real and virtual characters is
the scene's check (``InteractionScene.add_character``). Plain Python: no ROS here.
"""

import re
from typing import Any, Optional

MAX_ID_LENGTH = 64
MAX_REAL_CHARACTERS = 1024   # the most real characters a scene (and a tracked list) may hold
MAX_IDS = 4096               # the most ids (real and virtual) in one message
_TOKEN = re.compile(r'[A-Za-z](?:_?[A-Za-z0-9])*')


def id_problem(value: Any) -> Optional[str]:
    """Return why ``value`` is not a character id (``id must ...``), or None if it is one."""
    if not isinstance(value, str):
        kind = 'integer' if isinstance(value, int) and not isinstance(value, bool) else \
            type(value).__name__
        return f'id must be a string, got {kind} {value!r}'[:120]
    if not value:
        return 'id must not be empty'
    if len(value) > MAX_ID_LENGTH:
        return f'id must be at most {MAX_ID_LENGTH} characters, got {len(value)}'
    if not value.isascii() or re.fullmatch(r'[A-Za-z0-9_]*', value) is None:
        return (f'id {value!r} must hold only ASCII letters, digits and underscores '
                '(a ROS name token)')
    if not value[0].isalpha():
        return f'id {value!r} must start with a letter (a ROS name token)'
    if _TOKEN.fullmatch(value) is None:
        return f'id {value!r} must not have a repeated or trailing underscore (a ROS name token)'
    return None


def check_id(value: Any) -> str:
    """Return ``value`` if it is a valid character id; ValueError saying what is wrong."""
    why = id_problem(value)
    if why is not None:
        raise ValueError(why)
    return value
