"""Ground truth: the drone's body against the gate meshes at their true poses (python-fcl), independent of any map.

``sbc replay`` reports the collisions and true clearance of a logged flight with it, and
``sbc experiment`` ends a trial on the first contact it finds.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import InputError
from ..frames import GatePose, gate_from_world_points, quaternion_wxyz_from_xyzw

__all__ = [
    "BodyShape",
    "parse_body",
    "gate_collision_objects",
    "body_collision_object",
    "in_contact",
    "truth_clearance",
]

# fcl's mesh-to-shape distance is unreliable on long thin triangles: longer edges are split
_MAX_EDGE_M = 0.25


@dataclass(frozen=True)
class BodyShape:
    """The drone's collision body for the ground-truth check: ``box`` (full sizes, m) or ``sphere`` (radius)."""

    kind: str = "sphere"
    size_m: tuple[float, ...] = (0.25,)


def parse_body(text: str) -> BodyShape:
    """``box:0.5,0.5,0.2`` or ``sphere:0.25`` -> BodyShape."""
    kind, _, rest = text.partition(":")
    try:
        values = tuple(float(v) for v in rest.split(",") if v)
    except ValueError:
        raise InputError(f"body {text!r}: sizes must be numbers", parameter="body") from None
    if kind == "box" and len(values) == 3 and all(v > 0 and math.isfinite(v) for v in values):
        return BodyShape("box", values)
    if kind == "sphere" and len(values) == 1 and values[0] > 0 and math.isfinite(values[0]):
        return BodyShape("sphere", values)
    raise InputError(f"body {text!r}: expected box:SX,SY,SZ or sphere:R with positive sizes (m)", parameter="body")


def gate_collision_objects(positions_m, quats_wxyz, gate_mesh=None) -> list:
    """fcl collision objects of the gate mesh (default: the standard square gate) at poses (G, 3), (G, 4) wxyz."""
    import fcl
    import trimesh

    from ..gate import square_gate

    obstacle = gate_mesh if gate_mesh is not None else square_gate()
    v, f = trimesh.remesh.subdivide_to_size(obstacle.vertices, obstacle.faces, max_edge=_MAX_EDGE_M)
    objects = []
    for pos, q in zip(np.asarray(positions_m, dtype=float), np.asarray(quats_wxyz, dtype=float)):
        bvh = fcl.BVHModel()
        bvh.beginModel(len(v), len(f))
        bvh.addSubModel(v, f)
        bvh.endModel()
        objects.append(fcl.CollisionObject(bvh, fcl.Transform(q, pos)))
    return objects


def body_collision_object(body: BodyShape):
    """The fcl collision object of the drone's body, at the origin (move it with ``setTransform``)."""
    import fcl

    shape = fcl.Box(*body.size_m) if body.kind == "box" else fcl.Sphere(body.size_m[0])
    return fcl.CollisionObject(shape, fcl.Transform())


def in_contact(a, b) -> bool:
    """Whether two fcl collision objects touch or overlap."""
    import fcl

    return fcl.collide(a, b, fcl.CollisionRequest(), fcl.CollisionResult()) > 0


def truth_clearance(flight, body: BodyShape, gate_mesh=None) -> dict:
    """Collisions and true clearance of the drone body against the true gates, at every logged pose.

    ``flight`` is a FlightLog; ``{}`` when it has no true gate poses. The gate mesh
    (default: the standard square gate) is placed at each true gate pose.
    """
    import fcl

    from ..gate import square_gate

    if not flight.has_truth:
        return {}
    obstacle = gate_mesh if gate_mesh is not None else square_gate()
    gate_ids = [int(g) for g in flight.truth_gate_id]
    truth_wxyz = quaternion_wxyz_from_xyzw(flight.truth_quat_xyzw)
    gates = gate_collision_objects(flight.truth_position_m, truth_wxyz, obstacle)
    drone = body_collision_object(body)
    n = len(flight.pose_time_ns)
    clearance = np.full((n, len(gates)), np.inf)
    for i in range(n):  # fcl has no batched query
        drone.setTransform(
            fcl.Transform(quaternion_wxyz_from_xyzw(flight.pose_quat_xyzw[i]), flight.pose_position_m[i])
        )
        for j, obj in enumerate(gates):
            # fcl.distance is not meaningful for overlapping objects: collide() decides contact
            if in_contact(drone, obj):
                clearance[i, j] = 0.0
            else:
                clearance[i, j] = fcl.distance(drone, obj, fcl.DistanceRequest(), fcl.DistanceResult())
    # fcl treats the gate mesh as a surface: a body wholly inside a bar touches no
    # triangle, so the body's centre is also tested against the solid (exact sign); the
    # standard gate by its closed form (no distance kernel to compile on a first replay)
    from ..gate import gate_distance_m
    from ..geometry.distance import signed_distance

    for j, (pos, q) in enumerate(zip(flight.truth_position_m, truth_wxyz)):
        local = gate_from_world_points(flight.pose_position_m, GatePose(pos, q))
        if gate_mesh is None:
            inside = gate_distance_m(local) == 0.0  # the closed solid: on its surface is contact too
        else:
            inside = signed_distance(local, obstacle, gradient=False) < 0
        clearance[inside, j] = 0.0
    hit = clearance <= 0
    i_min = int(np.argmin(clearance.min(axis=1)))
    return {
        "collisions": int(hit.any(axis=1).sum()),
        "collision_times_s": ((flight.pose_time_ns[hit.any(axis=1)] - flight.start_time_ns) / 1e9)
        .round(3)
        .tolist()[:50],
        "min_clearance_m": float(max(clearance.min(), 0.0)),
        "min_clearance_time_s": float((flight.pose_time_ns[i_min] - flight.start_time_ns) / 1e9),
        "per_gate": {
            str(gid): {"min_clearance_m": float(max(clearance[:, j].min(), 0.0)), "collisions": int(hit[:, j].sum())}
            for j, gid in enumerate(gate_ids)
        },
        "body": asdict(body),
    }
