"""HDF5 maps are untrusted: sizes, types and filters are checked from the headers before any data is read."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from h5py import h5d, h5p, h5s, h5t, h5z

from sbc_cli.errors import MapFormatError
from sbc_cli.gate import GateSpec
from sbc_cli.maps import format as fmt
from sbc_cli.maps.build import build_map
from sbc_cli.maps.format import read_attrs, read_map

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def small_map(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("untrusted") / "m.h5"
    build_map(path, gate=GateSpec(), resolution_m=0.3)
    return path


def _mutated(small_map: Path, tmp_path: Path, mutate) -> Path:
    path = tmp_path / "x.h5"
    shutil.copy(small_map, path)
    with h5py.File(path, "a") as f:
        mutate(f)
    return path


def _replace_grids(f, shape, chunks=(16, 16, 16)):
    del f["distance"], f["gradient"]
    f.create_dataset("distance", shape=shape, dtype="f4", chunks=chunks, compression="gzip")
    f.create_dataset("gradient", shape=(*shape, 3), dtype="f4", chunks=(*chunks, 3), compression="gzip")
    f.attrs["shape"] = np.asarray(shape)


def _optional_filter(f, name="distance", code=32123):
    data = f[name][...]
    del f[name]
    dcpl = h5p.create(h5p.DATASET_CREATE)
    dcpl.set_chunk(tuple(min(4, n) for n in data.shape))
    dcpl.set_filter(code, h5z.FLAG_OPTIONAL)  # registered nowhere: HDF5 skips it when writing
    dsid = h5d.create(f.id, name.encode(), h5t.IEEE_F32LE, h5s.create_simple(data.shape), dcpl=dcpl)
    dsid.write(h5s.ALL, h5s.ALL, np.ascontiguousarray(data))


def _contiguous_unwritten(f):
    shape = f["distance"].shape
    del f["distance"]
    f.create_dataset("distance", shape=shape, dtype="f4")  # never written: would read as fill values


CASES = {
    # issue 14: 700^3 nodes declared in a tiny file (6.6 GiB, 11 s for one query), 1500^3 (MemoryError)
    "700^3 nodes": (lambda f: _replace_grids(f, (700, 700, 700)), "more than the limit of 268,435,456"),
    "1500^3 nodes": (lambda f: _replace_grids(f, (1500, 1500, 1500)), "more than the limit"),
    "chunks never written": (lambda f: _replace_grids(f, (300, 300, 300)), "holds 0 of its 6,859 chunks"),
    "contiguous, never written": (_contiguous_unwritten, "that the file does not hold"),
    "format_version a bool": (lambda f: f.attrs.__setitem__("format_version", True), "is not an integer"),
    "format_version a float": (lambda f: f.attrs.__setitem__("format_version", 1.0), "is not an integer"),
    "origin_m text": (lambda f: f.attrs.__setitem__("origin_m", "0,0,0"), "origin_m must be 3 numbers"),
    "resolution_m bools": (
        lambda f: f.attrs.__setitem__("resolution_m", np.array([True, True, True])),
        "resolution_m must be 3 numbers",
    ),
    "shape floats": (lambda f: f.attrs.__setitem__("shape", np.array([1.0, 2.0, 3.0])), "shape must be 3 integers"),
    "offset text": (lambda f: f.attrs.__setitem__("obstacle_offset_m", "abc"), "obstacle_offset_m must be a finite"),
    "offset NaN": (lambda f: f.attrs.__setitem__("obstacle_offset_m", np.nan), "obstacle_offset_m must be a finite"),
    "mesh_closed text": (lambda f: f.attrs.__setitem__("mesh_closed", "yes"), "mesh_closed must be a bool"),
    "grid beyond 1e4 m": (
        lambda f: f.attrs.__setitem__("origin_m", np.array([-1e19, 0, 0])),
        "beyond the limit of +-10000 m",
    ),
    "unknown filter": (_optional_filter, "compressed with filter 32123, not supported"),
    "gradient of ints": (
        lambda f: (
            f.__delitem__("gradient"),
            f.create_dataset("gradient", data=np.zeros((*f["distance"].shape, 3), "i4")),
        ),
        "expected floating point",
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_untrusted_map_is_refused_from_its_headers(small_map, tmp_path, case):
    mutate, words = CASES[case]
    path = _mutated(small_map, tmp_path, mutate)
    for reader in (read_map, read_attrs):
        with pytest.raises(MapFormatError) as err:
            reader(path)
        assert words in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_the_filters_sbc_writes_and_h5py_ships_are_read(small_map, tmp_path):
    path = tmp_path / "filters.h5"
    shutil.copy(small_map, path)
    with h5py.File(path, "a") as f:
        d, g = f["distance"][...], f["gradient"][...]
        del f["distance"], f["gradient"]
        f.create_dataset("distance", data=d, chunks=True, compression="lzf", fletcher32=True)
        f.create_dataset("gradient", data=g, chunks=True, scaleoffset=6, shuffle=True)
    m = read_map(path)
    np.testing.assert_array_equal(m.distance, d)
    np.testing.assert_allclose(m.gradient, g, atol=1e-6)


def test_deeply_nested_json_text_stays_text(small_map, tmp_path):
    path = _mutated(small_map, tmp_path, lambda f: f.attrs.__setitem__("source", "[" * 100_000))
    assert read_map(path).attrs["source"] == "[" * 100_000


def test_a_damaged_global_heap_is_refused_not_looped_on(small_map, tmp_path):
    """HDF5 loops forever on a heap object whose size runs into a zero-size object (found by the fuzzer)."""
    data = bytearray(small_map.read_bytes())
    at = data.find(b"GCOL\x01\x00\x00\x00")
    assert at >= 0
    first_object_size = at + 16 + 8  # collection header (16), then the object's index, refs, reserved (8)
    data[first_object_size : first_object_size + 8] = (10_000).to_bytes(8, "little")
    path = tmp_path / "heap.h5"
    path.write_bytes(bytes(data))
    with pytest.raises(MapFormatError, match="global heap at byte"):
        read_map(path)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the header probe forks (Linux)")
def test_hdf5_crashing_on_the_headers_is_a_refusal(small_map, tmp_path, monkeypatch):
    """A crash of the HDF5 library in the probe (simulated: the child kills itself) refuses the file."""
    import signal

    real = fmt._validated

    def crash(f, path):
        if os.getpid() != parent:
            os.kill(os.getpid(), signal.SIGSEGV)
        return real(f, path)

    parent = os.getpid()
    monkeypatch.setattr(fmt, "_validated", crash)
    # earlier tests of the suite may leave idle threads, which turn the probe off
    import threading

    monkeypatch.setattr(threading, "active_count", lambda: 1)
    with pytest.raises(MapFormatError, match=r"crashed \(SIGSEGV\)"):
        read_map(small_map)


def test_our_own_bugs_are_not_reported_as_damage(small_map, monkeypatch):
    """An exception of sbc's own code while reading is raised as it is, never as a damaged file."""

    def bug(*args, **kwargs):
        raise RuntimeError("a bug in sbc")

    monkeypatch.setattr(fmt, "_validated_headers", bug)
    with pytest.raises(RuntimeError, match="a bug in sbc"):
        read_map(small_map)


def test_hdf5_never_searches_for_plugins(small_map, tmp_path):
    """Before h5py is first imported the plugin folders point at nothing; the search table is emptied anyway."""
    code = (
        "import os, sys\n"
        "from sbc_cli.maps.format import read_map\n"
        f"read_map({str(small_map)!r})\n"
        "from h5py import h5pl\n"
        "print(os.environ['HDF5_PLUGIN_PATH'], os.environ['HDF5_PLUGIN_PRELOAD'], h5pl.size())\n"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO), HDF5_PLUGIN_PATH=str(tmp_path))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    folder, preload, size = r.stdout.split()
    assert not os.path.exists(folder) and preload == "::" and size == "0"
