"""Collada (``.dae``) files, checked before pycollada reads them (through trimesh).

A ``.dae`` file is XML from someone else. It is parsed here first, defused and bounded
(:mod:`.assetxml`), and the expansion of its scene graph is bounded: ``<instance_node>``
may use a node many times and nodes may use each other in chains, so a small file can
describe an exponential number of meshes or a cycle. Only a file that passes is handed to
pycollada. Its ``<asset><unit meter>`` is the length of one of its units in metres (as
Gazebo and RViz apply it); its ``<up_axis>`` is ignored, as Gazebo and RViz do (Gazebo's
Collada loader does not parse it: gazebo-classic issue 1305), so a ``Y_UP`` file maps as
its vertices are written. A ``<rotate>`` axis must be a unit vector: the specification
turns about the axis (as OpenGL's glRotate, which it follows, normalises it) while
Gazebo's loader (gz-math ``SetFromAxisAngle``) and pycollada put its raw components in
the matrix, which then also scales and shears, so a map could match one reading and not
the simulator's; such a file is refused. An axis within rounding of unit length
(:data:`ROTATE_AXIS_TOLERANCE`, exporters write 7 digits) is normalised in the text handed
to pycollada, so that every reading agrees.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import NamedTuple

from ..errors import MeshError
from .assetxml import XmlSource, local_name, read_xml

__all__ = ["MAX_DAE_BYTES", "MAX_DAE_INSTANCES", "ROTATE_AXIS_TOLERANCE", "CheckedCollada", "check_collada"]

#: Largest Collada file read, bytes (its arrays are text, about 3x a binary STL).
MAX_DAE_BYTES = 512 << 20
#: Most mesh instances the scene graph may expand to.
MAX_DAE_INSTANCES = 100_000
#: Largest ``| |axis| - 1 |`` of a ``<rotate>`` axis read (normalised); beyond, the file is refused.
ROTATE_AXIS_TOLERANCE = 1e-4
#: Deepest node nesting, counting instanced nodes (the readers walk it recursively).
_MAX_DAE_DEPTH = 64


class CheckedCollada(NamedTuple):
    """A Collada file that passed: its unit (m) and, when some ``<rotate>`` axes were not unit
    vectors, the file's bytes with them normalised (None: read the file as it is)."""

    unit_m: float
    data: bytes | None = None


def check_collada(path: Path) -> CheckedCollada:
    """Check the Collada file ``path``; return its unit (m) and text to read. Raises MeshError naming the file."""
    try:
        import collada  # noqa: F401  (pycollada, trimesh's Collada reader)
    except ImportError:
        raise MeshError("reading Collada (.dae) needs pycollada (pip install pycollada)", path) from None
    source = XmlSource()
    root = read_xml(path, source, max_bytes=MAX_DAE_BYTES, max_depth=_MAX_DAE_DEPTH + 16)
    if local_name(root.tag) != "COLLADA":
        raise MeshError(f"not a Collada file (root element <{local_name(root.tag)}>, expected <COLLADA>)", path)
    unit_m = 1.0
    for child in root:
        if local_name(child.tag) == "asset":
            for unit in child:
                if local_name(unit.tag) == "unit" and unit.get("meter") is not None:
                    try:
                        unit_m = float(unit.get("meter"))
                    except ValueError:
                        unit_m = math.nan
                    if not (math.isfinite(unit_m) and unit_m > 0):
                        raise source.error(unit, f"unit meter={unit.get('meter')!r} is not a number > 0", path)
    _check_instances(root, source, path)
    if not _rotations_need_normalising(root, source, path):
        return CheckedCollada(unit_m)
    return CheckedCollada(unit_m, _ROTATE.sub(_normalised_rotate, path.read_bytes()))


# <rotate ...>x y z angle</rotate>, with or without a namespace prefix
_ROTATE = re.compile(rb"<((?:[\w.-]+:)?rotate)(\s[^>]*)?>([^<]*)</\1\s*>")


def _rotate_values(text: str | None) -> list[float] | None:
    try:
        values = [float(v) for v in (text or "").split()]
    except ValueError:
        return None
    return values if len(values) == 4 and all(math.isfinite(v) for v in values) else None


def _rotations_need_normalising(root, source: XmlSource, path: Path) -> bool:
    """Whether some ``<rotate>`` axis is a unit vector only to rounding; refuse one that is not one at all."""
    need = False
    for elem in root.iter():
        if local_name(elem.tag) != "rotate":
            continue
        values = _rotate_values(elem.text)
        if values is None:
            continue  # pycollada refuses it with its own message
        norm = math.hypot(*values[:3])
        if norm == 0.0 and values[3] == 0.0:
            continue  # no rotation, however read
        if abs(norm - 1.0) > ROTATE_AXIS_TOLERANCE:
            axis = " ".join(f"{v:g}" for v in values[:3])
            raise source.error(
                elem,
                f"rotate axis ({axis}) is not a unit vector (length {norm:.6g}): the COLLADA spec turns about it, "
                "Gazebo and pycollada also scale by its length; write a unit axis",
                path,
            )
        need |= abs(norm - 1.0) > 1e-12
    return need


def _normalised_rotate(match: re.Match) -> bytes:
    values = _rotate_values(match.group(3).decode("ascii", "replace"))
    norm = math.hypot(*values[:3]) if values is not None else 0.0
    if norm == 0.0:
        return match.group(0)
    text = " ".join(repr(v / norm) for v in values[:3]) + f" {values[3]!r}"
    tag = match.group(1)
    return b"<" + tag + (match.group(2) or b"") + b">" + text.encode() + b"</" + tag + b">"


def _check_instances(root, source: XmlSource, path: Path) -> None:
    """Refuse scene graphs that expand to more than MAX_DAE_INSTANCES meshes, nest too deep, or loop."""
    nodes = {}
    for elem in root.iter():
        if local_name(elem.tag) == "node" and elem.get("id"):
            nodes[elem.get("id")] = elem
    # expanded (mesh count, depth) of each node, computed children first without recursion
    done: dict[int, tuple[int, int]] = {}
    for start in list(nodes.values()) + [e for e in root.iter() if local_name(e.tag) == "visual_scene"]:
        stack = [(start, False)]
        active: set[int] = set()
        while stack:
            elem, expanded = stack.pop()
            key = id(elem)
            if key in done:
                continue
            kids = _node_children(elem, nodes)
            if not expanded:
                if key in active:
                    raise source.error(elem, "nodes instance each other in a cycle", path)
                active.add(key)
                stack.append((elem, True))
                for kid in kids:
                    if id(kid) in active:
                        raise source.error(kid, "nodes instance each other in a cycle", path)
                    if id(kid) not in done:
                        stack.append((kid, False))
                continue
            count = sum(1 for e in elem if local_name(e.tag) in ("instance_geometry", "instance_controller"))
            depth = 0
            for kid in kids:
                c, d = done[id(kid)]
                count += c
                depth = max(depth, d)
            if count > MAX_DAE_INSTANCES:
                raise source.error(elem, f"the scene expands to more than {MAX_DAE_INSTANCES:,} meshes (limit)", path)
            if depth + 1 > _MAX_DAE_DEPTH:
                raise source.error(elem, f"nodes nest deeper than {_MAX_DAE_DEPTH} levels (limit)", path)
            done[key] = (count, depth + 1)
            active.discard(key)


def _node_children(elem, nodes: dict) -> list:
    """The nodes ``elem`` contains or instances (``<instance_node url="#id">``)."""
    kids = []
    for e in elem:
        name = local_name(e.tag)
        if name == "node":
            kids.append(e)
        elif name == "instance_node":
            target = nodes.get((e.get("url") or "").lstrip("#"))
            if target is not None:
                kids.append(target)
    return kids
