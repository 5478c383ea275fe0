"""``sbc build-map`` on gate assets as their projects publish them (tests/data, see its README), each map
checked against closed-form distances of the gate's solids as an independent reader places them:

* lsy_drone_racing's MuJoCo gate: the solids as MuJoCo's compiler places them;
* safe-control-gym's URDF gate: the solids as yourdfpy places them;
* aerostack2's Gazebo gate model (``model://`` mesh, Collada node matrix, a posed collision): the boxes
  of its box-equivalent mesh under the node matrix (as pycollada binds it) and the collision pose.

Outside the solids the map is the distance to their union (``min_i d_i``); a part that touches another
is meshed (boxes exactly, curved parts circumscribed within PRIMITIVE_TOLERANCE_M), so the map is never
larger than the closed form and at most that much smaller; inside, it is negative.
"""

from __future__ import annotations

import shutil
import struct
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parent))
import closed_forms as cf  # noqa: E402

from sbc_cli.cli.app import app  # noqa: E402
from sbc_cli.geometry.formats import asset_parts  # noqa: E402
from sbc_cli.geometry.parts import PRIMITIVE_TOLERANCE_M  # noqa: E402
from sbc_cli.geometry.primitives import Primitive  # noqa: E402
from sbc_cli.maps.format import read_map  # noqa: E402

DATA = Path(__file__).resolve().parent / "data"
# pycollada builds numpy.matrix objects (its own deprecation warning, not sbc's)
pytestmark = pytest.mark.filterwarnings("ignore::PendingDeprecationWarning")
#: float32 storage of distances of about 1 m
STORED = 1e-6


def _build(tmp_path: Path, asset: Path, bounds: str, *args) -> tuple[str, object]:
    out = tmp_path / "m.h5"
    r = CliRunner().invoke(
        app,
        ["build-map", str(asset), "-o", str(out), "--resolution-m", "0.04", "--bounds-m", bounds, "--force", *args],
    )
    assert r.exit_code == 0, r.stderr
    return r.stderr, read_map(out)


def _union_sdf(sdfs, points):
    return np.min(np.stack([f(points)[0] for f in sdfs]), axis=0)


def _check_map(data, sdfs, shift=(0.0, 0.0, 0.0), meshed_tol=PRIMITIVE_TOLERANCE_M):
    """The map against the union of the closed-form solids ``sdfs`` (asset frame; ``x_gate = x_asset + shift``)."""
    points = data.grid.points().reshape(-1, 3)
    d_map = data.distance.reshape(-1).astype(np.float64)
    d = _union_sdf(sdfs, points - np.asarray(shift))
    outside, inside = d > 0, d < 0
    assert outside.sum() > 1000
    gap = d_map[outside] - d[outside]
    assert gap.max() <= STORED, f"the map is larger than the distance by {gap.max():.3g} m"
    assert gap.min() >= -(meshed_tol + STORED), f"the map is smaller than the distance by {-gap.min():.3g} m"
    assert not inside.any() or d_map[inside].max() <= STORED


# ----------------------------------------------------------------------------- lsy_drone_racing (MuJoCo)


def _png(path: Path) -> None:
    """A 1x1 grey PNG (stands in for a texture MuJoCo needs to compile the file; sbc never reads it)."""

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(b"\x00\x80\x80\x80"))
        + chunk(b"IEND", b"")
    )


@pytest.fixture
def lsy_gate(tmp_path) -> Path:
    folder = tmp_path / "lsy"
    folder.mkdir()
    shutil.copy(DATA / "lsy_drone_racing" / "gate.xml", folder / "gate.xml")
    for side in ("top", "bottom", "left", "right"):
        _png(folder / f"gate_{side}.png")
    return folder / "gate.xml"


def _mujoco_sdfs(path: Path):
    from mujoco_oracle import colliding, mujoco_solids

    sdfs = []
    for s in colliding(mujoco_solids(path)):
        if s.kind == "box":
            sdfs.append(cf.posed(lambda p, h=s.size: cf.box_sdf(p, (0, 0, 0), 2 * h), s.rot, s.pos))
        elif s.kind == "capsule":
            sdfs.append(cf.posed(lambda p, r=s.size[0], h=s.size[1]: cf.capsule_sdf(p, r, 2 * h), s.rot, s.pos))
        else:
            raise AssertionError(f"unexpected {s.kind}")
    return sdfs


def test_lsy_drone_racing_gate_is_what_mujoco_compiles(lsy_gate):
    pytest.importorskip("mujoco")
    from mujoco_oracle import assert_same_solids

    assert_same_solids(lsy_gate)
    kinds = sorted(p.kind for p in asset_parts(lsy_gate).parts)
    assert kinds.count("box") == 13 and kinds.count("capsule") == 4


def test_lsy_drone_racing_gate_map(tmp_path, lsy_gate):
    pytest.importorskip("mujoco")
    # opening normal +x, origin at the opening's centre: the gate frame as it is (the stand below puts the
    # bounding box's centre 0.5 m down, but the origin is well inside the box: no centring warning)
    stderr, data = _build(tmp_path, lsy_gate, "-0.2013,0.2,-0.5017,0.5,-1.4011,0.5")
    # its 1 mm panels and bars touch face to face, 1e-16 m apart or overlapping after MuJoCo's quarter turns
    # (manifold3d's union keeps walls between them, mesh_notes: "touching parts fused"): one solid, no
    # warning, signed by pseudo-normals
    assert "warning" not in stderr, stderr
    assert data.attrs["sign_method"] == "pseudonormal"
    _check_map(data, _mujoco_sdfs(lsy_gate))


def test_lsy_drone_racing_gate_without_collisions_is_refused(tmp_path, lsy_gate):
    """lsy_drone_racing's gate_nocollision.xml is gate.xml with ``<default><geom contype="0" conaffinity="0"/>``
    (its AIGP environment handles gate passage analytically): nothing in it collides, so there is nothing to map."""
    from sbc_cli.errors import MeshError

    text = lsy_gate.read_text().replace(
        '<compiler angle="degree"/>', '<compiler angle="degree"/><default><geom contype="0" conaffinity="0"/></default>'
    )
    path = lsy_gate.with_name("gate_nocollision.xml")
    path.write_text(text)
    with pytest.raises(MeshError, match="its 17 geoms are visual only") as info:
        asset_parts(path)
    assert "gate_nocollision.xml" in str(info.value) and "\n" not in str(info.value)


# ----------------------------------------------------------------------------- safe-control-gym (URDF)


def _yourdfpy_sdfs(path: Path):
    yourdfpy = pytest.importorskip("yourdfpy")
    robot = yourdfpy.URDF.load(str(path), load_meshes=False, build_collision_scene_graph=False)
    sdfs = []
    for name, link in robot.link_map.items():
        for c in link.collisions:
            t = robot.get_transform(name, robot.base_link) @ (c.origin if c.origin is not None else np.eye(4))
            g = c.geometry
            if g.box is not None:
                sdfs.append(cf.posed(lambda p, s=g.box.size: cf.box_sdf(p, (0, 0, 0), s), t[:3, :3], t[:3, 3]))
            elif g.cylinder is not None:
                c_ = g.cylinder
                sdfs.append(cf.posed(lambda p, r=c_.radius, h=c_.length: cf.cylinder_sdf(p, r, h), t[:3, :3], t[:3, 3]))
            else:
                raise AssertionError("unexpected geometry")
    return sdfs


def test_safe_control_gym_gate_map(tmp_path):
    path = DATA / "safe_control_gym" / "gate.urdf"
    sdfs = _yourdfpy_sdfs(path)
    assert len(sdfs) == 5
    # the opening's normal is the URDF's y (origin at the opening's centre, the support below)
    stderr, data = _build(tmp_path, path, "-0.5013,0.5,-0.4017,0.4,-1.1011,0.4", "--normal-axis", "+y")
    assert "warning" not in stderr, stderr
    # --normal-axis +y turns the asset about z by -90 degrees: x_gate = Rz(-pi/2) x_urdf
    rz = cf.rotation([0, 0, 1], -np.pi / 2)
    _check_map(data, [cf.posed(f, rz, (0, 0, 0)) for f in sdfs])
    assert data.attrs["build_normal_axis"] == "+y"


# ----------------------------------------------------------------------------- aerostack2 (SDFormat + Collada)

# the box-equivalent mesh's bars in the mesh frame (tests/data/README.md), and the file's node matrix
_X, _Y, _Z = (
    (-0.8417274, -0.6317275, 0.6482725, 0.8582725),
    (-0.09692418, 0.1130758, 1.293076, 1.503076),
    (
        4.02071e-4,
        0.00140202,
    ),
)
_BARS = [(0, 3, 0, 1), (0, 3, 2, 3), (0, 1, 1, 2), (2, 3, 1, 2)]
_NODE = np.array([-4.37114e-8, -4.37114e-8, -1, 0, -1, 1.91069e-15, 4.37114e-8, 0, 0, 1, -4.37114e-8, 0, 0, 0, 0, 1])


def _aerostack2_sdfs():
    """The four bars in the model frame: node matrix, then the collision's pose (0 0 1.45)."""
    m = _NODE.reshape(4, 4)
    sdfs = []
    for i0, i1, j0, j1 in _BARS:
        lo, hi = np.array([_X[i0], _Y[j0], _Z[0]]), np.array([_X[i1], _Y[j1], _Z[1]])
        centre = m[:3, :3] @ ((lo + hi) / 2) + m[:3, 3] + [0, 0, 1.45]
        # the matrix is a rotation to 4e-8: the box of its (orthonormalised) rotation
        u, _, vt = np.linalg.svd(m[:3, :3])
        sdfs.append(cf.posed(lambda p, s=hi - lo: cf.box_sdf(p, (0, 0, 0), s), u @ vt, centre))
    return sdfs


def test_aerostack2_collada_is_what_pycollada_binds():
    """sbc's triangles of the .dae (through trimesh) are pycollada's bound triangles (node matrix applied)."""
    collada = pytest.importorskip("collada")
    path = DATA / "aerostack2" / "gate" / "meshes" / "gate.dae"
    mine = np.concatenate([np.asarray(p.triangles) for p in asset_parts(path).parts])
    doc = collada.Collada(str(path))
    theirs = np.concatenate(
        [prim.vertex[prim.vertex_index] for geom in doc.scene.objects("geometry") for prim in geom.primitives()]
    )
    assert doc.assetInfo.upaxis == "Z_UP" and doc.assetInfo.unitmeter == 1.0
    np.testing.assert_allclose(_canonical(mine), _canonical(theirs), atol=1e-6)


def _canonical(triangles) -> np.ndarray:
    """Triangles (n, 3, 3) as a sorted (n, 9) array: each triangle's corners sorted, then the triangles."""
    t = np.round(np.asarray(triangles, dtype=np.float64), 6)
    t = np.stack([tri[np.lexsort(tri.T[::-1])] for tri in t]).reshape(-1, 9)
    return t[np.lexsort(t.T[::-1])]


def test_aerostack2_gazebo_gate_map(tmp_path):
    path = DATA / "aerostack2" / "gate" / "gate.sdf"
    parts = asset_parts(path).parts  # model://gate is the file's own folder (named gate)
    assert len(parts) == 1 and not isinstance(parts[0], Primitive)
    # the model stands on the ground (collision posed 1.45 m up): centred by its bounding box
    stderr, data = _build(tmp_path, path, "-0.3013,0.3,-1.1017,1.1,-1.0011,1.0", "--center", "bbox")
    assert "warning" not in stderr, stderr
    # x_gate = x_model + t, t minus the bounding box's centre
    t = np.asarray(data.attrs["build_asset_transform"])[:3, 3]
    np.testing.assert_allclose(-t, [-0.0009, -0.0083, 2.1531], atol=1e-4)
    _check_map(data, _aerostack2_sdfs(), shift=t, meshed_tol=1e-6)
