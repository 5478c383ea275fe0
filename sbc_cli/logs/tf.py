"""TF trees: transforms between named frames over time, as ROS 2's tf2 keeps them, in arrays.

A tree is built from transform samples (:class:`TransformSamples`, one per edge parent ->
child), read from ``tf2_msgs/msg/TFMessage`` on ``/tf`` and ``/tf_static`` or from
``foxglove.FrameTransform(s)`` (:mod:`.tf_messages`). A sample (``translation_m``,
``quat_xyzw``) maps child coordinates to parent coordinates, ``x_parent = R(q) x_child + t``
(tf2's convention: ``header.frame_id`` is the parent, ``child_frame_id`` names the object).

Rules (:func:`tf_tree`, :meth:`TfTree.lookup`):

* **one parent per child**: a frame given two parents, or a cycle, is a :class:`LogError`
  naming the frames;
* **static edges are latched**: a ``/tf_static`` transform holds for the whole log, also
  before its log time; a later static message for the same edge replaces it (tf2's static
  cache). An edge both static and dynamic is an error;
* **lookup** of ``T_world_frame`` at query times, through chains of any depth (both frames'
  chains up to their lowest common ancestor), per dynamic edge by **interpolation** between
  the two samples bracketing the query: linear in position, slerp in rotation;
* **staleness**, the rule of :mod:`sbc_cli.replay.align`: a query at ``t`` is fresh on a
  dynamic edge when the edge's latest sample at or before ``t`` is at most ``max_age_ns``
  old (``t - t_i <= max_age_ns``). So a query before the first sample is stale, one between
  two samples is stale when the earlier one is older than ``max_age_ns`` (however close the
  later one), and one after the newest sample holds that sample (no extrapolation) for
  ``max_age_ns``, then is stale. A lookup is fresh when every dynamic edge of its chain is.
  Static edges are always fresh;
* samples with a zero (``|q| < 1e-12``) or non-finite quaternion, or a non-finite
  translation, are skipped and counted (:attr:`TfTree.skipped`); the others are normalised.
"""

from __future__ import annotations

import fnmatch
import re
from typing import NamedTuple

import numpy as np

from ..errors import LogError
from ..frames import (
    concatenate_quaternions,
    conjugate_quaternions,
    quaternion_xyzw_from_wxyz,
    rotation_from_quaternion,
)

__all__ = [
    "DEFAULT_WORLD_FRAMES",
    "MAX_TF_FRAMES",
    "TfTree",
    "TransformSamples",
    "gate_frames_matching",
    "tf_tree",
    "tf_tree_coded",
    "usable_transforms",
]

#: the world frame when none is named: the first of these the tree has (else its one root)
DEFAULT_WORLD_FRAMES = ("world", "map")
_MIN_QUAT_NORM = 1e-12
#: frames a tree may name (an edge costs a Python step to build): more is a crafted or broken log
MAX_TF_FRAMES = 100_000
_TRAILING_INT = re.compile(r"(\d+)$")
_BLOCK = 1 << 16  # queries composed at once: the temporaries stay small


class TransformSamples(NamedTuple):
    """The samples of one edge ``parent -> child``, in time order (static: exactly one).

    Attributes
    ----------
    parent, child : str
    time_ns : (n,) int64, increasing (a static edge's time is its log or stamp time, unused)
    translation_m : (n, 3) float64, the child's origin in the parent frame
    quat_xyzw : (n, 4) float64, unit, child -> parent rotation
    static : bool
    """

    parent: str
    child: str
    time_ns: np.ndarray
    translation_m: np.ndarray
    quat_xyzw: np.ndarray
    static: bool


class TfTree:
    """Edges by child frame (see the module docstring); build with :func:`tf_tree`.

    Attributes
    ----------
    edges : dict
        child frame -> :class:`TransformSamples`.
    frames : tuple of str
        Every frame named, sorted.
    skipped : int
        Samples skipped for a zero or non-finite quaternion or translation.
    path : Path or None
        The log, for error messages.
    """

    def __init__(self, edges: dict[str, TransformSamples], skipped: int = 0, path=None):
        self.edges = edges
        self.skipped = skipped
        self.path = path
        names = set(edges)
        names.update(e.parent for e in edges.values())
        self.frames = tuple(sorted(names))
        self._check_acyclic()

    def __len__(self) -> int:
        return len(self.edges)

    def parent(self, frame: str) -> str | None:
        """The parent of ``frame`` (None: a root)."""
        edge = self.edges.get(frame)
        return None if edge is None else edge.parent

    def roots(self) -> tuple[str, ...]:
        """The frames without a parent, sorted."""
        return tuple(f for f in self.frames if f not in self.edges)

    def ancestors(self, frame: str) -> list[str]:
        """``frame``, its parent, ..., its root."""
        out = [frame]
        while out[-1] in self.edges:
            out.append(self.edges[out[-1]].parent)
        return out

    def check_frame(self, frame: str, parameter: str | None = None) -> str:
        """``frame`` if the tree has it; else LogError listing the frames it has."""
        if frame not in self.frames:
            listed = ", ".join(self.frames) or "none"
            raise LogError(f"frame {frame!r} is not in the TF tree (frames: {listed})", self.path, parameter=parameter)
        return frame

    def is_static(self, frame: str, world_frame: str) -> bool:
        """Every edge between ``frame`` and ``world_frame`` is static."""
        up, down = self._chains(frame, world_frame)
        return all(self.edges[c].static for c in up + down)

    def sample_times(self, frame: str, world_frame: str) -> np.ndarray:
        """(m,) int64: the distinct times of the dynamic samples between ``frame`` and ``world_frame``, sorted."""
        up, down = self._chains(frame, world_frame)
        times = [self.edges[c].time_ns for c in up + down if not self.edges[c].static]
        return np.unique(np.concatenate(times)) if times else np.zeros(0, np.int64)

    def world_frame(self, requested: str | None = None) -> tuple[str, str | None]:
        """(the world frame, a notice saying how it was chosen, or None if it was named).

        ``requested`` if given (LogError if the tree lacks it), else ``world``, else ``map``,
        else the tree's root if it has exactly one (LogError otherwise).
        """
        if requested is not None:
            return self.check_frame(requested, "world_frame"), None
        for name in DEFAULT_WORLD_FRAMES:
            if name in self.frames:
                return name, None if name == "world" else f"TF world frame: {name!r} (the tree has no 'world' frame)"
        roots = self.roots()
        if len(roots) == 1:
            return roots[0], f"TF world frame: {roots[0]!r}, the tree's root (it has no 'world' or 'map' frame)"
        raise LogError(
            f"the TF tree has no 'world' or 'map' frame and {len(roots)} roots ({', '.join(roots) or 'none'}); "
            "name the world frame",
            self.path,
            parameter="world_frame",
        )

    def lookup(
        self, frame: str, time_ns, world_frame: str, max_age_ns: int | None = None, parameter: str | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``T_world_frame`` at each query time (rules in the module docstring).

        Parameters
        ----------
        frame, world_frame : str
        time_ns : (q,) int64
        max_age_ns : int, optional
            Staleness limit of dynamic edges (None: never stale, but still nothing before an
            edge's first sample).
        parameter : str, optional
            The parameter that named ``frame``, for the error if the tree lacks it.

        Returns
        -------
        position_m : (q, 3) float64, the frame's origin in the world frame
        quat_xyzw : (q, 4) float64, frame -> world rotation
        fresh : (q,) bool
            False where a dynamic edge of the chain is stale; the pose there is the held or
            nearest sample's, not to be used.
        """
        self.check_frame(frame, parameter)
        self.check_frame(world_frame, "world_frame")
        t = np.asarray(time_ns, dtype=np.int64).reshape(-1)
        q = len(t)
        pos, quat, fresh = np.empty((q, 3)), np.empty((q, 4)), np.empty(q, bool)
        up, down = self._chains(frame, world_frame)
        for s in range(0, q, _BLOCK):
            b = slice(s, s + _BLOCK)
            pos[b], quat[b], fresh[b] = self._compose(up, down, t[b], max_age_ns)
        return pos, quat, fresh

    # -- internals
    def _check_acyclic(self) -> None:
        done: set[str] = set()
        for start in self.edges:
            path, seen = [], set()
            f = start
            while f in self.edges and f not in done:
                if f in seen:
                    cycle = path[path.index(f) :] + [f]
                    raise LogError(f"the TF tree has a cycle: {' -> '.join(reversed(cycle))}", self.path)
                seen.add(f)
                path.append(f)
                f = self.edges[f].parent
            done.update(path)

    def _chains(self, frame: str, world_frame: str) -> tuple[list[str], list[str]]:
        """(children from ``frame`` up to the common ancestor, the same from ``world_frame``)."""
        a, w = self.ancestors(frame), self.ancestors(world_frame)
        common = set(a) & set(w)
        if not common:
            raise LogError(
                f"frames {frame!r} and {world_frame!r} are not connected in the TF tree "
                f"(roots {a[-1]!r} and {w[-1]!r})",
                self.path,
            )
        lca = next(f for f in a if f in common)
        return a[: a.index(lca)], w[: w.index(lca)]

    def _compose(self, up, down, t, max_age_ns):
        """(positions, xyzw, fresh) of T_lca_frame composed with T_lca_world^-1, queries ``t``."""
        fresh = np.ones(len(t), bool)
        p_f, q_f = self._chain_pose(up, t, max_age_ns, fresh)
        if not down:
            return p_f, quaternion_xyzw_from_wxyz(q_f), fresh
        p_w, q_w = self._chain_pose(down, t, max_age_ns, fresh)
        q_inv = conjugate_quaternions(q_w)  # T_world_lca = (R_w^T, -R_w^T p_w)
        r_inv = rotation_from_quaternion(q_inv)
        pos = np.einsum("kij,kj->ki", r_inv, p_f - p_w)
        return pos, quaternion_xyzw_from_wxyz(concatenate_quaternions(q_inv, q_f)), fresh

    def _chain_pose(self, children, t, max_age_ns, fresh):
        """T_top_frame (positions (q, 3), wxyz (q, 4)) of the edges ``children`` (bottom first); ANDs ``fresh``."""
        from ._tf_kernels import compose_edge

        p, quat = np.zeros((len(t), 3)), np.zeros((len(t), 4))
        quat[:, 0] = 1.0
        age = -1 if max_age_ns is None else int(max_age_ns)
        for child in children:  # T_parent_x = T_parent_child T_child_x, bottom up, in place
            e = self.edges[child]
            compose_edge(e.time_ns, e.translation_m, e.quat_xyzw, e.static, t, age, p, quat, fresh)
        return p, quat


def tf_tree(
    parent: list[str],
    child: list[str],
    time_ns,
    translation_m,
    quat_xyzw,
    static,
    path=None,
) -> TfTree:
    """The tree of transform samples given one per row (any order; rules in the module docstring).

    Parameters
    ----------
    parent, child : (t,) sequences of str
    time_ns : (t,) int64
    translation_m : (t, 3) float64
    quat_xyzw : (t, 4) float64
    static : (t,) bool
    path : Path, optional
        The log, for error messages.

    Returns
    -------
    TfTree
    """
    names = sorted(set(parent) | set(child))
    code = {name: i for i, name in enumerate(names)}
    pc = np.fromiter((code[p] for p in parent), np.int64, len(parent))
    cc = np.fromiter((code[c] for c in child), np.int64, len(child))
    return tf_tree_coded(names, pc, cc, time_ns, translation_m, quat_xyzw, static, path)


def usable_transforms(values: np.ndarray) -> np.ndarray:
    """(t,) bool: rows ``(x, y, z, qx, qy, qz, qw)`` (t, 7) with a finite translation and a finite quaternion
    of length >= 1e-12 (the others are skipped)."""
    with np.errstate(invalid="ignore", over="ignore"):
        norm2 = np.einsum("ij,ij->i", values[:, 3:], values[:, 3:])
        return np.isfinite(values[:, :3]).all(axis=1) & np.isfinite(norm2) & (norm2 >= _MIN_QUAT_NORM**2)


def tf_tree_coded(
    names, parent_id, child_id, time_ns, translation_m, quat_xyzw, static, path=None, *, good=None, own=False
) -> TfTree:
    """:func:`tf_tree` with the frames given as indexes (t,) into ``names`` (``good``: the rows
    :func:`usable_transforms` accepts, if known; ``own``: the arrays are the caller's to give away,
    the edges may be views of them and the quaternions are normalised in place)."""
    time_ns = np.asarray(time_ns, dtype=np.int64).reshape(-1)
    n = len(time_ns)
    tr = np.asarray(translation_m, dtype=float).reshape(n, 3)
    qu = np.asarray(quat_xyzw, dtype=float).reshape(n, 4)
    static = np.asarray(static, dtype=bool).reshape(n)
    pc = np.asarray(parent_id, np.int64).reshape(n)
    cc = np.asarray(child_id, np.int64).reshape(n)
    if good is None:
        good = usable_transforms(np.column_stack([tr, qu]))
    skipped = int(n - np.count_nonzero(good))
    if skipped:
        keep = np.flatnonzero(good)
        pc, cc, time_ns, tr, qu, static = (a[keep] for a in (pc, cc, time_ns, tr, qu, static))
    if len(names) > MAX_TF_FRAMES:
        raise LogError(f"the TF tree names {len(names)} frames (limit {MAX_TF_FRAMES}): not a TF tree", path)
    for bad in np.flatnonzero(pc == cc)[:1].tolist():
        raise LogError(f"TF transform from frame {names[pc[bad]]!r} to itself", path)
    # group by child (stable: file order within a child), then by time where not in order already
    order = np.argsort(cc, kind="stable")
    edges: dict[str, TransformSamples] = {}
    bounds = np.flatnonzero(np.diff(cc[order])) + 1
    for rows in np.split(order, bounds) if len(order) else []:
        c = names[cc[rows[0]]]
        parents = pc[rows]
        if parents.min() != parents.max():
            listed = " and ".join(repr(names[p]) for p in np.unique(parents).tolist())
            raise LogError(f"TF frame {c!r} has two parents: {listed} (a frame has one parent)", path)
        kinds = static[rows]
        is_static = bool(kinds[0])
        if kinds.any() != kinds.all():
            raise LogError(f"TF frame {c!r} is given both static and dynamic transforms", path)
        if is_static:  # latched: the last given in file order (rows are indexes in file order)
            rows = rows[-1:]
        else:
            tt = time_ns[rows]
            if len(tt) > 1 and (tt[1:] < tt[:-1]).any():  # stamps out of order: sort, file order among equals
                rows = rows[np.argsort(tt, kind="stable")]
                tt = time_ns[rows]
            last = np.empty(len(tt), bool)  # equal times: the last given wins
            np.not_equal(tt[1:], tt[:-1], out=last[:-1])
            last[-1] = True
            if not last.all():
                rows = rows[last]
        if len(rows) == len(time_ns) and (rows[1:] > rows[:-1]).all():  # every sample, in order
            t_e, tr_e, q_e = time_ns, tr, (qu if own or skipped else qu.copy())
        else:
            t_e, tr_e, q_e = time_ns[rows], tr[rows], qu[rows]
        q_e /= np.sqrt(np.einsum("ij,ij->i", q_e, q_e))[:, None]
        edges[c] = TransformSamples(names[parents[0]], c, t_e, tr_e, q_e, is_static)
    return TfTree(edges, skipped, path)


def gate_frames_matching(tree: TfTree, pattern: str, path=None) -> dict[int, str]:
    """Gate id -> frame for the frames of ``tree`` matching the glob ``pattern`` (id: the trailing integer).

    Raises
    ------
    LogError
        No frame matches (the frames are listed); a matching frame has no trailing integer;
        two frames give the same id.
    """
    out: dict[int, str] = {}
    for frame in tree.frames:
        if not fnmatch.fnmatchcase(frame, pattern):
            continue
        match = _TRAILING_INT.search(frame)
        if match is None:
            raise LogError(
                f"TF frame {frame!r} matches {pattern!r} but has no trailing gate id (e.g. gate_3)",
                path,
                parameter="gate_frames",
            )
        gid = int(match.group(1))
        if gid in out:
            raise LogError(
                f"TF frames {out[gid]!r} and {frame!r} both give gate id {gid}", path, parameter="gate_frames"
            )
        out[gid] = frame
    if not out:
        listed = ", ".join(tree.frames) or "none"
        raise LogError(f"no TF frame matches {pattern!r} (frames: {listed})", path, parameter="gate_frames")
    return dict(sorted(out.items()))
