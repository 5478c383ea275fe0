"""``sbc replay``: flight logs through the safety filter.

:func:`replay_log` (one log) and :func:`replay_many` (several, in parallel) are the entry
points; :func:`align` resamples a log at its command times, :func:`truth_clearance` checks
a logged flight against the true gates, :func:`read_track` reads a track file (gates and
objects that hold for the whole log).
"""

from .align import Aligned, active_poses, align
from .report import ReplayReport
from .run import FilteredSteps, GateStats, filter_aligned, replay_log, replay_many
from .track import Track, TrackObject, flight_with_track, read_track
from .truth import BodyShape, parse_body, truth_clearance

__all__ = [
    "replay_log",
    "replay_many",
    "ReplayReport",
    "BodyShape",
    "parse_body",
    "truth_clearance",
    "Aligned",
    "align",
    "active_poses",
    "filter_aligned",
    "FilteredSteps",
    "GateStats",
    "Track",
    "TrackObject",
    "read_track",
    "flight_with_track",
]
