"""A log's TF tree applied to its :class:`~.types.FlightLog` (the TF options of :class:`~.types.LogTopics`).

* ``pose_frame``: the drone pose is ``T_world_pose_frame`` looked up at every command time
  (:meth:`~.tf.TfTree.lookup`: interpolated, stale lookups dropped). The replay's own rule
  (:mod:`sbc_cli.replay.align`) then applies to these poses as to any pose topic: a command
  whose own lookup is stale takes the latest earlier command's pose if that is within
  ``max_age_s``, else it is a stale step.
* A pose topic (or gate estimates) whose ``header.frame_id`` is neither ``""`` nor the world
  frame is moved to the world frame through the tree at each message's time (a message whose
  lookup is stale is skipped and counted). A frame missing from the tree (or a log without
  one) is an error, except the names that have always meant the world (``world``, ``map``,
  ``odom``), which are then read as the world.
* ``gate_frames``: the TF frames matching the glob are the gates (id: the trailing integer).
  Without gate estimates in the log they are the estimates: a gate whose chain to the world
  is all static is a fixed gate (``FlightLog.fixed_gate_*``, for the whole log), a moving one
  gives world-frame estimates at its TF sample times (fresh ones). With gate estimates they
  are the true gate poses (``truth_*``; a moving gate's latest fresh pose), unless the log
  has a truth topic of its own.
* ``gate_frames`` not given: a log with gate estimates and no truth topic takes its frames
  :data:`~.types.DEFAULT_GATE_FRAMES` (``gate_<id>``) that are static to the world as the true gates
  (sbc's ROS 2 logs: ``/tf_static`` ``world -> gate_<id>``); nothing else changes, and frames that do
  not fit (no world, a moving gate, two frames of one id) are left alone.
* The world frame (``world_frame``; else ``world``, else ``map``, else the tree's one root)
  is announced with a :class:`~.types.LogWarning` when it was not named and is not ``world``.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from ..errors import LogError
from ..frames import WXYZ_COLUMNS_OF_XYZW, concatenate_quaternions, quaternion_xyzw_from_wxyz, rotation_from_quaternion
from .tf import TfTree, gate_frames_matching
from .types import DEFAULT_GATE_FRAMES, FlightLog, LogTopics, LogWarning

__all__ = ["LEGACY_WORLD_FRAMES", "apply_tf", "world_from_frame"]

#: frame names read as the world frame when the log has no TF tree (as the command frames are)
LEGACY_WORLD_FRAMES = frozenset({"", "world", "map", "odom"})
_BLOCK = 1 << 16


def world_from_frame(frame_position_m, frame_quat_xyzw, position_m, quat_xyzw) -> tuple[np.ndarray, np.ndarray]:
    """(p_F + R(q_F) p, q_F q): poses (n, 3) / (n, 4) xyzw given in frame F, moved by F's world pose (n, ...)."""
    out_p, out_q = np.empty((len(position_m), 3)), np.empty((len(position_m), 4))
    for s in range(0, len(position_m), _BLOCK):
        b = slice(s, s + _BLOCK)
        qf = np.asarray(frame_quat_xyzw)[b][:, WXYZ_COLUMNS_OF_XYZW]
        q = np.asarray(quat_xyzw)[b][:, WXYZ_COLUMNS_OF_XYZW]
        out_p[b] = frame_position_m[b] + np.einsum("kij,kj->ki", rotation_from_quaternion(qf), position_m[b])
        out_q[b] = quaternion_xyzw_from_wxyz(concatenate_quaternions(qf, q))
    return out_p, out_q


def _needs_tree(frames) -> list[str]:
    return sorted(f for f in frames if f not in ("", None))


def apply_tf(
    flight: FlightLog,
    tree: TfTree | None,
    topics: LogTopics,
    pose_frames: set[str] | None = None,
    max_age_s: float = 0.25,
    skipped: dict[str, int] | None = None,
    reasons: dict[str, str] | None = None,
) -> FlightLog:
    """``flight`` with the TF options of ``topics`` applied (rules in the module docstring).

    Parameters
    ----------
    flight : FlightLog
        As read from the topics.
    tree : TfTree or None
        The log's TF tree (None: the log has no TF channel).
    topics : LogTopics
    pose_frames : set of str, optional
        The ``header.frame_id`` of the first message of each pose channel (ROS 2; JSON poses
        are in the world frame).
    max_age_s : float
        The staleness limit of TF lookups.
    skipped, reasons : dict, optional
        topic -> messages skipped (and why) by the TF reader, merged into the result's.
    """
    path = flight.path
    max_age_ns = int(round(max_age_s * 1e9))
    tf_skipped, skipped, problems = skipped or {}, dict(flight.skipped), list(flight.warnings)
    for topic, n in sorted(tf_skipped.items()):
        skipped[topic] = skipped.get(topic, 0) + n
        problems.append(f"skipped {n} messages on {topic}: {(reasons or {}).get(topic, 'unreadable')}")
    pose_frames = set(pose_frames or ())
    gate_frame = flight.gate_frame
    uses_tree = bool(topics.pose_frame or topics.gate_frames)
    if tree is None or not len(tree):
        if uses_tree:
            what = "no TF channel" if tree is None else "no usable TF transforms"
            wanted = f"pose_frame {topics.pose_frame!r}" if topics.pose_frame else f"gate_frames {topics.gate_frames!r}"
            raise LogError(
                f"{what} (topics {', '.join(topics.tf_topics)} or Foxglove FrameTransforms) to look up {wanted}",
                path,
                parameter="pose_frame" if topics.pose_frame else "gate_frames",
            )
        world_names = LEGACY_WORLD_FRAMES | {topics.world_frame or "world"}
        odd = sorted(pose_frames - world_names)
        if odd:
            raise LogError(
                f"pose topic {topics.pose} is in frame {odd[0]!r}, not the world frame, and the log has no TF "
                "tree to resolve it",
                path,
            )
        return dataclasses.replace(flight, skipped=dict(sorted(skipped.items())), warnings=tuple(problems))

    # a world name the tree does not have is the world, as without a tree (a log's own "world")
    resolve_pose = [f for f in _needs_tree(pose_frames) if f in tree.frames or f not in LEGACY_WORLD_FRAMES]
    resolve_gate = gate_frame not in ("", "drone", "world")
    world = None
    if uses_tree or resolve_pose or resolve_gate:
        world, notice = tree.world_frame(topics.world_frame)
        if notice:
            warnings.warn(f"{path}: {notice}", LogWarning, stacklevel=3)
    changes: dict = {} if world is None else {"world_frame": world}

    # the drone pose
    if topics.pose_frame:
        t = flight.cmd_time_ns
        pos, quat, fresh = tree.lookup(topics.pose_frame, t, world, max_age_ns, parameter="pose_frame")
        if not fresh.any():
            raise LogError(
                f"no command has a fresh TF pose {world} -> {topics.pose_frame} (within {max_age_s:g} s)",
                path,
                parameter="pose_frame",
            )
        if not fresh.all():
            t, pos, quat = t[fresh], pos[fresh], quat[fresh]
        changes.update(pose_time_ns=t, pose_position_m=pos, pose_quat_xyzw=quat)
    else:
        resolve_pose = [f for f in resolve_pose if f != world]
        if len(resolve_pose) > 1 or (resolve_pose and len(pose_frames) > 1):
            raise LogError(f"pose topic {topics.pose} mixes frames {sorted(pose_frames)}", path)
        if resolve_pose:
            t, p, q, keep = _resolved(tree, resolve_pose[0], world, flight.pose_time_ns, max_age_ns, "pose")
            _count(skipped, problems, topics.pose, len(flight.pose_time_ns) - len(keep), resolve_pose[0], world)
            pos, quat = world_from_frame(p, q, flight.pose_position_m[keep], flight.pose_quat_xyzw[keep])
            changes.update(pose_time_ns=t, pose_position_m=pos, pose_quat_xyzw=quat)

    # gate estimates in another frame
    gate = dict(
        gate_time_ns=flight.gate_time_ns,
        gate_id=flight.gate_id,
        gate_position_m=flight.gate_position_m,
        gate_quat_xyzw=flight.gate_quat_xyzw,
        gate_translation_bound_m=flight.gate_translation_bound_m,
        gate_yaw_bound_deg=flight.gate_yaw_bound_deg,
    )
    if resolve_gate and gate_frame != world:
        t, p, q, keep = _resolved(tree, gate_frame, world, flight.gate_time_ns, max_age_ns, "gate estimate")
        gates = topics.gate if isinstance(topics.gate, str) else ", ".join(topics.gate or ())
        _count(skipped, problems, gates, len(flight.gate_time_ns) - len(keep), gate_frame, world)
        pos, quat = world_from_frame(p, q, flight.gate_position_m[keep], flight.gate_quat_xyzw[keep])
        gate = {k: v[keep] for k, v in gate.items()}
        gate.update(gate_position_m=pos, gate_quat_xyzw=quat)
        changes.update(gate, gate_frame="world")
    elif resolve_gate:
        changes.update(gate_frame="world")

    if topics.gate_frames:
        changes.update(_gates_from_frames(flight, tree, topics, world, max_age_ns))
    elif len(flight.gate_id) and not flight.has_truth:
        changes.update(_default_gate_truth(tree, topics, world))
    changes.update(skipped=dict(sorted(skipped.items())), warnings=tuple(problems))
    return dataclasses.replace(flight, **changes)


def _resolved(tree: TfTree, frame: str, world: str, times, max_age_ns: int, what: str):
    """(times, frame positions, frame quaternions, kept indexes) of the fresh lookups of ``frame``."""
    if frame not in tree.frames:
        listed = ", ".join(tree.frames)
        raise LogError(
            f"{what} frame {frame!r} is not in the TF tree (frames: {listed}); it cannot be moved to {world!r}",
            tree.path,
        )
    pos, quat, fresh = tree.lookup(frame, times, world, max_age_ns)
    keep = np.flatnonzero(fresh)
    return times[keep], pos[keep], quat[keep], keep


def _count(skipped, problems, topic: str, n: int, frame: str, world: str) -> None:
    if n:
        skipped[topic] = skipped.get(topic, 0) + n
        problems.append(f"skipped {n} messages on {topic}: no fresh TF {world} -> {frame} at their time")


def _default_gate_truth(tree: TfTree, topics: LogTopics, world: str | None) -> dict:
    """The truth fields of the static frames :data:`DEFAULT_GATE_FRAMES` (see the module docstring), or {}."""
    import fnmatch

    if not any(fnmatch.fnmatchcase(f, DEFAULT_GATE_FRAMES) for f in tree.frames):
        return {}
    world = world or topics.world_frame or "world"  # the world the log's poses are in, not a guessed root
    if world not in tree.frames:
        return {}
    try:
        frames = gate_frames_matching(tree, DEFAULT_GATE_FRAMES, tree.path)
        if not all(tree.is_static(frame, world) for frame in frames.values()):
            return {}
        rows = [(gid, *tree.lookup(frame, np.zeros(1, np.int64), world)[:2]) for gid, frame in frames.items()]
    except LogError:  # not the gates of sbc's logs (no world, a frame without an id, ...): not the truth
        return {}
    return dict(
        truth_gate_id=np.array([r[0] for r in rows], np.int64),
        truth_position_m=np.array([r[1][0] for r in rows]).reshape(-1, 3),
        truth_quat_xyzw=np.array([r[2][0] for r in rows]).reshape(-1, 4),
    )


def _gates_from_frames(flight: FlightLog, tree: TfTree, topics: LogTopics, world: str, max_age_ns: int) -> dict:
    """The FlightLog fields the gate frames give (see the module docstring)."""
    frames = gate_frames_matching(tree, topics.gate_frames, flight.path)
    fixed, moving = [], []
    for gid, frame in frames.items():
        if tree.is_static(frame, world):
            p, q, _ = tree.lookup(frame, np.zeros(1, np.int64), world)
            fixed.append((gid, p[0], q[0]))
        else:
            times = tree.sample_times(frame, world)
            p, q, fresh = tree.lookup(frame, times, world, max_age_ns)
            if fresh.any():
                moving.append((gid, times[fresh], p[fresh], q[fresh]))
    if len(flight.gate_id):  # the log has estimates: the frames are the truth
        if flight.has_truth:
            return {}
        rows = [(g, p, q) for g, p, q in fixed] + [(g, p[-1], q[-1]) for g, _, p, q in moving]
        rows.sort(key=lambda r: r[0])
        return dict(
            truth_gate_id=np.array([r[0] for r in rows], np.int64),
            truth_position_m=np.array([r[1] for r in rows]).reshape(-1, 3),
            truth_quat_xyzw=np.array([r[2] for r in rows]).reshape(-1, 4),
        )
    out: dict = {}
    if fixed:
        f = len(fixed)
        out.update(
            fixed_gate_id=np.array([r[0] for r in fixed], np.int64),
            fixed_gate_position_m=np.array([r[1] for r in fixed]).reshape(f, 3),
            fixed_gate_quat_xyzw=np.array([r[2] for r in fixed]).reshape(f, 4),
            fixed_gate_translation_bound_m=np.full((f, 3), np.nan),
            fixed_gate_yaw_bound_deg=np.full(f, np.nan),
        )
    if moving:
        t = np.concatenate([m[1] for m in moving])
        order = np.argsort(t, kind="stable")
        m = len(t)
        out.update(
            gate_time_ns=t[order],
            gate_id=np.concatenate([np.full(len(x[1]), x[0], np.int64) for x in moving])[order],
            gate_position_m=np.concatenate([x[2] for x in moving])[order],
            gate_quat_xyzw=np.concatenate([x[3] for x in moving])[order],
            gate_translation_bound_m=np.full((m, 3), np.nan),
            gate_yaw_bound_deg=np.full(m, np.nan),
            gate_frame="world",
        )
    return out
