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
Layout of the visualizer's ``markers`` MarkerArray, shared by its writer and its reader.

``mcis_ros.ros.markers`` builds the markers (ROS messages); ``mcis_ros.viz.mcap_reader`` reads
them back from a recording (no ROS needed). Both follow this table; all points are REP-103
(x forward, y left, z up, metres) in the markers' ``frame_id``.

==================  ================  ========  ===============================================
ns                  type              id        content
==================  ================  ========  ===============================================
``bones``           LINE_LIST         slot      42 points: the 21 bones (parent, child) in
                                                ``skeleton.BONES`` order
``joints``          SPHERE_LIST       slot      22 points: the joints in joint order
``virtual_bones``   LINE_LIST         slot      as ``bones``, for a virtual character
``virtual_joints``  SPHERE_LIST       slot      as ``joints``, for a virtual character
``labels``          TEXT_VIEW_FACING  slot      the character id, above the head
``partners``        LINE_LIST         0         pelvis to pelvis of every drawn pair
``clusters``        LINE_STRIP        cluster   closed circle on the floor around a 4-cluster;
                                                ``text``: its member ids, space separated
==================  ================  ========  ===============================================

A character's *slot* is a small integer, fixed while the character is present and reused
after it leaves (so marker ids stay small and colours stay few). The ``text`` of its bones
and joints markers is its *tag*: ``"<id>"`` or ``"<id> <partner id>"`` (RViz ignores text on
line and sphere lists; ids never contain spaces). A group's colour is that of the lowest slot
among its members (``group_rgb``), so partners share a colour and a colour does not change
while its group lasts; virtual characters are drawn grey with alpha ``GHOST_ALPHA``.
"""

import colorsys
from typing import Optional, Tuple

from mcis_ros.core.motion.skeleton import BONES, JOINT_INDEX, NUM_JOINTS, PELVIS
from mcis_ros.viz.render import character_colour, PALETTE
import numpy as np

NS_BONES = 'bones'
NS_JOINTS = 'joints'
NS_VIRTUAL_BONES = 'virtual_bones'
NS_VIRTUAL_JOINTS = 'virtual_joints'
NS_LABELS = 'labels'
NS_PARTNERS = 'partners'
NS_CLUSTERS = 'clusters'
BONE_NAMESPACES = (NS_BONES, NS_VIRTUAL_BONES)
JOINT_NAMESPACES = (NS_JOINTS, NS_VIRTUAL_JOINTS)
VIRTUAL_NAMESPACES = (NS_VIRTUAL_BONES, NS_VIRTUAL_JOINTS)
PARTNERS_ID = 0
TOPIC = '/mcis/markers'

# Joint index of each LINE_LIST point of a bones marker: (42,) = (parent, child) per bone.
BONE_POINT_JOINTS = np.array(BONES, dtype=np.int64).reshape(-1)
NUM_BONE_POINTS = BONE_POINT_JOINTS.size
NUM_JOINT_POINTS = NUM_JOINTS
HEAD = JOINT_INDEX['head']
PELVIS_JOINT = PELVIS

GHOST_RGB = (0.5, 0.5, 0.5)
GHOST_ALPHA = 0.25
CLUSTER_RGBA = (0.85, 0.85, 0.85, 0.6)
# Sizes (m): bone line width, joint sphere diameter, label height and its lift above the
# head joint, cluster outline width, margin around the members and smallest radius.
BONE_WIDTH_M = 0.04
JOINT_DIAMETER_M = 0.07
LABEL_HEIGHT_M = 0.18
LABEL_LIFT_M = 0.3
PARTNER_WIDTH_M = 0.02
CLUSTER_WIDTH_M = 0.03
CLUSTER_MARGIN_M = 0.5
CLUSTER_MIN_RADIUS_M = 0.8
CLUSTER_SEGMENTS = 48
FLOOR_LIFT_M = 0.01


def group_rgb(index: int) -> Tuple[float, float, float]:
    """
    Return the RGB (0..1) of colour ``index`` (a group's lowest slot).

    The first colours are the offline renderer's (``viz.render.PALETTE``); beyond them, hues
    step by the golden angle so that any number of groups stays distinct and bright.
    """
    index = int(index)
    if 0 <= index < len(PALETTE):
        return tuple(float(c) for c in character_colour(index))
    hue = (0.13 + 0.6180339887498949 * index) % 1.0
    return tuple(float(c) for c in colorsys.hsv_to_rgb(hue, 0.7, 0.95))


def character_namespaces(virtual: bool) -> Tuple[str, str]:
    """Return the (bones, joints) namespaces of a real or virtual character."""
    return (NS_VIRTUAL_BONES, NS_VIRTUAL_JOINTS) if virtual else (NS_BONES, NS_JOINTS)


def make_tag(cid: str, partner: Optional[str] = None) -> str:
    """Return the tag text of a character's bones and joints markers."""
    return cid if not partner else f'{cid} {partner}'


def parse_tag(text: str) -> Tuple[str, Optional[str]]:
    """Return (id, partner id or None) of a tag; raises ValueError if it is not one."""
    parts = str(text).split()
    if len(parts) not in (1, 2):
        raise ValueError(f'not a character tag: {text!r}')
    return parts[0], (parts[1] if len(parts) == 2 else None)


def joints_from_bone_points(points: np.ndarray) -> np.ndarray:
    """Return joint positions (22, 3) from the 42 points of a bones marker."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.shape != (NUM_BONE_POINTS, 3):
        raise ValueError(f'a bones marker has {NUM_BONE_POINTS} points, got {pts.shape[0]}')
    out = np.empty((NUM_JOINTS, 3))
    out[BONE_POINT_JOINTS] = pts  # every joint is a bone end; later writes agree
    return out
