"""sbc's URDF reader against yourdfpy (an independent URDF reader): every collision's placement in the root
link's frame, on generated trees of links whose joint and collision origins turn by ``rpy`` (fixed axes
X-Y-Z: ``R = Rz(yaw) Ry(pitch) Rx(roll)``), with boxes, cylinders, spheres and scaled meshes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

yourdfpy = pytest.importorskip("yourdfpy")

from sbc_cli.geometry.formats import asset_parts  # noqa: E402
from sbc_cli.geometry.primitives import Primitive  # noqa: E402


def _mesh(folder: Path) -> np.ndarray:
    """An off-centre box mesh (8 vertices), written once; its vertices."""
    import trimesh

    m = trimesh.creation.box(extents=(0.3, 0.2, 0.1))
    m.apply_translation((0.5, -0.25, 0.125))
    m.export(folder / "part.stl")
    return np.asarray(trimesh.load(folder / "part.stl").vertices, dtype=np.float64)  # as stored: float32


def _nearest(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance from a point of ``a`` to its nearest point of ``b``."""
    from scipy.spatial import cKDTree

    return float(cKDTree(b).query(a)[0].max())


def _rpy_matrix(r, p, y) -> np.ndarray:
    """R = Rz(y) Ry(p) Rx(r), written out (the URDF spec's fixed-axis roll, pitch, yaw)."""
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def test_rpy_is_fixed_axis_xyz(tmp_path):
    """A box turned by rpy in a joint and a collision origin: sbc, yourdfpy and the formula agree."""
    rpy = (0.3, -0.7, 1.9)
    path = tmp_path / "r.urdf"
    path.write_text(
        '<robot name="r"><link name="a"/><link name="b"><collision>'
        f'<origin xyz="0 0 0" rpy="{rpy[0]} {rpy[1]} {rpy[2]}"/><geometry><box size="1 2 3"/></geometry>'
        '</collision></link><joint name="j" type="fixed"><parent link="a"/><child link="b"/>'
        '<origin xyz="1 2 3" rpy="0 0 0"/></joint></robot>'
    )
    (box,) = asset_parts(path).parts
    np.testing.assert_allclose(box.transform[:3, :3], _rpy_matrix(*rpy), atol=1e-14)
    robot = yourdfpy.URDF.load(str(path), load_meshes=False, build_collision_scene_graph=False)
    t = robot.get_transform("b", "a") @ robot.link_map["b"].collisions[0].origin
    np.testing.assert_allclose(box.transform, t, atol=1e-14)


_NUM = st.floats(-3, 3, allow_nan=False).map(lambda v: round(v, 4))
_SIZE = st.floats(0.05, 1.5, allow_nan=False).map(lambda v: round(v, 4))


def _origin(draw) -> str:
    if draw(st.integers(0, 4)) == 0:
        return ""  # absent: identity
    xyz = " ".join(repr(draw(_NUM)) for _ in range(3))
    rpy = " ".join(repr(draw(_NUM)) for _ in range(3))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


@st.composite
def _robot(draw) -> str:
    n = draw(st.integers(1, 6))
    links, joints = [], []
    for i in range(n):
        collisions = []
        for _ in range(draw(st.integers(0, 2))):
            kind = draw(st.sampled_from(["box", "cylinder", "sphere", "mesh"]))
            if kind == "box":
                g = f'<box size="{draw(_SIZE)} {draw(_SIZE)} {draw(_SIZE)}"/>'
            elif kind == "cylinder":
                g = f'<cylinder radius="{draw(_SIZE)}" length="{draw(_SIZE)}"/>'
            elif kind == "sphere":
                g = f'<sphere radius="{draw(_SIZE)}"/>'
            else:
                scale = f' scale="{draw(_SIZE)} {draw(_SIZE)} {draw(_SIZE)}"' if draw(st.booleans()) else ""
                g = f'<mesh filename="part.stl"{scale}/>'
            collisions.append(f"<collision>{_origin(draw)}<geometry>{g}</geometry></collision>")
        links.append(f'<link name="l{i}">{"".join(collisions)}</link>')
        if i:
            parent = draw(st.integers(0, i - 1))
            kind = draw(st.sampled_from(["fixed", "revolute", "continuous", "prismatic"]))
            extra = (
                '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>' if kind != "fixed" else ""
            )
            joints.append(
                f'<joint name="j{i}" type="{kind}"><parent link="l{parent}"/><child link="l{i}"/>'
                f"{_origin(draw)}{extra}</joint>"
            )
    order = draw(st.permutations(links))  # links in any order: the tree comes from the joints
    return f'<robot name="r">{"".join(order)}{"".join(joints)}</robot>'


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> tuple[Path, np.ndarray]:
    f = tmp_path_factory.mktemp("urdf")
    return f, _mesh(f)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=_robot())
def test_generated_robots_match_yourdfpy(folder, text):
    root, vertices = folder
    path = root / "r.urdf"
    path.write_text(text)
    robot = yourdfpy.URDF.load(str(path), load_meshes=False, build_collision_scene_graph=False)
    expected = []
    for name, link in robot.link_map.items():
        for c in link.collisions:
            t = robot.get_transform(name, robot.base_link) @ (c.origin if c.origin is not None else np.eye(4))
            expected.append((t, c.geometry))
    if not expected:
        return
    parts = asset_parts(path).parts
    assert len(parts) == len(expected)
    for part, (t, g) in zip(parts, expected, strict=True):
        if g.mesh is not None:
            scale = np.ones(3) if g.mesh.scale is None else np.broadcast_to(np.asarray(g.mesh.scale, float), 3)
            want = (vertices * scale) @ t[:3, :3].T + t[:3, 3]
            mine = np.asarray(part.vertices)
            assert max(_nearest(mine, want), _nearest(want, mine)) <= 1e-9
            continue
        assert isinstance(part, Primitive)
        np.testing.assert_allclose(part.transform, t, atol=1e-9)
        if g.box is not None:
            assert part.kind == "box" and part.size_m == pytest.approx(tuple(g.box.size))
        elif g.cylinder is not None:
            assert part.kind == "cylinder" and part.size_m == pytest.approx((g.cylinder.radius, g.cylinder.length))
        else:
            assert part.kind == "sphere" and part.size_m == pytest.approx((g.sphere.radius,))
