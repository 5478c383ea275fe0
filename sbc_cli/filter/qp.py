"""Exact solver of the safety-filter QP: nearest command to the nominal one, in the ball.

The problem, for each of N independent states (paper eqs. 13-16)::

    minimise   ||u - u0||^2
    subject to a_i . u >= b_i     (i = 1..m, the barrier rows)
               ||u|| <= alpha     (the actuation bound; an exact ball, not a polytope)

It is a strictly convex second-order-cone program in R^3, so the optimum is unique. It is
solved in closed form (one row, vectorised over N) or by exact enumeration of active sets
(several rows: compiled, one problem at a time), with no iterative solver and no
approximation of the ball.

Tolerances (all relative to the problem scale ``s = 1 + alpha + ||u0||``, in velocity
units because rows are normalised to unit normals first):

* a point is feasible if ``(a_i.u - b_i)/||a_i|| >= -FEAS_TOL*s`` for every row and
  ``||u|| <= alpha + FEAS_TOL*s``; returned commands are scaled back into the ball, so
  ``||u|| <= alpha*(1 + 4 eps)`` holds exactly up to rounding;
* a KKT multiplier is accepted as non-negative if ``>= -MULT_TOL*s``;
* two or three rows are treated as linearly dependent (never active together) if
  ``|n_i x n_j|^2 <= DEGEN_TOL`` or ``|det[n_i n_j n_k]| <= DEGEN_TOL``. Exactly parallel or
  duplicate rows lose nothing by this. *Known limit:* for two rows within ~1e-10 rad of
  (anti)parallel but not exactly so, whose intersection is the optimum (a wedge thinner than
  the rounding of the normals), the result is the least-cost feasible candidate -- feasible,
  but possibly not optimal -- or INFEASIBLE. Farther from parallel the answer is the optimum
  to rounding, but the KKT multipliers of two rows an angle ``theta`` from (anti)parallel
  grow like ``1/theta``, so the KKT residual (complementary slackness ``lambda_i r_i``)
  grows like ``eps / theta`` times the scale: about 1e-9 needs ``theta >~ 1e-4`` rad.
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np

from ..errors import InputError

__all__ = [
    "QPStatus",
    "FEAS_TOL",
    "MULT_TOL",
    "DEGEN_TOL",
    "solve_sbc_qp",
    "solve_sbc_qp_1",
    "max_margin",
]

FEAS_TOL = 1e-11
MULT_TOL = 1e-11
DEGEN_TOL = 1e-20
_BIG = 1e300
# |u0| and alpha above this are rejected: their squares would overflow (and are not speeds)
_MAX_SPEED = 1e100


class QPStatus(IntEnum):
    """Outcome of one QP: the nominal command kept, replaced by the optimum, or infeasible."""

    UNMODIFIED = 0  # u0 satisfies every row and the ball: returned as given
    MODIFIED = 1  # the unique optimum, different from u0
    INFEASIBLE = 2  # no u in the ball satisfies all rows: max-margin command returned


# --------------------------------------------------------------------------- validation


def _validate(A, b, u_nominal, alpha):
    """Return float arrays A (N,m,3), b (N,m), u0 (N,3), alpha (N,); raise InputError."""
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    u0 = np.asarray(u_nominal, dtype=float)
    if u0.ndim != 2 or u0.shape[1] != 3:
        raise InputError(f"u_nominal must have shape (N, 3), got {u0.shape}")
    n = u0.shape[0]
    if A.ndim != 3 or A.shape[0] != n or A.shape[2] != 3:
        raise InputError(f"A must have shape (N, m, 3) with N={n}, got {A.shape}")
    if b.shape != A.shape[:2]:
        raise InputError(f"b must have shape {A.shape[:2]} to match A, got {b.shape}")
    al = np.asarray(alpha, dtype=float)
    if al.ndim == 0:
        al = np.full(n, float(al))
    elif al.shape != (n,):
        raise InputError(f"alpha must be a float or have shape ({n},), got {al.shape}")
    for name, x in (("A", A), ("b", b), ("u_nominal", u0), ("alpha", al)):
        if not np.isfinite(x).all():
            raise InputError(f"{name} contains NaN or infinite values")
    if (al < 0).any():
        raise InputError("alpha (the bound on ||u||) must be >= 0")
    if u0.size and np.abs(u0).max() > _MAX_SPEED or al.size and al.max() > _MAX_SPEED:
        raise InputError(f"|u_nominal| and alpha must be below {_MAX_SPEED:g}")
    return A, b, u0, al


# ----------------------------------------------------------------- component-major helpers
# Vectors are stored component-major, shape (3, K): v[0], v[1], v[2] are contiguous, so a dot
# product is five whole-array operations with no (K, 3) temporaries.


def _dot(a, b):
    """a . b for component-major arrays (3, ...) -> (...)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    """a x b for component-major arrays (3, ...) -> (3, ...)."""
    return np.stack((a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]))


def _perp_unit(n):
    """A unit vector orthogonal to unit n (3, K): n x e_k, k = argmin |n_k| (first on ties)."""
    k = np.argmin(np.abs(n), axis=0)
    e = np.zeros_like(n)
    e[k, np.arange(n.shape[1])] = 1.0
    p = _cross(n, e)
    return p / np.sqrt(_dot(p, p))


def _normalise_rows(A, b):
    """Unit normals n (3, m, N), offsets beta (m, N), and per-problem flags (N,).

    Rows are scaled by 1/||a_i|| (the problem is invariant); unless every |a_i|^2 is within
    [1e-250, 1e250] (the common case) it is computed after dividing by max_k |a_ik| so that
    no square overflows or underflows; beta is clipped to +/-1e300. A zero row (a_i = 0)
    with b_i <= 0 always holds and is made void (n = 0, beta = -inf); with b_i > 0 it can
    never hold, so the problem is infeasible (flag ``zero_infeasible``) and the row is made
    void for the fallback, which cannot influence it.
    """
    N, m, _ = A.shape
    n = np.array(A.transpose(2, 1, 0), order="C")  # a copy (never a view: n is scaled in place)
    bt = np.ascontiguousarray(b.T)
    with np.errstate(over="ignore"):
        nrm2 = _dot(n, n)  # inf if a square overflows: then the scaled path below
    if ((nrm2 >= 1e-250) & (nrm2 <= 1e250)).all():  # no zero row, no square out of range
        nrm = np.sqrt(nrm2)
        n /= nrm
        with np.errstate(over="ignore"):
            beta = np.clip(bt / nrm, -_BIG, _BIG)
        return n, beta, np.zeros(N, dtype=bool)
    mx = np.abs(n).max(axis=0)  # scale first: |a|^2 must not overflow or underflow
    zero = mx == 0
    mx[zero] = 1.0
    n /= mx
    nrm = np.sqrt(_dot(n, n))
    nrm[zero] = 1.0
    n /= nrm
    with np.errstate(over="ignore"):
        beta = np.clip(bt / mx / nrm, -_BIG, _BIG)  # -inf is reserved for void rows
    beta[zero] = -np.inf
    zero_infeasible = (zero & (bt > 0)).any(axis=0)
    return n, beta, zero_infeasible


def _clip_ball(u, al):
    """Scale rows of u (N, 3) with ||u|| > alpha back onto the sphere (rounding only)."""
    # terms added in order (not einsum's): filter/_step_kernels.py repeats this bit for bit
    r = np.sqrt(u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1] + u[:, 2] * u[:, 2])
    over = r > al
    if over.any():
        u[over] *= (al[over] / r[over])[:, None]
    return u


# ---------------------------------------------------------------------------- public API


def solve_sbc_qp(A, b, u_nominal, alpha):
    """Solve min ||u - u0||^2 s.t. A u >= b row-wise and ||u|| <= alpha, exactly, for N problems.

    Parameters
    ----------
    A : array_like, shape (N, m, 3)
        Rows a_i of the barrier constraints a_i . u >= b_i; m = 0 is allowed.
    b : array_like, shape (N, m)
        Right-hand sides b_i.
    u_nominal : array_like, shape (N, 3)
        The nominal commands u0.
    alpha : float or array_like, shape (N,)
        The bound ||u|| <= alpha, >= 0.

    Returns
    -------
    u : ndarray, shape (N, 3)
        The optimum where feasible; the max-margin command (see ``max_margin``) where not.
    status : ndarray of QPStatus values, shape (N,), dtype int8

    Raises
    ------
    InputError
        On shape mismatch, NaN/inf entries or alpha < 0.

    Notes
    -----
    Rows are first normalised, n_i = a_i/|a_i|, beta_i = b_i/|a_i|. A zero row holds iff
    b_i <= 0 (then it is dropped); with b_i > 0 the problem is INFEASIBLE.

    One row is solved in closed form: u0 if feasible; else the plane projection if inside
    the ball; else the ball projection alpha u0/|u0| if it satisfies the row; else the
    point of the circle {n.u = beta, |u| = alpha} nearest u0; INFEASIBLE iff beta > alpha.

    Several rows: *why enumeration is exact.* The problem is strictly convex and its optimum
    u* satisfies the KKT conditions u* - u0 = sum lam_i a_i - mu u*, lam, mu >= 0 (Slater
    holds when the feasible set has interior; otherwise see below). By conic Caratheodory
    the sum can be rewritten over linearly independent a_i with lam_i > 0, so at most 3
    planes, or 2 planes plus the sphere, carry positive multipliers; call this set S. On the
    set E_S where the constraints of S hold with equality, the objective equals the strictly
    convex Lagrangian plus a constant, so u* is the minimiser of ||u - u0|| over E_S: a
    plane/line/point projection, or the nearest point of a circle or of a two-point
    line-sphere intersection, all in closed form. Enumerating every such S (in order of
    |S|; ``_step_kernels.solve_qp_state`` per problem) therefore produces u*. A candidate that is feasible and has
    non-negative multipliers satisfies KKT, which is sufficient for a convex problem, so it
    is accepted at once. If rounding defeats the multiplier test (e.g. a plane tangent to
    the ball, where no multipliers exist) the least-cost feasible candidate is returned,
    which is u* because u* is among the candidates. If no candidate is feasible, no feasible
    point exists: the status is INFEASIBLE and the command is ``max_margin`` (never zero by
    default). Work per problem is O(m^4) (O(m^3) subsets, each checked against m rows).

    Degenerate cases: parallel or duplicate rows are never active together (the candidate
    with one of them covers the optimum); if u0 lies on the axis of the circle the point in
    the direction n x e_k (k = argmin |n_k|) is taken, and on a line-sphere tie the +e
    point; neither tie can be the optimum unless the circle is a single point.
    """
    A, b, u0, al = _validate(A, b, u_nominal, alpha)
    N, m = b.shape
    if m == 0:
        u = _clip_ball(u0.copy(), al)
        status = np.where((u == u0).all(axis=1), np.int8(QPStatus.UNMODIFIED), np.int8(QPStatus.MODIFIED))
        return u, status
    if m == 1:
        u0c = np.ascontiguousarray(u0.T)
        n, beta, zinf = _normalise_rows(A, b)
        # the closed form for a single row (zero rows are void: beta = -inf)
        u, status = _solve_one_row(n[:, 0, :], beta[0], u0c, al)
        status[zinf] = QPStatus.INFEASIBLE
        return np.ascontiguousarray(u.T), status
    # several rows: the enumeration of active sets, compiled, one problem at a time
    A, b, u0, al = (np.ascontiguousarray(x) for x in (A, b, u0, al))
    return _in_pieces(lambda r, u, st: _kernels().solve_batch(A[r], b[r], u0[r], al[r], u[r], st[r]), N, status=True)


def _kernels():
    from . import _qp_kernels  # compiled on first use (numba)

    return _qp_kernels


#: problems per kernel call: well under a second each, so that Ctrl-C is seen between them
_PIECE = 1 << 17


def _in_pieces(run, N, status):
    """Run a batch kernel over N problems in pieces, checking for interrupts between them."""
    from ..interrupts import check

    u = np.empty((N, 3))
    st = np.empty(N, np.int8) if status else None
    for s in range(0, N, _PIECE):
        run(slice(s, s + _PIECE), u, st)
        check()
    return (u, st) if status else u


def _solve_one_row(n, beta, u0, al):
    """See ``_solve_one_row_impl``; far rows (|beta| up to 1e300) may overflow harmlessly."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _solve_one_row_impl(n, beta, u0, al)


def _solve_one_row_impl(n, beta, u0, al):
    """Closed form for one unit row n (3, N) (or void, beta = -inf); -> u (3, N), status (N,).

    Whole-array selection among nominal, plane projection, ball projection; the circle and
    infeasible branches are evaluated only on the problems still open. ||u|| <= alpha is
    enforced at the end (the plane projection is accepted up to the tolerance).
    """
    with np.errstate(invalid="ignore"):
        uu = _dot(u0, u0)
        r = np.sqrt(uu)
        tol = FEAS_TOL * (1.0 + al + r)
        nu = _dot(n, u0)
        viol = beta - nu  # > 0: u0 violates the row; -inf for a void row
        a2 = al * al
        unmod = (viol <= tol) & (uu <= a2)
        vp = viol > tol
        p = u0 + np.where(vp, viol, 0.0) * n
        takep = vp & (_dot(p, p) <= a2 + 2.0 * al * tol)  # |p| <= alpha + tol
        scale = np.where(r > al, al / np.where(r > 0, r, 1.0), 1.0)
        takeq = ~(unmod | takep) & (~np.isfinite(beta) | (scale * nu - beta >= -tol))
        rest = ~(unmod | takep | takeq)
        u = np.where(takep, p, u0 * np.where(takeq, scale, 1.0))
    st = np.where(unmod, np.int8(QPStatus.UNMODIFIED), np.int8(QPStatus.MODIFIED))
    idx = np.flatnonzero(rest)
    if idx.size:
        n_, b_, u_, al_, tol_, nu_ = n[:, idx], beta[idx], u0[:, idx], al[idx], tol[idx], nu[idx]
        inf = b_ > al_ + tol_  # the plane misses the ball: max-margin command alpha n
        rc = np.sqrt(np.maximum(al_ * al_ - b_ * b_, 0.0))
        w = u_ - nu_ * n_  # part of u0 orthogonal to n
        wn = np.sqrt(_dot(w, w))
        d = w / np.where(wn > 0, wn, 1.0)
        axis = wn == 0  # u0 on the circle's axis: the fixed direction n x e_k
        if axis.any():
            d[:, axis] = _perp_unit(n_[:, axis])
        u[:, idx] = np.where(inf, al_ * n_, b_ * n_ + rc * d)
        st[idx[inf]] = QPStatus.INFEASIBLE
    over = _dot(u, u) > a2
    if over.any():  # rounding / tolerance only
        u[:, over] *= al[over] / np.sqrt(_dot(u[:, over], u[:, over]))
    return u, st


def max_margin(A, b, alpha):
    """argmax_{||u|| <= alpha} min_i (a_i.u - b_i)/||a_i||, for N problems (the fallback).

    Parameters
    ----------
    A : array_like, shape (N, m, 3), m >= 1
    b : array_like, shape (N, m)
    alpha : float or array_like, shape (N,)

    Returns
    -------
    u : ndarray, shape (N, 3)
        For one row alpha a/|a|. Zero rows are ignored (nothing can change them); with no
        non-zero row, u = 0. Exact for rows in general position (see Notes of
        ``_step_kernels._max_margin_normalised``: exact enumeration of the KKT points, no iteration).
    """
    A = np.asarray(A, dtype=float)
    if A.ndim != 3:
        raise InputError(f"A must have shape (N, m, 3), got {A.shape}")
    A, b, _, al = _validate(A, b, np.zeros((A.shape[0], 3)), alpha)
    if b.shape[1] == 0:
        raise InputError("max_margin needs at least one row")
    N = b.shape[0]
    if b.shape[1] == 1:
        n, _, _ = _normalise_rows(A, b)
        return _clip_ball(np.ascontiguousarray((al * n[:, 0]).T), al)
    A, b, al = (np.ascontiguousarray(x) for x in (A, b, al))
    return _in_pieces(lambda r, u, _st: _kernels().max_margin_batch(A[r], b[r], al[r], u[r]), N, status=False)


def solve_sbc_qp_1(a, b, u_nominal, alpha):
    """One row, plain floats: min ||u - u0||^2 s.t. a.u >= b, ||u|| <= alpha (closed form).

    Parameters
    ----------
    a : sequence of 3 floats
        The row (pass a tuple of Python floats for speed, not a numpy array).
    b : float
    u_nominal : sequence of 3 floats
    alpha : float, >= 0

    Returns
    -------
    u : tuple of 3 floats
    status : QPStatus

    Notes
    -----
    Same algorithm, tolerances and tie rules as the one-row case of ``solve_sbc_qp``, in
    ``math`` arithmetic (about 1 us per call in CPython). INFEASIBLE iff b > alpha |a|
    (command alpha a/|a|), or a = 0 with b > 0 (command: ball projection of u0).
    Raises InputError for NaN/inf inputs, alpha < 0, or |u0|, alpha >~ 1e154 (whose squares
    overflow; the batched path rejects above 1e100).
    """
    ax, ay, az = a
    ux, uy, uz = u_nominal
    uu = ux * ux + uy * uy + uz * uz
    # one isfinite call: a NaN or inf anywhere (or |u0| >~ 1e154) makes the sum non-finite
    if not math.isfinite(ax + ay + az + b + uu + alpha * alpha) or alpha < 0:
        vals = (ax, ay, az, b, ux, uy, uz, alpha)
        if not all(math.isfinite(float(v)) for v in vals):
            raise InputError("solve_sbc_qp_1: NaN or infinite input")
        if alpha < 0:
            raise InputError("alpha (the bound on ||u||) must be >= 0")
        if not math.isfinite(uu + alpha * alpha):
            raise InputError(f"|u_nominal| and alpha must be below {_MAX_SPEED:g}")
    r = math.sqrt(uu)
    tol = FEAS_TOL * (1.0 + alpha + r)
    aa = ax * ax + ay * ay + az * az
    if 1e-280 < aa < 1e280:  # the common case: |a|^2 neither overflows nor underflows
        na = math.sqrt(aa)
        beta = b / na
    else:
        mx = max(abs(ax), abs(ay), abs(az))
        if mx == 0.0:
            if r <= alpha:
                return (ux, uy, uz), (QPStatus.UNMODIFIED if b <= 0 else QPStatus.INFEASIBLE)
            k = alpha / r
            return (ux * k, uy * k, uz * k), (QPStatus.MODIFIED if b <= 0 else QPStatus.INFEASIBLE)
        ax /= mx  # scale first: |a|^2 must not overflow or underflow
        ay /= mx
        az /= mx
        na = math.sqrt(ax * ax + ay * ay + az * az)
        beta = min(max(b / mx / na, -_BIG), _BIG)
    ax /= na
    ay /= na
    az /= na
    nu = ax * ux + ay * uy + az * uz
    viol = beta - nu
    if viol <= tol:
        if uu <= alpha * alpha:
            return (ux, uy, uz), QPStatus.UNMODIFIED
    else:
        px, py, pz = ux + viol * ax, uy + viol * ay, uz + viol * az
        if math.sqrt(px * px + py * py + pz * pz) <= alpha + tol:
            return (px, py, pz), QPStatus.MODIFIED
    scale = alpha / r if r > alpha else 1.0
    if scale * nu - beta >= -tol:
        return (ux * scale, uy * scale, uz * scale), QPStatus.MODIFIED
    if beta > alpha + tol:
        return (alpha * ax, alpha * ay, alpha * az), QPStatus.INFEASIBLE
    rc = math.sqrt(max(alpha * alpha - beta * beta, 0.0))
    wx, wy, wz = ux - nu * ax, uy - nu * ay, uz - nu * az
    wn = math.sqrt(wx * wx + wy * wy + wz * wz)
    if wn > 0:
        dx, dy, dz = wx / wn, wy / wn, wz / wn
    else:  # u0 on the circle's axis: n x e_k, k = argmin |n_k| (first on ties)
        aabs = (abs(ax), abs(ay), abs(az))
        k = aabs.index(min(aabs))
        if k == 0:
            dx, dy, dz = 0.0, az, -ay
        elif k == 1:
            dx, dy, dz = -az, 0.0, ax
        else:
            dx, dy, dz = ay, -ax, 0.0
        dn = math.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / dn, dy / dn, dz / dn
    u = (beta * ax + rc * dx, beta * ay + rc * dy, beta * az + rc * dz)
    un = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    if un > alpha:  # rounding only
        k = alpha / un
        u = (u[0] * k, u[1] * k, u[2] * k)
    return u, QPStatus.MODIFIED
