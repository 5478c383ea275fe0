"""The pieces of the messages :class:`~sbc_cli.logs.writer.LogWriter` writes: stamps, vectors, quaternions,
Odometry, and the checked columns of a batch (pure functions, no I/O)."""

from __future__ import annotations

from collections.abc import Iterator, Mapping

import numpy as np

from ..errors import InputError, LogError

__all__ = ["column", "gate_base", "leaf_numbers", "odometry", "quat", "ros_stamp", "rows", "stamp", "stamps", "vec"]

_NS = 1_000_000_000


def gate_base(gate) -> str:
    """The topic gate estimates are written on: the first of ``LogTopics.gate`` that is no glob."""
    for topic in (gate,) if isinstance(gate, str) else tuple(gate or ()):
        if "*" not in topic and "?" not in topic:
            return topic
    raise InputError(f"gate topics {gate!r} name no topic to write (only globs)", parameter="topics")


def stamp(time_ns: int) -> dict:
    """``{"sec", "nsec"}`` of ``time_ns`` >= 0 (sbc's JSON stamp)."""
    time_ns = int(time_ns)
    if time_ns < 0:
        raise LogError(f"negative timestamp {time_ns} ns")
    return {"sec": time_ns // _NS, "nsec": time_ns % _NS}


def ros_stamp(time_ns: int) -> dict:
    """``{"sec", "nanosec"}`` of ``time_ns`` >= 0 (builtin_interfaces/Time)."""
    whole = stamp(time_ns)
    return {"sec": whole["sec"], "nanosec": whole["nsec"]}


def vec(v) -> dict:
    """``{"x", "y", "z"}`` of a 3-vector."""
    x, y, z = (float(c) for c in np.asarray(v, dtype=float).reshape(3))
    return {"x": x, "y": y, "z": z}


def quat(q) -> dict:
    """``{"x", "y", "z", "w"}`` of a quaternion (x, y, z, w)."""
    x, y, z, w = (float(c) for c in np.asarray(q, dtype=float).reshape(4))
    return {"x": x, "y": y, "z": z, "w": w}


def odometry(time_ns: int, frame: str, child: str, pose: dict, velocity) -> dict:
    """A nav_msgs/Odometry: ``pose`` in ``frame``, ``velocity`` (3,) m/s in ``child`` (its twist frame)."""
    return {
        "header": {"stamp": ros_stamp(time_ns), "frame_id": frame},
        "child_frame_id": child,
        "pose": {"pose": pose, "covariance": [0.0] * 36},
        "twist": {"twist": {"linear": vec(velocity), "angular": vec((0, 0, 0))}, "covariance": [0.0] * 36},
    }


def leaf_numbers(obj) -> Iterator[float]:
    """Every float in a nested message dict (the writer refuses non-finite ones)."""
    if isinstance(obj, Mapping):
        for v in obj.values():
            yield from leaf_numbers(v)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from leaf_numbers(v)
    elif isinstance(obj, (float, np.floating)):
        yield float(obj)


def stamps(times_ns) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times, seconds, nanoseconds) (k,) int64 of ``times_ns`` (k,) integer nanoseconds."""
    t = np.asarray(times_ns).reshape(-1)
    if not (t.dtype.kind == "i" and t.dtype.itemsize <= 8):
        times = [int(v) for v in t.tolist()]
        for v in times:
            if v < 0:
                raise LogError(f"negative timestamp {v} ns")
            if v >= 1 << 63:
                raise LogError(f"timestamp {v} ns is out of range")
        t = np.asarray(times, dtype=np.int64)
    t = t.astype(np.int64, copy=False)
    if len(t) and t.min() < 0:
        raise LogError(f"negative timestamp {int(t[t < 0][0])} ns")
    return t, t // _NS, t % _NS


def rows(values, k: int, width: int, what: str) -> np.ndarray:
    """``values`` as a (k, width) float array, or an InputError naming ``what``."""
    a = np.asarray(values, dtype=float)
    if a.shape != (k, width):
        a = a.reshape(-1, width) if a.size == k * width else None
        if a is None:
            raise InputError(f"{what} must have shape ({k}, {width})")
    return a


def column(values, k: int, what: str, dtype=float) -> list:
    """``values`` (a scalar, or k of them) as a list of k, or an InputError naming ``what``."""
    a = np.asarray(values, dtype=dtype)
    if a.ndim == 0:
        return [a.item()] * k
    a = a.reshape(-1)
    if len(a) != k:
        raise InputError(f"{what} has {len(a)} values for {k} messages")
    return a.tolist()
