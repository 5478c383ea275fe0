"""URDF collision geometry: boxes, cylinders and spheres (exact primitives) and meshes.

Racing-gate assets in open drone simulators are URDFs of boxes. Every link's
``<collision>`` elements are placed by the chain of joint origins from the root link
(joints at their zero position; ``rpy`` about the fixed axes X, Y, Z, ``R = Rz(yaw)
Ry(pitch) Rx(roll)``, checked against yourdfpy in ``tests/test_urdf_yourdfpy.py``),
walked without recursion and at most
:data:`~.assetxml.MAX_TREE_DEPTH` joints deep. ``link`` reads one link and the links below
it, in that link's frame. Mesh references (``filename``, relative to the URDF's folder,
``file://``, ``package://NAME/...`` through the package paths) are read only inside the
asset roots (:class:`~.parts.AssetRoots`); ``<mesh scale>`` scales the mesh per axis.
"""

from __future__ import annotations

import numpy as np

from ..errors import MeshError
from ..frames import matrix_from_rpy
from .assetxml import MAX_TREE_DEPTH, XmlSource

__all__ = ["read_urdf"]


def _origin(elem, xml: XmlSource, source) -> np.ndarray:
    t = np.eye(4)
    if elem is None:
        return t
    t[:3, :3] = matrix_from_rpy(xml.floats(elem, elem.get("rpy"), 3, "origin rpy", source, (0, 0, 0)))
    t[:3, 3] = xml.floats(elem, elem.get("xyz"), 3, "origin xyz", source, (0, 0, 0))
    return t


def _names(names) -> str:
    names = sorted(n for n in names if n is not None)
    return ", ".join(repr(n) for n in names[:8]) + (f", ... ({len(names)} in all)" if len(names) > 8 else "")


def read_urdf(root, xml: XmlSource, parts, link: str | None = None, model: str | None = None) -> None:
    """Add the collision geometry of the URDF ``root`` to ``parts`` (a :class:`~.formats.PartList`).

    The frame is the root link's, or ``link``'s when given (then only that link and the
    links below it are read).
    """
    source = parts.source
    if model is not None:
        raise MeshError(
            "model picks a model of an SDFormat file; a URDF is one robot (pick a link)", source, parameter="model"
        )
    links = {}
    for elem in root.findall("link"):
        name = elem.get("name")
        if name in links:
            raise xml.error(elem, f"link {name!r} is defined twice", source)
        links[name] = elem
    if not links:
        raise MeshError("URDF has no links", source)
    if link is not None and link not in links:
        raise MeshError(f"URDF has no link {link!r} (links: {_names(links)})", source)
    parent_of: dict[str, tuple[str, np.ndarray, object]] = {}
    for joint in root.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None:
            raise xml.error(joint, f"joint {joint.get('name')!r} lacks a parent or child", source)
        name = child.get("link")
        if name in parent_of:
            raise xml.error(joint, f"link {name!r} is the child of two joints", source)
        parent_of[name] = (parent.get("link"), _origin(joint.find("origin"), xml, source), joint)

    frames = _link_frames(links, parent_of, link, xml, source)
    for name, elem in links.items():
        base = frames[name]
        if base is None:  # not below the chosen link
            continue
        for collision in elem.findall("collision"):
            t = base @ _origin(collision.find("origin"), xml, source)
            _add_geometry(collision, t, xml, parts)
    if not parts.parts:
        raise MeshError("URDF has no collision geometry" + (f" at or below link {link!r}" if link else ""), source)


def _link_frames(links: dict, parent_of: dict, link: str | None, xml: XmlSource, source) -> dict:
    """Each link's transform in the root link's frame (or ``link``'s; None outside its subtree)."""
    frames: dict[str, np.ndarray | None] = {}
    depth: dict[str, int] = {}
    for name in links:
        chain = []
        cur = name
        while cur not in frames:
            if cur == link or cur not in parent_of:
                frames[cur] = np.eye(4) if (link is None or cur == link) else None
                depth[cur] = 0
                break
            if len(chain) > len(links):
                raise MeshError("URDF joints form a cycle", source)
            parent, _, joint = parent_of[cur]
            if parent not in links:
                raise xml.error(joint, f"joint parent link {parent!r} is not defined", source)
            chain.append(cur)
            cur = parent
        for child in reversed(chain):
            parent, t, joint = parent_of[child]
            depth[child] = depth[parent] + 1
            if depth[child] > MAX_TREE_DEPTH:
                raise xml.error(joint, f"the joint chain is more than {MAX_TREE_DEPTH} joints deep (limit)", source)
            frames[child] = None if frames[parent] is None else frames[parent] @ t
    return frames


def _add_geometry(collision, transform: np.ndarray, xml: XmlSource, parts) -> None:
    source = parts.source
    where = xml.where(collision)
    geom = collision.find("geometry")
    if geom is None or len(geom) == 0:
        raise xml.error(collision, "collision element without geometry", source)
    shape = geom[0]
    tag = shape.tag
    if tag == "box":
        parts.primitive("box", xml.floats(shape, shape.get("size"), 3, "box size", source), transform, where)
    elif tag == "cylinder":
        radius = xml.floats(shape, shape.get("radius"), 1, "cylinder radius", source)[0]
        length = xml.floats(shape, shape.get("length"), 1, "cylinder length", source)[0]
        parts.primitive("cylinder", (radius, length), transform, where)
    elif tag == "sphere":
        parts.primitive("sphere", xml.floats(shape, shape.get("radius"), 1, "sphere radius", source), transform, where)
    elif tag == "mesh":
        ref = shape.get("filename")
        if not ref:
            raise xml.error(shape, "mesh geometry without filename", source)
        path = parts.roots.resolve(ref, source.parent, source, what="mesh")
        scale = xml.floats(shape, shape.get("scale"), (1, 3), "mesh scale", source, (1, 1, 1))
        parts.mesh_file(path, transform, np.broadcast_to(scale, 3), where, reference=ref)
    else:
        raise xml.error(collision, f"unsupported collision geometry <{tag}>", source)
