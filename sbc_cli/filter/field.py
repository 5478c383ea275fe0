"""``sbc plot-field``: safe-action arrow fields over a plane of a map, like the paper's Figs. 1 and 2.

At each sampled position ``x`` of the plane, the candidate actions are ``u_k = v e_k``
(``v = velocity_mps``, ``e_k`` evenly spaced unit directions in the plane, or on the
sphere with ``sphere``). A direction is *admissible* when it satisfies the SBC row
``2 d g.u - b >= 0`` (``sbc_rows``, the same row the filter enforces). Drawn:

* a green arrow along the admissible action of largest margin (the safest one), or,
  with ``nominal_mps``, the filter's output for that nominal command (the nominal in red);
* a black cross where no sampled direction is admissible;
* nothing inside the obstacle.

The background is the signed distance in the plane (trilinear; a light neutral colour map
by default, ``cmap``), with the obstacle outline (``d = 0``) and the safety-radius contour
(``d = R``). Arrows, crosses and contours carry a two-tone outline (dark, then light), so
they keep their contrast on any colour map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..errors import InputError

__all__ = [
    "PLANES",
    "FieldArrows",
    "plane_points",
    "safe_action_field",
    "plot_field",
    "FIG_SUFFIXES",
    "DEFAULT_CMAP",
    "check_cmap",
]

#: plane name -> (in-plane axes, normal axis)
PLANES = {"xy": ((0, 1), 2), "yz": ((1, 2), 0), "xz": ((0, 2), 1)}
FIG_SUFFIXES = (".png", ".pdf", ".svg")
#: neutral light greys: the green and red arrows stand out on every value
DEFAULT_CMAP = "Greys_r"
_SAFE, _NOMINAL = "#1a9641", "#d7191c"


class FieldArrows(NamedTuple):
    """What a plane's arrow field shows, positions P = rows x columns.

    positions : (P, 3) sample positions in the gate frame
    uv : (P, 2) in-plane coordinates
    arrow : (P, 3) the drawn (safe) action, NaN where none
    cross : (P,) bool, every sampled direction is inadmissible
    inside : (P,) bool, in collision (nothing drawn)
    nominal : (P, 3) the nominal command (NaN without ``nominal_mps``)
    admissible_fraction : (P,) share of sampled directions that are admissible
    """

    positions: np.ndarray
    uv: np.ndarray
    arrow: np.ndarray
    cross: np.ndarray
    inside: np.ndarray
    nominal: np.ndarray
    admissible_fraction: np.ndarray


def _directions(plane: str, n: int, sphere: bool) -> np.ndarray:
    """Unit sample directions (n, 3): in the plane, or a Fibonacci sphere."""
    if n < 1:
        raise InputError(f"directions must be >= 1, got {n}", parameter="directions")
    if sphere:
        k = np.arange(n) + 0.5
        z = 1 - 2 * k / n
        phi = math.pi * (1 + 5**0.5) * k
        r = np.sqrt(1 - z * z)
        return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    (a, b), _ = PLANES[plane]
    t = 2 * math.pi * np.arange(n) / n
    e = np.zeros((n, 3))
    e[:, a], e[:, b] = np.cos(t), np.sin(t)
    return e


def plane_points(grid, plane: str, at_m: float, step_m: float) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Positions (rows, cols, 3) spaced ``step_m`` over the map's extent in ``plane`` at offset ``at_m``."""
    if plane not in PLANES:
        raise InputError(f"plane must be one of xy, yz, xz, both; got {plane!r}", parameter="plane")
    (a, b), normal = PLANES[plane]
    lo, hi = grid.bounds_m[:, 0], grid.bounds_m[:, 1]
    if not (lo[normal] <= at_m <= hi[normal]):
        raise InputError(
            f"at_m {at_m:g} puts the {plane} plane outside the map "
            f"({'xyz'[normal]} spans {lo[normal]:g} .. {hi[normal]:g} m)",
            parameter="at_m",
        )
    if not (math.isfinite(step_m) and step_m > 0):
        raise InputError(f"step_m must be > 0, got {step_m}", parameter="step_m")
    ua = np.arange(lo[a], hi[a] + 1e-9, step_m)
    ub = np.arange(lo[b], hi[b] + 1e-9, step_m)
    if len(ua) * len(ub) > 4_000_000:
        raise InputError(
            f"step_m {step_m:g} gives {len(ua) * len(ub):,} positions; use a larger step", parameter="step_m"
        )
    P = np.zeros((len(ub), len(ua), 3))
    P[..., a] = ua[None, :]
    P[..., b] = ub[:, None]
    P[..., normal] = at_m
    return P, (ua, ub)


def safe_action_field(
    dmap,
    plane: str,
    config,
    at_m: float = 0.0,
    step_m: float = 0.25,
    velocity_mps: float = 1.0,
    directions: int = 32,
    sphere: bool = False,
    nominal_mps=None,
) -> FieldArrows:
    """The arrow and cross arrays of one plane (see the module docstring); vectorised over positions and directions."""
    from .barrier import sbc_rows
    from .qp import QPStatus, solve_sbc_qp

    if not (math.isfinite(velocity_mps) and velocity_mps > 0):
        raise InputError(f"velocity_mps must be > 0, got {velocity_mps}", parameter="velocity_mps")
    P, _ = plane_points(dmap.grid, plane, at_m, step_m)
    pts = P.reshape(-1, 3)
    s = dmap.sample(pts, certified=config.certified)
    inside = s.collision
    d = np.where(inside, 0.0, s.distance)
    A, b = sbc_rows(d[:, None], s.gradient[:, None, :], config)  # (P, 1, 3), (P, 1)
    E = _directions(plane, directions, sphere) * velocity_mps  # (K, 3)
    margin = A[:, 0, :] @ E.T - b  # (P, K)
    ok = margin >= 0
    frac = ok.mean(axis=1)
    best = np.argmax(np.where(ok, margin, -np.inf), axis=1)
    arrow = E[best].copy()
    cross = ~ok.any(axis=1) & ~inside
    nominal = np.full_like(pts, np.nan)
    if nominal_mps is not None:
        u0 = np.broadcast_to(np.asarray(nominal_mps, dtype=float), pts.shape).copy()
        arrow, status = solve_sbc_qp(A, b, u0, config.alpha_mps)
        nominal = u0
        # with a nominal, a cross marks where no command within |u| <= alpha satisfies the row
        cross = (status == QPStatus.INFEASIBLE) & ~inside
    arrow[inside | cross] = np.nan
    nominal[inside] = np.nan
    uv_axes = PLANES[plane][0]
    return FieldArrows(pts, pts[:, list(uv_axes)], arrow, cross, inside, nominal, frac)


def check_cmap(cmap: str) -> str:
    """``cmap`` if matplotlib knows that colour map, else InputError."""
    import matplotlib

    if not isinstance(cmap, str) or cmap not in matplotlib.colormaps:
        raise InputError(
            f"cmap must be a matplotlib colour map name (e.g. Greys_r, viridis), got {cmap!r}", parameter="cmap"
        )
    return cmap


def _legend_handles(config, with_nominal: bool) -> list:
    """Proxy artists naming what the panels draw."""
    from matplotlib.lines import Line2D

    safe = "filter output for u0" if with_nominal else "safest admissible action"
    cross = "no |u| <= alpha satisfies the barrier" if with_nominal else "every sampled direction unsafe"
    handles = [Line2D([], [], color=_SAFE, lw=2, label=safe)]
    if with_nominal:
        handles.append(Line2D([], [], color=_NOMINAL, lw=2, label="nominal u0"))
    handles += [
        Line2D([], [], color="black", marker="x", ls="none", label=cross),
        Line2D([], [], color="black", lw=1.4, label="gate surface d = 0"),
    ]
    if config.radius_m > 0:
        handles.append(Line2D([], [], color="black", lw=0.8, ls="--", label=f"d = R = {config.radius_m:g} m"))
    return handles


@dataclass(frozen=True)
class PlotResult:
    path: Path
    panels: int
    positions: int
    crosses: int


def _halo(width: float, dark: bool = True):
    """Path effects: a thin dark then a light stroke under the artist (contrast on dark and light backgrounds)."""
    from matplotlib import patheffects as pe

    light = [pe.Stroke(linewidth=width, foreground="white")]
    return ([pe.Stroke(linewidth=width + 0.8, foreground="black", alpha=0.7)] if dark else []) + light + [pe.Normal()]


def _arrows(ax, uv, vectors, axes, scale, **style):
    """Quiver of the finite rows of ``vectors`` (P, 3), components ``axes``, at ``uv`` (P, 2), times ``scale``."""
    ok = np.isfinite(vectors[:, 0])
    if not ok.any():  # nothing to draw (an all-obstacle or all-cross plane): no empty quiver
        return None
    a, b = axes
    return ax.quiver(
        uv[ok, 0],
        uv[ok, 1],
        vectors[ok, a] * scale,
        vectors[ok, b] * scale,
        angles="xy",
        scale_units="xy",
        scale=1,
        path_effects=_halo(0.8, dark=False),
        **style,
    )


def _panel(ax, dmap, plane, at_m, field: FieldArrows, config, vmin, vmax, step_m, title: str, cmap: str):
    (a, b), normal = PLANES[plane]
    g = dmap.grid
    lo, hi = g.bounds_m[:, 0], g.bounds_m[:, 1]
    ra, rb = g.resolution_m[a], g.resolution_m[b]
    ua = np.arange(lo[a], hi[a] + 1e-9, ra / 2)
    ub = np.arange(lo[b], hi[b] + 1e-9, rb / 2)
    Q = np.zeros((len(ub), len(ua), 3))
    Q[..., a], Q[..., b], Q[..., normal] = ua[None, :], ub[:, None], at_m
    D = dmap.signed_estimate(Q)
    im = ax.pcolormesh(ua, ub, D, cmap=cmap, vmin=vmin, vmax=vmax, shading="nearest", rasterized=True)
    # contours only where the level is crossed (an empty contour set warns)
    if D.min() < 0.0 < D.max():
        cs = ax.contour(ua, ub, D, levels=[0.0], colors="black", linewidths=1.4)
        cs.set(path_effects=_halo(1.4))
    if config.radius_m > 0 and D.min() < config.radius_m < D.max():
        cs = ax.contour(ua, ub, D, levels=[config.radius_m], colors="black", linewidths=0.8, linestyles="--")
        cs.set(path_effects=_halo(0.8))
    uv = field.uv
    longest = np.nanmax(np.linalg.norm(np.concatenate([field.arrow, field.nominal]), axis=1), initial=0.0)
    scale = 0.8 * step_m / max(float(np.nan_to_num(longest)), 1e-9)
    if np.isfinite(field.nominal[:, 0]).any():  # under the safe arrows: where they agree, the safe one shows
        _arrows(ax, uv, field.nominal, (a, b), scale, color=_NOMINAL, width=0.004, zorder=3)
    _arrows(ax, uv, field.arrow, (a, b), scale, color=_SAFE, width=0.005, zorder=4)
    if field.cross.any():
        ax.scatter(
            uv[field.cross, 0], uv[field.cross, 1], marker="x", color="black", s=14, linewidths=0.9,
            path_effects=_halo(0.9), zorder=5,
        )  # fmt: skip
    ax.set_aspect("equal")
    ax.set_xlim(lo[a], hi[a])
    ax.set_ylim(lo[b], hi[b])
    ax.set_xlabel(f"{'xyz'[a]} (m)")
    ax.set_ylabel(f"{'xyz'[b]} (m)")
    ax.set_title(title, fontsize=9)
    return im


def plot_field(
    map_path,
    out,
    plane: str = "both",
    at_m: float = 0.0,
    step_m: float = 0.25,
    velocity_mps: float = 1.0,
    directions: int = 32,
    sphere: bool = False,
    config=None,
    nominal_mps=None,
    compare=None,
    dpi: int = 150,
    force: bool = False,
    cmap: str = DEFAULT_CMAP,
) -> PlotResult:
    """Render the arrow field(s) of ``map_path`` (and ``compare`` beside it, same colour scale) to ``out``.

    One panel per plane (rows) and map (columns), every panel drawn; the title names the
    filter parameters and, with ``nominal_mps``, the nominal command. ``cmap`` is a matplotlib
    colour map name for the distance. The format follows the suffix of ``out`` (PNG, PDF, SVG;
    the distance image is rasterised in the vector formats, arrows and contours stay vectors).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..atomic import atomic_path, check_writable
    from ..maps.sample import DistanceMap
    from .barrier import FilterConfig

    out = Path(out)
    if out.suffix.lower() not in FIG_SUFFIXES:
        raise InputError("output must end in .png, .pdf or .svg", out, parameter="out")
    if not (isinstance(dpi, int) and 10 <= dpi <= 1200):
        raise InputError(f"dpi must be between 10 and 1200, got {dpi}", parameter="dpi")
    config = config or FilterConfig()
    cmap = check_cmap(cmap)
    planes = ["xy", "yz"] if plane == "both" else [plane]
    maps = [(Path(map_path), DistanceMap.load(map_path))]
    if compare is not None:
        maps.append((Path(compare), DistanceMap.load(compare)))
    fields = {}
    for i, (_, dm) in enumerate(maps):
        for pl in planes:
            fields[i, pl] = safe_action_field(
                dm, pl, config, at_m, step_m, velocity_mps, directions, sphere, nominal_mps
            )
    check_writable(out, force)  # after the inputs: a bad map or option is reported first
    vmin = min(float(dm.distance.min()) for _, dm in maps)
    vmax = max(float(dm.distance.max()) for _, dm in maps)
    nr, nc = len(planes), len(maps)
    fig, axes = plt.subplots(nr, nc, figsize=(5.2 * nc + 1.0, 4.6 * nr), squeeze=False, constrained_layout=True)
    params = f"gamma={config.gamma_per_s:g}/s, R={config.radius_m:g} m, "
    if nominal_mps is not None:
        params += f"alpha={config.alpha_mps:g} m/s, nominal u0=({', '.join(f'{v:g}' for v in nominal_mps)}) m/s"
    else:
        params += f"|u|={velocity_mps:g} m/s, {directions} dirs{' (sphere)' if sphere else ''}"
    im = None
    for j, (path, dm) in enumerate(maps):
        for i, pl in enumerate(planes):
            normal = "xyz"[PLANES[pl][1]]
            im = _panel(
                axes[i, j],
                dm,
                pl,
                at_m,
                fields[j, pl],
                config,
                vmin,
                vmax,
                step_m,
                f"{path.name}: {pl} plane at {normal}={at_m:g} m",
                cmap,
            )
    fig.suptitle(params, fontsize=10)
    fig.colorbar(im, ax=axes, label="signed distance d (m)", shrink=0.8)
    fig.legend(
        handles=_legend_handles(config, nominal_mps is not None),
        loc="outside lower center",
        ncols=2 if nc == 1 else 3,
        fontsize=8,
    )
    with atomic_path(out, force=force) as tmp:
        fig.savefig(tmp, format=out.suffix.lstrip(".").lower(), dpi=dpi)
    plt.close(fig)
    n = sum(len(f.cross) for f in fields.values())
    crosses = sum(int(f.cross.sum()) for f in fields.values())
    return PlotResult(out, nr * nc, n, crosses)
