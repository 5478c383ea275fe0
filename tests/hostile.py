"""Harness of the hostile-input suite: run ``sbc`` in a subprocess with limits on memory and time.

Each case runs the installed command line as a user would (``python -m sbc_cli``), with
``RLIMIT_AS`` capping its address space and a wall-time limit, and checks the promise every
command makes: a result, or one line ``error: ...`` on stderr naming the file or option, a
non-zero exit code, no traceback, no "internal error", and nothing left in the output folder.
"""

from __future__ import annotations

import os
import pty
import resource
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

#: address-space limit of a case: numba/LLVM map about 1 GiB of virtual memory at start
MEMORY_LIMIT_BYTES = 3 << 30
TIME_LIMIT_S = 120.0


def _limits(memory_bytes: int):
    def apply():
        resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
        os.setsid()  # its own process group, so that a terminal-style Ctrl-C reaches it alone

    return apply


def _env(extra: dict | None) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("COLUMNS", "200")
    env.update(extra or {})
    return env


def run_sbc(
    *args,
    cwd: Path | None = None,
    timeout_s: float = TIME_LIMIT_S,
    memory_bytes: int = MEMORY_LIMIT_BYTES,
    env: dict | None = None,
) -> subprocess.CompletedProcess:
    """Run ``sbc ARGS`` under the limits; the completed process (text stdout/stderr)."""
    return subprocess.run(
        [sys.executable, "-m", "sbc_cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout_s,
        env=_env(env),
        preexec_fn=_limits(memory_bytes),
    )


def start_sbc(*args, cwd: Path | None = None, memory_bytes: int = MEMORY_LIMIT_BYTES, env: dict | None = None):
    """Start ``sbc ARGS`` in its own process group; the Popen (text pipes)."""
    return subprocess.Popen(
        [sys.executable, "-m", "sbc_cli", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        env=_env(env),
        preexec_fn=_limits(memory_bytes),
    )


def interrupt(
    proc: subprocess.Popen,
    sig: int = signal.SIGINT,
    after_s: float = 2.0,
    within_s: float = 1.0,
    give_up_s: float | None = None,
):
    """Send ``sig`` to the process group after ``after_s``; return (returncode, stderr, seconds to stop).

    ``within_s`` is the promise checked by the caller; the wait itself allows generously more
    (``give_up_s``, default 30 s or 20 ``within_s``), so that a slow stop is reported with its
    time instead of as a hang. A process still running then is killed and an AssertionError raised.
    """
    time.sleep(after_s)
    if proc.poll() is not None:
        raise AssertionError(f"finished before the signal (exit {proc.returncode}): {proc.stderr.read()}")
    wait_s = give_up_s if give_up_s is not None else max(30.0, 20 * within_s)
    t0 = time.monotonic()
    os.killpg(proc.pid, sig)
    try:
        _, err = proc.communicate(timeout=wait_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        raise AssertionError(f"did not stop within {wait_s} s of signal {sig}") from None
    return proc.returncode, err, time.monotonic() - t0


def time_slack() -> float:
    """How much slower than an idle machine this one runs now (>= 1): the 1-minute load per core.

    A time promise (stop within 1 s) is checked against ``promise * time_slack()``, so that a
    machine shared with other work does not fail it for being busy.
    """
    return max(1.0, os.getloadavg()[0] / (os.cpu_count() or 1))


def wait_for(condition, proc: subprocess.Popen | None = None, timeout_s: float = 60.0, poll_s: float = 0.05) -> float:
    """Wait until ``condition()`` is true (e.g. a temporary output appeared); return the seconds waited.

    Raises AssertionError if it does not happen within ``timeout_s`` or ``proc`` ends first.
    """
    t0 = time.monotonic()
    while not condition():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"ended (exit {proc.returncode}) before the condition: {proc.stderr.read()}")
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"condition not met within {timeout_s} s")
        time.sleep(poll_s)
    return time.monotonic() - t0


def temporaries(folder: Path) -> list[Path]:
    """Our atomic outputs' temporaries (``.<name>.<pid>.<random>.tmp``) in ``folder``."""
    return sorted(p for p in Path(folder).iterdir() if p.name.startswith(".") and p.name.endswith(".tmp"))


def assert_one_line_error(r: subprocess.CompletedProcess, *names: str, code: int | None = None) -> str:
    """The run failed with one ``error:`` line naming each of ``names`` (warnings allowed); return that line."""
    out = r.stdout + r.stderr
    assert r.returncode != 0, f"exit 0: {out}"
    if code is not None:
        assert r.returncode == code, (r.returncode, out)
    assert "Traceback" not in out, out
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error:")]
    assert len(errors) == 1, r.stderr
    assert all(line.startswith(("error:", "warning:")) for line in lines), r.stderr
    assert "internal error" not in errors[0], errors[0]
    for name in names:
        assert name in errors[0], (name, errors[0])
    return errors[0]


def one_line_error(result, *names: str) -> str:
    """A CliRunner ``result`` failed with one line of output, no traceback, naming each of ``names``; that line."""
    assert result.exit_code != 0
    text = result.output.strip()
    assert len(text.splitlines()) == 1 and "Traceback" not in text, text
    for name in names:
        assert name in text, text
    return text


def assert_no_leftovers(folder: Path, *allowed: str) -> None:
    """Nothing but ``allowed`` names in ``folder``: no temporaries, no partial outputs."""
    left = sorted(p.name for p in Path(folder).iterdir() if p.name not in allowed)
    assert not left, left


def run_sbc_on_a_terminal(
    args, cwd: Path | None = None, env: dict | None = None, timeout_s: float = TIME_LIMIT_S
) -> tuple[int, str, str]:
    """Run ``sbc ARGS`` with stderr on a pseudo-terminal and stdout on a pipe: (exit code, stdout, terminal text)."""
    master, slave = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sbc_cli", *map(str, args)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=slave,
        cwd=cwd,
        env=_env(env),
        preexec_fn=_limits(MEMORY_LIMIT_BYTES),
    )
    os.close(slave)
    chunks, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.5)
        if ready:
            try:
                data = os.read(master, 4096)
            except OSError:  # the terminal's other side closed: the process is gone
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    os.close(master)
    stdout, _ = proc.communicate(timeout=60)
    return proc.returncode, stdout.decode(), b"".join(chunks).decode(errors="replace")
