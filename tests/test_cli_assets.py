"""``sbc build-map`` on the assets people have: the samples, units and frames (recorded and inspected),
the one-line warnings and errors with flags, ``--pole``, and hostile asset files in a subprocess."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parent))
import closed_forms as cf  # noqa: E402
import hostile  # noqa: E402

from sbc_cli.cli.app import app  # noqa: E402
from sbc_cli.gate import square_gate  # noqa: E402
from sbc_cli.maps.format import read_map  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SAMPLES = REPO / "samples"
# a grid whose nodes stay off the gate's medial axis and its faces
BOUNDS = "-0.6137,0.6,-1.6021,1.55,-1.5311,1.6"


def run(*args, env=None):
    return CliRunner().invoke(app, [str(a) for a in args], env=env)


def _build(tmp_path, *args, name="m.h5", env=None):
    out = tmp_path / name
    r = run("build-map", *args, "-o", out, "--resolution-m", "0.1", "--bounds-m", BOUNDS, "--force", env=env)
    assert r.exit_code == 0, r.stderr
    return r, read_map(out)


def _warnings(r) -> list[str]:
    return [line for line in r.stderr.splitlines() if line.startswith("warning:")]


def _is_standard_gate(data, tol=1e-5):
    dr, _ = cf.gate_sdf(data.grid.points())
    assert np.abs(data.distance - dr).max() <= tol


def _one_line_error(r, *names) -> str:
    assert r.exit_code != 0, r.stdout
    assert "Traceback" not in r.stdout + r.stderr
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error:")]
    assert len(errors) == 1, r.stderr
    assert all(line.startswith(("error:", "warning:")) for line in lines), r.stderr
    for name in names:
        assert name in errors[0], (name, errors[0])
    return errors[0]


# ----------------------------------------------------------------------------- the samples


def test_sample_mjcf_is_the_standard_gate(tmp_path):
    r, data = _build(tmp_path, SAMPLES / "gate_mjcf.xml")
    assert _warnings(r) == []
    _is_standard_gate(data)
    assert data.attrs["build_format"] == "mjcf" and data.attrs["source"] == "gate_mjcf.xml"
    r, data = _build(tmp_path, SAMPLES / "gate_mjcf.xml", "--link", "gate", "--normal-axis", "+y", name="b.h5")
    assert _warnings(r) == []
    _is_standard_gate(data)
    assert data.attrs["build_link"] == "gate" and data.attrs["build_normal_axis"] == "+y"


def test_sample_sdformat_model_is_centred_by_bbox(tmp_path):
    r, data = _build(tmp_path, SAMPLES / "gate_model" / "model.sdf")
    (warning,) = _warnings(r)
    assert "far from the origin" in warning and "--center bbox" in warning
    r, data = _build(tmp_path, SAMPLES / "gate_model" / "model.sdf", "--center", "bbox", name="c.h5")
    assert _warnings(r) == []
    _is_standard_gate(data)
    np.testing.assert_allclose(np.asarray(data.attrs["build_asset_transform"])[:3, 3], [0, 0, -1.05], atol=1e-12)


def test_sample_model_through_a_world_and_the_resource_path(tmp_path):
    """A world that includes model://gate_model finds it on GZ_SIM_RESOURCE_PATH, as Gazebo would."""
    world = tmp_path / "track.world"
    world.write_text(
        '<?xml version="1.0"?><sdf version="1.9"><world name="w">'
        "<include><uri>model://gate_model</uri><name>g1</name><pose>4 0 0 0 0 0</pose></include>"
        "</world></sdf>"
    )
    _one_line_error(run("build-map", world, "-o", tmp_path / "w.h5"), "track.world", "--package-path")
    r, data = _build(tmp_path, world, "--center", "bbox", env={"GZ_SIM_RESOURCE_PATH": f"/nonexistent:{SAMPLES}"})
    _is_standard_gate(data)
    r, data = _build(tmp_path, world, "--center", "bbox", "--package-path", SAMPLES, name="p.h5")
    _is_standard_gate(data)


# ----------------------------------------------------------------------------- units and frames


def _gate_file(tmp_path, name="gate.stl", scale=1.0, rotate=None, shift=(0, 0, 0)) -> Path:
    mesh = square_gate().to_trimesh()
    if rotate is not None:
        mesh.apply_transform(rotate)
    mesh.apply_translation(shift)
    mesh.apply_scale(scale)
    path = tmp_path / name
    mesh.export(path)
    return path


def test_units_and_scale(tmp_path):
    path = _gate_file(tmp_path, "gate_mm.stl", scale=1000.0)
    r = run("build-map", path, "-o", tmp_path / "x.h5")
    error = _one_line_error(r, "too large", "--resolution-m", "--bounds-m", "--scale")
    assert "resolution_m" not in error
    (warning,) = _warnings(r)
    assert "2100 m across" in warning and "--scale, --units" in warning
    for args in (["--units", "mm"], ["--scale", "0.001"]):
        r, data = _build(tmp_path, path, *args)
        assert _warnings(r) == []
        _is_standard_gate(data)
        assert data.attrs["build_scale"] == pytest.approx(0.001)
    assert data.attrs["build_units"] is None and data.attrs["build_scale"] == 0.001


def test_tiny_asset_warns_about_units(tmp_path):
    path = _gate_file(tmp_path, "gate_km.stl", scale=0.001)
    r = run("build-map", path, "-o", tmp_path / "k.h5", "--resolution-m", "0.001", "--padding-m", "0.01")
    assert r.exit_code == 0, r.stderr
    assert any("smaller than a gate (5 cm)" in w for w in _warnings(r))


def test_normal_axis_and_its_warning(tmp_path):
    turn = np.eye(4)
    turn[:3, :3] = cf.rotation([0, 0, 1], np.pi / 2)  # the opening's normal along +y
    path = _gate_file(tmp_path, "gate_y.stl", rotate=turn)
    r, _ = _build(tmp_path, path)
    (warning,) = _warnings(r)
    assert "thinnest along y" in warning and "--normal-axis +y or -y" in warning
    for axis in ("+y", "-y"):
        r, data = _build(tmp_path, path, "--normal-axis", axis)
        assert _warnings(r) == []
        _is_standard_gate(data)
    assert data.attrs["build_normal_axis"] == "-y"


def test_gate_on_a_stand_keeps_its_origin(tmp_path):
    """A gate whose origin is its opening's centre, on a long stand: no centring warning (centring its bounding
    box would move the map off the gate); the same asset standing on its foot (origin at the box's edge) warns."""
    stand = trimesh.creation.box(extents=(0.1, 0.1, 2.5))
    stand.apply_translation((0, 0, -1.05 - 1.25))
    mesh = trimesh.util.concatenate([square_gate().to_trimesh(), stand])
    mesh.export(tmp_path / "stand.stl")
    r, data = _build(tmp_path, tmp_path / "stand.stl")
    assert _warnings(r) == []
    mesh.apply_translation((0, 0, 3.55))
    mesh.export(tmp_path / "foot.stl")
    r, _ = _build(tmp_path, tmp_path / "foot.stl", name="f.h5")
    (warning,) = _warnings(r)
    assert "far from the origin" in warning and "--center bbox" in warning


def test_frame_options_are_recorded_and_inspected(tmp_path):
    path = _gate_file(tmp_path, "gate_cm.obj", scale=100.0, shift=(0, 0, 1.05))
    r, data = _build(tmp_path, path, "--units", "cm", "--center", "bbox")
    _is_standard_gate(data)
    assert data.attrs["build_units"] == "cm" and data.attrs["build_center"] == "bbox"
    transform = np.asarray(data.attrs["build_asset_transform"])
    np.testing.assert_allclose(transform, [[0.01, 0, 0, 0], [0, 0.01, 0, 0], [0, 0, 0.01, -1.05], [0, 0, 0, 1]])
    r = run("inspect", tmp_path / "m.h5")
    for key in ("build_units", "build_center", "bbox", "build_asset_transform", "build_format"):
        assert key in r.stdout, key
    info = json.loads(run("inspect", tmp_path / "m.h5", "--json").stdout)
    assert info["attributes"]["build_scale"] == pytest.approx(0.01)


def test_plain_build_records_the_default_frame(tmp_path):
    _, data = _build(tmp_path)  # the sample gate
    assert data.attrs["build_scale"] == 1.0 and data.attrs["build_center"] == "origin"
    assert data.attrs["build_normal_axis"] == "+x" and data.attrs["build_format"] == "stl"
    np.testing.assert_array_equal(np.asarray(data.attrs["build_asset_transform"]), np.eye(4))
    _, data = _build(tmp_path, "--gate", "square", name="g.h5")
    assert data.attrs["build_scale"] is None and data.attrs["build_exact_primitives"] == 0


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (["--scale", "0"], "--scale"),
        (["--scale", "1", "--units", "mm"], "--scale"),
        (["--units", "furlong"], "--units"),
        (["--normal-axis", "+w"], "--normal-axis"),
        (["--center", "middle"], "--center"),
        (["--asset-root", "/nonexistent/folder"], "--asset-root"),
        (["--package-path", "/nonexistent/folder"], "--package-path"),
        (["--gate", "square", "--scale", "2"], "--scale"),
        (["--pole", "0.1"], "--pole"),
        (["--pole", "0.1,-1"], "--pole"),
        (["--pole", "0.1,1", "--gate", "square"], "--pole"),
    ],
)
def test_bad_frame_options_are_one_line(tmp_path, args, flag):
    r = run("build-map", "-o", tmp_path / "m.h5", *args)
    assert r.exit_code == 2, (r.exit_code, r.stderr)
    _one_line_error(r, flag)
    assert not (tmp_path / "m.h5").exists()


# ----------------------------------------------------------------------------- poles


def test_pole_map_is_exact(tmp_path):
    out = tmp_path / "pole.h5"
    r = run("build-map", "--pole", "0.05,1.5", "-o", out, "--resolution-m", "0.04", "--json")
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["notes"] == ["1 cylinder exact (closed form)"]
    data = read_map(out)
    dr, _ = cf.cylinder_sdf(data.grid.points(), 0.05, 1.5)
    assert np.abs(data.distance - dr).max() <= 1e-6
    assert data.attrs["sign_method"] == "closed_form"
    assert data.attrs["build_pole"] == {"radius_m": 0.05, "height_m": 1.5}
    assert data.attrs["source"] == "pole radius=0.05 height=1.5" and data.attrs["source_sha256"] is None


# ----------------------------------------------------------------------------- errors name file, element, flag


def test_element_errors_are_one_line(tmp_path):
    path = tmp_path / "gate.xml"
    path.write_text('<mujoco>\n<worldbody>\n<geom name="bar" type="box" size="1 1"/>\n</worldbody>\n</mujoco>')
    error = _one_line_error(run("build-map", path, "-o", tmp_path / "m.h5"), "gate.xml", "<geom name='bar'> (line 3)")
    assert "size_z" in error


def test_link_and_model_errors_name_their_flags(tmp_path):
    _one_line_error(
        run("build-map", SAMPLES / "gate_mjcf.xml", "--link", "nope", "-o", tmp_path / "m.h5"), "--link picks a body"
    )
    _one_line_error(run("build-map", SAMPLES / "gate.stl", "--model", "x", "-o", tmp_path / "m.h5"), "--model picks")


def test_escaping_reference_names_the_asset_root_flag(tmp_path):
    (tmp_path / "meshes").mkdir()
    square_gate().to_trimesh().export(tmp_path / "meshes" / "gate.stl")
    (tmp_path / "urdf").mkdir()
    urdf = tmp_path / "urdf" / "gate.urdf"
    urdf.write_text(
        '<robot name="g"><link name="b"><collision><geometry><mesh filename="../meshes/gate.stl"/>'
        "</geometry></collision></link></robot>"
    )
    _one_line_error(run("build-map", urdf, "-o", tmp_path / "m.h5"), "gate.urdf", "leaves", "--asset-root")
    r, data = _build(tmp_path, urdf, "--asset-root", tmp_path)
    _is_standard_gate(data)


# ----------------------------------------------------------------------------- hostile files, in a subprocess


def test_hostile_urdf_chain_is_one_line(tmp_path):
    links = "".join(f'<link name="l{i}"/>' for i in range(10_000))
    joints = "".join(
        f'<joint name="j{i}"><parent link="l{i - 1}"/><child link="l{i}"/></joint>' for i in range(1, 10_000)
    )
    path = tmp_path / "chain.urdf"
    path.write_text(f'<robot name="c">{links}{joints}</robot>')
    out = tmp_path / "out"
    out.mkdir()
    r = hostile.run_sbc("build-map", path, "-o", out / "m.h5")
    hostile.assert_one_line_error(r, "chain.urdf", "deep")
    hostile.assert_no_leftovers(out)


def test_hostile_collada_bomb_is_one_line(tmp_path):
    pytest.importorskip("collada")
    nodes = ["<node id='n0'><instance_geometry url='#g'/></node>"]
    nodes += [f"<node id='n{i}'>" + f"<instance_node url='#n{i - 1}'/>" * 10 + "</node>" for i in range(1, 12)]
    path = tmp_path / "bomb.dae"
    path.write_text(
        '<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1"><asset/>'
        f"<library_nodes>{''.join(nodes)}</library_nodes><library_visual_scenes><visual_scene id='s'>"
        "<node><instance_node url='#n11'/></node></visual_scene></library_visual_scenes>"
        "<scene><instance_visual_scene url='#s'/></scene></COLLADA>"
    )
    out = tmp_path / "out"
    out.mkdir()
    r = hostile.run_sbc("build-map", path, "-o", out / "m.h5")
    hostile.assert_one_line_error(r, "bomb.dae", "expands")
    hostile.assert_no_leftovers(out)


def test_hostile_mesh_reference_loop_is_bounded(tmp_path):
    """One mesh referenced 30,000 times: refused by the part limit before 30,000 copies are made."""
    trimesh.creation.box().export(tmp_path / "b.stl")
    cols = "".join('<collision><geometry><mesh filename="b.stl"/></geometry></collision>' for _ in range(30_000))
    path = tmp_path / "many.urdf"
    path.write_text(f'<robot name="m"><link name="l">{cols}</link></robot>')
    out = tmp_path / "out"
    out.mkdir()
    r = hostile.run_sbc("build-map", path, "-o", out / "m.h5")
    hostile.assert_one_line_error(r, "many.urdf", "parts (limit)")
    hostile.assert_no_leftovers(out)
