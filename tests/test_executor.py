"""The shared executor: same results, same order, serially, in processes and on a local Dask cluster."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sbc_cli.errors import InputError
from sbc_cli.executor import run_tasks


def _work(item, context):
    rng = np.random.default_rng(item)
    return float(rng.normal() * context["scale"]), item


def test_serial_processes_and_order():
    items = list(range(7))
    serial = run_tasks(_work, items, {"scale": 2.0})
    parallel = run_tasks(_work, items, {"scale": 2.0}, jobs=2)
    assert serial == parallel
    assert [i for _, i in parallel] == items


def test_progress_is_called_once_per_task():
    calls = []
    run_tasks(_work, [1, 2, 3], {"scale": 1.0}, jobs=2, progress=lambda: calls.append(1))
    assert len(calls) == 3


def test_bad_jobs_and_unreachable_scheduler():
    with pytest.raises(InputError):
        run_tasks(_work, [1], {"scale": 1.0}, jobs=0)
    with pytest.raises(InputError, match="cannot connect"):
        run_tasks(_work, [1], {"scale": 1.0}, dask_address="tcp://127.0.0.1:1")


def test_dask_equals_local():
    distributed = pytest.importorskip("distributed")
    items = list(range(5))
    local = run_tasks(_work, items, {"scale": 3.0})
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as c:
        remote = run_tasks(_work, items, {"scale": 3.0}, dask_address=c.scheduler_address)
    assert local == remote


def test_replay_many_on_dask_equals_local(tmp_path):
    distributed = pytest.importorskip("distributed")
    from sbc_cli.maps.build import build_map
    from sbc_cli.replay import replay_many
    from sbc_cli.sim.simulator import simulate

    m = build_map(tmp_path / "g.h5", bounds_m=[-2, 2, -2.5, 2.5, -2.5, 2.5], resolution_m=0.1).path
    logs = []
    for seed in (0, 1):
        logs.append(tmp_path / f"log{seed}.mcap")
        simulate(logs[-1], laps=1, seed=seed)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    local = replay_many(logs, m, out_dir=tmp_path / "a", jobs=2)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as c:
        remote = replay_many(logs, m, out_dir=tmp_path / "b", dask_address=c.scheduler_address)
    for a, b in zip(local, remote):
        assert (a.steps, a.modified_steps, a.min_distance_m) == (b.steps, b.modified_steps, b.min_distance_m)
    for log in logs:
        ra = json.loads((tmp_path / "a" / f"{log.stem}-report.json").read_text())
        rb = json.loads((tmp_path / "b" / f"{log.stem}-report.json").read_text())
        assert ra["per_gate"] == rb["per_gate"]


def _slow_unless_first(item, context):
    import time

    if item == 0:
        raise ValueError("task 0 fails")
    time.sleep(60)
    return item


def _sigint_self(item, context):
    import os
    import signal

    os.kill(os.getpid(), signal.SIGINT)  # what Ctrl-C on a terminal sends each process of the group
    return item


def test_on_result_is_called_in_the_parent_and_its_value_kept():
    import os

    seen = []

    def on_result(i, result):
        seen.append((i, os.getpid()))
        return ("kept", result[1])

    for jobs in (1, 2):
        seen.clear()
        out = run_tasks(_work, [5, 6, 7], {"scale": 1.0}, jobs=jobs, on_result=on_result)
        assert out == [("kept", 5), ("kept", 6), ("kept", 7)]
        assert sorted(i for i, _ in seen) == [0, 1, 2] and {pid for _, pid in seen} == {os.getpid()}


def test_a_failing_task_stops_the_workers_at_once():
    """Three tasks of a minute and one that fails: the error comes in seconds, no worker is left."""
    import multiprocessing
    import time

    t0 = time.monotonic()
    with pytest.raises(ValueError, match="task 0 fails"):
        run_tasks(_slow_unless_first, [1, 0, 2, 3], None, jobs=2)
    assert time.monotonic() - t0 < 30
    assert not multiprocessing.active_children()


def test_pool_workers_ignore_sigint():
    """Ctrl-C reaches every process of the group: the workers carry on, the parent decides."""
    assert run_tasks(_sigint_self, [1, 2, 3], None, jobs=2) == [1, 2, 3]
