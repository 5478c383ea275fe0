"""Looking up a distance map at arbitrary points, with a certified lower bound.

Bounds this module relies on (all from the signed distance being 1-Lipschitz):

* **Certified lower bound.** For ``x`` in the grid box with cell corners ``n_c`` and
  trilinear weights ``w_c(x)``, ``d(x) >= sum_c w_c (d(n_c) - |x - n_c| - eps_c)``
  where ``eps_c`` covers the float32 rounding of the stored values
  (``2^-23 |d(n_c)|`` plus 1e-7 m): each term is a lower bound (1-Lipschitz), and so
  is their convex combination. The stored node values are exact distances to the
  stored surface, so this never exceeds the true distance; it equals the node value at
  a node, is below the truth by at most one cell diagonal, and is continuous across
  cell faces (the weights of the corners a face does not share vanish on it).
* **Outside the grid box.** When every boundary node is outside the obstacle, the
  obstacle lies inside the box and any path from ``x`` to it crosses the box
  boundary, so ``d(x) >= dist(x, box) + m_b`` with ``m_b`` the smallest boundary node
  value minus half the largest face-cell diagonal (the boundary between nodes). When
  the obstacle reaches the boundary, 0 is used (nothing is known there).
* **Estimate.** ``certified=False`` gives the trilinear interpolation of the node
  values instead (exact at nodes, error O(h) near the surface and the medial axis).

The gradient is the trilinear interpolation of the stored unit gradients, renormalised
(zero where the interpolated vector is shorter than 1e-6, which happens only on
medial-axis ties). Outside the box it is the unit vector from the box to ``x``.

Collision follows the paper's convention (eq. 1): where the trilinear estimate is
negative the point is inside the obstacle, ``collision`` is True and ``distance`` is -1.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from .grid import Grid
from .mapfile import MapData, read_map

__all__ = ["MapSample", "DistanceMap"]


class MapSample(NamedTuple):
    """Map values at a batch of points ``(...)``.

    distance : (...) float64, -1 in collision, else >= 0 (certified lower bound or estimate)
    gradient : (..., 3) float64 unit vectors (zero where undefined), map frame
    collision : (...) bool
    in_map : (...) bool, the point lies in the grid box
    """

    distance: np.ndarray
    gradient: np.ndarray
    collision: np.ndarray
    in_map: np.ndarray


class DistanceMap:
    """A signed distance map on a grid, in the gate frame.

    Parameters
    ----------
    data : MapData
        What :func:`sbc_cli.mapfile.read_map` returns; use :meth:`load` for a file.
    """

    def __init__(self, data: MapData):
        self.data = data
        self.grid: Grid = data.grid
        self.distance = np.ascontiguousarray(data.distance, dtype=np.float32)
        self.gradient = np.ascontiguousarray(data.gradient, dtype=np.float32)
        self._origin = np.asarray(self.grid.origin_m)
        self._res = np.asarray(self.grid.resolution_m)
        self._n = np.asarray(self.grid.shape)
        d = self.distance
        boundary = np.concatenate(
            [d[[0, -1]].ravel(), d[:, [0, -1]].ravel(), d[:, :, [0, -1]].ravel()]
        ).astype(np.float64)
        r = self._res
        half_face_diag = 0.5 * max(np.hypot(r[0], r[1]), np.hypot(r[1], r[2]), np.hypot(r[0], r[2]))
        m = float(boundary.min())
        #: lower bound of the distance on the box boundary (0 if the obstacle reaches it)
        self.boundary_lower_m = max(0.0, m - half_face_diag - _storage_eps(m)) if m > 0 else 0.0

    @classmethod
    def load(cls, path: str | Path) -> DistanceMap:
        """Read and validate an ``sbc-esdf`` map file."""
        return cls(read_map(path))

    @property
    def attrs(self) -> dict:
        return self.data.attrs

    def signed_estimate(self, points) -> np.ndarray:
        """Trilinear interpolation of the stored signed distance at ``points`` (..., 3), clamped to the box (m)."""
        p = np.asarray(points, dtype=np.float64)
        f = (p.reshape(-1, 3) - self._origin) / self._res
        i0 = np.clip(np.floor(f).astype(np.int64), 0, self._n - 2)
        w = np.clip(f - i0, 0.0, 1.0)
        out = np.zeros(len(f))
        for c in np.ndindex(2, 2, 2):
            wt = np.prod(np.where(c, w, 1 - w), axis=1)
            out += wt * self.distance[i0[:, 0] + c[0], i0[:, 1] + c[1], i0[:, 2] + c[2]]
        return out.reshape(p.shape[:-1])

    def sample(self, points, certified: bool = True) -> MapSample:
        """Distance, gradient and collision flag at ``points`` (..., 3) in the gate frame (m)."""
        p = np.asarray(points, dtype=np.float64)
        shape = p.shape[:-1]
        p = p.reshape(-1, 3)
        nan = ~np.all(np.isfinite(p), axis=1)
        p = np.where(nan[:, None], 0.0, p)  # NaN points are answered as collisions below
        f = (p - self._origin) / self._res
        lo = np.asarray(self.grid.origin_m)
        hi = self.grid.upper_m
        in_map = np.all((p >= lo) & (p <= hi), axis=1)
        i0 = np.clip(np.floor(f).astype(np.int64), 0, self._n - 2)
        w = np.clip(f - i0, 0.0, 1.0)  # (n, 3)
        ny, nz = self._n[1], self._n[2]
        base = (i0[:, 0] * ny + i0[:, 1]) * nz + i0[:, 2]
        dflat = self.distance.reshape(-1)
        gflat = self.gradient.reshape(-1, 3)
        est = np.zeros(len(p))
        grad = np.zeros((len(p), 3))
        lower = np.zeros(len(p))
        q = np.clip(p, lo, hi)  # the box point nearest to p
        for cx in (0, 1):
            for cy in (0, 1):
                for cz in (0, 1):
                    idx = base + (cx * ny + cy) * nz + cz
                    wt = (w[:, 0] if cx else 1 - w[:, 0]) * (w[:, 1] if cy else 1 - w[:, 1])
                    wt = wt * (w[:, 2] if cz else 1 - w[:, 2])
                    dc = dflat[idx].astype(np.float64)
                    est += wt * dc
                    grad += wt[:, None] * gflat[idx]
                    node = self._origin + (i0 + (cx, cy, cz)) * self._res
                    lower += wt * (dc - np.linalg.norm(q - node, axis=1) - _storage_eps(dc))
        gn = np.linalg.norm(grad, axis=1)
        grad = np.where(gn[:, None] > 1e-6, grad / np.maximum(gn, 1e-300)[:, None], 0.0)
        # outside the box: distance to the box plus the boundary bound
        out = ~in_map
        if np.any(out):
            off = p[out] - q[out]
            dist_box = np.linalg.norm(off, axis=1)
            lower[out] = dist_box + self.boundary_lower_m
            est[out] = np.maximum(est[out], 0.0) + dist_box
            grad[out] = off / np.maximum(dist_box, 1e-300)[:, None]
        collision = (est < 0) & in_map | nan
        value = np.maximum(lower, 0.0) if certified else np.maximum(est, 0.0)
        if not certified:
            value[out] = lower[out]  # outside the box only the bound is known
        value = np.where(collision, -1.0, value)
        grad[nan] = 0.0
        return MapSample(
            value.reshape(shape), grad.reshape(*shape, 3), collision.reshape(shape), in_map.reshape(shape)
        )


def _storage_eps(d):
    """Bound on the float32 rounding of a stored distance value (m)."""
    return np.abs(d) * 2.0**-23 + 1e-7
