"""The replayed log: every input message and metadata record copied, plus safe commands (in the
input command's frame and type), diagnostics and scene arrows, one of each per step."""

from __future__ import annotations

import contextlib

import numpy as np

from .align import Aligned, rotate_rows

__all__ = ["open_output", "safe_command_like", "write_results"]

_BLOCK = 1 << 16  # steps rendered at once


@contextlib.contextmanager
def open_output(out, log_path, encoding: str, metadata: dict, force: bool):
    """The output log, open, the input's ``metadata`` written and its messages being copied
    into it in a thread. Yields ``copied()``, which waits for the copy and returns the LogWriter.

    The copy (read, decompress, scan, write; chunks of messages only are not compressed
    again, see ``copy_log(keep_chunks=True)``) would otherwise be a long serial step, while
    the second core idles during alignment and filtering. On an error the copy
    is cancelled and waited for before the unfinished file is removed.
    """
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from ..logs import LogWriter

    # 1 MiB chunks, mcap's default: a replayed log is large, and each chunk costs some Python
    with LogWriter(out, encoding, force=force, chunk_size=1 << 20) as w:
        for name, data in metadata.items():
            w.add_metadata(name, data)
        cancel = threading.Event()
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="sbc-copy") as pool:
            # read_log already reported what could not be read (flight.warnings)
            job = pool.submit(w.copy_log, log_path, report=[], cancel=cancel, keep_chunks=True)

            def copied():
                job.result()
                return w

            try:
                yield copied
            except BaseException:
                cancel.set()
                try:
                    job.result()
                except Exception:  # noqa: BLE001 - the first error is the one to report
                    pass
                raise
            job.result()  # a copy error is not lost when the caller did not wait


def safe_command_like(flight) -> tuple:
    """(channel, frame_id) the safe commands are written like: the input command's type and
    ``header.frame_id`` (a Twist stays a Twist, ``base_link`` stays ``base_link``, a px4
    TrajectorySetpoint stays one, in NED). A command read from another type's field
    (cmd_field) is written as the log's own command type (``sbc.VelocityCommand`` in JSON,
    ``TwistStamped`` in ROS 2) with the input's frame_id, or ``world`` / ``body``: (None, frame_id)."""
    from ..logs.writer import COMMAND_TYPES

    like = flight.command_channel if flight.cmd_type in COMMAND_TYPES or not flight.cmd_type else None
    # sbc.VelocityCommand (JSON) names its frame 'world' or 'body'
    frame_id = (flight.cmd_frame_id or None) if flight.encoding == "ros2" else None
    return like, frame_id


def write_results(
    w,
    cmd_frame: str,
    like,
    al: Aligned,
    r,
    d_min: np.ndarray,
    h_min: np.ndarray,
    *,
    frame_id: str | None = None,
    gate_id: np.ndarray | None = None,
    world_frame: str = "world",
) -> None:
    """Safe commands, diagnostics and arrows into the open LogWriter ``w``, topic by topic in blocks of steps.

    ``r`` holds the per-step filter results (``u`` (k, 3) world, ``margin``, ``modified``,
    ``feasible``, ``status``), ``d_min`` and ``h_min`` (k,) the per-step minima over the gates
    in view (NaN: none), ``gate_id`` (k,) the id of the gate whose row binds at each step
    (``FilteredSteps.binding_gate_id``; -1: no gate in view; None: -1 throughout). The safe command
    is written in ``cmd_frame`` with the message type of the input command channel ``like`` and its
    ``frame_id`` (see :func:`safe_command_like`); in the body frame it is rotated back with the drone
    orientation the step was filtered with. The arrows are in ``world_frame`` (a TF tree's world,
    e.g. ``map``).
    """
    from ..filter.barrier import FilterStatus

    def u_out(b: slice) -> np.ndarray:  # the safe command in the input command's frame
        if cmd_frame != "body":
            return r.u[b]
        return rotate_rows(al.quat_wxyz[b], r.u[b], inverse=True)

    names = {int(s): s.name for s in FilterStatus}
    k = len(al.time_ns)
    blocks = [slice(a, min(a + _BLOCK, k)) for a in range(0, k, _BLOCK)]
    for b in blocks:
        w.write_safe_commands(al.time_ns[b], u_out(b), cmd_frame, like=like, frame_id=frame_id)
    status = np.array([names.get(i, str(i)) for i in range(-128, 128)], dtype=str)
    for b in blocks:
        w.write_diagnostics_batch(
            al.time_ns[b],
            d_m=d_min[b],
            h=h_min[b],
            margin=r.margin[b],
            modified=r.modified[b],
            feasible=r.feasible[b],
            status=status[r.status[b].astype(np.int64) + 128],
            gate_id=-1 if gate_id is None else gate_id[b],
        )
    for b in blocks:
        w.write_scene_arrows_batch(al.time_ns[b], al.position_m[b], al.u_nominal_world[b], r.u[b], frame_id=world_frame)
