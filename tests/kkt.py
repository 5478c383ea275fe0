"""The KKT residual of the SBC QP, shared by tests/test_qp.py and benchmarks/filter.py."""

from __future__ import annotations

import numpy as np
from scipy.optimize import nnls

__all__ = ["kkt_residual"]


def kkt_residual(A, b, u0, alpha, u):
    """Largest violation of: primal feasibility, stationarity u - u0 = sum lam a - mu u with
    lam, mu >= 0 (NNLS over the near-active constraints), complementary slackness.

    Rows are normalised first (the problem is the same; norms scaled so that rows near 1e-200
    do not underflow): the tolerances are then per unit row, as the solver's are. Zero rows
    are dropped (they hold for b <= 0; the solver reports b > 0 as infeasible).
    """
    A, b = np.asarray(A, dtype=float).reshape(-1, 3), np.asarray(b, dtype=float).reshape(-1)
    mx = np.abs(A).max(axis=1, initial=0.0)
    keep = mx > 0
    nr = mx[keep] * np.linalg.norm(A[keep] / mx[keep, None], axis=1)
    A, b = A[keep] / nr[:, None], b[keep] / nr
    r = A @ u - b if len(b) else np.zeros(0)
    nu = np.linalg.norm(u)
    prim = max([0.0, nu - alpha] + ([-r.min()] if len(b) else []))
    act = [i for i in range(len(b)) if r[i] <= 1e-10 * (1 + np.linalg.norm(A[i]))]
    cols = [A[i] for i in act]
    ball = nu >= alpha - 1e-10
    if ball:
        cols.append(-u)
    g = u - u0
    if not cols:
        return max(prim, np.abs(g).max())
    lam, res = nnls(np.array(cols).T, g)
    comp = max([abs(lam[j] * r[i]) for j, i in enumerate(act)] + [0.0])
    if ball:
        comp = max(comp, abs(lam[-1] * (nu * nu - alpha * alpha)))
    return max(prim, res, comp)
