"""Benchmark of the safety filter: the exact QP vs clarabel (SOC) and cvxopt (QP), and the one-state step.

Run: ``.venv/bin/python benchmarks/filter.py [--n 10000] [--seed 0] [--only qp|step]``

**The QP** (``--only qp``):

Problems are drawn the way the filter makes them: per row a unit gradient g, a distance
d ~ U(0.5, 3) m, R = 0.5 m, gamma = 1/s, box noise 0.1 m/s, i.e. a = 2 d g,
b = -gamma (d^2 - R^2) + 2 d sum|g_i| dw; nominal commands uniform in a ball of radius
2.5 m/s; alpha = 2 m/s.

* ours: ``solve_sbc_qp_1`` (plain floats, exact ball) and ``solve_sbc_qp`` (batched);
* clarabel: the same problem in SOC form (exact ball), one solver object per problem;
* cvxopt: ``solvers.qp`` with the row plus the box |u_i| <= alpha -- the Robotarium style
  of linear constraints only, so it solves a *different* (polytope) problem.

Per-call times are medians (ours: of 7 repetitions of the 10 000-call loop; clarabel and
cvxopt: of the 10 000 individual call times). Batched throughput is the median of 7 runs.

**The filter of one state** (``--only step``), what a control loop calls every step, on the
standard 0.05 m map of the gate (built into a temporary folder, 826 k nodes): 2,000 random
states within 2.5 m of a gate, nominal commands |u0| <= 4 m/s, default ``FilterConfig``, with
1 gate and with 4 gates (1.5 m apart along x) in view, each state with its own perturbed poses
(made beforehand: building a ``GatePose`` is the caller's cost, printed apart):

* ``SafetyFilter.step`` per call, cycling through the states;
* ``SafetyFilter.filter`` with N = 1 (what ``filter_one`` was before ``step``);
* ``SafetyFilter.filter`` of all 2,000 states at once, per state (one pose per gate for all
  the states: the batched figure a replay gets);
* with several maps: a filter holding the gate map and a pole map (``--pole 0.05,3``), 4
  objects in view (gate, pole, gate, pole), ``step`` and the batched ``filter``;

each the median of 7 runs of the loop (wall clock, and CPU time as a check on a shared
machine), printed with the ratios. ``step`` must equal ``filter`` with N = 1 exactly, on every
field; that is counted too.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from kkt import kkt_residual  # noqa: E402  (the test suite's definition)

from sbc_cli.filter.qp import QPStatus, solve_sbc_qp, solve_sbc_qp_1  # noqa: E402


def make_problems(rng, n, m):
    """A (n, m, 3), b (n, m), u0 (n, 3), alpha: barrier-shaped random problems."""
    g = rng.normal(size=(n, m, 3))
    g /= np.linalg.norm(g, axis=2, keepdims=True)
    d = rng.uniform(0.5, 3.0, size=(n, m))
    A = 2 * d[..., None] * g
    b = -1.0 * (d**2 - 0.25) + 2 * d * (np.abs(g).sum(axis=2) * 0.1)
    u0 = rng.normal(size=(n, 3))
    u0 *= (2.5 * rng.uniform(0, 1, (n, 1)) ** (1 / 3)) / np.linalg.norm(u0, axis=1, keepdims=True)
    return A, b, u0, 2.0


def time_ours_scalar(A, b, u0, alpha, reps=7):
    args = [(tuple(map(float, A[k, 0])), float(b[k, 0]), tuple(map(float, u0[k])), alpha) for k in range(len(b))]
    f = solve_sbc_qp_1
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        for a in args:
            f(*a)
        times.append((time.perf_counter() - t) / len(args))
    return statistics.median(times)


def time_clarabel(A, b, u0, alpha):
    import clarabel
    import scipy.sparse as sp

    P = sp.csc_matrix(2 * np.eye(3))
    s = clarabel.DefaultSettings()
    s.verbose = False
    times, out = [], np.empty_like(u0)
    cones = [clarabel.NonnegativeConeT(1), clarabel.SecondOrderConeT(4)]
    for k in range(len(b)):
        t = time.perf_counter()
        Ac = sp.csc_matrix(np.vstack([-A[k], np.zeros((1, 3)), -np.eye(3)]))
        bc = np.concatenate([-b[k], [alpha], np.zeros(3)])
        r = clarabel.DefaultSolver(P, -2 * u0[k], Ac, bc, cones, s).solve()
        times.append(time.perf_counter() - t)
        out[k] = r.x
    return statistics.median(times), out


def time_cvxopt(A, b, u0, alpha):
    from cvxopt import matrix, solvers

    solvers.options["show_progress"] = False
    P = matrix(2 * np.eye(3))
    G_box = np.vstack([np.eye(3), -np.eye(3)])
    h_box = np.full(6, alpha)
    times, out = [], np.empty_like(u0)
    for k in range(len(b)):
        t = time.perf_counter()
        G = matrix(np.vstack([-A[k], G_box]))
        h = matrix(np.concatenate([-b[k], h_box]))
        r = solvers.qp(P, matrix(-2 * u0[k]), G, h)
        times.append(time.perf_counter() - t)
        out[k] = np.array(r["x"]).ravel()
    return statistics.median(times), out


def throughput(A, b, u0, alpha, reps=7):
    solve_sbc_qp(A, b, u0, alpha)  # warm-up
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        solve_sbc_qp(A, b, u0, alpha)
        times.append(time.perf_counter() - t)
    return len(b) / statistics.median(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000, help="number of random problems")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=("qp", "step"), default=None, help="run one of the two parts")
    args = ap.parse_args(argv)
    if args.only != "step":
        bench_qp(args.n, args.seed)
    if args.only != "qp":
        bench_step(args.seed)


def bench_qp(n, seed):
    rng = np.random.default_rng(seed)

    A1, b1, u1, al = make_problems(rng, n, 1)
    A4, b4, u4, _ = make_problems(rng, n, 4)

    ours = time_ours_scalar(A1, b1, u1, al)
    t_cl, x_cl = time_clarabel(A1, b1, u1, al)
    t_cv, _ = time_cvxopt(A1, b1, u1, al)

    ub1, st1 = solve_sbc_qp(A1, b1, u1, al)
    ub4, st4 = solve_sbc_qp(A4, b4, u4, al)
    us = np.array([solve_sbc_qp_1(tuple(A1[k, 0]), b1[k, 0], tuple(u1[k]), al)[0] for k in range(n)])
    feas1 = st1 != QPStatus.INFEASIBLE
    feas4 = st4 != QPStatus.INFEASIBLE
    kkt1 = max(kkt_residual(A1[k], b1[k], u1[k], al, us[k]) for k in np.flatnonzero(feas1))
    kkt4 = max(kkt_residual(A4[k], b4[k], u4[k], al, ub4[k]) for k in np.flatnonzero(feas4))
    dev_cl = np.abs(x_cl[feas1] - us[feas1]).max()

    big = 10  # the same problems tiled: a 100 000-problem batch
    tp1 = throughput(A1, b1, u1, al)
    tp4 = throughput(A4, b4, u4, al)
    tp1b = throughput(np.tile(A1, (big, 1, 1)), np.tile(b1, (big, 1)), np.tile(u1, (big, 1)), al)
    tp4b = throughput(np.tile(A4, (big, 1, 1)), np.tile(b4, (big, 1)), np.tile(u4, (big, 1)), al)

    def counts(st):
        c = np.bincount(st, minlength=3)
        return f"unmodified {c[0]}, modified {c[1]}, infeasible {c[2]}"

    print(f"{n} random barrier problems (seed {seed}), alpha = {al} m/s")
    print(f"  1 row : {counts(st1)}")
    print(f"  4 rows: {counts(st4)}")
    print("per call, one row (median)")
    print(f"  ours  solve_sbc_qp_1     {ours * 1e6:9.3f} us")
    print(f"  clarabel (SOC, exact)    {t_cl * 1e6:9.1f} us   ratio {t_cl / ours:8.0f}x")
    print(f"  cvxopt qp (row + box)    {t_cv * 1e6:9.1f} us   ratio {t_cv / ours:8.0f}x")
    print("batched solve_sbc_qp throughput (median of 7)")
    print(f"  1 row : {tp1 / 1e6:6.2f} M solves/s (N = {n}),  {tp1b / 1e6:6.2f} M solves/s (N = {big * n})")
    print(f"  4 rows: {tp4 / 1e6:6.2f} M solves/s (N = {n}),  {tp4b / 1e6:6.2f} M solves/s (N = {big * n})")
    print("accuracy")
    print(f"  max KKT residual, 1 row (scalar path): {kkt1:.2e}")
    print(f"  max KKT residual, 4 rows (batched)   : {kkt4:.2e}")
    print(f"  max |ours - clarabel| (1 row)        : {dev_cl:.2e}  (clarabel default tolerances)")
    print(f"  scalar == batched (1 row)            : {np.abs(us - ub1).max():.1e}")
    targets = [
        ("per call <= 2 us", ours <= 2e-6),
        (">= 200x faster than cvxopt", t_cv / ours >= 200),
        (">= 40x faster than clarabel", t_cl / ours >= 40),
        (">= 5 M solves/s, 1 row (N = 100 000)", tp1b >= 5e6),
        (">= 1 M solves/s, 4 rows (N = 100 000)", tp4b >= 1e6),
        ("KKT residual <= 1e-9", max(kkt1, kkt4) <= 1e-9),
    ]
    print("targets")
    for name, ok in targets:
        print(f"  [{'met' if ok else 'MISSED'}] {name}")


# --------------------------------------------------------------------- the one-state step


def _median_per_call(fn, calls, reps=7):
    """(wall, cpu) medians over ``reps`` runs of ``fn()`` (which makes ``calls`` calls), per call."""
    wall, cpu = [], []
    for _ in range(reps):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append((time.perf_counter() - t) / calls)
        cpu.append((time.process_time() - c) / calls)
    return statistics.median(wall), statistics.median(cpu)


def step_states(rng, k, n_gates):
    """k states near a row of n_gates gates 1.5 m apart: (x (k, 3), u0 (k, 3), poses per state, poses for all)."""
    from sbc_cli.frames import GatePose

    centres = np.column_stack([1.5 * np.arange(n_gates), np.zeros(n_gates), np.zeros(n_gates)])
    x = centres[rng.integers(0, n_gates, k)] + rng.uniform(-2.5, 2.5, (k, 3))
    u0 = rng.normal(size=(k, 3))
    u0 *= 4.0 * rng.uniform(0, 1, (k, 1)) / np.linalg.norm(u0, axis=1, keepdims=True)
    per_state = [
        [GatePose.from_yaw(c + rng.uniform(-0.1, 0.1, 3), rng.uniform(-0.2, 0.2)) for c in centres] for _ in range(k)
    ]
    shared = [GatePose.from_yaw(c, 0.0) for c in centres]
    return x, u0, per_state, shared


def bench_step(seed, k=2000):
    import tempfile

    from sbc_cli.filter.barrier import FilterConfig, FilterStatus, SafetyFilter
    from sbc_cli.frames import GatePose
    from sbc_cli.gate import STANDARD_BOUNDS_M
    from sbc_cli.maps.build import build_map
    from sbc_cli.maps.sample import DistanceMap

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "gate.h5"
        build_map(path, bounds_m=STANDARD_BOUNDS_M, resolution_m=0.05)
        dmap = DistanceMap.load(path)
        build_map(Path(tmp) / "pole.h5", pole=(0.05, 3.0), resolution_m=0.05, padding_m=1.0)
        pole = DistanceMap.load(Path(tmp) / "pole.h5")
    f = SafetyFilter(dmap, FilterConfig())
    rng = np.random.default_rng(seed)
    print(f"one state per call: {k} random states, standard 0.05 m map, default FilterConfig (seed {seed})")
    rows = {}
    for G in (1, 4):
        x, u0, per_state, shared = step_states(rng, k, G)
        xs, us = list(x), list(u0)
        f.step(xs[0], us[0], per_state[0])  # load (or compile) the kernel
        same = 0
        status = np.zeros(4, np.int64)
        for i in range(k):
            a = f.step(xs[i], us[i], per_state[i])
            b = f.filter(x[i : i + 1], u0[i : i + 1], per_state[i])
            same += all(np.array_equal(p, q[0], equal_nan=True) for p, q in zip(a, b, strict=True))
            status[int(a.status)] += 1

        def loop_step(xs=xs, us=us, ps=per_state):
            step = f.step
            for i in range(k):
                step(xs[i], us[i], ps[i])

        def loop_filter1(ps=per_state, x=x, u0=u0, m=k // 10):
            for i in range(m):  # a tenth of the states: it is slow
                f.filter(x[i : i + 1], u0[i : i + 1], ps[i])

        t_step = _median_per_call(loop_step, k)
        t_f1 = _median_per_call(loop_filter1, k // 10)
        t_batch = _median_per_call(lambda x=x, u0=u0, shared=shared: f.filter(x, u0, shared), k)
        rows[G] = (t_step, t_f1, t_batch)
        names = ", ".join(f"{s.name.lower()} {c}" for s, c in zip(FilterStatus, status, strict=True))
        print(f"  {G} gate{'s' if G > 1 else ''}: {names}; step == filter (N = 1) on every field: {same}/{k}")
    # several maps: 4 objects in view, gate - pole - gate - pole, one filter holding both maps
    fm = SafetyFilter({"gate": dmap, "pole": pole}, FilterConfig())
    names = ["gate", "pole", "gate", "pole"]
    x, u0, per_state, shared = step_states(rng, k, 4)
    xs, us = list(x), list(u0)
    fm.step(xs[0], us[0], per_state[0], maps=names)
    same_m = sum(
        all(
            np.array_equal(p, q[0], equal_nan=True)
            for p, q in zip(
                fm.step(xs[i], us[i], per_state[i], maps=names),
                fm.filter(x[i : i + 1], u0[i : i + 1], per_state[i], maps=names),
                strict=True,
            )
        )
        for i in range(k)
    )
    print(f"  4 objects on 2 maps (gate, pole): step == filter (N = 1) on every field: {same_m}/{k}")

    def loop_maps(xs=xs, us=us, ps=per_state):
        step = fm.step
        for i in range(k):
            step(xs[i], us[i], ps[i], maps=names)

    t_maps = _median_per_call(loop_maps, k)
    t_maps_batch = _median_per_call(lambda: fm.filter(x, u0, shared, maps=names), k)
    t_pose = _median_per_call(lambda: [GatePose.from_yaw([1.0, 2.0, 3.0], 0.5) for _ in range(k)], k)
    print("per call, median of 7 runs (wall / CPU)")
    for G, (t_step, t_f1, t_batch) in rows.items():
        label = f"{G} gate{'s' if G > 1 else ' '}"
        print(f"  {label}  step                    {t_step[0] * 1e6:8.2f} / {t_step[1] * 1e6:8.2f} us")
        print(
            f"           filter, N = 1           {t_f1[0] * 1e6:8.2f} / {t_f1[1] * 1e6:8.2f} us"
            f"   step {t_f1[0] / t_step[0]:5.0f}x faster (CPU {t_f1[1] / t_step[1]:.0f}x)"
        )
        print(
            f"           filter, N = {k}, per state {t_batch[0] * 1e6:6.2f} / {t_batch[1] * 1e6:8.2f} us"
            f"   step / batched = {t_step[0] / t_batch[0]:.1f} (CPU {t_step[1] / t_batch[1]:.1f})"
        )
    print(
        f"  4 objects, 2 maps step              {t_maps[0] * 1e6:8.2f} / {t_maps[1] * 1e6:8.2f} us"
        f"   vs 4 gates on one map {t_maps[0] / rows[4][0][0]:.2f}x"
    )
    print(f"           filter, N = {k}, per state {t_maps_batch[0] * 1e6:6.2f} / {t_maps_batch[1] * 1e6:8.2f} us")
    print(f"  (the caller's GatePose.from_yaw, per pose: {t_pose[0] * 1e6:.2f} / {t_pose[1] * 1e6:.2f} us)")
    print("targets")
    for name, ok in [
        ("step, 1 gate <= 10 us per call", rows[1][0][0] <= 10e-6),
        ("step, 4 gates <= 30 us per call", rows[4][0][0] <= 30e-6),
    ]:
        print(f"  [{'met' if ok else 'MISSED'}] {name}")


if __name__ == "__main__":
    main()
