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
Modes of a one-dimensional density: whether the seed's HD density is bimodal, in numbers.

The seed reads its Figure (density of hip distances) by eye: two modes for its planner, one
for InterGen-dagger and InterGen. :func:`density_modes` says the same in numbers: a Gaussian
kernel density estimate (Silverman's bandwidth, reflected at a lower bound such as 0 for
squared distances so that a pile-up at the bound is not cut into a false peak), its local
maxima of at least ``min_height`` of the highest, and the deepest dip between any two of
them: the lowest density between two peaks over the lower of the two, smallest over the
pairs. ``bimodal``: two such peaks with a dip of at most ``max_dip_ratio`` (the density
falls by at least 10 % between them); small wiggles on one broad mode are not a dip.
"""

from typing import Dict, Optional

import numpy as np

GRID_POINTS = 1024
MIN_PEAK_HEIGHT = 0.05   # a peak counts when at least this share of the highest
MAX_DIP_RATIO = 0.9      # ... and two peaks are two modes when the dip between falls below this


def silverman_bandwidth(values: np.ndarray) -> float:
    """Return Silverman's rule-of-thumb bandwidth 0.9 min(std, IQR / 1.34) n^(-1/5)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    q75, q25 = np.percentile(v, [75, 25])
    spread = min(float(v.std()), float(q75 - q25) / 1.34) or float(v.std()) or 1.0
    return 0.9 * spread * v.size ** -0.2


def kde(values: np.ndarray, grid: np.ndarray, bandwidth: float,
        lower: Optional[float] = None) -> np.ndarray:
    """Return a Gaussian KDE of ``values`` on ``grid`` (reflected at ``lower`` if given)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    g = np.asarray(grid, dtype=np.float64)
    density = np.zeros_like(g)
    for chunk in np.array_split(v, max(1, v.size // 4096)):
        density += np.exp(-0.5 * ((g[:, None] - chunk[None, :]) / bandwidth) ** 2).sum(1)
        if lower is not None:
            mirrored = 2.0 * lower - chunk
            density += np.exp(-0.5 * ((g[:, None] - mirrored[None, :]) / bandwidth) ** 2).sum(1)
    return density / (v.size * bandwidth * np.sqrt(2.0 * np.pi))


def density_modes(values: np.ndarray, lower: Optional[float] = 0.0,
                  bandwidth: Optional[float] = None, min_height: float = MIN_PEAK_HEIGHT,
                  max_dip_ratio: float = MAX_DIP_RATIO) -> Dict[str, object]:
    """
    Return the peaks of the KDE of ``values`` and the deepest dip between two of them.

    Keys: ``bandwidth``, ``peaks`` (list of {x, density}, by position), ``modes`` (their
    number), ``dip_x`` / ``dip_density`` / ``dip_ratio`` (None with fewer than two peaks),
    ``bimodal``.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size < 2:
        raise ValueError(f'need at least 2 finite values, got {v.size}')
    h = float(bandwidth) if bandwidth else silverman_bandwidth(v)
    lo = float(v.min()) - 3 * h if lower is None else float(lower)
    grid = np.linspace(lo, float(v.max()) + 3 * h, GRID_POINTS)
    d = kde(v, grid, h, lower)
    inner = (d[1:-1] > d[:-2]) & (d[1:-1] >= d[2:])
    idx = list(np.flatnonzero(inner) + 1)
    if d[0] > d[1]:
        idx.insert(0, 0)
    peaks = [i for i in idx if d[i] >= min_height * d.max()]
    out = {'bandwidth': h, 'peaks': [{'x': float(grid[i]), 'density': float(d[i])}
                                     for i in peaks],
           'modes': len(peaks), 'dip_x': None, 'dip_density': None, 'dip_ratio': None,
           'bimodal': False}
    best = None
    for n, a in enumerate(peaks):  # the deepest dip between any two peaks
        for b in peaks[n + 1:]:
            dip = a + int(np.argmin(d[a:b + 1]))
            ratio = float(d[dip] / min(d[a], d[b]))
            if best is None or ratio < best[0]:
                best = (ratio, dip)
    if best is not None:
        ratio, dip = best
        out.update(dip_x=float(grid[dip]), dip_density=float(d[dip]), dip_ratio=ratio,
                   bimodal=ratio <= max_dip_ratio)
    return out
