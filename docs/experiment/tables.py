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
    """One run's aggregate as a markdown table, a row per (level, sweep value, method)."""
    rows = sorted(
        results["aggregate"],
        key=lambda r: (r["level_m"], r["sweep_value"] or 0, METHOD_ORDER.index(r["method"])),
    )
    sweep = results["config"].get("sweep")
    head = ["level (m)", *([sweep[0]] if sweep else []), "method", "safe [95 % CI]", "success %", "min d median (m)"]
    head += ["modified %", "outside bounds %"]
    out = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in rows:
        sv = "" if r["sweep_value"] is None else f"{r['sweep_value']:g}"
        cells = [f"{r['level_m']:g}", *([sv or "-"] if sweep else []), r["method"], _safe(r)]
        cells += [f"{r['success_percent']:.1f}", f"{r['min_distance_median_m']:.3f}", f"{r['modified_percent']:.1f}"]
        cells.append(f"{r['outside_bounds_percent']:.1f}")
        out.append("| " + " | ".join(cells) + " |")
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
