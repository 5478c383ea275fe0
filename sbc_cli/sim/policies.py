"""The nominal policies the safety filter wraps (stand-ins for the paper's learned policies).

Both see only the perceived next gate, relative to the drone's heading frame (x forward,
y left, z up), and return a velocity command in that frame:

* ``pursuit`` (:func:`pursuit_policy`): fly at ``speed_mps`` towards the point ``lead_m`` past
  the perceived gate centre along its normal, so the crossing is straight and central.
* ``corner`` (:func:`corner_policy`): a minimum-time-ish racing line: faster (``speed_mps``
  times :data:`CORNER_SPEED_FACTOR`, 4.8 m/s by default: just inside the filter's speed bound
  ``alpha`` of 5 m/s, so that the filter's changes are the barrier's, not the speed clamp's),
  aimed at the point of the opening nearest to the drone, only :data:`CORNER_MARGIN_M` inside
  the opening's edge (so it cuts across the gate's corner on the side it comes from), with a
  short lead (:data:`CORNER_LEAD_M`) past the plane. The shortest line through the opening at
  constant speed, with a margin smaller than the body plus the perception error: left alone it
  clips frames, so the filter has work at every difficulty.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..frames import rotate_z
from ..gate import GATE_OPENING_M

__all__ = [
    "POLICIES",
    "CORNER_MARGIN_M",
    "CORNER_LEAD_M",
    "CORNER_SPEED_FACTOR",
    "pursuit_policy",
    "corner_policy",
    "policy_command",
]

POLICIES = ("pursuit", "corner")
CORNER_MARGIN_M = 0.35
CORNER_LEAD_M = 0.5
CORNER_SPEED_FACTOR = 1.2


def pursuit_policy(gate_position_m, gate_yaw_rad, speed_mps: float, lead_m: float) -> np.ndarray:
    """The pursuit policy: a velocity (..., 3) towards the perceived next gate.

    Aims at the point ``lead_m`` past the perceived centre along the gate's normal and
    flies there at ``speed_mps``. Inputs and output are in the drone frame; broadcasting.
    """
    p = np.asarray(gate_position_m, dtype=float)
    yaw = np.asarray(gate_yaw_rad, dtype=float)
    aim = p + lead_m * np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=-1)
    norm = np.linalg.norm(aim, axis=-1, keepdims=True)
    return speed_mps * aim / np.maximum(norm, 1e-9)


def corner_policy(
    gate_position_m, gate_yaw_rad, speed_mps: float, margin_m: float = CORNER_MARGIN_M, lead_m: float = CORNER_LEAD_M
) -> np.ndarray:
    """The corner-cutting policy: a velocity (..., 3) of size ``speed_mps`` through the opening's nearest point.

    In the perceived gate's frame the drone sits at ``d = -Rz(-yaw) p``; the aim is
    ``(lead, clip(d_y, -a, a), clip(d_z, -a, a))`` with ``a = opening / 2 - margin``, back in the
    drone frame. Drone frame in and out; broadcasting.
    """
    p = np.asarray(gate_position_m, dtype=float)
    yaw = np.asarray(gate_yaw_rad, dtype=float)
    half = GATE_OPENING_M / 2 - margin_m
    drone_in_gate = rotate_z(-p, -yaw)
    aim_gate = np.stack(
        [
            np.full_like(drone_in_gate[..., 0], lead_m),
            np.clip(drone_in_gate[..., 1], -half, half),
            np.clip(drone_in_gate[..., 2], -half, half),
        ],
        axis=-1,
    )
    aim = p + rotate_z(aim_gate, yaw)
    norm = np.linalg.norm(aim, axis=-1, keepdims=True)
    return speed_mps * aim / np.maximum(norm, 1e-9)


def policy_command(policy: str, gate_position_m, gate_yaw_rad, speed_mps: float, lead_m: float) -> np.ndarray:
    """The command (3,) of the policy named ``policy`` (drone frame)."""
    if policy == "pursuit":
        return pursuit_policy(gate_position_m, gate_yaw_rad, speed_mps, lead_m)
    if policy == "corner":
        return corner_policy(gate_position_m, gate_yaw_rad, CORNER_SPEED_FACTOR * speed_mps)
    raise InputError(f"policy must be one of {', '.join(POLICIES)}, not {policy!r}", parameter="policy")
