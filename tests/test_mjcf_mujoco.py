"""sbc's MJCF reader against MuJoCo's compiler: every colliding geom's world solid (pose, size,
type; a mesh's vertices) as ``MjModel.from_xml_path`` + ``mj_forward`` place it.

Hand-written models for each rule, then hypothesis-generated ones: nested bodies and frames
placed by pos with quat / euler / axisangle / xyaxes / zaxis, ``<compiler angle eulerseq>``,
``<default>`` classes and ``childclass``, every primitive by ``size`` and by ``fromto``, mesh
geoms with ``scale``, ``refpos`` / ``refquat`` and ``meshdir``. Any difference is sbc's bug.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

mujoco = pytest.importorskip("mujoco")

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mujoco_oracle import assert_same_solids, colliding, mujoco_solids  # noqa: E402

from sbc_cli.errors import MeshError  # noqa: E402
from sbc_cli.geometry.formats import asset_parts  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def _box_stl(folder: Path, name: str = "b.stl", centre=(3.0, 1.0, 0.0), extents=(1.0, 2.0, 3.0)) -> Path:
    """A box mesh off its origin (MuJoCo re-centres meshes; sbc must place them where MuJoCo does)."""
    import trimesh

    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    path = folder / name
    m.export(path)
    return path


def _write(folder: Path, text: str, name: str = "m.xml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


# ----------------------------------------------------------------------------- hand-written rules


def test_sample_mjcf_is_what_mujoco_compiles():
    assert_same_solids(REPO / "samples" / "gate_mjcf.xml")
    assert_same_solids(REPO / "samples" / "gate_mjcf.xml", link="gate")  # in the body's own frame


def test_link_is_the_bodys_frame_with_its_subtree(tmp_path):
    path = _write(
        tmp_path,
        '<mujoco><worldbody><geom type="sphere" size="0.1"/>'
        '<body name="a" pos="1 2 3" euler="10 20 30"><geom type="box" size="0.1 0.2 0.3" pos="0.5 0 0"/>'
        '<frame pos="0 1 0" euler="0 90 0"><body name="b" pos="0 0 1" quat="1 1 0 0">'
        '<geom type="capsule" size="0.1 0.4" euler="5 6 7"/></body></frame></body>'
        '<body name="c" pos="5 5 5"><geom type="cylinder" size="0.1 0.2"/></body></worldbody></mujoco>',
    )
    for link in ("a", "b", "c"):
        assert_same_solids(path, link=link)


def test_fromto_frames_are_mujocos(tmp_path):
    """fromto: MuJoCo's frame turns +z to ``from - to``; a box's square cross-section depends on it."""
    path = _write(
        tmp_path,
        "<mujoco><worldbody>"
        '<geom type="box" size="0.1 0.3" fromto="0 0 0 1 2 3"/>'
        '<geom type="box" size="0.1" fromto="0 0 0 -1 0.5 -3"/>'
        '<geom type="ellipsoid" size="0.1 0.2" fromto="0 0 0 1 0 0"/>'
        '<geom type="capsule" size="0.1 0.7" fromto="0 0 0 1 1 0"/>'
        '<geom type="cylinder" size="0.1 0.7" fromto="0 0 0 0 0 -1"/>'
        "</worldbody></mujoco>",
    )
    assert_same_solids(path)


def test_partial_size_keeps_the_class_rest(tmp_path):
    """size="0.5" over a class's size="1 2 3" is (0.5, 2, 3) in MuJoCo: the rest comes from the class."""
    path = _write(
        tmp_path,
        '<mujoco><default><default class="a"><geom type="box" size="1 2 3"/></default></default>'
        '<worldbody><geom class="a" size="0.5"/><geom class="a" size="0.5 0.25" pos="5 0 0"/></worldbody></mujoco>',
    )
    assert_same_solids(path)


def test_orientation_of_the_element_replaces_the_classs(tmp_path):
    path = _write(
        tmp_path,
        "<mujoco><default>"
        '<default class="a"><geom type="box" size="1 2 3" euler="0 0 90"/></default>'
        '<default class="b"><geom type="box" size="1 2 3" quat="0 0 0 1"/></default>'
        '<default class="f"><geom type="capsule" size="0.1" fromto="0 0 0 0 0 1"/></default>'
        "</default><worldbody>"
        '<geom class="a" pos="1 0 0"/><geom class="a" quat="0 1 0 0" pos="2 0 0"/>'
        '<geom class="b" euler="90 0 0" pos="3 0 0"/><geom class="a" zaxis="1 0 0" pos="4 0 0"/>'
        '<geom class="f"/><geom class="a" size="0.5 0.6" fromto="6 0 0 6 0 1"/>'
        "</worldbody></mujoco>",
    )
    assert_same_solids(path)


def test_pos_and_fromto_together_are_refused_as_mujoco_does(tmp_path):
    path = _write(
        tmp_path,
        '<mujoco><default><geom type="capsule" size="0.1" fromto="0 0 0 0 0 1"/></default>'
        '<worldbody><geom pos="5 0 0"/></worldbody></mujoco>',
    )
    with pytest.raises(ValueError, match="both pos and fromto"):
        mujoco_solids(path)
    with pytest.raises(MeshError, match="both pos and fromto") as info:
        asset_parts(path)
    assert "m.xml" in str(info.value) and "<geom>" in str(info.value)


def test_mesh_scale_refpos_refquat_and_meshdir(tmp_path):
    """A mesh's vertices are ``S R(refquat)^T (v - refpos)``, then placed by the geom (MuJoCo's order)."""
    (tmp_path / "assets").mkdir()
    _box_stl(tmp_path / "assets")
    path = _write(
        tmp_path,
        '<mujoco><compiler meshdir="assets" angle="radian" eulerseq="zXy"/><asset>'
        '<mesh name="s" file="b.stl" scale="2 1 0.5"/>'
        '<mesh name="r" file="b.stl" refpos="1 0 0" refquat="0.7071067811865476 0 0 0.7071067811865476"/>'
        '<mesh name="rs" file="b.stl" refpos="0.5 -1 2" refquat="1 2 3 4" scale="2 1 3"/>'
        "</asset><worldbody>"
        '<body pos="1 2 3" euler="0.3 0.2 0.1"><geom type="mesh" mesh="s" pos="1 0 0" euler="0.1 0 0"/></body>'
        '<geom type="mesh" mesh="r" pos="0 0 5"/><geom type="mesh" mesh="rs" pos="0 7 0" axisangle="1 1 1 2"/>'
        "</worldbody></mujoco>",
    )
    assert_same_solids(path)


def test_include_assetdir_strippath_and_inline_meshes(tmp_path):
    """An included body; a mesh file found by strippath in assetdir; inline meshes with faces (scaled) and
    without (MuJoCo's convex hull of the vertices, an interior one dropped)."""
    (tmp_path / "parts").mkdir()
    (tmp_path / "assets").mkdir()
    _box_stl(tmp_path / "assets")
    (tmp_path / "parts" / "body.xml").write_text(
        '<mujoco><body name="g" pos="0 0 1" euler="10 20 30"><geom type="mesh" mesh="b" pos="0.5 0 0"/>'
        '<geom type="mesh" mesh="inline"/><geom type="mesh" mesh="hull" pos="0 3 0"/></body></mujoco>'
    )
    path = _write(
        tmp_path,
        '<mujoco><compiler assetdir="assets" strippath="true"/><asset><mesh file="some/where/b.stl"/>'
        '<mesh name="inline" vertex="0 0 0 1 0 0 0 1 0 0 0 1" face="0 2 1 0 1 3 0 3 2 1 2 3" scale="2 1 1"/>'
        '<mesh name="hull" vertex="0 0 0 1 0 0 0 1 0 0 0 1 1 1 1 0.2 0.2 0.2"/></asset>'
        '<worldbody><include file="parts/body.xml"/></worldbody></mujoco>',
    )
    assert_same_solids(path)


def test_frames_childclass_and_euler_sequences(tmp_path):
    path = _write(
        tmp_path,
        '<mujoco><compiler angle="radian" eulerseq="zXy"/>'
        '<default><default class="k"><geom type="cylinder" size="0.2 0.4 0"/></default></default>'
        '<worldbody><body pos="1 2 3" euler="0.3 0.2 0.1">'
        '<frame pos="0 1 0" axisangle="1 1 0 0.5" childclass="k"><geom pos="0.1 0 0"/>'
        '<body xyaxes="0 1 0 -1 0 0"><geom pos="1 0 0" euler="0.1 0.7 -0.4"/></body></frame></body>'
        "</worldbody></mujoco>",
    )
    assert_same_solids(path)


def test_visual_geoms_are_the_ones_mujoco_never_collides(tmp_path):
    """contype = conaffinity = 0 (the ``class="visual"`` convention of menagerie and lsy_drone_racing) is
    skipped; ``group`` alone does not change collisions, and a geom with either bit set still collides."""
    path = _write(
        tmp_path,
        '<mujoco><default><default class="visual"><geom contype="0" conaffinity="0" group="2"/></default>'
        '<default class="collision"><geom group="3"/></default></default><worldbody>'
        '<geom class="visual" type="box" size="1 1 1"/>'
        '<geom class="collision" type="box" size="0.1 0.2 0.3" pos="3 0 0"/>'
        '<geom type="sphere" size="0.1" pos="5 0 0" contype="0" conaffinity="2"/>'
        '<geom type="sphere" size="0.1" pos="6 0 0" contype="4" conaffinity="0"/>'
        '<geom type="sphere" size="0.1" pos="7 0 0" contype="00" conaffinity="0"/>'
        '<geom type="sphere" size="0.1" pos="8 0 0" group="1"/>'
        "</worldbody></mujoco>",
    )
    solids = mujoco_solids(path)
    assert len(solids) == 6 and len(colliding(solids)) == 4
    assert_same_solids(path)


# ----------------------------------------------------------------------------- generated models

_ANGLE = st.floats(-180, 180, allow_nan=False).map(lambda a: round(a, 3))
_COORD = st.floats(-2, 2, allow_nan=False).map(lambda a: round(a, 4))
_SIZE = st.floats(0.05, 1.0, allow_nan=False).map(lambda a: round(a, 4))
_VEC = st.tuples(_COORD, _COORD, _COORD).filter(lambda v: math.hypot(*v) > 0.1)


def _nums(values) -> str:
    return " ".join(repr(float(v)) for v in values)


@st.composite
def _orientation(draw, degrees: bool) -> str:
    """One orientation attribute (or none), its angles in the compiler's unit."""
    unit = (lambda a: a) if degrees else math.radians
    kind = draw(st.sampled_from(["", "quat", "euler", "axisangle", "xyaxes", "zaxis"]))
    if kind == "quat":
        q = draw(st.tuples(_COORD, _COORD, _COORD, _COORD).filter(lambda v: math.hypot(*v) > 0.1))
        return f'quat="{_nums(q)}"'
    if kind == "euler":
        return f'euler="{_nums(unit(a) for a in draw(st.tuples(_ANGLE, _ANGLE, _ANGLE)))}"'
    if kind == "axisangle":
        return f'axisangle="{_nums(draw(_VEC))} {unit(draw(_ANGLE))!r}"'
    if kind == "xyaxes":
        x = np.array(draw(_VEC))
        y = np.array(draw(_VEC))
        if np.linalg.norm(np.cross(x / np.linalg.norm(x), y / np.linalg.norm(y))) < 0.2:
            return ""
        return f'xyaxes="{_nums(x)} {_nums(y)}"'
    if kind == "zaxis":
        return f'zaxis="{_nums(draw(_VEC))}"'
    return ""


_TYPES = ("box", "sphere", "capsule", "cylinder", "ellipsoid", "mesh")


@st.composite
def _geom(draw, degrees: bool, classes: tuple[str, ...]) -> str:
    attrs = []
    cls = draw(st.sampled_from(("",) + classes))
    if cls:
        attrs.append(f'class="{cls}"')
    # a class gives type and size; the geom may override either (or only a leading part of size)
    kind = draw(st.sampled_from(_TYPES)) if not cls or draw(st.booleans()) else None
    if kind is not None:
        attrs.append(f'type="{kind}"' if kind != "mesh" else 'type="mesh" mesh="' + draw(st.sampled_from("ab")) + '"')
    if not cls or draw(st.booleans()):
        n = 3 if not cls else draw(st.integers(1, 3))
        attrs.append(f'size="{_nums(draw(st.lists(_SIZE, min_size=n, max_size=n)))}"')
    if kind in ("capsule", "cylinder", "box", "ellipsoid") and draw(st.integers(0, 3)) == 0:
        a, b = np.array(draw(_VEC)), np.array(draw(_VEC))
        if np.linalg.norm(a - b) > 0.1:
            attrs.append(f'fromto="{_nums(a)} {_nums(b)}"')
            return "<geom " + " ".join(attrs) + "/>"
    attrs.append(f'pos="{_nums(draw(_VEC))}"')
    orientation = draw(_orientation(degrees))
    if orientation:
        attrs.append(orientation)
    return "<geom " + " ".join(attrs) + "/>"


@st.composite
def _tree(draw, degrees: bool, classes: tuple[str, ...], depth: int) -> str:
    kids = [draw(_geom(degrees, classes)) for _ in range(draw(st.integers(0, 2)))]
    if depth > 0:
        for _ in range(draw(st.integers(0, 2))):
            tag = draw(st.sampled_from(["body", "body", "frame"]))
            attrs = [f'pos="{_nums(draw(_VEC))}"', draw(_orientation(degrees))]
            if classes and draw(st.booleans()):
                attrs.append(f'childclass="{draw(st.sampled_from(classes))}"')
            inner = draw(_tree(degrees, classes, depth - 1))
            kids.append(f"<{tag} {' '.join(a for a in attrs if a)}>{inner}</{tag}>")
    draw(st.randoms()).shuffle(kids)
    return "".join(kids)


@st.composite
def _model(draw) -> str:
    degrees = draw(st.booleans())
    seq = "".join(draw(st.lists(st.sampled_from("xyzXYZ"), min_size=3, max_size=3)))
    compiler = f'<compiler angle="{"degree" if degrees else "radian"}" eulerseq="{seq}" meshdir="assets"/>'
    classes, defaults = [], []
    for name in ("c0", "c1"):
        # no mesh in a class: a geom of another type that inherits mesh= is fitted to it, which sbc refuses
        kind = draw(st.sampled_from(_TYPES[:-1]))
        size = _nums(draw(st.lists(_SIZE, min_size=3, max_size=3)))
        defaults.append(f'<default class="{name}"><geom type="{kind}" size="{size}"/>')
        classes.append(name)
    # c1 nested in c0: it inherits what it does not set
    default = f"<default>{defaults[0]}{defaults[1]}</default></default></default>"
    scale = _nums(draw(st.lists(st.floats(0.2, 2).map(lambda v: round(v, 3)), min_size=3, max_size=3)))
    refquat = draw(st.tuples(_COORD, _COORD, _COORD, _COORD).filter(lambda v: math.hypot(*v) > 0.1))
    asset = (
        f'<asset><mesh name="a" file="b.stl" scale="{scale}"/>'
        f'<mesh name="b" file="b.stl" refpos="{_nums(draw(_VEC))}" refquat="{_nums(refquat)}"/></asset>'
    )
    body = draw(_tree(degrees, tuple(classes), 3))
    return f"<mujoco>{compiler}{default}{asset}<worldbody>{body}</worldbody></mujoco>"


def test_concentric_solids_are_told_apart(tmp_path):
    """Found by the generated test (an oracle fix: solids are paired by their bounding boxes, not centres)."""
    path = _write(
        tmp_path,
        '<mujoco><default><default class="c0"><geom type="ellipsoid" size="1 1 1"/></default></default>'
        '<worldbody><body pos="0.1094 0 0"><geom class="c0" pos="0 1 0"/><geom class="c0" size="0.5" pos="0 1 0"/>'
        "</body></worldbody></mujoco>",
    )
    assert_same_solids(path)


@pytest.fixture(scope="module")
def mesh_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("mjcf")
    (folder / "assets").mkdir()
    _box_stl(folder / "assets")
    return folder


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=_model())
def test_generated_models_match_mujoco(mesh_folder, text):
    path = _write(mesh_folder, text)
    try:
        solids = mujoco_solids(path)
    except ValueError:
        return  # MuJoCo refuses it (e.g. a geom with a zero size left by a class); not a comparison
    if not colliding(solids):
        return
    assert_same_solids(path)
