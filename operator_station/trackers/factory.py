"""The trackers' interface (:class:`HandTracker`) and the one factory: ``[tracker] kind`` → a tracker."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

from operator_station.config import StationConfig, TrackerKind

if TYPE_CHECKING:
    from operator_station.cameras.base import Frame
    from operator_station.estimate import HandEstimate


class HandTracker(Protocol):
    """What every kind of tracker is (the package docstring)."""

    stages: tuple[str, ...]

    def track(self, frame: Frame) -> HandEstimate: ...

    def held(self, index: int, t_capture_s: float) -> HandEstimate: ...

    def close(self) -> None: ...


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
