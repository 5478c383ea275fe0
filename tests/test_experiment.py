"""sbc experiment: determinism, metrics on hand-made trials, the quick run, executors, bad options."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from sbc_cli.cli.app import app
from sbc_cli.errors import InputError, OutputExistsError
from sbc_cli.sim.experiment import (
    ExperimentConfig,
    TrialResult,
    TrialSpec,
    aggregate,
    run_experiment,
    run_trial,
    trial_specs,
)

runner = CliRunner()


@pytest.fixture(scope="module")
def maps(tmp_path_factory):
    from sbc_cli.sim.experiment import build_maps

    return build_maps(tmp_path_factory.mktemp("exp"))


def spec(**kw):
    base = dict(
        level_m=0.0,
        level_index=0,
        track_index=0,
        method="nominal",
        seed=0,
        laps=1,
        gamma_per_s=10.0,
        radius_m=0.3,
        alpha_mps=5.0,
        body_radius_m=0.25,
    )
    return TrialSpec(**{**base, **kw})


def result(safe, passed, min_d, method="nominal", level=0.0):
    return TrialResult(
        spec(method=method, level_m=level),
        safe=safe,
        collisions=0 if safe else 1,
        gates_passed=passed,
        gates_total=8,
        success_percent=100 * passed / 8,
        min_distance_m=0.0 if not safe else min_d,
        steps=100,
        modified_steps=10,
        infeasible_steps=0,
        duration_s=5.0,
    )


def test_aggregate_on_hand_made_trials():
    rows = aggregate([result(True, 8, 0.4), result(False, 3, 0.2), result(True, 8, 0.6, method="sbc")])
    nominal = next(r for r in rows if r["method"] == "nominal")
    assert nominal["trials"] == 2
    assert nominal["safety_rate_percent"] == 50.0
    assert nominal["success_percent"] == pytest.approx((100 + 37.5) / 2)
    # a collided trial scores a minimum distance of 0 (the paper's convention)
    assert nominal["min_distance_median_m"] == pytest.approx(0.2)
    sbc = next(r for r in rows if r["method"] == "sbc")
    assert sbc["safety_rate_percent"] == 100.0


def test_known_pass_and_known_collision(maps):
    ok = run_trial(spec(), maps)
    assert ok.safe and ok.collisions == 0 and ok.gates_passed == 8 and ok.success_percent == 100.0
    assert ok.min_distance_m > 0
    # a 1 m body cannot fit through the 1.5 m opening: it must hit the first gate
    hit = run_trial(spec(body_radius_m=1.0), maps)
    assert not hit.safe and hit.collisions == 1 and hit.min_distance_m == 0.0 and hit.gates_passed == 0


def test_deterministic_under_the_seed(maps):
    a = run_trial(spec(method="sbc-uncertainty", level_m=1.5, level_index=3), maps)
    b = run_trial(spec(method="sbc-uncertainty", level_m=1.5, level_index=3), maps)
    assert a.log_bytes == b.log_bytes and a.min_distance_m == b.min_distance_m and a.modified_steps == b.modified_steps
    c = run_trial(spec(method="sbc-uncertainty", level_m=1.5, level_index=3, seed=1), maps)
    assert c.log_bytes != a.log_bytes


def test_the_filter_is_in_the_loop(maps):
    n = run_trial(spec(level_m=1.5, level_index=3), maps)
    s = run_trial(spec(level_m=1.5, level_index=3, method="sbc-uncertainty"), maps)
    assert n.modified_steps == 0 and s.modified_steps > 0
    assert s.trajectory_m != n.trajectory_m


def test_trial_logs_replay(maps, tmp_path):
    from sbc_cli.logs import read_log

    r = run_trial(spec(method="sbc"), maps)
    p = tmp_path / r.log_name
    p.write_bytes(r.log_bytes)
    flight = read_log(p)
    assert flight.has_truth and len(flight.cmd_time_ns) == r.steps


def test_quick_run_writes_every_output(tmp_path):
    res = runner.invoke(app, ["experiment", "--quick", "-o", str(tmp_path / "out"), "--jobs", "2", "--lookahead", "2"])
    assert res.exit_code == 0, res.output
    out = tmp_path / "out"
    for name in ("results.json", "fig3_safety_success.png", "fig4a_trajectories.png", "fig4b_min_distance.png"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "results.json").read_text())
    assert len(summary["trials"]) == 2 * 2 * 4  # 2 tracks x 2 levels x 4 methods
    assert {r["method"] for r in summary["aggregate"]} == {"nominal", "sbc", "sbc-uncertainty", "lookahead"}
    assert len(list((out / "logs").glob("*.mcap"))) == len(summary["trials"])
    # docs/experiment/tables.py, which makes docs/experiment.md's tables, reads it: a row per aggregate row
    import runpy
    from pathlib import Path

    tables = runpy.run_path(str(Path(__file__).parents[1] / "docs" / "experiment" / "tables.py"))
    lines = tables["table"](summary).splitlines()
    assert len(lines) == 2 + len(summary["aggregate"])
    row = next(r for r in summary["aggregate"] if r["method"] == "nominal" and r["level_m"] == 1.5)
    n, k = row["trials"], round(row["safety_rate_percent"] * row["trials"] / 100)
    assert any(line.startswith(f"| 1.5 | nominal | {k}/{n} [") for line in lines)


def test_existing_outputs_are_refused_without_force(tmp_path):
    """Any output already in the folder (results, maps, a trial's log, a figure) is refused
    before any work, with a one-line error, and left alone; force overwrites them."""
    cfg = ExperimentConfig(tracks=1, laps=1, levels_m=(0.0,), methods=("nominal",))
    out = tmp_path / "exp"
    run_experiment(cfg, out)
    outputs = ["results.json", "maps/gate.h5", "maps/gate-inflated.h5", "logs/L0-T00-nominal.mcap"]
    outputs += ["fig3_safety_success.png", "fig4a_trajectories.png", "fig4b_min_distance.png"]
    for name in outputs:
        assert (out / name).is_file(), name
    for i, name in enumerate(outputs):
        other = tmp_path / f"other{i}"  # a folder with only this output in it
        (other / name).parent.mkdir(parents=True, exist_ok=True)
        (other / name).write_text("old")
        with pytest.raises(OutputExistsError) as err:
            run_experiment(cfg, other)
        assert err.value.path == other / name and "\n" not in str(err.value)
        assert [p for p in other.rglob("*") if p.is_file()] == [other / name]
        assert (other / name).read_text() == "old"
    args = ["experiment", "-o", str(out), "--tracks", "1", "--laps", "1", "--levels", "0", "--methods", "nominal"]
    res = runner.invoke(app, args)
    assert res.exit_code != 0 and "already exists" in res.output and "Traceback" not in res.output
    summary = run_experiment(cfg, out, force=True)
    assert json.loads((out / "results.json").read_text()) == json.loads(json.dumps(summary, default=float))


def test_sweep_runs_a_grid(tmp_path):
    cfg = ExperimentConfig(tracks=1, laps=1, levels_m=(0.0,), methods=("nominal", "sbc"), sweep=("gamma", (2.0, 20.0)))
    specs = trial_specs(cfg)
    assert [(s.method, s.gamma_per_s) for s in specs] == [("nominal", 10.0), ("sbc", 2.0), ("sbc", 20.0)]
    summary = run_experiment(cfg, tmp_path / "sw", jobs=1)
    assert "sweep.png" in summary["figures"]


def test_the_filters_disturbance_bound_reaches_the_filter_and_sweeps(maps, monkeypatch):
    """--noise-ball-mps is the filter's dw (FilterConfig.noise_ball_mps): a larger bound changes more commands."""
    from sbc_cli.filter import barrier

    seen = []
    real = barrier.SafetyFilter.__init__

    def init(self, dmap, config=None):
        seen.append(config.noise_ball_mps)
        real(self, dmap, config)

    monkeypatch.setattr(barrier.SafetyFilter, "__init__", init)
    cfg = ExperimentConfig(
        tracks=1, laps=1, levels_m=(1.5,), methods=("nominal", "sbc-uncertainty"), sweep=("noise_ball_mps", (0.0, 1.0))
    )
    specs = trial_specs(cfg)
    assert [(s.method, s.noise_ball_mps) for s in specs] == [
        ("nominal", 0.0),
        ("sbc-uncertainty", 0.0),
        ("sbc-uncertainty", 1.0),
    ]
    quiet, noisy = (run_trial(s, maps) for s in specs[1:])
    assert seen == [0.0, 1.0]
    assert noisy.modified_steps > quiet.modified_steps
    with pytest.raises(InputError, match="noise_ball_mps"):
        ExperimentConfig(noise_ball_mps=-1.0)
    with pytest.raises(InputError, match="noise_ball_mps"):
        ExperimentConfig(sweep=("noise_ball_mps", (0.5, -1.0)))


def test_local_processes_equal_serial(maps):
    from sbc_cli.sim.experiment import run_trials

    specs = [spec(method=m, level_m=1.0, level_index=2) for m in ("nominal", "sbc", "sbc-uncertainty")]
    serial = run_trials(specs, maps, jobs=1, dask_address=None)
    parallel = run_trials(specs, maps, jobs=2, dask_address=None)
    assert [r.log_bytes for r in serial] == [r.log_bytes for r in parallel]


def test_dask_cluster_equals_local(maps):
    distributed = pytest.importorskip("distributed")
    from sbc_cli.sim.experiment import run_trials

    specs = [spec(method=m, level_m=1.0, level_index=2) for m in ("nominal", "sbc-uncertainty")]
    local = run_trials(specs, maps, jobs=1, dask_address=None)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        remote = run_trials(specs, maps, jobs=1, dask_address=cluster.scheduler_address)
    assert [r.log_bytes for r in local] == [r.log_bytes for r in remote]
    assert [r.min_distance_m for r in local] == [r.min_distance_m for r in remote]


@pytest.mark.parametrize(
    "kw",
    [
        dict(tracks=0),
        dict(laps=0),
        dict(levels_m=(3.0,)),
        dict(levels_m=()),
        dict(methods=("bogus",)),
        dict(lookahead=3),
        dict(sweep=("bogus", (1.0,))),
    ],
)
def test_bad_config_refused(kw):
    with pytest.raises(InputError):
        ExperimentConfig(**kw)


@pytest.mark.parametrize(
    "args",
    [
        ["--tracks", "0"],
        ["--levels", "0,x"],
        ["--quick", "--methods", "nominal,magic"],
        ["--quick", "--sweep", "gamma"],
        ["--quick", "--jobs", "0"],
        ["--quick", "--dask", "tcp://127.0.0.1:1"],
    ],
)
def test_bad_options_cli(tmp_path, args):
    res = runner.invoke(app, ["experiment", "-o", str(tmp_path / "o"), *args])
    assert res.exit_code != 0
    assert "Traceback" not in res.output
    assert "error" in res.output.lower()


# ----------------------------------------------------------------------------- issue 16: dynamics, tracks, noise


def test_noise_sweeps_run_every_method_at_every_value():
    cfg = ExperimentConfig(
        tracks=1, laps=1, levels_m=(0.0,), methods=("nominal", "sbc"), sweep=("bound_violations", (0.0, 0.2))
    )
    specs = trial_specs(cfg)
    assert [(s.method, s.bound_violations) for s in specs] == [
        ("nominal", 0.0),
        ("nominal", 0.2),
        ("sbc", 0.0),
        ("sbc", 0.2),
    ]


def test_outliers_are_counted_and_reported(maps):
    r = run_trial(spec(bound_violations=0.3, bound_excess=1.0), maps)
    assert r.estimates == r.steps and abs(r.outside_bounds_estimates / r.estimates - 0.3) < 0.1
    rows = aggregate([r])
    assert rows[0]["outside_bounds_percent"] == pytest.approx(100 * r.outside_bounds_estimates / r.estimates)
    lo, hi = rows[0]["safety_ci95_percent"]
    assert 0 <= lo <= rows[0]["safety_rate_percent"] <= hi <= 100


def test_a_noise_sweep_writes_its_curve(tmp_path):
    cfg = ExperimentConfig(
        tracks=1, laps=1, levels_m=(0.0,), methods=("nominal",), sweep=("bound_violations", (0.0, 0.5))
    )
    summary = run_experiment(cfg, tmp_path / "nv", jobs=1)
    assert {"sweep.png", "sweep.pdf"} <= set(summary["figures"])
    rows = summary["aggregate"]
    assert [r["sweep_value"] for r in rows] == [0.0, 0.5] and rows[0]["outside_bounds_percent"] == 0.0
    assert rows[1]["outside_bounds_percent"] > 20


def test_wilson_interval_closed_forms():
    from sbc_cli.sim.experiment import wilson_interval

    # n = 10, k = 10: (1 / (1 + z^2/10), 1)
    z2 = 1.959963984540054**2
    assert wilson_interval(10, 10) == pytest.approx((1 / (1 + z2 / 10), 1.0))
    assert wilson_interval(0, 6)[0] == 0.0 and wilson_interval(6, 6)[1] == 1.0
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(1 - hi) and lo == pytest.approx(0.2366, abs=1e-4)


@pytest.mark.parametrize(
    "args, flag",
    [
        (["--dynamics", "mujoco"], "--dynamics"),
        (["--track", "spiral"], "--track"),
        (["--policy", "greedy"], "--policy"),
        (["--noise", "gauss"], "--noise"),
        (["--bound-violations", "1.5"], "--bound-violations"),
        (["--bound-excess", "0"], "--bound-excess"),
        (["--noise-corr-s", "-1"], "--noise-corr-s"),
        (["--dynamics", "rotorpy", "--physics-hz", "20"], "--physics-hz"),
        (["--control-hz", "0.1"], "--control-hz"),
        (["--accel-limit", "0.1"], "--accel-limit"),
        (["--body", "box:1,1"], "--body"),
        (["--noise-ball-mps", "-0.5"], "--noise-ball-mps"),
        (["--sweep", "noise_ball_mps=0,-1"], "--noise-ball-mps"),
    ],
)
def test_bad_issue16_options_name_their_flag(tmp_path, args, flag):
    res = runner.invoke(app, ["experiment", "--quick", "-o", str(tmp_path / "o"), *args])
    assert res.exit_code != 0 and "Traceback" not in res.output
    assert flag in res.output and len(res.output.strip().splitlines()) == 1, res.output
    assert not (tmp_path / "o").exists()


def test_missing_rotorpy_is_one_line_before_any_work(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "rotorpy.vehicles.multirotor", None)
    res = runner.invoke(app, ["experiment", "--quick", "--dynamics", "rotorpy", "-o", str(tmp_path / "o")])
    assert res.exit_code != 0 and "pip install 'sbc-cli[sim]'" in res.output
    assert len(res.output.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


@pytest.mark.rotorpy
def test_rotorpy_results_are_identical_serially_in_processes_and_on_dask(maps):
    """The quadrotor's trials (correlated errors with outliers, the filter in the loop) give the
    same logs and metrics whichever executor flies them, under the same seed."""
    pytest.importorskip("rotorpy")
    distributed = pytest.importorskip("distributed")
    from sbc_cli.sim.experiment import run_trials

    noisy = dict(dynamics="rotorpy", track="dense", level_m=1.0, level_index=2, noise_corr_s=0.5, bound_violations=0.2)
    specs = [spec(method=m, **noisy) for m in ("nominal", "sbc-uncertainty")]
    serial = run_trials(specs, maps, jobs=1, dask_address=None)
    parallel = run_trials(specs, maps, jobs=2, dask_address=None)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        remote = run_trials(specs, maps, jobs=1, dask_address=cluster.scheduler_address)

    def metrics(rs):
        return [
            (r.safe, r.gates_passed, r.min_distance_m, r.steps, r.modified_steps, r.outside_bounds_estimates)
            for r in rs
        ]

    assert all(r.steps > 20 for r in serial) and serial[1].modified_steps > 0
    assert serial[0].log_bytes != serial[1].log_bytes  # the filter changed the flight
    for other in (parallel, remote):
        assert [r.log_bytes for r in other] == [r.log_bytes for r in serial]
        assert metrics(other) == metrics(serial)


@pytest.mark.rotorpy
def test_tiny_rotorpy_experiment_end_to_end(maps, tmp_path):
    """One rotorpy trial through the filter on the dense track: flown, logged, replayable."""
    pytest.importorskip("rotorpy")
    from sbc_cli.logs import read_log

    serial = run_trial(spec(method="sbc-uncertainty", dynamics="rotorpy", track="dense"), maps)
    assert serial.steps > 20 and serial.modified_steps > 0
    p = tmp_path / serial.log_name
    p.write_bytes(serial.log_bytes)
    flight = read_log(p)
    # the logged attitude is the quadrotor's: it tilts (not yaw only) while it accelerates
    q = flight.pose_quat_xyzw
    assert np.abs(q[:, :2]).max() > 0.01 and len(flight.cmd_time_ns) == serial.steps
