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
Rotation helpers on numpy arrays of shape (..., 3, 3); no external dependencies.

Quaternions are (w, x, y, z). The 6D layout is InterGen's (spec section 2.6): the first two
*columns* of the matrix flattened row-major, ``(R00, R01, R10, R11, R20, R21)``.
"""

import numpy as np

_EPS = 1e-9


def axis_rotation(axis: str, angle_rad: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about the named principal axis 'x', 'y' or 'z'."""
    a = np.asarray(angle_rad, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    if axis == 'x':
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif axis == 'y':
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    elif axis == 'z':
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    else:
        raise ValueError(f'unknown rotation axis {axis!r}; expected x, y or z')
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def euler_to_matrix(angles_rad: np.ndarray, order: str) -> np.ndarray:
    """
    Matrices for intrinsic Euler angles: R = R_order[0] @ R_order[1] @ R_order[2].

    ``angles_rad[..., i]`` is the angle about axis ``order[i]``. Intrinsic 'zxy' equals
    extrinsic 'yxz', the convention of BVH channel lists and of URDF chains of revolute joints
    listed parent first.
    """
    angles = np.asarray(angles_rad, dtype=np.float64)
    if angles.shape[-1] != 3 or sorted(order) != ['x', 'y', 'z']:
        raise ValueError(f'need (..., 3) angles and a permutation of xyz, got {order!r}')
    mat = axis_rotation(order[0], angles[..., 0])
    mat = mat @ axis_rotation(order[1], angles[..., 1])
    return mat @ axis_rotation(order[2], angles[..., 2])


def matrix_to_euler(mat: np.ndarray, order: str) -> np.ndarray:
    """
    Inverse of :func:`euler_to_matrix` for the same intrinsic order (Tait-Bryan only).

    Returns angles (..., 3) with the middle angle in [-pi/2, pi/2]; at gimbal lock the first
    angle takes the whole rotation about the shared axis.
    """
    m = np.asarray(mat, dtype=np.float64)
    idx = {'x': 0, 'y': 1, 'z': 2}
    i, j, k = (idx[c] for c in order)
    if len({i, j, k}) != 3:
        raise ValueError(f'order must be a permutation of xyz, got {order!r}')
    # Sign of the permutation (i, j, k): +1 for cyclic orders.
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    # For R = R_i(a) R_j(b) R_k(c): R[i, k] = sign * sin(b).
    sb = np.clip(sign * m[..., i, k], -1.0, 1.0)
    b = np.arcsin(sb)
    cb = np.cos(b)
    lock = cb < 1e-6
    a = np.arctan2(-sign * m[..., j, k], m[..., k, k])
    c = np.arctan2(-sign * m[..., i, j], m[..., i, i])
    # Gimbal lock: put everything into the first angle, using the j-column.
    a_lock = np.arctan2(sign * m[..., k, j], m[..., j, j])
    a = np.where(lock, a_lock, a)
    c = np.where(lock, 0.0, c)
    return np.stack([a, b, c], axis=-1)


def normalize(v: np.ndarray, axis: int = -1) -> np.ndarray:
    """Scale to unit length along ``axis``; zero vectors stay zero."""
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.maximum(n, _EPS)


def matrix_to_6d(mat: np.ndarray) -> np.ndarray:
    """Encode matrices in the InterGen 6D layout (..., 6): first two columns, row-major."""
    return np.asarray(mat)[..., :, :2].reshape(*np.shape(mat)[:-2], 6)


def rot6d_to_matrix(d6: np.ndarray) -> np.ndarray:
    """Decode InterGen 6D (..., 6) by Gram-Schmidt on columns (v0,v2,v4) and (v1,v3,v5)."""
    d6 = np.asarray(d6, dtype=np.float64)
    a1 = d6[..., 0::2]
    a2 = d6[..., 1::2]
    b1 = normalize(a1)
    b2 = normalize(a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from (w, x, y, z) quaternions (normalised first)."""
    q = normalize(np.asarray(q, dtype=np.float64))
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_to_quat(mat: np.ndarray) -> np.ndarray:
    """(w, x, y, z) quaternions with w >= 0 from rotation matrices (..., 3, 3)."""
    m = np.asarray(mat, dtype=np.float64)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    cand = np.stack([
        1.0 + tr,
        1.0 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2],
        1.0 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2],
        1.0 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2],
    ], axis=-1)
    best = np.argmax(cand, axis=-1)
    q = np.empty((m.shape[0], 4))
    for case in range(4):
        sel = best == case
        if not np.any(sel):
            continue
        r = m[sel]
        s = np.sqrt(np.maximum(cand[sel, case], _EPS)) * 2.0
        if case == 0:
            q[sel] = np.stack([0.25 * s, (r[:, 2, 1] - r[:, 1, 2]) / s,
                               (r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 1, 0] - r[:, 0, 1]) / s], -1)
        elif case == 1:
            q[sel] = np.stack([(r[:, 2, 1] - r[:, 1, 2]) / s, 0.25 * s,
                               (r[:, 0, 1] + r[:, 1, 0]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s], -1)
        elif case == 2:
            q[sel] = np.stack([(r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 0, 1] + r[:, 1, 0]) / s,
                               0.25 * s, (r[:, 1, 2] + r[:, 2, 1]) / s], -1)
        else:
            q[sel] = np.stack([(r[:, 1, 0] - r[:, 0, 1]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s,
                               (r[:, 1, 2] + r[:, 2, 1]) / s, 0.25 * s], -1)
    q = normalize(q)
    q = np.where(q[:, :1] < 0, -q, q)
    return q.reshape(*shape, 4)


def yaw_matrix(angle_rad: np.ndarray) -> np.ndarray:
    """Rotation about +Y (the up axis of the motion data)."""
    return axis_rotation('y', angle_rad)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation (..., 3, 3) taking direction ``a`` onto direction ``b``."""
    a = normalize(np.asarray(a, dtype=np.float64))
    b = normalize(np.asarray(b, dtype=np.float64))
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    s = np.linalg.norm(v, axis=-1)
    # Antiparallel: rotate pi about any axis orthogonal to a.
    helper = np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    ortho = normalize(np.cross(a, helper))
    axis = np.where((s < 1e-8)[..., None], ortho, v / np.maximum(s, _EPS)[..., None])
    angle = np.arctan2(s, c)
    return axis_angle_to_matrix(axis * angle[..., None])


def axis_angle_to_matrix(aa: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vectors (..., 3) to matrices (..., 3, 3)."""
    aa = np.asarray(aa, dtype=np.float64)
    theta = np.linalg.norm(aa, axis=-1)
    k = aa / np.maximum(theta, _EPS)[..., None]
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    kmat = np.stack([
        np.stack([zero, -kz, ky], -1),
        np.stack([kz, zero, -kx], -1),
        np.stack([-ky, kx, zero], -1),
    ], -2)
    s = np.sin(theta)[..., None, None]
    c = np.cos(theta)[..., None, None]
    eye = np.broadcast_to(np.eye(3), kmat.shape)
    return eye + s * kmat + (1.0 - c) * (kmat @ kmat)


def kabsch(src: np.ndarray, dst: np.ndarray, weights: np.ndarray = None) -> np.ndarray:
    """Rotation R (..., 3, 3) minimising sum_i w_i |R src_i - dst_i|^2 over (..., N, 3) sets."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if weights is None:
        weights = np.ones(src.shape[-2])
    h = np.einsum('...ni,...nj,n->...ij', src, dst, np.asarray(weights, dtype=np.float64))
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    diag = np.ones(h.shape[:-2] + (3,))
    diag[..., 2] = d
    return np.swapaxes(vt, -1, -2) @ (diag[..., None] * np.swapaxes(u, -1, -2))
