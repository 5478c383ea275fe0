"""Perception errors of the simulated gate-pose estimator.

Every model draws a *unit error* ``e`` in ``[-1, 1]^4`` per estimate and scales it:

* ``box`` (the default, ``model="uniform"``): position error ``e[:3] * translation_bound_m``
  along the gate's own x, y, z axes, yaw error ``e[3] * yaw_bound``: the errors the
  inflated map is built for.
* ``spherical`` (the paper's VAE reports the next gate in spherical coordinates relative to the
  drone): range error ``e[0] * (range_base_m + range_per_m * rho)`` (growing with the range
  ``rho``), azimuth error ``e[1] * azimuth_deg``, elevation error ``e[2] * elevation_deg`` (so
  the lateral error grows with range too), yaw error ``e[3] * yaw_bound``. Far gates are
  seen worse than the assumed box; near ones better.

How ``e`` evolves from one control step to the next:

* ``corr_s == 0``: independent uniform draws at every step.
* ``corr_s = tau > 0``: a *reflected random walk*: ``e' = fold(e + sigma xi)``, ``xi`` standard
  normal, ``sigma = (2 / pi) sqrt(2 dt / tau)``, ``fold`` reflecting at +-1. Bounded by
  construction (``fold`` maps every real into [-1, 1], see :func:`fold_unit`). The folded
  Gaussian kernel is symmetric, so the uniform law is stationary: started uniform (a newly
  seen gate), every estimate is marginally uniform in the bounds, exactly like the
  independent draws. Its eigenfunctions are ``cos(n pi (e + 1) / 2)`` with eigenvalues
  ``exp(-n^2 dt / tau)``, so the autocorrelation of each component at lag ``t`` is
  ``sum_{n odd} (96 / (pi^4 n^4)) exp(-n^2 t / tau)`` (:func:`walk_autocorrelation`): 98.6 %
  of it decays with time constant exactly ``tau``.
* ``violation_rate = p > 0``: a fraction ``p`` of the estimates are outliers: every component is
  ``sign * (1 + excess * U(0, 1])``, beyond its bound by up to ``excess`` of it (the walk
  underneath goes on). With ``corr_s == 0`` each estimate is an outlier independently with
  probability ``p``. With ``corr_s = tau > 0`` outliers come in episodes (a misdetection that
  persists): a two-state Markov chain leaves an episode with probability ``1 - exp(-dt/tau)``
  per step (mean length ``tau``) and enters one with probability ``q_leave p / (1 - p)``, so
  its stationary fraction is exactly ``p`` (a new gate starts in that law); the outlier drawn at
  an episode's start is held.

A new gate (one not estimated at the previous step) starts from a fresh uniform draw.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..errors import InputError
from ..frames import rotate_z

__all__ = [
    "NOISE_MODELS",
    "SphericalBounds",
    "SPHERICAL_BOUNDS",
    "fold_unit",
    "walk_sigma",
    "walk_autocorrelation",
    "spherical_error_world",
    "PerceptionNoise",
]

NOISE_MODELS = ("uniform", "spherical")


class SphericalBounds(NamedTuple):
    """Half-widths of a spherical estimate's errors: range ``base + per_m * rho`` (m), angles (deg)."""

    range_base_m: float = 0.05
    range_per_m: float = 0.04
    azimuth_deg: float = 2.0
    elevation_deg: float = 1.5


SPHERICAL_BOUNDS = SphericalBounds()


def fold_unit(x) -> np.ndarray:
    """Reflect reals into [-1, 1] at +-1: ``1 - |((x + 1) mod 4) - 2|`` (the identity on [-1, 1])."""
    x = np.asarray(x, dtype=float)
    y = 1.0 - np.abs(np.mod(x + 1.0, 4.0) - 2.0)
    # the formula maps into [-1, 1] exactly in real arithmetic; clip guards the last bit of rounding
    return np.clip(y, -1.0, 1.0)


def walk_sigma(dt_s: float, corr_s: float) -> float:
    """Step size of the reflected walk on [-1, 1] with correlation time ``corr_s``: ``(2/pi) sqrt(2 dt/tau)``."""
    return (2.0 / math.pi) * math.sqrt(2.0 * dt_s / corr_s)


def walk_autocorrelation(lag_s, corr_s: float, terms: int = 50) -> np.ndarray:
    """Autocorrelation of a stationary walk component: ``sum_{n odd} 96 / (pi^4 n^4) exp(-n^2 t / tau)``."""
    t = np.asarray(lag_s, dtype=float)
    n = np.arange(1, 2 * terms, 2, dtype=float)
    w = 96.0 / (math.pi**4 * n**4)
    return np.sum(w * np.exp(-np.multiply.outer(t, n**2) / corr_s), axis=-1)


def spherical_error_world(unit, gate_position_m, drone_position_m, bounds: SphericalBounds = SPHERICAL_BOUNDS):
    """World-frame position error (3,) of a spherical estimate, unit errors ``unit[:3]`` (range, azimuth, elevation).

    The line of sight ``s = gate - drone`` in range, azimuth (about world z) and elevation;
    each is moved by its unit error times its bound; the error is the moved point minus the gate.
    """
    s = np.asarray(gate_position_m, dtype=float) - np.asarray(drone_position_m, dtype=float)
    rho = float(np.linalg.norm(s))
    az = math.atan2(s[1], s[0])
    el = math.atan2(s[2], math.hypot(s[0], s[1]))
    r2 = max(0.0, rho + unit[0] * (bounds.range_base_m + bounds.range_per_m * rho))
    az2 = az + unit[1] * math.radians(bounds.azimuth_deg)
    el2 = el + unit[2] * math.radians(bounds.elevation_deg)
    moved = r2 * np.array([math.cos(el2) * math.cos(az2), math.cos(el2) * math.sin(az2), math.sin(el2)])
    return moved - s


class PerceptionNoise:
    """Stateful gate-pose error source (one per estimator), see the module docstring.

    Parameters
    ----------
    model : "uniform" or "spherical"
    translation_bound_m : (3,) ; yaw_bound_deg : the assumed bounds (the box model's scale)
    dt_s : the control step
    corr_s : correlation time (0: independent draws)
    violation_rate : probability that an estimate is an outlier beyond the bounds
    excess : an outlier's largest excess, as a fraction of the bound (> 0)
    spherical : SphericalBounds
    """

    def __init__(
        self,
        model: str = "uniform",
        translation_bound_m=(0.25, 0.25, 0.15),
        yaw_bound_deg: float = 8.0,
        dt_s: float = 0.05,
        corr_s: float = 0.0,
        violation_rate: float = 0.0,
        excess: float = 0.5,
        spherical: SphericalBounds = SPHERICAL_BOUNDS,
    ):
        if model not in NOISE_MODELS:
            raise InputError(f"noise model must be one of {', '.join(NOISE_MODELS)}, not {model!r}", parameter="noise")
        if not (math.isfinite(corr_s) and 0.0 <= corr_s <= 1e4):
            raise InputError(f"noise_corr_s must be between 0 and 10000 s, not {corr_s}", parameter="noise_corr_s")
        if not (0.0 <= violation_rate <= 1.0):
            raise InputError(
                f"bound_violations must be a fraction in [0, 1], not {violation_rate}", parameter="bound_violations"
            )
        if not (math.isfinite(excess) and 0.0 < excess <= 10.0):
            raise InputError(f"bound_excess must be in (0, 10], not {excess}", parameter="bound_excess")
        self.model = model
        self.translation_bound_m = np.asarray(translation_bound_m, dtype=float).reshape(3)
        self.yaw_bound_rad = math.radians(yaw_bound_deg)
        self.dt_s, self.corr_s = float(dt_s), float(corr_s)
        self.violation_rate, self.excess = float(violation_rate), float(excess)
        self.spherical = spherical
        self._sigma = walk_sigma(dt_s, corr_s) if corr_s > 0 else 0.0
        self._walks: dict[int, tuple[int, np.ndarray]] = {}  # gate id -> (step, unit error)
        # outlier episodes: gate id -> (step, the held outlier or None outside an episode)
        self._episodes: dict[int, tuple[int, np.ndarray | None]] = {}
        self._leave = 1.0 - math.exp(-dt_s / corr_s) if corr_s > 0 else 1.0
        if violation_rate >= 1.0:
            self._leave = 0.0  # every estimate an outlier: no episode ends
        p = min(violation_rate, 1.0 - 1e-12)
        self._enter = min(1.0, self._leave * p / (1.0 - p))
        self.estimates = 0
        self.outliers = 0

    def unit(self, rng: np.random.Generator, key: int, step: int) -> np.ndarray:
        """The unit error (4,) of gate ``key``'s estimate at control step ``step`` (outliers beyond +-1)."""
        last = self._walks.get(key)
        if self.corr_s > 0 and last is not None and last[0] == step - 1:
            e = fold_unit(last[1] + self._sigma * rng.standard_normal(4))
        else:
            # two calls in this order: the draws of the original independent model, bit for bit
            e = np.concatenate([rng.uniform(-1.0, 1.0, size=3), [rng.uniform(-1.0, 1.0)]])
        if self.corr_s > 0:
            self._walks = {k: v for k, v in self._walks.items() if v[0] >= step - 1}
            self._walks[key] = (step, e)
        self.estimates += 1
        if self.violation_rate <= 0:
            return e
        if self.corr_s <= 0:
            if rng.random() < self.violation_rate:
                self.outliers += 1
                return self._outlier(rng, e)
            return e
        held = self._episodes.get(key)
        if held is None or held[0] != step - 1:  # a gate not seen last step: the stationary law, p
            out = self._outlier(rng, e) if rng.random() < self.violation_rate else None
        elif held[1] is not None:  # in an episode: it goes on unless it ends now
            out = held[1] if rng.random() >= self._leave else None
        else:
            out = self._outlier(rng, e) if rng.random() < self._enter else None
        self._episodes = {k: v for k, v in self._episodes.items() if v[0] >= step - 1}
        self._episodes[key] = (step, out)
        if out is None:
            return e
        self.outliers += 1
        return out

    def _outlier(self, rng: np.random.Generator, e: np.ndarray) -> np.ndarray:
        sign = np.where(e < 0, -1.0, 1.0)
        return sign * (1.0 + self.excess * (1.0 - rng.random(4)))  # (0, 1]: strictly outside

    def sample(
        self, rng: np.random.Generator, key: int, step: int, gate_position_m, gate_yaw_rad: float, drone_position_m
    ) -> tuple[np.ndarray, float]:
        """Position error (3,) along the gate's axes and yaw error (rad) of one estimate of a gate."""
        e = self.unit(rng, key, step)
        if self.model == "uniform":
            return e[:3] * self.translation_bound_m, float(e[3] * self.yaw_bound_rad)
        world = spherical_error_world(e, gate_position_m, drone_position_m, self.spherical)
        return rotate_z(world, -float(gate_yaw_rad)), float(e[3] * self.yaw_bound_rad)

    def outside_bounds(self, delta_m, delta_yaw_rad: float) -> bool:
        """Whether an error exceeds the assumed bounds (the inflated map's) on any axis."""
        return bool(
            np.any(np.abs(delta_m) > self.translation_bound_m * (1 + 1e-12)) or abs(delta_yaw_rad) > self.yaw_bound_rad
        )
