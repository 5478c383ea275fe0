"""The exact QP solver: KKT conditions, agreement with clarabel, fallback, the enumeration's shortcut."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from kkt import kkt_residual

from sbc_cli.errors import InputError
from sbc_cli.filter.qp import QPStatus, max_margin, solve_sbc_qp, solve_sbc_qp_1

clarabel = pytest.importorskip("clarabel")
import scipy.sparse as sp  # noqa: E402

KKT_TOL = 1e-9


def clarabel_qp(A, b, u0, alpha):
    """Reference: the same problem in clarabel's SOC form; -> (u, solved?)."""
    m = len(b)
    Ac = np.vstack([-A.reshape(m, 3), np.zeros((1, 3)), -np.eye(3)])
    bc = np.concatenate([-b, [alpha], np.zeros(3)])
    cones = ([clarabel.NonnegativeConeT(m)] if m else []) + [clarabel.SecondOrderConeT(4)]
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-12
    solver = clarabel.DefaultSolver(sp.csc_matrix(2 * np.eye(3)), -2 * u0, sp.csc_matrix(Ac), bc, cones, s)
    r = solver.solve()
    return np.array(r.x), str(r.status)


def random_problems(seed, N, m):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(N, m, 3))
    b = rng.normal(size=(N, m))
    u0 = 2 * rng.normal(size=(N, 3))
    alpha = rng.uniform(0.2, 2.0, size=N)
    return A, b, u0, alpha


def nearly_parallel(A, s2_max=1e-18):
    """Two non-zero rows within ~sqrt(s2_max) rad of (anti)parallel, but not exactly: qp's limit."""
    nr = np.linalg.norm(A, axis=1)
    n = A[nr > 0] / nr[nr > 0, None]
    for i in range(len(n)):
        for j in range(i):
            s2 = np.sum(np.cross(n[i], n[j]) ** 2)
            if 0 < s2 < s2_max:
                return True
    return False


def test_ill_conditioned_wedge_matches_clarabel():
    """Found by hypothesis: two active rows 4e-5 rad from antiparallel (a thin wedge). The
    multipliers are ~1e4, so the KKT residual is ~1e-7 although the answer is the optimum
    to rounding (qp's docstring: the residual grows like eps / theta). What holds: feasible
    within FEAS_TOL and equal to an independent conic solver's answer."""
    A = np.array([[[0.0, 6.10351562e-05, 1.5], [0, 0, -2.0], [0, 0, 0]]])
    b = np.array([[0.0, 6.10351562e-05, 0.0]])
    u0 = np.zeros((1, 3))
    u, status = solve_sbc_qp(A, b, u0, 1.0)
    assert status[0] == QPStatus.MODIFIED
    assert (A[0] @ u[0] - b[0] >= -1e-11 * np.linalg.norm(A[0], axis=1)).all()
    uc, sc = clarabel_qp(A[0], b[0], u0[0], 1.0)
    assert sc == "Solved"
    np.testing.assert_allclose(u[0], uc, atol=1e-9)


floats = st.floats(-3, 3, allow_nan=False, allow_infinity=False)


@st.composite
def problems(draw):
    m = draw(st.integers(0, 5))
    A = np.array(draw(st.lists(floats, min_size=3 * m, max_size=3 * m))).reshape(1, m, 3)
    b = np.array(draw(st.lists(floats, min_size=m, max_size=m))).reshape(1, m)
    u0 = np.array(draw(st.lists(floats, min_size=3, max_size=3))).reshape(1, 3)
    alpha = draw(st.floats(0.05, 3.0))
    return A, b, u0, alpha


@example(  # hypothesis found it: a row of norm 4e-171 (the oracle's absolute tolerances called it active)
    (np.array([[[0.0, 0.0, 3.95654528e-171]]]), np.array([[-1.31178756e-137]]), np.array([[1.0, 0.0, 2.0]]), 1.0)
)
@settings(max_examples=400, deadline=None)
@given(problems())
def test_kkt_hypothesis(p):
    A, b, u0, alpha = p
    # documented limit of qp (module docstring): within ~1e-4 rad of (anti)parallel the
    # KKT residual grows like eps / theta; that regime is test_ill_conditioned_wedge's
    assume(not nearly_parallel(A[0], s2_max=1e-8))
    u, status = solve_sbc_qp(A, b, u0, alpha)
    assert np.linalg.norm(u[0]) <= alpha * (1 + 1e-15)
    if status[0] != QPStatus.INFEASIBLE and kkt_residual(A[0], b[0], u0[0], alpha, u[0]) > KKT_TOL:
        # no KKT multipliers exist when the feasible set has no interior (a plane tangent to
        # the ball): then u must be feasible and no worse than the optimum of a relaxation
        assert (A[0] @ u[0] - b[0] >= -1e-9).all()
        # relaxed by 1e-9 per unit row: an absolute 1e-9 would drop a row of norm 1e-38 altogether
        slack = 1e-9 * np.linalg.norm(A, axis=2)
        ur, sr = solve_sbc_qp(A, b - slack, u0, alpha * (1 + 1e-9))
        assert sr[0] != QPStatus.INFEASIBLE
        assert kkt_residual(A[0], b[0] - slack[0], u0[0], alpha * (1 + 1e-9), ur[0]) <= KKT_TOL
        assert np.sum((u[0] - u0[0]) ** 2) <= np.sum((ur[0] - u0[0]) ** 2) + 1e-3


@pytest.mark.parametrize("m", [1, 2, 3, 4, 6])
def test_kkt_random_batch(m):
    A, b, u0, alpha = random_problems(m, 3000, m)
    u, status = solve_sbc_qp(A, b, u0, alpha)
    assert (status != QPStatus.INFEASIBLE).sum() > 300
    worst = max(
        kkt_residual(A[k], b[k], u0[k], alpha[k], u[k]) for k in range(len(b)) if status[k] != QPStatus.INFEASIBLE
    )
    assert worst <= KKT_TOL


@pytest.mark.parametrize("m", [0, 1, 2, 3, 5])
def test_agrees_with_clarabel(m):
    A, b, u0, alpha = random_problems(10 + m, 300, m)
    u, status = solve_sbc_qp(A, b, u0, alpha)
    for k in range(len(b)):
        x, cs = clarabel_qp(A[k], b[k], u0[k], alpha[k])
        if cs == "Solved":
            assert status[k] != QPStatus.INFEASIBLE
            np.testing.assert_allclose(u[k], x, atol=1e-5)
        elif cs == "PrimalInfeasible":
            assert status[k] == QPStatus.INFEASIBLE


def test_output_feasible_whenever_problem_feasible():
    # feasible by construction: a point strictly inside satisfies every row
    rng = np.random.default_rng(3)
    N, m = 5000, 4
    inner = rng.normal(size=(N, 3))
    inner *= (rng.uniform(0, 1, N) / np.linalg.norm(inner, axis=1))[:, None]
    A = rng.normal(size=(N, m, 3))
    b = np.einsum("nmk,nk->nm", A, inner) - rng.uniform(0, 0.5, size=(N, m))
    u0 = 3 * rng.normal(size=(N, 3))
    u, status = solve_sbc_qp(A, b, u0, 1.0)
    assert (status != QPStatus.INFEASIBLE).all()
    assert (np.einsum("nmk,nk->nm", A, u) - b >= -1e-9).all()
    assert (np.linalg.norm(u, axis=1) <= 1.0 + 1e-15).all()


def test_unmodified_is_bit_identical():
    u0 = np.array([[0.3, -0.2, 0.1]])
    u, status = solve_sbc_qp(np.array([[[1.0, 0, 0], [0, 1.0, 0]]]), np.array([[-1.0, -1.0]]), u0, 2.0)
    assert status[0] == QPStatus.UNMODIFIED and (u == u0).all()


def test_m_zero_is_ball_projection():
    u0 = np.array([[3.0, 4.0, 0.0], [0.1, 0.0, 0.0]])
    u, status = solve_sbc_qp(np.zeros((2, 0, 3)), np.zeros((2, 0)), u0, 1.0)
    np.testing.assert_allclose(u, [[0.6, 0.8, 0.0], [0.1, 0.0, 0.0]])
    assert list(status) == [QPStatus.MODIFIED, QPStatus.UNMODIFIED]


def test_hand_made_cases():
    a = np.array([[[1.0, 0.0, 0.0]]])
    # halfspace projection: u_x >= 0.5 from u0 = (0, 0.3, 0)
    u, s = solve_sbc_qp(a, [[0.5]], [[0.0, 0.3, 0.0]], 2.0)
    np.testing.assert_allclose(u[0], [0.5, 0.3, 0.0])
    assert s[0] == QPStatus.MODIFIED
    # ball projection satisfies the row
    u, s = solve_sbc_qp(a, [[-1.0]], [[0.0, 4.0, 0.0]], 2.0)
    np.testing.assert_allclose(u[0], [0.0, 2.0, 0.0])
    # circle: u_x >= 1.2, |u| <= 2, u0 = (0, 3, 0): u = (1.2, 1.6, 0)
    u, s = solve_sbc_qp(a, [[1.2]], [[0.0, 3.0, 0.0]], 2.0)
    np.testing.assert_allclose(u[0], [1.2, 1.6, 0.0], atol=1e-14)
    # infeasible: u_x >= 3 with |u| <= 2: max margin alpha a/|a|
    u, s = solve_sbc_qp(2 * a, [[6.0]], [[0.0, 1.0, 0.0]], 2.0)
    np.testing.assert_allclose(u[0], [2.0, 0.0, 0.0])
    assert s[0] == QPStatus.INFEASIBLE
    # two planes and the sphere: u_x >= 1, u_y >= 1, |u| <= 2, u0 = (0, 0, 5) -> (1, 1, sqrt 2)
    A2 = np.array([[[1.0, 0, 0], [0, 1.0, 0]]])
    u, s = solve_sbc_qp(A2, [[1.0, 1.0]], [[0.0, 0.0, 5.0]], 2.0)
    np.testing.assert_allclose(u[0], [1.0, 1.0, math.sqrt(2)], atol=1e-14)
    # three planes: the vertex (0.5, 0.5, 0.5)
    A3 = np.eye(3)[None]
    u, s = solve_sbc_qp(A3, [[0.5, 0.5, 0.5]], [[-1.0, -1.0, -1.0]], 2.0)
    np.testing.assert_allclose(u[0], [0.5, 0.5, 0.5], atol=1e-14)


def test_degenerate_rows():
    # zero row: feasible iff b <= 0
    z = np.zeros((1, 1, 3))
    u, s = solve_sbc_qp(z, [[-1.0]], [[0.1, 0, 0]], 1.0)
    assert s[0] == QPStatus.UNMODIFIED
    u, s = solve_sbc_qp(z, [[1.0]], [[0.1, 0, 0]], 1.0)
    assert s[0] == QPStatus.INFEASIBLE and np.allclose(u[0], [0.1, 0, 0])
    A = np.array([[[0, 0, 0], [1.0, 0, 0]]])
    u, s = solve_sbc_qp(A, [[1.0, 0.5]], [[0.0, 0, 0]], 1.0)
    assert s[0] == QPStatus.INFEASIBLE and np.allclose(u[0], [1.0, 0, 0])  # max margin of the other row
    # duplicate and parallel rows
    A = np.array([[[1.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]]])
    u, s = solve_sbc_qp(A, [[0.5, 0.5, 0.6]], [[0.0, 0.2, 0.0]], 1.0)
    np.testing.assert_allclose(u[0], [0.5, 0.2, 0.0], atol=1e-14)
    # opposite rows: a slab 0.2 <= u_x <= 0.4
    A = np.array([[[1.0, 0, 0], [-1.0, 0, 0]]])
    u, s = solve_sbc_qp(A, [[0.2, -0.4]], [[1.0, 0.0, 0.0]], 1.0)
    np.testing.assert_allclose(u[0], [0.4, 0.0, 0.0], atol=1e-14)
    # nearly parallel rows
    A = np.array([[[1.0, 0, 0], [1.0, 1e-9, 0]]])
    u, s = solve_sbc_qp(A, [[0.5, 0.5]], [[0.0, 0.3, 0.0]], 1.0)
    assert s[0] != QPStatus.INFEASIBLE
    assert kkt_residual(A[0], np.array([0.5, 0.5]), np.array([0.0, 0.3, 0.0]), 1.0, u[0]) <= KKT_TOL
    # tangent plane: the feasible set is the single point (1, 0, 0)
    u, s = solve_sbc_qp(np.array([[[1.0, 0, 0], [0, 1.0, 0]]]), [[1.0, -5.0]], [[0.0, 1.0, 0.0]], 1.0)
    assert s[0] != QPStatus.INFEASIBLE and np.allclose(u[0], [1.0, 0, 0], atol=1e-7)


def test_circle_axis_tie_is_consistent():
    # u0 on the circle's axis is never optimal, but the formula must still give a circle point
    u, s = solve_sbc_qp_1((0.0, 0.0, 1.0), 0.6, (0.0, 0.0, 0.6), 1.0)
    assert s == QPStatus.UNMODIFIED
    ub, sb = solve_sbc_qp(np.array([[[0.0, 0, 1.0]]]), [[0.6]], [[0.0, 0.0, 0.6]], 1.0)
    assert sb[0] == s


def test_infeasible_fallback_is_max_margin():
    rng = np.random.default_rng(7)
    N, m = 400, 3
    A = rng.normal(size=(N, m, 3))
    b = np.abs(rng.normal(size=(N, m))) + 2.5 * np.linalg.norm(A, axis=2)  # beyond the ball
    u, status = solve_sbc_qp(A, b, rng.normal(size=(N, 3)), 1.0)
    assert (status == QPStatus.INFEASIBLE).all()
    np.testing.assert_allclose(u, max_margin(A, b, 1.0))
    assert not (np.linalg.norm(u, axis=1) == 0).any()  # never a silent zero
    for k in range(40):  # reference: maximise t s.t. n.u - t >= beta, |u| <= 1 in clarabel
        nr = np.linalg.norm(A[k], axis=1)
        n, beta = A[k] / nr[:, None], b[k] / nr
        Ac = np.vstack([np.hstack([-n, np.ones((m, 1))]), np.zeros((1, 4)), np.hstack([-np.eye(3), np.zeros((3, 1))])])
        s = clarabel.DefaultSettings()
        s.verbose = False
        cones = [clarabel.NonnegativeConeT(m), clarabel.SecondOrderConeT(4)]
        bc = np.concatenate([-beta, [1.0], np.zeros(3)])
        q = np.array([0, 0, 0, -1.0])
        r = clarabel.DefaultSolver(sp.csc_matrix((4, 4)), q, sp.csc_matrix(Ac), bc, cones, s).solve()
        assert (n @ u[k] - beta).min() >= -r.obj_val - 1e-7


def test_single_row_max_margin():
    u = max_margin(np.array([[[0.0, 3.0, 4.0]]]), np.array([[100.0]]), 2.0)
    np.testing.assert_allclose(u[0], [0.0, 1.2, 1.6])


@settings(max_examples=300, deadline=None)
@given(
    st.lists(floats, min_size=3, max_size=3),
    floats,
    st.lists(floats, min_size=3, max_size=3),
    st.floats(0.0, 3.0),
)
def test_scalar_path_equals_batched(a, b, u0, alpha):
    us, ss = solve_sbc_qp_1(tuple(a), b, tuple(u0), alpha)
    ub, sb = solve_sbc_qp(np.array(a).reshape(1, 1, 3), [[b]], np.array(u0).reshape(1, 3), alpha)
    assert int(ss) == int(sb[0])
    np.testing.assert_allclose(us, ub[0], atol=1e-12)


def test_scalar_path_random_bulk():
    A, b, u0, alpha = random_problems(11, 3000, 1)
    ub, sb = solve_sbc_qp(A, b, u0, alpha)
    for k in range(len(b)):
        us, ss = solve_sbc_qp_1(tuple(A[k, 0]), b[k, 0], tuple(u0[k]), alpha[k])
        assert int(ss) == int(sb[k])
        np.testing.assert_allclose(us, ub[k], atol=1e-12)


@pytest.mark.parametrize(
    "args",
    [
        (np.zeros((2, 1, 3)), np.zeros((2, 1)), np.zeros((3, 3)), 1.0),  # N mismatch
        (np.zeros((2, 1, 2)), np.zeros((2, 1)), np.zeros((2, 3)), 1.0),  # not 3-D
        (np.zeros((2, 1, 3)), np.zeros((2, 2)), np.zeros((2, 3)), 1.0),  # b shape
        (np.zeros((2, 1, 3)), np.zeros((2, 1)), np.zeros((2, 3)), [1.0, 2.0, 3.0]),  # alpha
        (np.zeros((2, 1, 3)), np.full((2, 1), np.nan), np.zeros((2, 3)), 1.0),
        (np.zeros((2, 1, 3)), np.zeros((2, 1)), np.zeros((2, 3)), -1.0),
    ],
)
def test_validation(args):
    with pytest.raises(InputError):
        solve_sbc_qp(*args)


def test_scalar_validation():
    with pytest.raises(InputError):
        solve_sbc_qp_1((1.0, 0.0, float("nan")), 0.0, (0.0, 0.0, 0.0), 1.0)
    with pytest.raises(InputError):
        solve_sbc_qp_1((1.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0), -1.0)
    # huge finite rows overflow the one-call check but are accepted and scaled exactly
    u, s = solve_sbc_qp_1((1e308, 1e308, 0.0), 1e308, (0.0, 0.0, 0.0), 1.0)
    assert s == QPStatus.MODIFIED
    np.testing.assert_allclose(u, [0.5, 0.5, 0.0])
    ub, sb = solve_sbc_qp(np.array([[[1e308, 1e308, 0.0]]]), [[1e308]], [[0.0, 0.0, 0.0]], 1.0)
    np.testing.assert_allclose(ub[0], u)
    ub, sb = solve_sbc_qp(np.array([[[1e-320, 0, 0.0], [0, 1.0, 0]]]), [[1e-320, -1]], [[0.0, 0.0, 0.0]], 1.0)
    np.testing.assert_allclose(ub[0], [1.0, 0, 0])  # a subnormal row is still a row


def test_inputs_are_not_modified():
    for m in (1, 3):
        A = np.full((1, m, 3), 2.0)
        b = np.ones((1, m))
        u0 = np.array([[0.0, 0.0, -1.0]])
        A0, b0, u00 = A.copy(), b.copy(), u0.copy()
        solve_sbc_qp(A, b, u0, 1.0)
        assert (A == A0).all() and (b == b0).all() and (u0 == u00).all()


# ------------------------------------------------- pass 1 of the enumeration (its shortcut)


def _hard_problems(kind, seed, N, m):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(N, m, 3))
    b = rng.normal(size=(N, m))
    u0 = 2 * rng.normal(size=(N, 3))
    alpha = rng.uniform(0.2, 2.0, size=N)
    if kind == "barrier":  # the shape of benchmarks/filter.py: mostly 0-2 active rows
        g = A / np.linalg.norm(A, axis=2, keepdims=True)
        d = rng.uniform(0.5, 3.0, size=(N, m))
        A = 2 * d[..., None] * g
        b = -(d**2 - 0.25) + 0.2 * d * np.abs(g).sum(axis=2)
        u0 = u0 * 0.6
        alpha = np.full(N, 2.0)
    elif kind == "parallel":  # rows 0 and 1 within 1e-12..1e-1 of parallel, or duplicates
        A[:, 1] = A[:, 0] * rng.uniform(0.5, 2, (N, 1)) + rng.normal(size=(N, 3)) * 10 ** rng.uniform(-12, -1, (N, 1))
        A[: N // 10, 2 % m] = A[: N // 10, 0]
    elif kind == "void":
        A[rng.uniform(size=(N, m)) < 0.2] = 0.0
    elif kind == "integer":  # exact ties, axis cases, u0 = 0
        A = rng.integers(-2, 3, (N, m, 3)).astype(float)
        b = rng.integers(-2, 3, (N, m)).astype(float)
        u0 = rng.integers(-3, 4, (N, 3)).astype(float)
        alpha = rng.integers(0, 4, N).astype(float)
    return A, b, u0, alpha


@pytest.mark.parametrize("kind", ["random", "barrier", "parallel", "void", "integer"])
@pytest.mark.parametrize("m", [2, 3, 4, 6])
def test_first_kkt_candidate_equals_least_cost_over_all(kind, m):
    # pass 1 (the first candidate that passes KKT) only saves work: the answer is that of
    # pass 2 alone, the least-cost feasible candidate over every active set
    import qp_reference as ref

    from sbc_cli.filter import qp

    A, b, u0, alpha = _hard_problems(kind, 100 * m + len(kind), 4000, m)
    n, beta, _ = qp._normalise_rows(A, b)
    u0c = np.ascontiguousarray(u0.T)
    s = 1.0 + alpha + np.sqrt((u0c * u0c).sum(axis=0))
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        ue, fe, me = ref._enumerate(n, beta, u0c, alpha, use_ball=True)
        ul, fl = np.where(me, u0c, 0.0), me.copy()
        ref._least_cost_feasible(
            n,
            beta,
            u0c,
            alpha,
            qp.FEAS_TOL * s,
            qp.MULT_TOL * s,
            np.flatnonzero(~me),
            ref._stages(m, True),
            True,
            ul,
            fl,
        )
    assert (fe == fl).all()
    assert (ue[:, me] == u0c[:, me]).all()
    np.testing.assert_allclose(ue[:, fe], ul[:, fe], atol=1e-9)


@pytest.mark.parametrize("kind", ["random", "barrier", "parallel", "void", "integer"])
@pytest.mark.parametrize("m", [2, 3, 4, 6])
def test_compiled_batch_equals_the_numpy_enumeration_bit_for_bit(kind, m):
    # solve_sbc_qp runs the compiled one-state kernel over the batch; the vectorised numpy
    # enumeration it replaced (tests/qp_reference.py) is the oracle
    import qp_reference as ref

    A, b, u0, alpha = _hard_problems(kind, 7 * m + len(kind), 3000, m)
    u, status = solve_sbc_qp(A, b, u0, alpha)
    mm = max_margin(A, b, alpha)
    # the numpy path normalises a whole batch one way (scaled if any row is zero or extreme),
    # the kernel each problem alone: compare problems in range as one batch, the others alone
    nrm2 = (A * A).sum(axis=2)
    plain = ((nrm2 >= 1e-250) & (nrm2 <= 1e250)).all(axis=1)
    groups = [np.flatnonzero(plain)] + [np.array([k]) for k in np.flatnonzero(~plain)[:150]]  # (alone: slow)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for g in groups:
            ur, sr = ref.solve_reference(A[g], b[g], u0[g], alpha[g])
            assert np.array_equal(status[g], sr), g[:5]
            assert np.array_equal(u[g], ur), g[:5]
            assert np.array_equal(mm[g], ref.max_margin_reference(A[g], b[g], alpha[g])), g[:5]


def test_kkt_barrier_batch():
    # barrier-shaped problems (those of benchmarks/filter.py), four rows
    A, b, u0, alpha = _hard_problems("barrier", 5, 20000, 4)
    u, status = solve_sbc_qp(A, b, u0, alpha)
    worst = max(kkt_residual(A[k], b[k], u0[k], alpha[k], u[k]) for k in range(0, len(b), 20) if status[k] != 2)
    assert worst <= KKT_TOL


@pytest.mark.parametrize("scale", [1e-200, 1e-140, 1e140, 1e200])
def test_row_scaling_is_exact_at_extreme_norms(scale):
    # |a|^2 outside [1e-250, 1e250] takes the max-scaled normalisation; same answers
    A, b, u0, alpha = random_problems(21, 500, 3)
    u, status = solve_sbc_qp(A, b, u0, alpha)
    As = A.copy()
    As[:, 1] *= scale  # one row per problem rescaled (the problem is invariant)
    bs = b.copy()
    bs[:, 1] *= scale
    us, ss = solve_sbc_qp(As, bs, u0, alpha)
    assert (ss == status).all()
    np.testing.assert_allclose(us, u, atol=1e-9)


# ------------------------------------------- the compiled one-state QP of SafetyFilter.step


def _state_qp(A, b, u0, alpha):
    """The one-state kernel on one problem A (m, 3), b (m,), u0 (3,): -> u (3,), status."""
    from sbc_cli.filter._step_kernels import solve_qp_state

    A = np.array(A, dtype=float).reshape(-1, 3)
    return solve_qp_state(A, np.array(b, dtype=float).ravel(), np.array(u0, dtype=float).ravel(), float(alpha))


@pytest.mark.parametrize("kind", ["random", "barrier", "parallel", "void", "integer"])
@pytest.mark.parametrize("m", [0, 1, 2, 3, 4, 5])
def test_one_state_kernel_equals_batched_bit_for_bit(kind, m):
    # every problem alone (N = 1): a batch normalises all its rows on one path (qp._normalise_rows)
    from sbc_cli.filter._step_kernels import max_margin_state

    A, b, u0, alpha = _hard_problems(kind, 31 * m + len(kind), 250, max(m, 2))
    A, b = A[:, :m], b[:, :m]
    for k in range(len(b)):
        ub, sb = solve_sbc_qp(A[k : k + 1], b[k : k + 1], u0[k : k + 1], alpha[k])
        us, ss = _state_qp(A[k], b[k], u0[k], alpha[k])
        assert ss == sb[0] and np.array_equal(us, ub[0]), (kind, m, k)
        if m:
            mb = max_margin(A[k : k + 1], b[k : k + 1], alpha[k])[0]
            assert np.array_equal(max_margin_state(np.ascontiguousarray(A[k]), b[k].copy(), float(alpha[k])), mb)


@pytest.mark.parametrize("scale", [1e-200, 1e-140, 1e140, 1e200])
def test_one_state_kernel_at_extreme_row_norms(scale):
    A, b, u0, alpha = random_problems(22, 200, 3)
    A[:, 1] *= scale
    b[:, 1] *= scale
    A[:7, 2] = 0.0  # zero rows too
    for k in range(len(b)):
        ub, sb = solve_sbc_qp(A[k : k + 1], b[k : k + 1], u0[k : k + 1], alpha[k])
        us, ss = _state_qp(A[k], b[k], u0[k], alpha[k])
        assert ss == sb[0] and np.array_equal(us, ub[0])


@example(  # hypothesis found it: a row of norm 4e-252 whose |a|^2 underflows (the oracle dropped it)
    (
        np.array([[[0.0, 0.0, 3.88952789e-252], [0.0, 0.0, 0.0], [0.0, 1.0, -1.0]]]),
        np.array([[0.0, 0.0, 1.0]]),
        np.array([[0.0, 0.0, 0.0]]),
        1.0,
    )
)
@settings(max_examples=300, deadline=None)
@given(problems())
def test_one_state_kernel_kkt_and_clarabel(p):
    """The kernel on its own: equal to solve_sbc_qp, KKT holds (or the tangent-case relaxation
    of test_kkt_hypothesis), and an independent conic solver finds the same point."""
    A, b, u0, alpha = p
    u, status = _state_qp(A[0], b[0], u0[0], alpha)
    ub, sb = solve_sbc_qp(A, b, u0, alpha)
    assert status == sb[0] and np.array_equal(u, ub[0])
    assert np.linalg.norm(u) <= alpha * (1 + 1e-15)
    if status == QPStatus.INFEASIBLE or nearly_parallel(A[0], s2_max=1e-8):
        return
    if kkt_residual(A[0], b[0], u0[0], alpha, u) > KKT_TOL:
        assert (A[0] @ u - b[0] >= -1e-9).all()  # no multipliers exist (tangent plane): feasible
    # clarabel's tolerances are absolute: give it unit rows (the problem is the same; a zero row
    # holds here, or the status would be INFEASIBLE)
    # (norms scaled first: |a|^2 of a row near 1e-252 underflows, and dropping it would change the problem)
    mx = np.abs(A[0]).max(axis=1, initial=0.0)
    keep = mx > 0
    nr = mx[keep] * np.linalg.norm(A[0][keep] / mx[keep, None], axis=1)
    uc, cs = clarabel_qp(A[0][keep] / nr[:, None], b[0][keep] / nr, u0[0], alpha)
    if cs == "Solved":
        np.testing.assert_allclose(u, uc, atol=1e-5)


def test_one_state_kernel_rejects_what_the_batched_path_rejects():
    ok = (np.ones((1, 3)), np.zeros(1), np.zeros(3), 1.0)
    assert _state_qp(*ok)[1] == QPStatus.UNMODIFIED
    for A, b, u0, alpha in [
        (np.full((1, 3), np.nan), np.zeros(1), np.zeros(3), 1.0),
        (np.ones((1, 3)), np.full(1, np.inf), np.zeros(3), 1.0),
        (np.ones((1, 3)), np.zeros(1), np.array([0.0, 2e100, 0.0]), 1.0),
        (np.ones((1, 3)), np.zeros(1), np.zeros(3), -1.0),
        (np.ones((1, 3)), np.zeros(1), np.zeros(3), 2e100),
    ]:
        with pytest.raises(InputError):
            solve_sbc_qp(A[None], b[None], u0[None], alpha)
        assert _state_qp(A, b, u0, alpha)[1] == -1
