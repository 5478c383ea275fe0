"""Compiled one-state safety filter: :meth:`sbc_cli.filter.barrier.SafetyFilter.step` (numba).

Every function repeats, for one state, the operations of the batched path in the same order
(``barrier.SafetyFilter._filter``, ``qp.solve_sbc_qp``, ``qp.max_margin``, ``barrier.sbc_rows``),
so that the answers are equal, not only close: no reassociated sums, no fused multiply-adds
(numba keeps IEEE order unless ``fastmath`` is set), ``np.where``/``np.maximum`` replaced by
branches with the same NaN behaviour, and IEEE division (``error_model="numpy"``: 0/0 is NaN
where numpy gives NaN, not an exception). Two reductions follow ``sbc_cli.frames``' einsum,
whose order this numpy uses (tests/test_step.py checks it): ``R^T v`` adds its three terms
in order, ``R v`` as ``(t0 + t2) + t1``.

The map is sampled by the map's own kernel, ``sbc_cli.maps._sample_kernels.sample_map``.
numba's disk cache does not see changes in called functions: after editing that kernel,
touch this file (or clear the cache) so that ``step`` is recompiled with it.

Inputs were checked or will be re-checked by the batched path: any input the batched path
would reject (NaN, a non-finite row, a speed above 1e100) returns ``code = 1``, and the
caller then runs the batched path to raise its error.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import njit
from ..maps.sample import sample_kernel
from .qp import DEGEN_TOL, FEAS_TOL, MULT_TOL  # globals of this module too: the kernels read them when compiled

_BIG = 1e300
_MAX_SPEED = 1e100

sample_map = sample_kernel()  # the maps' own lookup, called from the kernels below

UNMODIFIED, MODIFIED, INFEASIBLE, COLLISION = 0, 1, 2, 3

_jit = njit(cache=True, nogil=True, error_model="numpy")


# ------------------------------------------------------------------ small vector helpers


@_jit
def _dot(a0, a1, a2, b0, b1, b2):
    return a0 * b0 + a1 * b1 + a2 * b2


@_jit
def _maximum(a, b):
    """np.maximum of two floats: NaN if either is NaN, else a if a >= b."""
    if a != a or b != b:
        return np.nan
    return a if a >= b else b


@_jit
def _perp_unit(n0, n1, n2):
    """qp._perp_unit: n x e_k / |.|, k = argmin |n_k| (first on ties)."""
    k = 0
    m = abs(n0)
    if abs(n1) < m:
        k = 1
        m = abs(n1)
    if abs(n2) < m:
        k = 2
    e0 = 1.0 if k == 0 else 0.0
    e1 = 1.0 if k == 1 else 0.0
    e2 = 1.0 if k == 2 else 0.0
    p0 = n1 * e2 - n2 * e1
    p1 = n2 * e0 - n0 * e2
    p2 = n0 * e1 - n1 * e0
    s = math.sqrt(_dot(p0, p1, p2, p0, p1, p2))
    return p0 / s, p1 / s, p2 / s


# --------------------------------------------------------------------------- the QP


@_jit
def _normalise_rows(A, b):
    """qp._normalise_rows for one problem: n (m, 3), beta (m,), zero_infeasible."""
    m = A.shape[0]
    n = np.empty((m, 3))
    beta = np.empty(m)
    common = True
    for i in range(m):
        nrm2 = _dot(A[i, 0], A[i, 1], A[i, 2], A[i, 0], A[i, 1], A[i, 2])
        if not (nrm2 >= 1e-250 and nrm2 <= 1e250):
            common = False
    zinf = False
    for i in range(m):
        if common:
            nrm = math.sqrt(_dot(A[i, 0], A[i, 1], A[i, 2], A[i, 0], A[i, 1], A[i, 2]))
            for k in range(3):
                n[i, k] = A[i, k] / nrm
            beta[i] = min(max(b[i] / nrm, -_BIG), _BIG)
            continue
        # scale first: |a|^2 must not overflow or underflow
        mx = max(abs(A[i, 0]), abs(A[i, 1]), abs(A[i, 2]))
        zero = mx == 0
        if zero:
            mx = 1.0
        for k in range(3):
            n[i, k] = A[i, k] / mx
        nrm = 1.0 if zero else math.sqrt(_dot(n[i, 0], n[i, 1], n[i, 2], n[i, 0], n[i, 1], n[i, 2]))
        for k in range(3):
            n[i, k] = n[i, k] / nrm
        beta[i] = -np.inf if zero else min(max(b[i] / mx / nrm, -_BIG), _BIG)  # -inf: a void row
        zinf = zinf or (zero and b[i] > 0)
    return n, beta, zinf


@_jit
def _one_row(n, beta, u, al):
    """qp._solve_one_row_impl for one unit (or void) row; -> u0, u1, u2, status."""
    n0, n1, n2 = n[0], n[1], n[2]
    uu = _dot(u[0], u[1], u[2], u[0], u[1], u[2])
    r = math.sqrt(uu)
    tol = FEAS_TOL * (1.0 + al + r)
    nu = _dot(n0, n1, n2, u[0], u[1], u[2])
    viol = beta - nu
    a2 = al * al
    unmod = viol <= tol and uu <= a2
    vp = viol > tol
    lam = viol if vp else 0.0
    p0, p1, p2 = u[0] + lam * n0, u[1] + lam * n1, u[2] + lam * n2
    takep = vp and _dot(p0, p1, p2, p0, p1, p2) <= a2 + 2.0 * al * tol
    scale = al / (r if r > 0 else 1.0) if r > al else 1.0
    takeq = not (unmod or takep) and (not math.isfinite(beta) or scale * nu - beta >= -tol)
    if takep:
        o0, o1, o2 = p0, p1, p2
    else:
        s = scale if takeq else 1.0
        o0, o1, o2 = u[0] * s, u[1] * s, u[2] * s
    st = UNMODIFIED if unmod else MODIFIED
    if not (unmod or takep or takeq):
        if beta > al + tol:  # the plane misses the ball: max-margin command alpha n
            o0, o1, o2 = al * n0, al * n1, al * n2
            st = INFEASIBLE
        else:
            rc = math.sqrt(_maximum(al * al - beta * beta, 0.0))
            w0, w1, w2 = u[0] - nu * n0, u[1] - nu * n1, u[2] - nu * n2
            wn = math.sqrt(_dot(w0, w1, w2, w0, w1, w2))
            if wn == 0:
                d0, d1, d2 = _perp_unit(n0, n1, n2)
            else:
                s = wn if wn > 0 else 1.0
                d0, d1, d2 = w0 / s, w1 / s, w2 / s
            o0, o1, o2 = beta * n0 + rc * d0, beta * n1 + rc * d1, beta * n2 + rc * d2
    if _dot(o0, o1, o2, o0, o1, o2) > a2:  # rounding / tolerance only
        k = al / math.sqrt(_dot(o0, o1, o2, o0, o1, o2))
        o0, o1, o2 = o0 * k, o1 * k, o2 * k
    return o0, o1, o2, st


@_jit
def _candidate(kind, i, j, k, n, beta, u, al, tol):
    """One candidate of qp._enumerate: kind 0 ball, 1 plane, 2 two planes, 3 ball + plane,
    4 three planes, 5 ball + two planes; -> u0, u1, u2, ok (well posed, multipliers >= -tol)."""
    if kind == 0:  # _cand_ball
        r = math.sqrt(_dot(u[0], u[1], u[2], u[0], u[1], u[2]))
        safe = r > 0
        s = al / (r if safe else 1.0) if safe else 0.0
        return u[0] * s, u[1] * s, u[2] * s, safe and al > 0 and r - al >= -tol
    if kind == 1:  # _cand_plane1
        lam = beta[i] - _dot(n[i, 0], n[i, 1], n[i, 2], u[0], u[1], u[2])
        ok = math.isfinite(beta[i]) and lam >= -tol
        return u[0] + lam * n[i, 0], u[1] + lam * n[i, 1], u[2] + lam * n[i, 2], ok
    if kind == 2:  # _cand_plane2
        c = _dot(n[i, 0], n[i, 1], n[i, 2], n[j, 0], n[j, 1], n[j, 2])
        x0 = n[i, 1] * n[j, 2] - n[i, 2] * n[j, 1]
        x1 = n[i, 2] * n[j, 0] - n[i, 0] * n[j, 2]
        x2 = n[i, 0] * n[j, 1] - n[i, 1] * n[j, 0]
        s2 = _dot(x0, x1, x2, x0, x1, x2)
        good = s2 > DEGEN_TOL
        if not good:
            s2 = 1.0
        ri = beta[i] - _dot(n[i, 0], n[i, 1], n[i, 2], u[0], u[1], u[2])
        rj = beta[j] - _dot(n[j, 0], n[j, 1], n[j, 2], u[0], u[1], u[2])
        li = (ri - c * rj) / s2
        lj = (rj - c * ri) / s2
        ok = good and math.isfinite(ri + rj) and li >= -tol and lj >= -tol
        return (
            u[0] + li * n[i, 0] + lj * n[j, 0],
            u[1] + li * n[i, 1] + lj * n[j, 1],
            u[2] + li * n[i, 2] + lj * n[j, 2],
            ok,
        )
    if kind == 3:  # _cand_ball_plane
        r = math.sqrt(_maximum(al * al - beta[i] * beta[i], 0.0))
        nu = _dot(n[i, 0], n[i, 1], n[i, 2], u[0], u[1], u[2])
        q0, q1, q2 = u[0] - nu * n[i, 0], u[1] - nu * n[i, 1], u[2] - nu * n[i, 2]
        qn = math.sqrt(_dot(q0, q1, q2, q0, q1, q2))
        if qn > 0:
            d0, d1, d2 = q0 / qn, q1 / qn, q2 / qn
        else:
            d0, d1, d2 = _perp_unit(n[i, 0], n[i, 1], n[i, 2])
        rpos = r > 0
        mu = qn / (r if rpos else 1.0) - 1.0
        lam = (1.0 + mu) * beta[i] - nu
        ok = math.isfinite(beta[i]) and rpos and mu * al >= -tol and lam >= -tol
        return beta[i] * n[i, 0] + r * d0, beta[i] * n[i, 1] + r * d1, beta[i] * n[i, 2] + r * d2, ok
    if kind == 4:  # _cand_plane3: cofactors of [n_i n_j n_k]
        a0, a1, a2 = n[i, 0], n[i, 1], n[i, 2]
        b0, b1, b2 = n[j, 0], n[j, 1], n[j, 2]
        e0, e1, e2 = n[k, 0], n[k, 1], n[k, 2]
        jk0, jk1, jk2 = b1 * e2 - b2 * e1, b2 * e0 - b0 * e2, b0 * e1 - b1 * e0
        ki0, ki1, ki2 = e1 * a2 - e2 * a1, e2 * a0 - e0 * a2, e0 * a1 - e1 * a0
        ij0, ij1, ij2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        det = _dot(a0, a1, a2, jk0, jk1, jk2)
        good = abs(det) > DEGEN_TOL
        if not good:
            det = 1.0
        bi, bj, bk = beta[i], beta[j], beta[k]
        o0 = (bi * jk0 + bj * ki0 + bk * ij0) / det
        o1 = (bi * jk1 + bj * ki1 + bk * ij1) / det
        o2 = (bi * jk2 + bj * ki2 + bk * ij2) / det
        v0, v1, v2 = o0 - u[0], o1 - u[1], o2 - u[2]
        li = _dot(v0, v1, v2, jk0, jk1, jk2) / det
        lj = _dot(v0, v1, v2, ki0, ki1, ki2) / det
        lk = _dot(v0, v1, v2, ij0, ij1, ij2) / det
        ok = good and math.isfinite(bi + bj + bk) and li >= -tol and lj >= -tol and lk >= -tol
        return o0, o1, o2, ok
    # kind 5, _cand_ball_plane2: the line of planes i, j met with the sphere
    c = _dot(n[i, 0], n[i, 1], n[i, 2], n[j, 0], n[j, 1], n[j, 2])
    x0 = n[i, 1] * n[j, 2] - n[i, 2] * n[j, 1]
    x1 = n[i, 2] * n[j, 0] - n[i, 0] * n[j, 2]
    x2 = n[i, 0] * n[j, 1] - n[i, 1] * n[j, 0]
    s2 = _dot(x0, x1, x2, x0, x1, x2)
    good = s2 > DEGEN_TOL
    if not good:
        s2 = 1.0
    sq = math.sqrt(s2)
    e0, e1, e2 = x0 / sq, x1 / sq, x2 / sq
    gi = (beta[i] - c * beta[j]) / s2
    gj = (beta[j] - c * beta[i]) / s2
    c0, c1, c2 = gi * n[i, 0] + gj * n[j, 0], gi * n[i, 1] + gj * n[j, 1], gi * n[i, 2] + gj * n[j, 2]
    r = math.sqrt(_maximum(al * al - _dot(c0, c1, c2, c0, c1, c2), 0.0))
    t = _dot(e0, e1, e2, u[0], u[1], u[2])
    sr = (1.0 if t >= 0 else -1.0) * r
    o0, o1, o2 = c0 + sr * e0, c1 + sr * e1, c2 + sr * e2
    rpos = r > 0
    mu = abs(t) / (r if rpos else 1.0) - 1.0
    v0, v1, v2 = (1.0 + mu) * o0 - u[0], (1.0 + mu) * o1 - u[1], (1.0 + mu) * o2 - u[2]
    wi = _dot(n[i, 0], n[i, 1], n[i, 2], v0, v1, v2)
    wj = _dot(n[j, 0], n[j, 1], n[j, 2], v0, v1, v2)
    li = (wi - c * wj) / s2
    lj = (wj - c * wi) / s2
    ok = good and math.isfinite(beta[i] + beta[j]) and rpos and mu * al >= -tol and li >= -tol and lj >= -tol
    return o0, o1, o2, ok


@_jit
def _feasible(n, beta, o0, o1, o2, al, tol):
    """qp._feasible with the ball: every row n_i.u >= beta_i - tol and |u| <= alpha + tol."""
    for i in range(n.shape[0]):
        if not (n[i, 0] * o0 + n[i, 1] * o1 + n[i, 2] * o2 - beta[i] >= -tol):
            return False
    return math.sqrt(_dot(o0, o1, o2, o0, o1, o2)) <= al + tol


@_jit
def _candidates(m):
    """(kind, i, j, k) of qp._stages(m, use_ball=True), in its order."""
    n1 = 1 + m
    n2 = m * (m - 1) // 2 + m
    n3 = m * (m - 1) * (m - 2) // 6 + m * (m - 1) // 2
    out = np.empty((n1 + n2 + n3, 4), np.int64)
    c = 0
    out[c] = (0, 0, 0, 0)
    c += 1
    for i in range(m):
        out[c] = (1, i, 0, 0)
        c += 1
    for i in range(m):
        for j in range(i + 1, m):
            out[c] = (2, i, j, 0)
            c += 1
    for i in range(m):
        out[c] = (3, i, 0, 0)
        c += 1
    for i in range(m):
        for j in range(i + 1, m):
            for k in range(j + 1, m):
                out[c] = (4, i, j, k)
                c += 1
    for i in range(m):
        for j in range(i + 1, m):
            out[c] = (5, i, j, 0)
            c += 1
    return out


@_jit
def _enumerate(n, beta, u, al):
    """qp._enumerate for one problem (with the ball): -> u0, u1, u2, found, unmodified."""
    s = 1.0 + (al if math.isfinite(al) else 0.0) + math.sqrt(_dot(u[0], u[1], u[2], u[0], u[1], u[2]))
    ftol, mtol = FEAS_TOL * s, MULT_TOL * s
    if _feasible(n, beta, u[0], u[1], u[2], al, ftol):
        return u[0], u[1], u[2], True, True
    cands = _candidates(n.shape[0])
    for c in range(cands.shape[0]):  # pass 1: the first candidate that satisfies KKT
        o0, o1, o2, ok = _candidate(cands[c, 0], cands[c, 1], cands[c, 2], cands[c, 3], n, beta, u, al, mtol)
        if ok and _feasible(n, beta, o0, o1, o2, al, ftol):
            return o0, o1, o2, True, False
    best = np.inf  # pass 2: the least-cost feasible candidate
    b0 = b1 = b2 = 0.0
    for c in range(cands.shape[0]):
        o0, o1, o2, _ = _candidate(cands[c, 0], cands[c, 1], cands[c, 2], cands[c, 3], n, beta, u, al, mtol)
        cost = _dot(o0 - u[0], o1 - u[1], o2 - u[2], o0 - u[0], o1 - u[1], o2 - u[2])
        if _feasible(n, beta, o0, o1, o2, al, ftol) and cost < best:
            best, b0, b1, b2 = cost, o0, o1, o2
    if math.isfinite(best):
        return b0, b1, b2, True, False
    return 0.0, 0.0, 0.0, False, False


@_jit
def _margin(n, beta, o0, o1, o2):
    """qp._margin: min_i n_i.u - beta_i (NaN if any term is NaN, as np.min)."""
    f = n[0, 0] * o0 + n[0, 1] * o1 + n[0, 2] * o2 - beta[0]
    for i in range(1, n.shape[0]):
        v = n[i, 0] * o0 + n[i, 1] * o1 + n[i, 2] * o2 - beta[i]
        if v < f or v != v:
            if f == f:
                f = v
    return f


@_jit
def _consider(n, beta, al, o0, o1, o2, best):
    """The inner ``consider`` of qp._max_margin_normalised: best = (f, u0, u1, u2)."""
    r = math.sqrt(_dot(o0, o1, o2, o0, o1, o2))
    s = al / (r if r > 0 else 1.0) if r > al else 1.0
    o0, o1, o2 = o0 * s, o1 * s, o2 * s
    f = _margin(n, beta, o0, o1, o2)
    if f > best[0]:
        return (f, o0, o1, o2)
    return best


@_jit
def _max_margin_normalised(n, beta, al, u):
    """qp._max_margin_normalised for one problem (see there); -> u0, u1, u2."""
    m = n.shape[0]
    best = (_margin(n, beta, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0)
    any_real = False
    for i in range(m):
        any_real = any_real or math.isfinite(beta[i])
        best = _consider(n, beta, al, al * n[i, 0], al * n[i, 1], al * n[i, 2], best)
    a2 = al * al
    for i in range(m):
        for j in range(i + 1, m):
            ok = math.isfinite(beta[i]) and math.isfinite(beta[j])
            d0, d1, d2 = n[i, 0] - n[j, 0], n[i, 1] - n[j, 1], n[i, 2] - n[j, 2]
            dd = _dot(d0, d1, d2, d0, d1, d2)
            okd = ok and dd > DEGEN_TOL
            db = beta[i] - beta[j] if ok else 0.0
            t = db / (dd if okd else 1.0) if okd else 0.0
            best = _consider(n, beta, al, t * d0, t * d1, t * d2, best)  # least norm
            p0, p1, p2 = n[i, 0] + n[j, 0], n[i, 1] + n[j, 1], n[i, 2] + n[j, 2]
            pp = _dot(p0, p1, p2, p0, p1, p2)
            sd = math.sqrt(dd if okd else 1.0)
            c1 = db / sd
            c2 = math.sqrt(_maximum(a2 - c1 * c1, 0.0))
            okp = okd and pp > DEGEN_TOL and c1 * c1 <= a2
            e10, e11, e12 = d0 / sd, d1 / sd, d2 / sd
            sp = math.sqrt(pp if pp > 0 else 1.0)
            e20, e21, e22 = p0 / sp, p1 / sp, p2 / sp
            for sg in (1.0, -1.0):
                if okp:
                    h = sg * c2
                    best = _consider(n, beta, al, c1 * e10 + h * e20, c1 * e11 + h * e21, c1 * e12 + h * e22, best)
                else:
                    best = _consider(n, beta, al, 0.0, 0.0, 0.0, best)
    for i in range(m):
        for j in range(i + 1, m):
            for k in range(j + 1, m):
                ok = math.isfinite(beta[i]) and math.isfinite(beta[j]) and math.isfinite(beta[k])
                p0, p1, p2 = n[i, 0] - n[j, 0], n[i, 1] - n[j, 1], n[i, 2] - n[j, 2]  # d1
                q0, q1, q2 = n[i, 0] - n[k, 0], n[i, 1] - n[k, 1], n[i, 2] - n[k, 2]  # d2
                b1 = beta[i] - beta[j] if ok else 0.0
                b2 = beta[i] - beta[k] if ok else 0.0
                g11 = _dot(p0, p1, p2, p0, p1, p2)
                g12 = _dot(p0, p1, p2, q0, q1, q2)
                g22 = _dot(q0, q1, q2, q0, q1, q2)
                e0, e1, e2 = p1 * q2 - p2 * q1, p2 * q0 - p0 * q2, p0 * q1 - p1 * q0
                ee = _dot(e0, e1, e2, e0, e1, e2)
                oke = ok and ee > DEGEN_TOL
                ees = ee if oke else 1.0
                s1 = (g22 * b1 - g12 * b2) / ees
                s2 = (g11 * b2 - g12 * b1) / ees
                if oke:
                    c0, c1, c2 = s1 * p0 + s2 * q0, s1 * p1 + s2 * q1, s1 * p2 + s2 * q2
                else:
                    c0 = c1 = c2 = 0.0
                best = _consider(n, beta, al, c0, c1, c2, best)  # least norm on the line
                h = math.sqrt(_maximum(a2 - _dot(c0, c1, c2, c0, c1, c2), 0.0) / ees)
                for sg in (1.0, -1.0):
                    if oke:
                        t = sg * h
                        best = _consider(n, beta, al, c0 + t * e0, c1 + t * e1, c2 + t * e2, best)
                    else:
                        best = _consider(n, beta, al, 0.0, 0.0, 0.0, best)
    for i in range(m):
        for j in range(i + 1, m):
            for k in range(j + 1, m):
                for l in range(k + 1, m):
                    ok = (
                        math.isfinite(beta[i])
                        and math.isfinite(beta[j])
                        and math.isfinite(beta[k])
                        and math.isfinite(beta[l])
                    )
                    p0, p1, p2 = n[i, 0] - n[j, 0], n[i, 1] - n[j, 1], n[i, 2] - n[j, 2]  # d1
                    q0, q1, q2 = n[i, 0] - n[k, 0], n[i, 1] - n[k, 1], n[i, 2] - n[k, 2]  # d2
                    w0, w1, w2 = n[i, 0] - n[l, 0], n[i, 1] - n[l, 1], n[i, 2] - n[l, 2]  # d3
                    x0, x1, x2 = q1 * w2 - q2 * w1, q2 * w0 - q0 * w2, q0 * w1 - q1 * w0  # c23
                    y0, y1, y2 = w1 * p2 - w2 * p1, w2 * p0 - w0 * p2, w0 * p1 - w1 * p0  # c31
                    z0, z1, z2 = p1 * q2 - p2 * q1, p2 * q0 - p0 * q2, p0 * q1 - p1 * q0  # c12
                    det = _dot(p0, p1, p2, x0, x1, x2)
                    okd = ok and abs(det) > DEGEN_TOL
                    dets = det if okd else 1.0
                    b1 = beta[i] - beta[j] if ok else 0.0
                    b2 = beta[i] - beta[k] if ok else 0.0
                    b3 = beta[i] - beta[l] if ok else 0.0
                    if okd:
                        o0 = (b1 * x0 + b2 * y0 + b3 * z0) / dets
                        o1 = (b1 * x1 + b2 * y1 + b3 * z1) / dets
                        o2 = (b1 * x2 + b2 * y2 + b3 * z2) / dets
                    else:
                        o0 = o1 = o2 = 0.0
                    best = _consider(n, beta, al, o0, o1, o2, best)
    if any_real:
        return best[1], best[2], best[3]
    r = math.sqrt(_dot(u[0], u[1], u[2], u[0], u[1], u[2]))
    s = al / (r if r > 0 else 1.0) if r > al else 1.0
    return u[0] * s, u[1] * s, u[2] * s


@_jit
def _clip_ball(o0, o1, o2, al):
    """qp._clip_ball: scale u with |u| > alpha back onto the sphere."""
    r = math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
    if r > al:
        k = al / r
        return o0 * k, o1 * k, o2 * k
    return o0, o1, o2


@_jit
def _finite_problem(A, b, u, al):
    """What qp._validate accepts (shapes aside): finite entries, alpha >= 0, |u0|, alpha <= 1e100."""
    for i in range(A.shape[0]):
        if not (math.isfinite(A[i, 0]) and math.isfinite(A[i, 1]) and math.isfinite(A[i, 2])):
            return False
        if not math.isfinite(b[i]):
            return False
    for k in range(3):
        if not math.isfinite(u[k]) or abs(u[k]) > _MAX_SPEED:
            return False
    return math.isfinite(al) and 0 <= al <= _MAX_SPEED


@_jit
def solve_qp_state(A, b, u, al):
    """``qp.solve_sbc_qp`` of one problem: A (m, 3), b (m,), u0 (3,), alpha -> u (3,), status.

    status -1: an input ``solve_sbc_qp`` rejects (its InputError).
    """
    out = np.empty(3)
    if not _finite_problem(A, b, u, al):
        out[:] = np.nan
        return out, -1
    m = A.shape[0]
    if m == 0:
        o0, o1, o2 = _clip_ball(u[0], u[1], u[2], al)
        out[0], out[1], out[2] = o0, o1, o2
        same = o0 == u[0] and o1 == u[1] and o2 == u[2]
        return out, UNMODIFIED if same else MODIFIED
    n, beta, zinf = _normalise_rows(A, b)
    if m == 1:
        o0, o1, o2, st = _one_row(n[0], beta[0], u, al)
        out[0], out[1], out[2] = o0, o1, o2
        return out, INFEASIBLE if zinf else st
    o0, o1, o2, found, unmod = _enumerate(n, beta, u, al)
    st = UNMODIFIED if unmod else MODIFIED
    if not found or zinf:
        st = INFEASIBLE
        o0, o1, o2 = _max_margin_normalised(n, beta, al, u)
    o0, o1, o2 = _clip_ball(o0, o1, o2, al)
    if st == UNMODIFIED:  # bit-identical nominal
        o0, o1, o2 = u[0], u[1], u[2]
    out[0], out[1], out[2] = o0, o1, o2
    return out, st


@_jit
def max_margin_state(A, b, al):
    """``qp.max_margin`` of one problem: A (m, 3), m >= 1, b (m,), alpha -> u (3,); NaN if rejected."""
    out = np.empty(3)
    zero3 = np.zeros(3)
    if A.shape[0] == 0 or not _finite_problem(A, b, zero3, al):
        out[:] = np.nan
        return out
    n, beta, _ = _normalise_rows(A, b)
    if A.shape[0] == 1:
        o0, o1, o2 = al * n[0, 0], al * n[0, 1], al * n[0, 2]
    else:
        o0, o1, o2 = _max_margin_normalised(n, beta, al, zero3)
    out[0], out[1], out[2] = _clip_ball(o0, o1, o2, al)
    return out


# ------------------------------------------------------------------------- the filter


@_jit
def step_from_samples(d, grad, coll, u, cfg):
    """``SafetyFilter._filter`` of one state from its map samples (all gates active).

    Parameters
    ----------
    d : (G,) distances (-1 in collision), grad : (G, 3) unit gradients (world),
    coll : (G,) bool, u : (3,) nominal command,
    cfg : (9,) gamma, R^2, alpha, box dw (3), ball dw, D/d (``step_term_m2ps``), noise kind
        (0 none, 1 box, 2 ball).

    Returns
    -------
    u (3,), status, margin, h (G,), code (0; 1: an input the batched path rejects).
    """
    gamma, rr, al = cfg[0], cfg[1], cfg[2]
    noise = cfg[8]
    G = d.shape[0]
    h = np.empty(G)
    for k in range(3):
        if not math.isfinite(u[k]):
            return u.copy(), -1, np.nan, h, 1
    m = 0
    for j in range(G):
        if not coll[j]:
            m += 1
    A = np.empty((m, 3))
    b = np.empty(m)
    i = 0
    for j in range(G):  # sbc_rows of the live gates, in gate order
        if coll[j]:
            continue
        dj = d[j]
        if not (math.isfinite(dj) and math.isfinite(grad[j, 0]) and math.isfinite(grad[j, 1])):
            return u.copy(), -1, np.nan, h, 1
        if not math.isfinite(grad[j, 2]):
            return u.copy(), -1, np.nan, h, 1
        dd = dj if dj >= 0 else 0.0
        g0, g1, g2 = grad[j, 0], grad[j, 1], grad[j, 2]
        A[i, 0], A[i, 1], A[i, 2] = 2.0 * dd * g0, 2.0 * dd * g1, 2.0 * dd * g2
        if noise == 1:
            c = 2.0 * abs(dd) * (abs(g0) * cfg[3] + abs(g1) * cfg[4] + abs(g2) * cfg[5])
        elif noise == 2:
            c = 2.0 * abs(dd) * (math.sqrt(g0 * g0 + g1 * g1 + g2 * g2) * cfg[6])
        else:
            c = 0.0
        bi = -gamma * (dd * dd - rr) + c
        b[i] = bi + dd * cfg[7]
        if dj < 0:  # sbc_rows: a void row
            A[i, 0] = A[i, 1] = A[i, 2] = 0.0
            b[i] = 0.0
        i += 1
    out, st = solve_qp_state(A, b, u, al)
    if st < 0:
        return out, -1, np.nan, h, 1
    incoll = False
    for j in range(G):
        incoll = incoll or coll[j]
    if incoll:  # escape along the colliding gates' gradients: max_margin with b = 0
        ga = np.zeros((G, 3))
        for j in range(G):
            if coll[j]:
                ga[j, 0], ga[j, 1], ga[j, 2] = grad[j, 0], grad[j, 1], grad[j, 2]
        out = max_margin_state(ga, np.zeros(G), al)
        if out[0] != out[0]:
            return out, -1, np.nan, h, 1
        st = COLLISION
    margin = np.inf
    for i in range(m):
        s = (A[i, 0] * out[0] + A[i, 1] * out[1]) + A[i, 2] * out[2] - b[i]
        if s < margin or s != s:
            if margin == margin:
                margin = s
    if incoll:
        margin = -np.inf
    for j in range(G):
        h[j] = -np.inf if coll[j] else d[j] * d[j] - rr
    return out, st, margin, h, 0


@_jit
def _gate_points(buf, G):
    """The state of ``buf`` in each gate's frame, x_gate = R^T (x - t): points (G, 3), rotations (G, 3, 3)."""
    x0, x1, x2 = buf[0], buf[1], buf[2]
    p = np.empty((G, 3))
    rot = np.empty((G, 3, 3))
    for j in range(G):
        o = 6 + 7 * j
        v0, v1, v2 = x0 - buf[o], x1 - buf[o + 1], x2 - buf[o + 2]
        w, x, y, z = buf[o + 3], buf[o + 4], buf[o + 5], buf[o + 6]
        R = rot[j]  # frames._rotation_of_unit
        R[0, 0] = 1 - 2 * (y * y + z * z)
        R[0, 1] = 2 * (x * y - w * z)
        R[0, 2] = 2 * (x * z + w * y)
        R[1, 0] = 2 * (x * y + w * z)
        R[1, 1] = 1 - 2 * (x * x + z * z)
        R[1, 2] = 2 * (y * z - w * x)
        R[2, 0] = 2 * (x * z - w * y)
        R[2, 1] = 2 * (y * z + w * x)
        R[2, 2] = 1 - 2 * (x * x + y * y)
        for a in range(3):  # x_gate = R^T (x - t), terms in order
            p[j, a] = R[0, a] * v0 + R[1, a] * v1 + R[2, a] * v2
    return p, rot


@_jit
def _world_samples(rot, value, g, collision, in_map):
    """Map samples in the gate frames -> d (G,) (-1 in collision), world gradients (G, 3), collision (G,)."""
    G = value.shape[0]
    d = np.empty(G)
    grad = np.empty((G, 3))
    coll = np.zeros(G, np.bool_)
    for j in range(G):
        R = rot[j]
        for a in range(3):  # g_world = R g_gate, as frames' einsum adds: (t0 + t2) + t1
            grad[j, a] = (R[a, 0] * g[j, 0] + R[a, 2] * g[j, 2]) + R[a, 1] * g[j, 1]
        inm = in_map[j]
        col = (collision[j] and inm) or (inm and value[j] <= 0)  # contact counts as collision
        coll[j] = col
        d[j] = -1.0 if col else value[j]
    return d, grad, coll


@_jit
def _stepped(buf, consts, out, rot, value, g, collision, in_map):
    """The map samples in the world frame, then ``step_from_samples``, packed into ``out`` (4 + 5 G,):
    u (3), margin, d (G), grad (3 G), h (G); with the status and code."""
    G = value.shape[0]
    d, grad, coll = _world_samples(rot, value, g, collision, in_map)
    # the arguments' types those of step's other path, so that both share one compiled kernel
    u, st, margin, h, code = step_from_samples(d, grad, coll, buf[3:6].copy(), consts)
    out[0], out[1], out[2], out[3] = u[0], u[1], u[2], margin
    out[4 : 4 + G] = d
    out[4 + G : 4 + 4 * G] = grad.reshape(3 * G)
    out[4 + 4 * G :] = h
    return out, st, code


@_jit
def step_on_map(buf, consts, dflat, gflat):
    """``SafetyFilter._filter`` of one state on a ``DistanceMap`` (``_sample`` included).

    Parameters
    ----------
    buf : (6 + 7 G,) x (3), u0 (3), then per gate its position (3) and unit quaternion wxyz (4).
    consts : (23,) the 9 of ``step_from_samples``' cfg, then the map's origin (3), resolution
        (3), last node (3), boundary lower bound, shape (3), certified (0 or 1).
    dflat : (n,) float32, gflat (n, 3) float32, the map's values (``DistanceMap.distance``,
        ``.gradient``, flattened).

    Returns
    -------
    out : (4 + 5 G,) u (3), margin, then d (G), grad (3 G, gate by gate), h (G).
    status : int
    code : int, 0; 1: an input the batched path rejects (``out`` is then NaN).
    """
    G = (buf.shape[0] - 6) // 7
    out = np.empty(4 + 5 * G)
    x0, x1, x2 = buf[0], buf[1], buf[2]
    if not (math.isfinite(x0) and math.isfinite(x1) and math.isfinite(x2)):
        out[:] = np.nan
        return out, -1, 1
    p, rot = _gate_points(buf, G)
    shape = np.empty(3, np.int64)
    for a in range(3):
        shape[a] = np.int64(consts[19 + a])
    value, g, collision, in_map = sample_map(
        p, consts[9:12], consts[12:15], shape, consts[15:18], dflat, gflat, consts[22] != 0, consts[18]
    )
    return _stepped(buf, consts, out, rot, value, g, collision, in_map)


@_jit
def step_on_maps(buf, consts, table, dflat, gflat, which):
    """``step_on_map`` with a map per gate (a filter of several maps), the same operations per gate.

    Parameters
    ----------
    buf : (6 + 7 G,) as in ``step_on_map``.
    consts : (10,) the 9 of ``step_from_samples``' cfg, then certified (0 or 1).
    table : (k, 14) per map its origin (3), resolution (3), last node (3), boundary lower bound,
        shape (3), and the index of its first node in ``dflat`` / ``gflat``.
    dflat : (n,) float32, gflat (n, 3) float32, the values of every map, one after the other.
    which : (G,) int64, the map of each gate (a row of ``table``).

    Returns
    -------
    out, status, code as ``step_on_map``.
    """
    G = (buf.shape[0] - 6) // 7
    out = np.empty(4 + 5 * G)
    x0, x1, x2 = buf[0], buf[1], buf[2]
    if not (math.isfinite(x0) and math.isfinite(x1) and math.isfinite(x2)):
        out[:] = np.nan
        return out, -1, 1
    p, rot = _gate_points(buf, G)
    shape = np.empty(3, np.int64)
    certified = consts[9] != 0
    value = np.empty(G)
    g = np.empty((G, 3))
    collision = np.empty(G, np.bool_)
    in_map = np.empty(G, np.bool_)
    for m in range(table.shape[0]):  # one lookup per map, of its gates' points (the lookup is per point)
        n = 0
        for j in range(G):
            if which[j] == m:
                n += 1
        if n == 0:
            continue
        pts = np.empty((n, 3))
        i = 0
        for j in range(G):
            if which[j] == m:
                pts[i] = p[j]
                i += 1
        t = table[m]
        for a in range(3):
            shape[a] = np.int64(t[10 + a])
        start = np.int64(t[13])
        stop = start + shape[0] * shape[1] * shape[2]
        v, gg, c, im = sample_map(
            pts, t[0:3], t[3:6], shape, t[6:9], dflat[start:stop], gflat[start:stop], certified, t[9]
        )
        i = 0
        for j in range(G):
            if which[j] == m:
                value[j], collision[j], in_map[j] = v[i], c[i], im[i]
                g[j, 0], g[j, 1], g[j, 2] = gg[i, 0], gg[i, 1], gg[i, 2]
                i += 1
    return _stepped(buf, consts, out, rot, value, g, collision, in_map)
