"""``sbc plot-field``: what the arrow field shows (arrows, crosses, nothing inside), its
consistency with the filter's rows and QP, the compare mode's shared colour scale, the
output formats and the refusal of bad options; every panel layout drawn (no blank panel), the
nominal in the title. ``sbc replay --plot``: gate outlines at their true and estimated poses
(silhouettes by hand), unsquashed equal-scale views, PNG / PDF / SVG."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from typer.testing import CliRunner

from sbc_cli.cli.app import app
from sbc_cli.errors import InputError
from sbc_cli.filter.barrier import FilterConfig, FilterStatus, SafetyFilter, sbc_rows
from sbc_cli.filter.field import plot_field, safe_action_field
from sbc_cli.filter.qp import solve_sbc_qp
from sbc_cli.frames import GatePose, quaternion_wxyz_from_yaw
from sbc_cli.gate import GateSpec, square_gate_boxes
from sbc_cli.logs import LogWriter
from sbc_cli.maps.build import build_map
from sbc_cli.maps.sample import DistanceMap
from sbc_cli.replay.plot import GateShape, gate_shape_from_map, silhouette

RES = 0.1
# node-aligned box: with step_m = RES the field's positions are exactly the grid nodes
BOUNDS = (-1.2, 1.2, -2.0, 2.0, -2.0, 2.0)
#: in front of the gate's +y side bar (y in [0.75, 1.05], x in [-0.075, 0.075]), at mid height
FRONT_OF_BAR = np.array([-0.4, 0.9, 0.0])

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="session")
def plot_maps(tmp_path_factory):
    """A coarse map of the standard gate, and a second one of a thicker, wider gate."""
    d = tmp_path_factory.mktemp("plot-maps")
    gate = build_map(d / "gate.h5", resolution_m=RES, bounds_m=BOUNDS)
    other = build_map(
        d / "thick.h5",
        gate=GateSpec(outer_m=2.5, inner_m=1.5, depth_m=0.3),
        resolution_m=RES,
        bounds_m=(-1.5, 1.5, -2.3, 2.3, -2.3, 2.3),
    )
    return gate.path, other.path


@pytest.fixture(scope="session")
def gate_map(plot_maps):
    return DistanceMap.load(plot_maps[0])


def exact_signed_distance(points):
    """Exact signed distance to the standard square gate (union of its four bars)."""
    p = np.asarray(points, dtype=float)
    out = np.full(p.shape[:-1], np.inf)
    for centre, size in square_gate_boxes():
        q = np.abs(p - centre) - size / 2
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        inside = np.minimum(q.max(axis=-1), 0.0)
        out = np.minimum(out, outside + inside)
    return out


def nearest(field, point):
    i = int(np.argmin(np.linalg.norm(field.positions - point, axis=1)))
    assert np.allclose(field.positions[i], point, atol=1e-9), "the field should sample the point exactly"
    return i


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    return struct.unpack(">II", data[16:24])


# --------------------------------------------------------------------------- the known configuration


def test_large_radius_in_front_of_bar_is_a_cross(gate_map):
    # d = 0.325 m < R = 0.6 m: h < 0 and the row 2 d g.u >= gamma (R^2 - d^2) asks for
    # 0.65 |u| >= 10 * 0.254 = 2.54 m^2/s, which no |u| = 1 m/s direction gives.
    # (A *large* gamma makes it unreachable: a small gamma would let the escape through.)
    cfg = FilterConfig(gamma_per_s=10.0, radius_m=0.6)
    f = safe_action_field(gate_map, "xy", cfg, at_m=0.0, step_m=RES, velocity_mps=1.0, directions=32)
    i = nearest(f, FRONT_OF_BAR)
    assert f.cross[i] and not f.inside[i]
    assert f.admissible_fraction[i] == 0.0
    assert np.isnan(f.arrow[i]).all()
    # a small gamma lets the best (escape) direction through: no cross any more
    f2 = safe_action_field(gate_map, "xy", FilterConfig(gamma_per_s=0.5, radius_m=0.6), 0.0, RES, 1.0, 32)
    assert not f2.cross[i]
    assert f2.arrow[i][0] < -0.99


def test_small_radius_arrow_points_away_from_bar(gate_map):
    cfg = FilterConfig(gamma_per_s=10.0, radius_m=0.1)
    # |u| = 2 m/s: the row 0.65 g.u >= -10 (0.325^2 - 0.1^2) = -0.956 forbids g.u < -0.735
    f = safe_action_field(gate_map, "xy", cfg, at_m=0.0, step_m=RES, velocity_mps=2.0, directions=32)
    i = nearest(f, FRONT_OF_BAR)
    assert not f.cross[i] and not f.inside[i]
    a = f.arrow[i]
    assert np.isfinite(a).all()
    assert a[0] < -1.99 and abs(a[1]) < 1e-9 and a[2] == 0.0  # straight away from the bar (-x)
    assert np.linalg.norm(a) == pytest.approx(2.0)
    t = 2 * np.pi * np.arange(32) / 32
    into = np.cos(t) > 0.735 * 1.0001  # directions towards the bar (+x) beyond the limit
    assert f.admissible_fraction[i] == pytest.approx(1 - into.mean(), abs=1.01 / 32)
    assert 0.0 < f.admissible_fraction[i] < 1.0
    # behind the bar (x = +0.4) the arrow points the other way, +x
    j = nearest(f, FRONT_OF_BAR * [-1, 1, 1])
    assert f.arrow[j][0] > 1.99


@pytest.mark.parametrize("plane", ["xy", "yz", "xz"])
def test_nothing_drawn_inside_the_obstacle(gate_map, plane):
    cfg = FilterConfig(gamma_per_s=10.0, radius_m=0.1)
    f = safe_action_field(gate_map, plane, cfg, at_m=0.0, step_m=RES, velocity_mps=1.0, directions=16)
    exact = exact_signed_distance(f.positions)
    # every sample is a grid node, where the map's estimate is the exact distance
    assert np.abs(exact).min() > 1e-3, "no node should lie on the surface"
    np.testing.assert_array_equal(f.inside, exact < 0)
    if plane != "yz":  # the yz plane at x = 0 cuts through all four bars
        assert f.inside.any()
    else:
        assert f.inside.sum() > 20
    assert np.isnan(f.arrow[f.inside]).all()
    assert not f.cross[f.inside].any()
    drawn = np.isfinite(f.arrow[:, 0])
    assert drawn.any()
    assert (exact[drawn] > 0).all()


def test_nothing_drawn_inside_off_nodes(gate_map):
    # at a spacing that does not match the grid, the drawn arrows still never start in the obstacle
    cfg = FilterConfig(gamma_per_s=10.0, radius_m=0.1)
    f = safe_action_field(gate_map, "yz", cfg, at_m=0.03, step_m=0.07, velocity_mps=1.0, directions=16)
    exact = exact_signed_distance(f.positions)
    drawn = np.isfinite(f.arrow[:, 0])
    assert (exact[drawn] >= -RES).all()
    assert f.inside[exact < -0.05].all()


@pytest.mark.parametrize("radius", [0.1, 0.3, 0.6])
def test_admissible_equals_row_margin_by_hand(gate_map, radius):
    cfg = FilterConfig(gamma_per_s=10.0, radius_m=radius)
    K, v = 12, 1.5
    f = safe_action_field(gate_map, "xy", cfg, at_m=0.0, step_m=RES, velocity_mps=v, directions=K)
    filt = SafetyFilter(gate_map, FilterConfig(gamma_per_s=10.0, radius_m=radius, alpha_mps=10.0))
    t = 2 * np.pi * np.arange(K) / K
    dirs = v * np.stack([np.cos(t), np.sin(t), np.zeros(K)], axis=1)
    for point in (FRONT_OF_BAR, [-0.7, 0.9, 0.0], [0.0, 0.0, 0.0], [-0.2, 1.3, 0.0], [0.5, -0.6, 0.0]):
        i = nearest(f, np.asarray(point, float))
        s = gate_map.sample(f.positions[i], certified=True)
        assert not s.collision
        A, b = sbc_rows(np.array([[float(s.distance)]]), np.asarray(s.gradient)[None, None], cfg)
        margin = dirs @ A[0, 0] - b[0, 0]  # 2 d g.u - b for each direction
        ok = margin >= 0
        assert f.admissible_fraction[i] == pytest.approx(ok.mean())
        assert f.cross[i] == (not ok.any())
        if ok.any():
            np.testing.assert_allclose(f.arrow[i], dirs[np.argmax(np.where(ok, margin, -np.inf))], atol=1e-12)
        # the filter agrees: an admissible direction passes unmodified, an inadmissible one is changed
        clear = np.abs(margin) > 1e-6
        r = filt.filter(np.repeat(f.positions[i][None], K, 0), dirs, [GatePose.identity()])
        np.testing.assert_array_equal((r.status == FilterStatus.UNMODIFIED)[clear], ok[clear])


@pytest.mark.parametrize("nominal", [(1.0, 0.0, 0.0), (0.0, -2.0, 0.5), (3.0, 3.0, 0.0)])
def test_nominal_arrow_is_the_filter_output(gate_map, nominal):
    cfg = FilterConfig(gamma_per_s=10.0, radius_m=0.3, alpha_mps=3.0)
    f = safe_action_field(
        gate_map, "xy", cfg, at_m=0.0, step_m=RES, velocity_mps=1.0, directions=16, nominal_mps=nominal
    )
    np.testing.assert_allclose(f.nominal[~f.inside], np.broadcast_to(nominal, f.nominal[~f.inside].shape))
    assert np.isnan(f.nominal[f.inside]).all()
    r = SafetyFilter(gate_map, cfg).filter(f.positions, np.tile(nominal, (len(f.positions), 1)), [GatePose.identity()])
    solved = (r.status == FilterStatus.UNMODIFIED) | (r.status == FilterStatus.MODIFIED)
    assert solved.sum() > 0.8 * len(solved)
    np.testing.assert_allclose(f.arrow[solved], r.u[solved], atol=1e-9)
    assert not f.cross[solved].any()
    np.testing.assert_array_equal(f.cross[r.status == FilterStatus.INFEASIBLE], True)
    # collisions of the filter (map collision, or certified contact d = 0) are drawn as nothing or a cross
    coll = r.status == FilterStatus.COLLISION
    assert (f.inside[coll] | f.cross[coll]).all()
    assert np.isnan(f.arrow[coll]).all()
    # and the QP by hand at the known point
    i = nearest(f, FRONT_OF_BAR)
    s = gate_map.sample(f.positions[i][None])
    A, b = sbc_rows(s.distance[:, None], s.gradient[:, None], cfg)
    u, _ = solve_sbc_qp(A, b, np.asarray(nominal, float)[None], cfg.alpha_mps)
    np.testing.assert_allclose(f.arrow[i], u[0], atol=1e-12)
    if nominal[0] > 0:  # straight into the bar: slowed or turned
        assert f.arrow[i][0] < nominal[0] - 1e-3


def test_sphere_sampling_has_out_of_plane_arrows(gate_map):
    cfg = FilterConfig(gamma_per_s=10.0, radius_m=0.1)
    f = safe_action_field(gate_map, "xy", cfg, at_m=0.0, step_m=0.2, velocity_mps=2.0, directions=64, sphere=True)
    drawn = np.isfinite(f.arrow[:, 0])
    assert drawn.sum() > 50
    np.testing.assert_allclose(np.linalg.norm(f.arrow[drawn], axis=1), 2.0)
    assert np.abs(f.arrow[drawn, 2]).max() > 0.5  # not confined to the plane
    # the in-plane mode has none
    g = safe_action_field(gate_map, "xy", cfg, at_m=0.0, step_m=0.2, velocity_mps=2.0, directions=64)
    ok = np.isfinite(g.arrow[:, 0])
    assert np.all(g.arrow[ok, 2] == 0.0)
    # near the top bar (z in [0.75, 1.05]) in the xz plane, the sphere's best direction also escapes along -x
    h = safe_action_field(gate_map, "xz", cfg, at_m=0.0, step_m=RES, velocity_mps=1.0, directions=200, sphere=True)
    i = nearest(h, np.array([-0.4, 0.0, 0.9]))
    assert h.arrow[i][0] < -0.95


def test_field_refuses_bad_arguments(gate_map):
    # the library names the parameter (the CLI shows its flag: --plane, --at-m, ...)
    cfg = FilterConfig()

    def refused(parameter, **kw):
        with pytest.raises(InputError, match=parameter) as info:
            safe_action_field(gate_map, kw.pop("plane", "xy"), cfg, **kw)
        assert info.value.parameter == parameter

    refused("plane", plane="ab")
    refused("at_m", at_m=5.0)
    refused("directions", directions=0)
    for v in (0.0, -1.0, float("nan")):
        refused("velocity_mps", velocity_mps=v)
    refused("step_m", step_m=0.0)


# --------------------------------------------------------------------------- the figure


def test_compare_uses_one_colour_scale(plot_maps, tmp_path, monkeypatch):
    from matplotlib.axes import Axes

    calls = []
    original = Axes.pcolormesh

    def recording(self, *args, **kwargs):
        artist = original(self, *args, **kwargs)
        calls.append((kwargs.get("vmin"), kwargs.get("vmax"), artist, "vmin" in kwargs))
        return artist

    monkeypatch.setattr(Axes, "pcolormesh", recording)
    a, b = plot_maps
    r = plot_field(a, tmp_path / "cmp.png", plane="both", step_m=0.5, compare=b, dpi=40)
    assert r.panels == 4 and (tmp_path / "cmp.png").stat().st_size > 0
    panels = [c for c in calls if c[3]]
    colorbars = [c for c in calls if not c[3]]  # the colour bar draws itself with pcolormesh too
    assert len(panels) == 4 and len(colorbars) <= 1
    da, db = DistanceMap.load(a).distance, DistanceMap.load(b).distance
    assert da.min() != db.min() and da.max() != db.max(), "the two maps should differ in range"
    lo, hi = min(da.min(), db.min()), max(da.max(), db.max())
    for vmin, vmax, artist, _ in panels:
        assert vmin == pytest.approx(lo) and vmax == pytest.approx(hi)
        assert artist.norm.vmin == pytest.approx(lo) and artist.norm.vmax == pytest.approx(hi)
    for *_, artist, _ in colorbars:
        assert artist.norm.vmin == pytest.approx(lo) and artist.norm.vmax == pytest.approx(hi)
    # single map: the scale is that map's own range
    calls.clear()
    plot_field(a, tmp_path / "one.png", plane="xy", step_m=0.5, dpi=40)
    calls = [c for c in calls if c[3]]
    assert len(calls) == 1
    assert calls[0][0] == pytest.approx(da.min()) and calls[0][1] == pytest.approx(da.max())


def test_figure_contents(plot_maps, tmp_path, monkeypatch):
    """Crosses are scattered, arrows quivered, per panel, matching the field."""
    from matplotlib.axes import Axes

    seen = {"quiver": [], "scatter": []}
    for name in seen:
        original = getattr(Axes, name)

        def wrap(self, *args, _orig=original, _name=name, **kwargs):
            seen[_name].append(len(np.atleast_1d(args[0])))
            return _orig(self, *args, **kwargs)

        monkeypatch.setattr(Axes, name, wrap)
    cfg = FilterConfig(gamma_per_s=10.0, radius_m=0.6)
    r = plot_field(plot_maps[0], tmp_path / "f.png", plane="xy", step_m=RES, config=cfg, dpi=40)
    f = safe_action_field(DistanceMap.load(plot_maps[0]), "xy", cfg, 0.0, RES, 1.0, 32)
    assert r.crosses == int(f.cross.sum()) > 0
    assert seen["scatter"] == [int(f.cross.sum())]
    assert seen["quiver"] == [int(np.isfinite(f.arrow[:, 0]).sum())]


@pytest.mark.parametrize(
    "suffix, check",
    [
        (".png", lambda b: b.startswith(PNG_MAGIC)),
        (".pdf", lambda b: b.startswith(b"%PDF-") and b.rstrip().endswith(b"%%EOF")),
        (".svg", lambda b: b.lstrip().startswith(b"<?xml") and b"<svg" in b[:2000] and b.rstrip().endswith(b"</svg>")),
    ],
)
def test_every_format(plot_maps, tmp_path, suffix, check):
    out = tmp_path / f"field{suffix}"
    res = CliRunner().invoke(app, ["plot-field", str(plot_maps[0]), "-o", str(out), "--step-m", "0.5", "--dpi", "40"])
    assert res.exit_code == 0, res.output
    data = out.read_bytes()
    assert len(data) > 1000 and check(data)
    assert list(tmp_path.iterdir()) == [out]  # no temporary left behind
    # upper-case suffix too
    up = tmp_path / f"FIELD{suffix.upper()}"
    plot_field(plot_maps[0], up, plane="xy", step_m=0.5, dpi=40)
    assert check(up.read_bytes())


def test_dpi_changes_png_size(plot_maps, tmp_path):
    sizes = {}
    for dpi in (40, 80):
        out = tmp_path / f"d{dpi}.png"
        plot_field(plot_maps[0], out, plane="xy", step_m=0.5, dpi=dpi)
        sizes[dpi] = png_size(out)
    (w1, h1), (w2, h2) = sizes[40], sizes[80]
    assert w2 == pytest.approx(2 * w1, abs=2) and h2 == pytest.approx(2 * h1, abs=2)


def test_existing_output_needs_force(plot_maps, tmp_path):
    out = tmp_path / "f.png"
    out.write_bytes(b"old")
    res = CliRunner().invoke(app, ["plot-field", str(plot_maps[0]), "-o", str(out), "--step-m", "0.5", "--dpi", "20"])
    assert res.exit_code != 0 and out.read_bytes() == b"old"
    res = CliRunner().invoke(
        app, ["plot-field", str(plot_maps[0]), "-o", str(out), "--step-m", "0.5", "--dpi", "20", "--force"]
    )
    assert res.exit_code == 0, res.output
    assert out.read_bytes().startswith(PNG_MAGIC)


def test_cli_sphere_and_nominal(plot_maps, tmp_path):
    out = tmp_path / "s.png"
    res = CliRunner().invoke(
        app,
        [
            "plot-field",
            str(plot_maps[0]),
            "-o",
            str(out),
            "--plane",
            "xz",
            "--sphere",
            "--directions",
            "50",
            "--nominal",
            "2,0,0",
            "--step-m",
            "0.4",
            "--dpi",
            "30",
            "--compare",
            str(plot_maps[1]),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "2 panels" in " ".join(res.output.split())
    assert out.read_bytes().startswith(PNG_MAGIC)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--plane", "ab"], "--plane"),
        (["--plane", "XY"], "--plane"),
        (["--at-m", "7.5"], "--at-m"),
        (["--at-m", "-3", "--plane", "yz"], "--at-m"),
        (["--directions", "0"], "--directions"),
        (["--directions", "-4"], "--directions"),
        (["--velocity", "0"], "--velocity"),
        (["--velocity", "-1"], "--velocity"),
        (["--dpi", "0"], "--dpi"),
        (["--step-m", "0"], "--step-m"),
        (["--nominal", "1,2"], "--nominal"),
        (["--radius-m", "-1"], "radius"),
    ],
)
def test_cli_refuses_bad_options(plot_maps, tmp_path, args, needle):
    out = tmp_path / "f.png"
    res = CliRunner().invoke(app, ["plot-field", str(plot_maps[0]), "-o", str(out), "--step-m", "0.5", *args])
    assert res.exit_code != 0
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    err = res.stderr.strip()
    assert err.startswith("error:") and needle in err and "internal error" not in err
    assert len(err.splitlines()) == 1, err
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["field.jpg", "field", "field.png.txt"])
def test_cli_refuses_bad_extension(plot_maps, tmp_path, name):
    out = tmp_path / name
    res = CliRunner().invoke(app, ["plot-field", str(plot_maps[0]), "-o", str(out)])
    assert res.exit_code != 0
    err = res.stderr.strip()
    assert err.startswith("error:") and ".png" in err and len(err.splitlines()) == 1
    assert "Traceback" not in res.output
    assert list(tmp_path.iterdir()) == []


def test_cli_missing_map(tmp_path):
    out = tmp_path / "f.png"
    res = CliRunner().invoke(app, ["plot-field", str(tmp_path / "nope.h5"), "-o", str(out)])
    assert res.exit_code != 0
    err = res.stderr.strip()
    assert err.startswith("error:") and len(err.splitlines()) == 1 and "internal error" not in err
    assert not out.exists()


# --------------------------------------------------------------------------- every layout, every format

FORMAT_CHECKS = {
    ".png": lambda b: b.startswith(PNG_MAGIC),
    ".pdf": lambda b: b.startswith(b"%PDF-") and b.rstrip().endswith(b"%%EOF"),
    ".svg": lambda b: b.lstrip().startswith(b"<?xml") and b"<svg" in b[:2000] and b.rstrip().endswith(b"</svg>"),
}


@pytest.fixture
def saved_figures(monkeypatch):
    """The matplotlib figures saved while the test runs (recorded before they are closed)."""
    from matplotlib.figure import Figure

    figures = []
    original = Figure.savefig

    def recording(self, *args, **kwargs):
        figures.append(self)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", recording)
    return figures


def drawn_artists(ax) -> int:
    """What a panel draws: lines, collections (quiver, scatter, contours, meshes), patches, images, texts."""
    return len(ax.lines) + len(ax.collections) + len(ax.patches) + len(ax.images) + len(ax.texts)


def is_colorbar(ax) -> bool:
    return ax.get_label() == "<colorbar>"


@pytest.mark.parametrize("plane", ["xy", "yz", "xz", "both"])
@pytest.mark.parametrize("compare", [False, True])
@pytest.mark.parametrize("nominal", [None, "2,0,0"])
def test_field_every_layout_has_no_blank_panel(plot_maps, tmp_path, saved_figures, plane, compare, nominal):
    args = ["plot-field", str(plot_maps[0]), "-o", str(tmp_path / "f.png"), "--plane", plane, "--step-m", "0.4"]
    args += ["--dpi", "30"] + (["--compare", str(plot_maps[1])] if compare else [])
    args += ["--nominal", nominal] if nominal else []
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    (fig,) = saved_figures
    panels = [ax for ax in fig.axes if not is_colorbar(ax)]
    rows, cols = (2 if plane == "both" else 1), (2 if compare else 1)
    assert len(panels) == rows * cols
    assert f"{rows * cols} panels" in " ".join(res.output.split())
    for ax in panels:
        # the distance image, the gate outline, arrows (and crosses / the d = R contour where they occur)
        assert len(ax.collections) >= 3 and drawn_artists(ax) >= 3, ax.get_title()
        assert ax.get_title() and ax.get_xlabel().endswith("(m)") and ax.get_ylabel().endswith("(m)")
        quivers = [c for c in ax.collections if type(c).__name__ == "Quiver"]
        assert len(quivers) == (2 if nominal else 1)
        assert all(len(q.get_offsets()) > 0 for q in quivers)
        # every quiver and the crosses carry the contrast outline
        assert all(q.get_path_effects() for q in quivers)
    assert len([ax for ax in fig.axes if is_colorbar(ax)]) == 1
    assert fig.legends, "the legend says what arrows and crosses mean"


@pytest.mark.parametrize(
    "nominal, expected", [("2,0,0", "nominal u0=(2, 0, 0) m/s"), ("0,-1.5,0.25", "(0, -1.5, 0.25)")]
)
def test_field_title_names_the_nominal(plot_maps, tmp_path, saved_figures, nominal, expected):
    out = tmp_path / "n.svg"
    args = ["plot-field", str(plot_maps[0]), "-o", str(out), "--plane", "xy", "--step-m", "0.5", "--nominal", nominal]
    res = CliRunner().invoke(app, [*args, "--alpha-mps", "3"])
    assert res.exit_code == 0, res.output
    title = saved_figures[0]._suptitle.get_text()
    assert expected in title and "alpha=3 m/s" in title and "|u|" not in title
    assert FORMAT_CHECKS[".svg"](out.read_bytes())
    # without a nominal, the title names the sampled speed and directions instead
    plot_field(plot_maps[0], tmp_path / "s.png", plane="xy", step_m=0.5, dpi=30, velocity_mps=1.5, directions=8)
    title = saved_figures[1]._suptitle.get_text()
    assert "|u|=1.5 m/s" in title and "8 dirs" in title and "nominal" not in title


@pytest.mark.parametrize("suffix", sorted(FORMAT_CHECKS))
@pytest.mark.parametrize("cmap", ["Greys_r", "viridis", "magma"])
def test_field_vector_and_raster_formats_on_any_colour_map(plot_maps, tmp_path, suffix, cmap):
    out = tmp_path / f"f{suffix}"
    args = ["plot-field", str(plot_maps[0]), "-o", str(out), "--step-m", "0.5", "--dpi", "30", "--cmap", cmap]
    res = CliRunner().invoke(app, [*args, "--compare", str(plot_maps[1]), "--nominal", "1,0,0"])
    assert res.exit_code == 0, res.output
    data = out.read_bytes()
    assert FORMAT_CHECKS[suffix](data)
    if suffix == ".svg":  # arrows stay vectors: one path per arrow, not one bitmap
        assert data.count(b"<path") > 100


def test_field_refuses_unknown_colour_map(plot_maps, tmp_path):
    out = tmp_path / "f.png"
    res = CliRunner().invoke(app, ["plot-field", str(plot_maps[0]), "-o", str(out), "--cmap", "nope"])
    assert res.exit_code != 0 and not out.exists()
    err = res.stderr.strip()
    assert err.startswith("error:") and "--cmap" in err and len(err.splitlines()) == 1


# --------------------------------------------------------------------------- sbc replay --plot


T0 = 1_700_000_000 * 10**9
DT = 50_000_000
GATE_TRUE = np.array([5.0, 0.0, 2.0])
GATE_YAW = math.radians(30.0)
GATE_EST = GATE_TRUE + [0.2, -0.1, 0.05]


def straight_flight(path, n=60, speed=2.0, y=0.3):
    """A straight flight along +x at y through a gate yawed 30 deg; its true pose and a biased estimate."""
    with LogWriter(path, "json", force=True) as w:
        q_true = np.array([0.0, 0.0, math.sin(GATE_YAW / 2), math.cos(GATE_YAW / 2)])
        q_est = np.array([0.0, 0.0, math.sin((GATE_YAW + 0.1) / 2), math.cos((GATE_YAW + 0.1) / 2)])
        w.write_gate_truth(T0, [0], [GATE_TRUE], [q_true])
        for i in range(n):
            t = T0 + i * DT
            w.write_pose(t, GATE_TRUE + [-3.0 + i * DT / 1e9 * speed, y, 0.0], np.array([0.0, 0.0, 0.0, 1.0]))
            w.write_gate_estimate(
                t, 0, GATE_EST, q_est, "world", translation_bound_m=(0.25, 0.25, 0.15), yaw_bound_deg=8.0
            )
            w.write_command(t, np.array([speed, 0.0, 0.0]), "world")
    return path


def hull_set(points):
    return {tuple(np.round(p, 6)) for p in np.asarray(points)}


def test_silhouette_by_hand():
    lo, hi = np.array([-0.075, -1.05, -1.05]), -np.array([-0.075, -1.05, -1.05])
    top = silhouette(lo, hi, [1.0, 2.0, 3.0], [1, 0, 0, 0], (0, 1))
    assert hull_set(top) == {(0.925, 0.95), (1.075, 0.95), (1.075, 3.05), (0.925, 3.05)}
    # yawed 90 deg: the footprint's long side lies along x
    q = quaternion_wxyz_from_yaw(math.pi / 2)
    assert hull_set(silhouette(lo, hi, [0, 0, 0], q, (0, 1))) == {
        (-1.05, -0.075),
        (1.05, -0.075),
        (1.05, 0.075),
        (-1.05, 0.075),
    }
    # seen face-on (y-z), the outer square; rolled 45 deg about x, a diamond of half-diagonal 1.05 sqrt 2
    assert hull_set(silhouette(lo, hi, [0, 0, 0], [1, 0, 0, 0], (1, 2))) == {
        (a, b) for a in (-1.05, 1.05) for b in (-1.05, 1.05)
    }
    roll = [math.cos(math.pi / 8), math.sin(math.pi / 8), 0.0, 0.0]
    r = 1.05 * math.sqrt(2)
    assert hull_set(silhouette(lo, hi, [0, 0, 0], roll, (1, 2))) == hull_set([(r, 0), (0, r), (-r, 0), (0, -r)])
    # yawed 30 deg, from above: the four corners (+-depth/2, +-outer/2) rotated
    c, s = math.cos(GATE_YAW), math.sin(GATE_YAW)
    corners = [(c * x - s * y, s * x + c * y) for x in (-0.075, 0.075) for y in (-1.05, 1.05)]
    got = silhouette(lo, hi, [0, 0, 0], quaternion_wxyz_from_yaw(GATE_YAW), (0, 1))
    assert hull_set(got) == hull_set(corners) and len(got) == 4


def test_gate_shape_of_a_parametric_map(plot_maps):
    shape = gate_shape_from_map(DistanceMap.load(plot_maps[1]))  # the 2.5 / 1.5 / 0.3 gate
    np.testing.assert_allclose(shape.upper_m, [0.15, 1.25, 1.25], atol=1e-6)
    np.testing.assert_allclose(shape.lower_m, [-0.15, -1.25, -1.25], atol=1e-6)
    assert shape.opening_half_m == pytest.approx(0.75) and not shape.inflated


@pytest.fixture(scope="module")
def flight_map(tmp_path_factory):
    return build_map(tmp_path_factory.mktemp("flight-map") / "gate.h5", resolution_m=0.1).path


@pytest.mark.parametrize("suffix", sorted(FORMAT_CHECKS))
def test_replay_plot_gate_outlines_and_formats(tmp_path, flight_map, saved_figures, suffix):
    log = straight_flight(tmp_path / "s.mcap")
    out = tmp_path / f"replay{suffix}"
    res = CliRunner().invoke(app, ["replay", str(log), "--map", str(flight_map), "--plot", str(out), "--closed-loop"])
    assert res.exit_code == 0, res.output
    assert FORMAT_CHECKS[suffix](out.read_bytes())
    (fig,) = saved_figures
    for ax in fig.axes:  # no empty panel
        assert drawn_artists(ax) >= 2, ax.get_title()
    top, side = fig.axes[0], fig.axes[1]
    shape = gate_shape_from_map(DistanceMap.load(flight_map))
    for ax, axes in ((top, (0, 1)), (side, (0, 2))):
        gids = sorted(p.get_gid() for p in ax.patches if p.get_gid())
        # per gate and pose: the outer silhouette and the opening, once each
        assert gids == ["gate 0 estimate opening", "gate 0 estimate outer", "gate 0 true opening", "gate 0 true outer"]
        true_outer = next(p for p in ax.patches if p.get_gid() == "gate 0 true outer")
        expect = silhouette(shape.lower_m, shape.upper_m, GATE_TRUE, quaternion_wxyz_from_yaw(GATE_YAW), axes)
        assert hull_set(true_outer.get_xy()[:-1]) == hull_set(expect)
        est = next(p for p in ax.patches if p.get_gid() == "gate 0 estimate outer")
        np.testing.assert_allclose(est.get_xy()[:-1].mean(axis=0), GATE_EST[list(axes)], atol=1e-9)
        # equal scales, and the straight flight does not squash the panel into a strip
        assert ax.get_aspect() == 1.0
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert (y1 - y0) > 0.3 * (x1 - x0)
        # the flight and the gates are inside the limits
        flight = ax.lines[0].get_xydata()
        assert x0 <= flight[:, 0].min() and flight[:, 0].max() <= x1
        assert x0 <= expect[:, 0].min() and expect[:, 0].max() <= x1 and y0 <= expect[:, 1].min()
    assert top.get_xlabel() == "x (m)" and top.get_ylabel() == "y (m)" and side.get_ylabel() == "z (m)"
    labels = [t.get_text() for t in top.get_legend().get_texts()]
    assert any("true pose" in t for t in labels) and any("estimate" in t for t in labels)


def test_replay_plot_refuses_other_suffixes(tmp_path, flight_map):
    log = straight_flight(tmp_path / "s.mcap", n=5)
    out = tmp_path / "replay.txt"
    res = CliRunner().invoke(app, ["replay", str(log), "--map", str(flight_map), "--plot", str(out)])
    assert res.exit_code != 0 and not out.exists()
    err = res.stderr.strip()
    assert err.startswith("error:") and "replay.txt" in err and "--plot" in err and ".png" in err
    assert len(err.splitlines()) == 1 and "Traceback" not in res.output


def test_gate_shape_from_nodes_without_surface(gate_map):
    class NoSurface:  # a map without a stored surface: the d <= 0 nodes and the distance at the origin
        grid, distance, attrs = gate_map.grid, gate_map.distance, {}
        data = type("D", (), {"vertices": None, "groups": {}})()
        signed_estimate = staticmethod(gate_map.signed_estimate)

    shape = gate_shape_from_map(NoSurface())
    assert isinstance(shape, GateShape)
    np.testing.assert_allclose(shape.upper_m[1:], 1.0, atol=0.06)  # the last inside node: 1.0 (bars to 1.05)
    assert shape.opening_half_m == pytest.approx(0.75, abs=0.01)
