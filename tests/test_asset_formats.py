"""The asset readers on fixtures written from the published formats, each against closed-form distances:
MuJoCo MJCF (a gate in lsy_drone_racing's style: boxes in a body), SDFormat (a model folder with a
``model://`` mesh, worlds with includes), Collada, and ROS package layouts with asset roots."""

from __future__ import annotations

import math
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
import closed_forms as cf  # noqa: E402

from sbc_cli.errors import InputError, MeshError  # noqa: E402
from sbc_cli.gate import square_gate  # noqa: E402
from sbc_cli.geometry.assets import AssetOptions, AssetWarning, load_asset  # noqa: E402
from sbc_cli.geometry.distance import esdf_on_grid  # noqa: E402
from sbc_cli.geometry.formats import asset_parts  # noqa: E402
from sbc_cli.geometry.grid import Grid  # noqa: E402
from sbc_cli.geometry.mesh import load_mesh  # noqa: E402
from sbc_cli.geometry.parts import AssetRoots, box_mesh  # noqa: E402
from sbc_cli.geometry.primitives import Primitive  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
#: a coarse grid around the standard gate, off the medial axis
GRID = Grid((-0.6137, -1.6021, -1.5311), (0.0873, 0.1091, 0.1029), (15, 30, 31))


def _is_standard_gate(obstacle, tol=1e-5):
    d, _ = esdf_on_grid(obstacle, GRID)
    dr, _ = cf.gate_sdf(GRID.points())
    assert np.abs(d - dr).max() <= tol


def _quiet_load(path, options=None):
    with warnings.catch_warnings():
        warnings.simplefilter("error", AssetWarning)  # a standard gate raises no frame warning
        return load_asset(path, options)


def _translation(t):
    m = np.eye(4)
    m[:3, 3] = t
    return m


def _soup():
    return [box_mesh(s, _translation(c)) for c, s in cf.gate_boxes()]


def _refused(path, match=None, options=None) -> str:
    with pytest.raises(MeshError) as info:
        load_asset(path, options)
    message = str(info.value)
    assert Path(path).name in message, message
    assert "\n" not in message
    if match is not None:
        assert match.lower() in message.lower(), message
    return message


def _f(values) -> str:
    return " ".join(repr(float(v)) for v in values)


# ----------------------------------------------------------------------------- MJCF

#: bars of the gate in the body frame of an lsy-style gate: across x, depth y, up z (half-sizes)
_BARS = [("top", (0, 0, 0.9), (1.05, 0.075, 0.15)), ("bottom", (0, 0, -0.9), (1.05, 0.075, 0.15))]
_BARS += [("left", (0.9, 0, 0), (0.15, 0.075, 1.05)), ("right", (-0.9, 0, 0), (0.15, 0.075, 1.05))]


def _lsy_gate(folder: Path, body_attrs: str = 'quat="0.7071067811865476 0 0 0.7071067811865476"') -> Path:
    """A gate the way lsy_drone_racing describes one: a body of four box geoms plus a visual-only mesh."""
    (folder / "meshes").mkdir(parents=True, exist_ok=True)
    square_gate().to_trimesh().export(folder / "meshes" / "gate_visual.stl")
    bars = "\n".join(f'      <geom class="frame" name="{n}" pos="{_f(p)}" size="{_f(s)}"/>' for n, p, s in _BARS)
    path = folder / "gate.xml"
    path.write_text(f"""<mujoco model="gate">
  <compiler angle="radian" meshdir="meshes"/>
  <default>
    <default class="frame">
      <geom type="box" rgba="0.9 0.4 0.1 1" friction="0.7"/>
    </default>
    <default class="visual">
      <geom type="mesh" contype="0" conaffinity="0" group="2"/>
    </default>
  </default>
  <asset>
    <mesh name="gate_visual" file="gate_visual.stl"/>
  </asset>
  <worldbody>
    <light pos="0 0 3"/>
    <body name="gate" {body_attrs}>
      <geom class="visual" mesh="gate_visual"/>
{bars}
    </body>
  </worldbody>
</mujoco>
""")
    return path


def test_mjcf_lsy_style_gate_is_the_standard_gate(tmp_path):
    path = _lsy_gate(tmp_path)
    obstacle = _quiet_load(path)
    assert obstacle.closed
    assert "1 visual-only geoms skipped" in obstacle.notes
    _is_standard_gate(obstacle)
    _is_standard_gate(load_mesh(path))  # the same file through load_mesh


def test_mjcf_body_picked_by_link_is_in_its_own_frame(tmp_path):
    """--link gate: the body's frame, whose opening normal is +y; --normal-axis +y makes it the standard gate."""
    path = _lsy_gate(tmp_path, body_attrs='pos="4 5 6" euler="0 0 1.2"')
    with pytest.warns(AssetWarning, match="thinnest along y"):
        load_asset(path, AssetOptions(link="gate"))
    obstacle = _quiet_load(path, AssetOptions(link="gate", normal_axis="+y"))
    _is_standard_gate(obstacle)
    assert obstacle.attrs["build_link"] == "gate" and obstacle.attrs["build_normal_axis"] == "+y"
    np.testing.assert_array_equal(obstacle.attrs["build_asset_transform"][:3, :3], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]])
    _refused(path, "no body 'gat'", AssetOptions(link="gat"))


def _mjcf(tmp_path: Path, body: str, compiler: str = "", name: str = "m.xml", extra: str = "") -> Path:
    path = tmp_path / name
    path.write_text(f"<mujoco>{compiler}{extra}<worldbody>{body}</worldbody></mujoco>")
    return path


def _primitives(path, **kw):
    return [p for p in asset_parts(path, **kw).parts if isinstance(p, Primitive)]


def test_mjcf_primitive_sizes_follow_mujoco(tmp_path):
    """box and capsule/cylinder sizes are half-sizes and half-lengths; fromto gives the axis and length."""
    path = _mjcf(
        tmp_path,
        '<body pos="1 2 3">'
        '<geom type="box" size="0.1 0.2 0.3"/>'
        '<geom type="cylinder" size="0.05 0.4" pos="0 0 1"/>'
        '<geom type="capsule" size="0.05" fromto="0 0 0 0 3 4"/>'
        '<geom size="0.25"/>'  # type defaults to sphere
        '<geom type="box" size="0.1" fromto="0 0 0 2 0 0"/>'
        "</body>",
    )
    box, cyl, cap, sphere, rod = _primitives(path)
    assert box.kind == "box" and box.size_m == (0.2, 0.4, 0.6)
    np.testing.assert_allclose(box.transform[:3, 3], [1, 2, 3])
    assert cyl.kind == "cylinder" and cyl.size_m == (0.05, 0.8)
    assert cap.kind == "capsule" and cap.size_m == pytest.approx((0.05, 5.0))
    np.testing.assert_allclose(cap.transform[:3, 3], [1, 3.5, 5])
    # MuJoCo's fromto frame turns +z to from - to (tests/test_mjcf_mujoco.py checks it against MuJoCo)
    np.testing.assert_allclose(cap.transform[:3, 2], [0, -0.6, -0.8], atol=1e-15)
    assert sphere.kind == "sphere" and sphere.size_m == (0.25,)
    assert rod.size_m == pytest.approx((0.2, 0.2, 2.0))
    np.testing.assert_allclose(rod.transform[:3, 2], [-1, 0, 0], atol=1e-15)


def _rotation_of(tmp_path, attrs: str, compiler: str = "") -> np.ndarray:
    path = _mjcf(tmp_path, f'<geom type="box" size="1 2 3" {attrs}/>', compiler)
    return _primitives(path)[0].transform[:3, :3]


def _R(axis: str, angle: float) -> np.ndarray:
    return cf.rotation(np.eye(3)["xyz".index(axis)], angle)


@pytest.mark.parametrize(
    ("seq", "expected"),
    [
        ("xyz", lambda a, b, c: _R("x", a) @ _R("y", b) @ _R("z", c)),  # moving axes
        ("XYZ", lambda a, b, c: _R("z", c) @ _R("y", b) @ _R("x", a)),  # fixed axes
        ("zyx", lambda a, b, c: _R("z", a) @ _R("y", b) @ _R("x", c)),
        ("ZYX", lambda a, b, c: _R("x", c) @ _R("y", b) @ _R("z", a)),
        ("xYz", lambda a, b, c: _R("y", b) @ _R("x", a) @ _R("z", c)),
    ],
)
def test_mjcf_euler_sequences(tmp_path, seq, expected):
    a, b, c = 20.0, -35.0, 50.0
    R = _rotation_of(tmp_path, f'euler="{a} {b} {c}"', f'<compiler eulerseq="{seq}"/>')
    np.testing.assert_allclose(R, expected(*np.radians([a, b, c])), atol=1e-12)


@pytest.mark.parametrize(
    ("attrs", "compiler", "expected"),
    [
        ('quat="0 1 0 0"', "", _R("x", np.pi)),
        ('quat="2 0 0 2"', "", _R("z", np.pi / 2)),  # normalised
        ('axisangle="1 1 0 30"', "", cf.rotation([1, 1, 0], np.radians(30))),
        ('axisangle="0 0 2 0.5"', '<compiler angle="radian"/>', _R("z", 0.5)),
        ('euler="0 0 0.5"', '<compiler angle="radian"/>', _R("z", 0.5)),
        ('xyaxes="0 1 0 -1 0 0"', "", _R("z", np.pi / 2)),
        ('xyaxes="2 0 0 1 1 0"', "", np.eye(3)),  # y made orthogonal to x
        ('zaxis="1 0 0"', "", _R("y", np.pi / 2)),
        ('zaxis="0 0 -1"', "", _R("x", np.pi)),
    ],
)
def test_mjcf_orientations(tmp_path, attrs, compiler, expected):
    np.testing.assert_allclose(_rotation_of(tmp_path, attrs, compiler), expected, atol=1e-12)


def test_mjcf_frames_nest_bodies_and_frames(tmp_path):
    """body, frame and geom transforms compose: x = T_body T_frame T_geom y."""
    path = _mjcf(
        tmp_path,
        '<body pos="1 0 0" euler="0 0 90"><frame pos="0 1 0" euler="90 0 0">'
        '<body pos="0 0 1"><geom type="sphere" size="0.1" pos="0.5 0 0"/></body></frame></body>',
    )
    (sphere,) = _primitives(path)
    t = lambda R, p: np.block([[R, np.c_[p]], [np.zeros((1, 3)), np.ones((1, 1))]])  # noqa: E731
    expected = t(_R("z", np.pi / 2), [1, 0, 0]) @ t(_R("x", np.pi / 2), [0, 1, 0]) @ t(np.eye(3), [0, 0, 1])
    expected = expected @ t(np.eye(3), [0.5, 0, 0])
    np.testing.assert_allclose(sphere.transform, expected, atol=1e-12)


def test_mjcf_defaults_inherit_and_childclass_applies(tmp_path):
    path = _mjcf(
        tmp_path,
        '<body childclass="big"><geom/><geom class="main"/><body><geom/></body></body><geom/>',
        extra='<default><geom type="box" size="1 1 1"/><default class="big"><geom size="2 2 2"/></default></default>',
    )
    assert [p.size_m for p in _primitives(path)] == [(4.0,) * 3, (2.0,) * 3, (4.0,) * 3, (2.0,) * 3]


def test_mjcf_include_meshdir_and_mesh_scale(tmp_path):
    """An included body and an <asset><mesh file scale> of a gate exported in millimetres."""
    (tmp_path / "assets" / "mm").mkdir(parents=True)
    trimesh.util.concatenate(_soup()).apply_scale(1000.0).export(tmp_path / "assets" / "mm" / "gate.stl")
    (tmp_path / "parts").mkdir()
    (tmp_path / "parts" / "gate_body.xml").write_text(
        '<mujoco><body name="gate"><geom type="mesh" mesh="gate"/></body></mujoco>'
    )
    (tmp_path / "parts" / "assets.xml").write_text(
        '<mujoco><asset><mesh file="mm/gate.stl" scale="0.001 0.001 0.001"/></asset></mujoco>'
    )
    path = tmp_path / "scene.xml"
    path.write_text(
        '<mujoco><compiler meshdir="assets"/><include file="parts/assets.xml"/>'
        '<worldbody><include file="parts/gate_body.xml"/></worldbody></mujoco>'
    )
    _is_standard_gate(_quiet_load(path))


def test_mjcf_inline_mesh_and_strippath(tmp_path):
    box = box_mesh([1.0, 2.0, 3.0])
    verts, faces = _f(box.vertices.reshape(-1)), " ".join(str(int(i)) for i in box.faces.reshape(-1))
    (tmp_path / "deep").mkdir()
    box.export(tmp_path / "deep" / "b.stl")
    path = _mjcf(
        tmp_path,
        '<geom type="mesh" mesh="inline"/><geom type="mesh" mesh="b" pos="5 0 0"/>',
        '<compiler strippath="true" meshdir="deep"/>',
        extra=f'<asset><mesh name="inline" vertex="{verts}" face="{faces}"/><mesh file="some/where/b.stl"/></asset>',
    )
    parts = asset_parts(path).parts
    assert len(parts) == 2
    np.testing.assert_allclose(parts[1].bounds, [[4.5, -1, -1.5], [5.5, 1, 1.5]])
    np.testing.assert_allclose(parts[0].bounds, [[-0.5, -1, -1.5], [0.5, 1, 1.5]])


def test_mjcf_deep_nesting_is_walked_without_recursion(tmp_path):
    """200 nested bodies each 1 cm up: the innermost sphere is 2 m up (no RecursionError)."""
    n = 200
    body = '<body pos="0 0 0.01">' * n + '<geom type="sphere" size="0.1"/>' + "</body>" * n
    (sphere,) = _primitives(_mjcf(tmp_path, body))
    np.testing.assert_allclose(sphere.transform[:3, 3], [0, 0, 2.0], atol=1e-12)


def test_mjcf_too_deep_nesting_is_refused(tmp_path):
    n = 5000
    path = _mjcf(tmp_path, "<body>" * n + '<geom size="1"/>' + "</body>" * n)
    _refused(path, "deeper than")


@pytest.mark.parametrize(
    ("body", "extra", "match"),
    [
        ('<geom name="top" type="box" size="1 1"/>', "", "<geom name='top'> (line 1): box size_z"),
        ('<geom type="plane" size="10 10 1"/>', "", "plane"),
        ('<geom type="hfield"/>', "", "not supported"),
        ('<geom class="nope" size="1"/>', "", "unknown default class 'nope'"),
        ('<geom type="mesh" mesh="nope"/>', "", "not defined"),
        ('<geom size="1" quat="1 0 0 0" euler="0 0 0"/>', "", "more than one orientation"),
        ('<geom size="1" quat="0 0 0 0"/>', "", "zero length"),
        ('<geom size="1" pos="nan 0 0"/>', "", "finite"),
        ('<geom type="sphere" size="1" fromto="0 0 0 1 0 0"/>', "", "fromto"),
        ('<geom size="1" contype="0" conaffinity="0"/>', "", "visual only"),
        ('<geom type="box" size="1 1 1" mesh="m"/>', '<asset><mesh name="m" file="m.stl"/></asset>', "fitted"),
        ("<replicate count='3'><geom size='1'/></replicate>", "", "replicate"),
        ('<geom size="1"/>', '<compiler coordinate="global"/>', "global"),
        ('<geom size="1"/>', '<compiler eulerseq="xyq"/>', "eulerseq"),
        ('<geom size="1"/>', '<include file="missing.xml"/>', "not found"),
    ],
)
def test_mjcf_refusals_name_the_element(tmp_path, body, extra, match):
    _refused(_mjcf(tmp_path, body, extra=extra), match)


def test_mjcf_self_include_is_refused(tmp_path):
    path = tmp_path / "loop.xml"
    path.write_text('<mujoco><include file="loop.xml"/><worldbody><geom size="1"/></worldbody></mujoco>')
    _refused(path, "includes nest deeper than 8 files")


def test_xml_root_decides_the_format(tmp_path):
    p = tmp_path / "robot.xml"
    p.write_text(
        '<robot name="r"><link name="b"><collision><geometry><box size="1 1 1"/></geometry></collision></link></robot>'
    )
    assert asset_parts(p).format == "urdf"
    p.write_text("<scene/>")
    _refused(p, "expected <mujoco> (MJCF), <robot> (URDF) or <sdf>")


# ----------------------------------------------------------------------------- SDFormat


def _model_folder(root: Path, name: str = "gate_model", collision: str | None = None) -> Path:
    """A Gazebo model folder: model.config, model.sdf and a mesh of the gate standing on z = 0."""
    folder = root / name
    (folder / "meshes").mkdir(parents=True)
    trimesh.util.concatenate(_soup()).apply_translation([0, 0, 1.05]).export(folder / "meshes" / "gate.stl")
    (folder / "model.config").write_text(
        f'<?xml version="1.0"?><model><name>{name}</name><version>1.0</version>'
        '<sdf version="1.5">old.sdf</sdf><sdf version="1.9">model.sdf</sdf></model>'
    )
    collision = collision or (
        f"<collision name='frame'><pose>0 0 -1.05 0 0 0</pose><geometry><mesh>"
        f"<uri>model://{name}/meshes/gate.stl</uri><scale>1 1 1</scale></mesh></geometry></collision>"
    )
    (folder / "model.sdf").write_text(
        f"""<?xml version="1.0"?>
<sdf version="1.9">
  <model name="{name}">
    <static>true</static>
    <pose>10 20 0 0 0 1</pose>
    <link name="frame">
      {collision}
      <visual name="look"><geometry><box><size>9 9 9</size></box></geometry></visual>
    </link>
  </model>
</sdf>
"""
    )
    return folder


def test_sdformat_model_with_model_uri_mesh(tmp_path):
    """model://gate_model resolves to the model's own folder; the model's world pose is not applied."""
    folder = _model_folder(tmp_path / "models")
    obstacle = _quiet_load(folder / "model.sdf")
    _is_standard_gate(obstacle)
    assert obstacle.attrs["build_format"] == "sdformat"


def test_sdformat_world_includes_need_the_model_path(tmp_path):
    models = tmp_path / "models"
    _model_folder(models)
    world = tmp_path / "track.world"
    world.write_text(
        """<?xml version="1.0"?><sdf version="1.7"><world name="track">
  <model name="ground_plane"><static>1</static><link name="link"><collision name="c"><geometry>
    <plane><normal>0 0 1</normal><size>100 100</size></plane></geometry></collision></link></model>
  <include><uri>model://gate_model</uri><name>gate_1</name><pose>3 0 0 0 0 1.57</pose></include>
  <include><uri>model://gate_model</uri><name>gate_2</name></include>
</world></sdf>"""
    )
    _refused(world, "needs package_path to resolve model://gate_model")
    options = dict(package_paths=(models,))
    _refused(world, "3 models ('ground_plane', 'gate_1', 'gate_2'): pick one", AssetOptions(**options))
    _is_standard_gate(_quiet_load(world, AssetOptions(model="gate_2", **options)))
    _refused(world, "<plane> geometry is not supported", AssetOptions(model="ground_plane", **options))
    _refused(world, "no model 'gate_3'", AssetOptions(model="gate_3", **options))
    link = _quiet_load(world, AssetOptions(model="gate_1", link="frame", **options))
    _is_standard_gate(link)


def _sdf(tmp_path: Path, model_body: str, version: str = "1.9") -> Path:
    path = tmp_path / "m.sdf"
    path.write_text(f'<?xml version="1.0"?><sdf version="{version}"><model name="m">{model_body}</model></sdf>')
    return path


def _box_collision(name: str, size, pose: str = "", relative_to: str | None = None, pose_attrs: str = "") -> str:
    rel = f' relative_to="{relative_to}"' if relative_to else ""
    return (
        f"<collision name='{name}'><pose{rel}{pose_attrs}>{pose}</pose>"
        f"<geometry><box><size>{_f(size)}</size></box></geometry></collision>"
    )


def test_sdformat_poses_frames_and_nested_models(tmp_path):
    """The four bars placed through a <frame>, relative_to a link, degrees, quat_xyzw and a nested model."""
    (top_c, top_s), (bottom_c, bottom_s), (right_c, right_s), (left_c, left_s) = cf.gate_boxes()
    q = [math.sin(math.pi / 4), 0, 0, math.cos(math.pi / 4)]  # xyzw: a quarter turn about x
    quat = ' rotation_format="quat_xyzw"'
    body = f"""
    <frame name="up" attached_to="base"><pose>0 0 {top_c[2]} 0 0 0</pose></frame>
    <link name="base">
      <pose>0 0 0 0 0 0</pose>
      {_box_collision("top", top_s, relative_to="up")}
      {_box_collision("bottom", bottom_s, f"0 0 {bottom_c[2]} 0 0 180", pose_attrs=' degrees="true"')}
    </link>
    <link name="side"><pose relative_to="base">0 {right_c[1]} 0 0 0 0</pose>
      {_box_collision("right", (right_s[0], right_s[2], right_s[1]), "0 0 0 " + _f(q), pose_attrs=quat)}
    </link>
    <model name="inner"><pose>0 {left_c[1]} 0 0 0 0</pose>
      <link name="bar">{_box_collision("left", left_s)}</link>
    </model>
    """
    _is_standard_gate(_quiet_load(_sdf(tmp_path, body)))


def test_sdformat_primitives_are_exact(tmp_path):
    body = """<link name="l"><pose>1 0 0 0 0 0</pose>
      <collision name="c"><geometry><cylinder><radius>0.2</radius><length>1.5</length></cylinder></geometry></collision>
      <collision name="s"><pose>0 0 3 0 0 0</pose><geometry><sphere><radius>0.3</radius></sphere></geometry></collision>
      <collision name="k"><pose>0 3 0 0 0 0</pose><geometry><capsule><radius>0.1</radius><length>0.4</length></capsule>
      </geometry></collision></link>"""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AssetWarning)  # three primitives apart are not a gate
        obstacle = load_asset(_sdf(tmp_path, body))
    assert sorted(p.kind for p in obstacle.exact) == ["capsule", "cylinder", "sphere"]
    x = np.random.default_rng(0).uniform(-1, 4, (500, 3))
    d = np.min([p.signed_distance(x)[0] for p in obstacle.exact], axis=0)
    dr = np.minimum.reduce(
        [
            cf.cylinder_sdf(x - [1, 0, 0], 0.2, 1.5)[0],
            cf.sphere_sdf(x, 0.3, (1, 0, 3))[0],
            cf.capsule_sdf(x - [1, 3, 0], 0.1, 0.4)[0],
        ]
    )
    np.testing.assert_allclose(d, dr, atol=1e-12)


@pytest.mark.parametrize(
    ("body", "match"),
    [
        (
            "<link name='l'><collision name='c'><geometry><box><size>1 1</size></box></geometry></collision></link>",
            "size",
        ),
        (
            "<link name='l'><collision name='c'><pose relative_to='nope'/><geometry><sphere><radius>1</radius></sphere>"
            "</geometry></collision></link>",
            "'nope' is not defined",
        ),
        (
            "<frame name='a' attached_to='b'/><frame name='b' attached_to='a'/><link name='l'><pose relative_to='a'/>"
            "<collision name='c'><geometry><sphere><radius>1</radius></sphere></geometry></collision></link>",
            "cycle",
        ),
        (
            "<link name='l'><visual name='v'><geometry><sphere><radius>1</radius></sphere></geometry></visual></link>",
            "only 1 visuals",
        ),
        (
            "<link name='l'><collision name='c'><geometry><mesh><uri>https://fuel.gazebosim.org/x.dae</uri></mesh>"
            "</geometry></collision></link>",
            "URLs are not loaded",
        ),
        ("<link name='l'><collision name='c'><geometry><heightmap/></geometry></collision></link>", "heightmap"),
    ],
)
def test_sdformat_refusals(tmp_path, body, match):
    _refused(_sdf(tmp_path, body), match)


def test_sdformat_self_include_is_refused(tmp_path):
    folder = tmp_path / "loop"
    folder.mkdir()
    (folder / "model.sdf").write_text(
        '<sdf version="1.6"><model name="loop"><include><uri>model://loop</uri></include></model></sdf>'
    )
    _refused(folder / "model.sdf", "includes nest deeper")


# ----------------------------------------------------------------------------- Collada


def _dae(meshes) -> bytes:
    pytest.importorskip("collada")
    return trimesh.exchange.dae.export_collada(meshes)


def test_collada_box_gate(tmp_path):
    """A box gate exported by trimesh's Collada writer (pycollada) reads back as the gate."""
    path = tmp_path / "gate.dae"
    path.write_bytes(_dae(_soup()))
    obstacle = _quiet_load(path)
    assert obstacle.attrs["build_format"] == "collada"
    _is_standard_gate(obstacle)
    _is_standard_gate(load_mesh(path))


def test_collada_unit_scales_to_metres(tmp_path):
    """<unit meter="0.001">: a gate drawn in millimetres is read in metres, as Gazebo and RViz read it."""
    text = _dae([m.copy().apply_scale(1000.0) for m in _soup()]).decode()
    text = text.replace("<asset>", '<asset><unit meter="0.001" name="millimeter"/>', 1)
    path = tmp_path / "gate_mm.dae"
    path.write_text(text)
    _is_standard_gate(_quiet_load(path))


def test_urdf_collada_mesh_with_scale(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "half.dae").write_bytes(_dae([m.copy().apply_scale(0.5) for m in _soup()]))
    path = tmp_path / "gate.urdf"
    path.write_text(
        '<robot name="g"><link name="b"><collision><geometry>'
        '<mesh filename="meshes/half.dae" scale="2 2 2"/></geometry></collision></link></robot>'
    )
    _is_standard_gate(_quiet_load(path))


def _nodes_dae(body: str) -> str:
    return (
        '<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1"><asset/>'
        f"{body}<scene><instance_visual_scene url='#s'/></scene></COLLADA>"
    )


def test_collada_instance_bomb_is_refused(tmp_path):
    pytest.importorskip("collada")
    nodes = ["<node id='n0'><instance_geometry url='#g'/></node>"]
    nodes += [
        f"<node id='n{i}'><instance_node url='#n{i - 1}'/><instance_node url='#n{i - 1}'/></node>" for i in range(1, 40)
    ]
    path = tmp_path / "bomb.dae"
    path.write_text(
        _nodes_dae(
            f"<library_nodes>{''.join(nodes)}</library_nodes><library_visual_scenes><visual_scene id='s'>"
            "<node><instance_node url='#n39'/></node></visual_scene></library_visual_scenes>"
        )
    )
    _refused(path, "expands to more than 100,000 meshes")


def test_collada_node_cycle_is_refused(tmp_path):
    pytest.importorskip("collada")
    path = tmp_path / "cycle.dae"
    path.write_text(
        _nodes_dae(
            "<library_nodes><node id='a'><instance_node url='#b'/></node><node id='b'><node>"
            "<instance_node url='#a'/></node></node></library_nodes>"
        )
    )
    _refused(path, "cycle")


@pytest.mark.parametrize(
    "text",
    [
        '<?xml version="1.0"?><!DOCTYPE C [<!ENTITY a "aaaa">]><COLLADA>&a;</COLLADA>',
        "<COLLADA><asset><unit meter='-1'/></asset></COLLADA>",
        "<notcollada/>",
        "<COLLADA/>",
    ],
)
def test_collada_refusals(tmp_path, text):
    pytest.importorskip("collada")
    path = tmp_path / "bad.dae"
    path.write_text(text)
    _refused(path)


# ----------------------------------------------------------------------------- package layouts and roots


def _package(tmp_path: Path, ref: str) -> tuple[Path, Path]:
    """ws/gate_pkg/{urdf/gate.urdf, meshes/gate.stl}: the standard ROS package layout."""
    pkg = tmp_path / "ws" / "gate_pkg"
    (pkg / "meshes").mkdir(parents=True)
    (pkg / "urdf").mkdir()
    trimesh.util.concatenate(_soup()).export(pkg / "meshes" / "gate.stl")
    urdf = pkg / "urdf" / "gate.urdf"
    urdf.write_text(
        f'<robot name="g"><link name="b"><collision><geometry><mesh filename="{ref}"/>'
        "</geometry></collision></link></robot>"
    )
    return urdf, pkg


def test_package_layout_parent_folder_needs_an_asset_root(tmp_path):
    urdf, pkg = _package(tmp_path, "../meshes/gate.stl")
    message = _refused(urdf, "leaves")
    assert "asset_roots" in message
    _is_standard_gate(_quiet_load(urdf, AssetOptions(asset_roots=(pkg,))))
    _is_standard_gate(_quiet_load(urdf, AssetOptions(package_paths=(pkg.parent,))))  # a package path is a root


def test_package_and_file_uris_inside_a_root(tmp_path):
    urdf, pkg = _package(tmp_path, "package://gate_pkg/meshes/gate.stl")
    (tmp_path / "nothing_here").mkdir()
    _is_standard_gate(_quiet_load(urdf, AssetOptions(package_paths=(tmp_path / "nothing_here", pkg.parent))))
    urdf.write_text(
        urdf.read_text().replace("package://gate_pkg/meshes/gate.stl", (pkg / "meshes" / "gate.stl").as_uri())
    )
    _is_standard_gate(_quiet_load(urdf, AssetOptions(asset_roots=(pkg,))))
    _refused(urdf, "leaves")


def test_several_package_paths_and_a_missing_package(tmp_path):
    urdf, pkg = _package(tmp_path, "package://other_pkg/meshes/gate.stl")
    other = tmp_path / "ws2"
    other.mkdir()
    _refused(urdf, "no package 'other_pkg' in package_path", AssetOptions(package_paths=(pkg.parent, other)))


def test_symlink_escaping_the_root_is_refused(tmp_path):
    urdf, pkg = _package(tmp_path, "../meshes/link.stl")
    outside = tmp_path / "outside.stl"
    trimesh.util.concatenate(_soup()).export(outside)
    (pkg / "meshes" / "link.stl").symlink_to(outside)
    _refused(urdf, "leaves", AssetOptions(asset_roots=(pkg,)))
    # a symlink that stays inside the root is followed
    (pkg / "meshes" / "link.stl").unlink()
    (pkg / "meshes" / "link.stl").symlink_to(pkg / "meshes" / "gate.stl")
    _is_standard_gate(_quiet_load(urdf, AssetOptions(asset_roots=(pkg,))))


def test_symlinked_root_folder_is_resolved(tmp_path):
    """A root given through a symlink is its target: files inside the target are inside the root."""
    urdf, pkg = _package(tmp_path, "../meshes/gate.stl")
    alias = tmp_path / "alias"
    alias.symlink_to(pkg)
    _is_standard_gate(_quiet_load(urdf, AssetOptions(asset_roots=(alias,))))


@pytest.mark.parametrize(
    "ref", ["http://example.com/g.stl", "ftp://example.com/g.stl", "file://otherhost/g.stl", "data:xyz"]
)
def test_urls_stay_refused(tmp_path, ref):
    urdf, pkg = _package(tmp_path, ref)
    _refused(urdf, "URLs are not loaded", AssetOptions(asset_roots=(pkg,)))


def test_roots_resolve_package_names_only_as_names():
    roots = AssetRoots.for_file(Path("/tmp/x.urdf"), package_paths=(Path("/tmp"),))
    for ref in ("package://../etc/passwd", "package:///etc/passwd", "model://./x"):
        with pytest.raises(MeshError, match="is not a"):
            roots.resolve(ref, Path("/tmp"), Path("/tmp/x.urdf"))


def test_asset_roots_must_be_folders(tmp_path):
    with pytest.raises(InputError, match="not a folder"):
        AssetOptions(asset_roots=(tmp_path / "missing",))
    with pytest.raises(InputError, match="package_path"):
        AssetOptions(package_paths=(tmp_path / "missing",))


# ----------------------------------------------------------------------------- URDF trees and limits


def _chain(n: int) -> str:
    links = "".join(
        f'<link name="l{i}"><collision><geometry><sphere radius="0.001"/></geometry></collision></link>'
        for i in range(n)
    )
    joints = "".join(
        f'<joint name="j{i}" type="fixed"><parent link="l{i - 1}"/><child link="l{i}"/><origin xyz="0 0 0.01"/></joint>'
        for i in range(1, n)
    )
    return f'<robot name="chain">{links}{joints}</robot>'


def test_urdf_long_chain_is_walked_without_recursion(tmp_path):
    path = tmp_path / "chain.urdf"
    path.write_text(_chain(900))
    parts = asset_parts(path).parts
    np.testing.assert_allclose(parts[-1].transform[:3, 3], [0, 0, 8.99], atol=1e-9)
    sub = asset_parts(path, link="l800").parts
    assert len(sub) == 100
    np.testing.assert_allclose(sub[-1].transform[:3, 3], [0, 0, 0.99], atol=1e-9)


def test_urdf_10000_link_chain_is_one_line(tmp_path):
    path = tmp_path / "chain.urdf"
    path.write_text(_chain(10_000))
    message = _refused(path, "more than 1000 joints deep")
    assert "RecursionError" not in message


def test_urdf_link_selection(tmp_path):
    path = tmp_path / "g.urdf"
    boxes = "".join(
        f'<collision><origin xyz="{_f(c)}"/><geometry><box size="{_f(s)}"/></geometry></collision>'
        for c, s in cf.gate_boxes()
    )
    path.write_text(
        f'<robot name="r"><link name="world"/><link name="gate">{boxes}</link>'
        '<link name="stand"><collision><geometry><box size="1 1 1"/></geometry></collision></link>'
        '<joint name="a" type="fixed"><parent link="world"/><child link="gate"/>'
        '<origin xyz="3 4 5" rpy="0 0 1"/></joint>'
        '<joint name="b" type="fixed"><parent link="world"/><child link="stand"/></joint></robot>'
    )
    _is_standard_gate(_quiet_load(path, AssetOptions(link="gate")))
    _refused(path, "no link 'x'", AssetOptions(link="x"))
    with pytest.raises(MeshError, match="model picks a model of an SDFormat file"):
        load_asset(path, AssetOptions(model="r"))


def test_too_large_description_is_refused(tmp_path, monkeypatch):
    import sbc_cli.geometry.assetxml as assetxml

    path = tmp_path / "big.urdf"
    path.write_text(_chain(50))
    monkeypatch.setattr(assetxml, "MAX_XML_BYTES", 1000)
    _refused(path, "more than the 1,000 bytes read")
    monkeypatch.setattr(assetxml, "MAX_XML_BYTES", 1 << 20)
    monkeypatch.setattr(assetxml, "MAX_XML_ELEMENTS", 100)
    _refused(path, "more than 100 XML elements")


def test_too_large_mesh_file_is_refused(tmp_path, monkeypatch):
    import sbc_cli.geometry.parts as parts

    urdf, pkg = _package(tmp_path, "../meshes/gate.stl")
    monkeypatch.setattr(parts, "MAX_MESH_FILE_BYTES", 1000)
    _refused(urdf, "more than the 1,000 bytes read", AssetOptions(asset_roots=(pkg,)))
    _refused(pkg / "meshes" / "gate.stl", "more than the 1,000 bytes read")


def test_too_many_parts_and_triangles(tmp_path, monkeypatch):
    import sbc_cli.geometry.formats as formats

    urdf, pkg = _package(tmp_path, "../meshes/gate.stl")
    monkeypatch.setattr(formats, "MAX_ASSET_FACES", 20)
    _refused(urdf, "more than 20 triangles in all", AssetOptions(asset_roots=(pkg,)))
    monkeypatch.setattr(formats, "MAX_PARTS", 10)
    path = tmp_path / "chain.urdf"
    path.write_text(_chain(11))
    _refused(path, "more than 10 parts")


def test_collada_without_pycollada_is_one_line(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "collada", None)  # import collada now raises ImportError
    path = tmp_path / "gate.dae"
    path.write_text("<COLLADA/>")
    _refused(path, "reading Collada (.dae) needs pycollada (pip install pycollada)")
