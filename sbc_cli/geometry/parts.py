"""Trimesh parts: the closed primitives (box, cylinder, sphere), the asset roots references resolve in,
and the triangle parts of a mesh file.

Mesh loading (:mod:`.mesh`) and the asset readers (:mod:`.urdf`, :mod:`.mjcf`, :mod:`.sdformat`)
are made of these parts. Asset files come from other people, so every file they reference is
read only if it resolves, after symlinks, inside one of the *asset roots*: by default the
folder of the file given, widened by ``asset_roots`` and the ``package_path`` folders. URLs,
and paths that resolve outside every root, are refused; nothing is downloaded.
"""

from __future__ import annotations

import io
import itertools
import math
import urllib.parse
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import MeshError
from .limits import check_mesh_file

__all__ = [
    "PRIMITIVE_TOLERANCE_M",
    "MAX_MESH_FILE_BYTES",
    "box_mesh",
    "cylinder_mesh",
    "sphere_mesh",
    "AssetRoots",
    "parts_from_file",
]

#: Largest surface-approximation error (m) of meshed cylinders, spheres and capsules. Their
#: tessellations are circumscribed, so the mesh contains the true solid and distances
#: to it are never larger than the true ones (conservative), by at most this much.
PRIMITIVE_TOLERANCE_M = 1e-4
#: Largest mesh file read (the file given or one an asset references), bytes.
MAX_MESH_FILE_BYTES = 512 << 20


# ----------------------------------------------------------------------------- primitives


def box_mesh(size_m, transform=None):
    """A closed box of edge lengths ``size_m`` (3,) centred at the origin, then ``transform`` (4, 4)."""
    import trimesh

    size = np.asarray(size_m, dtype=float)
    if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
        raise MeshError(f"box size must be 3 positive numbers, got {size_m!r}")
    return trimesh.creation.box(extents=size, transform=transform)


def _sections(radius_m: float, tolerance_m: float) -> int:
    """Polygon sides so that a circumscribed polygon is within ``tolerance_m`` of the circle."""
    # circumscribed n-gon: max distance from the circle is r (1/cos(pi/n) - 1)
    if radius_m <= tolerance_m:
        return 8
    n = math.pi / math.acos(1.0 / (1.0 + tolerance_m / radius_m))
    return int(min(max(8, math.ceil(n)), 512))


def cylinder_mesh(radius_m: float, length_m: float, transform=None, tolerance_m=PRIMITIVE_TOLERANCE_M):
    """A closed cylinder along z, circumscribed so it contains the true one (error <= tolerance_m)."""
    import trimesh

    if not (radius_m > 0 and length_m > 0 and math.isfinite(radius_m) and math.isfinite(length_m)):
        raise MeshError(f"cylinder needs radius and length > 0, got {radius_m!r}, {length_m!r}")
    n = _sections(radius_m, tolerance_m)
    r_out = radius_m / math.cos(math.pi / n)
    return trimesh.creation.cylinder(radius=r_out, height=length_m, sections=n, transform=transform)


def sphere_mesh(radius_m: float, transform=None, tolerance_m=PRIMITIVE_TOLERANCE_M):
    """A closed sphere, circumscribed so it contains the true one (error <= tolerance_m)."""
    import trimesh

    if not (radius_m > 0 and math.isfinite(radius_m)):
        raise MeshError(f"sphere needs radius > 0, got {radius_m!r}")
    for subdiv in range(1, 8):
        m = trimesh.creation.icosphere(subdivisions=subdiv, radius=1.0)
        # smallest distance from the centre to a face plane: scaling by its inverse
        # puts every face outside the unit sphere
        inner = float(np.min(np.einsum("ij,ij->i", m.triangles_center, m.face_normals)))
        if radius_m * (1.0 / inner - 1.0) <= tolerance_m or subdiv == 7:
            break
    m.apply_scale(radius_m / inner)
    if transform is not None:
        m.apply_transform(transform)
    return m


# ----------------------------------------------------------------------------- asset roots

# schemes that name a package (ROS) or a model (Gazebo) folder looked up in the package paths
_PACKAGE_SCHEMES = ("package", "model")


def _resolved_folders(folders) -> tuple[Path, ...]:
    out = []
    for f in folders:
        p = Path(f).expanduser().resolve()
        if p not in out:
            out.append(p)
    return tuple(out)


@dataclass(frozen=True)
class AssetRoots:
    """Where the files an asset references may be read: folders, resolved (symlinks followed).

    Attributes
    ----------
    roots : tuple of Path
        A referenced file is read only if it resolves inside one of these.
    packages : tuple of Path
        Folders that ``package://NAME/...`` and ``model://NAME/...`` look ``NAME`` up in: a
        subfolder ``NAME`` of one of them, or one of them that is itself named ``NAME``
        (``ROS_PACKAGE_PATH`` and ``GZ_SIM_RESOURCE_PATH`` entries are both of this kind).
        Each is a root too.
    """

    roots: tuple[Path, ...]
    packages: tuple[Path, ...] = ()

    @classmethod
    def for_file(cls, path, asset_roots=(), package_paths=()) -> AssetRoots:
        """The roots of the file ``path``: its folder, ``asset_roots`` and ``package_paths``."""
        packages = _resolved_folders(package_paths)
        return cls(_resolved_folders([Path(path).parent, *asset_roots, *packages]), packages)

    def contains(self, path: Path) -> bool:
        """Whether the resolved ``path`` lies inside a root."""
        return any(path == r or path.is_relative_to(r) for r in self.roots)

    def describe(self) -> str:
        return str(self.roots[0]) if len(self.roots) == 1 else "the asset roots " + ", ".join(map(str, self.roots))

    def resolve(self, reference: str, base: Path, source: Path, what: str = "reference") -> Path:
        """The file ``reference`` names, relative to the folder ``base``; refuse URLs and escapes.

        ``file://`` URIs and absolute paths are accepted inside a root; ``package://`` and
        ``model://`` are looked up in :attr:`packages`. Raises MeshError naming ``source``.
        """
        ref = urllib.parse.unquote(str(reference).strip())
        if not ref:
            raise MeshError(f"empty {what} file name", source)
        scheme = urllib.parse.urlparse(ref).scheme.lower()
        if scheme in _PACKAGE_SCHEMES:
            path = self._package_file(reference, ref[len(scheme) + 3 :], scheme, source, what)
        elif scheme == "file":
            parsed = urllib.parse.urlparse(ref)
            if parsed.netloc not in ("", "localhost"):
                raise MeshError(f"refusing {what} {reference!r}: URLs are not loaded (a remote file:// host)", source)
            path = Path(parsed.path).resolve()
        elif len(scheme) > 1:  # one letter is a Windows drive, not a scheme
            raise MeshError(f"refusing {what} {reference!r}: URLs are not loaded", source)
        else:
            path = (base / ref).resolve()
        if not self.contains(path):
            raise MeshError(
                f"refusing {what} {reference!r}: it leaves {self.describe()} (add a folder with asset_roots)",
                source,
                parameter="asset_roots",
            )
        return path

    def _package_file(self, reference: str, rest: str, scheme: str, source: Path, what: str) -> Path:
        name, _, relative = rest.partition("/")
        if not name or name in (".", "..") or "\\" in name:
            raise MeshError(f"refusing {what} {reference!r}: {name!r} is not a {scheme} name", source)
        candidates = [p / name for p in self.packages if (p / name).is_dir()]
        candidates += [p for p in self.packages if p.name == name]
        if source.resolve().parent.name == name:  # the file's own model or package folder
            candidates.append(source.resolve().parent)
        if not candidates and len(self.packages) == 1:
            # one folder given that is neither named NAME nor holds it: it is the package itself
            candidates.append(self.packages[0])
        if not candidates:
            if not self.packages:
                raise MeshError(
                    f"{what} {reference!r} needs package_path to resolve {scheme}://{name}",
                    source,
                    parameter="package_path",
                )
            raise MeshError(
                f"{what} {reference!r}: no {scheme} {name!r} in package_path ({', '.join(map(str, self.packages))})",
                source,
                parameter="package_path",
            )
        for folder in candidates:
            path = (folder / relative).resolve()
            if path.exists() or folder is candidates[-1]:
                return path
        raise AssertionError("unreachable")  # pragma: no cover


class _ConfinedResolver:
    """A trimesh resolver that reads names relative to ``base`` and only inside the asset roots."""

    def __init__(self, base: Path, roots: AssetRoots, source: Path):
        self.base = base.resolve()
        self.roots = roots
        self.source = source

    def _path(self, name: str) -> Path:
        return self.roots.resolve(name, self.base, self.source)

    def get(self, name: str) -> bytes:
        path = self._path(name)
        if not path.is_file():
            raise MeshError(f"referenced file {name!r} not found", self.source)
        _check_size(path, self.source)
        return path.read_bytes()

    def __getitem__(self, name):
        return self.get(name)

    def __contains__(self, name) -> bool:
        try:
            return self._path(name).is_file()
        except MeshError:
            return False

    def namespaced(self, namespace: str):
        return _ConfinedResolver(self._path(namespace), self.roots, self.source) if namespace else self

    def keys(self):
        # trimesh looks names up case-insensitively in these; the folder's own files suffice
        return (p.name for p in itertools.islice(self.base.iterdir(), 10_000) if p.is_file())

    def write(self, name, data):
        raise MeshError("refusing to write while loading", self.source)


# ----------------------------------------------------------------------------- files


def _check_size(path: Path, source: Path) -> None:
    size = path.stat().st_size
    if size > MAX_MESH_FILE_BYTES:
        where = "" if path == source else f"{path.name}: "
        raise MeshError(
            f"{where}file is {size:,} bytes, more than the {MAX_MESH_FILE_BYTES:,} bytes read (limit)", source
        )


def parts_from_file(path: Path, roots: AssetRoots | None = None) -> list:
    """The triangle parts (trimesh.Trimesh, in the file's frame, metres) of a trimesh-loadable file.

    Files the mesh references (textures, glTF buffers) are read only inside ``roots``
    (default: the file's folder). A Collada file is checked first (:mod:`.collada`: bounded,
    its ``<rotate>`` axes unit vectors) and scaled by its ``<unit meter>``.
    """
    import trimesh

    path = Path(path)
    roots = roots if roots is not None else AssetRoots.for_file(path)
    kind = path.suffix.lstrip(".").lower()
    _check_size(path, path)
    check_mesh_file(path)  # the declared triangle count, before anything is loaded
    unit_m, data = 1.0, None
    if kind == "dae":
        from .collada import check_collada

        unit_m, data = check_collada(path)
    resolver = _ConfinedResolver(path.parent, roots, path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # process=False: trimesh would otherwise drop NaN vertices before we can refuse them
            source = str(path) if data is None else io.BytesIO(data)
            scene = trimesh.load_scene(source, file_type=kind, resolver=resolver, allow_remote=False, process=False)
    except MeshError:
        raise
    except ImportError as exc:  # the installation, not the file
        raise MeshError(f"cannot read mesh: a module the reader needs is missing ({exc}); reinstall sbc", path) from exc
    except Exception as exc:
        raise MeshError(f"cannot read mesh: {_one_line(exc)}", path) from exc
    parts = []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry.get(geom_name)
        if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
            parts.append(geom.copy().apply_transform(transform))
    if not parts:
        raise MeshError("file contains no triangles", path)
    if unit_m != 1.0:
        for p in parts:
            p.apply_scale(unit_m)
    return parts


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
