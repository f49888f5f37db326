"""A video of real hand photographs, as a hand-held camera would film them, for the hands tracker.

:func:`photo_video` writes each photograph of a folder (``*/*.jpg``: one sub-folder per gesture,
as ``hands/`` of the shared test data is laid out) fitted to 640 × 480
(``operator_station.cameras.capture.fit_image``) and held for ``hold_frames`` frames, moving a
little from frame to frame (a few pixels of sway and 2 % of zoom, as a hand-held camera), into an
MPEG-4 file at ``fps``. It returns what is where: the first frame, the file and the gesture of
each photograph. Used by the real-photograph tests and by ``hmi-bench station --tracker hands``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from operator_station.cameras.capture import HEIGHT, WIDTH, fit_image

SWAY_PX = (6.0, 4.0)  #: the hand-held camera's sway, x and y amplitude (pixels)
ZOOM = 0.02           #: and its breathing zoom (relative)
SWAY_HZ = 0.7


@dataclass(frozen=True)
class Shot:
    """One photograph in the video: its frames are ``first`` to ``first + frames - 1``."""

    first: int
    frames: int
    photo: Path
    gesture: str


def photos(folder: Path) -> list[Path]:
    """The photographs of ``folder`` (``*/*.jpg``), in a fixed order."""
    return sorted(Path(folder).glob("*/*.jpg"))


def photo_video(folder: Path, out: Path, hold_frames: int = 20, fps: float = 30.0) -> list[Shot]:
    """Write the video of ``folder``'s photographs to ``out`` (``.mp4``); returns its shots."""
    files = photos(folder)
    if not files:
        raise FileNotFoundError(f"{folder}: no */*.jpg photographs")
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps, (WIDTH, HEIGHT))
    if not writer.isOpened():
        raise OSError(f"{out}: OpenCV cannot write an MPEG-4 video")
    shots, k = [], 0
    try:
        for path in files:
            image = cv2.imread(str(path))
            if image is None:
                raise OSError(f"{path}: not an image OpenCV reads")
            still = fit_image(image)
            for _ in range(hold_frames):
                phase = 2.0 * math.pi * SWAY_HZ * k / fps
                M = cv2.getRotationMatrix2D((WIDTH / 2, HEIGHT / 2), 0.0, 1.0 + ZOOM * math.sin(0.5 * phase))
                M[:, 2] += (SWAY_PX[0] * math.sin(phase), SWAY_PX[1] * math.cos(phase))
                writer.write(cv2.warpAffine(still, M, (WIDTH, HEIGHT), borderValue=(0, 0, 0)))
                k += 1
            shots.append(Shot(k - hold_frames, hold_frames, path, path.parent.name))
    finally:
        writer.release()
    return shots


def shot_of(shots: list[Shot], frame: int) -> Shot | None:
    """The shot frame ``frame`` belongs to."""
    for shot in shots:
        if shot.first <= frame < shot.first + shot.frames:
            return shot
    return None


def frames_of(path: Path) -> list[np.ndarray]:
    """Every frame of the video ``path`` (BGR), decoded."""
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, image = capture.read()
        if not ok:
            break
        frames.append(image)
    capture.release()
    return frames
