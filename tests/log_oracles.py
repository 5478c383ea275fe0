"""Independent references for the log tests: what the writers' payloads must parse to.

Each builds, one message at a time and with plain Python, the value (``json.loads`` of the
payload) that ``sbc_cli.logs.LogWriter``'s batch writers must produce, so that the tests
compare values, not bytes (floats are written with orjson's formatting, not ``repr``'s).
"""

from __future__ import annotations

import math

import numpy as np

NS = 1_000_000_000
RED = {"r": 0.9, "g": 0.1, "b": 0.1, "a": 1.0}
GREEN = {"r": 0.1, "g": 0.8, "b": 0.2, "a": 1.0}


def _stamp(t) -> dict:
    t = int(t)
    return {"sec": t // NS, "nsec": t % NS}


def _num(v):
    v = float(v)
    return v if math.isfinite(v) else None


def diagnostics_payload(t, *, d_m, h, margin, modified, feasible, status, gate_id=-1) -> dict:
    """An ``sbc.FilterDiagnostics`` message (a non-finite d_m, h or margin is unknown: absent)."""
    out = {"timestamp": _stamp(t), "gate_id": int(gate_id)}
    for key, value in (("d_m", d_m), ("h", h), ("margin", margin)):
        if _num(value) is not None:
            out[key] = _num(value)
    return {**out, "modified": bool(modified), "feasible": bool(feasible), "status": str(status)}


def arrow_scalar(x: float, y: float, z: float, arrow_time_s: float) -> tuple:
    """(length, shaft, head, qx, qy, qz, qw) of an arrow along (x, y, z): ``arrow_time_s`` ×
    |v| long in all (shaft + head, as Foxglove draws an ArrowPrimitive), a 0.15 m head (a
    shorter arrow is all head), the quaternion half-way between +x and v."""
    n = math.sqrt(x * x + y * y + z * z)
    length = n * arrow_time_s
    shaft = max(length - 0.15, 0.0)
    head = min(length, 0.15)
    if n < 1e-12:
        return length, shaft, head, 0.0, 0.0, 0.0, 1.0
    dx, dy, dz = x / n, y / n, z / n
    qw = 1.0 + dx
    if qw < 1e-9:
        return length, shaft, head, 0.0, 0.0, 1.0, 0.0
    qn = math.sqrt(dz * dz + dy * dy + qw * qw)
    return length, shaft, head, 0.0, -dz / qn, dy / qn, qw / qn


def arrows_payload(t, origin, nominal, safe, *, frame_id="world", arrow_time_s=0.25) -> dict:
    """The ``foxglove.SceneUpdate`` of the nominal (red) and safe (green) arrows."""
    xyz = dict(zip("xyz", (float(c) for c in np.asarray(origin, dtype=float).reshape(3)), strict=True))
    entities = []
    for name, v, color in (("nominal", nominal, RED), ("safe", safe, GREEN)):
        length, shaft, head, *q = arrow_scalar(*(float(c) for c in np.asarray(v, dtype=float).reshape(3)), arrow_time_s)
        entities.append(
            {
                "timestamp": _stamp(t),
                "frame_id": frame_id,
                "id": f"cmd/{name}",
                "lifetime": {"sec": 0, "nsec": 0},
                "frame_locked": False,
                "metadata": [{"key": "speed_mps", "value": f"{length / arrow_time_s:.3f}"}],
                "arrows": [
                    {
                        "pose": {"position": xyz, "orientation": dict(zip("xyzw", q, strict=True))},
                        "shaft_length": shaft,
                        "shaft_diameter": 0.04,
                        "head_length": head,
                        "head_diameter": 0.1,
                        "color": color,
                    }
                ],
                "cubes": [],
                "spheres": [],
                "cylinders": [],
                "lines": [],
                "triangles": [],
                "texts": [],
                "models": [],
            }
        )
    return {"deletions": [], "entities": entities}


def command_payload(t, velocity, frame) -> dict:
    """An ``sbc.VelocityCommand`` message."""
    x, y, z = (float(c) for c in np.asarray(velocity, dtype=float).reshape(3))
    return {"timestamp": _stamp(t), "frame_id": frame, "linear": {"x": x, "y": y, "z": z}}
