"""interrupts.call_in_child: results, errors (with their parameter) and interrupts cross the process boundary."""

import os
import pickle
import signal
import threading
import time

import numpy as np
import pytest

from sbc_cli import interrupts
from sbc_cli.errors import BoundsError, MapFormatError, OutputExistsError, SbcError


def _square(a):
    return a * a


def _fail():
    raise BoundsError("tolerance_m must be > 0, got -1", "m.h5", parameter="tolerance_m")


def _sleep_forever():
    while True:
        time.sleep(0.01)


def _die():
    os._exit(7)


@pytest.mark.parametrize(
    "err",
    [
        BoundsError("yaw_deg must be >= 0", parameter="yaw_deg"),
        MapFormatError("not a map", "x.h5"),
        OutputExistsError("out.h5"),
        SbcError("plain"),
    ],
)
def test_errors_pickle_whole(err):
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is type(err)
    assert str(back) == str(err)
    assert (back.path, back.parameter, back.detail) == (err.path, err.parameter, err.detail)


@pytest.fixture
def installed():
    """The CLI's handlers, restored afterwards."""
    old = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    was = interrupts._installed
    interrupts.install()
    yield
    for sig, handler in old.items():
        signal.signal(sig, handler)
    interrupts._signal_received = None
    interrupts._installed = was


def test_result_comes_back(installed):
    a = np.arange(12.0).reshape(4, 3)
    np.testing.assert_array_equal(interrupts.call_in_child(_square, a), a * a)


def test_without_install_it_is_a_plain_call(monkeypatch):
    monkeypatch.setattr(interrupts, "_installed", False)
    assert interrupts.call_in_child(os.getpid) == os.getpid()


def test_error_is_raised_in_the_parent_with_its_parameter(installed):
    with pytest.raises(BoundsError) as info:
        interrupts.call_in_child(_fail)
    assert info.value.parameter == "tolerance_m"
    assert str(info.value) == "m.h5: tolerance_m must be > 0, got -1"


def test_a_child_that_dies_is_an_error_not_a_hang(installed):
    with pytest.raises(SbcError, match="exit code 7"):
        interrupts.call_in_child(_die)


def test_interrupt_kills_the_child_promptly(installed):
    threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT)).start()
    t0 = time.monotonic()
    with pytest.raises(interrupts.Interrupted):
        interrupts.call_in_child(_sleep_forever)
    assert time.monotonic() - t0 < 5.0
