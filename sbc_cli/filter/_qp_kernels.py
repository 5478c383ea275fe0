"""Compiled batches of the QP: the one-state kernels of ``_step_kernels`` looped over N problems.

``qp.solve_sbc_qp`` and ``qp.max_margin`` run these for m >= 2 rows (3x the vectorised numpy
enumeration at 4 rows, which is kept as the test oracle in ``tests/qp_reference.py``, equal
bit for bit). Inputs are validated by ``qp`` first.
"""

from __future__ import annotations

from ..jit import njit
from ._step_kernels import max_margin_state, solve_qp_state

_jit = njit(cache=True, nogil=True, error_model="numpy")


@_jit
def solve_batch(A, b, u0, al, out_u, out_status):
    """solve_qp_state of problems A (N, m, 3), b (N, m), u0 (N, 3), alpha (N,) into out_u (N, 3), out_status (N,)."""
    for i in range(A.shape[0]):
        u, st = solve_qp_state(A[i], b[i], u0[i], al[i])
        out_u[i, 0], out_u[i, 1], out_u[i, 2] = u[0], u[1], u[2]
        out_status[i] = st


@_jit
def max_margin_batch(A, b, al, out_u):
    """max_margin_state of problems A (N, m, 3), m >= 1, b (N, m), alpha (N,) into out_u (N, 3)."""
    for i in range(A.shape[0]):
        u = max_margin_state(A[i], b[i], al[i])
        out_u[i, 0], out_u[i, 1], out_u[i, 2] = u[0], u[1], u[2]
