"""``sbc warmup`` and the first run: one warmup on an empty cache compiles what the commands use, so
that afterwards none of them compiles (no first-compile notice on a terminal); a second warmup
finds everything cached; without a writable cache folder it is one line. The replay's truth
check of the standard gate uses its closed form (no distance kernel to compile on a first replay).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from hostile import REPO, run_sbc, run_sbc_on_a_terminal
from typer.testing import CliRunner

from sbc_cli.cli.app import COMPILE_NOTICE, app


def test_warmup_compiles_what_the_commands_use(tmp_path):
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache")}  # an empty cache: everything compiles
    r = run_sbc("warmup", "--json", env=env, timeout_s=600)
    assert r.returncode == 0, r.stderr
    first = json.loads(r.stdout)
    assert first["cache_dir"] == str(tmp_path / "cache") and first["compiled"] > 0
    names = [s["name"] for s in first["steps"]]
    assert names[0].startswith("build-map") and "replay" in names and "query" in names
    shutil.copy(REPO / "samples" / "log.mcap", tmp_path / "log.mcap")
    for args in (
        ["build-map", "--gate", "square", "-o", "m.h5"],
        ["replay", "log.mcap", "--map", "m.h5", "-o", "safe.mcap"],
        ["query", "m.h5", "0", "0", "2"],
        ["inspect", "log.mcap"],
    ):
        code, _, terminal = run_sbc_on_a_terminal(args, tmp_path, env)
        assert code == 0, terminal
        assert COMPILE_NOTICE not in terminal, (args, terminal)  # nothing left to compile
    r = run_sbc("warmup", "--json", env=env, timeout_s=600)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["compiled"] == 0


def test_warmup_prints_each_step(monkeypatch):
    from sbc_cli import warmup

    monkeypatch.setattr(warmup, "_steps", lambda tmp: [("build-map (square gate)", lambda: None)])
    r = CliRunner().invoke(app, ["warmup"])
    assert r.exit_code == 0, r.output
    assert "build-map (square gate)" in r.output and "cached already" in r.output
    assert "warmed up in" in r.output and "every kernel was cached already" in r.output


def test_warmup_without_a_cache_folder_is_one_line(monkeypatch):
    from sbc_cli import jit

    monkeypatch.setattr(jit, "cache_dir", lambda: None)
    r = CliRunner().invoke(app, ["warmup"])
    assert r.exit_code == 1
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: no writable folder for the compile cache"), r.output
    assert "NUMBA_CACHE_DIR" in lines[0]


@pytest.mark.parametrize("seed", [0, 1])
def test_the_standard_gate_closed_form_decides_inside_as_the_mesh_does(seed):
    """truth_clearance's inside test of the standard gate: its closed form, the mesh's sign elsewhere."""
    from sbc_cli.gate import gate_distance_m, square_gate
    from sbc_cli.geometry.distance import signed_distance

    rng = np.random.default_rng(seed)
    points = rng.uniform(-1.0, 1.0, (20_000, 3)) * [0.2, 1.0, 1.0]
    mesh = signed_distance(points, square_gate(), gradient=False)
    far = np.abs(mesh) > 1e-9  # on the surface the two may differ: contact either way
    np.testing.assert_array_equal((gate_distance_m(points) == 0.0)[far], (mesh < 0)[far])
    assert (mesh < 0).sum() > 1000  # the sample reaches inside the bars
