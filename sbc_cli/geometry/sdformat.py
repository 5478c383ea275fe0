"""SDFormat (``model.sdf``, ``.world``): the ``<collision>`` geometry of one model, in its frame.

What is read, as the SDFormat specification defines it:

* the models of a ``<world>`` (or of the ``<sdf>`` root), including ``<include><uri>`` models:
  ``model://NAME`` through the package paths (``GZ_SIM_RESOURCE_PATH``-style folders holding
  model folders), a relative or ``file://`` folder with a ``model.config`` (its newest
  ``<sdf>`` file) or an ``.sdf`` file, with ``<name>`` and ``<pose>`` overrides; at most
  :data:`~.assetxml.MAX_INCLUDE_DEPTH` includes deep, inside the asset roots. URLs (Fuel)
  are refused.
* ``model`` picks a model by name (``outer::inner`` for a nested one); a file with one model
  needs none. ``link`` picks one of its links (then in that link's frame).
* poses ``x y z roll pitch yaw`` (fixed-axis, radians unless ``degrees="true"``) or
  ``rotation_format="quat_xyzw"``, relative to their ``relative_to`` frame (a link, a
  ``<frame>``, a joint, a nested model or ``__model__``), by default the parent's (a link's
  to the model, a collision's to its link, a ``<frame>``'s to its ``attached_to``, a
  joint's to its child link), walked without recursion;
* geometry ``box`` (``size``: edge lengths), ``sphere``, ``cylinder`` and ``capsule``
  (``radius``, ``length`` along z): exact primitives; ``ellipsoid`` (meshed); ``mesh``
  (``uri``, ``scale``). ``<visual>`` elements are not collision geometry and are skipped:
  the collision geometry is what the simulator's drone hits, and the visuals of gates are
  often textured planes, banners or detail meshes without a solid (a model with only
  visuals is refused, saying so).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import MeshError
from ..frames import matrix_from_rpy, quaternion_wxyz_from_xyzw, rotation_from_quaternion
from .assetxml import MAX_INCLUDE_DEPTH, MAX_TREE_DEPTH, XmlSource, read_xml
from .parts import PRIMITIVE_TOLERANCE_M, sphere_mesh

__all__ = ["read_sdformat"]


def _text(elem, tag: str) -> str | None:
    child = elem.find(tag)
    return None if child is None or child.text is None else child.text.strip()


def _version(text: str | None) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in (text or "").split("."))
    except ValueError:
        return ()


class _Reader:
    """One SDFormat file and the files it includes (parsed once each)."""

    def __init__(self, root, xml: XmlSource, parts):
        self.xml, self.parts, self.source = xml, parts, parts.source
        self.docs: dict[Path, object] = {parts.source.resolve(): root}

    def error(self, elem, message: str, **kw) -> MeshError:
        return self.xml.error(elem, message, self.source, **kw)

    # ------------------------------------------------------------------ poses

    def pose(self, elem) -> tuple[np.ndarray, str | None]:
        """The transform (4, 4) of ``elem``'s ``<pose>`` and its ``relative_to`` (None: the default frame)."""
        p = elem.find("pose")
        t = np.eye(4)
        if p is None:
            return t, None
        if p.get("frame"):
            raise self.error(p, "pose frame= (SDFormat 1.5/1.6) is not supported; use relative_to")
        fmt = p.get("rotation_format", "euler_rpy")
        degrees = (p.get("degrees") or "false").strip() == "true"
        if fmt == "quat_xyzw":
            v = self.xml.floats(p, p.text, 7, "pose", self.source, (0, 0, 0, 0, 0, 0, 1))
            q = quaternion_wxyz_from_xyzw(v[3:])
            if np.linalg.norm(q) < 1e-12:
                raise self.error(p, "pose quaternion has zero length")
            t[:3, :3] = rotation_from_quaternion(q)
        elif fmt == "euler_rpy":
            v = self.xml.floats(p, p.text, 6, "pose", self.source, (0, 0, 0, 0, 0, 0))
            rpy = np.radians(v[3:]) if degrees else v[3:]
            t[:3, :3] = matrix_from_rpy(rpy)
        else:
            raise self.error(p, f"rotation_format {fmt!r} must be euler_rpy or quat_xyzw")
        t[:3, 3] = v[:3]
        return t, (p.get("relative_to") or None)

    # ------------------------------------------------------------------ includes

    def include(self, inc, base: Path, depth: int):
        """The ``<model>`` element an ``<include>`` names, and the file it is in."""
        if depth >= MAX_INCLUDE_DEPTH:
            raise self.error(inc, f"includes nest deeper than {MAX_INCLUDE_DEPTH} files (limit)")
        uri = _text(inc, "uri")
        if not uri:
            raise self.error(inc, "include without uri")
        roots = self.parts.roots
        path = roots.resolve(uri, base, self.source, what="include")
        if path.is_dir():
            path = self._model_file(path, inc)
        if not path.is_file():
            raise self.error(inc, f"included model {uri!r} not found (looked at {path})")
        root = self.docs.get(path)
        if root is None:
            root = read_xml(path, self.xml)
            if root.tag != "sdf":
                raise MeshError(f"included file is not SDFormat (root element <{root.tag}>)", path)
            self.docs[path] = root
        model = root.find("model")
        if model is None:
            raise MeshError("included file has no <model>", path)
        return model, path

    def _model_file(self, folder: Path, inc) -> Path:
        """The SDFormat file of a model folder: its model.config's newest ``<sdf>``, else model.sdf."""
        config = folder / "model.config"
        name = "model.sdf"
        if config.is_file():
            cfg = read_xml(self.parts.roots.resolve("model.config", folder, self.source, what="model.config"), self.xml)
            files = [(e.get("version"), (e.text or "").strip()) for e in cfg.findall("sdf")]
            files = [(v, f) for v, f in files if f]
            if files:
                name = max(files, key=lambda vf: _version(vf[0]))[1]
        return self.parts.roots.resolve(name, folder, self.source, what="model file")

    # ------------------------------------------------------------------ models

    def top_models(self, root) -> list[tuple[str, object, Path, int]]:
        """(name, model element, file, include depth) of the file's top-level models."""
        holders = root.findall("world") or [root]
        out = []
        for holder in holders:
            for child in holder:
                if child.tag == "model":
                    out.append((child.get("name") or "", child, self.source, 0))
                elif child.tag == "include":
                    model, path = self.include(child, self.source.parent, 0)
                    out.append((_text(child, "name") or model.get("name") or "", model, path, 1))
        return out

    def pick(self, root, name: str | None):
        """The chosen model: (element, file, include depth)."""
        models = self.top_models(root)
        if not models:
            raise MeshError("SDFormat file has no <model>", self.source)
        if name is None:
            if len(models) > 1:
                names = ", ".join(repr(n) for n, *_ in models[:8]) + (", ..." if len(models) > 8 else "")
                raise MeshError(f"the file has {len(models)} models ({names}): pick one with model", self.source)
            return models[0][1:]
        head, _, rest = name.partition("::")
        for n, elem, path, depth in models:
            if n == head:
                return self._nested(elem, path, depth, rest, name) if rest else (elem, path, depth)
        names = ", ".join(repr(n) for n, *_ in models[:8])
        raise MeshError(f"no model {head!r} in the file (models: {names})", self.source, parameter="model")

    def _nested(self, elem, path, depth, rest: str, full: str):
        for part in rest.split("::"):
            for child in elem:
                if child.tag == "model" and child.get("name") == part:
                    elem = child
                    break
                if child.tag == "include":
                    model, p = self.include(child, path.parent, depth)
                    if (_text(child, "name") or model.get("name")) == part:
                        elem, path, depth = model, p, depth + 1
                        break
            else:
                raise MeshError(f"no nested model {part!r} in {full!r}", self.source, parameter="model")
        return elem, path, depth

    # ------------------------------------------------------------------ frames and collisions

    def read(self, model, path: Path, depth: int, link: str | None) -> None:
        frames: dict[str, tuple[str | None, np.ndarray, object]] = {}  # scoped name -> (relative_to, pose, element)
        links: list[tuple[str, object]] = []
        stack = [(model, path, depth, "", 0)]
        while stack:
            elem, file, inc_depth, scope, level = stack.pop()
            if level > MAX_TREE_DEPTH:
                raise self.error(elem, f"models nest deeper than {MAX_TREE_DEPTH} levels (limit)")
            for child in elem:
                tag = child.tag
                if tag not in ("link", "frame", "joint", "model", "include"):
                    continue
                if tag == "include":
                    nested, nested_file = self.include(child, file.parent, inc_depth)
                    name = _text(child, "name") or nested.get("name")
                    pose, rel = self.pose(child) if child.find("pose") is not None else self.pose(nested)
                else:
                    nested, nested_file, name = child, file, child.get("name")
                    pose, rel = self.pose(child)
                if not name:
                    raise self.error(child, f"<{tag}> without a name")
                scoped = f"{scope}::{name}" if scope else name
                if scoped in frames or scoped == "__model__":
                    raise self.error(child, f"frame name {name!r} is used twice")
                if tag == "frame":
                    default = child.get("attached_to") or None
                elif tag == "joint":
                    default = _text(child, "child")
                    if not default:
                        raise self.error(child, "joint without child")
                else:
                    default = None
                target = rel if rel is not None else default
                frames[scoped] = (None if target is None else _scoped(scope, target), pose, child)
                if tag == "link":
                    links.append((scoped, child))
                elif tag in ("model", "include"):
                    # a nested model's frame is its scoped name; the chosen model's is __model__
                    stack.append((nested, nested_file, inc_depth + (tag == "include"), scoped, level + 1))
        if link is not None:
            names = [n for n, _ in links]
            if link not in names:
                listed = ", ".join(repr(n) for n in names[:8]) + (", ..." if len(names) > 8 else "")
                raise MeshError(f"the model has no link {link!r} (links: {listed})", self.source)
        base = np.linalg.inv(_resolve(link, frames, self)) if link is not None else np.eye(4)
        visual = 0
        for scoped, elem in links:
            if link is not None and scoped != link:
                continue
            scope = scoped.rpartition("::")[0]
            for collision in elem.findall("collision"):
                pose, rel = self.pose(collision)
                frame = _resolve(_scoped(scope, rel) if rel is not None else scoped, frames, self)
                self.geometry(collision, base @ frame @ pose)
            visual += len(elem.findall("visual"))
        if not self.parts.parts:
            what = f"link {link!r}" if link is not None else f"model {model.get('name')!r}"
            extra = f" (only {visual} visuals, which are not collision geometry)" if visual else ""
            raise MeshError(f"{what} has no collision geometry{extra}", self.source)

    def geometry(self, collision, t: np.ndarray) -> None:
        geom = collision.find("geometry")
        shapes = [] if geom is None else [c for c in geom if c.tag != "empty"]
        if not shapes:
            raise self.error(collision, "collision without geometry")
        shape = shapes[0]
        where, xml, src = self.xml.where(collision), self.xml, self.source

        def number(tag: str) -> float:
            child = shape.find(tag)
            return float(xml.floats(child if child is not None else shape, _text(shape, tag), 1, tag, src)[0])

        kind = shape.tag
        if kind == "box":
            size_elem = shape.find("size")
            size = xml.floats(size_elem if size_elem is not None else shape, _text(shape, "size"), 3, "size", src)
            self.parts.primitive("box", size, t, where)
        elif kind == "sphere":
            self.parts.primitive("sphere", (number("radius"),), t, where)
        elif kind in ("cylinder", "capsule"):
            self.parts.primitive(kind, (number("radius"), number("length")), t, where)
        elif kind == "ellipsoid":
            radii = xml.floats(shape, _text(shape, "radii"), 3, "radii", src)
            if np.any(radii <= 0):
                raise self.error(shape, "ellipsoid radii must be > 0")
            unit = sphere_mesh(1.0, tolerance_m=PRIMITIVE_TOLERANCE_M / float(radii.max()))
            self.parts.meshes([unit], t @ np.diag([*radii, 1.0]), where)
        elif kind == "mesh":
            if shape.find("submesh") is not None:
                raise self.error(shape, "submesh is not supported")
            uri = _text(shape, "uri")
            if not uri:
                raise self.error(shape, "mesh without uri")
            file = self._file_of(collision)
            path = self.parts.roots.resolve(uri, file.parent, self.source, what="mesh")
            scale = xml.floats(shape, _text(shape, "scale"), 3, "mesh scale", src, (1, 1, 1))
            self.parts.mesh_file(path, t, scale, where, reference=uri)
        else:
            hint = "box, sphere, cylinder, capsule, ellipsoid and mesh are; pick the gate's model or link"
            raise self.error(collision, f"<{kind}> geometry is not supported ({hint})")

    def _file_of(self, elem) -> Path:
        return self.xml.file_of(elem) or self.source


def _scoped(scope: str, name: str) -> str:
    """A frame name as seen from inside the model ``scope`` ("" is the chosen model)."""
    if name == "__model__":
        return scope or "__model__"
    return f"{scope}::{name}" if scope else name


def _resolve(name: str, frames: dict, reader: _Reader) -> np.ndarray:
    """The transform of the frame ``name`` in the chosen model's frame, without recursion."""
    chain = []
    cur = name
    while cur != "__model__":
        if cur not in frames:
            elem = frames[chain[-1]][2] if chain else None
            message = f"relative_to frame {cur!r} is not defined in the model"
            raise reader.error(elem, message) if elem is not None else MeshError(message, reader.source)
        if len(chain) > len(frames):
            raise reader.error(frames[cur][2], "relative_to frames form a cycle")
        chain.append(cur)
        target = frames[cur][0]
        # a frame without relative_to is relative to its model's frame
        cur = target if target is not None else (cur.rpartition("::")[0] or "__model__")
    t = np.eye(4)
    for n in reversed(chain):
        t = t @ frames[n][1]
    return t


def read_sdformat(root, xml: XmlSource, parts, link: str | None = None, model: str | None = None) -> None:
    """Add the collision geometry of one model of the SDFormat ``root`` to ``parts``, in the model's frame."""
    if root.tag != "sdf":
        raise MeshError(f"not SDFormat (root element <{root.tag}>, expected <sdf>)", parts.source)
    reader = _Reader(root, xml, parts)
    elem, path, depth = reader.pick(root, model)
    reader.read(elem, path, depth, link)
