"""``sbc inspect``: what a map (or a flight log) holds, as a dict (``render.show_inspection`` prints it)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import SbcError

__all__ = ["inspect_map", "inspect_path", "replay_command"]


def inspect_map(path: str | Path) -> dict:
    """Metadata, grid, distance range and provenance of a map."""
    from ..maps.format import read_map

    data = read_map(path)
    g = data.grid
    d = data.distance
    gn = np.linalg.norm(data.gradient.reshape(-1, 3), axis=1)
    return {
        "kind": "map",
        "path": str(path),
        "format": data.attrs.get("format"),
        "format_version": data.attrs.get("format_version"),
        "grid": {
            "shape": list(g.shape),
            "nodes": g.size,
            "origin_m": list(g.origin_m),
            "resolution_m": list(g.resolution_m),
            "bounds_m": g.bounds_m.tolist(),
        },
        "distance_m": {
            "min": float(d.min()),
            "max": float(d.max()),
            "inside_nodes": int((d < 0).sum()),
        },
        "gradient_norm": {"min": float(gn.min()), "max": float(gn.max())},
        "attributes": {
            k: v
            for k, v in data.attrs.items()
            if k not in ("origin_m", "resolution_m", "shape", "format", "format_version")
        },
        "provenance": data.groups,
        "obstacle": None
        if data.vertices is None
        else {"vertices": int(len(data.vertices)), "faces": int(len(data.faces))},
    }


def inspect_path(path: str | Path, *, verbose: bool = False) -> dict:
    """Inspect a map (.h5) or a flight log (.mcap, .db3, .mcap.zstd, .db3.zstd, a rosbag2 folder or its metadata.yaml).

    A log's dict gets ``suggested_command`` (the ``sbc replay`` command line for the topics and
    frames recognised) and ``missing`` (what it lacks, with the flag that gives it). Without
    ``verbose`` the rosbag2 metadata (``bag``, and the ``rosbag2`` MCAP metadata records of a
    bag's files) is left out.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".h5", ".hdf5"):
        return inspect_map(path)
    if path.is_dir() or suffix in (".mcap", ".db3", ".yaml", ".yml", ".zstd", ".zst", ".lz4"):
        from ..logs import inspect_log

        info = {"kind": "log", **inspect_log(path)}
        if not verbose:
            info.pop("bag", None)
            info["metadata"] = {k: v for k, v in info.get("metadata", {}).items() if k != "rosbag2"}
        replay = info.pop("replay", None)
        if replay is not None:
            info["suggested_command"] = replay_command(path, replay)
            info["missing"] = [_MISSING[role] for role in replay["missing"]]
        return info
    raise SbcError(
        f"cannot inspect {path.suffix or 'files without a suffix'!r}: expected a .h5 map, or a .mcap or .db3 log "
        "or a rosbag2 folder",
        path,
    )


# the replay's parameters (suggest_replay's keys) -> their flags in the plan of issue 13; flags.py wins
_REPLAY_FLAGS = {
    "pose_topic": "--pose-topic",
    "pose_frame": "--pose-frame",
    "cmd_topic": "--cmd-topic",
    "gate_topic": "--gate-topic",
    "gate_frames": "--gate-frames",
    "world_frame": "--world-frame",
}
_MISSING = {
    "pose": "no drone pose: give --pose-topic TOPIC or --pose-frame FRAME",
    "command": "no velocity command: give --cmd-topic TOPIC (with --cmd-field PATH for another message type)",
    "gate": "no gate poses: give --track FILE",
}


def replay_command(path: Path, replay: dict) -> str:
    """The ``sbc replay`` command line for :func:`~sbc_cli.logs.inspect.suggest_replay`'s mapping."""
    import shlex

    from .flags import flag_for

    words = ["sbc", "replay", str(path)]
    for key, default in _REPLAY_FLAGS.items():
        value = replay.get(key)
        if value is None:
            continue
        flag = flag_for("replay", key) or default
        for v in value if isinstance(value, list) else [value]:
            words += [flag, v]
    from ..logs.bag import log_name

    name = log_name(path) or "log"
    words += ["-o", f"{name}-safe.mcap"]
    return shlex.join(words)
