"""The figures of ``sbc experiment`` (the paper's Figs. 3 and 4, and the sweep), from its trial results.

Each figure is written twice: PNG (for the docs) and PDF (vector, for a paper).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["figure_names", "write_figures", "FORMATS"]

COLORS = {"nominal": "tab:red", "sbc": "tab:blue", "sbc-uncertainty": "tab:green", "lookahead": "tab:purple"}
FORMATS = ("png", "pdf")
_STEMS = ("fig3_safety_success", "fig4a_trajectories", "fig4b_min_distance")
_SWEEP_LABELS = {
    "gamma": "gamma (1/s)",
    "radius_m": "safety radius R (m)",
    "alpha_mps": "speed bound alpha (m/s)",
    "noise_corr_s": "perception error correlation time (s)",
    "bound_violations": "fraction of estimates beyond the assumed bounds",
    "bound_excess": "size of the excess (fraction of the bound)",
}


def figure_names(cfg) -> list[str]:
    """The file names :func:`write_figures` writes for the ExperimentConfig ``cfg``, in order."""
    stems = list(_STEMS) + (["sweep"] if cfg.sweep is not None else [])
    return [f"{stem}.{fmt}" for stem in stems for fmt in FORMATS]


def write_figures(out_dir, cfg, results, rows, force: bool = False) -> list[Path]:
    """Write the experiment's figures into ``out_dir`` (PNG and PDF): safety and success per level and
    method, the trajectories of track 0, the minimum distances, and the sweep if ``cfg`` has one.

    ``results`` are the TrialResults, ``rows`` their :func:`~sbc_cli.sim.experiment.aggregate`.
    With a sweep, the first three figures show its first value. Returns the paths written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..atomic import atomic_path

    out_dir = Path(out_dir)
    first = None if cfg.sweep is None else cfg.sweep[1][0]
    shown = [r for r in results if r.spec.sweep_value in (None, first)]
    main = [r for r in rows if r["sweep_value"] in (None, first)]
    drawers = [
        lambda: _safety_success(plt, cfg, main),
        lambda: _trajectories(plt, cfg, shown),
        lambda: _min_distances(plt, cfg, shown),
        lambda: _sweep(plt, cfg, results),
    ]
    names = figure_names(cfg)
    paths = []
    for k, draw in enumerate(drawers[: len(names) // len(FORMATS)]):  # one figure open at a time
        fig = draw()
        for fmt in FORMATS:
            p = out_dir / names[k * len(FORMATS) + FORMATS.index(fmt)]
            with atomic_path(p, force=force) as tmp:
                fig.savefig(tmp, format=fmt, dpi=130)
            paths.append(p)
        plt.close(fig)
    return paths


def _title(cfg) -> str:
    dyn = cfg.dynamics if cfg.dynamics != "rotorpy" else f"rotorpy {cfg.vehicle}"
    noise = cfg.noise_model + (f", corr {cfg.noise_corr_s:g} s" if cfg.noise_corr_s else "")
    if cfg.bound_violations:
        noise += f", {100 * cfg.bound_violations:g} % beyond bounds by <= {100 * cfg.bound_excess:g} %"
    return f"{cfg.track} track, {cfg.policy} policy, {dyn} dynamics, {noise} errors"


def _safety_success(plt, cfg, rows):
    """Fig. 3: safety rate (with its 95 % Wilson interval) and success per difficulty level, a bar per method."""
    methods, levels = list(cfg.all_methods), list(cfg.levels_m)
    lookup = {(r["level_m"], r["method"]): r for r in rows}
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), constrained_layout=True)
    w = 0.8 / len(methods)
    for ax, key, title in zip(axes, ("safety_rate_percent", "success_percent"), ("(a) safety rate", "(b) success")):
        for j, m in enumerate(methods):
            x = np.arange(len(levels)) + (j - (len(methods) - 1) / 2) * w
            got = [lookup.get((lv, m)) for lv in levels]
            vals = [g[key] if g else np.nan for g in got]
            err = None
            if key == "safety_rate_percent":
                lo = [g[key] - g["safety_ci95_percent"][0] if g else 0 for g in got]
                hi = [g["safety_ci95_percent"][1] - g[key] if g else 0 for g in got]
                err = np.clip([lo, hi], 0.0, None)  # at 0 % or 100 % the interval's end is the rate, +- rounding
            ax.bar(x, vals, w, label=m, color=COLORS[m], yerr=err, capsize=2, error_kw={"lw": 0.8})
        ax.set_xticks(np.arange(len(levels)), [f"{lv:g}" for lv in levels])
        ax.set_xlabel("difficulty: largest offset between consecutive gates (m)")
        ax.set_ylabel("trials without collision (%)" if key == "safety_rate_percent" else "gates flown through (%)")
        ax.set_ylim(0, 105)
        ax.set_title(title)
    axes[1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.suptitle(_title(cfg) + "; bars: 95 % Wilson interval", fontsize=9)
    return fig


def _gate_outline(ax, position, yaw):
    """A gate seen from above: its two side bars (thick) and the opening between them (thin)."""
    from ..gate import GATE_OPENING_M, GATE_OUTER_M

    along = np.array([-np.sin(yaw), np.cos(yaw)])  # the gate's y axis in the plane
    c = np.asarray(position[:2])
    for sign in (-1, 1):
        a, b = c + sign * along * GATE_OPENING_M / 2, c + sign * along * GATE_OUTER_M / 2
        ax.plot([a[0], b[0]], [a[1], b[1]], color="k", lw=2.5, solid_capstyle="butt", zorder=3)
    a, b = c - along * GATE_OPENING_M / 2, c + along * GATE_OPENING_M / 2
    ax.plot([a[0], b[0]], [a[1], b[1]], color="0.6", lw=0.6, zorder=3)


def _trajectories(plt, cfg, results):
    """Fig. 4a: the trajectories of track 0 per level (top view), gates as outlines, collisions marked."""
    levels = list(cfg.levels_m)
    fig, axes = plt.subplots(1, len(levels), figsize=(3.4 * len(levels) + 1.5, 3.6), squeeze=False)
    # the legend takes about 1.3 in at the right; no wider margin than that
    right = 1 - 1.45 / (3.4 * len(levels) + 1.5)
    fig.subplots_adjust(left=0.06, right=right, bottom=0.14, top=0.86, wspace=0.3)
    handles = {}
    for i, lv in enumerate(levels):
        ax = axes[0, i]
        mine = [r for r in results if r.spec.level_m == lv and r.spec.track_index == 0 and r.trajectory_m]
        # the nominal policy last, dashed, so that it stays visible under the filtered paths
        mine.sort(key=lambda r: r.spec.method == "nominal")
        for k, r in enumerate(mine):
            t = np.array(r.trajectory_m)
            nominal = r.spec.method == "nominal"
            (line,) = ax.plot(
                t[:, 0], t[:, 1], lw=1.0, color=COLORS[r.spec.method], ls="--" if nominal else "-", zorder=4 + k
            )
            handles[r.spec.method] = line
            if not r.safe:
                ax.scatter(t[-1, 0], t[-1, 1], marker="x", color=COLORS[r.spec.method], s=45, zorder=10)
            if k == 0:
                for pos, yaw in zip(r.gates_m, r.gate_yaws_rad):
                    _gate_outline(ax, pos, yaw)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"difficulty {lv:g} m", fontsize=9)
        ax.set_xlabel("x (m)")
        if i == 0:
            ax.set_ylabel("y (m)")
    marker = plt.Line2D([], [], color="k", marker="x", ls="none", label="collision (trial ends)")
    fig.legend(
        [*handles.values(), marker],
        [*handles, "collision"],
        loc="center left",
        bbox_to_anchor=(right + 0.005, 0.5),
        fontsize=8,
        frameon=False,
    )
    fig.suptitle("track 0, top view: " + _title(cfg), fontsize=9)
    return fig


def _min_distances(plt, cfg, results):
    """Fig. 4b: box plots of the minimum distance to the next gate per level and method (medians in black)."""
    methods, levels = list(cfg.all_methods), list(cfg.levels_m)
    fig, ax = plt.subplots(figsize=(1.6 * len(levels) * max(1, len(methods) / 3) + 3, 3.8), constrained_layout=True)
    data, pos, cols = [], [], []
    for i, lv in enumerate(levels):
        for j, m in enumerate(methods):
            vals = [r.min_distance_m for r in results if r.spec.level_m == lv and r.spec.method == m]
            if vals:
                data.append(vals)
                pos.append(i * (len(methods) + 1) + j)
                cols.append(COLORS[m])
    bp = ax.boxplot(
        data, positions=pos, widths=0.7, patch_artist=True, medianprops={"color": "k", "lw": 2.0}, flierprops={"ms": 3}
    )
    for patch, c in zip(bp["boxes"], cols):
        patch.set_facecolor(c)
        patch.set_alpha(0.55)
    ax.set_xticks(
        [i * (len(methods) + 1) + (len(methods) - 1) / 2 for i in range(len(levels))], [f"{lv:g}" for lv in levels]
    )
    ax.set_xlabel("difficulty (m)")
    ax.set_ylabel("min distance to the next gate (m)\n0 on collision")
    ax.legend(
        [plt.Rectangle((0, 0), 1, 1, color=COLORS[m], alpha=0.55) for m in methods],
        methods,
        fontsize=8,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        frameon=False,
    )
    ax.set_title(_title(cfg), fontsize=9)
    return fig


def _sweep(plt, cfg, results):
    """Collision rate (95 % Wilson interval) and success against the swept setting, all levels pooled."""
    from .experiment import wilson_interval

    name, values = cfg.sweep
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 3.8), constrained_layout=True)
    methods = list(cfg.all_methods)
    for j, m in enumerate(methods):
        rs_by_v = []
        for v in values:
            rs = [r for r in results if r.spec.method == m and r.spec.sweep_value in (v, None)]
            rs_by_v.append(rs)
        if not any(rs_by_v):
            continue
        n = np.array([len(rs) for rs in rs_by_v])
        hit = np.array([sum(not r.safe for r in rs) for rs in rs_by_v])
        rate = 100 * hit / np.maximum(n, 1)
        ci = np.array([wilson_interval(int(h), int(k)) for h, k in zip(hit, n)]) * 100
        span = max(values) - min(values) or 1.0
        x = np.asarray(values, dtype=float) + 0.012 * span * (
            j - (len(methods) - 1) / 2
        )  # apart, so that intervals do not hide each other
        style = (
            {"ls": "--"} if m == "nominal" and name not in ("noise_corr_s", "bound_violations", "bound_excess") else {}
        )
        err = np.clip([rate - ci[:, 0], ci[:, 1] - rate], 0.0, None)  # +- rounding at 0 % and 100 %
        axes[0].errorbar(x, rate, yerr=err, marker="o", capsize=3, color=COLORS[m], label=m, **style)
        success = [np.mean([r.success_percent for r in rs]) if rs else np.nan for rs in rs_by_v]
        axes[1].plot(x, success, marker="o", color=COLORS[m], label=m, **style)
    for ax, ylabel in zip(axes, ("trials with a collision (%)", "gates flown through (%)")):
        ax.set_xlabel(_SWEEP_LABELS.get(name, name))
        ax.set_ylabel(ylabel)
        ax.set_ylim(-3, 103)
    axes[1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    levels = ", ".join(f"{lv:g}" for lv in cfg.levels_m)
    fig.suptitle(f"{_title(cfg)}; levels {levels} m pooled; bars: 95 % Wilson interval", fontsize=9)
    return fig
