"""Compiled inner loops of :mod:`sbc_cli.geometry.distance` (numba; imported only when distances are computed).

Triangles are packed one per row of a ``(T, 16)`` float64 array in their own 2-D frame:
``a (3) | n (3) | e1 (3) | e2 (3) | bx | cx | cy | face index``, with the triangle's
vertices at ``(0, 0)``, ``(bx, 0)``, ``(cx, cy)``, ``cy > 0``, in the ``(e1, e2)`` plane.

The distance kernels are plain loops compiled without the GIL, shared among threads by
:func:`centre_distances` and :func:`cell_distances` (numba's ``parallel=True`` and its generic
sort were most of a first run's compile: issue 14, docs/benchmarks.md "First run").
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ..jit import njit

# Relative slack on the culling test, so that roundoff never drops a true winner.
CULL_EPS = 1e-9

# Below this many point-triangle evaluations a call runs in the calling thread alone.
_THREADED_MIN_PAIRS = 1 << 14


def _threads() -> int:
    """Threads for one kernel call: numba's own count (``NUMBA_NUM_THREADS``, else the CPU count)."""
    import numba

    return max(1, int(numba.config.NUMBA_NUM_THREADS))


def _chunks(pairs: int) -> int:
    """Pieces a call of ``pairs`` evaluations is cut into: a few per thread, so that they balance."""
    n = _threads()
    return 1 if n == 1 or pairs < _THREADED_MIN_PAIRS else 4 * n


def _run_threaded(run, cuts) -> None:
    """``run(cuts[i], cuts[i + 1])`` for every i, on a pool of :func:`_threads` threads; all done on return."""
    spans = [(int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
    if len(spans) <= 1:
        for a, b in spans:
            run(a, b)
        return
    from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait

    from .. import interrupts

    # a pool per call: no thread outlives the call (a forked child must find one thread). A signal
    # is only recorded while the main thread waits on the pool's locks (raised inside them it can
    # leave one held and hang the stop); on one the spans not started are dropped, and it is
    # raised once the running spans are done
    with interrupts.deferred():
        pool = ThreadPoolExecutor(max_workers=min(_threads(), len(spans)), thread_name_prefix="sbc-distance")
        try:
            pending = {pool.submit(run, a, b) for a, b in spans}
            while pending and not interrupts.requested():
                done, pending = wait(pending, timeout=0.05, return_when=FIRST_EXCEPTION)
                for fut in done:
                    fut.result()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    interrupts.check()


@njit(cache=True, inline="always")
def _segment(s, t, sx, sy, ex, ey):
    """Squared distance from (s, t) to the segment (sx, sy)-(ex, ey) and the clamped parameter."""
    ux, uy = ex - sx, ey - sy
    ll = ux * ux + uy * uy
    lam = ((s - sx) * ux + (t - sy) * uy) / ll
    if lam < 0.0:
        lam = 0.0
    elif lam > 1.0:
        lam = 1.0
    rx, ry = s - sx - lam * ux, t - sy - lam * uy
    return rx * rx + ry * ry, lam


@njit(cache=True)
def closest(px, py, pz, tri):
    """Closest point of one packed triangle to p: (squared distance, s, t, region).

    The closest point is ``a + s e1 + t e2``; region 0 face, 1/2/3 vertex a/b/c,
    4/5/6 edge ab/bc/ca.
    """
    dx, dy, dz = px - tri[0], py - tri[1], pz - tri[2]
    h = dx * tri[3] + dy * tri[4] + dz * tri[5]
    s = dx * tri[6] + dy * tri[7] + dz * tri[8]
    t = dx * tri[9] + dy * tri[10] + dz * tri[11]
    bx, cx, cy = tri[12], tri[13], tri[14]
    # inside the triangle: left of every directed edge a->b->c->a
    if t >= 0.0 and (cx - bx) * t - cy * (s - bx) >= 0.0 and -cx * (t - cy) + cy * (s - cx) >= 0.0:
        return h * h, s, t, 0
    e0, l0 = _segment(s, t, 0.0, 0.0, bx, 0.0)
    e1, l1 = _segment(s, t, bx, 0.0, cx, cy)
    e2, l2 = _segment(s, t, cx, cy, 0.0, 0.0)
    if e0 <= e1 and e0 <= e2:
        region = 1 if l0 == 0.0 else (2 if l0 == 1.0 else 4)
        return h * h + e0, l0 * bx, 0.0, region
    if e1 <= e2:
        region = 2 if l1 == 0.0 else (3 if l1 == 1.0 else 5)
        return h * h + e1, bx + l1 * (cx - bx), l1 * cy, region
    region = 3 if l2 == 0.0 else (1 if l2 == 1.0 else 6)
    return h * h + e2, cx - l2 * cx, cy - l2 * cy, region


# Runs of this length are sorted by insertion, then merged (see _stable_sort).
_RUN = 16


@njit(cache=True, inline="always")
def _stable_sort(key, val, n):
    """Sort ``key[:n]`` ascending in place, ``val[:n]`` along, keeping the order of equal keys (no NaN keys).

    The order ``np.argsort(kind="mergesort")`` gives, written out: numba's generic sort took
    seconds of compile on every first run, for the few candidates a cell has. Runs of
    :data:`_RUN` by insertion (the candidates come nearly sorted, in coarse order), then
    bottom-up merges that take the left run's element on ties.
    """
    for r0 in range(0, n, _RUN):
        r1 = min(r0 + _RUN, n)
        for i in range(r0 + 1, r1):
            k = key[i]
            v = val[i]
            j = i - 1
            while j >= r0 and key[j] > k:
                key[j + 1] = key[j]
                val[j + 1] = val[j]
                j -= 1
            key[j + 1] = k
            val[j + 1] = v
    if n <= _RUN:
        return
    bk = np.empty(n)
    bv = np.empty(n, dtype=np.int64)
    width = _RUN
    while width < n:
        for a in range(0, n, 2 * width):
            m = min(a + width, n)
            b = min(a + 2 * width, n)
            i = a
            j = m
            for o in range(a, b):
                if j >= b or (i < m and not key[j] < key[i]):
                    bk[o] = key[i]
                    bv[o] = val[i]
                    i += 1
                else:
                    bk[o] = key[j]
                    bv[o] = val[j]
                    j += 1
        for o in range(n):
            key[o] = bk[o]
            val[o] = bv[o]
        width *= 2


@njit(cache=True, nogil=True)
def _centre_rows(centres, tris, out):
    """Distances from cell centres (c, 3) to every triangle, into ``out`` (c, T)."""
    for i in range(centres.shape[0]):
        for k in range(tris.shape[0]):
            out[i, k] = math.sqrt(closest(centres[i, 0], centres[i, 1], centres[i, 2], tris[k])[0])


def centre_distances(centres, tris):
    """Distances from cell centres (c, 3) to every triangle, shape (c, T) (rows shared among threads)."""
    out = np.empty((centres.shape[0], tris.shape[0]))
    cuts = np.linspace(0, centres.shape[0], _chunks(centres.shape[0] * tris.shape[0]) + 1).astype(np.int64)
    _run_threaded(lambda a, b: _centre_rows(centres[a:b], tris, out[a:b]), cuts)
    return out


def cell_distances(
    ps,
    fstart,
    fcount,
    fcentre,
    fradius,
    fcoarse,
    ccentre,
    cptr,
    cidx,
    cdist,
    tris,
    closed,
    faces,
    face_normals,
    vertex_normals,
    edge_normals,
    face_edges,
    out_index,
    out_d,
    out_g,
):
    """Exact distance and gradient of every point, cell by cell.

    For each fine cell: distances from its centre to the candidates of its coarse cell,
    drop those further than ``min + 2 radius`` (they cannot be closest to any point of
    the cell), then test each point against the survivors in order of centre distance,
    stopping once ``d_k(centre) - |p - centre|`` exceeds the best distance found. Equal
    distances go to the lowest triangle index. When ``closed``, the sign is that of ``(p - q) . N`` with ``N`` the
    angle-weighted pseudo-normal of the closest feature; otherwise ``out_d`` is unsigned
    and the caller applies the sign. ``out_g = sign (p - q) / |p - q|``, or the unit
    feature normal on the surface. Point ``i`` is written at ``out_index[i]`` of the
    outputs (skipped where it is negative: padding).
    """
    # the cells are independent: contiguous runs of them, balanced by their cost (points + 1)
    # x candidates, go to threads (compiled without the GIL); a plain loop compiles in a
    # fraction of the time numba's parallel loop takes, on every first run
    nf = fstart.shape[0]
    if nf == 0:
        return
    cost = np.cumsum((fcount + 1) * np.maximum(cptr[fcoarse + 1] - cptr[fcoarse], 1))
    nchunk = _chunks(int(cost[-1]))
    cuts = np.r_[0, np.searchsorted(cost, cost[-1] * np.arange(1, nchunk) / nchunk), nf].astype(np.int64)
    args = (ps, fstart, fcount, fcentre, fradius, fcoarse, ccentre, cptr, cidx, cdist, tris, closed, faces)
    normals = (face_normals, vertex_normals, edge_normals, face_edges, out_index, out_d, out_g)
    _run_threaded(lambda lo, hi: _cell_range(lo, hi, *args, *normals), cuts)


@njit(cache=True, nogil=True)
def _cell_range(
    lo,
    hi,
    ps,
    fstart,
    fcount,
    fcentre,
    fradius,
    fcoarse,
    ccentre,
    cptr,
    cidx,
    cdist,
    tris,
    closed,
    faces,
    face_normals,
    vertex_normals,
    edge_normals,
    face_edges,
    out_index,
    out_d,
    out_g,
):
    """Fine cells ``lo .. hi - 1`` of :func:`cell_distances`: each one's survivors, then its points."""
    for f in range(lo, hi):
        c = fcoarse[f]
        k0, k1 = cptr[c], cptr[c + 1]
        m = k1 - k0
        # the coarse candidates come sorted by their distance to the coarse centre, and
        # d_k(fine centre) >= d_k(coarse centre) - |fine centre - coarse centre|, so the
        # scan stops once no later candidate can be within the cull limit
        off = math.sqrt(
            (fcentre[f, 0] - ccentre[c, 0]) ** 2
            + (fcentre[f, 1] - ccentre[c, 1]) ** 2
            + (fcentre[f, 2] - ccentre[c, 2]) ** 2
        )
        dc = np.empty(m)
        kk = np.empty(m, dtype=np.int64)
        nd = 0
        dmin = np.inf
        for j in range(k0, k1):
            if cdist[j] - off > (dmin + 2.0 * fradius[f]) * (1.0 + CULL_EPS) + CULL_EPS:
                break
            d = math.sqrt(closest(fcentre[f, 0], fcentre[f, 1], fcentre[f, 2], tris[cidx[j]])[0])
            dc[nd] = d
            kk[nd] = cidx[j]
            nd += 1
            if d < dmin:
                dmin = d
        limit = (dmin + 2.0 * fradius[f]) * (1.0 + CULL_EPS) + CULL_EPS
        # survivors in place, in candidate order, then sorted by centre distance so that each
        # point can stop early (stable: equal distances keep the candidates' order)
        ns = 0
        for j in range(nd):
            if dc[j] <= limit:
                dc[ns] = dc[j]
                kk[ns] = kk[j]
                ns += 1
        _stable_sort(dc, kk, ns)
        surv = kk
        sdc = dc
        cx0, cy0, cz0 = fcentre[f, 0], fcentre[f, 1], fcentre[f, 2]
        for i in range(fstart[f], fstart[f] + fcount[f]):
            px, py, pz = ps[i, 0], ps[i, 1], ps[i, 2]
            rp = math.sqrt((px - cx0) ** 2 + (py - cy0) ** 2 + (pz - cz0) ** 2)
            best = np.inf
            bk = surv[0]
            s = t = 0.0
            region = 0
            for j in range(ns):
                # d_k(p) >= d_k(centre) - |p - centre|, and later survivors only grow
                lb = sdc[j] - rp
                if lb > 0.0 and lb * lb > best * (1.0 + CULL_EPS) + CULL_EPS:
                    break
                k = surv[j]
                tk = tris[k]
                # the distance to the triangle's plane is a lower bound: skip if it loses
                h = (px - tk[0]) * tk[3] + (py - tk[1]) * tk[4] + (pz - tk[2]) * tk[5]
                if h * h > best:
                    continue
                d2, sk, tk2, rk = closest(px, py, pz, tk)
                if d2 < best or (d2 == best and k < bk):
                    best = d2
                    bk = k
                    s, t, region = sk, tk2, rk
            tri = tris[bk]
            dx = px - (tri[0] + s * tri[6] + t * tri[9])
            dy = py - (tri[1] + s * tri[7] + t * tri[10])
            dz = pz - (tri[2] + s * tri[8] + t * tri[11])
            face = int(tri[15])
            nx, ny, nz = face_normals[face, 0], face_normals[face, 1], face_normals[face, 2]
            if closed and region > 0:
                if region <= 3:
                    v = faces[face, region - 1]
                    nx, ny, nz = vertex_normals[v, 0], vertex_normals[v, 1], vertex_normals[v, 2]
                else:
                    e = face_edges[face, region - 4]
                    nx, ny, nz = edge_normals[e, 0], edge_normals[e, 1], edge_normals[e, 2]
            sign = 1.0
            if closed and dx * nx + dy * ny + dz * nz < 0.0:
                sign = -1.0
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            o = out_index[i]
            if o < 0:
                continue
            out_d[o] = sign * dist
            # below 1e-100 m the point is on the surface (and squares of the offsets underflow)
            if dist > 1e-100:
                out_g[o, 0] = sign * dx / dist
                out_g[o, 1] = sign * dy / dist
                out_g[o, 2] = sign * dz / dist
            else:
                nn = max(math.sqrt(nx * nx + ny * ny + nz * nz), 1e-300)
                out_g[o, 0] = nx / nn
                out_g[o, 1] = ny / nn
                out_g[o, 2] = nz / nn


@njit(cache=True, parallel=True)
def winding_numbers(ps, tri_vertices):
    """Generalised winding number of each point (n, 3) for triangles (F, 3, 3)."""
    n, nf = ps.shape[0], tri_vertices.shape[0]
    out = np.empty(n)
    for i in prange(n):
        acc = 0.0
        for k in range(nf):
            ax = tri_vertices[k, 0, 0] - ps[i, 0]
            ay = tri_vertices[k, 0, 1] - ps[i, 1]
            az = tri_vertices[k, 0, 2] - ps[i, 2]
            bx = tri_vertices[k, 1, 0] - ps[i, 0]
            by = tri_vertices[k, 1, 1] - ps[i, 1]
            bz = tri_vertices[k, 1, 2] - ps[i, 2]
            cx = tri_vertices[k, 2, 0] - ps[i, 0]
            cy = tri_vertices[k, 2, 1] - ps[i, 1]
            cz = tri_vertices[k, 2, 2] - ps[i, 2]
            la = math.sqrt(ax * ax + ay * ay + az * az)
            lb = math.sqrt(bx * bx + by * by + bz * bz)
            lc = math.sqrt(cx * cx + cy * cy + cz * cz)
            det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
            den = la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (ax * cx + ay * cy + az * cz) * lb
            den += (bx * cx + by * cy + bz * cz) * la
            acc += 2.0 * math.atan2(det, den)
        out[i] = acc / (4.0 * math.pi)
    return out
