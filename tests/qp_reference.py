"""The numpy reference of the QP's active-set enumeration (a test oracle, not used by the package).

This is the vectorised enumeration ``sbc_cli.filter.qp.solve_sbc_qp`` ran before its m >= 2
path became the compiled one-state kernel looped over the batch
(``sbc_cli.filter._step_kernels.solve_qp_state``, via ``sbc_cli.filter._qp_kernels``). The
kernel repeats these operations in the same order, so the two agree bit for bit
(``tests/test_qp.py``); the proof of exactness is in ``solve_sbc_qp``'s docstring.
Component-major arrays: vectors are (3, K).
"""

from itertools import combinations

import numpy as np

from sbc_cli.filter.qp import (
    DEGEN_TOL,
    FEAS_TOL,
    MULT_TOL,
    QPStatus,
    _clip_ball,
    _cross,
    _dot,
    _normalise_rows,
    _perp_unit,
)

__all__ = ["solve_reference", "max_margin_reference"]


def solve_reference(A, b, u0, alpha):
    """solve_sbc_qp of N problems with m >= 2 rows by the numpy enumeration: -> u (N, 3), status (N,) int8."""
    A, b, u0 = (np.asarray(x, dtype=float) for x in (A, b, u0))
    al = np.broadcast_to(np.asarray(alpha, dtype=float), (len(b),)).copy()
    u0c = np.ascontiguousarray(u0.T)
    n, beta, zinf = _normalise_rows(A, b)
    u, found, unmod = _enumerate(n, beta, u0c, al, use_ball=True)
    status = np.where(unmod, np.int8(QPStatus.UNMODIFIED), np.int8(QPStatus.MODIFIED))
    bad = ~found | zinf
    if bad.any():
        status[bad] = QPStatus.INFEASIBLE
        u[:, bad] = _max_margin_normalised(n[:, :, bad], beta[:, bad], al[bad], u0c[:, bad])
    out = _clip_ball(np.ascontiguousarray(u.T), al)
    keep = status == QPStatus.UNMODIFIED
    out[keep] = u0[keep]
    return out, status


def max_margin_reference(A, b, alpha):
    """max_margin of N problems with m >= 2 rows by the numpy enumeration: -> u (N, 3)."""
    A, b = np.asarray(A, dtype=float), np.asarray(b, dtype=float)
    al = np.broadcast_to(np.asarray(alpha, dtype=float), (len(b),)).copy()
    n, beta, _ = _normalise_rows(A, b)
    u = _max_margin_normalised(n, beta, al, np.zeros((3, len(b))))
    return _clip_ball(np.ascontiguousarray(u.T), al)


# ------------------------------------------------------------------------ candidates
# Each returns (u (3,K), ok (K,)) where ok means: well posed and KKT multipliers >= -tol.
# Feasibility of u against all rows is checked by the caller.


def _cand_plane1(n, beta, u0, al, tol, i):
    """Projection onto the plane n_i.u = beta_i: u = u0 + lam n_i, lam = beta_i - n_i.u0."""
    lam = beta[i] - _dot(n[:, i], u0)
    u = u0 + lam * n[:, i]
    return u, np.isfinite(beta[i]) & (lam >= -tol)


def _cand_plane2(n, beta, u0, al, tol, i, j):
    """Projection onto the line n_i.u = beta_i, n_j.u = beta_j (2x2 Gram system)."""
    ni, nj = n[:, i], n[:, j]
    c = _dot(ni, nj)
    x = _cross(ni, nj)
    s2 = _dot(x, x)  # = 1 - c^2 without cancellation
    good = s2 > DEGEN_TOL
    s2 = np.where(good, s2, 1.0)
    ri = beta[i] - _dot(ni, u0)
    rj = beta[j] - _dot(nj, u0)
    li = (ri - c * rj) / s2
    lj = (rj - c * ri) / s2
    u = u0 + li * ni + lj * nj
    return u, good & np.isfinite(ri + rj) & (li >= -tol) & (lj >= -tol)


def _cand_plane3(n, beta, u0, al, tol, i, j, k):
    """The vertex n_i.u = beta_i (3 planes), via the cofactors of [n_i n_j n_k]."""
    ni, nj, nk = n[:, i], n[:, j], n[:, k]
    cjk, cki, cij = _cross(nj, nk), _cross(nk, ni), _cross(ni, nj)
    det = _dot(ni, cjk)
    good = np.abs(det) > DEGEN_TOL
    det = np.where(good, det, 1.0)
    u = (beta[i] * cjk + beta[j] * cki + beta[k] * cij) / det
    v = u - u0  # = sum lam n  ->  lam_i = v . (n_j x n_k) / det
    li, lj, lk = _dot(v, cjk) / det, _dot(v, cki) / det, _dot(v, cij) / det
    ok = good & np.isfinite(beta[i] + beta[j] + beta[k])
    return u, ok & (li >= -tol) & (lj >= -tol) & (lk >= -tol)


def _cand_ball(n, beta, u0, al, tol):
    """Projection onto the sphere: u = alpha u0/||u0||, mu = ||u0||/alpha - 1."""
    r = np.sqrt(_dot(u0, u0))
    safe = r > 0
    u = u0 * np.where(safe, al / np.where(safe, r, 1.0), 0.0)
    return u, safe & (al > 0) & (r - al >= -tol)


def _cand_ball_plane(n, beta, u0, al, tol, i):
    """Closest point to u0 on the circle {n_i.u = beta_i, ||u|| = alpha}.

    Centre c = beta_i n_i, radius r = sqrt(alpha^2 - beta_i^2); u = c + r q/||q|| with q the
    part of u0 orthogonal to n_i (q = 0: the fixed direction of ``_perp_unit``).
    Multipliers: mu = ||q||/r - 1, lam = (1 + mu) beta_i - n_i.u0.
    """
    ni = n[:, i]
    r2 = al * al - beta[i] * beta[i]
    r = np.sqrt(np.maximum(r2, 0.0))
    nu = _dot(ni, u0)
    q = u0 - nu * ni
    qn = np.sqrt(_dot(q, q))
    qpos = qn > 0
    d = np.where(qpos, q / np.where(qpos, qn, 1.0), _perp_unit(ni))
    u = beta[i] * ni + r * d
    rpos = r > 0
    mu = qn / np.where(rpos, r, 1.0) - 1.0
    lam = (1.0 + mu) * beta[i] - nu
    ok = np.isfinite(beta[i]) & rpos & (mu * al >= -tol) & (lam >= -tol)
    return u, ok


def _cand_ball_plane2(n, beta, u0, al, tol, i, j):
    """The point of {n_i.u = beta_i, n_j.u = beta_j, ||u|| = alpha} nearest u0.

    The line is c + t e, e = n_i x n_j / |.|, c its point nearest the origin; it meets the
    sphere at c +/- r e, r = sqrt(alpha^2 - |c|^2); the sign is that of e.u0 (+ on a tie).
    Multipliers from (1 + mu) u = u0 + lam_i n_i + lam_j n_j.
    """
    ni, nj = n[:, i], n[:, j]
    c = _dot(ni, nj)
    x = _cross(ni, nj)
    s2 = _dot(x, x)
    good = s2 > DEGEN_TOL
    s2 = np.where(good, s2, 1.0)
    e = x / np.sqrt(s2)
    gi = (beta[i] - c * beta[j]) / s2
    gj = (beta[j] - c * beta[i]) / s2
    cen = gi * ni + gj * nj
    r2 = al * al - _dot(cen, cen)
    r = np.sqrt(np.maximum(r2, 0.0))
    t = _dot(e, u0)
    sgn = np.where(t >= 0, 1.0, -1.0)
    u = cen + (sgn * r) * e
    rpos = r > 0
    mu = np.abs(t) / np.where(rpos, r, 1.0) - 1.0
    v = (1.0 + mu) * u - u0
    wi, wj = _dot(ni, v), _dot(nj, v)
    li = (wi - c * wj) / s2
    lj = (wj - c * wi) / s2
    ok = good & np.isfinite(beta[i] + beta[j]) & rpos & (mu * al >= -tol)
    return u, ok & (li >= -tol) & (lj >= -tol)


def _stages(m, use_ball):
    """Candidate generators grouped by number of active constraints (planes + sphere)."""
    rows = range(m)
    st = [
        ([(_cand_ball, ())] if use_ball else []) + [(_cand_plane1, (i,)) for i in rows],
        [(_cand_plane2, p) for p in combinations(rows, 2)]
        + ([(_cand_ball_plane, (i,)) for i in rows] if use_ball else []),
        [(_cand_plane3, p) for p in combinations(rows, 3)]
        + ([(_cand_ball_plane2, p) for p in combinations(rows, 2)] if use_ball else []),
    ]
    return [s for s in st if s]


def _feasible(n, beta, u, al, tol, use_ball):
    """All rows n_i.u >= beta_i - tol and (if use_ball) ||u|| <= alpha + tol; -> (K,) bool."""
    with np.errstate(invalid="ignore"):
        ok = ((n[0] * u[0] + n[1] * u[1] + n[2] * u[2] - beta) >= -tol).all(axis=0)
    if use_ball:
        ok &= np.sqrt(_dot(u, u)) <= al + tol
    return ok


def _enumerate(n, beta, u0, al, use_ball):
    """Exact projection of u0 onto {n_i.u >= beta_i} (and the ball if use_ball).

    Parameters: n (3, m, K), beta (m, K), u0 (3, K), al (K,). Returns u (3, K), found (K,)
    (False: no candidate is feasible, i.e. the set is empty) and unmodified (K,).

    Pass 1 accepts the first candidate satisfying KKT (feasible, multipliers >= -tol),
    trying the stages (active sets of 1, 2, 3 constraints) in order; pass 2, only for
    problems pass 1 left open, takes the least-cost feasible candidate over all stages.
    Pass 1 is only a shortcut: pass 2 alone is exact (u* is a candidate), so pass 1 changes
    the work, not the result.
    """
    m, K = beta.shape
    s = 1.0 + np.where(np.isfinite(al), al, 0.0) + np.sqrt(_dot(u0, u0))
    ftol, mtol = FEAS_TOL * s, MULT_TOL * s
    out = np.empty((3, K))
    found = _feasible(n, beta, u0, al, ftol, use_ball)
    unmod = found.copy()
    out[:, unmod] = u0[:, unmod]
    idx = np.flatnonzero(~unmod)  # the problems still open
    stages = _stages(m, use_ball)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for stage in stages:
            if idx.size == 0:
                break
            ns, bs, us, als, ft, mt = n[:, :, idx], beta[:, idx], u0[:, idx], al[idx], ftol[idx], mtol[idx]
            done = np.zeros(idx.size, dtype=bool)  # accepted in this stage, per open problem
            for fn, rows in stage:
                if 5 * done.sum() > done.size:
                    # compress the working set when a good share has been accepted
                    idx = idx[~done]
                    ns, bs, us, als, ft, mt = n[:, :, idx], beta[:, idx], u0[:, idx], al[idx], ftol[idx], mtol[idx]
                    done = np.zeros(idx.size, dtype=bool)
                if idx.size == 0:
                    break
                u, ok = fn(ns, bs, us, als, mt, *rows)
                ok &= ~done
                sel = np.flatnonzero(ok)
                if sel.size == 0:
                    continue
                if 4 * sel.size < ok.size:  # feasibility only where the multipliers are valid
                    acc = sel[_feasible(ns[:, :, sel], bs[:, sel], u[:, sel], als[sel], ft[sel], use_ball)]
                else:
                    acc = np.flatnonzero(ok & _feasible(ns, bs, u, als, ft, use_ball))
                out[:, idx[acc]] = u[:, acc]
                found[idx[acc]] = True
                done[acc] = True
            idx = idx[~done]
        if idx.size:
            _least_cost_feasible(n, beta, u0, al, ftol, mtol, idx, stages, use_ball, out, found)
    return out, found, unmod


def _least_cost_feasible(n, beta, u0, al, ftol, mtol, idx, stages, use_ball, out, found):
    """Write into out/found the least-cost feasible candidate of each problem in idx.

    KKT acceptance misses an optimum only through rounding (e.g. a plane tangent to the
    ball, where no multipliers exist); u* is a candidate, so the least-cost feasible one is
    u*. Problems with no feasible candidate are left with found = False (infeasible).
    """
    ns, bs, us, als, ft, mt = n[:, :, idx], beta[:, idx], u0[:, idx], al[idx], ftol[idx], mtol[idx]
    best_cost = np.full(idx.size, np.inf)
    best_u = np.zeros((3, idx.size))
    for stage in stages:
        for fn, rows in stage:
            u, _ = fn(ns, bs, us, als, mt, *rows)
            cost = _dot(u - us, u - us)
            better = _feasible(ns, bs, u, als, ft, use_ball) & (cost < best_cost)
            best_cost[better] = cost[better]
            best_u[:, better] = u[:, better]
    ok = np.isfinite(best_cost)
    out[:, idx[ok]] = best_u[:, ok]
    found[idx[ok]] = True


def _margin(n, beta, u):
    """f(u) = min_i (n_i.u - beta_i) over rows, for unit/void rows: (3,m,K),(m,K),(3,K) -> (K,)."""
    with np.errstate(invalid="ignore"):
        return (n[0] * u[0] + n[1] * u[1] + n[2] * u[2] - beta).min(axis=0)


def _max_margin_normalised(n, beta, al, u0):
    """argmax_{||u|| <= alpha} min_i (n_i.u - beta_i) for unit (or void) rows; -> u (3, K).

    Every candidate is a point of the ball, scored by its true margin f(u); the best wins.
    Candidates: u = 0; alpha n_i; for pairs, the two points of the sphere in span(n_i, n_j)
    with equal margins on i, j; for triples, the two points of the sphere with equal margins
    on i, j, k; and the least-norm point with equal margins on 2, 3 or 4 rows (scaled into
    the ball). *Exactness:* at the optimum, sum theta_i n_i = mu u with theta in the simplex
    over the rows of least margin S. If mu > 0 (the optimum is on the sphere), u is parallel
    to a conic combination of <= 3 independent n_i (Caratheodory), so it is one of the sphere
    candidates. If mu = 0, 0 is in conv{n_S} with <= 4 affinely independent rows, and every
    optimal u has equal margins on S; for |S| = 4 that point is unique and is a candidate.
    The remaining case (|S| = 2 or 3 rows whose normals are exactly antipodal or coplanar
    around 0) is non-generic; there the least-norm equal-margin point is returned, whose
    margin is optimal on S but may be lower on the other rows. With no non-void row the ball
    projection of u0 is returned.
    """
    m, K = beta.shape
    real = np.isfinite(beta)
    best_u = np.zeros((3, K))
    best_f = _margin(n, beta, best_u)

    def consider(u):
        r = np.sqrt(_dot(u, u))
        u = u * np.where(r > al, al / np.where(r > 0, r, 1.0), 1.0)  # into the ball
        f = _margin(n, beta, u)
        better = f > best_f
        best_f[better] = f[better]
        best_u[:, better] = u[:, better]

    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for i in range(m):
            consider(al * n[:, i])
        for i, j in combinations(range(m), 2):
            ok = real[i] & real[j]
            d = n[:, i] - n[:, j]
            dd = _dot(d, d)
            okd = ok & (dd > DEGEN_TOL)
            db = np.where(ok, beta[i] - beta[j], 0.0)
            consider(np.where(okd, db / np.where(okd, dd, 1.0), 0.0) * d)  # least norm
            p = n[:, i] + n[:, j]  # orthogonal to d for unit normals
            pp = _dot(p, p)
            c1 = db / np.sqrt(np.where(okd, dd, 1.0))
            c2 = np.sqrt(np.maximum(al * al - c1 * c1, 0.0))
            okp = okd & (pp > DEGEN_TOL) & (c1 * c1 <= al * al)
            e1 = d / np.sqrt(np.where(okd, dd, 1.0))
            e2 = p / np.sqrt(np.where(pp > 0, pp, 1.0))
            for sg in (1.0, -1.0):
                consider(np.where(okp, c1 * e1 + sg * c2 * e2, 0.0))
        for i, j, k in combinations(range(m), 3):
            ok = real[i] & real[j] & real[k]
            d1, d2 = n[:, i] - n[:, j], n[:, i] - n[:, k]
            b1 = np.where(ok, beta[i] - beta[j], 0.0)
            b2 = np.where(ok, beta[i] - beta[k], 0.0)
            g11, g12, g22 = _dot(d1, d1), _dot(d1, d2), _dot(d2, d2)
            e = _cross(d1, d2)
            ee = _dot(e, e)  # = g11 g22 - g12^2
            oke = ok & (ee > DEGEN_TOL)
            ees = np.where(oke, ee, 1.0)
            c = ((g22 * b1 - g12 * b2) / ees) * d1 + ((g11 * b2 - g12 * b1) / ees) * d2
            c = np.where(oke, c, 0.0)
            consider(c)  # least norm on the line of equal margins
            h = np.sqrt(np.maximum(al * al - _dot(c, c), 0.0) / ees)
            for sg in (1.0, -1.0):
                consider(np.where(oke, c + sg * h * e, 0.0))
        for i, j, k, l in combinations(range(m), 4):
            ok = real[i] & real[j] & real[k] & real[l]
            d1, d2, d3 = n[:, i] - n[:, j], n[:, i] - n[:, k], n[:, i] - n[:, l]
            c23, c31, c12 = _cross(d2, d3), _cross(d3, d1), _cross(d1, d2)
            det = _dot(d1, c23)
            okd = ok & (np.abs(det) > DEGEN_TOL)
            dets = np.where(okd, det, 1.0)
            b1, b2, b3 = (np.where(ok, beta[i] - beta[x], 0.0) for x in (j, k, l))
            consider(np.where(okd, (b1 * c23 + b2 * c31 + b3 * c12) / dets, 0.0))
    r = np.sqrt(_dot(u0, u0))
    ball = u0 * np.where(r > al, al / np.where(r > 0, r, 1.0), 1.0)
    return np.where(real.any(axis=0), best_u, ball)
