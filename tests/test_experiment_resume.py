"""``sbc experiment``: trials written as they finish, a stopped run leaves whole trials only, and
``resume`` keeps those that verify and flies the rest, to the results an uninterrupted run gives."""

from __future__ import annotations

import json

import pytest

from sbc_cli.errors import OutputExistsError
from sbc_cli.sim.experiment import ExperimentConfig, run_experiment, trial_specs
from sbc_cli.sim.resume import kept_trials, record_path

CFG = ExperimentConfig(tracks=1, laps=1, levels_m=(0.0, 1.5), methods=("nominal", "sbc"))


def _stop_after(n: int):
    """A progress factory whose callback raises KeyboardInterrupt (as Ctrl-C would) once ``n`` trials finished."""

    def factory(total):
        done = [0]

        def advance():
            done[0] += 1
            if done[0] == n:
                raise KeyboardInterrupt

        return advance

    return factory


def _results(folder) -> dict:
    """results.json without the trials' wall times (not results: they differ between runs)."""
    results = json.loads((folder / "results.json").read_text())
    for trial in results["trials"]:
        trial.pop("wall_s", None)
    return results


def _files(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    out = tmp_path_factory.mktemp("fresh") / "exp"
    run_experiment(CFG, out)
    return out


def test_a_stopped_run_keeps_whole_trials_and_resume_gives_the_fresh_results(fresh, tmp_path):
    out = tmp_path / "exp"
    with pytest.raises(KeyboardInterrupt):
        run_experiment(CFG, out, progress_factory=_stop_after(2))
    left = _files(out)
    assert "results.json" not in left and not [f for f in left if f.endswith(".tmp")], left
    specs = trial_specs(CFG)
    assert sorted(kept_trials(out, specs)) == [0, 1]  # two whole trials, each log and record
    assert sum(f.startswith("trials/") for f in left) == 2 and sum(f.startswith("logs/") for f in left) == 2
    with pytest.raises(OutputExistsError):  # without resume (or force), the folder is refused
        run_experiment(CFG, out)
    summary = run_experiment(CFG, out, resume=True)
    assert summary.pop("resumed") == {"kept": 2, "flown": 2}
    assert _results(out) == _results(fresh)
    for spec in specs:
        name = f"logs/{spec.name}.mcap"
        assert (out / name).read_bytes() == (fresh / name).read_bytes(), name
    again = run_experiment(CFG, out, resume=True)  # a finished run: everything kept
    assert again.pop("resumed") == {"kept": 4, "flown": 0}


def test_resume_flies_again_what_does_not_verify(fresh, tmp_path):
    import shutil

    out = tmp_path / "exp"
    shutil.copytree(fresh, out)
    specs = trial_specs(CFG)
    with open(out / "logs" / f"{specs[0].name}.mcap", "ab") as f:
        f.write(b"\0")  # a log changed since
    record_path(out, specs[1].name).write_text("{not json")  # a damaged record
    other = json.loads(record_path(out, specs[2].name).read_text())
    other["spec"]["seed"] = 7  # a record of another experiment
    record_path(out, specs[2].name).write_text(json.dumps(other))
    (out / "maps" / "gate.h5").write_bytes(b"not a map")  # the maps are built again
    assert sorted(kept_trials(out, specs)) == [3]
    summary = run_experiment(CFG, out, resume=True)
    assert summary.pop("resumed") == {"kept": 1, "flown": 3}
    assert _results(out) == _results(fresh)
    assert _files(out) == _files(fresh)
