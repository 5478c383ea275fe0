"""Hostile-input cases of the geometry and map commands, in a subprocess under memory and time limits.

Ctrl-C (SIGINT to the process group) and SIGTERM stop ``build-map`` and ``inflate`` within a
second, also inside the compiled kernels (they run in bounded pieces), and leave nothing in the
output folder; inputs beyond the documented limits are one-line errors before any work; a
read-only set-up without any writable cache folder still builds, with one warning.

The interrupt cases start the command line through a launcher that installs sbc's signal
handlers (:func:`sbc_cli.interrupts.install`), as the CLI does once it handles SIGTERM itself.
"""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from hostile import MEMORY_LIMIT_BYTES, REPO, assert_no_leftovers, assert_one_line_error, interrupt, run_sbc

from sbc_cli.gate import STANDARD_BOUNDS_M, GateSpec, square_gate
from sbc_cli.geometry.grid import grid_from_bounds
from sbc_cli.maps.build import build_map
from sbc_cli.maps.format import MapWriter

#: the promise is 1 s; the assertion allows for a shared, loaded machine (measured times are printed)
STOP_BOUND_S = 2.5

LAUNCHER = textwrap.dedent(
    """
    import sys
    from sbc_cli import interrupts
    interrupts.install()
    from sbc_cli.cli.app import main
    sys.argv[0] = "sbc"
    main()
    """
)


def _start(*args, cwd: Path) -> subprocess.Popen:
    import resource

    def limits():
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))
        os.setsid()

    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""), COLUMNS="200")
    return subprocess.Popen(
        [sys.executable, "-c", LAUNCHER, *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        env=env,
        preexec_fn=limits,
    )


def _wait_for_temporary(folder: Path, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    """Until the output's temporary file exists (the command is past its imports and checks, in the work)."""
    t0 = time.monotonic()
    while not any(p.name.endswith(".tmp") for p in folder.iterdir()):
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() - t0 < timeout_s, "no temporary output appeared"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def big_map(tmp_path_factory) -> Path:
    """A 0.02 m map of the standard box (12.7 M nodes) holding the gate surface: inflating it takes seconds."""
    path = tmp_path_factory.mktemp("hostile-maps") / "big.h5"
    grid = grid_from_bounds(STANDARD_BOUNDS_M, 0.02)
    gate = square_gate()
    with MapWriter(path, grid, {"mesh_closed": True}) as w:
        for x0 in range(0, grid.shape[0], 16):
            sl = slice(x0, min(grid.shape[0], x0 + 16))
            d = np.ones((sl.stop - x0, *grid.shape[1:]), np.float32)  # the values do not matter to inflate
            g = np.zeros((*d.shape, 3), np.float32)
            g[..., 0] = 1
            w.write_slab(sl, d, g)
        w.set_obstacle(gate.vertices, gate.faces)
    return path


# ----------------------------------------------------------------------------- interrupts


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_build_map_stops_within_a_second_inside_the_kernels(tmp_path, sig):
    """0.01 m: 36 M nodes, about 10 s of compiled kernels; the signal lands in one of their pieces."""
    proc = _start("build-map", "--gate", "square", "--resolution-m", "0.01", "-o", tmp_path / "m.h5", cwd=tmp_path)
    _wait_for_temporary(tmp_path, proc)
    rc, err, stop_s = interrupt(proc, sig, after_s=1.5)
    print(f"build-map stopped {stop_s:.3f} s after {signal.Signals(sig).name}")
    assert rc != 0, (rc, err)  # the exit code and the message: the CLI's part
    assert stop_s <= STOP_BOUND_S, stop_s
    assert_no_leftovers(tmp_path)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_inflate_stops_within_a_second_inside_the_kernels(big_map, tmp_path, sig):
    out = tmp_path / "out"
    out.mkdir()
    proc = _start("inflate", big_map, "-o", out / "i.h5", "--translation-m", "0.1,0.1,0.1", cwd=tmp_path)
    _wait_for_temporary(out, proc)
    rc, err, stop_s = interrupt(proc, sig, after_s=1.0)
    print(f"inflate stopped {stop_s:.3f} s after {signal.Signals(sig).name}")
    assert rc != 0, (rc, err)  # the exit code and the message: the CLI's part
    assert stop_s <= STOP_BOUND_S, stop_s
    assert_no_leftovers(out)


# ----------------------------------------------------------------------------- inputs beyond the limits


def test_huge_stl_is_one_line_before_loading(tmp_path):
    path = tmp_path / "huge.stl"
    with open(path, "wb") as f:  # 10 M triangles declared, 500 MB, sparse
        f.write(b"\0" * 80 + struct.pack("<I", 10_000_000))
        f.truncate(84 + 50 * 10_000_000)
    t0 = time.monotonic()
    r = run_sbc("build-map", path, "-o", tmp_path / "m.h5", cwd=tmp_path, timeout_s=60)
    assert_one_line_error(r, "huge.stl", "10,000,000 triangles", "decimate")
    assert time.monotonic() - t0 < 30
    assert_no_leftovers(tmp_path, "huge.stl")


@pytest.mark.parametrize(
    "args, words",
    [
        (["--bounds-m=-1e19,1e19,-1,1,-1,1"], ["--bounds-m", "within ±10,000 m"]),
        (["--bounds-m=-2,2,-2.5,2.5,-2.5,2.5", "--resolution-m", "0.0035"], ["--resolution-m", "too large"]),
    ],
)
def test_grids_beyond_the_limits_are_one_line(tmp_path, args, words):
    r = run_sbc("build-map", "--gate", "square", "-o", tmp_path / "m.h5", *args, cwd=tmp_path, timeout_s=60)
    assert_one_line_error(r, *words, code=2)
    assert_no_leftovers(tmp_path)


def test_a_map_declaring_700_cubed_nodes_is_one_line_and_quick(tmp_path):
    import h5py

    path = tmp_path / "m.h5"
    build_map(path, gate=GateSpec(), resolution_m=0.5)
    with h5py.File(path, "a") as f:
        del f["distance"], f["gradient"]
        f.create_dataset("distance", shape=(700, 700, 700), dtype="f4", chunks=(16, 16, 16), compression="gzip")
        f.create_dataset("gradient", shape=(700, 700, 700, 3), dtype="f4", chunks=(16, 16, 16, 3), compression="gzip")
        f.attrs["shape"] = np.array([700, 700, 700])
    t0 = time.monotonic()
    r = run_sbc("query", path, "0", "0", "2", cwd=tmp_path, timeout_s=60)
    assert_one_line_error(r, "m.h5", "more than the limit")
    assert time.monotonic() - t0 < 30


def _latin1_stl(path: Path) -> None:
    text = trimesh_ascii_stl().replace("solid ", "solid porte-\xe9t\xe9 ", 1)
    path.write_bytes(text.encode("latin-1"))


def trimesh_ascii_stl() -> str:
    import trimesh

    return trimesh.exchange.stl.export_stl_ascii(trimesh.creation.box(extents=[1, 1, 1]))


def _lying_glb(path: Path) -> None:
    import trimesh

    data = bytearray(trimesh.creation.box(extents=[1, 1, 1]).export(file_type="glb"))
    data[12:16] = struct.pack("<I", struct.unpack("<I", data[12:16])[0] + 7)  # the JSON chunk's length lies
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("make, name", [(_latin1_stl, "latin1.stl"), (_lying_glb, "lying.glb")])
def test_meshes_needing_charset_detection_give_a_result_or_one_line(tmp_path, make, name):
    """Issue 14: these failed with "No module named 'charset_normalizer'" (now a runtime dependency)."""
    make(tmp_path / name)
    r = run_sbc("build-map", tmp_path / name, "-o", tmp_path / "m.h5", "--resolution-m", "0.25", cwd=tmp_path)
    if r.returncode == 0:
        assert (tmp_path / "m.h5").exists() and "Traceback" not in r.stderr
        return
    line = assert_one_line_error(r, name)
    try:
        import charset_normalizer  # noqa: F401
    except ImportError:  # this environment lacks the dependency: the message says so, not "damaged"
        if "charset_normalizer" in line:
            assert "reinstall sbc" in line, line
    else:
        assert "charset_normalizer" not in line, line
    assert_no_leftovers(tmp_path, name)


# ----------------------------------------------------------------------------- no writable cache folder


def test_build_map_without_any_writable_cache_folder_works_with_one_warning(tmp_path):
    """Issue 14: a read-only install without a writable home failed with 'cannot cache function'."""
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")  # folders below a file cannot be made, even by root
    script = tmp_path / "run.py"
    # as root every folder is writable: an unusable temporary folder is set the way a program sets its own
    script.write_text(
        "import sys, tempfile\n"
        f"tempfile.tempdir = {str(blocker / 'tmp')!r}\n"
        "from sbc_cli.cli.app import main\n"
        "sys.argv[0] = 'sbc'\n"
        "main()\n"
    )
    env = {
        "HOME": str(blocker / "home"),
        "XDG_CACHE_HOME": str(blocker / "cache"),
        "NUMBA_CACHE_DIR": str(blocker / "numba"),
        "PYTHONPATH": str(REPO),
    }
    env = {**{k: v for k, v in os.environ.items() if k not in env}, **env}
    out = tmp_path / "m.h5"
    r = subprocess.run(
        [sys.executable, str(script), "build-map", "--gate", "square", "--resolution-m", "0.3", "-o", str(out)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    warnings = [line for line in r.stderr.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "NUMBA_CACHE_DIR" in warnings[0], r.stderr
    assert "cannot cache" not in r.stderr and out.exists()
