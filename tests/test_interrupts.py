"""Interrupt handling: SIGINT/SIGTERM raise Interrupted, a dropped interrupt is raised again by check()."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from sbc_cli import interrupts

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def handlers():
    old = {s: signal.getsignal(s) for s in interrupts.EXIT_CODES}
    interrupts.install()
    yield
    for s, h in old.items():
        signal.signal(s, h)
    interrupts._signal_received = None


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_raises_interrupted(handlers, sig, code):
    with pytest.raises(interrupts.Interrupted) as e:
        os.kill(os.getpid(), sig)
        for _ in range(10**6):  # the handler runs between bytecodes
            pass
    assert e.value.signum == sig and e.value.exit_code == code
    assert isinstance(e.value, KeyboardInterrupt)
    assert interrupts.requested()


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the drop is the point
def test_a_dropped_interrupt_is_raised_again_by_check(handlers):
    class Swallows:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGTERM)  # raised inside __del__: Python ignores it

    obj = Swallows()
    del obj
    with pytest.raises(interrupts.Interrupted) as e:
        interrupts.check()
    assert e.value.signum == signal.SIGTERM


def test_a_signal_in_a_deferred_block_is_recorded_and_raised_by_the_check_after_it(handlers):
    """Inside ``deferred`` (code waiting on a thread pool's locks) nothing is raised asynchronously."""
    with interrupts.deferred():
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(10**6):  # bytecodes on which the handler would otherwise raise
            pass
        assert interrupts.requested()
    with pytest.raises(interrupts.Interrupted) as e:
        interrupts.check()
    assert e.value.signum == signal.SIGTERM


def test_the_threaded_distance_kernels_stop_at_a_signal_and_raise_it_after_their_spans(handlers):
    """_run_threaded: a signal while it waits drops the spans not started and raises after the running ones."""
    import threading
    import time

    from sbc_cli.geometry._distance_kernels import _run_threaded

    ran, lock = [], threading.Lock()

    def run(a, b):
        if a == 0:
            os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
        with lock:
            ran.append(a)

    with pytest.raises(interrupts.Interrupted):
        _run_threaded(run, list(range(0, 41)))
    assert 1 <= len(ran) < 40 and not [t for t in threading.enumerate() if t.name.startswith("sbc-distance")]


def test_check_is_silent_without_a_signal(handlers):
    interrupts.check()
    assert not interrupts.requested()


def test_sigterm_in_a_subprocess_exits_143():
    code = textwrap.dedent(
        """
        import os, signal, sys, time
        from sbc_cli import interrupts
        interrupts.install()
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
        except interrupts.Interrupted as e:
            sys.exit(e.exit_code)
        """
    )
    env = dict(os.environ, PYTHONPATH=str(REPO))
    r = subprocess.run([sys.executable, "-c", code], env=env, timeout=60)
    assert r.returncode == 143


def test_an_interrupt_during_an_import_is_raised_after_it(tmp_path):
    """Libraries guard imports with ``except BaseException`` (trimesh): the interrupt must outlive that."""
    (tmp_path / "swallows.py").write_text(
        textwrap.dedent(
            """
            import os, signal, time
            try:
                os.kill(os.getpid(), signal.SIGINT)
                t = time.monotonic()
                while time.monotonic() - t < 0.2:  # the handler runs here, inside the import
                    pass
            except BaseException:
                SWALLOWED = True
            """
        )
    )
    code = textwrap.dedent(
        """
        import sys, time
        from sbc_cli import interrupts
        interrupts.install()
        try:
            import swallows
            t = time.monotonic()
            while time.monotonic() - t < 5:
                pass
        except interrupts.Interrupted as e:
            sys.exit(e.exit_code if not hasattr(swallows, "SWALLOWED") else 3)
        sys.exit(4)  # the interrupt was lost
        """
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), str(tmp_path)]))
    r = subprocess.run([sys.executable, "-c", code], env=env, timeout=60)
    assert r.returncode == 130


def test_a_resent_interrupt_is_dropped_once_one_was_raised(handlers):
    """After check() raised the interrupt, a second one would only cut the cleanup short."""
    import time

    interrupts._signal_received = signal.SIGINT  # as if it arrived during an import
    interrupts.resend_later(signal.SIGINT, delay_s=0.05)
    with pytest.raises(interrupts.Interrupted):
        interrupts.check()
    t = time.monotonic()
    while time.monotonic() - t < 0.3:  # the resend would be raised here
        pass
