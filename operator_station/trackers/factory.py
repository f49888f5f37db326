"""The one tracker factory: ``[tracker] kind`` → a :class:`operator_station.trackers.HandTracker`."""

from __future__ import annotations

from operator_station.config import StationConfig, TrackerKind
from operator_station.trackers import HandTracker


def make_tracker(config: StationConfig) -> HandTracker:
    """The tracker ``config.tracker.kind`` names."""
    if config.tracker.kind == TrackerKind.HANDS:
        from operator_station.trackers.hands.tracker import HandsTracker

        return HandsTracker(config)
    from operator_station.trackers.glove import GloveTracker

    return GloveTracker(config)


def tracker_problem(config: StationConfig) -> str | None:
    """Why the configured tracker cannot run here (checked before anything opens), or None."""
    if config.tracker.kind == TrackerKind.HANDS:
        from operator_station.trackers.hands.tracker import hands_problem

        return hands_problem(config)
    return None
