"""sbc's Collada triangles against pycollada's bound geometry and against the node transforms composed by
hand from the COLLADA 1.4.1 specification (a node's ``<matrix>``, ``<translate>``, ``<rotate>`` (degrees)
and ``<scale>`` post-multiply in document order; ``<instance_node>`` of ``<library_nodes>`` nests a node).

``<unit meter>`` scales to metres (pycollada reports it and leaves the vertices as written). ``<up_axis>``
is not applied, as Gazebo (gazebo-classic issue 1305: its Collada loader does not parse it) and RViz (which
do not rotate the mesh for it) read the file: a Y_UP gate maps as its vertices are written.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

collada = pytest.importorskip("collada")
# pycollada builds numpy.matrix objects (its own deprecation warning, not sbc's)
pytestmark = pytest.mark.filterwarnings("ignore::PendingDeprecationWarning")

from sbc_cli.geometry.formats import asset_parts  # noqa: E402

# a unit box's triangles: 8 corners, 12 outward triangles
_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
_TRIS = np.array(
    [[0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3], [0, 4, 5], [0, 5, 1]]
    + [[2, 3, 7], [2, 7, 6], [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5]]
)


def _dae(nodes: str, library: str = "", unit: float | None = None, up: str | None = None) -> str:
    asset = ""
    if unit is not None or up is not None:
        asset = "<asset>" + (f'<unit meter="{unit!r}"/>' if unit is not None else "")
        asset += (f"<up_axis>{up}</up_axis>" if up is not None else "") + "</asset>"
    positions = " ".join(repr(float(v)) for v in _CORNERS.reshape(-1))
    p = " ".join(str(int(i)) for i in _TRIS.reshape(-1))
    return f"""<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">{asset}
<library_geometries><geometry id="box"><mesh>
<source id="pos"><float_array id="pos-a" count="24">{positions}</float_array>
<technique_common><accessor source="#pos-a" count="8" stride="3"><param name="X" type="float"/>
<param name="Y" type="float"/><param name="Z" type="float"/></accessor></technique_common></source>
<vertices id="v"><input semantic="POSITION" source="#pos"/></vertices>
<triangles count="12"><input semantic="VERTEX" source="#v" offset="0"/><p>{p}</p></triangles>
</mesh></geometry></library_geometries>{library}
<library_visual_scenes><visual_scene id="s">{nodes}</visual_scene></library_visual_scenes>
<scene><instance_visual_scene url="#s"/></scene></COLLADA>"""


def _canonical(triangles) -> np.ndarray:
    """Triangles (n, 3, 3) as a sorted (n, 9) array: each triangle's corners sorted, then the triangles."""
    t = np.round(np.asarray(triangles, dtype=np.float64), 5)
    t = np.stack([tri[np.lexsort(tri.T[::-1])] for tri in t]).reshape(-1, 9)
    return t[np.lexsort(t.T[::-1])]


def _sbc(path: Path) -> np.ndarray:
    return np.concatenate([np.asarray(p.triangles) for p in asset_parts(path).parts])


def _pycollada(path: Path) -> tuple[np.ndarray, object]:
    doc = collada.Collada(str(path))
    tris = [prim.vertex[prim.vertex_index] for g in doc.scene.objects("geometry") for prim in g.primitives()]
    return np.concatenate(tris), doc


# ----------------------------------------------------------------------------- transforms by the spec


def _rotation(axis, angle_deg) -> np.ndarray:
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    a = math.radians(angle_deg)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    m = np.eye(4)
    m[:3, :3] = np.eye(3) + math.sin(a) * kx + (1 - math.cos(a)) * kx @ kx
    return m


def _matrix_of(element: tuple) -> np.ndarray:
    kind, values = element
    m = np.eye(4)
    if kind == "translate":
        m[:3, 3] = values
    elif kind == "scale":
        m = np.diag([*values, 1.0])
    elif kind == "rotate":
        m = _rotation(values[:3], values[3])
    else:
        m = np.asarray(values, dtype=float).reshape(4, 4)
    return m


def _xml_of(element: tuple) -> str:
    kind, values = element
    return f"<{kind}>{' '.join(repr(float(v)) for v in values)}</{kind}>"


def _chain(elements) -> np.ndarray:
    """M = T1 T2 ... Tn: a node's transform elements post-multiply in document order."""
    m = np.eye(4)
    for e in elements:
        m = m @ _matrix_of(e)
    return m


def _boxes(m: np.ndarray) -> np.ndarray:
    """The unit box's triangles under the 4x4 ``m``."""
    corners = _CORNERS @ m[:3, :3].T + m[:3, 3]
    return corners[_TRIS]


_NUM = st.floats(-2, 2, allow_nan=False).map(lambda v: round(v, 3))
_POS = st.floats(0.3, 2, allow_nan=False).map(lambda v: round(v, 3))
# unit axes, as exporters write them (6 digits)
_AXIS = (
    st.tuples(_NUM, _NUM, _NUM)
    .filter(lambda v: math.hypot(*v) > 0.2)
    .map(lambda v: tuple(round(c / math.hypot(*v), 6) for c in v))
)


@st.composite
def _element(draw) -> tuple:
    kind = draw(st.sampled_from(["translate", "rotate", "scale", "matrix"]))
    if kind == "translate":
        return kind, draw(st.tuples(_NUM, _NUM, _NUM))
    if kind == "scale":
        return kind, draw(st.tuples(_POS, _POS, _POS))
    axis = draw(_AXIS)
    angle = draw(st.floats(-180, 180, allow_nan=False).map(lambda v: round(v, 2)))
    if kind == "rotate":
        return kind, (*axis, angle)
    m = _rotation(axis, angle)
    m[:3, 3] = draw(st.tuples(_NUM, _NUM, _NUM))
    return kind, tuple(m.reshape(-1))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    outer=st.lists(_element(), max_size=3),
    inner=st.lists(_element(), max_size=3),
    direct=st.lists(_element(), max_size=2),
    unit=st.sampled_from([None, 1.0, 0.01, 0.0254, 0.001]),
    up=st.sampled_from([None, "Y_UP", "Z_UP", "X_UP"]),
)
def test_node_chains_units_and_up_axis(tmp_path, outer, inner, direct, unit, up):
    """A node of the library (its own chain) instanced inside a posed node, beside a geometry placed directly."""
    library = (
        '<library_nodes><node id="bar">' + "".join(map(_xml_of, inner)) + '<instance_geometry url="#box"/>'
        "</node></library_nodes>"
    )
    nodes = '<node id="frame">' + "".join(map(_xml_of, outer)) + '<instance_node url="#bar"/></node>'
    nodes += '<node id="plain">' + "".join(map(_xml_of, direct)) + '<instance_geometry url="#box"/></node>'
    path = tmp_path / "g.dae"
    path.write_text(_dae(nodes, library, unit, up))
    m_outer, m_inner, m_direct = (_chain(c) for c in (outer, inner, direct))
    s = 1.0 if unit is None else unit
    by_spec = s * np.concatenate([_boxes(m_outer @ m_inner), _boxes(m_direct)])
    theirs, doc = _pycollada(path)
    assert doc.assetInfo.unitmeter == unit  # None when the file has no <unit>
    assert doc.assetInfo.upaxis == (up or "Y_UP")
    mine = _sbc(path)
    scale = max(1.0, float(np.abs(by_spec).max()))
    np.testing.assert_allclose(_canonical(mine / scale), _canonical(by_spec / scale), atol=2e-5)
    np.testing.assert_allclose(_canonical(mine / scale), _canonical(s * theirs / scale), atol=2e-5)


def test_rotate_axis_within_rounding_is_normalised(tmp_path):
    """An exporter's 6-digit unit axis: a rotation (pycollada alone would scale by its length, by 1e-6)."""
    path = tmp_path / "r.dae"
    path.write_text(_dae('<node><rotate>0.57735 0.57735 0.57735 120</rotate><instance_geometry url="#box"/></node>'))
    want = _boxes(_chain([("rotate", (1.0, 1.0, 1.0, 120.0))]))
    np.testing.assert_allclose(_canonical(_sbc(path)), _canonical(want), atol=2e-6)


@pytest.mark.parametrize("axis", ["0 0 0.5", "0 0 2", "1 1 0", "0 0 0"])
def test_rotate_about_a_non_unit_axis_is_refused(tmp_path, axis):
    """``<rotate>0 0 0.5 30</rotate>``: the spec turns 30 degrees about z (glRotate normalises), Gazebo's loader
    (gz-math SetFromAxisAngle) and pycollada put the raw axis in the matrix and shrink the box: refused."""
    from sbc_cli.errors import MeshError

    path = tmp_path / "r.dae"
    path.write_text(_dae(f'<node><rotate>{axis} 30</rotate><instance_geometry url="#box"/></node>'))
    a = np.array([float(v) for v in axis.split()])
    if np.linalg.norm(a) > 0:
        theirs, _ = _pycollada(path)
        want = _boxes(_chain([("rotate", (*a, 30.0))]))
        assert np.abs(_canonical(theirs) - _canonical(want)).max() > 0.01  # the readings differ
    with pytest.raises(MeshError, match="is not a unit vector") as info:
        asset_parts(path)
    message = str(info.value)
    assert "r.dae" in message and "<rotate>" in message and "\n" not in message


def test_up_axis_is_not_applied(tmp_path):
    """The same vertices under Y_UP, Z_UP and X_UP give the same triangles (Gazebo's and RViz's reading)."""
    out = []
    for up in ("Y_UP", "Z_UP", "X_UP"):
        path = tmp_path / f"{up}.dae"
        path.write_text(_dae('<node><translate>0 0 3</translate><instance_geometry url="#box"/></node>', up=up))
        out.append(_canonical(_sbc(path)))
    np.testing.assert_array_equal(out[0], out[1])
    np.testing.assert_array_equal(out[0], out[2])
    np.testing.assert_allclose(out[0], _canonical(_boxes(_matrix_of(("translate", (0, 0, 3))))), atol=1e-12)
