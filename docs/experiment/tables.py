"""Print the tables of docs/experiment.md from the runs of docs/experiment/runs.sh.

Usage: python docs/experiment/tables.py OUT_DIR [RUN ...]

Every figure on the page comes from a ``results.json`` this prints: safe trials as a count out
of the trials with the 95 % Wilson interval, mean success, the median minimum distance to the
next gate and the percentage of commands the filter changed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

METHOD_ORDER = ("nominal", "sbc", "sbc-uncertainty", "lookahead")


def _safe(row: dict) -> str:
    n = row["trials"]
    k = round(row["safety_rate_percent"] * n / 100)
    lo, hi = row["safety_ci95_percent"]
    return f"{k}/{n} [{lo:.0f}, {hi:.0f}]"


def table(results: dict) -> str:
    """One run's aggregate as a markdown table, one row per (level, sweep value), one column group per method."""
    rows = results["aggregate"]
    methods = [m for m in METHOD_ORDER if any(r["method"] == m for r in rows)]
    sweep = results["config"].get("sweep")
    keys = sorted({(r["level_m"], r["sweep_value"]) for r in rows}, key=lambda k: (k[0], k[1] or 0))
    head = (
        ["level (m)"]
        + ([sweep[0]] if sweep else [])
        + [f"{m}: safe [95 % CI], success %, min d (m), mod %" for m in methods]
    )
    out = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for level, sv in keys:
        cells = [f"{level:g}"] + ([f"{sv:g}"] if sweep else [])
        for m in methods:
            # a sweep of filter settings runs the policy alone once (sweep value None)
            match = [r for r in rows if r["level_m"] == level and r["method"] == m and r["sweep_value"] in (sv, None)]
            if not match:
                cells.append("")
                continue
            r = match[0]
            cells.append(
                f"{_safe(r)}, {r['success_percent']:.1f}, {r['min_distance_median_m']:.3f}, {r['modified_percent']:.1f}"
            )
        out.append("| " + " | ".join(cells) + " |")
    outside = max(r["outside_bounds_percent"] for r in rows)
    if outside > 0:
        per = sorted(
            {(r["sweep_value"] or 0, round(r["outside_bounds_percent"], 1)) for r in rows if r["method"] == "nominal"}
        )
        out.append(f"\nestimates outside the assumed bounds (nominal, per sweep value): {per}")
    return "\n".join(out)


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__)
        return 2
    root = Path(argv[0])
    names = argv[1:] or sorted(p.name for p in root.iterdir() if (p / "results.json").is_file())
    wall = {}
    if (root / "wall.txt").is_file():
        for line in (root / "wall.txt").read_text().splitlines():
            name, _, rest = line.partition(": ")
            wall[name] = rest
    for name in names:
        results = json.loads((root / name / "results.json").read_text())
        trials = len(results["trials"])
        sim_s = sum(t["duration_s"] for t in results["trials"])
        print(f"### {name}: {trials} trials, {sim_s:.0f} simulated s; {wall.get(name, '')}\n")
        print(table(results))
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
