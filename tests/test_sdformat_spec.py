"""SDFormat by its specification (sdformat.org, 1.7+ pose frame semantics), on hand-computed placements:
mesh ``<uri>`` forms (``model://``, ``package://``, ``file://``, relative to the file that names it) with
``<scale>``, ``<include>`` of a model folder with its pose and name overridden, ``relative_to`` a
``<frame>`` attached to a link, a joint's frame (relative to its child link by default), and why the
``<collision>`` (not the ``<visual>``) geometry is read."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sbc_cli.errors import MeshError
from sbc_cli.frames import matrix_from_rpy
from sbc_cli.geometry.formats import asset_parts
from sbc_cli.geometry.parts import AssetRoots
from sbc_cli.geometry.primitives import Primitive

#: the mesh's box, off its own origin: centre and edge lengths
_CENTRE, _EXTENTS = np.array([0.1, -0.2, 0.3]), np.array([0.4, 0.2, 0.1])


def _pose(xyz, rpy) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = matrix_from_rpy(np.asarray(rpy, dtype=float))
    t[:3, 3] = xyz
    return t


def _model(root: Path, name: str = "gate") -> Path:
    folder = root / name
    (folder / "meshes").mkdir(parents=True)
    m = trimesh.creation.box(extents=_EXTENTS)
    m.apply_translation(_CENTRE)
    m.export(folder / "meshes" / "bar.stl")
    (folder / "model.config").write_text(f"<model><name>{name}</name><sdf version='1.9'>model.sdf</sdf></model>")
    return folder


def _corners(t: np.ndarray, scale) -> np.ndarray:
    """The mesh box's corners under ``x = t (scale * v)``, sorted."""
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    v = (_CENTRE + signs * _EXTENTS / 2) * np.asarray(scale, dtype=float)
    c = v @ t[:3, :3].T + t[:3, 3]
    return c[np.lexsort(c.T[::-1])]


def _mesh_corners(part) -> np.ndarray:
    v = np.unique(np.round(np.asarray(part.vertices), 6), axis=0)
    return v[np.lexsort(v.T[::-1])]


def test_mesh_uri_forms_and_scale(tmp_path):
    """The same mesh named four ways, each collision posed and scaled: every form lands where the pose puts it."""
    folder = _model(tmp_path / "models")
    absolute = (folder / "meshes" / "bar.stl").resolve()
    poses = [((1, 0, 0), (0.1, 0.2, 0.3)), ((0, 2, 0), (0, 0, 1.5)), ((0, 0, 3), (-0.4, 0, 0)), ((4, 4, 4), (0, 0, 0))]
    uris = ["model://gate/meshes/bar.stl", "meshes/bar.stl", f"file://{absolute}", "package://gate/meshes/bar.stl"]
    scales = [(1, 1, 1), (2, 1, 0.5), (1, 3, 1), (0.5, 0.5, 0.5)]
    collisions = "".join(
        f"<collision name='c{i}'><pose>{' '.join(map(str, xyz))} {' '.join(map(str, rpy))}</pose><geometry><mesh>"
        f"<uri>{uri}</uri><scale>{' '.join(map(str, s))}</scale></mesh></geometry></collision>"
        for i, ((xyz, rpy), uri, s) in enumerate(zip(poses, uris, scales, strict=True))
    )
    # the visual is a different, larger shape: only collisions are read
    visual = "<visual name='v'><geometry><box><size>5 5 5</size></box></geometry></visual>"
    (folder / "model.sdf").write_text(
        f"<sdf version='1.9'><model name='gate'><pose>7 8 9 0 0 1</pose><link name='l'><pose>0 0 1 0 0 0</pose>"
        f"{collisions}{visual}</link></model></sdf>"
    )
    parts = asset_parts(folder / "model.sdf").parts
    assert len(parts) == 4 and not any(isinstance(p, Primitive) for p in parts)
    link = _pose((0, 0, 1), (0, 0, 0))  # the model's own pose is not applied: the map is in the model frame
    for part, (xyz, rpy), s in zip(parts, poses, scales, strict=True):
        np.testing.assert_allclose(_mesh_corners(part), _corners(link @ _pose(xyz, rpy), s), atol=1e-6)


def test_include_overrides_pose_and_name(tmp_path):
    """A model that includes a model folder by model:// and by a relative path, posed and renamed."""
    models = tmp_path / "models"
    folder = _model(models)
    (folder / "model.sdf").write_text(
        "<sdf version='1.9'><model name='gate'><link name='l'><pose>0 1 0 0 0 0</pose><collision name='c'>"
        "<geometry><mesh><uri>meshes/bar.stl</uri></mesh></geometry></collision></link></model></sdf>"
    )
    track = tmp_path / "track.sdf"
    track.write_text(
        "<sdf version='1.9'><model name='track'>"
        "<include><uri>model://gate</uri><name>g1</name><pose>1 0 0 0 0 1.5707963267948966</pose></include>"
        "<include><uri>models/gate</uri><name>g2</name><pose degrees='true'>0 0 2 90 0 0</pose></include>"
        "</model></sdf>"
    )
    roots = AssetRoots.for_file(track, package_paths=(models,))
    # nested models are read after their parent's links, in no promised order: g2 is the one 2 m up
    g1, g2 = sorted(asset_parts(track, roots).parts, key=lambda part: part.bounds[0, 2])
    link = _pose((0, 1, 0), (0, 0, 0))
    np.testing.assert_allclose(_mesh_corners(g1), _corners(_pose((1, 0, 0), (0, 0, math.pi / 2)) @ link, 1), atol=1e-6)
    np.testing.assert_allclose(_mesh_corners(g2), _corners(_pose((0, 0, 2), (math.pi / 2, 0, 0)) @ link, 1), atol=1e-6)
    # one included model by its scoped name, in its own frame
    (only,) = asset_parts(track, roots, model="track::g2").parts
    np.testing.assert_allclose(_mesh_corners(only), _corners(link, 1), atol=1e-6)


def _sdf(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "m.sdf"
    path.write_text(f"<sdf version='1.9'><model name='m'>{body}</model></sdf>")
    return path


def _box(name: str, pose: str = "", rel: str = "") -> str:
    attr = f" relative_to='{rel}'" if rel else ""
    geometry = "<geometry><box><size>1 2 3</size></box></geometry>"
    return f"<collision name='{name}'><pose{attr}>{pose}</pose>{geometry}</collision>"


def test_frames_links_and_joints_by_the_spec(tmp_path):
    """X_M_collision for each default: a link to the model, a collision to its link, a frame to what it is
    attached to, a joint to its child link (SDFormat 1.7 pose frame semantics)."""
    body = (
        "<link name='a'><pose>1 0 0 0 0 0.5</pose>" + _box("in_a", "0 1 0 0 0 0") + "</link>"
        "<frame name='f' attached_to='a'><pose>0 0 1 0.3 0 0</pose></frame>"
        "<link name='b'><pose relative_to='f'>0 0 1 0 0 0</pose>"
        + _box("in_b")
        + _box("to_a", "0 0 0 0 0 0", "a")
        + "</link>"
        "<joint name='j' type='revolute'><parent>a</parent><child>b</child><pose>0 2 0 0 0 0</pose>"
        "<axis><xyz>0 0 1</xyz></axis></joint>"
        "<link name='c'><pose relative_to='j'>0 0 0 0 0.2 0</pose>" + _box("in_c") + "</link>"
    )
    parts = asset_parts(_sdf(tmp_path, body)).parts
    x_a = _pose((1, 0, 0), (0, 0, 0.5))
    x_f = x_a @ _pose((0, 0, 1), (0.3, 0, 0))  # attached to a: relative to a by default
    x_b = x_f @ _pose((0, 0, 1), (0, 0, 0))
    x_j = x_b @ _pose((0, 2, 0), (0, 0, 0))  # a joint's pose is relative to its child link
    x_c = x_j @ _pose((0, 0, 0), (0, 0.2, 0))
    expected = [x_a @ _pose((0, 1, 0), (0, 0, 0)), x_b, x_a, x_c]
    assert [p.kind for p in parts] == ["box"] * 4
    for part, t in zip(parts, expected, strict=True):
        np.testing.assert_allclose(part.transform, t, atol=1e-12)
    # picking link b: the same solids in b's frame
    mine = asset_parts(_sdf(tmp_path, body), link="b").parts
    np.testing.assert_allclose(mine[0].transform, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(mine[1].transform, np.linalg.inv(x_b) @ x_a, atol=1e-12)


def test_visual_only_model_is_refused_naming_the_rule(tmp_path):
    """A gate with only <visual>s (a model made for rendering) has no collision geometry: refused, not empty."""
    path = _sdf(
        tmp_path, "<link name='l'><visual name='v'><geometry><box><size>1 1 1</size></box></geometry></visual></link>"
    )
    with pytest.raises(MeshError, match="only 1 visuals, which are not collision geometry") as info:
        asset_parts(path)
    assert "m.sdf" in str(info.value)
