"""MuJoCo's own compiler as the oracle of sbc's MJCF reader (not a test module).

:func:`mujoco_solids` compiles a file with ``mujoco.MjModel.from_xml_path`` and
``mj_forward`` and returns every geom's world solid as MuJoCo has it (``geom_xpos``,
``geom_xmat``, ``geom_size``, ``geom_type``; a mesh's world vertices from ``mesh_vert``).
:func:`assert_same_solids` compares them with the parts sbc's reader returns
(:func:`sbc_cli.geometry.formats.asset_parts`), solid by solid, independent of their order
(paired by their bounding boxes) and of the frames' symmetries (a box's corners, a cylinder's
axis up to sign, ...).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

__all__ = ["MjSolid", "mujoco_solids", "colliding", "assert_same_solids"]

# mjtGeom
_KINDS = {2: "sphere", 3: "capsule", 4: "ellipsoid", 5: "cylinder", 6: "box", 7: "mesh"}
_SIGNS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))


class MjSolid:
    """One MuJoCo geom in the world: kind, centre (3,), rotation (3, 3), half-sizes (3,), bits, mesh vertices."""

    def __init__(self, kind, pos, rot, size, contype, conaffinity, vertices=None):
        self.kind, self.pos, self.rot, self.size = kind, pos, rot, size
        self.contype, self.conaffinity, self.vertices = contype, conaffinity, vertices


def _in_subtree(model, body: int, root: int) -> bool:
    while body != root and body != 0:
        body = int(model.body_parentid[body])
    return body == root


def mujoco_solids(path: Path, body: str | None = None) -> list[MjSolid]:
    """Every geom of the compiled model, in world coordinates after ``mj_forward`` (or, with ``body``, the
    geoms of that body's subtree in the body's frame: ``xpos``/``xmat`` of the body undone)."""
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    root, origin, frame = 0, np.zeros(3), np.eye(3)
    if body is not None:
        root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        origin, frame = data.xpos[root].copy(), data.xmat[root].reshape(3, 3).copy()
    out = []
    for i in range(model.ngeom):
        if not _in_subtree(model, int(model.geom_bodyid[i]), root):
            continue
        kind = _KINDS[int(model.geom_type[i])]
        pos, rot = data.geom_xpos[i].copy(), data.geom_xmat[i].reshape(3, 3).copy()
        pos, rot = frame.T @ (pos - origin), frame.T @ rot
        vertices = None
        if kind == "mesh":
            k = int(model.geom_dataid[i])
            a, n = int(model.mesh_vertadr[k]), int(model.mesh_vertnum[k])
            vertices = pos + model.mesh_vert[a : a + n].astype(np.float64) @ rot.T
        out.append(
            MjSolid(
                kind,
                pos,
                rot,
                model.geom_size[i].copy(),
                int(model.geom_contype[i]),
                int(model.geom_conaffinity[i]),
                vertices,
            )
        )
    return out


def colliding(solids) -> list[MjSolid]:
    """The geoms that can touch anything: ``contype`` or ``conaffinity`` non-zero."""
    return [s for s in solids if s.contype or s.conaffinity]


def _bounds(part) -> np.ndarray:
    """An sbc part's axis-aligned bounds (3, 2)."""
    from sbc_cli.geometry.primitives import Primitive

    if isinstance(part, Primitive):
        return part.bounds_m
    return np.asarray(part.bounds).T


def _mj_bounds(s: MjSolid) -> np.ndarray:
    """A MuJoCo solid's axis-aligned bounds (3, 2), from its pose and sizes alone."""
    if s.kind == "mesh":
        return np.stack([s.vertices.min(axis=0), s.vertices.max(axis=0)], axis=1)
    if s.kind == "box":
        half = np.abs(s.rot) @ s.size
    elif s.kind == "sphere":
        half = np.full(3, s.size[0])
    elif s.kind == "ellipsoid":
        half = np.sqrt((s.rot * s.size) ** 2 @ np.ones(3))
    else:
        axis, radius = s.rot[:, 2], s.size[0]
        ring = radius if s.kind == "capsule" else radius * np.sqrt(np.clip(1 - axis**2, 0, 1))
        half = np.abs(axis) * s.size[1] + ring
    return np.stack([s.pos - half, s.pos + half], axis=1)


def _kind_of(part) -> str:
    from sbc_cli.geometry.primitives import Primitive

    return part.kind if isinstance(part, Primitive) else "trimesh"


def _compatible(s: MjSolid, part) -> bool:
    kind = _kind_of(part)
    return kind == s.kind or (kind == "trimesh" and s.kind in ("mesh", "ellipsoid"))


def _nearest(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance from a point of ``a`` to its nearest point of ``b``."""
    from scipy.spatial import cKDTree

    return float(cKDTree(b).query(a)[0].max())


def _check(s: MjSolid, part, tol: float) -> str | None:
    """None if sbc's ``part`` is MuJoCo's solid ``s``, else what differs."""
    if s.kind == "box":
        mine = part.transform[:3, 3] + (_SIGNS * np.asarray(part.size_m) / 2) @ part.transform[:3, :3].T
        theirs = s.pos + (_SIGNS * s.size) @ s.rot.T
        gap = _nearest(theirs, mine)
        return None if gap <= tol else f"box corners differ by {gap:.3g}"
    if s.kind == "sphere":
        gap = max(np.abs(part.transform[:3, 3] - s.pos).max(), abs(part.size_m[0] - s.size[0]))
        return None if gap <= tol else f"sphere differs by {gap:.3g}"
    if s.kind in ("cylinder", "capsule"):
        radius, length = part.size_m
        axis_gap = 1.0 - abs(float(part.transform[:3, 2] @ s.rot[:, 2]))
        gap = max(np.abs(part.transform[:3, 3] - s.pos).max(), abs(radius - s.size[0]), abs(length / 2 - s.size[1]))
        return None if gap <= tol and axis_gap <= tol else f"{s.kind} differs by {gap:.3g} (axis {axis_gap:.3g})"
    if s.kind == "ellipsoid":
        # sbc meshes it circumscribed: every vertex at or just outside the ellipsoid
        y = (np.asarray(part.vertices) - s.pos) @ s.rot / s.size
        r = np.linalg.norm(y, axis=1)
        ok = r.min() >= 1 - tol and r.max() <= 1 + 1e-3
        return None if ok else f"ellipsoid vertices at {r.min():.6g}..{r.max():.6g} of the radii"
    mine = np.asarray(part.vertices)
    scale = max(1.0, float(np.abs(s.vertices).max()))
    tol = 1e-5 * scale  # mesh_vert is float32
    gap = _nearest(mine, s.vertices)
    if gap > tol:
        return f"mesh vertices differ by {gap:.3g}"
    from scipy.spatial import Delaunay, cKDTree

    # every MuJoCo vertex is one of sbc's, or inside them (a <mesh vertex> without faces is its convex hull)
    far = s.vertices[cKDTree(mine).query(s.vertices)[0] > tol]
    if len(far) and np.any(Delaunay(mine).find_simplex(far) < 0):
        return "MuJoCo's mesh has vertices outside sbc's"
    return None


def assert_same_solids(path: Path, tol: float = 1e-9, link: str | None = None) -> None:
    """sbc's parts of ``path`` (of body ``link``, in its frame) are MuJoCo's colliding geoms, one to one."""
    from scipy.optimize import linear_sum_assignment

    from sbc_cli.geometry.formats import asset_parts

    theirs = colliding(mujoco_solids(path, body=link))
    mine = asset_parts(path, link=link).parts
    assert len(mine) == len(theirs), f"sbc has {len(mine)} parts, MuJoCo {len(theirs)} colliding geoms"
    if not theirs:
        return
    cost = np.array(
        [[np.abs(_bounds(p) - _mj_bounds(s)).sum() + (0.0 if _compatible(s, p) else 1e9) for p in mine] for s in theirs]
    )
    rows, cols = linear_sum_assignment(cost)
    problems = []
    for i, j in zip(rows, cols, strict=True):
        s, part = theirs[i], mine[j]
        why = "kinds differ" if not _compatible(s, part) else _check(s, part, tol)
        if why:
            problems.append(f"geom {i} ({s.kind} at {np.round(s.pos, 4).tolist()}): {why}")
    assert not problems, "; ".join(problems)
