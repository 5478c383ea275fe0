"""What ``sbc`` accepts as geometry: the documented limits on coordinates, grids, build time and meshes.

Each limit is checked before the work it protects (docs/reliability-maps.md lists them):

* coordinates (grid bounds, mesh vertices) within :data:`MAX_COORDINATE_M` of the origin, so
  that float32 storage and the spacing of the grid stay representable;
* at most :data:`MAX_GRID_NODES` nodes (a map is read whole into memory, 16 bytes a node);
* an estimated ESDF time (:func:`estimate_esdf_seconds`, a conservative rate) of at most
  :data:`MAX_BUILD_SECONDS`;
* at most :data:`MAX_FACES` triangles in a mesh file, told from the file's declared counts and
  size before it is loaded (:func:`check_mesh_file`).
"""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path

from ..errors import InputError, MeshError
from ..interrupts import check

__all__ = [
    "MAX_COORDINATE_M",
    "MAX_GRID_NODES",
    "MAX_BUILD_SECONDS",
    "MAX_FACES",
    "estimate_esdf_seconds",
    "check_esdf_time",
    "check_mesh_file",
    "check_face_count",
    "check_coordinates",
    "check_grid_coordinates",
]

#: Largest |coordinate| (m) of a grid node or mesh vertex: 10 km. Beyond it float32 distances
#: lose millimetres, and a gate is not kilometres wide (a mesh in the wrong units is).
MAX_COORDINATE_M = 1e4
#: Largest grid (nodes): 2^28, 4 GiB of distance and gradient when a map is read.
MAX_GRID_NODES = 1 << 28
#: Largest estimated ESDF time (s) of a build or an inflation.
MAX_BUILD_SECONDS = 3600.0
#: Largest triangle count of a mesh (a gate needs thousands; loading 1 M takes about 30 s and 2 GB).
MAX_FACES = 1_000_000

# Conservative costs on one core of a slow machine (measured about 1 us a node, 3.5 ns a
# node and triangle of a dense closed mesh, 70 ns a node and triangle of winding numbers on
# one core of a loaded 2-core VM, then rounded up).
_NODE_S = 1.5e-6
_NODE_FACE_S = 5e-9
_NODE_FACE_WINDING_S = 1e-7


def estimate_esdf_seconds(nodes: int, faces: int, closed: bool = True) -> float:
    """``nodes (c_n + faces (c_f + [open] c_w))``: a conservative one-core estimate of the ESDF time (s)."""
    per_face = _NODE_FACE_S + (0.0 if closed else _NODE_FACE_WINDING_S)
    return float(nodes) * (_NODE_S + float(faces) * per_face)


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h" if seconds < 1e6 else f"{seconds / 3600:.3g} h"


def check_esdf_time(nodes: int, faces: int, closed: bool = True, *, extent_m: float | None = None) -> float:
    """Refuse an ESDF whose estimate exceeds :data:`MAX_BUILD_SECONDS`; returns the estimate (s).

    ``extent_m`` (the mesh's largest extent) adds a hint when the mesh looks like millimetres.
    """
    seconds = estimate_esdf_seconds(nodes, faces, closed)
    if seconds <= MAX_BUILD_SECONDS:
        return seconds
    hint = ""
    if extent_m is not None and extent_m > 100:
        hint = f"; the mesh spans {extent_m:.4g} m: if it is in millimetres, scale it by 0.001"
    raise InputError(
        f"a grid of {nodes:,} nodes around {faces:,} triangles would take about {_duration(seconds)} "
        f"(conservative estimate), more than the limit of {_duration(MAX_BUILD_SECONDS)}: "
        f"use a coarser resolution_m or smaller bounds_m, or decimate the mesh{hint}",
        parameter="resolution_m",
    )


# ----------------------------------------------------------------------------- mesh files

_BLOCK = 1 << 24


def _count_tokens(path: Path, *patterns: bytes) -> int:
    """Occurrences of the ``patterns`` (of one length) in the file, read in blocks (interruptible between them)."""
    n, tail = 0, b""
    keep = len(patterns[0]) - 1
    with open(path, "rb") as f:
        while True:
            check()
            block = f.read(_BLOCK)
            if not block:
                return n
            data = tail + block
            # a match that ends in this block: the tail kept from the last one is shorter than a pattern
            n += sum(data.count(p) for p in patterns)
            tail = data[-keep:] if keep else b""


def _too_many(faces: int, path: Path, how: str) -> MeshError:
    return MeshError(
        f"mesh has {how} {faces:,} triangles, more than the limit of {MAX_FACES:,} "
        "(a gate needs far fewer: decimate it, e.g. with Blender's Decimate modifier or "
        "meshlab's quadric edge collapse)",
        path,
    )


def _stl_faces(path: Path, size: int) -> tuple[int, str]:
    with open(path, "rb") as f:
        head = f.read(84)
    if len(head) == 84:
        (count,) = struct.unpack("<I", head[80:84])
        if 84 + 50 * count == size:
            return count, "a declared"
    # ASCII (or a binary file whose count lies, which the reader refuses): count the facets
    return _count_tokens(path, b"endfacet"), ""


def _obj_faces(path: Path) -> tuple[int, str]:
    # a polygon of k corners is k - 2 triangles: the corners less two per face line bound it
    return _count_tokens(path, b"\nf ", b"\nf\t"), "at least"


def _ply_faces(path: Path) -> tuple[int, str]:
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    end = head.find(b"end_header")
    text = head[: end if end >= 0 else len(head)].decode("latin-1")
    m = re.search(r"^\s*element\s+face\s+(\d+)", text, re.MULTILINE)
    return (int(m.group(1)), "a declared") if m else (0, "")


def _off_faces(path: Path) -> tuple[int, str]:
    with open(path, "rb") as f:
        head = f.read(1 << 16).decode("latin-1")
    lines = [ln.split("#", 1)[0].strip() for ln in head.splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines:
        return 0, ""
    first = lines[0]
    rest = first[3:].split() if first.upper().startswith("OFF") else None
    counts = rest if rest else (lines[1].split() if len(lines) > 1 else [])
    try:
        return int(counts[1]), "a declared"
    except (IndexError, ValueError):
        return 0, ""


def _gltf_faces(doc: dict) -> int:
    """Triangles the glTF document declares: index (or position) counts of its triangle primitives / 3."""
    accessors = doc.get("accessors") if isinstance(doc.get("accessors"), list) else []
    total = 0
    for mesh in doc.get("meshes") or []:
        for prim in (mesh.get("primitives") or []) if isinstance(mesh, dict) else []:
            if not isinstance(prim, dict) or prim.get("mode", 4) not in (4, 5, 6):
                continue
            ref = prim.get("indices")
            if ref is None:
                ref = (prim.get("attributes") or {}).get("POSITION")
            if isinstance(ref, int) and 0 <= ref < len(accessors) and isinstance(accessors[ref], dict):
                count = accessors[ref].get("count", 0)
                total += count // 3 if isinstance(count, int) and count > 0 else 0
    return total


def _glb_faces(path: Path, size: int) -> tuple[int, str]:
    with open(path, "rb") as f:
        head = f.read(20)
        if len(head) < 20 or head[:4] != b"glTF":
            return 0, ""
        length, kind = struct.unpack("<II", head[12:20])
        if kind != 0x4E4F534A or length > min(size, 1 << 26):  # "JSON", no larger than the file
            return 0, ""
        text = f.read(length)
    try:
        doc = json.loads(text)
    except ValueError:
        return 0, ""
    return (_gltf_faces(doc), "a declared") if isinstance(doc, dict) else (0, "")


def _gltf_text_faces(path: Path, size: int) -> tuple[int, str]:
    if size > 1 << 26:
        return 0, ""
    try:
        doc = json.loads(path.read_bytes())
    except ValueError:
        return 0, ""
    return (_gltf_faces(doc), "a declared") if isinstance(doc, dict) else (0, "")


def check_mesh_file(path: str | Path) -> None:
    """Refuse a mesh file with more than :data:`MAX_FACES` triangles before loading it.

    The count is the file's own: the header count of a binary STL (checked against the file
    size), the facets of an ASCII STL, the face lines of an OBJ, the declared face element of
    a PLY or OFF, the accessor counts of a glTF/GLB. A count the file does not declare is
    left to the reader, and the loaded mesh is checked again.
    """
    path = Path(path)
    size = path.stat().st_size
    suffix = path.suffix.lower()
    if suffix == ".stl":
        faces, how = _stl_faces(path, size)
    elif suffix == ".obj":
        faces, how = _obj_faces(path)
    elif suffix == ".ply":
        faces, how = _ply_faces(path)
    elif suffix == ".off":
        faces, how = _off_faces(path)
    elif suffix == ".glb":
        faces, how = _glb_faces(path, size)
    elif suffix == ".gltf":
        faces, how = _gltf_text_faces(path, size)
    else:
        return
    if faces > MAX_FACES:
        raise _too_many(faces, path, how)


def check_face_count(faces: int, source) -> None:
    """Refuse a loaded surface of more than :data:`MAX_FACES` triangles (a count the file did not declare)."""
    if faces > MAX_FACES:
        raise _too_many(faces, Path(str(source)), "")


def check_coordinates(max_abs_m: float, source) -> None:
    """Refuse vertex coordinates beyond :data:`MAX_COORDINATE_M` (units?)."""
    if not max_abs_m <= MAX_COORDINATE_M:
        raise MeshError(
            f"mesh coordinates reach {max_abs_m:.3g} m, beyond the limit of {MAX_COORDINATE_M:g} m "
            "(wrong units? sbc works in metres)",
            source,
        )


def check_grid_coordinates(values, parameter: str, what: str | None = None) -> None:
    """Refuse grid coordinates (bounds, the last node) beyond :data:`MAX_COORDINATE_M`.

    The message starts with ``what`` (default: ``"<parameter> too large: coordinates reach"``).
    """
    worst = max((abs(float(v)) for v in values), default=0.0)
    if not worst <= MAX_COORDINATE_M:
        what = what or f"{parameter} too large: coordinates reach"
        raise InputError(
            f"{what} {worst:.3g} m, beyond the limit of +-{MAX_COORDINATE_M:g} m "
            "(float32 distances could not represent the map)",
            parameter=parameter,
        )
