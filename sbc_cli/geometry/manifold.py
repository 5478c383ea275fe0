"""Closed triangle surfaces as manifold3d solids and back, in double precision.

Going through manifold3d's 64-bit mesh keeps coordinates exact and leaves no zero-area
triangles, which the pseudo-normal sign test of :mod:`.distance` relies on (trimesh's
wrapper rounds to float32 and can leave slivers in rotated soups).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import MeshError, SbcError

__all__ = ["manifold_from_surface", "surface_from_manifold", "union_of", "grown_vertices"]

#: Smallest cosine between a vertex's normal and an adjacent face's normal that :func:`grown_vertices`
#: corrects for (a vertex moves at most ``margin_m / GROW_MIN_COS``).
GROW_MIN_COS = 0.2


def manifold_from_surface(
    vertices,
    faces,
    *,
    invalid: str = "surface is not a valid manifold",
    error: type[SbcError] = MeshError,
    source: str | Path | None = None,
):
    """The manifold3d solid bounded by vertices (n, 3) and faces (f, 3).

    Raises
    ------
    SbcError
        ``error(f"{invalid} ({status})", source)`` when the surface is not a closed, oriented
        2-manifold (manifold3d's status name in brackets).
    """
    import manifold3d as m3

    # copies: manifold3d takes writeable C-ordered arrays only (cached surfaces are read-only)
    solid = m3.Manifold(
        m3.Mesh64(
            vert_properties=np.array(vertices, np.float64, order="C"), tri_verts=np.array(faces, np.uint64, order="C")
        )
    )
    status = solid.status()
    if status != m3.Error.NoError:
        raise error(f"{invalid} ({status.name})", source)
    return solid


def surface_from_manifold(solid) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) float64 and faces (f, 3) int64 of a manifold3d solid's surface."""
    mesh = solid.to_mesh64()
    return np.asarray(mesh.vert_properties[:, :3], dtype=np.float64), np.asarray(mesh.tri_verts, dtype=np.int64)


def union_of(solids: list):
    """The union of manifold3d solids (one boolean over all of them)."""
    import manifold3d as m3

    return m3.Manifold.batch_boolean(solids, m3.OpType.Add) if len(solids) > 1 else solids[0]


def grown_vertices(vertices, faces, margin_m: float) -> np.ndarray:
    """Vertices (n, 3) of a closed outward surface (faces (f, 3)) moved out so its face planes move out by ``margin_m``.

    Each vertex moves along its angle-weighted normal ``n_v`` by ``margin_m / min_f(n_v . n_f)`` over its
    faces ``f`` (the cosine floored at :data:`GROW_MIN_COS`): every face plane of a convex part moves out
    by at least ``margin_m`` (a box's by exactly that), and no vertex moves more than
    ``margin_m / GROW_MIN_COS``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1)
    normal = normal / np.where(length > 0, length, 1.0)[:, None]
    acc = np.zeros_like(v)
    for k in range(3):
        a, b = tri[:, (k + 1) % 3] - tri[:, k], tri[:, (k + 2) % 3] - tri[:, k]
        angle = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))
        np.add.at(acc, f[:, k], angle[:, None] * normal)
    norm = np.linalg.norm(acc, axis=1)
    n_v = acc / np.where(norm > 0, norm, 1.0)[:, None]
    cos = np.ones(len(v))
    for k in range(3):
        np.minimum.at(cos, f[:, k], np.einsum("ij,ij->i", n_v[f[:, k]], normal))
    return v + (margin_m / np.maximum(cos, GROW_MIN_COS))[:, None] * n_v
