"""Exact signed distance and its gradient from points to a triangle surface.

``d(x) = s(x) min_t |x - c_t(x)|`` with ``c_t`` the closest point of triangle ``t``;
``s = +1`` outside, ``-1`` inside. ``grad d = s (x - c) / |x - c|`` (unit, pointing away
from the obstacle outside and towards its nearest surface point inside).

How it is exact and fast (whole-array numpy, no loop over points):

1. Points are binned into small cells, cells into coarse cells. For a cell of centre
   ``m`` and radius ``r`` (half diagonal of its points' bounding box) and any point
   ``x`` in it, ``|d_t(x) - d_t(m)| <= r`` for every triangle (distance is
   1-Lipschitz). So a triangle with ``d_t(m) > min_t' d_t'(m) + 2 r`` can be the
   closest triangle of no point in the cell, and is dropped. This culling is exact.
2. The surviving (triangle, point) pairs get the exact point-to-triangle distance.
3. Each point's winning triangle gets its exact closest point (Ericson's region
   test) in float64. The sign comes from the angle-weighted pseudo-normal of the
   closest feature (face, edge or vertex; Baerentzen and Aanaes 2005), which is exact
   for a closed, outward-oriented surface, or, for an open surface, from the
   generalised winding number (inside where it exceeds 1/2).

Ties (points equidistant from several triangles, the medial axis) go to the triangle
of lowest index; on the surface itself (``|d| <= 1e-100`` m) the gradient is the feature's unit
pseudo-normal.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..interrupts import check
from .grid import Grid
from .mesh import Obstacle

__all__ = ["SurfaceQuery", "signed_distance", "esdf_on_grid", "winding_number"]

# Cells of the culling hierarchy, in grid spacings (fine) and in fine cells (coarse).
_FINE_NODES = 4
_COARSE_CELLS = 4

#: Work of one compiled-kernel call, in point-triangle evaluations (an upper bound). One
#: evaluation is a few tens of nanoseconds on a slow core, so a piece takes well under half a
#: second even on one: Ctrl-C is seen between pieces (:func:`sbc_cli.interrupts.check`).
PIECE_PAIRS = 1 << 22
# The fine level's cost, (points + 1) x the coarse cell's candidates, bounds its work from above
# (measured about 4 times the evaluations done: points stop early): its pieces get that many.
_FINE_BOUND_FACTOR = 4
# fewest points of a winding-number piece (below it the cores would idle)
_WINDING_MIN_POINTS = 256


class SurfaceQuery:
    """An obstacle surface prepared for distance queries.

    Parameters
    ----------
    obstacle : Obstacle
        Triangle surface; ``obstacle.closed`` selects the sign method.
    """

    def __init__(self, obstacle: Obstacle):
        self.obstacle = obstacle
        v = np.asarray(obstacle.vertices, dtype=np.float64)
        f = np.asarray(obstacle.faces, dtype=np.int64)
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        cross = np.cross(b - a, c - a)
        area2 = np.linalg.norm(cross, axis=1)
        scale = max(1.0, float(np.abs(v).max()))
        # A zero-area triangle is covered by its edges, which belong to its neighbours.
        keep = area2 > 1e-14 * scale * scale
        self.face_normals = np.zeros_like(cross)
        self.face_normals[keep] = cross[keep] / area2[keep, None]
        a, b, c, n = a[keep], b[keep], c[keep], self.face_normals[keep]
        ab, ac = b - a, c - a
        bx = np.linalg.norm(ab, axis=1)
        e1 = ab / bx[:, None]
        e2 = np.cross(n, e1)
        # packed rows, see _distance_kernels: a | n | e1 | e2 | bx | cx | cy | face
        self.tris = np.ascontiguousarray(
            np.column_stack(
                [a, n, e1, e2, bx, np.einsum("ij,ij->i", ac, e1), np.einsum("ij,ij->i", ac, e2), np.flatnonzero(keep)]
            )
        )
        self.tri_face = np.flatnonzero(keep)
        # Pseudo-normal signs need a clean closed surface; with zero-area triangles in it
        # their fans are incomplete, so the winding number decides instead (exact for a
        # closed surface, only slower).
        self.pseudonormal_sign = bool(obstacle.closed and keep.all())
        if self.pseudonormal_sign:
            self._pseudo_normals(v, f)

    # ------------------------------------------------------------------ sign helpers

    def _pseudo_normals(self, v: np.ndarray, f: np.ndarray):
        """Angle-weighted vertex normals and edge normals (sum of the two face normals)."""
        fn = self.face_normals
        corners = v[f]  # (F, 3, 3)
        vn = np.zeros_like(v)
        for k in range(3):
            e_prev = corners[:, (k + 2) % 3] - corners[:, k]
            e_next = corners[:, (k + 1) % 3] - corners[:, k]
            cos = np.einsum("ij,ij->i", e_prev, e_next) / np.maximum(
                np.linalg.norm(e_prev, axis=1) * np.linalg.norm(e_next, axis=1), 1e-300
            )
            angle = np.arccos(np.clip(cos, -1.0, 1.0))
            np.add.at(vn, f[:, k], angle[:, None] * fn)
        self.vertex_normals = vn
        # edges k: (f[k], f[k+1]); local edge 0 = ab, 1 = bc, 2 = ca
        pairs = np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1).reshape(-1, 2)
        _, inverse = np.unique(np.sort(pairs, axis=1), axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        en = np.zeros((inverse.max() + 1, 3))
        np.add.at(en, inverse, np.repeat(fn, 3, axis=0))
        self.edge_normals = en
        self.face_edges = inverse.reshape(-1, 3)

    # ------------------------------------------------------------------ public

    def signed_distance(self, points, gradient: bool = True, chunk: int = 1 << 20):
        """Signed distance (and gradient) at ``points``.

        Parameters
        ----------
        points : array_like, shape (..., 3)
        gradient : bool
            Also return the unit gradient.
        chunk : int
            Points per batch (bounds the memory).

        Returns
        -------
        d : ndarray, shape (...)
        grad : ndarray, shape (..., 3), only when ``gradient``
        """
        p = np.asarray(points, dtype=np.float64)
        shape = p.shape[:-1]
        p = p.reshape(-1, 3)
        d = np.empty(len(p))
        g = np.empty((len(p), 3)) if gradient else None
        for start in range(0, len(p), chunk):
            sl = slice(start, start + chunk)
            d[sl], gg = self._batch(p[sl])
            if gradient:
                g[sl] = gg
        d = d.reshape(shape)
        return (d, g.reshape(*shape, 3)) if gradient else d

    # ------------------------------------------------------------------ core

    def _batch(self, p: np.ndarray, cell_m: float | None = None):
        """Signed distance and gradient of the points ``p`` (n, 3), binned into cells here."""
        n = len(p)
        if n == 0:
            return np.empty(0), np.empty((0, 3))
        lo, hi = p.min(axis=0), p.max(axis=0)
        if cell_m is None:
            # about 64 points a cell for evenly spread points
            vol = float(np.prod(np.maximum(hi - lo, 1e-9)))
            cell_m = max((vol * 64.0 / n) ** (1 / 3), 1e-9)
        cell = np.floor((p - lo) / cell_m).astype(np.int64)
        dim = cell.max(axis=0) + 1
        key = (cell[:, 0] * dim[1] + cell[:, 1]) * dim[2] + cell[:, 2]
        order = np.argsort(key, kind="stable")
        key = key[order]
        ps = np.ascontiguousarray(p[order])
        fstart = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        fcount = np.diff(np.r_[fstart, n])
        fcell = cell[order[fstart]]
        out_d = np.empty(n)
        out_g = np.empty((n, 3))
        self._cells(ps, fstart, fcount, fcell, order, out_d, out_g)
        return out_d, out_g

    def _cells(self, ps, fstart, fcount, fcell, out_index, out_d, out_g, flo=None, fhi=None):
        """Distances of points ``ps`` (n, 3) grouped in fine cells (CSR ``fstart``, ``fcount``).

        ``fcell`` (f, 3) are the fine cells' integer coordinates; coarse cells group
        ``_COARSE_CELLS`` of them per axis. Point ``i``'s distance and gradient go to
        ``out_d[out_index[i]]`` and ``out_g[out_index[i]]`` (skipped where negative).
        ``flo``, ``fhi`` (f, 3) are the cells' bounding boxes when the caller knows them.

        The kernels run in pieces of at most about :data:`PIECE_PAIRS` point-triangle
        evaluations, with :func:`sbc_cli.interrupts.check` between them: coarse cells in
        groups, the fine cells of a group in pieces (see :func:`_fine_pieces`).
        """
        from . import _distance_kernels as K

        if flo is None:
            flo = np.minimum.reduceat(ps, fstart, axis=0)
            fhi = np.maximum.reduceat(ps, fstart, axis=0)
        coarse = fcell // _COARSE_CELLS
        cdim = coarse.max(axis=0) + 1
        ckey = (coarse[:, 0] * cdim[1] + coarse[:, 1]) * cdim[2] + coarse[:, 2]
        ukey, fcoarse = np.unique(ckey, return_inverse=True)
        fcoarse = fcoarse.reshape(-1).astype(np.int64)
        nc = len(ukey)
        clo = np.full((nc, 3), np.inf)
        chi = np.full((nc, 3), -np.inf)
        np.minimum.at(clo, fcoarse, flo)
        np.maximum.at(chi, fcoarse, fhi)
        ccentre = np.ascontiguousarray((clo + chi) / 2)
        cr = np.linalg.norm(chi - clo, axis=1) / 2
        fcentre = np.ascontiguousarray((flo + fhi) / 2)
        fradius = np.linalg.norm(fhi - flo, axis=1) / 2
        # fine cells in coarse-cell order, so that a group of coarse cells owns a run of them
        forder = np.argsort(fcoarse, kind="stable")
        fptr = np.r_[0, np.cumsum(np.bincount(fcoarse, minlength=nc))]
        closed = self.pseudonormal_sign
        group = max(1, PIECE_PAIRS // max(1, len(self.tris)))
        for g0 in range(0, nc, group):
            g1 = min(nc, g0 + group)
            # coarse level: every coarse cell of the group against every triangle
            dc = _centre_distances(ccentre[g0:g1], self.tris)
            keep = dc <= ((dc.min(axis=1) + 2 * cr[g0:g1]) * (1 + K.CULL_EPS) + K.CULL_EPS)[:, None]
            # candidates of each coarse cell, nearest first (ties by triangle index)
            rows, cols = np.nonzero(keep)
            order = np.lexsort((cols, dc[rows, cols], rows))
            rows, cidx, cdist = rows[order], cols[order], dc[rows[order], cols[order]]
            cptr = np.r_[0, np.cumsum(np.bincount(rows, minlength=g1 - g0))]
            sel = forder[fptr[g0] : fptr[g1]]
            cells = (fstart[sel], fcount[sel], fcentre[sel], fradius[sel], fcoarse[sel] - g0)
            coarse_level = (ccentre[g0:g1], cptr, cidx.astype(np.int64), np.ascontiguousarray(cdist))
            self._fine_pieces(ps, cells, coarse_level, out_index, out_d, out_g)
        if not closed:
            # the kernel wrote unsigned values; the winding number decides the sign
            valid = out_index >= 0
            sign = np.where(winding_number(ps[valid], self.obstacle) > 0.5, -1.0, 1.0)
            idx = out_index[valid]
            out_d[idx] *= sign
            flip = out_d[idx] != 0
            out_g[idx[flip]] *= sign[flip, None]

    def _fine_pieces(self, ps, cells, coarse_level, out_index, out_d, out_g):
        """Run the fine-cell kernel over ``cells`` (start, count, centre, radius, coarse index) in pieces.

        A cell costs at most ``(count + 1) m`` evaluations, ``m`` its coarse cell's candidate
        count; a cell dearer than a piece (:data:`PIECE_PAIRS` times ``_FINE_BOUND_FACTOR``) is cut
        into sub-cells of fewer points (same centre and radius, so the same survivors: the results do
        not change), and consecutive cells are cut into pieces of about that cost.
        """
        from . import _distance_kernels as K

        fstart, fcount, fcentre, fradius, fcoarse = cells
        ccentre, cptr, cidx, cdist = coarse_level
        if len(fstart) == 0:
            return
        m = np.maximum(np.diff(cptr)[fcoarse], 1)
        budget = PIECE_PAIRS * _FINE_BOUND_FACTOR
        parts = np.maximum(1, -(-(fcount + 1) * m // budget))
        if parts.max() > 1:
            fstart, fcount, fcentre, fradius, fcoarse, m = _split_cells(
                fstart, fcount, fcentre, fradius, fcoarse, m, parts
            )
        cost = np.cumsum((fcount + 1) * m)
        bounds = np.r_[0, np.flatnonzero(np.diff(cost // budget)) + 1, len(fstart)]
        closed = self.pseudonormal_sign
        empty_i, empty_f = np.zeros((1, 3), np.int64), np.zeros((1, 3))
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            if a == b:
                continue
            check()
            K.cell_distances(
                ps,
                fstart[a:b],
                fcount[a:b],
                np.ascontiguousarray(fcentre[a:b]),
                fradius[a:b],
                fcoarse[a:b],
                ccentre,
                cptr,
                cidx,
                cdist,
                self.tris,
                closed,
                self.obstacle.faces,
                self.face_normals,
                self.vertex_normals if closed else empty_f,
                self.edge_normals if closed else empty_f,
                self.face_edges if closed else empty_i,
                out_index,
                out_d,
                out_g,
            )
        check()


def _centre_distances(centres: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Distances from centres (c, 3) to every packed triangle, shape (c, T), in pieces of triangles."""
    from . import _distance_kernels as K

    step = max(1, PIECE_PAIRS // max(1, len(centres)))
    if step >= len(tris):
        check()
        return K.centre_distances(centres, tris)
    out = np.empty((len(centres), len(tris)))
    for t0 in range(0, len(tris), step):
        check()
        out[:, t0 : t0 + step] = K.centre_distances(centres, tris[t0 : t0 + step])
    return out


def _split_cells(fstart, fcount, fcentre, fradius, fcoarse, m, parts):
    """Cut cell ``f`` into ``parts[f]`` sub-cells of consecutive points (each keeps the cell's centre and radius)."""
    rep = np.repeat(np.arange(len(fstart)), parts)
    j = np.arange(len(rep)) - np.repeat(np.cumsum(parts) - parts, parts)  # sub-cell number within its cell
    size = -(-fcount[rep] // parts[rep])
    start = fstart[rep] + j * size
    count = np.clip(fstart[rep] + fcount[rep] - start, 0, size)
    keep = count > 0
    rep, start, count = rep[keep], start[keep], count[keep]
    return start, count, fcentre[rep], fradius[rep], fcoarse[rep], m[rep]


def winding_number(points, obstacle: Obstacle, compiled: bool = True) -> np.ndarray:
    """Generalised winding number ``sum_t Omega_t(x) / (4 pi)`` (Jacobson et al. 2013), shape (n,).

    ``Omega_t`` is the signed solid angle of triangle ``t`` (Van Oosterom and Strackee).
    It is 1 inside and 0 outside a closed outward surface and degrades gracefully for
    open ones. Computed in pieces of about :data:`PIECE_PAIRS` point-triangle pairs
    (points, and for a very large surface triangles too), interruptible between them.
    ``compiled=False`` uses numpy instead of the compiled kernel (no first-run compile: for
    a few points, e.g. a sample).
    """
    from . import _distance_kernels as K

    p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    tv = np.ascontiguousarray(obstacle.vertices[obstacle.faces], dtype=np.float64)
    if not compiled:
        return _winding_numbers_numpy(p, tv)
    out = np.empty(len(p))
    nf = max(1, len(tv))
    if nf <= PIECE_PAIRS // _WINDING_MIN_POINTS:
        step = PIECE_PAIRS // nf
        for s in range(0, len(p), step):
            check()
            out[s : s + step] = K.winding_numbers(p[s : s + step], tv)
    else:
        # so many triangles that a piece of enough points to keep every core busy is too dear:
        # sum the solid angles over pieces of triangles as well
        tstep = PIECE_PAIRS // _WINDING_MIN_POINTS
        for s in range(0, len(p), _WINDING_MIN_POINTS):
            acc = np.zeros(len(p[s : s + _WINDING_MIN_POINTS]))
            for t0 in range(0, len(tv), tstep):
                check()
                acc += K.winding_numbers(p[s : s + _WINDING_MIN_POINTS], tv[t0 : t0 + tstep])
            out[s : s + _WINDING_MIN_POINTS] = acc
    check()
    return out


def _winding_numbers_numpy(p: np.ndarray, tv: np.ndarray) -> np.ndarray:
    """:func:`_distance_kernels.winding_numbers` in numpy, point by point over pieces of triangles."""
    out = np.empty(len(p))
    step = max(1, (1 << 20) // max(1, len(tv)))
    for s in range(0, len(p), step):
        check()
        q = p[s : s + step, None, None, :]
        a, b, c = tv[None, :, 0] - q[:, :, 0], tv[None, :, 1] - q[:, :, 0], tv[None, :, 2] - q[:, :, 0]
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        det = np.einsum("...i,...i->...", a, np.cross(b, c))
        dot = lambda x, y: np.einsum("...i,...i->...", x, y)  # noqa: E731
        den = la * lb * lc + dot(a, b) * lc + dot(a, c) * lb + dot(b, c) * la
        out[s : s + step] = (2.0 * np.arctan2(det, den)).sum(axis=1) / (4.0 * np.pi)
    return out


def signed_distance(points, obstacle: Obstacle, gradient: bool = True):
    """Exact signed distance (and unit gradient) from ``points`` (..., 3) to ``obstacle``."""
    return SurfaceQuery(obstacle).signed_distance(points, gradient=gradient)


def esdf_on_grid(
    obstacle: Obstacle,
    grid: Grid,
    consume: Callable[[slice, np.ndarray, np.ndarray], None] | None = None,
    slab_nodes: int = 1 << 20,
):
    """Signed distance and gradient at every node of ``grid``, computed slab by slab along x.

    Parameters
    ----------
    obstacle : Obstacle
    grid : Grid
    consume : callable, optional
        ``consume(x_slice, distance (nx', ny, nz), gradient (nx', ny, nz, 3))`` gets each
        slab as it is done (write it to disk, advance a progress bar). Without it the
        whole arrays are returned.
    slab_nodes : int
        About how many nodes a slab holds (bounds the memory).

    Returns
    -------
    (distance, gradient) float32 arrays of shapes (nx, ny, nz) and (nx, ny, nz, 3),
    or None when ``consume`` is given.
    """
    query = SurfaceQuery(obstacle)
    nx, ny, nz = grid.shape
    B = _FINE_NODES
    slab = max(B, (slab_nodes // (ny * nz)) // B * B)
    full = None
    if consume is None:
        full = (np.empty(grid.shape, np.float32), np.empty((*grid.shape, 3), np.float32))
    _, y, z = grid.axes()
    ys, zs = _padded_axis(y, B), _padded_axis(z, B)
    x_all = _padded_axis(grid.axis(0), B)
    for x0 in range(0, nx, slab):
        sl = slice(x0, min(nx, x0 + slab))
        sx = sl.stop - x0
        xs = x_all[x0 : x0 + -(-sx // B) * B]
        ps, cells, index = _block_points(xs, ys, zs, B, (sx, ny, nz))
        m = len(ps)
        d = np.empty(sx * ny * nz, np.float32)
        g = np.empty((sx * ny * nz, 3), np.float32)
        # cell boxes from the axes: cell (i, j, k) spans nodes B i .. B i + B - 1
        lo = np.stack([xs[cells[:, 0] * B], ys[cells[:, 1] * B], zs[cells[:, 2] * B]], axis=1)
        hi = np.stack([xs[cells[:, 0] * B + B - 1], ys[cells[:, 1] * B + B - 1], zs[cells[:, 2] * B + B - 1]], axis=1)
        query._cells(ps, np.arange(0, m, B**3), np.full(m // B**3, B**3), cells, index, d, g, lo, hi)
        d = d.reshape(sx, ny, nz)
        g = g.reshape(sx, ny, nz, 3)
        if consume is None:
            full[0][sl], full[1][sl] = d, g
        else:
            consume(sl, d, g)
    return full


def _padded_axis(axis: np.ndarray, block: int) -> np.ndarray:
    """Node coordinates extended by whole spacings to a multiple of ``block`` nodes."""
    n = -(-len(axis) // block) * block
    step = axis[1] - axis[0]
    return np.r_[axis, axis[-1] + step * np.arange(1, n - len(axis) + 1)]


def _block_points(xs, ys, zs, block: int, shape):
    """Points of the box ``xs x ys x zs`` ordered cell by cell (cells of block^3 nodes).

    Returns the points (n, 3), the cells' integer coordinates (f, 3), and each point's
    flat index in an array of ``shape`` (the unpadded box), -1 for padding.
    """
    B = block
    bx, by, bz = len(xs) // B, len(ys) // B, len(zs) // B
    full = (bx, by, bz, B, B, B)
    ix = (np.arange(bx)[:, None] * B + np.arange(B)[None, :]).reshape(bx, 1, 1, B, 1, 1)
    iy = (np.arange(by)[:, None] * B + np.arange(B)[None, :]).reshape(1, by, 1, 1, B, 1)
    iz = (np.arange(bz)[:, None] * B + np.arange(B)[None, :]).reshape(1, 1, bz, 1, 1, B)
    ps = np.empty((*full, 3))
    ps[..., 0] = xs[ix]
    ps[..., 1] = ys[iy]
    ps[..., 2] = zs[iz]
    sx, ny, nz = shape
    index = np.where((ix < sx) & (iy < ny) & (iz < nz), (ix * ny + iy) * nz + iz, -1).reshape(-1)
    cells = np.stack(np.meshgrid(np.arange(bx), np.arange(by), np.arange(bz), indexing="ij"), axis=-1).reshape(-1, 3)
    return ps.reshape(-1, 3), cells, index
