"""The hostile-input suite: ``sbc`` run as a user (or a slip of the keyboard) would, in a subprocess.

Each case runs under a memory and a time limit (``tests/hostile.py``) and checks the promise of
docs/reliability.md: a result, or one ``error:`` line naming the option or file (exit 2 for bad
input), nothing left in the output folder, inputs unchanged; Ctrl-C and SIGTERM stop a command
within a second with exit 130 / 143 and leave nothing. The inputs are small and built once.
"""

from __future__ import annotations

import json
import shutil
import signal
from pathlib import Path

import pytest
from hostile import (
    REPO,
    assert_no_leftovers,
    assert_one_line_error,
    interrupt,
    run_sbc,
    run_sbc_on_a_terminal,
    start_sbc,
    temporaries,
    time_slack,
    wait_for,
)

from sbc_cli.gate import GateSpec
from sbc_cli.maps.build import SAMPLE_GATE, build_map
from sbc_cli.sim.simulator import simulate

#: the promise: a command stops this soon after SIGINT or SIGTERM (on an idle machine: see time_slack)
STOP_WITHIN_S = 1.0
INTERRUPTED = "interrupted (no partial output was left)"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """gate.stl, the sample log.mcap, m.h5 (the square gate at 0.3 m) and big.mcap (a 20-lap flight)."""
    d = tmp_path_factory.mktemp("hostile-inputs")
    shutil.copy(SAMPLE_GATE, d / "gate.stl")
    shutil.copy(REPO / "samples" / "log.mcap", d / "log.mcap")
    build_map(d / "m.h5", gate=GateSpec(), resolution_m=0.3)
    simulate(d / "big.mcap", laps=20)
    return d


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file() and not p.is_symlink()}


# ----------------------------------------------------------------------------- interrupts


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_replay_stops_and_leaves_nothing(inputs, tmp_path, sig, code):
    out = tmp_path / "out"
    out.mkdir()
    proc = start_sbc(
        "replay", inputs / "big.mcap", "--map", inputs / "m.h5", "-o", out / "safe.mcap", "--report", out / "r.json"
    )
    wait_for(lambda: temporaries(out), proc)  # the output log is open; then the filter and the true clearance
    rc, err, stop_s = interrupt(proc, sig, after_s=2.5)  # (past the imports, in the fcl loop: Python code)
    assert rc == code, (rc, err)
    assert INTERRUPTED in err and "Traceback" not in err and "Exception ignored" not in err, err
    assert stop_s <= STOP_WITHIN_S * time_slack(), stop_s
    assert_no_leftovers(out)


def test_interrupted_experiment_removes_the_folder_it_created(tmp_path):
    """Stopped before any trial finished (the workers are still compiling): nothing is left."""
    out = tmp_path / "results"
    proc = start_sbc("experiment", "--tracks", "3", "--laps", "2", "--levels", "0,1.5", "--jobs", "2", "-o", out)
    wait_for(lambda: (out / "maps" / "gate-inflated.h5").exists(), proc, poll_s=0.01)  # the trials start
    rc, err, stop_s = interrupt(proc, signal.SIGINT, after_s=0.2)
    assert rc == 130, (rc, err)
    assert INTERRUPTED in err, err
    assert stop_s <= STOP_WITHIN_S * time_slack(), stop_s
    assert not out.exists(), sorted(p.name for p in out.rglob("*"))


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_experiment_with_workers_keeps_whole_trials_and_resume_finishes(tmp_path, sig, code):
    """``--jobs 2``: the workers ignore Ctrl-C, the parent stops them within a second; the finished
    trials are kept (whole files only, said in one warning) and ``--resume`` flies the rest."""
    from sbc_cli.sim.experiment import ExperimentConfig, trial_specs
    from sbc_cli.sim.resume import kept_trials

    out = tmp_path / "results"
    args = ["experiment", "--tracks", "2", "--laps", "2", "--levels", "0,1.5", "--jobs", "2", "-o", out]
    proc = start_sbc(*args)
    wait_for(lambda: (out / "trials").is_dir() and any((out / "trials").glob("*.json")), proc, poll_s=0.02)
    rc, err, stop_s = interrupt(proc, sig, after_s=0.0)
    assert rc == code, (rc, err)
    assert INTERRUPTED in err and "Traceback" not in err, err
    assert stop_s <= STOP_WITHIN_S * time_slack(), stop_s
    left = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert not [f for f in left if f.endswith(".tmp")] and "results.json" not in left, left
    specs = trial_specs(ExperimentConfig(tracks=2, laps=2, levels_m=(0.0, 1.5)))
    kept = kept_trials(out, specs)
    records = [f for f in left if f.startswith("trials/")]
    assert 1 <= len(kept) == len(records) < len(specs), left  # every record left verifies
    assert f"kept {len(kept)} finished trials" in err and "--resume" in err, err
    if sig != signal.SIGINT:
        return  # (the resumed run is the same whichever signal stopped the first)
    r = run_sbc(*args, "--resume", "--json", timeout_s=300)
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "results.json").read_text())
    assert len(summary["trials"]) == len(specs) and len(list((out / "logs").glob("*.mcap"))) == len(specs)


def test_interrupted_build_map_stops_between_slabs(tmp_path):
    """0.01 m: 52 M nodes, minutes of compiled kernels; the CLI's progress callback checks between slabs."""
    proc = start_sbc("build-map", "--gate", "square", "--resolution-m", "0.01", "-o", tmp_path / "m.h5")
    wait_for(lambda: temporaries(tmp_path), proc)
    rc, err, stop_s = interrupt(proc, signal.SIGINT, after_s=1.0, give_up_s=10.0)
    assert rc == 130, (rc, err)
    assert INTERRUPTED in err and "Exception ignored" not in err, err
    assert stop_s <= STOP_WITHIN_S * time_slack(), stop_s
    assert_no_leftovers(tmp_path)


def test_interrupted_inflate_stops_within_a_second(inputs, tmp_path):
    """Roll, pitch and yaw: minutes in manifold3d's unions (C++ holding the GIL), run in a child process."""
    # a fine tolerance: a minute of unions (the 0.3 m map's own tolerance finishes in seconds)
    args = ["--translation-m", "0.1,0.1,0.1", "--yaw-deg", "10", "--pitch-deg", "10", "--roll-deg", "10"]
    args += ["--tolerance-m", "0.05"]
    out = tmp_path / "out"
    out.mkdir()
    proc = start_sbc("inflate", inputs / "m.h5", "-o", out / "i.h5", *args)
    rc, err, stop_s = interrupt(proc, signal.SIGINT, after_s=3.0, give_up_s=3.0 * time_slack())
    assert rc == 130, (rc, err)
    assert stop_s <= STOP_WITHIN_S * time_slack(), stop_s
    assert_no_leftovers(out)


# ----------------------------------------------------------------------------- no output may be an input


LINK = "link.stl"  # a symlink to gate.stl, made in each case's folder

# (arguments, the words the one line must contain); files are named relative to the case's folder
SAME_FILE_CASES = [
    (["build-map", "gate.stl", "-o", "gate.stl", "--force"], ["--out", "mesh"]),
    (["build-map", "gate.stl", "-o", "g.h5", "--mesh-out", "gate.stl", "--force"], ["--mesh-out", "mesh"]),
    (["build-map", "gate.stl", "-o", LINK, "--force"], ["--out", "mesh", "gate.stl"]),
    (["build-map", "gate.stl", "-o", "m.xmf", "--xdmf"], ["--xdmf", "--out"]),
    (["inflate", "m.h5", "-o", "m.h5", "--force"], ["--out", "map"]),
    (["inflate", "m.h5", "-o", "i.h5", "--mesh", "gate.stl", "--mesh-out", LINK], ["--mesh-out", "--mesh"]),
    (["plot-field", "m.h5", "-o", "m.h5", "--force"], ["--out", "map"]),
    (["replay", "log.mcap", "--map", "m.h5", "--report", "log.mcap", "--force"], ["--report", "log"]),
    (["replay", "log.mcap", "--map", "m.h5", "-o", "safe.mcap", "--report", "safe.mcap"], ["--report", "--out"]),
    (["replay", "log.mcap", "--map", "m.h5", "--plot", "m.h5", "--force"], ["--plot", "--map"]),
    (["replay", "log.mcap", "log-safe.mcap", "--map", "m.h5", "--out-dir", ".", "--force"], ["--out-dir", "log 2"]),
]


@pytest.mark.parametrize("args, words", SAME_FILE_CASES, ids=[" ".join(a) for a, _ in SAME_FILE_CASES])
def test_an_output_that_is_an_input_is_refused(inputs, tmp_path, args, words):
    for name in ("gate.stl", "m.h5", "log.mcap"):
        shutil.copy(inputs / name, tmp_path / name)
    shutil.copy(inputs / "log.mcap", tmp_path / "log-safe.mcap")
    (tmp_path / LINK).symlink_to("gate.stl")
    before = _snapshot(tmp_path)
    r = run_sbc(*args, cwd=tmp_path)
    line = assert_one_line_error(r, "same file", *words, code=2)
    assert "--force or not" in line, line
    assert _snapshot(tmp_path) == before  # every input byte for byte, and nothing new
    assert_no_leftovers(tmp_path, *before, LINK)


# ----------------------------------------------------------------------------- numbers out of range


NUMBER_CASES = [
    (["replay", "log.mcap", "--map", "m.h5", "--max-age-s", "1e300"], "--max-age-s"),
    (["plot-field", "m.h5", "-o", "f.png", "--step-m", "1e-300"], "--step-m"),
    (["plot-field", "m.h5", "-o", "f.png", "--directions", "100000000"], "--directions"),
    (["plot-field", "m.h5", "-o", "f.png", "--directions", "1e8"], "--directions"),
    (["build-map", "--gate", "square", "-o", "b.h5", "--bounds-m=-1e19,1e19,-1,1,-1,1"], "--bounds-m"),
    (["inflate", "m.h5", "-o", "i.h5", "--spherical", "0.1,10,10", "--range-m", "1e300"], "--range-m"),
    (["experiment", "-o", "ex", "--seed", "-1"], "--seed"),
]


@pytest.mark.parametrize("args, option", NUMBER_CASES, ids=[" ".join(a) for a, _ in NUMBER_CASES])
def test_numbers_out_of_range_are_one_line_before_any_work(inputs, tmp_path, args, option):
    for name in ("m.h5", "log.mcap"):
        shutil.copy(inputs / name, tmp_path / name)
    r = run_sbc(*args, cwd=tmp_path, timeout_s=20)
    assert_one_line_error(r, option, code=2)
    assert_no_leftovers(tmp_path, "m.h5", "log.mcap")


# ----------------------------------------------------------------------------- OS errors on outputs

LONG = "x" * 300  # longer than a file name may be (255 bytes on the usual file systems)

# (where, arguments): every command's outputs with a name too long; below a regular file, the
# outputs that are not written through atomic_path (folders) and one that is (the rest: the
# in-process tests of test_cli_guards.py, with a read-only folder too)
OUTPUT_CASES = [
    ("name too long", ["build-map", "--gate", "square", "--resolution-m", "0.3", "-o", "{out}.h5"]),
    (
        "name too long",
        ["build-map", "--gate", "square", "--resolution-m", "0.3", "-o", "ok.h5", "--mesh-out", "{out}.stl"],
    ),
    ("name too long", ["inflate", "m.h5", "-o", "{out}.h5", "--translation-m", "0.1,0,0"]),
    ("name too long", ["plot-field", "m.h5", "-o", "{out}.png"]),
    ("name too long", ["replay", "log.mcap", "--map", "m.h5", "-o", "{out}.mcap"]),
    ("name too long", ["replay", "log.mcap", "--map", "m.h5", "--report", "{out}.json"]),
    ("name too long", ["replay", "log.mcap", "--map", "m.h5", "--out-dir", "{out}"]),
    ("name too long", ["simulate", "-o", "{out}.mcap"]),
    ("name too long", ["experiment", "--quick", "-o", "{out}"]),
    ("below a file", ["replay", "log.mcap", "--map", "m.h5", "--out-dir", "{out}"]),
    ("below a file", ["experiment", "--quick", "-o", "{out}"]),
    ("below a file", ["simulate", "-o", "{out}.mcap"]),
]


@pytest.mark.parametrize("where, args", OUTPUT_CASES, ids=[f"{w}: {' '.join(a)}" for w, a in OUTPUT_CASES])
def test_os_errors_on_outputs_are_one_line(inputs, tmp_path, where, args):
    for name in ("m.h5", "log.mcap"):
        shutil.copy(inputs / name, tmp_path / name)
    (tmp_path / "afile").write_text("a file, not a folder")
    out = LONG if where == "name too long" else "afile/out"
    r = run_sbc(*[a.format(out=out) for a in args], cwd=tmp_path, timeout_s=30)
    line = assert_one_line_error(r, code=None)
    assert ("afile" if where == "below a file" else "xxxx") in line, line
    assert_no_leftovers(tmp_path, "m.h5", "log.mcap", "afile")
    assert (tmp_path / "afile").read_text() == "a file, not a folder"


# ----------------------------------------------------------------------------- the first-run notice


def test_first_compile_notice_on_a_terminal_only_once_and_json_stays_clean(inputs, tmp_path):
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache")}  # a cold cache: the kernels compile
    args = ["query", inputs / "m.h5", "0", "0", "2", "--json"]
    code, stdout, terminal = run_sbc_on_a_terminal(args, tmp_path, env)
    assert code == 0, terminal
    assert terminal.count("compiling kernels, first run only (cached afterwards)") == 1, terminal
    assert json.loads(stdout)["map"].endswith("m.h5")
    code, stdout, terminal = run_sbc_on_a_terminal(args, tmp_path, env)  # cached now: nothing to say
    assert code == 0, terminal
    assert "compiling kernels" not in terminal, terminal
    json.loads(stdout)


def test_a_closed_stdout_is_not_an_internal_error(inputs, tmp_path):
    """``sbc inspect log.mcap --json | head -c 0``: the reader goes away; exit 141 (SIGPIPE), nothing on stderr."""
    import subprocess
    import sys

    from hostile import _env

    proc = subprocess.Popen(
        [sys.executable, "-m", "sbc_cli", "inspect", str(inputs / "big.mcap"), "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=_env(None),
    )
    proc.stdout.close()  # as head does once it has what it wants (here: before the first line, seconds early)
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141, err
    assert "internal error" not in err and "Traceback" not in err, err
