"""A byte-mutation fuzzer of the MCAP readers: every mutated log is read, or refused with one LogError line.

The seeds are the sample flight (JSON, zstd chunks, written by sbc's simulator) and a ROS 2
flight written by mcap_ros2's Writer. Each example applies one to four mutations (a byte flip,
an overwrite with random bytes or with an interesting 64-bit length, an insertion, a deletion,
a truncation) and runs ``read_log`` (the column reader and the reference reader), ``inspect_log``
and ``LogWriter.copy_log`` (the replay's copy, chunks kept). Each outcome must be a result or a
LogError of one line, never another exception (an internal error), never "not enough memory"
(a 200 KiB file must not need that much), within hypothesis' deadline and without growing the
process's peak memory by more than :data:`MEMORY_GROWTH_BYTES`.

A small fixed budget runs with the normal suite; ``make fuzz-logs`` (or ``SBC_FUZZ_EXAMPLES``)
runs longer, with random seeds.
"""

from __future__ import annotations

import os
import resource
import struct
import tempfile
import warnings
from pathlib import Path

import mcap_craft as craft
import pytest
from hostile import REPO
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sbc_cli.errors import LogError
from sbc_cli.logs import LogWriter, inspect_log, read_log
from sbc_cli.logs.types import FlightLog

EXAMPLES = int(os.environ.get("SBC_FUZZ_EXAMPLES", "40"))
#: the peak RSS may grow by at most this over the whole run (the readers' own limits are far above
#: what a 200 KiB mutant can reach without a bomb, which the chunk limits refuse)
MEMORY_GROWTH_BYTES = 1 << 30

_DIR = Path(tempfile.mkdtemp(prefix="sbc-fuzz-logs-"))
SEEDS = {"json": REPO / "samples" / "log.mcap", "ros2": _DIR / "ros2.mcap"}
INTERESTING_U64 = [0, 1, 22, 255, 2**16, 2**31, 2**32 - 1, 2**32, 2**62, 2**63 - 1, 2**63, 2**64 - 1]


@pytest.fixture(scope="module")
def seeds() -> dict[str, bytes]:
    if not SEEDS["ros2"].exists():
        craft.ros2_log(SEEDS["ros2"], n=300)
    return {name: path.read_bytes() for name, path in SEEDS.items()}


def _peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # kB on Linux


_BASELINE: list[int] = []

# a mutation: (kind, where as a fraction of the file, a parameter)
mutation = st.one_of(
    st.tuples(st.just("flip"), st.floats(0, 1, exclude_max=True), st.integers(1, 255)),
    st.tuples(st.just("overwrite"), st.floats(0, 1, exclude_max=True), st.binary(min_size=1, max_size=16)),
    st.tuples(st.just("u64"), st.floats(0, 1, exclude_max=True), st.sampled_from(INTERESTING_U64)),
    st.tuples(st.just("insert"), st.floats(0, 1), st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("delete"), st.floats(0, 1, exclude_max=True), st.integers(1, 4096)),
    st.tuples(st.just("truncate"), st.floats(0, 1, exclude_max=True), st.none()),
)


def mutate(data: bytes, mutations) -> bytes:
    out = bytearray(data)
    for kind, where, arg in mutations:
        if not out:
            break
        at = int(where * len(out))
        if kind == "flip":
            out[at] ^= arg
        elif kind == "overwrite":
            out[at : at + len(arg)] = arg
        elif kind == "u64":
            out[at : at + 8] = struct.pack("<Q", arg)
        elif kind == "insert":
            out[at:at] = arg
        elif kind == "delete":
            del out[at : at + arg]
        else:
            del out[at:]
    return bytes(out)


def _outcomes(path: Path) -> list:
    """What each reader makes of ``path``: its result, or the LogError it raised (anything else propagates)."""
    out = []
    calls = [
        lambda: read_log(path),
        lambda: read_log(path, fast=False),
        lambda: inspect_log(path),
        lambda: _copy(path),
    ]
    for call in calls:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                out.append(call())
        except LogError as exc:
            out.append(exc)
    return out


def _copy(path: Path) -> int:
    with LogWriter(_DIR / "copy.mcap", "json", force=True) as w:
        return w.copy_log(path, keep_chunks=True)


def _check(data: bytes) -> None:
    if not _BASELINE:
        _BASELINE.append(_peak_rss_bytes())
    path = _DIR / "mutant.mcap"
    path.write_bytes(data)
    outcomes = _outcomes(path)
    assert isinstance(outcomes[0], (FlightLog, LogError)) and isinstance(outcomes[2], (dict, LogError))
    for outcome in outcomes:
        if isinstance(outcome, LogError):
            text = str(outcome)
            assert "\n" not in text and "not enough memory" not in text, text
            assert text.startswith(str(path)), text  # the file is named
    fast, reference = outcomes[0], outcomes[1]
    assert type(fast) is type(reference), (fast, reference)  # the two readers agree on the outcome
    assert _peak_rss_bytes() - _BASELINE[0] < MEMORY_GROWTH_BYTES


_SETTINGS = settings(
    max_examples=EXAMPLES,
    deadline=20_000,  # ms per example, four reads of a 200 KiB log on a loaded machine
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large],
    derandomize=EXAMPLES <= 40,
)


@pytest.mark.parametrize("seed_name", ["json", "ros2"])
def test_the_seeds_are_read_cleanly(seeds, seed_name):
    path = _DIR / f"seed-{seed_name}.mcap"
    path.write_bytes(seeds[seed_name])
    log = read_log(path)
    assert len(log.cmd_time_ns) > 100 and log.warnings == ()


@_SETTINGS
@given(mutations=st.lists(mutation, min_size=1, max_size=4))
def test_mutated_sample_logs_are_read_or_refused_in_one_line(seeds, mutations):
    _check(mutate(seeds["json"], mutations))


@_SETTINGS
@given(mutations=st.lists(mutation, min_size=1, max_size=4))
def test_mutated_ros2_logs_are_read_or_refused_in_one_line(seeds, mutations):
    _check(mutate(seeds["ros2"], mutations))


def test_mutate():
    data = bytes(range(16))
    assert mutate(data, [("flip", 0.0, 1)])[0] == 1
    assert mutate(data, [("truncate", 0.5, None)]) == data[:8]
    assert mutate(data, [("insert", 1.0, b"ab")]) == data + b"ab"
    assert mutate(data, [("delete", 0.25, 4)]) == data[:4] + data[8:]
    assert mutate(data, [("u64", 0.0, 2**64 - 1)]) == b"\xff" * 8 + data[8:]
