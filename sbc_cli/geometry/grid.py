"""Node-centred regular grids: value ``[i, j, k]`` sits at ``origin_m + (i, j, k) * resolution_m``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .limits import MAX_GRID_NODES, check_grid_coordinates

__all__ = ["Grid", "grid_from_bounds", "check_bounds"]


@dataclass(frozen=True)
class Grid:
    """A node-centred grid.

    Attributes
    ----------
    origin_m : tuple of 3 floats
        Position of node ``[0, 0, 0]`` in the map frame (metres).
    resolution_m : tuple of 3 floats
        Node spacing along x, y, z (metres, > 0).
    shape : tuple of 3 ints
        Number of nodes ``(nx, ny, nz)``, each >= 2.
    """

    origin_m: tuple[float, float, float]
    resolution_m: tuple[float, float, float]
    shape: tuple[int, int, int]

    def __post_init__(self):
        origin = tuple(float(v) for v in self.origin_m)
        res = tuple(float(v) for v in self.resolution_m)
        shape = tuple(int(v) for v in self.shape)
        if len(origin) != 3 or len(res) != 3 or len(shape) != 3:
            raise InputError("grid origin, resolution and shape need 3 values each")
        if not all(math.isfinite(v) for v in origin + res) or min(res) <= 0:
            raise InputError(f"grid resolution must be finite and > 0, got {res}")
        if min(shape) < 2:
            raise InputError(f"grid needs at least 2 nodes per axis, got shape {shape}")
        object.__setattr__(self, "origin_m", origin)
        object.__setattr__(self, "resolution_m", res)
        object.__setattr__(self, "shape", shape)

    @property
    def size(self) -> int:
        """Number of nodes."""
        return math.prod(self.shape)

    @property
    def upper_m(self) -> np.ndarray:
        """Position of the last node ``origin + (shape - 1) * resolution``, shape (3,)."""
        return np.asarray(self.origin_m) + (np.asarray(self.shape) - 1) * np.asarray(self.resolution_m)

    @property
    def bounds_m(self) -> np.ndarray:
        """``[[xmin, xmax], [ymin, ymax], [zmin, zmax]]`` of the nodes, shape (3, 2)."""
        return np.stack([np.asarray(self.origin_m), self.upper_m], axis=1)

    def axis(self, i: int) -> np.ndarray:
        """Node coordinates along axis ``i``, shape (shape[i],)."""
        return self.origin_m[i] + np.arange(self.shape[i]) * self.resolution_m[i]

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Node coordinates along x, y and z."""
        return self.axis(0), self.axis(1), self.axis(2)

    def points(self, x_slice: slice = slice(None)) -> np.ndarray:
        """Node positions of the slab ``x_slice``, shape (nx', ny, nz, 3)."""
        x, y, z = self.axes()
        return np.stack(np.meshgrid(x[x_slice], y, z, indexing="ij"), axis=-1)


def check_bounds(bounds_m, parameter: str = "bounds_m") -> np.ndarray:
    """Convert ``xmin,xmax,ymin,ymax,zmin,zmax`` to a (3, 2) array; raise on bad values.

    Coordinates must be finite and within :data:`~.limits.MAX_COORDINATE_M`; errors name
    ``parameter`` (``padding_m`` when the box is the mesh's bounds plus a padding).
    """
    b = np.asarray(bounds_m, dtype=float).reshape(-1)
    if b.size != 6:
        raise InputError(f"bounds need 6 values xmin,xmax,ymin,ymax,zmin,zmax, got {b.size}", parameter=parameter)
    b = b.reshape(3, 2)
    if not np.all(np.isfinite(b)):
        raise InputError("bounds must be finite numbers", parameter=parameter)
    check_grid_coordinates(b.reshape(-1), parameter)
    if np.any(b[:, 1] <= b[:, 0]):
        raise InputError("bounds need min < max on every axis", parameter=parameter)
    return b


def grid_from_bounds(bounds_m, resolution_m: float, max_nodes: int = MAX_GRID_NODES) -> Grid:
    """The grid of spacing ``resolution_m`` whose first node is at the lower bound and that covers the box.

    The upper nodes may lie up to one spacing beyond the requested upper bound (the box
    is covered, never cut). At most ``max_nodes`` nodes, all within the coordinate limit.
    """
    b = check_bounds(bounds_m)
    res = float(resolution_m)
    if not math.isfinite(res) or res <= 0:
        raise InputError(f"resolution must be a finite number > 0 m, got {resolution_m}", parameter="resolution_m")
    # a tiny tolerance so that an extent that is an exact multiple of the spacing is not padded;
    # counted in floats first, so that a huge count is refused rather than wrapped by int64
    nf = np.maximum(np.ceil((b[:, 1] - b[:, 0]) / res - 1e-6) + 1, 2)
    if float(np.prod(nf)) > max_nodes:
        n = [f"{v:.3g}" if v > 1e9 else str(int(v)) for v in nf]
        raise InputError(
            f"grid of [{', '.join(n)}] nodes is too large (more than {max_nodes:,} nodes, the largest map sbc "
            "reads into memory): use a coarser resolution_m or smaller bounds_m",
            parameter="resolution_m",
        )
    n = nf.astype(np.int64)
    # the last node sits up to one spacing beyond the upper bound: it must be representable too
    check_grid_coordinates(
        b[:, 0] + (n - 1) * res, "resolution_m", f"grid too large at resolution_m {res:g}: its last node would be at"
    )
    return Grid(tuple(b[:, 0]), (res, res, res), tuple(int(v) for v in n))
