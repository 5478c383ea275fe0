"""A byte-mutation fuzzer of the HDF5 map reader: every mutated map is read as a map or refused with MapFormatError.

Never another exception, a hang (hypothesis' deadline) or a blow-up in memory (the reader's
declared-size checks refuse a size before it is allocated). A small fixed budget runs in CI;
``make fuzz`` sets ``SBC_FUZZ_EXAMPLES`` for a longer run.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sbc_cli.errors import MapFormatError
from sbc_cli.gate import GateSpec
from sbc_cli.maps.build import build_map
from sbc_cli.maps.format import MapData, read_map

EXAMPLES = int(os.environ.get("SBC_FUZZ_EXAMPLES", "200"))

_DIR = Path(tempfile.mkdtemp(prefix="sbc-fuzz-maps-"))
_SEED = _DIR / "seed.h5"


def _seed() -> bytes:
    if not _SEED.exists():
        build_map(_SEED, gate=GateSpec(), resolution_m=0.6, padding_m=0.3)
    return _SEED.read_bytes()


@pytest.fixture(scope="module")
def seed() -> bytes:
    return _seed()


def _read(data: bytes):
    path = _DIR / "mutant.h5"
    path.write_bytes(data)
    try:
        return read_map(path)
    except MapFormatError as exc:
        return exc


# a mutation: overwrite bytes at an offset (a fraction of the file), or cut the file there
mutation = st.tuples(
    st.floats(0, 1, exclude_max=True),
    st.one_of(st.binary(min_size=1, max_size=8), st.just(None)),
)


@settings(
    max_examples=EXAMPLES,
    deadline=5000,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=EXAMPLES <= 200,
)
@given(mutations=st.lists(mutation, min_size=1, max_size=4))
def test_mutated_maps_are_read_or_refused(seed, mutations):
    data = bytearray(seed)
    for where, new in mutations:
        at = int(where * len(data))
        if new is None:
            del data[at:]
            if not data:
                break
        else:
            data[at : at + len(new)] = new
    outcome = _read(bytes(data))
    assert isinstance(outcome, (MapData, MapFormatError)), type(outcome)
    if isinstance(outcome, MapFormatError):
        assert "\n" not in str(outcome) and "internal error" not in str(outcome), str(outcome)


def test_the_seed_is_a_map(seed):
    assert isinstance(_read(seed), MapData)
