"""MuJoCo MJCF (an ``.xml`` whose root is ``<mujoco>``): the colliding geoms of the world or of one body.

What is read, as MuJoCo's XML reference defines it:

* ``<compiler angle eulerseq meshdir assetdir strippath>`` (angles in degrees unless
  ``angle="radian"``; ``coordinate="global"`` is refused);
* ``<default>`` classes (nested, inheriting) and ``class`` / ``childclass`` on geoms,
  meshes, bodies and frames;
* ``<include file>`` (relative to the main file's folder, at most
  :data:`~.assetxml.MAX_INCLUDE_DEPTH` deep), inside the asset roots;
* ``<worldbody>``, ``<body>`` and ``<frame>`` placed by ``pos`` and one of ``quat``
  (w x y z), ``axisangle``, ``euler``, ``xyaxes``, ``zaxis``, walked without recursion;
* ``<geom>`` of type ``box`` (half-sizes), ``sphere`` (radius), ``cylinder`` and
  ``capsule`` (radius, half-length), also by ``fromto`` (MuJoCo's frame: +z turned to
  ``from - to``; ``pos`` beside it is refused, as MuJoCo does): exact primitives;
  ``ellipsoid`` (meshed); ``mesh`` with ``<asset><mesh file scale refpos refquat>`` or inline
  ``vertex``/``face`` (vertices ``S R(refquat)^T (v - refpos)``, placed by the geom's frame:
  MuJoCo's own re-centring of meshes is undone by it too). A geom's ``size`` overrides the
  leading numbers of its class's (``size="0.5"`` over ``"1 2 3"`` is ``0.5 2 3``).
* Geoms with ``contype = conaffinity = 0`` collide with nothing in MuJoCo: they are visual
  only and skipped (the ``class="visual"`` convention of mujoco_menagerie and
  lsy_drone_racing). ``group`` does not change collisions and is not looked at; a geom with
  either bit set is read, whatever the drone's own bits.

``tests/test_mjcf_mujoco.py`` checks every rule against MuJoCo's compiler (``mj_forward``'s
``geom_xpos``, ``geom_xmat``, ``geom_size``), on hand-written and generated models.

``link`` picks a ``<body>`` by name: its geoms and those of the bodies inside it, in its frame.
MuJoCo collides with the convex hull of a mesh; the map uses the mesh itself (a gate's
opening is not part of its hull).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import MeshError
from ..frames import concatenate_quaternions, rotation_from_quaternion
from .assetxml import MAX_INCLUDE_DEPTH, MAX_TREE_DEPTH, XmlSource, read_xml
from .parts import PRIMITIVE_TOLERANCE_M, sphere_mesh

__all__ = ["read_mjcf"]

_ORIENTATIONS = ("quat", "axisangle", "euler", "xyaxes", "zaxis")
_UNSUPPORTED_BODY_CHILDREN = ("replicate", "composite", "flexcomp", "attach", "skin")


class _Compiler:
    """The ``<compiler>`` settings that place geometry."""

    def __init__(self, root, xml: XmlSource, source: Path):
        self.degrees = True
        self.eulerseq = "xyz"
        self.meshdir = None
        self.assetdir = None
        self.strippath = False
        for c in root.findall("compiler"):
            angle = c.get("angle")
            if angle is not None:
                if angle not in ("degree", "radian"):
                    raise xml.error(c, f"angle {angle!r} must be 'degree' or 'radian'", source)
                self.degrees = angle == "degree"
            seq = c.get("eulerseq")
            if seq is not None:
                if len(seq) != 3 or any(ch not in "xyzXYZ" for ch in seq):
                    raise xml.error(c, f"eulerseq {seq!r} must be 3 letters of xyzXYZ", source)
                self.eulerseq = seq
            if c.get("coordinate") not in (None, "local"):
                raise xml.error(c, "coordinate='global' is not supported (MuJoCo itself dropped it)", source)
            self.meshdir = c.get("meshdir", self.meshdir)
            self.assetdir = c.get("assetdir", self.assetdir)
            if c.get("strippath") is not None:
                self.strippath = c.get("strippath") == "true"

    def angle_rad(self, value: float) -> float:
        return math.radians(value) if self.degrees else value

    def mesh_base(self, source: Path) -> Path:
        """The folder mesh file names are relative to: meshdir (or assetdir) below the main file's folder."""
        folder = self.meshdir if self.meshdir is not None else self.assetdir
        if not folder:
            return source.parent
        return Path(folder) if Path(folder).is_absolute() else source.parent / folder


def read_mjcf(root, xml: XmlSource, parts, link: str | None = None, model: str | None = None) -> None:
    """Add the colliding geoms of the MJCF ``root`` (or of its body ``link``) to ``parts``."""
    source = parts.source
    if model is not None:
        raise MeshError(
            "model picks a model of an SDFormat file; in MJCF pick a body with link", source, parameter="model"
        )
    _expand_includes(root, xml, parts)
    compiler = _Compiler(root, xml, source)
    classes = _default_classes(root, xml, source)
    meshes = _MeshAssets(root, xml, parts, compiler, classes)
    visual = _walk(root, xml, parts, compiler, classes, meshes, link)
    if visual:
        parts.notes.append(f"{visual} visual-only geoms skipped")
    if not parts.parts:
        where = f"body {link!r}" if link else "the world"
        extra = (
            f" (its {visual} geoms are visual only: contype = conaffinity = 0; map a file whose geoms collide, "
            "e.g. the same gate with collisions, or give its geoms a non-zero contype)"
            if visual
            else ""
        )
        raise MeshError(f"MJCF has no colliding geoms in {where}{extra}", source)


# ----------------------------------------------------------------------------- includes and defaults


def _expand_includes(root, xml: XmlSource, parts) -> None:
    """Replace every ``<include file>`` by the children of that file's ``<mujoco>``, in place."""
    source = parts.source
    depth_of: dict[int, int] = {}  # include depth of the elements that came from included files
    stack = [(root, 0)]
    while stack:
        elem, depth = stack.pop()
        i = 0
        while i < len(elem):
            child = elem[i]
            d = depth_of.get(id(child), depth)
            if child.tag != "include":
                stack.append((child, d))
                i += 1
                continue
            if d >= MAX_INCLUDE_DEPTH:
                raise xml.error(child, f"includes nest deeper than {MAX_INCLUDE_DEPTH} files (limit)", source)
            ref = child.get("file")
            if not ref:
                raise xml.error(child, "include without file", source)
            path = parts.roots.resolve(ref, source.parent, source, what="include")
            if not path.is_file():
                raise xml.error(child, f"included file {ref!r} not found (looked at {path})", source)
            included = read_xml(path, xml)
            if included.tag != "mujoco":
                raise MeshError(f"included file is not MJCF (root element <{included.tag}>)", path)
            kids = list(included)
            for k in kids:
                depth_of[id(k)] = d + 1
            elem[i : i + 1] = kids  # look at position i again: the first included element


def _default_classes(root, xml: XmlSource, source: Path) -> dict:
    """class name -> {"geom": attributes, "mesh": attributes}, inherited down nested ``<default>``s."""
    classes: dict[str, dict] = {"main": {"geom": {}, "mesh": {}}}
    stack = [(d, {"geom": {}, "mesh": {}}) for d in reversed(root.findall("default"))]
    while stack:
        elem, inherited = stack.pop()
        name = elem.get("class") or "main"
        own = {kind: {**inherited[kind]} for kind in ("geom", "mesh")}
        for kind in ("geom", "mesh"):
            for spec in elem.findall(kind):
                own[kind].update({k: v for k, v in spec.attrib.items() if k not in ("name", "class")})
        if name in classes and name != "main":
            raise xml.error(elem, f"default class {name!r} is defined twice", source)
        classes[name] = own
        stack.extend((child, own) for child in reversed(elem.findall("default")))
    return classes


def _attributes(elem, classes: dict, kind: str, inherited: str | None, xml: XmlSource, source: Path) -> dict:
    """The element's attributes over its class's defaults (its own orientation replaces the class's)."""
    name = elem.get("class") or inherited or "main"
    if name not in classes:
        raise xml.error(elem, f"unknown default class {name!r}", source)
    defaults = dict(classes[name][kind])
    if any(k in elem.attrib for k in (*_ORIENTATIONS, "fromto")):
        for k in (*_ORIENTATIONS, "fromto"):
            defaults.pop(k, None)
    merged = {**defaults, **elem.attrib}
    if kind == "geom" and "size" in elem.attrib and "size" in defaults:
        # MuJoCo reads size into the class's values: size="0.5" over "1 2 3" is (0.5, 2, 3)
        own, inherited = elem.attrib["size"].split(), defaults["size"].split()
        merged["size"] = " ".join(own + inherited[len(own) :])
    return merged


# ----------------------------------------------------------------------------- frames


def _quaternion_of(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    return np.r_[math.cos(angle_rad / 2), math.sin(angle_rad / 2) * axis]


def _rotation(elem, attrs: dict, compiler: _Compiler, xml: XmlSource, source: Path) -> np.ndarray:
    """R (3, 3) of the one orientation attribute given (identity if none)."""
    given = [k for k in _ORIENTATIONS if attrs.get(k) is not None]
    if len(given) > 1:
        raise xml.error(elem, f"more than one orientation ({', '.join(given)})", source)
    if not given:
        return np.eye(3)
    key = given[0]
    if key == "quat":
        q = xml.floats(elem, attrs[key], 4, "quat", source)
        if np.linalg.norm(q) < 1e-12:
            raise xml.error(elem, "quat has zero length", source)
        return rotation_from_quaternion(q)
    if key == "axisangle":
        v = xml.floats(elem, attrs[key], 4, "axisangle", source)
        n = np.linalg.norm(v[:3])
        if n < 1e-12:
            raise xml.error(elem, "axisangle has a zero axis", source)
        return rotation_from_quaternion(_quaternion_of(v[:3] / n, compiler.angle_rad(v[3])))
    if key == "euler":
        angles = xml.floats(elem, attrs[key], 3, "euler", source)
        q = np.array([1.0, 0.0, 0.0, 0.0])
        for letter, a in zip(compiler.eulerseq, angles, strict=True):
            rot = _quaternion_of(np.eye(3)["xyz".index(letter.lower())], compiler.angle_rad(a))
            # lower case: axes that move with the frame (post-multiply); upper case: fixed axes
            q = concatenate_quaternions(q, rot) if letter.islower() else concatenate_quaternions(rot, q)
        return rotation_from_quaternion(q)
    if key == "xyaxes":
        v = xml.floats(elem, attrs[key], 6, "xyaxes", source)
        x, y = v[:3], v[3:]
        if np.linalg.norm(x) < 1e-12:
            raise xml.error(elem, "xyaxes has a zero x axis", source)
        x = x / np.linalg.norm(x)
        y = y - (x @ y) * x
        if np.linalg.norm(y) < 1e-12:
            raise xml.error(elem, "xyaxes has a y axis parallel to x", source)
        y = y / np.linalg.norm(y)
        return np.column_stack([x, y, np.cross(x, y)])
    return _z_to(xml.floats(elem, attrs[key], 3, "zaxis", source), elem, xml, source)


def _z_to(v: np.ndarray, elem, xml: XmlSource, source: Path) -> np.ndarray:
    """The smallest rotation taking +z to ``v`` (half a turn about x for -z), as MuJoCo's zaxis."""
    n = np.linalg.norm(v)
    if n < 1e-12:
        raise xml.error(elem, "zaxis (or fromto) has zero length", source)
    v = v / n
    axis = np.array([-v[1], v[0], 0.0])
    s = np.linalg.norm(axis)
    axis = axis / s if s >= 1e-10 else np.array([1.0, 0.0, 0.0])
    return rotation_from_quaternion(_quaternion_of(axis, math.atan2(s, v[2])))


def _frame(elem, attrs: dict, compiler: _Compiler, xml: XmlSource, source: Path) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = _rotation(elem, attrs, compiler, xml, source)
    t[:3, 3] = xml.floats(elem, attrs.get("pos"), 3, "pos", source, (0, 0, 0))
    return t


# ----------------------------------------------------------------------------- meshes


class _MeshAssets:
    """``<asset><mesh>`` by name, read when a geom first uses it."""

    def __init__(self, root, xml: XmlSource, parts, compiler: _Compiler, classes: dict):
        self.xml, self.parts, self.compiler = xml, parts, compiler
        self.specs: dict[str, tuple] = {}
        self.loaded: dict[str, tuple] = {}
        source = parts.source
        for asset in root.findall("asset"):
            for mesh in asset.findall("mesh"):
                attrs = _attributes(mesh, classes, "mesh", None, xml, source)
                name = attrs.get("name") or (Path(attrs["file"]).stem if attrs.get("file") else None)
                if not name:
                    raise xml.error(mesh, "mesh without name or file", source)
                if name in self.specs:
                    raise xml.error(mesh, f"mesh {name!r} is defined twice", source)
                self.specs[name] = (mesh, attrs)

    def add(self, name: str, transform: np.ndarray, geom, where: str) -> None:
        xml, parts, source = self.xml, self.parts, self.parts.source
        if name not in self.specs:
            raise xml.error(geom, f"mesh {name!r} is not defined in <asset>", source)
        mesh, attrs = self.specs[name]
        if attrs.get("builtin") is not None or mesh.find("plugin") is not None:
            raise xml.error(mesh, "builtin and plugin meshes are not supported", source)
        scale = xml.floats(mesh, attrs.get("scale"), 3, "mesh scale", source, (1, 1, 1))
        if np.any(scale == 0):
            raise xml.error(mesh, "mesh has a zero scale", source)
        # MuJoCo's order: the vertices in the reference frame, then scaled, then placed by the geom
        placed = transform @ np.diag([*scale, 1.0]) @ _reference(mesh, attrs, xml, source)
        if attrs.get("file"):
            ref = attrs["file"]
            name_only = Path(ref.replace("\\", "/")).name if self.compiler.strippath else ref
            path = parts.roots.resolve(name_only, self.compiler.mesh_base(source), source, what="mesh")
            parts.mesh_file(path, placed, where=where, reference=ref)
            return
        if name not in self.loaded:
            self.loaded[name] = [_inline_mesh(mesh, attrs, xml, source)]
        parts.meshes(self.loaded[name], placed, where)


def _reference(mesh, attrs: dict, xml: XmlSource, source: Path) -> np.ndarray:
    """T (4, 4) with ``T v = R(refquat)^T (v - refpos)``: vertices given relative to ``refpos``/``refquat``."""
    refpos = xml.floats(mesh, attrs.get("refpos"), 3, "refpos", source, (0, 0, 0))
    refquat = xml.floats(mesh, attrs.get("refquat"), 4, "refquat", source, (1, 0, 0, 0))
    if np.linalg.norm(refquat) < 1e-12:
        raise xml.error(mesh, "refquat has zero length", source)
    t = np.eye(4)
    t[:3, :3] = rotation_from_quaternion(refquat).T
    t[:3, 3] = -t[:3, :3] @ refpos
    return t


def _inline_mesh(mesh, attrs: dict, xml: XmlSource, source: Path):
    """The triangles of ``<mesh vertex face>`` (the convex hull of the vertices without faces, as MuJoCo)."""
    import trimesh

    if attrs.get("vertex") is None:
        raise xml.error(mesh, "mesh has neither file nor vertex", source)
    v = _numbers(mesh, attrs["vertex"], "vertex", xml, source).reshape(-1, 3)
    if attrs.get("face") is None:
        try:
            return trimesh.Trimesh(v, process=False).convex_hull
        except Exception as exc:
            raise xml.error(mesh, f"the convex hull of its vertices failed ({type(exc).__name__})", source) from None
    f = _numbers(mesh, attrs["face"], "face", xml, source)
    if np.any(f != np.round(f)) or np.any(f < 0) or np.any(f >= len(v)):
        raise xml.error(mesh, "face indices must be integers below the vertex count", source)
    return trimesh.Trimesh(v, f.astype(np.int64).reshape(-1, 3), process=False)


def _numbers(elem, text: str, what: str, xml: XmlSource, source: Path) -> np.ndarray:
    try:
        values = np.array([float(x) for x in text.split()], dtype=float)
    except ValueError:
        raise xml.error(elem, f"{what} is not a list of numbers", source) from None
    if values.size == 0 or values.size % 3 or not np.all(np.isfinite(values)):
        raise xml.error(elem, f"{what} needs a positive multiple of 3 finite numbers", source)
    return values


# ----------------------------------------------------------------------------- the body tree


def _walk(root, xml: XmlSource, parts, compiler, classes, meshes, link: str | None) -> int:
    """Add the colliding geoms below the world (or below body ``link``), in document order; return how
    many were visual only."""
    source = parts.source
    visual = 0
    found = link is None
    # (element, transform of its parent's frame, inherited childclass, inside the chosen body, depth)
    stack = []
    for world in reversed(root.findall("worldbody")):
        stack.extend((child, np.eye(4), None, link is None, 0) for child in reversed(list(world)))
    while stack:
        elem, t, childclass, chosen, depth = stack.pop()
        tag = elem.tag
        if tag in ("body", "frame"):
            if depth + 1 > MAX_TREE_DEPTH:
                raise xml.error(elem, f"bodies nest deeper than {MAX_TREE_DEPTH} levels (limit)", source)
            inside, tc = chosen, t @ _frame(elem, dict(elem.attrib), compiler, xml, source)
            if link is not None and tag == "body" and elem.get("name") == link:
                if found:
                    raise xml.error(elem, f"two bodies are named {link!r}", source)
                found, inside, tc = True, True, np.eye(4)
            cc = elem.get("childclass") or childclass
            stack.extend((child, tc, cc, inside, depth + 1) for child in reversed(list(elem)))
        elif not chosen:
            continue
        elif tag == "geom":
            visual += not _add_geom(elem, t, childclass, xml, parts, compiler, classes, meshes)
        elif tag in _UNSUPPORTED_BODY_CHILDREN:
            raise xml.error(elem, f"<{tag}> is not supported (expand it, or pick another body with link)", source)
    if not found:
        names = sorted({b.get("name") for b in root.iter("body") if b.get("name")})
        listed = ", ".join(repr(n) for n in names[:8]) + (", ..." if len(names) > 8 else "")
        message = f"MJCF has no body {link!r} (bodies: {listed or 'none named'}); link picks a body by its name"
        raise MeshError(message, source, parameter="link")
    return visual


def _bits(geom, attrs: dict, key: str, xml: XmlSource, source: Path) -> int:
    """The integer collision bitmask ``key`` (1 when not given, as in MuJoCo)."""
    text = attrs.get(key, "1").strip()
    try:
        return int(text)
    except ValueError:
        raise xml.error(geom, f"{key} {text!r} is not an integer", source) from None


def _add_geom(geom, t: np.ndarray, childclass, xml: XmlSource, parts, compiler, classes, meshes) -> bool:
    """Add one geom; False if it is visual only (skipped)."""
    source = parts.source
    attrs = _attributes(geom, classes, "geom", childclass, xml, source)
    if _bits(geom, attrs, "contype", xml, source) == 0 and _bits(geom, attrs, "conaffinity", xml, source) == 0:
        return False  # collides with nothing (group alone does not change collisions)
    kind = attrs.get("type") or ("mesh" if attrs.get("mesh") else "sphere")
    where = xml.where(geom)
    size = xml.floats(geom, attrs.get("size"), (1, 2, 3), "size", source, (0, 0, 0))
    size = np.r_[size, np.zeros(3 - size.size)]
    fromto = attrs.get("fromto")
    if fromto is not None:
        if kind not in ("capsule", "cylinder", "box", "ellipsoid"):
            raise xml.error(geom, f"fromto does not apply to a {kind}", source)
        if "pos" in attrs:
            raise xml.error(geom, "both pos and fromto defined (MuJoCo refuses it too)", source)
        ends = xml.floats(geom, fromto, 6, "fromto", source)
        frame = np.eye(4)
        # MuJoCo turns +z to from - to (mjuu_z2quat): a fromto box's square section depends on it
        frame[:3, :3] = _z_to(ends[:3] - ends[3:], geom, xml, source)
        frame[:3, 3] = (ends[:3] + ends[3:]) / 2
        half = np.linalg.norm(ends[3:] - ends[:3]) / 2
        size = np.array([size[0], size[0], half]) if kind in ("box", "ellipsoid") else np.array([size[0], half, 0])
    else:
        frame = _frame(geom, attrs, compiler, xml, source)
    place = t @ frame
    if attrs.get("mesh") and kind != "mesh":
        raise xml.error(geom, f"a {kind} fitted to mesh {attrs['mesh']!r} is not supported", source)
    if kind == "box":
        parts.primitive("box", 2 * size, place, where)
    elif kind == "sphere":
        parts.primitive("sphere", size[:1], place, where)
    elif kind == "cylinder":
        parts.primitive("cylinder", (size[0], 2 * size[1]), place, where)
    elif kind == "capsule":
        parts.primitive("capsule", (size[0], 2 * size[1]), place, where)
    elif kind == "ellipsoid":
        if np.any(size <= 0):
            raise xml.error(geom, "ellipsoid needs 3 sizes > 0", source)
        # the affine image of a circumscribed sphere contains the ellipsoid, within tolerance
        unit = sphere_mesh(1.0, tolerance_m=PRIMITIVE_TOLERANCE_M / float(size.max()))
        parts.meshes([unit], place @ np.diag([*size, 1.0]), where)
    elif kind == "mesh":
        if not attrs.get("mesh"):
            raise xml.error(geom, "mesh geom without mesh", source)
        meshes.add(attrs["mesh"], place, geom, where)
    else:
        hint = "boxes, cylinders, capsules, spheres, ellipsoids and meshes are; pick the gate's body with link"
        raise xml.error(geom, f"geom type {kind!r} is not supported ({hint})", source)
    return True
