"""The replay figure (``--plot``): the trajectory from above and from the side with the gates as
outlines and the commands the filter changed, and d and h over time.

Each gate is drawn at its world pose as the silhouette of its outer box (outer square x depth)
and, dashed, of its opening, both rotated by the gate's full orientation and projected onto
the view: true poses (from the log's truth topic or the track) solid, perception estimates
(the estimate nearest the median of that gate's estimates) in orange. The gate's box comes
from its map (:func:`gate_shape_from_map`; for an inflated map, the inflated region the
filter keeps clear of, and the legend says so). Both views have equal axis scales; their limits
cover the flight and the gates, and the shorter side is widened to fill the panel, so a
straight flight is not squashed into a line.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

__all__ = [
    "PLOT_SUFFIXES",
    "check_plot_path",
    "GateShape",
    "GateDrawing",
    "gate_shape_from_map",
    "gate_drawings",
    "silhouette",
    "plot_replay",
]

#: the figure formats (by suffix; none: PNG)
PLOT_SUFFIXES = (".png", ".pdf", ".svg", "")
_MAX_ARROWS = 200  # per command kind: more would hide the trajectory
_TRUE, _ESTIMATE = "black", "tab:orange"


def check_plot_path(path) -> Path:
    """``path`` as a Path, or InputError unless it ends in .png, .pdf, .svg (or has no suffix: PNG)."""
    from ..errors import InputError

    path = Path(path)
    if path.suffix.lower() not in PLOT_SUFFIXES:
        raise InputError("plot_path must end in .png, .pdf or .svg", path, parameter="plot_path")
    return path


class GateShape(NamedTuple):
    """A gate's box in its own frame (opening normal +x).

    lower_m, upper_m : (3,) the corners of the outer box (outer square x depth)
    opening_half_m : half the opening's edge (a square centred on the gate's origin), or None
    inflated : the map is inflated: the box is the worst-case region under the pose errors, not the gate
    """

    lower_m: np.ndarray
    upper_m: np.ndarray
    opening_half_m: float | None
    inflated: bool = False


class GateDrawing(NamedTuple):
    """One gate outline to draw: id, kind ("true", "track" or "estimate"), world pose, shape."""

    gate_id: int
    kind: str
    position_m: np.ndarray  # (3,)
    quat_wxyz: np.ndarray  # (4,)
    shape: GateShape


def gate_shape_from_map(dmap) -> GateShape:
    """The gate box of a map: its parametric gate if built from one, else its stored surface, else its d <= 0 nodes.

    The opening is the largest square centred on the gate origin in the gate plane that holds
    no surface vertex (the parametric gate's opening exactly), or, without a surface, the
    distance at the origin (the half-edge of a square opening); None when the origin is inside.
    """
    attrs = dmap.attrs if hasattr(dmap, "attrs") else {}
    inflated = "inflation" in (getattr(dmap.data, "groups", None) or {})
    g = attrs.get("build_gate")
    if isinstance(g, dict) and {"outer_m", "inner_m", "depth_m"} <= set(g) and not inflated:
        h = np.array([g["depth_m"], g["outer_m"], g["outer_m"]], dtype=float) / 2
        return GateShape(-h, h, float(g["inner_m"]) / 2)
    v = getattr(dmap.data, "vertices", None)
    if v is not None and len(v):  # an inflated map stores its inflated surface
        v = np.asarray(v, dtype=float)
        opening = float(np.max(np.abs(v[:, 1:]), axis=1).min())
        hi = v.max(axis=0)
        return GateShape(v.min(axis=0), hi, opening if opening < 0.999 * min(hi[1:]) else None, inflated)
    grid = dmap.grid
    inside = np.argwhere(dmap.distance <= 0)
    if not len(inside):
        return GateShape(np.zeros(3), np.zeros(3), None, inflated)
    corner = np.asarray(grid.origin_m) + inside * np.asarray(grid.resolution_m)
    d0 = float(dmap.signed_estimate(np.zeros((1, 3)))[0])
    return GateShape(corner.min(axis=0), corner.max(axis=0), d0 if d0 > 0 else None, inflated)


def gate_drawings(al, truth, shapes) -> list[GateDrawing]:
    """The outlines to draw: each true gate pose, and one representative estimate per estimated gate.

    ``truth`` is ``(ids (g,), positions (g, 3), quaternions wxyz (g, 4), map names (g,))`` (rows
    with a non-finite pose or a zero quaternion are skipped), ``shapes`` maps a map name to
    its :class:`GateShape`. A gate with a fixed (track) pose in ``al`` is drawn at that pose.
    """
    from ..frames import usable_quaternions

    out = []
    ids, pos, quat, names = truth
    for gid, p, q, name in zip(ids, np.asarray(pos, float), np.asarray(quat, float), names):
        if np.isfinite(p).all() and usable_quaternions(q) and name in shapes:
            out.append(GateDrawing(int(gid), "true", p, q, shapes[name]))
    for j, gid in enumerate(al.gate_ids):
        name = al.gate_map[j] if j < len(al.gate_map) else ""
        if name not in shapes or j >= len(al.gate_world):
            continue
        p, q = (np.asarray(a, float) for a in al.gate_world[j])
        if p.ndim == 1:  # a fixed pose, the whole log
            out.append(GateDrawing(int(gid), "track", p, q, shapes[name]))
            continue
        ok = np.isfinite(p).all(axis=1) & usable_quaternions(q)
        if not ok.any():
            continue
        p, q = p[ok], q[ok]
        i = int(np.argmin(np.linalg.norm(p - np.median(p, axis=0), axis=1)))
        out.append(GateDrawing(int(gid), "estimate", p[i], q[i], shapes[name]))
    return out


def silhouette(lower_m, upper_m, position_m, quat_wxyz, axes) -> np.ndarray:
    """The convex outline (n, 2) of the box [lower, upper] (gate frame) at a world pose, seen along the view's normal.

    ``axes`` are the two world axes of the view (e.g. (0, 1) from above); counter-clockwise.
    """
    from ..frames import rotation_from_quaternion

    lo, hi = np.asarray(lower_m, float), np.asarray(upper_m, float)
    corners = np.array([[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)])
    world = corners @ rotation_from_quaternion(np.asarray(quat_wxyz, float)).T + np.asarray(position_m, float)
    return _hull(world[:, list(axes)])


def _hull(p: np.ndarray) -> np.ndarray:
    """Convex hull (n, 2) of points (m, 2), counter-clockwise (monotone chain); degenerate sets give a segment."""
    pts = sorted(set(map(tuple, np.round(p, 12))))
    if len(pts) <= 2:
        return np.array(pts, dtype=float).reshape(-1, 2)

    def half(seq):
        h = []
        for q in seq:
            while (
                len(h) >= 2
                and (h[-1][0] - h[-2][0]) * (q[1] - h[-2][1]) - (h[-1][1] - h[-2][1]) * (q[0] - h[-2][0]) <= 0
            ):
                h.pop()
            h.append(q)
        return h

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1], dtype=float)


def _draw_gates(ax, drawings, axes) -> None:
    """Outer silhouette (solid) and opening (dashed) of every gate, ``gid`` "gate <id> <kind> outer|opening"."""
    from matplotlib.patches import Polygon

    for g in drawings:
        colour = _ESTIMATE if g.kind == "estimate" else _TRUE
        s = g.shape
        outer = silhouette(s.lower_m, s.upper_m, g.position_m, g.quat_wxyz, axes)
        ax.add_patch(
            Polygon(outer, closed=True, fill=g.kind != "estimate", facecolor="0.8", edgecolor=colour, lw=1.2,
                    alpha=0.9, zorder=2, gid=f"gate {g.gate_id} {g.kind} outer")
        )  # fmt: skip
        if s.opening_half_m is not None:
            h = s.opening_half_m
            opening = silhouette(
                [s.lower_m[0], -h, -h], [s.upper_m[0], h, h], g.position_m, g.quat_wxyz, axes
            )  # the opening's tunnel through the gate's depth
            ax.add_patch(
                Polygon(opening, closed=True, fill=g.kind != "estimate", facecolor="white", edgecolor=colour,
                        lw=0.9, ls="--", zorder=2.1, gid=f"gate {g.gate_id} {g.kind} opening")
            )  # fmt: skip
        c = np.asarray(g.position_m)[list(axes)]
        if g.kind != "estimate":
            ax.annotate(str(g.gate_id), c, fontsize=7, ha="center", va="center", zorder=6, color="0.1")


def _fill_limits(ax, points: np.ndarray, pad_m: float = 0.5) -> None:
    """Limits around ``points`` (n, 2), equal scales; the shorter side is widened (not squashed) to fill the panel."""
    pts = points[np.isfinite(points).all(axis=1)]
    if not len(pts):
        pts = np.zeros((1, 2))
    # the data limits, not fixed ones: matplotlib then widens the short side to the panel's shape
    ax.update_datalim(np.stack([pts.min(axis=0) - pad_m, pts.max(axis=0) + pad_m]))
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0)
    ax.autoscale_view()


def plot_replay(path, al, t_s, filtered, loop, config, force: bool = False, gates=()) -> None:
    """Write the figure of an aligned log ``al`` through the filter (``filtered``: FilteredSteps) to ``path``.

    ``t_s`` (k,) are the step times from the log's start, ``loop`` (k, 3) the closed-loop
    positions or None, ``config`` the FilterConfig (its radius is drawn), ``gates`` the
    :class:`GateDrawing` outlines (:func:`gate_drawings`). The format follows the suffix
    (PNG, PDF or SVG; png when there is none).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from ..atomic import atomic_path

    path = Path(path)
    r = filtered.result
    x = al.position_m
    fig = plt.figure(figsize=(12, 7.5), constrained_layout=True)
    gs = fig.add_gridspec(2, 2, width_ratios=[1.5, 1], height_ratios=[2, 1])
    top = fig.add_subplot(gs[0, 0])
    # the side view looks across the flight's longer horizontal extent
    span = np.ptp(x[:, :2], axis=0) if len(x) else np.ones(2)
    h_axis = 0 if span[0] >= span[1] else 1
    side = fig.add_subplot(gs[1, 0])
    m = np.flatnonzero(r.modified)
    if len(m) > _MAX_ARROWS:
        m = m[:: len(m) // _MAX_ARROWS + 1]
    u0 = al.u_nominal_world
    gp = al.gate_position_m[al.gate_active]
    views = ((top, (0, 1)), (side, (h_axis, 2)))
    for ax, (a, b) in views:
        _draw_gates(ax, gates, (a, b))
        ax.plot(x[:, a], x[:, b], color="tab:blue", lw=1.2, zorder=3, label="logged")
        if loop is not None:
            ax.plot(loop[:, a], loop[:, b], color="tab:purple", lw=1, ls="--", zorder=3, label="closed loop (filtered)")
        if len(gp):
            ax.scatter(gp[:, a], gp[:, b], s=3, color=_ESTIMATE, alpha=0.25, zorder=2.5, label="gate estimates")
        if len(m):
            ax.quiver(x[m, a], x[m, b], u0[m, a], u0[m, b], color="tab:red", angles="xy", width=0.003, zorder=4,
                      label="policy command")  # fmt: skip
            ax.quiver(x[m, a], x[m, b], r.u[m, a], r.u[m, b], color="tab:green", angles="xy", width=0.003,
                      zorder=4, label="safe command")  # fmt: skip
        outline = [silhouette(g.shape.lower_m, g.shape.upper_m, g.position_m, g.quat_wxyz, (a, b)) for g in gates]
        extra = [loop[:, [a, b]]] if loop is not None else []
        _fill_limits(ax, np.concatenate([x[:, [a, b]], *extra, *outline, np.zeros((0, 2))]))
        ax.set_xlabel(f"{'xyz'[a]} (m)")
        ax.set_ylabel(f"{'xyz'[b]} (m)")
    top.set_title("from above (arrows where the filter changed the command)", fontsize=9)
    side.set_title(f"from the side ({'xyz'[h_axis]}-z)", fontsize=9)
    handles, labels = top.get_legend_handles_labels()
    kinds = {g.kind for g in gates}
    box = "inflated map's box" if any(g.shape.inflated for g in gates) else "gate"
    if kinds & {"true", "track"}:
        handles.append(Line2D([], [], color=_TRUE, lw=1.2, label=f"{box} at the true pose (dashed: opening)"))
    if "estimate" in kinds:
        handles.append(Line2D([], [], color=_ESTIMATE, lw=1.2, label=f"{box} at the median estimate"))
    top.legend(handles=handles, fontsize=7, loc="best")
    a1 = fig.add_subplot(gs[0, 1])
    a1.plot(t_s, filtered.d_min, lw=1)
    a1.axhline(config.radius_m, color="tab:red", ls="--", lw=0.8, label=f"R = {config.radius_m:g} m")
    a1.set_ylabel("d, nearest gate (m)")
    a1.legend(fontsize=7)
    a2 = fig.add_subplot(gs[1, 1], sharex=a1)
    a2.plot(t_s, filtered.h_min, lw=1)
    a2.axhline(0, color="tab:red", ls="--", lw=0.8)
    a2.set_ylabel("h = d^2 - R^2 (m^2)")
    a2.set_xlabel("t (s)")
    with atomic_path(path, force=force) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip(".").lower() or "png", dpi=120)
    plt.close(fig)
