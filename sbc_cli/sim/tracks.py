"""Racing tracks: the paper's random loop and its hard cases.

* ``loop`` (:func:`make_track`): 8 gates on a closed loop about 50 m long (a regular octagon
  of gate centres, radius :data:`NOMINAL_RADIUS_M`, at :data:`BASE_HEIGHT_M`), each gate moved
  radially and vertically by independent uniform offsets in ``[-difficulty/2, +difficulty/2]``
  (the paper's difficulty: consecutive centres differ by at most ``difficulty`` relative to
  the nominal loop).
* ``sharp`` (:func:`sharp_track`): a narrow hairpin loop (two 9 m legs 4 m apart, a gate at each
  end of the turn) where the course turns by 90 degrees between gates 2.8 m apart, so the next
  two gates are in view at once and the gate just flown through is close beside the turn (the
  paper's first failure case).
* ``pole`` (:func:`pole_track`): the loop, started :data:`POLE_START_M` in front of gate 0 facing
  its side bar (the frame's vertical "pole"), not its opening (the paper's second failure case).
* ``dense`` (:func:`dense_track`): 8 gates on a circle 1.5 to 3 m apart (chords drawn uniformly
  in :data:`DENSE_SPACING_M` and placed exactly), so the gate after next is close.

The drone starts on gate 0's normal, 3 m before it (``SimConfig.start_distance_m``), on the
``sharp`` and ``dense`` tracks at most half-way back to the last gate.

Every gate faces along the track: its +x axis (the normal of its opening) points from the
previous gate towards the next one, in the horizontal plane. Offsets of the difficulty
level move every track's gates the same way (radially / laterally and vertically).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..errors import InputError
from ..frames import quaternion_xyzw_from_yaw
from ..gate import GATE_OPENING_M, GATE_OUTER_M

__all__ = [
    "N_GATES",
    "TRACK_LENGTH_M",
    "NOMINAL_RADIUS_M",
    "BASE_HEIGHT_M",
    "MAX_DIFFICULTY_M",
    "TRACK_KINDS",
    "POLE_START_M",
    "DENSE_SPACING_M",
    "Track",
    "make_track",
    "sharp_track",
    "pole_track",
    "dense_track",
    "track_for",
]

N_GATES = 8
TRACK_LENGTH_M = 50.0
# radius of the regular octagon whose perimeter is TRACK_LENGTH_M
NOMINAL_RADIUS_M = TRACK_LENGTH_M / (2 * N_GATES * math.sin(math.pi / N_GATES))
# high enough that a gate moved down by MAX_DIFFICULTY_M / 2 stays clear of the ground
BASE_HEIGHT_M = 2.5
MAX_DIFFICULTY_M = 2.0
TRACK_KINDS = ("loop", "sharp", "pole", "dense")
#: the pole start: distance before gate 0's plane, and lateral offset onto the side bar's centre line
POLE_START_M = (1.0, (GATE_OUTER_M + GATE_OPENING_M) / 4)
DENSE_SPACING_M = (1.5, 3.0)


def _rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


class Track(NamedTuple):
    """Gate poses of a racing track, in racing order (gate ``i`` has id ``i``), and where the drone starts."""

    #: (n, 3) gate centres in the world frame, m
    positions_m: np.ndarray
    #: (n,) gate yaws, rad: the gate's +x (opening normal) is (cos yaw, sin yaw, 0)
    yaws_rad: np.ndarray
    #: (3,) start position, or None: ``start_distance_m`` before gate 0 on its normal
    start_m: np.ndarray | None = None
    kind: str = "loop"

    @property
    def quats_xyzw(self) -> np.ndarray:
        """(n, 4) gate orientations."""
        return quaternion_xyzw_from_yaw(self.yaws_rad)

    @property
    def ids(self) -> np.ndarray:
        """(n,) gate ids 0..n-1."""
        return np.arange(len(self.positions_m))

    @property
    def length_m(self) -> float:
        """Length of the closed polygon through the gate centres."""
        return float(np.linalg.norm(np.roll(self.positions_m, -1, axis=0) - self.positions_m, axis=1).sum())


def _check_difficulty(difficulty_m: float) -> float:
    difficulty_m = float(difficulty_m)
    if not (0.0 <= difficulty_m <= MAX_DIFFICULTY_M):
        raise InputError(
            f"difficulty must be between 0 and {MAX_DIFFICULTY_M} m, not {difficulty_m}", parameter="difficulty_m"
        )
    return difficulty_m


def _facing(positions: np.ndarray) -> np.ndarray:
    """Yaws of gates facing along a closed track: from the previous gate towards the next."""
    ahead = np.roll(positions, -1, axis=0) - np.roll(positions, 1, axis=0)
    return np.arctan2(ahead[:, 1], ahead[:, 0])


def _offset(positions: np.ndarray, lateral_dirs: np.ndarray, difficulty_m: float, rng) -> np.ndarray:
    """Move each gate by uniform lateral and vertical offsets in [-d/2, d/2] (any two then differ by <= d)."""
    n = len(positions)
    lateral, vertical = rng.uniform(-0.5 * difficulty_m, 0.5 * difficulty_m, size=(2, n))
    out = positions + lateral[:, None] * lateral_dirs
    out[:, 2] += vertical
    return out


def make_track(difficulty_m: float, rng: np.random.Generator | int | None = None) -> Track:
    """The ``loop``: 8 gates whose consecutive centres are offset by up to ``difficulty_m``.

    Parameters
    ----------
    difficulty_m : float
        Maximum lateral and vertical offset between the centres of two consecutive gates,
        relative to the nominal loop, in ``[0, MAX_DIFFICULTY_M]``.
    rng : numpy Generator or int seed

    Returns
    -------
    Track
        ``positions_m`` (8, 3) and ``yaws_rad`` (8,).
    """
    difficulty_m = _check_difficulty(difficulty_m)
    rng = _rng(rng)
    angles = 2 * np.pi * np.arange(N_GATES) / N_GATES
    radial = np.stack([np.cos(angles), np.sin(angles), np.zeros(N_GATES)], axis=1)
    # offsets in [-d/2, d/2]: any two gates, consecutive ones included, differ by <= d
    lateral, vertical = rng.uniform(-0.5 * difficulty_m, 0.5 * difficulty_m, size=(2, N_GATES))
    positions = (NOMINAL_RADIUS_M + lateral)[:, None] * radial
    positions[:, 2] = BASE_HEIGHT_M + vertical
    return Track(positions, _facing(positions))


#: the hairpin's gate centres (x, y), before offsets: two legs along x, a gate at each end of each turn
_SHARP_XY = np.array([[0.0, 0.0], [4.5, 0.0], [9.0, 0.0], [11.0, 2.0], [9.0, 4.0], [4.5, 4.0], [0.0, 4.0], [-2.0, 2.0]])


def sharp_track(difficulty_m: float, rng: np.random.Generator | int | None = None) -> Track:
    """The ``sharp`` hairpin: 90-degree turns between gates 2.8 m apart, the next two gates in view."""
    difficulty_m = _check_difficulty(difficulty_m)
    rng = _rng(rng)
    positions = np.column_stack([_SHARP_XY, np.full(len(_SHARP_XY), BASE_HEIGHT_M)])
    yaws = _facing(positions)
    lateral = np.column_stack([-np.sin(yaws), np.cos(yaws), np.zeros(len(yaws))])
    positions = _offset(positions, lateral, difficulty_m, rng)
    yaws = _facing(positions)
    return Track(positions, yaws, _start_before_gate_0(positions, yaws), kind="sharp")


def _start_before_gate_0(positions: np.ndarray, yaws: np.ndarray, distance_m: float = 3.0) -> np.ndarray:
    """A start on gate 0's normal, ``distance_m`` before it but at most half-way back to the last gate.

    On a tight track 3 m back can be inside the last gate's frame, which no method sees.
    """
    back = min(distance_m, 0.5 * float(np.linalg.norm(positions[0] - positions[-1])))
    return positions[0] - back * np.array([math.cos(yaws[0]), math.sin(yaws[0]), 0.0])


def pole_track(difficulty_m: float, rng: np.random.Generator | int | None = None) -> Track:
    """The ``pole`` start: the loop, the drone :data:`POLE_START_M` before gate 0, in line with its side bar."""
    loop = make_track(difficulty_m, rng)
    yaw0 = float(loop.yaws_rad[0])
    normal = np.array([math.cos(yaw0), math.sin(yaw0), 0.0])
    left = np.array([-math.sin(yaw0), math.cos(yaw0), 0.0])
    back, side = POLE_START_M
    start = loop.positions_m[0] - back * normal + side * left
    return Track(loop.positions_m, loop.yaws_rad, start, kind="pole")


def _circle_radius_for_chords(chords_m: np.ndarray) -> float:
    """Radius of the circle on which the closed polygon of these chords is inscribed: ``sum 2 asin(c / 2R) = 2 pi``."""
    from scipy.optimize import brentq

    def excess(r):
        return float(np.sum(2 * np.arcsin(np.minimum(1.0, chords_m / (2 * r))))) - 2 * math.pi

    lo = float(chords_m.max()) / 2  # the angle sum is largest here; it falls to 0 as R grows
    return brentq(excess, lo, float(chords_m.sum()), xtol=1e-12)


def dense_track(difficulty_m: float, rng: np.random.Generator | int | None = None) -> Track:
    """The ``dense`` loop: 8 gates on a circle, consecutive centres 1.5 to 3 m apart before the offsets."""
    difficulty_m = _check_difficulty(difficulty_m)
    rng = _rng(rng)
    lo, hi = DENSE_SPACING_M
    while True:  # a chord longer than the others' sum cannot close a convex polygon: draw again (rare)
        chords = rng.uniform(lo, hi, size=N_GATES)
        if chords.max() < chords.sum() - chords.max():
            break
    r = _circle_radius_for_chords(chords)
    angles = np.concatenate([[0.0], np.cumsum(2 * np.arcsin(chords / (2 * r)))[:-1]])
    radial = np.stack([np.cos(angles), np.sin(angles), np.zeros(N_GATES)], axis=1)
    positions = r * radial
    positions[:, 2] = BASE_HEIGHT_M
    positions = _offset(positions, radial, difficulty_m, rng)
    yaws = _facing(positions)
    return Track(positions, yaws, _start_before_gate_0(positions, yaws), kind="dense")


_MAKERS = {"loop": make_track, "sharp": sharp_track, "pole": pole_track, "dense": dense_track}


def track_for(kind: str, difficulty_m: float, rng: np.random.Generator | int | None = None) -> Track:
    """The track of kind ``kind`` (one of :data:`TRACK_KINDS`) at a difficulty."""
    if kind not in _MAKERS:
        raise InputError(f"track must be one of {', '.join(TRACK_KINDS)}, not {kind!r}", parameter="track")
    return _MAKERS[kind](difficulty_m, rng)
