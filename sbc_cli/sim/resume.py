"""The trials of an experiment folder, written one by one as they finish, and kept by ``resume``.

Each finished trial is two files, each written atomically: its flight log ``logs/<name>.mcap``
and then its record ``trials/<name>.json`` (the result, its spec, and the log's size and
SHA-256). A run that is stopped (Ctrl-C, SIGTERM, an error) leaves only whole trials. A run
with ``resume`` keeps a trial whose record parses, whose spec is the one this run would fly and
whose log has the recorded size and digest; it flies the others again.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, fields
from pathlib import Path

__all__ = ["TRIALS_FOLDER", "kept_trials", "record_path", "write_trial"]

TRIALS_FOLDER = "trials"
_RECORD_VERSION = 1


def record_path(out_dir: Path, name: str) -> Path:
    """``out_dir/trials/<name>.json``: the record of trial ``name``."""
    return Path(out_dir) / TRIALS_FOLDER / f"{name}.json"


def _log_path(out_dir: Path, name: str) -> Path:
    return Path(out_dir) / "logs" / f"{name}.mcap"


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_trial(out_dir: Path, result, force: bool = False):
    """Write a finished trial (a ``TrialResult``): its log, then its record; return it without the log's bytes."""
    from ..atomic import atomic_path

    name = result.spec.name
    log = _log_path(out_dir, name)
    log.parent.mkdir(exist_ok=True)
    with atomic_path(log, force=force) as tmp:
        tmp.write_bytes(result.log_bytes)
    record = {k: v for k, v in asdict(result).items() if k != "log_bytes"}
    record["record_version"] = _RECORD_VERSION
    record["log_size"] = len(result.log_bytes)
    record["log_sha256"] = hashlib.sha256(result.log_bytes).hexdigest()
    path = record_path(out_dir, name)
    path.parent.mkdir(exist_ok=True)
    with atomic_path(path, force=force) as tmp:
        tmp.write_text(json.dumps(record, default=float))
    return _without_log(result)


def _without_log(result):
    from dataclasses import replace

    return replace(result, log_bytes=b"")


def kept_trials(out_dir: Path, specs) -> dict[int, object]:
    """The trials of ``specs`` (TrialSpecs) already written in ``out_dir`` and verified: index -> TrialResult.

    A trial is kept if its record parses, names this spec exactly and its log has the recorded
    size and SHA-256; anything else (missing, damaged, another spec, a changed log) is flown again.
    """
    from .experiment import TrialResult, TrialSpec

    kept = {}
    result_fields = {f.name for f in fields(TrialResult)} - {"spec", "log_bytes"}
    for i, spec in enumerate(specs):
        path, log = record_path(out_dir, spec.name), _log_path(out_dir, spec.name)
        try:
            record = json.loads(path.read_text())
            if record.get("record_version") != _RECORD_VERSION or TrialSpec(**record["spec"]) != spec:
                continue
            if log.stat().st_size != record["log_size"] or _digest(log) != record["log_sha256"]:
                continue
            kept[i] = TrialResult(spec=spec, **{k: record[k] for k in result_fields})
        except (OSError, ValueError, KeyError, TypeError):  # missing, damaged or from another version
            continue
    return kept
