"""A warning when the glove's colour is hardly ever in the image.

A stream whose colours are not what the thresholds expect — red and blue swapped by a wrong colour
format, a dim or coloured light, a glove of other colours — tracks nothing, and without this says
nothing but "tracking 0 %". :class:`GloveColourWatch` is a consumer of (frame, estimate) that logs,
once, when the tracker found no glove colour (``estimate.camshift_box is None``) in all but
``SEEN_BELOW`` of the last ``WINDOW_FRAMES`` frames (3 s at 30 Hz), and again only after the glove
was seen in most of a window since.
"""

from __future__ import annotations

import logging
from collections import deque

from operator_station.cameras.base import Frame
from operator_station.pipeline import HandEstimate

log = logging.getLogger("hmi.station")

WINDOW_FRAMES = 90
SEEN_BELOW = 0.1


class GloveColourWatch:
    """Consumer: warns when the glove colour is hardly ever seen (module docstring)."""

    def __init__(self, window_frames: int = WINDOW_FRAMES) -> None:
        self.seen: deque[bool] = deque(maxlen=window_frames)
        self.warned = False

    def __call__(self, frame: Frame, estimate: HandEstimate) -> None:
        self.seen.append(estimate.camshift_box is not None)
        if len(self.seen) < self.seen.maxlen:
            return
        seen = sum(self.seen)
        if not self.warned and seen < SEEN_BELOW * len(self.seen):
            what = "no glove colour seen" if seen == 0 else f"glove colour seen in only {seen} of the last"
            log.warning("%s in %d frames: check the colour format and lighting, or calibrate the colours "
                        "(hmi-station --calibrate)", what, len(self.seen))
            self.warned = True
        elif self.warned and seen > len(self.seen) / 2:
            self.warned = False
