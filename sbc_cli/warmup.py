"""``sbc warmup``: compile every kernel into the cache once (after an install, in a Docker build step).

Kernels are compiled on first use and cached (:mod:`sbc_cli.jit`), so the first run of each
command is slower. :func:`warm_up` runs each command's work once on tiny inputs in a temporary
folder (a coarse map of the square gate and of the sample mesh, its inflation, a short simulated
flight in both log encodings, its replay with an output log, a query through the one-state
filter), which compiles the same kernel specialisations a real run uses, into the same cache
folder. Nothing is written outside the cache and the temporary folder.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from .errors import SbcError

__all__ = ["WarmupStep", "warm_up"]


class WarmupStep(NamedTuple):
    """One step of :func:`warm_up`: what ran, its wall time and how many kernels it compiled (0: all cached)."""

    name: str
    seconds: float
    compiled: int


def _steps(tmp: Path) -> list[tuple[str, Callable[[], object]]]:
    from .filter.query import query
    from .gate import GateSpec
    from .maps.build import SAMPLE_GATE, build_map
    from .maps.inflate import PoseBounds, inflate_map
    from .replay.run import replay_log
    from .replay.truth import BodyShape
    from .sim.simulator import simulate

    square, mesh, inflated = tmp / "square.h5", tmp / "mesh.h5", tmp / "inflated.h5"
    logs = {"json": tmp / "json.mcap", "ros2": tmp / "ros2.mcap"}
    body = BodyShape("sphere", (0.25,))  # the replay's default body
    return [
        ("build-map (square gate)", lambda: build_map(square, gate=GateSpec(), resolution_m=0.25)),
        ("build-map (mesh)", lambda: build_map(mesh, mesh=SAMPLE_GATE, resolution_m=0.25, padding_m=0.3)),
        ("inflate", lambda: inflate_map(square, PoseBounds(translation_m=(0.1, 0.1, 0.1), yaw_deg=10.0), out=inflated)),
        ("simulate", lambda: [simulate(path, laps=1, encoding=enc) for enc, path in logs.items()]),
        (
            "replay",
            lambda: [replay_log(path, inflated, out=tmp / f"safe-{enc}.mcap", body=body) for enc, path in logs.items()],
        ),
        ("query", lambda: query(inflated, (0.0, 0.0, 2.0))),
    ]


def warm_up(progress: Callable[[WarmupStep], None] | None = None) -> list[WarmupStep]:
    """Run every command's kernels once (see the module docstring); the steps, each as it ends to ``progress``.

    Raises
    ------
    SbcError
        No writable folder for the compile cache (:func:`sbc_cli.jit.cache_dir`): the kernels
        could not be kept, and every run would compile them again.
    """
    from . import jit

    if jit.cache_dir() is None:
        raise SbcError(
            "no writable folder for the compile cache (set NUMBA_CACHE_DIR to one): kernels cannot be kept, "
            "every run compiles them"
        )
    done = []
    with tempfile.TemporaryDirectory(prefix="sbc-warmup-") as folder:
        for name, step in _steps(Path(folder)):
            counter = jit.compile_counter()
            t0 = time.perf_counter()
            try:
                step()
            finally:
                counter.close()
            done.append(WarmupStep(name, time.perf_counter() - t0, counter.count))
            if progress is not None:
                progress(done[-1])
    return done
