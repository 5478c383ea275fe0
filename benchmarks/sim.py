"""Benchmark of the simulator's dynamics: simulated seconds per wall second (and per CPU second).

Run: ``.venv/bin/python benchmarks/sim.py [--seconds 4] [--repeat 3]``

Each model flies the same 20 Hz command sequence (4 m/s steps in random horizontal
directions, held 0.2 s each, as a filtered policy's commands change) for ``--seconds`` of
simulated time, ``--repeat`` times, alternating the models so that a loaded machine slows
them alike; the medians are printed with their ratio to the first-order model measured in the
same run:

* ``first-order``: ``FirstOrderDynamics`` (the experiment's fast model);
* ``rotorpy <vehicle> <hz> Hz <loop>``: ``RotorpyDynamics`` at 100 and 200 Hz physics, the
  Crazyflie and the Hummingbird, the limited velocity loop (the default) and rotorpy's own
  ``cmd_vel``.

The full experiment's cost follows: trials x laps x about 13 simulated s a lap of the 50 m loop,
divided by this rate and by the processes (``--jobs``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def _commands(seconds: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = int(round(seconds * 20))
    heading = np.repeat(rng.uniform(-np.pi, np.pi, size=n // 4 + 1), 4)[:n]
    return np.stack([4 * np.cos(heading), 4 * np.sin(heading), np.zeros(n)], axis=1)


def _fly(make, commands) -> tuple[float, float]:
    d = make()
    rng = np.random.default_rng(0)
    w0, c0 = time.perf_counter(), time.process_time()
    for u in commands:
        d.step(u, 0.05, rng)
    return time.perf_counter() - w0, time.process_time() - c0


def main(argv=None) -> None:
    from sbc_cli.sim.dynamics import FirstOrderDynamics, RotorpyDynamics

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    commands = _commands(args.seconds)
    start = np.array([0.0, 0.0, 2.5])
    models = {"first-order": lambda: FirstOrderDynamics(start, 0.0, 0.2, 0.3, 0.05)}
    for vehicle in ("crazyflie", "hummingbird"):
        for hz in (100.0, 200.0):
            models[f"rotorpy {vehicle} {hz:g} Hz limited"] = lambda v=vehicle, h=hz: RotorpyDynamics(
                start, 0.0, v, h, 5.0, 8.0
            )
        models[f"rotorpy {vehicle} 100 Hz cmd_vel"] = lambda v=vehicle: RotorpyDynamics(start, 0.0, v, 100.0, 5.0, None)
    RotorpyDynamics(start)  # import rotorpy outside the timings
    wall = {k: [] for k in models}
    cpu = {k: [] for k in models}
    for _ in range(args.repeat):
        for name, make in models.items():
            w, c = _fly(make, commands)
            wall[name].append(w)
            cpu[name].append(c)
    base = statistics.median(wall["first-order"])
    print(f"{args.seconds:g} simulated s, 20 Hz commands, median of {args.repeat} (alternating)")
    print(f"{'model':42s} {'sim s / wall s':>15s} {'sim s / CPU s':>14s} {'wall x first-order':>19s}")
    for name in models:
        w, c = statistics.median(wall[name]), statistics.median(cpu[name])
        print(f"{name:42s} {args.seconds / w:15.2f} {args.seconds / c:14.2f} {w / base:19.0f}")


if __name__ == "__main__":
    main()
