"""A flight log resampled at its command times: the poses and gate estimates each command is filtered with.

Rule: each command at time ``t`` is filtered against the latest drone pose and the latest
estimate of each gate logged at or before ``t`` (the log's ``log_time``). A pose or
estimate older than ``max_age_s`` (default 0.25 s) is stale: a command without a fresh
pose is skipped and counted; a gate without a fresh estimate gives no row at that step.
Gate estimates relative to the drone are placed in the world with the drone pose of the
same step. Commands in the body frame are rotated to the world with the drone's orientation.

Fixed gates (``FlightLog.fixed_gate_*``: a track file, a static TF frame) hold for the whole
log: such a gate is in view at every step, with its one world pose (a single pose, never
copied per step). A gate id that is both fixed and estimated is filtered with its estimate
where the estimate is fresh and with its fixed pose otherwise: the log's live estimate is the
better knowledge while it lasts, and the track still says where the gate is when it is stale,
so the gate never drops out of the filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, LogError, UncheckedError
from ..frames import WXYZ_COLUMNS_OF_XYZW, GatePose, concatenate_quaternions, rotation_from_quaternion

__all__ = ["Aligned", "align", "active_poses", "check_max_age_s", "rotate_rows"]

_BLOCK = 1 << 16  # rows transformed at once: the temporaries stay small


@dataclass
class Aligned:
    """The log resampled at the command times (k steps, G gates)."""

    time_ns: np.ndarray  # (k,)
    position_m: np.ndarray  # (k, 3) world
    quat_wxyz: np.ndarray  # (k, 4) body -> world
    u_nominal_world: np.ndarray  # (k, 3)
    gate_ids: np.ndarray  # (G,)
    gate_active: np.ndarray  # (k, G) bool
    stale_steps: int
    cmd_index: np.ndarray  # (k,) index into the log's commands
    # per gate, its world pose at the steps where it is active, in step order:
    # positions (n_j, 3) and quaternions (n_j, 4), or one pose (3,), (4,) for a fixed gate
    # (active at every step); the dense views below are built on demand
    gate_world: list = field(default_factory=list)
    gate_map: tuple = ()  # (G,) str, the name of each gate's map ("" the default map)
    gate_fixed: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # (G,) a fixed pose is known

    @property
    def gate_position_m(self) -> np.ndarray:
        """(k, G, 3) world gate positions (zero where the gate is not active)."""
        return self._dense(0, 3)

    @property
    def gate_quat_wxyz(self) -> np.ndarray:
        """(k, G, 4) world gate orientations (zero where the gate is not active)."""
        return self._dense(1, 4)

    def _dense(self, which: int, width: int) -> np.ndarray:
        k, G = self.gate_active.shape
        out = np.zeros((k, G, width))
        for j, pose in enumerate(self.gate_world):
            out[self.gate_active[:, j], j] = pose[which]
        return out


def check_max_age_s(max_age_s: float) -> float:
    """``max_age_s`` as a float, or InputError unless it is finite and > 0."""
    max_age_s = float(max_age_s)
    if not (math.isfinite(max_age_s) and max_age_s > 0):
        raise InputError(f"max_age_s must be > 0, got {max_age_s}", parameter="max_age_s")
    return max_age_s


def align(flight, max_age_s: float = 0.25) -> Aligned:
    """Resample poses and gate estimates of a FlightLog at its command times (rule in the module docstring)."""
    max_age_s = check_max_age_s(max_age_s)
    age = int(round(max_age_s * 1e9))
    tc = flight.cmd_time_ns
    if len(tc) == 0:
        raise LogError("log has no commands", flight.path)
    if len(flight.pose_time_ns) == 0:
        raise LogError("log has no drone poses", flight.path)
    pi, fresh = _latest(flight.pose_time_ns, tc, age)
    keep = np.flatnonzero(fresh)
    if len(keep) == 0:
        raise UncheckedError(
            f"no command has a drone pose within {max_age_s:g} s before it: 0 of {len(tc)} commands "
            "were checked against a gate",
            flight.path,
        )
    del fresh
    t = _rows_at(tc, keep)
    pose = _rows_at(pi, keep)
    x = _rows_at(flight.pose_position_m, pose)
    q = flight.pose_quat_xyzw[pose[:, None], WXYZ_COLUMNS_OF_XYZW]
    u = _rows_at(flight.cmd_velocity_mps, keep)
    if flight.cmd_frame == "body":
        u = rotate_rows(q, u)
    fixed_ids, fixed_pos, fixed_quat = _fixed_gates(flight)
    ids = np.union1d(np.asarray(flight.gate_id, np.int64), fixed_ids)
    k, G = len(t), len(ids)
    world = []
    active = np.zeros((k, G), bool)
    for j, gid in enumerate(ids):  # loop over gates, never over steps
        f = np.flatnonzero(fixed_ids == gid)
        sel = np.flatnonzero(flight.gate_id == gid)
        if len(f) and not len(sel):  # fixed only: in view at every step, one pose
            active[:, j] = True
            world.append((fixed_pos[f[0]], fixed_quat[f[0]]))
            continue
        times = flight.gate_time_ns[sel]
        est = []  # the estimate at each step where the gate is in view (usually few gates are)
        for s in range(0, k, _BLOCK):  # blocks of steps: the temporaries stay small
            b = slice(s, s + _BLOCK)
            gi, active[b, j] = _latest(times, t[b], age)
            est.append(sel[gi[active[b, j]]])
        est = np.concatenate(est)
        pos = flight.gate_position_m[est]
        quat = flight.gate_quat_xyzw[est[:, None], WXYZ_COLUMNS_OF_XYZW]
        if flight.gate_frame == "drone":
            live = np.flatnonzero(active[:, j])
            pos = _in_blocks(lambda i, p: x[i] + rotate_rows(q[i], p), live, pos, width=3)
            quat = _in_blocks(lambda i, r: concatenate_quaternions(q[i], r), live, quat, width=4)
        if len(f):  # fixed and estimated: the estimate where fresh, the fixed pose elsewhere
            fresh = active[:, j]
            pos_all, quat_all = np.empty((k, 3)), np.empty((k, 4))
            pos_all[fresh], quat_all[fresh] = pos, quat
            pos_all[~fresh], quat_all[~fresh] = fixed_pos[f[0]], fixed_quat[f[0]]
            pos, quat = pos_all, quat_all
            active[:, j] = True
        world.append((pos, quat))
    gate_map = tuple(str(flight.gate_map.get(int(gid), "")) for gid in ids)
    fixed = np.isin(ids, fixed_ids)
    return Aligned(t, x, q, u, ids, active, int(len(tc) - len(keep)), keep, world, gate_map, fixed)


def _fixed_gates(flight) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The log's fixed gates: ids (f,), world positions (f, 3), unit quaternions wxyz (f, 4), read-only.

    LogError on a repeated id, and on a non-finite or zero-length pose (naming the gate).
    """
    ids = np.asarray(getattr(flight, "fixed_gate_id", np.zeros(0)), dtype=np.int64).reshape(-1)
    if not len(ids):
        return ids, np.zeros((0, 3)), np.zeros((0, 4))
    pos = np.asarray(flight.fixed_gate_position_m, dtype=float).reshape(len(ids), 3)
    quat = np.asarray(flight.fixed_gate_quat_xyzw, dtype=float).reshape(len(ids), 4)[:, WXYZ_COLUMNS_OF_XYZW]
    if len(np.unique(ids)) != len(ids):
        raise LogError("fixed gates repeat a gate id", flight.path)
    norm = np.linalg.norm(quat, axis=1)
    bad = ~(np.isfinite(pos).all(axis=1) & np.isfinite(quat).all(axis=1) & (norm > 1e-12))
    if bad.any():
        raise LogError(f"fixed gate {int(ids[bad][0])} has a non-finite position or zero quaternion", flight.path)
    quat = quat / norm[:, None]
    for a in (pos, quat):
        a.flags.writeable = False
    return ids, pos, quat


def active_poses(al: Aligned) -> list[GatePose]:
    """Per gate, its poses at the steps where it is active (the filter's sparse form)."""
    return [GatePose(pos, quat) for pos, quat in al.gate_world]


def rotate_rows(q_wxyz: np.ndarray, v: np.ndarray, inverse: bool = False) -> np.ndarray:
    """R(q) v per row (R(q)^T v if ``inverse``): quaternions (n, 4) wxyz, vectors (n, 3) -> (n, 3)."""
    spec = "kji,kj->ki" if inverse else "kij,kj->ki"
    return _in_blocks(lambda q, w: np.einsum(spec, rotation_from_quaternion(q), w), q_wxyz, v, width=3)


def _latest(times: np.ndarray, query: np.ndarray, max_age_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Index of the latest ``times`` entry at or before each query, and whether it is fresh."""
    idx = np.searchsorted(times, query, side="right")
    idx -= 1
    fresh = idx >= 0
    np.maximum(idx, 0, out=idx)
    if not len(times):
        return idx, np.zeros(len(query), bool)
    age = times[idx]  # in place from here: one temporary of the queries' size
    np.subtract(query, age, out=age)
    fresh &= age <= max_age_ns
    return idx, fresh


def _rows_at(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``values[index]``, or a read-only view of ``values`` when ``index`` takes every row in
    order (poses logged with each command): no copy of the whole log."""
    if len(index) == len(values) and (not len(index) or (index[0] == 0 and (np.diff(index) == 1).all())):
        view = values.view()
        view.flags.writeable = False
        return view
    return values[index]


def _in_blocks(fn, a: np.ndarray, b: np.ndarray, width: int) -> np.ndarray:
    """``fn(a, b)`` of row-wise arrays (n, ...), computed in blocks of rows into one (n, width) result."""
    out = np.empty((len(a), width))
    for s in range(0, len(a), _BLOCK):
        rows = slice(s, s + _BLOCK)
        out[rows] = fn(a[rows], b[rows])
    return out
