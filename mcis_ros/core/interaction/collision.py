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
Body-collision guidance between the two partners of a group: bone capsules, analytic gradient.

The bodies are the capsules of :mod:`mcis_ros.core.metrics.contact` (one per bone, radius by
body part), the measure of ``mcis eval``. For the two persons of a group at a frame the
energy is

    E = 1/2 sum over bone pairs (i of one, j of the other) max(r_i + r_j - |c_i - c_j| - tol, 0)^2

where c_i, c_j are the closest points of the two bone segments and ``tol`` the overlap that
is left alone (salsa partners hold and touch: the held-out takes overlap up to a few cm in a
quarter of their frames). Its gradient with respect to a closest point is the overlap along
the unit normal between the two segments; it reaches the bone's two joints with the closest
point's barycentric weights (1 - s at the parent, s at the child). A guidance step moves every
joint against the gradient, which separates the two capsules by twice the step times the
overlap. Closest points follow the clamped closed form for segments (solve for s on the
unclamped line, clamp, then t from s, clamp, then s again from t), exact for non-degenerate
segments.

:func:`collision_push` returns the per-joint pushes of each person; the guidance
(``guidance.InteractionGuidance``) adds their mean to the whole body on the floor (a trunk
inside the partner's trunk moves the whole person) and smooths them over frames before the
model denoises around them.
"""

from mcis_ros.core.metrics.contact import BONE_RADII_M
from mcis_ros.core.motion.skeleton import BONES
import torch

_PARENT = torch.tensor([p for p, _ in BONES])
_CHILD = torch.tensor([c for _, c in BONES])
_RADII = torch.tensor(BONE_RADII_M, dtype=torch.float32)
_REACH = _RADII[:, None] + _RADII[None, :]  # (21, 21)
_EPS = 1e-9


def _closest_params(p1, d1, p2, d2):
    """Return s, t (..., ) of the closest points p1 + s d1 and p2 + t d2 of two segments."""
    r = p1 - p2
    a = (d1 * d1).sum(-1).clamp_min(_EPS)
    e = (d2 * d2).sum(-1).clamp_min(_EPS)
    b = (d1 * d2).sum(-1)
    c = (d1 * r).sum(-1)
    f = (d2 * r).sum(-1)
    denom = a * e - b * b
    s = torch.where(denom > 1e-12 * a * e, ((b * f - c * e) / denom.clamp_min(_EPS)),
                    torch.zeros_like(denom)).clamp(0.0, 1.0)
    t = ((b * s + f) / e).clamp(0.0, 1.0)
    s = ((b * t - c) / a).clamp(0.0, 1.0)
    return s, t


def _candidates(pos: torch.Tensor, tolerance_m: float):
    """
    Return (K,) row, bone of A, bone of B of the bone pairs that may overlap by > tolerance.

    A cheap bound first: two segments are at least |m1 - m2| - h1 - h2 apart (midpoints m,
    half-lengths h), so pairs whose bound exceeds their reach are dropped before the exact
    test; in a dancing pair most of the 441 bone pairs are.
    """
    a0, a1 = pos[:, 0, _PARENT], pos[:, 0, _CHILD]  # (N, 21, 3)
    b0, b1 = pos[:, 1, _PARENT], pos[:, 1, _CHILD]
    half_a = 0.5 * (a1 - a0).norm(dim=-1)
    half_b = 0.5 * (b1 - b0).norm(dim=-1)
    bound = torch.cdist(0.5 * (a0 + a1), 0.5 * (b0 + b1)) - half_a[:, :, None] - \
        half_b[:, None, :]
    return torch.nonzero(bound < _REACH.to(pos.dtype) - tolerance_m, as_tuple=True)


def _overlaps(pos: torch.Tensor, n, i, j, tolerance_m: float):
    """Return s, t, gap (K, 3) and overlap (K,) of the candidate bone pairs (n, i, j)."""
    p1 = pos[n, 0, _PARENT[i]]
    d1 = pos[n, 0, _CHILD[i]] - p1
    p2 = pos[n, 1, _PARENT[j]]
    d2 = pos[n, 1, _CHILD[j]] - p2
    s, t = _closest_params(p1, d1, p2, d2)
    gap = (p1 + s[:, None] * d1) - (p2 + t[:, None] * d2)
    dist = gap.norm(dim=-1)
    over = (_REACH.to(pos.dtype)[i, j] - dist - tolerance_m).clamp_min(0.0)
    return s, t, gap, dist, over


def collision_push(pos: torch.Tensor, tolerance_m: float = 0.0) -> torch.Tensor:
    """
    Return -dE/dx of the partners' capsule energy: (N, 2, 22, 3) metres, for (N, 2, 22, 3).

    ``pos``: positions of the two persons of a pair per row (any frames flattened into N).
    Zero where no two capsules of the partners overlap by more than ``tolerance_m``.
    """
    out = torch.zeros_like(pos)
    n, i, j = _candidates(pos, tolerance_m)
    if n.numel() == 0:
        return out
    s, t, gap, dist, over = _overlaps(pos, n, i, j, tolerance_m)
    force = (over / dist.clamp_min(1e-6))[:, None] * gap  # -dE/dc_A, along B -> A
    flat = out.view(-1, 3)  # rows (n, person, joint)
    base = n * (2 * 22)
    flat.index_add_(0, base + _CHILD[i], s[:, None] * force)
    flat.index_add_(0, base + _PARENT[i], (1.0 - s)[:, None] * force)
    flat.index_add_(0, base + 22 + _CHILD[j], -t[:, None] * force)
    flat.index_add_(0, base + 22 + _PARENT[j], -(1.0 - t)[:, None] * force)
    return out


def collision_energy(pos: torch.Tensor, tolerance_m: float = 0.0) -> torch.Tensor:
    """Return E per row (N,) of (N, 2, 22, 3) positions: what :func:`collision_push` descends."""
    n, i, j = _candidates(pos, tolerance_m)
    out = torch.zeros(pos.shape[0], dtype=pos.dtype)
    if n.numel():
        over = _overlaps(pos, n, i, j, tolerance_m)[-1]
        out.index_add_(0, n, 0.5 * over ** 2)
    return out
