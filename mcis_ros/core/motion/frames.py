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
The one conversion between the motion data's frame and ROS REP-103.

The motion data is Y-up: x is the character's left at rest, y up, z forward, metres.
REP-103 is x forward, y left, z up. The change of frame is the proper rotation (a cyclic
permutation of the axes, determinant +1)

    data (x, y, z)  ->  ROS (z, x, y),   M = [[0, 0, 1], [1, 0, 0], [0, 1, 0]],

so a point p maps to M p and a rotation R (acting on data vectors) to M R M^T. Everything that
hands poses to ROS (URDF, JointState, markers) goes through these functions; nothing else in
the package may permute axes by hand.
"""

import numpy as np

# REP-103 coordinates = REP103_FROM_DATA @ data coordinates.
REP103_FROM_DATA = np.array([[0.0, 0.0, 1.0],
                             [1.0, 0.0, 0.0],
                             [0.0, 1.0, 0.0]])
DATA_FROM_REP103 = REP103_FROM_DATA.T


def _points(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise ValueError(f'points must be (..., 3), got {p.shape}')
    return p


def _rotations(rot: np.ndarray) -> np.ndarray:
    r = np.asarray(rot, dtype=np.float64)
    if r.ndim < 2 or r.shape[-2:] != (3, 3):
        raise ValueError(f'rotations must be (..., 3, 3), got {r.shape}')
    return r


def to_rep103(points: np.ndarray) -> np.ndarray:
    """Map points or vectors (..., 3) from the Y-up data frame to REP-103: (z, x, y)."""
    return _points(points) @ REP103_FROM_DATA.T


def from_rep103(points: np.ndarray) -> np.ndarray:
    """Map points or vectors (..., 3) from REP-103 back to the Y-up data frame."""
    return _points(points) @ DATA_FROM_REP103.T


def rotation_to_rep103(rot: np.ndarray) -> np.ndarray:
    """Express rotations (..., 3, 3) acting on data vectors in REP-103: M R M^T."""
    return REP103_FROM_DATA @ _rotations(rot) @ DATA_FROM_REP103


def rotation_from_rep103(rot: np.ndarray) -> np.ndarray:
    """Express REP-103 rotations (..., 3, 3) in the Y-up data frame: M^T R M."""
    return DATA_FROM_REP103 @ _rotations(rot) @ REP103_FROM_DATA
