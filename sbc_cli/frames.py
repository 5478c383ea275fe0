"""Rotations, quaternions, gate poses and the transforms between the world frame and a gate's frame.

Every rotation and quaternion helper of the package lives here. Quaternions are Hamilton,
``wxyz`` (scalar first) in the library; logs store ``xyzw`` (ROS, Foxglove), converted at the
edges with :func:`quaternion_wxyz_from_xyzw` / :func:`quaternion_xyzw_from_wxyz`.

A pose maps gate coordinates to world coordinates: ``x_world = R(q) x_gate + t``, with
``t = position_m`` and ``q = quaternion_wxyz`` (Hamilton convention, scalar first). Every
function is batched over leading axes: a pose may hold one position (3,) and quaternion
(4,), or arrays (..., 3) and (..., 4) (one gate estimate per logged step), and the batch
axes of poses and points broadcast against each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError

__all__ = [
    "GatePose",
    "rotation_from_quaternion",
    "usable_quaternions",
    "WXYZ_COLUMNS_OF_XYZW",
    "quaternion_wxyz_from_xyzw",
    "quaternion_xyzw_from_wxyz",
    "quaternion_wxyz_from_yaw",
    "quaternion_xyzw_from_yaw",
    "concatenate_quaternions",
    "matrix_from_rpy",
    "matrix_from_axis_angle",
    "rotate_z",
    "gate_from_world_points",
    "world_from_gate_points",
    "gate_from_world_vectors",
    "world_from_gate_vectors",
]

# a quaternion shorter than this cannot be normalised meaningfully
_MIN_QUAT_NORM = 1e-12


def _as_vectors(x, name: str, size: int) -> np.ndarray:
    """Float array (..., size) with finite entries, or InputError."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 0 or a.shape[-1] != size:
        raise InputError(f"{name} must have shape (..., {size}), got {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{name} contains NaN or infinite values")
    return a


def _normalised_quaternion(q) -> np.ndarray:
    """q / |q| for q (..., 4); InputError if any |q| < 1e-12 or any entry is NaN/inf."""
    q = _as_vectors(q, "quaternion_wxyz", 4)
    nrm = np.sqrt(np.einsum("...k,...k->...", q, q))
    if (nrm < _MIN_QUAT_NORM).any():
        raise InputError("quaternion_wxyz has zero length; it does not describe a rotation")
    return q / nrm[..., None]


def usable_quaternions(quaternions) -> np.ndarray:
    """(...,) bool: finite and |q| >= 1e-12 (a rotation can be made of it), for q (..., 4) in either order."""
    q = np.asarray(quaternions, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):
        nrm = np.sqrt(np.einsum("...k,...k->...", q, q))
    return np.isfinite(q).all(axis=-1) & np.isfinite(nrm) & (nrm >= _MIN_QUAT_NORM)


def rotation_from_quaternion(quaternion_wxyz) -> np.ndarray:
    """R(q) (..., 3, 3) for q = (w, x, y, z) (..., 4), normalised first; rotates gate -> world.

    Raises
    ------
    InputError
        If a quaternion is zero (|q| < 1e-12), NaN or infinite.
    """
    return _rotation_of_unit(_normalised_quaternion(quaternion_wxyz))


def _rotation_of_unit(q: np.ndarray) -> np.ndarray:
    """R(q) (..., 3, 3) of unit quaternions q (..., 4), (w, x, y, z)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


#: columns of an xyzw quaternion in wxyz order (``q[..., WXYZ_COLUMNS_OF_XYZW]``, also in fancy indexing)
WXYZ_COLUMNS_OF_XYZW = np.array([3, 0, 1, 2])
_XYZW_OF_WXYZ = np.array([1, 2, 3, 0])


def quaternion_wxyz_from_xyzw(q_xyzw) -> np.ndarray:
    """(w, x, y, z) from (x, y, z, w): quaternions (..., 4) -> (..., 4), a copy."""
    return np.asarray(q_xyzw)[..., WXYZ_COLUMNS_OF_XYZW]


def quaternion_xyzw_from_wxyz(q_wxyz) -> np.ndarray:
    """(x, y, z, w) from (w, x, y, z): quaternions (..., 4) -> (..., 4), a copy."""
    return np.asarray(q_wxyz)[..., _XYZW_OF_WXYZ]


def quaternion_wxyz_from_yaw(yaw_rad) -> np.ndarray:
    """q = (cos(yaw/2), 0, 0, sin(yaw/2)) (..., 4) for rotations by yaw_rad (...) about +z."""
    half = 0.5 * np.asarray(yaw_rad, dtype=float)
    zeros = np.zeros_like(half)
    return np.stack([np.cos(half), zeros, zeros, np.sin(half)], axis=-1)


def quaternion_xyzw_from_yaw(yaw_rad) -> np.ndarray:
    """q = (0, 0, sin(yaw/2), cos(yaw/2)) (..., 4), the log order, for rotations by yaw_rad (...) about +z."""
    return quaternion_xyzw_from_wxyz(quaternion_wxyz_from_yaw(yaw_rad))


def concatenate_quaternions(q1_wxyz, q2_wxyz) -> np.ndarray:
    """Hamilton product q1 q2 (..., 4) of wxyz quaternions (..., 4): rotate by q2, then by q1."""
    aw, ax, ay, az = np.moveaxis(np.asarray(q1_wxyz, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(q2_wxyz, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def matrix_from_rpy(rpy_rad) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (3, 3) of fixed-axis roll, pitch, yaw (rad), as in URDF and SDFormat."""
    r, p, y = rpy_rad
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_from_axis_angle(axis: int, angle_rad: float) -> np.ndarray:
    """R (3, 3) of a rotation by angle_rad about the basis axis ``axis`` (0: x, 1: y, 2: z)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def rotate_z(vectors, yaw_rad) -> np.ndarray:
    """Rz(yaw) v: vectors (..., 3) rotated by yaw_rad (...) about +z, batch axes broadcast."""
    v = np.asarray(vectors, dtype=float)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    x, y, z = np.broadcast_arrays(c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1], v[..., 2])
    return np.stack([x, y, z], axis=-1)


@dataclass(frozen=True, eq=False)  # array fields: identity equality
class GatePose:
    """Pose of a gate in the world: x_world = R(quaternion_wxyz) x_gate + position_m.

    Attributes
    ----------
    position_m : ndarray, shape (3,) or (..., 3)
        Gate origin in the world frame, metres.
    quaternion_wxyz : ndarray, shape (4,) or (..., 4)
        Gate orientation, scalar first; stored normalised. Batch shape must broadcast
        with that of ``position_m``.
    """

    position_m: np.ndarray
    quaternion_wxyz: np.ndarray

    def __post_init__(self):
        t = _as_vectors(self.position_m, "position_m", 3)
        q = _normalised_quaternion(self.quaternion_wxyz)
        try:
            np.broadcast_shapes(t.shape[:-1], q.shape[:-1])
        except ValueError:
            raise InputError(
                f"position_m {t.shape} and quaternion_wxyz {q.shape} batch shapes do not broadcast"
            ) from None
        t.setflags(write=False)
        q.setflags(write=False)
        object.__setattr__(self, "position_m", t)
        object.__setattr__(self, "quaternion_wxyz", q)
        object.__setattr__(self, "_R_cache", None)  # R(q), computed when first needed

    def __getitem__(self, index) -> GatePose:
        """The poses ``index`` (a slice or an index array) of a pose batched along one axis."""
        shape = self.batch_shape
        if len(shape) != 1:
            raise InputError(f"only poses with one batch axis can be indexed, not batch shape {shape}")
        t = np.broadcast_to(self.position_m, shape + (3,))[index]
        q = np.broadcast_to(self.quaternion_wxyz, shape + (4,))[index]
        pose = object.__new__(GatePose)  # already checked and normalised: no second pass
        object.__setattr__(pose, "position_m", t)  # read-only views of read-only arrays
        object.__setattr__(pose, "quaternion_wxyz", q)
        R = self._R_cache
        object.__setattr__(pose, "_R_cache", None if R is None else np.broadcast_to(R, shape + (3, 3))[index])
        return pose

    @classmethod
    def from_yaw(cls, position_m, yaw_rad) -> GatePose:
        """Pose rotated by yaw_rad about world z: q = (cos(yaw/2), 0, 0, sin(yaw/2)); yaw (...,)."""
        yaw = np.asarray(yaw_rad, dtype=float)
        if not np.isfinite(yaw).all():
            raise InputError("yaw_rad contains NaN or infinite values")
        return cls(position_m, quaternion_wxyz_from_yaw(yaw))

    @classmethod
    def identity(cls) -> GatePose:
        """The gate frame equal to the world frame."""
        return cls(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))

    @property
    def _R(self) -> np.ndarray:
        R = self._R_cache
        if R is None:
            R = _rotation_of_unit(self.quaternion_wxyz)
            R.setflags(write=False)
            object.__setattr__(self, "_R_cache", R)
        return R

    @property
    def rotation(self) -> np.ndarray:
        """R (..., 3, 3), gate -> world (read-only)."""
        return self._R.view()

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Broadcast batch shape of position and quaternion (() for a single pose)."""
        return np.broadcast_shapes(self.position_m.shape[:-1], self.quaternion_wxyz.shape[:-1])


def _rot(R, v):
    """R v over (..., 3, 3) x (..., 3) -> (..., 3), broadcasting batch axes."""
    return np.einsum("...ij,...j->...i", R, v)


def _rot_t(R, v):
    """R^T v over (..., 3, 3) x (..., 3) -> (..., 3), broadcasting batch axes."""
    return np.einsum("...ji,...j->...i", R, v)


def gate_from_world_points(points_world, pose: GatePose) -> np.ndarray:
    """x_gate = R^T (x_world - t): points (..., 3) -> (..., 3), batch axes broadcast."""
    p = _as_vectors(points_world, "points_world", 3)
    return _rot_t(pose._R, p - pose.position_m)


def world_from_gate_points(points_gate, pose: GatePose) -> np.ndarray:
    """x_world = R x_gate + t: points (..., 3) -> (..., 3), batch axes broadcast."""
    p = _as_vectors(points_gate, "points_gate", 3)
    return _rot(pose._R, p) + pose.position_m


def gate_from_world_vectors(vectors_world, pose: GatePose) -> np.ndarray:
    """v_gate = R^T v_world (no translation): vectors (..., 3) -> (..., 3)."""
    v = _as_vectors(vectors_world, "vectors_world", 3)
    return _rot_t(pose._R, v)


def world_from_gate_vectors(vectors_gate, pose: GatePose) -> np.ndarray:
    """v_world = R v_gate (no translation): vectors (..., 3) -> (..., 3)."""
    v = _as_vectors(vectors_gate, "vectors_gate", 3)
    return _rot(pose._R, v)
