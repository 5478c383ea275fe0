"""The QP with several rows: the compiled batch against the numpy enumeration it replaced, side by side.

Run: ``.venv/bin/python benchmarks/qp_compiled.py`` (CPU-time medians of 7 alternating runs, N = 100,000,
the problems of ``benchmarks/filter.py``; the numpy reference is ``tests/qp_reference.py``).
"""

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "benchmarks", ROOT / "tests"):
    sys.path.insert(0, str(p))
import qp_reference as ref  # noqa: E402
from filter import make_problems  # noqa: E402

from sbc_cli.filter.qp import solve_sbc_qp  # noqa: E402

rng = np.random.default_rng(0)
for m in (2, 3, 4):
    A, b, u0, alpha = make_problems(rng, 100_000, m)[:4]
    solve_sbc_qp(A[:10], b[:10], u0[:10], alpha)
    tn, tc = [], []
    for _ in range(7):
        t = time.process_time()
        ur, sr = ref.solve_reference(A, b, u0, alpha)
        tn.append(time.process_time() - t)
        t = time.process_time()
        u, s = solve_sbc_qp(A, b, u0, alpha)
        tc.append(time.process_time() - t)
    a, c = len(b) / np.median(tn) / 1e6, len(b) / np.median(tc) / 1e6
    equal = np.array_equal(u, ur) and np.array_equal(s, sr)
    print(f"{m} rows, N=100000, CPU medians: numpy {a:.2f} M/s, compiled {c:.2f} M/s, ratio {c / a:.2f}, equal {equal}")
