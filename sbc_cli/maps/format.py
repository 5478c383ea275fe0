"""The ``sbc-esdf`` HDF5 map format (see ``docs/map-format.md``): writing, validating, reading.

Layout, version 1::

    /distance   float32 (nx, ny, nz)     signed distance, m (positive outside)
    /gradient   float32 (nx, ny, nz, 3)  unit gradient of the distance
    /obstacle/vertices float64 (n, 3), /obstacle/faces int64 (f, 3)   the surface used
    root attributes: format, format_version, origin_m, resolution_m, shape, frame, units,
    source, source_sha256, created_by, build_* parameters; later commands add groups
    (e.g. /inflation) with their own attributes.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from ..atomic import atomic_path
from ..errors import MapFormatError
from ..geometry.grid import Grid
from ..geometry.limits import MAX_COORDINATE_M, MAX_GRID_NODES
from ..interrupts import check

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "MapData",
    "MapWriter",
    "read_map",
    "read_attrs",
    "ALLOWED_FILTERS",
    "MAX_MAP_NODES",
    "sha256_file",
    "write_xdmf",
]

FORMAT = "sbc-esdf"
FORMAT_VERSION = 1
_CHUNK = 16


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass
class MapData:
    """A map read into memory.

    Attributes
    ----------
    grid : Grid
    distance : ndarray, float32, shape (nx, ny, nz)
    gradient : ndarray, float32, shape (nx, ny, nz, 3)
    attrs : dict
        Root attributes (numpy arrays converted to lists).
    groups : dict
        Attributes of each provenance group, by group name (e.g. ``"inflation"``).
    vertices, faces : ndarray or None
        The obstacle surface the map was built from, when stored.
    """

    grid: Grid
    distance: np.ndarray
    gradient: np.ndarray
    attrs: dict
    groups: dict = field(default_factory=dict)
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None


def _plain(value):
    """HDF5 attribute value as a plain Python value."""
    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    if isinstance(value, str) and (value == "null" or value[:1] in "[{"):
        # None, dicts and string lists are stored as JSON text (see _attr_value)
        try:
            return json.loads(value)
        except (ValueError, RecursionError):  # not JSON after all, or nested beyond any real value
            return value
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()] if value.dtype.kind in "SO" else value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _attr_value(value):
    """A Python value as something h5py stores as an attribute (None and dicts as JSON text)."""
    if value is None or isinstance(value, dict):
        return json.dumps(value)
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, str) for v in value):
        return json.dumps(list(value))
    return value


class MapWriter:
    """Write a map slab by slab into a temporary file that is renamed into place on success.

    Use as a context manager::

        with MapWriter(path, grid, attrs, force=True) as w:
            w.write_slab(slice(0, 16), d, g)
            ...
            w.set_obstacle(vertices, faces)

    An exception inside the block (or Ctrl-C) leaves no file at ``path``.
    """

    def __init__(self, path: str | Path, grid: Grid, attrs: dict, force: bool = False):
        self.path = Path(path)
        self.grid = grid
        self.attrs = attrs
        self.force = force
        self._atomic = None
        self._file = None
        self._written = np.zeros(grid.shape[0], dtype=bool)

    def __enter__(self):
        h5py = _h5py()

        self._atomic = atomic_path(self.path, self.force)
        tmp = self._atomic.__enter__()
        try:
            f = h5py.File(tmp, "w")
            shape = self.grid.shape
            chunk = tuple(min(_CHUNK, n) for n in shape)
            kw = dict(compression="gzip", compression_opts=1, shuffle=True)
            f.create_dataset("distance", shape=shape, dtype="f4", chunks=chunk, **kw)
            f.create_dataset("gradient", shape=(*shape, 3), dtype="f4", chunks=(*chunk, 3), **kw)
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["origin_m"] = np.asarray(self.grid.origin_m)
            f.attrs["resolution_m"] = np.asarray(self.grid.resolution_m)
            f.attrs["shape"] = np.asarray(shape, dtype=np.int64)
            f.attrs["frame"] = "gate"
            f.attrs["units"] = "m"
            f.attrs["created_by"] = f"sbc {__version__}"
            for key, value in self.attrs.items():
                f.attrs[key] = _attr_value(value)
        except BaseException as exc:
            self._atomic.__exit__(type(exc), exc, exc.__traceback__)
            raise
        self._file = f
        return self

    def write_slab(self, x_slice: slice, distance: np.ndarray, gradient: np.ndarray):
        """Store the nodes ``[x_slice, :, :]``."""
        self._file["distance"][x_slice] = distance
        self._file["gradient"][x_slice] = gradient
        self._written[x_slice] = True

    def write_group(self, name: str, attrs: dict):
        """A provenance group ``/name`` with the given attributes."""
        g = self._file.require_group(name)
        for key, value in attrs.items():
            g.attrs[key] = _attr_value(value)

    def set_obstacle(self, vertices: np.ndarray, faces: np.ndarray):
        """Store the obstacle surface the map was computed from."""
        g = self._file.require_group("obstacle")
        g.create_dataset("vertices", data=np.asarray(vertices, dtype=np.float64))
        g.create_dataset("faces", data=np.asarray(faces, dtype=np.int64))

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None and not self._written.all():
                raise MapFormatError("internal error: not every slab of the map was written", self.path)
        except BaseException as err:
            exc_type, exc, tb = type(err), err, err.__traceback__
            self._file.close()
            self._atomic.__exit__(exc_type, exc, tb)
            raise
        self._file.close()
        return self._atomic.__exit__(exc_type, exc, tb)


# ----------------------------------------------------------------------------- reading (untrusted files)

#: Filters a map's datasets may use (HDF5 filter id: name): what sbc writes (deflate, shuffle)
#: and the others h5py ships. Anything else is refused before any data is read.
ALLOWED_FILTERS = {1: "deflate (gzip)", 2: "shuffle", 3: "fletcher32", 6: "scale-offset", 32000: "lzf"}
#: Largest map a reader accepts (nodes; 16 bytes each once read): the largest grid build-map makes.
MAX_MAP_NODES = MAX_GRID_NODES
#: Largest stored obstacle surface (bytes of /obstacle/vertices or /obstacle/faces).
MAX_SURFACE_BYTES = 1 << 30
#: Largest attribute (bytes): attributes are short texts and triples.
MAX_ATTRIBUTE_BYTES = 1 << 20
# largest chunk (bytes) a reader decompresses at once (sbc writes 16^3 x 3 float32 = 48 KiB)
_MAX_CHUNK_BYTES = 1 << 26

# HDF5 loads a shared library for a filter it does not know, from HDF5_PLUGIN_PATH or its
# default folders: a map is untrusted, so this process lets it load none (see _h5py).
_NO_PLUGIN_FOLDER = os.path.join(os.devnull, "sbc-no-hdf5-plugins")
_plugins_off = False


def _h5py():
    """h5py, set up so that HDF5 never searches for or loads a filter plugin in this process.

    Before h5py is first imported, ``HDF5_PLUGIN_PATH`` is pointed at a folder that cannot
    exist and ``HDF5_PLUGIN_PRELOAD`` is set to ``::`` (HDF5's "no plugins"); the search path
    table is emptied as well, for a process that imported h5py before sbc did.
    """
    global _plugins_off
    if "h5py" not in sys.modules:
        os.environ["HDF5_PLUGIN_PATH"] = _NO_PLUGIN_FOLDER
        os.environ["HDF5_PLUGIN_PRELOAD"] = "::"
    import h5py

    if not _plugins_off:
        from h5py import h5pl

        while h5pl.size():
            h5pl.remove(0)
        _plugins_off = True
    return h5py


_GCOL = b"GCOL\x01\x00\x00\x00"  # a global heap collection: signature, version 1, reserved


def _check_global_heaps(path: Path) -> None:
    """Refuse a file whose global heaps (where HDF5 keeps variable-length strings) are inconsistent.

    HDF5 walks a collection object by object, each ``16 + size`` bytes (8-aligned), and loops
    forever on an object of size 0 or one that runs past the collection (a damaged file): the
    walk is done here first, on every collection in the file (found by their signature).
    """
    size = path.stat().st_size
    with open(path, "rb") as f:
        pos, tail = 0, b""
        while True:
            check()
            block = f.read(1 << 24)
            if not block:
                return
            data = tail + block
            base = pos - len(tail)
            at = data.find(_GCOL)
            while at >= 0:
                _check_collection(f, path, base + at, size)
                at = data.find(_GCOL, at + 1)
            tail = data[-(len(_GCOL) - 1) :]
            pos += len(block)


def _check_collection(f, path: Path, start: int, file_bytes: int) -> None:
    here = f.tell()
    f.seek(start + 8)
    length = int.from_bytes(f.read(8), "little")
    bad = MapFormatError(f"the global heap at byte {start} is damaged (an HDF5 reader could loop on it)", path)
    if length < 16 + 16 or start + length > file_bytes:
        raise bad
    body = f.read(length - 16)
    f.seek(here)
    p = 0
    while p < len(body):
        if p + 16 > len(body):
            break  # too little left for an object header: free space
        index = int.from_bytes(body[p : p + 2], "little")
        size = int.from_bytes(body[p + 8 : p + 16], "little")
        need = size if index == 0 else 16 + (-(-size // 8) * 8)
        if need < 16 or p + need > len(body):
            raise bad
        p += need


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


@dataclass(frozen=True)
class _DatasetInfo:
    """What a dataset declares, read from its headers (no data): checked before it is read."""

    name: str
    shape: tuple
    dtype: np.dtype
    layout: int
    filters: tuple[int, ...]
    storage_bytes: int
    chunks: tuple | None
    stored_chunks: int | None
    offset: int | None


def _dataset_info(ds, name: str) -> _DatasetInfo:
    """Headers of an h5py dataset (h5py calls only; the caller turns their errors into MapFormatError)."""
    from h5py import h5d

    dcpl = ds.id.get_create_plist()
    layout = dcpl.get_layout()
    filters = tuple(int(dcpl.get_filter(i)[0]) for i in range(dcpl.get_nfilters()))
    stored = offset = None
    if layout == h5d.CHUNKED:
        stored = int(ds.id.get_num_chunks())
    elif layout == h5d.CONTIGUOUS:
        offset = ds.id.get_offset()
    return _DatasetInfo(
        name, tuple(ds.shape), ds.dtype, layout, filters, int(ds.id.get_storage_size()), ds.chunks, stored, offset
    )


def _check_dataset(info: _DatasetInfo, kinds: str, max_bytes: int, file_bytes: int, path: Path) -> None:
    """Refuse a dataset by its headers: type, declared size, filters and stored bytes (before reading it)."""
    from h5py import h5d

    where = f"dataset /{info.name}"
    if info.dtype.kind not in kinds or info.dtype.itemsize > 8 or info.dtype.fields is not None:
        raise MapFormatError(
            f"{where} has type {info.dtype}, expected {'floating point' if kinds == 'f' else 'integers'}", path
        )
    nbytes = math.prod(info.shape) * info.dtype.itemsize
    if nbytes > max_bytes:
        raise MapFormatError(
            f"{where} declares {info.shape} values ({nbytes / 2**30:.3g} GiB), more than the limit of "
            f"{max_bytes / 2**30:.3g} GiB",
            path,
        )
    for code in info.filters:
        if code not in ALLOWED_FILTERS:
            known = ", ".join(ALLOWED_FILTERS.values())
            raise MapFormatError(f"{where} is compressed with filter {code}, not supported (sbc reads {known})", path)
    if info.layout == h5d.CONTIGUOUS:
        # the bytes must all be in the file: a dataset never written would read as fill values
        if nbytes and (info.offset is None or info.storage_bytes < nbytes or info.offset + nbytes > file_bytes):
            raise MapFormatError(f"{where} declares {nbytes:,} bytes that the file does not hold (truncated?)", path)
    elif info.layout == h5d.CHUNKED:
        if info.chunks is None or len(info.chunks) != len(info.shape):
            raise MapFormatError(f"{where} has chunks {info.chunks} that do not match its shape {info.shape}", path)
        chunk_bytes = math.prod(info.chunks) * info.dtype.itemsize
        if any(c > max(n, 1) for c, n in zip(info.chunks, info.shape, strict=True)) or chunk_bytes > _MAX_CHUNK_BYTES:
            raise MapFormatError(f"{where} has chunks {info.chunks} larger than its shape {info.shape}", path)
        expected = math.prod(-(-n // c) for n, c in zip(info.shape, info.chunks, strict=True)) if nbytes else 0
        if info.stored_chunks != expected or info.storage_bytes > file_bytes:
            raise MapFormatError(
                f"{where} holds {info.stored_chunks:,} of its {expected:,} chunks (truncated or never written?)", path
            )
    elif info.layout != h5d.COMPACT:
        raise MapFormatError(f"{where} has a storage layout sbc does not read ({info.layout})", path)


def _read_attrs(attrs, where: str, path: Path) -> dict:
    """Raw values of an attribute set, each checked for size before it is read (h5py calls)."""
    out = {}
    for name in list(attrs.keys()):
        aid = attrs.get_id(name)
        if aid.get_storage_size() > MAX_ATTRIBUTE_BYTES:
            raise MapFormatError(f"attribute {name} of {where} is larger than {MAX_ATTRIBUTE_BYTES:,} bytes", path)
        out[name] = attrs[name]
    return out


def _self_contained_problems(f) -> list[str]:
    """External links, soft links, external raw storage and virtual datasets anywhere in the file (h5py calls)."""
    h5py = _h5py()
    problems = []

    def visit(name, link):
        if isinstance(link, (h5py.ExternalLink, h5py.SoftLink)):
            kind = "external link" if isinstance(link, h5py.ExternalLink) else "soft link"
            problems.append(f"{kind} /{name}")
            return None
        obj = f.get(name)
        if isinstance(obj, h5py.Dataset):
            if obj.is_virtual:
                problems.append(f"virtual dataset /{name}")
            elif obj.external:
                problems.append(f"external dataset /{name}")
        return None

    f.visititems_links(visit)
    return problems


def _check_self_contained(f, path: Path):
    """Refuse external links, external raw storage and virtual datasets anywhere in the file."""
    try:
        problems = _self_contained_problems(f)
    except Exception as exc:  # h5py/HDF5 on a damaged file; our checks above raise nothing of this kind
        raise MapFormatError(f"cannot read the file's structure (damaged?): {_one_line(exc)}", path) from exc
    if problems:
        raise MapFormatError(f"map is not self-contained ({problems[0]})", path)


def _open(path: str | Path):
    h5py = _h5py()
    path = Path(path)
    if not path.exists():
        raise MapFormatError("no such file", path)
    if not path.is_file():
        raise MapFormatError("not a file", path)
    try:
        if not h5py.is_hdf5(path):
            raise MapFormatError("not an HDF5 file", path)
    except MapFormatError:
        raise
    except Exception as exc:
        raise MapFormatError(f"cannot open HDF5 file: {exc}", path) from exc
    _check_global_heaps(path)
    try:
        return h5py.File(path, "r")
    except MapFormatError:
        raise
    except Exception as exc:
        raise MapFormatError(f"cannot open HDF5 file: {exc}", path) from exc


@dataclass(frozen=True)
class _Headers:
    """Everything a map declares, read without its data: root attributes, datasets, groups."""

    attrs: dict
    datasets: dict  # name -> _DatasetInfo for distance, gradient, obstacle/vertices, obstacle/faces
    groups: dict  # group name -> raw attributes
    file_bytes: int


def _headers(f, path: Path) -> _Headers:
    h5py = _h5py()
    try:
        attrs = _read_attrs(f.attrs, "the map", path)
        datasets = {}
        for name in ("distance", "gradient", "obstacle/vertices", "obstacle/faces"):
            obj = f.get(name) if name.split("/")[0] in f else None
            if isinstance(obj, h5py.Dataset):
                datasets[name] = _dataset_info(obj, name)
        groups = {
            name: _read_attrs(obj.attrs, f"/{name}", path)
            for name, obj in f.items()
            if isinstance(obj, h5py.Group) and name != "obstacle"
        }
    except MapFormatError:
        raise
    except Exception as exc:  # h5py/HDF5 reading headers of a damaged file
        raise MapFormatError(f"cannot read the map's headers (damaged?): {_one_line(exc)}", path) from exc
    return _Headers(attrs, datasets, groups, path.stat().st_size)


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _real_triple(value, name: str, kinds: str, path: Path) -> np.ndarray:
    """An attribute that must be 3 numbers of the given kinds (never bools or text)."""
    a = np.asarray(value) if isinstance(value, (np.ndarray, list, tuple, np.generic, int, float)) else None
    if a is None or a.dtype.kind not in kinds or a.shape != (3,):
        what = "integers" if kinds == "iu" else "numbers"
        raise MapFormatError(f"attribute {name} must be 3 {what}, got {_short(value)}", path)
    return a


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _plain_attrs(raw: dict, where: str, path: Path) -> dict:
    out = {}
    for key, value in raw.items():
        if isinstance(value, np.ndarray) and value.dtype.kind not in "biufSUO":
            raise MapFormatError(f"attribute {key} of {where} has an unsupported type {value.dtype}", path)
        if isinstance(value, np.generic) and value.dtype.kind not in "biufSU":
            raise MapFormatError(f"attribute {key} of {where} has an unsupported type {value.dtype}", path)
        out[key] = _plain(value)
    return out


#: Optional root attributes later commands compute with, and their types.
_OPTIONAL_NUMBERS = ("obstacle_offset_m", "inflation_error_bound_m")


def _validated_headers(h: _Headers, path: Path) -> tuple[Grid, dict]:
    raw = h.attrs
    fmt = raw.get("format")
    fmt = fmt.decode("utf-8", "replace") if isinstance(fmt, (bytes, np.bytes_)) else fmt
    if not isinstance(fmt, str) or fmt != FORMAT:
        raise MapFormatError(f"not an {FORMAT} map (format attribute is {_short(_plain(fmt))})", path)
    version = raw.get("format_version")
    if not _is_int(version):
        raise MapFormatError(f"format_version {_short(_plain(version))} is not an integer", path)
    version = int(version)
    if version > FORMAT_VERSION:
        raise MapFormatError(
            f"map format version {version} is newer than this sbc reads ({FORMAT_VERSION}); upgrade sbc", path
        )
    if version < 1:
        raise MapFormatError(f"map format version {version} is not valid", path)
    for name in ("distance", "gradient"):
        if name not in h.datasets:
            raise MapFormatError(f"dataset /{name} is missing", path)
    for key in ("origin_m", "resolution_m"):
        if key not in raw:
            raise MapFormatError(f"attribute {key} is missing", path)
    origin = _real_triple(raw["origin_m"], "origin_m", "iuf", path).astype(float)
    res = _real_triple(raw["resolution_m"], "resolution_m", "iuf", path).astype(float)
    d, g = h.datasets["distance"], h.datasets["gradient"]
    if len(d.shape) != 3 or g.shape != (*d.shape, 3):
        raise MapFormatError(f"shapes disagree: distance {d.shape}, gradient {g.shape}", path)
    if not np.all(np.isfinite(origin)):
        raise MapFormatError("origin_m and resolution_m need 3 finite values each", path)
    if not np.all(np.isfinite(res)) or np.any(res <= 0):
        raise MapFormatError(f"resolution_m must be > 0, got {res.tolist()}", path)
    if "shape" in raw:
        shape_attr = _real_triple(raw["shape"], "shape", "iu", path)
        if tuple(shape_attr.tolist()) != tuple(d.shape):
            raise MapFormatError(f"shape attribute {shape_attr.tolist()} disagrees with distance {d.shape}", path)
    if min(d.shape) < 2:
        raise MapFormatError(f"grid needs at least 2 nodes per axis, got {d.shape}", path)
    if math.prod(d.shape) > MAX_MAP_NODES:
        raise MapFormatError(
            f"map declares {d.shape} = {math.prod(d.shape):,} nodes, more than the limit of {MAX_MAP_NODES:,}", path
        )
    for key in _OPTIONAL_NUMBERS:
        value = raw.get(key)
        number = isinstance(value, (float, np.floating)) or _is_int(value)
        if key in raw and not (number and math.isfinite(float(value))):
            raise MapFormatError(f"attribute {key} must be a finite number, got {_short(_plain(value))}", path)
    if "mesh_closed" in raw and not isinstance(raw["mesh_closed"], (bool, np.bool_)):
        raise MapFormatError(f"attribute mesh_closed must be a bool, got {_short(_plain(raw['mesh_closed']))}", path)
    node_bytes = MAX_MAP_NODES * 8 * 3  # float64 gradients at the node limit
    _check_dataset(d, "f", node_bytes, h.file_bytes, path)
    _check_dataset(g, "f", node_bytes, h.file_bytes, path)
    v, fc = h.datasets.get("obstacle/vertices"), h.datasets.get("obstacle/faces")
    if v is not None and fc is not None:
        _check_dataset(v, "f", MAX_SURFACE_BYTES, h.file_bytes, path)
        _check_dataset(fc, "iu", MAX_SURFACE_BYTES, h.file_bytes, path)
        if len(v.shape) != 2 or v.shape[1] != 3 or len(fc.shape) != 2 or fc.shape[1] != 3:
            raise MapFormatError("obstacle vertices/faces must have shapes (n, 3) and (f, 3)", path)
    grid = Grid(tuple(origin), tuple(res), tuple(d.shape))
    reach = float(np.abs(grid.bounds_m).max())
    if not reach <= MAX_COORDINATE_M:
        raise MapFormatError(f"grid reaches {reach:.3g} m, beyond the limit of +-{MAX_COORDINATE_M:g} m", path)
    return grid, _plain_attrs(raw, "the map", path)


def _validated(f, path: Path) -> tuple[Grid, dict]:
    _check_self_contained(f, path)
    h = _headers(f, path)
    grid, attrs = _validated_headers(h, path)
    for name, a in h.groups.items():
        _plain_attrs(a, f"/{name}", path)
    return grid, attrs


#: Seconds a child process may take to read a map's headers (they take milliseconds).
HEADER_PROBE_TIMEOUT_S = 20.0


def _probe_headers(path: Path) -> None:
    """Read the headers of ``path`` first in a forked child, so that HDF5 crashing or looping on a
    damaged file (it segfaults on some damaged object headers and loops on some damaged heaps)
    ends the child, not this process: then the file is refused. Linux only (fork is not safe
    elsewhere); the reading that follows in this process is the same, so it is then safe. Not
    with other Python threads running: one of them could hold a lock (h5py's) the child needs.
    """
    import signal
    import threading
    import time

    if not sys.platform.startswith("linux") or threading.active_count() > 1:
        return

    pid = os.fork()
    if pid == 0:  # the child: read, and report only by its exit status
        import faulthandler

        faulthandler.disable()  # a crash is the answer here, not a traceback on the user's terminal
        code = 0
        try:
            with _open(path) as f:
                _validated(f, path)
        except MapFormatError:
            pass
        except BaseException:
            code = 3
        os._exit(code)
    t0 = time.monotonic()
    try:
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            check()
            if time.monotonic() - t0 > HEADER_PROBE_TIMEOUT_S:
                raise MapFormatError(
                    f"reading the file's HDF5 headers did not end within {HEADER_PROBE_TIMEOUT_S:g} s (damaged?)", path
                )
            time.sleep(0.002)
    except BaseException:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        raise
    if os.WIFSIGNALED(status):
        name = signal.Signals(os.WTERMSIG(status)).name
        raise MapFormatError(f"the HDF5 library crashed ({name}) reading the file's headers: the file is damaged", path)


def read_attrs(path: str | Path) -> tuple[Grid, dict, dict]:
    """Validate a map and return its grid, root attributes and provenance groups (no arrays read)."""
    path = Path(path)
    _probe_headers(path)
    with _open(path) as f:
        _check_self_contained(f, path)
        h = _headers(f, path)
        grid, attrs = _validated_headers(h, path)
    return grid, attrs, {name: _plain_attrs(a, f"/{name}", path) for name, a in h.groups.items()}


def read_map(path: str | Path) -> MapData:
    """Read and validate a whole map; a map is untrusted, so everything is checked before data is read.

    Raises
    ------
    MapFormatError
        Not HDF5, foreign format, newer version, not self-contained (external links,
        external or virtual datasets), attributes of the wrong type, shapes and attributes
        that disagree, declared sizes beyond the limits or not held by the file, filters
        other than :data:`ALLOWED_FILTERS`, non-finite values, faces indexing missing vertices.
    """
    path = Path(path)
    _probe_headers(path)
    with _open(path) as f:
        _check_self_contained(f, path)
        h = _headers(f, path)
        grid, attrs = _validated_headers(h, path)
        groups = {name: _plain_attrs(a, f"/{name}", path) for name, a in h.groups.items()}
        surface = "obstacle/vertices" in h.datasets and "obstacle/faces" in h.datasets
        try:
            distance = f["distance"][...]
            check()
            gradient = f["gradient"][...]
            check()
            verts = faces = None
            if surface:
                verts = f["obstacle/vertices"][...]
                faces = f["obstacle/faces"][...]
        except Exception as exc:  # HDF5 reading the data of a damaged file (h5py calls only)
            raise MapFormatError(f"cannot read map data (truncated or corrupted?): {_one_line(exc)}", path) from exc
    distance = distance.astype(np.float32, copy=False)
    gradient = gradient.astype(np.float32, copy=False)
    if not np.all(np.isfinite(distance)) or not np.all(np.isfinite(gradient)):
        raise MapFormatError("map contains NaN or infinite values", path)
    if verts is not None:
        verts, faces = verts.astype(np.float64), faces.astype(np.int64)
        if not np.all(np.isfinite(verts)):
            raise MapFormatError("obstacle vertices contain NaN or infinite values", path)
        if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
            raise MapFormatError("obstacle faces index missing vertices", path)
    return MapData(grid, distance, gradient, attrs, groups, verts, faces)


def write_xdmf(map_path: str | Path, grid: Grid, force: bool = False) -> Path:
    """Write ``<map>.xmf`` next to the map so ParaView can open it (XDMF 3, pointing at the HDF5 datasets).

    ParaView takes the fastest-varying array axis as its X; the map stores
    ``(nx, ny, nz)`` with z fastest, so in ParaView X, Y, Z show the map's z, y, x
    (coordinates and gradient components are relabelled consistently).
    """
    map_path = Path(map_path)
    out = map_path.with_suffix(".xmf")
    nx, ny, nz = grid.shape
    o, r = grid.origin_m, grid.resolution_m
    h5 = map_path.name
    fmt = lambda v: " ".join(repr(float(x)) for x in v)  # noqa: E731
    gradient = f'<DataItem Dimensions="{nx} {ny} {nz} 3" NumberType="Float" Precision="4" Format="HDF">'
    comp = "\n".join(
        f"""          <DataItem ItemType="HyperSlab" Dimensions="{nx} {ny} {nz} 1" Type="HyperSlab">
            <DataItem Dimensions="3 4" Format="XML">0 0 0 {c}  1 1 1 1  {nx} {ny} {nz} 1</DataItem>
            {gradient}{h5}:/gradient</DataItem>
          </DataItem>"""
        for c in (2, 1, 0)
    )
    text = f"""<?xml version="1.0" ?>
<Xdmf Version="3.0">
  <Domain>
    <Grid Name="sbc-esdf" GridType="Uniform">
      <Topology TopologyType="3DCoRectMesh" Dimensions="{nx} {ny} {nz}"/>
      <Geometry GeometryType="ORIGIN_DXDYDZ">
        <DataItem Dimensions="3" NumberType="Float" Precision="8" Format="XML">{fmt(o)}</DataItem>
        <DataItem Dimensions="3" NumberType="Float" Precision="8" Format="XML">{fmt(r)}</DataItem>
      </Geometry>
      <Attribute Name="distance" AttributeType="Scalar" Center="Node">
        <DataItem Dimensions="{nx} {ny} {nz}" NumberType="Float" Precision="4" Format="HDF">{h5}:/distance</DataItem>
      </Attribute>
      <Attribute Name="gradient" AttributeType="Vector" Center="Node">
        <DataItem ItemType="Function" Function="JOIN($0, $1, $2)" Dimensions="{nx} {ny} {nz} 3">
{comp}
        </DataItem>
      </Attribute>
    </Grid>
  </Domain>
</Xdmf>
"""
    with atomic_path(out, force=force) as tmp:
        tmp.write_text(text)
    return out
