"""The summary of a replay: :class:`ReplayReport` (also the ``--report`` JSON), and what was checked.

Every command of the log ends in exactly one class (:func:`coverage`): **checked** (at least
one gate in view, a fresh estimate or a fixed gate, with the drone inside that gate's map
grid: see :func:`sbc_cli.replay.run.filter_aligned`), or not checked, for the first reason
that applies, in this order:

* ``stale_pose``: no drone pose within ``max_age_s`` before the command (not filtered);
* ``no_gate_estimate``: the log gave no usable gate at all (every gate message skipped, or none);
* ``stale_gate_estimate``: gates are known, but none has an estimate within ``max_age_s``
  before the command (the command passes unfiltered);
* ``outside_map``: gates in view, the drone outside each one's map grid (the command is
  filtered with the maps' outside-the-box bound only).

``checked + sum(unchecked) == commands``. A replay with no command checked is an
:class:`~sbc_cli.errors.UncheckedError` unless ``allow_unchecked`` (:func:`unchecked_message`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "UNCHECKED_REASONS",
    "ReplayReport",
    "complete_report",
    "coverage",
    "roles_of_topics",
    "summarize",
    "unchecked_message",
    "unchecked_summary",
]

#: why a command was not checked against a gate, in the order the reasons are tried
UNCHECKED_REASONS = ("stale_pose", "no_gate_estimate", "stale_gate_estimate", "outside_map")

_PHRASES = {
    "stale_pose": "with no fresh drone pose",
    "no_gate_estimate": "with no gate estimate",
    "stale_gate_estimate": "with no fresh gate estimate",
    "outside_map": "with the drone outside every gate's map grid",
}


@dataclass
class ReplayReport:
    """The summary of one replay (also the ``--report`` JSON).

    ``commands`` is the number of commands read from the log, ``checked_steps`` those checked
    against at least one gate and ``unchecked_steps`` the others by reason
    (:data:`UNCHECKED_REASONS`, every key present); ``steps`` the commands filtered (those with
    a fresh pose). ``skipped_messages`` is ``{topic: {reason: count}}`` of the messages the
    reader skipped (reasons: ``malformed``, ``non-finite``, ``zero quaternion``, ``unknown
    frame``). ``unchecked_error`` is the error's message when no command was checked (only in
    a report written with ``allow_unchecked`` or by ``replay_many``), else None.

    ``skipped_nonfinite`` (deprecated, kept for readers of older reports) is ``{topic: count}``
    of the ``non-finite`` reason only, as its name says; before ``skipped_messages`` existed it
    held every skipped message whatever the reason (docs/log-format.md).
    """

    log: str
    map: str
    steps: int
    modified_steps: int
    modified_percent: float
    infeasible_steps: int
    collision_status_steps: int
    skipped_stale_steps: int
    skipped_nonfinite: dict
    mean_correction_mps: float
    max_correction_mps: float
    min_distance_m: float | None
    min_distance_time_s: float | None
    min_h: float | None
    min_h_time_s: float | None
    per_gate: dict
    truth: dict = field(default_factory=dict)
    closed_loop: dict = field(default_factory=dict)
    output: str | None = None
    warnings: list = field(default_factory=list)
    commands: int = 0
    checked_steps: int = 0
    unchecked_steps: dict = field(default_factory=lambda: dict.fromkeys(UNCHECKED_REASONS, 0))
    skipped_messages: dict = field(default_factory=dict)
    unchecked_error: str | None = None

    @property
    def checked_percent(self) -> float:
        """100 checked / commands (0 with no command)."""
        return 100.0 * self.checked_steps / self.commands if self.commands else 0.0


def coverage(commands: int, stale_pose: int, gates: int, filtered) -> tuple[int, dict]:
    """(checked, {reason: count}) of a replay's ``commands``: ``stale_pose`` of them had no fresh
    pose, the log has ``gates`` gates, ``filtered`` is the FilteredSteps of the others."""
    steps = commands - stale_pose
    out = dict.fromkeys(UNCHECKED_REASONS, 0)
    out["stale_pose"] = stale_pose
    if gates == 0:
        out["no_gate_estimate"] = steps
        return 0, out
    out["stale_gate_estimate"] = steps - filtered.in_view_steps
    out["outside_map"] = filtered.in_view_steps - filtered.checked_steps
    return filtered.checked_steps, out


def unchecked_summary(rep: ReplayReport) -> str:
    """``"N of M commands were not checked against a gate (n1 with ...; n2 with ...)"`` ("" if all were)."""
    missed = rep.commands - rep.checked_steps
    if not missed:
        return ""
    why = "; ".join(f"{n} {_PHRASES[k]}" for k, n in rep.unchecked_steps.items() if n)
    return f"{missed} of {rep.commands} commands were not checked against a gate ({why})"


def unchecked_message(rep: ReplayReport, roles: dict | None = None) -> str:
    """The one line (without the file name) saying that no command of ``rep`` was checked, and why.

    ``roles`` maps topics to what they carry (``"gate"``, ``"pose"``, ...), for the skipped messages.
    """
    why = [f"{n} {_PHRASES[k]}" for k, n in rep.unchecked_steps.items() if n]
    skipped = []
    for topic, reasons in rep.skipped_messages.items():
        total = sum(reasons.values())
        role = (roles or {}).get(topic)
        what = f"{role} messages" if role else "messages"
        detail = ", ".join(k if len(reasons) == 1 else f"{n} {k}" for k, n in reasons.items())
        skipped.append(f"{total} {what} skipped on {topic}: {detail}")
    if len(skipped) > 3:
        skipped = skipped[:3] + [f"and {len(skipped) - 3} more topics with skipped messages"]
    detail = "; ".join(why + skipped)
    return f"no command was checked against a gate: 0 of {rep.commands} commands ({detail})"


def summarize(log_path, map_path, al, t_s, filtered) -> ReplayReport:
    """The report of an aligned log ``al`` (k steps) through the filter: ``filtered`` is the
    replay's FilteredSteps, ``t_s`` (k,) the step times from the log's start (s). Its
    ``commands`` are the k steps and the commands align dropped as stale; the skipped
    messages come from :func:`complete_report`."""
    from ..filter.barrier import FilterStatus

    def at_min(values):
        if not np.isfinite(values).any():
            return None, None
        i = int(np.nanargmin(values))
        return float(values[i]), float(t_s[i])

    r, corr = filtered.result, filtered.correction_mps
    per_gate = {
        str(int(gid)): {
            "steps_in_view": s.steps_in_view,
            "modified_steps": s.modified_steps,
            "min_distance_m": None if not s.steps_in_view else s.min_distance_m,
            "steps_in_map": s.steps_in_map,
        }
        for gid, s in zip(al.gate_ids, filtered.gates)
    }
    dmin, dmin_t = at_min(filtered.d_min)
    hmin, hmin_t = at_min(filtered.h_min)
    commands = len(t_s) + al.stale_steps
    checked, unchecked = coverage(commands, al.stale_steps, len(al.gate_ids), filtered)
    return ReplayReport(
        log=str(log_path),
        map=str(map_path),
        steps=len(t_s),
        modified_steps=int(r.modified.sum()),
        modified_percent=float(100.0 * r.modified.mean()),
        infeasible_steps=int((r.status == FilterStatus.INFEASIBLE).sum()),
        collision_status_steps=int((r.status == FilterStatus.COLLISION).sum()),
        skipped_stale_steps=al.stale_steps,
        skipped_nonfinite={},
        mean_correction_mps=float(corr.mean()),
        max_correction_mps=float(corr.max()),
        min_distance_m=dmin,
        min_distance_time_s=dmin_t,
        min_h=hmin,
        min_h_time_s=hmin_t,
        per_gate=per_gate,
        commands=commands,
        checked_steps=checked,
        unchecked_steps=unchecked,
    )


def complete_report(rep: ReplayReport, skipped_reasons: dict, topics=None) -> None:
    """Set ``rep``'s skipped messages from the reader's ``{topic: {reason: count}}`` (and the
    deprecated ``skipped_nonfinite``), and its ``unchecked_error`` if no command was checked;
    ``topics`` (LogTopics) names what each topic carries in that message."""
    rep.skipped_messages = {t: dict(c) for t, c in skipped_reasons.items()}
    rep.skipped_nonfinite = {t: c["non-finite"] for t, c in skipped_reasons.items() if c.get("non-finite")}
    if rep.checked_steps == 0:
        rep.unchecked_error = unchecked_message(rep, roles_of_topics(topics, skipped_reasons))


def roles_of_topics(topics, topics_seen) -> dict:
    """topic -> the role it was read for (``"gate"``, ...), for the topics of ``topics_seen``
    (LogTopics entries may be names or globs)."""
    from fnmatch import fnmatchcase

    out = {}
    for role in ("pose", "command", "gate", "truth"):
        patterns = getattr(topics, role, None)
        patterns = (patterns,) if isinstance(patterns, str) else tuple(patterns or ())
        for topic in topics_seen:
            if topic not in out and any(fnmatchcase(topic, p) for p in patterns):
                out[topic] = role
    return out
