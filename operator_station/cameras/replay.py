"""``replay:<dir>``: frames from a fakenect recording directory (DESIGN §3).

Reads ``INDEX.txt`` (one file name per line: ``r-<time>-<timestamp>.ppm`` colour,
``d-<time>-<timestamp>.pgm`` 11-bit depth, ``a-…`` accelerometer, ignored here) as
libfreenect's fakenect does: each dump is a one-line PPM/PGM header followed by the raw
buffer (packed RGB; little-endian uint16 disparity). Colour and depth are paired into
frames as a live Kinect's are (:class:`~operator_station.cameras.base.FramePairer`), the depth
converted to metres and registered to the colour image with the configured extrinsic.

``realtime`` paces frames by the recorded times and stamps them with the current wall
clock (as if live); otherwise frames come as fast as they are read, stamped with the
recorded times. Unlike fakenect, playback ends (``EndOfStream``) instead of looping.
Problems — no or unreadable ``INDEX.txt``, a malformed line, a missing, truncated or
corrupt image — raise ``SourceError`` naming the file. ``truth.jsonl`` beside the
recording (written by the recorder for synthetic sources) is attached to the frames.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from operator_station.camera import color_from_rgb_bytes, depth_from_raw_bytes, register_to_color
from operator_station.config import CameraConfig
from operator_station.cameras.base import EndOfStream, Frame, FramePairer, SourceError
from operator_station.cameras.truth import GloveState, GloveTruth

_NAME = re.compile(r"^([rda])-(\d+(?:\.\d*)?)-(\d+)(?:[.-].*)?$")
_HEADER = re.compile(rb"^(P[56]) (\d+) (\d+) (\d+)\n")


@dataclass(frozen=True)
class IndexEntry:
    kind: str  # "r", "d" or "a"
    t_s: float
    timestamp: int
    name: str
    line: int


def read_index(directory: Path) -> list[IndexEntry]:
    """Entries of ``directory/INDEX.txt``; SourceError for a missing file or a malformed line."""
    path = directory / "INDEX.txt"
    if not directory.is_dir():
        raise SourceError(f"replay: {directory}: no such directory")
    try:
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise SourceError(f"replay: {directory}: no INDEX.txt (not a fakenect recording)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SourceError(f"replay: {path}: cannot read: {exc}") from None
    entries = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        m = _NAME.match(line)
        if m is None or "/" in line:
            raise SourceError(f"replay: {path}:{n}: {line[:80]!r} is not a fakenect file name "
                              "(expected r-<time>-<timestamp>.ppm, d-….pgm or a-….dump)")
        entries.append(IndexEntry(m.group(1), float(m.group(2)), int(m.group(3)), line, n))
    if not any(e.kind == "r" for e in entries) or not any(e.kind == "d" for e in entries):
        raise SourceError(f"replay: {path}: no colour (r-…) or no depth (d-…) images listed")
    return entries


def read_dump(path: Path, magic: bytes, bytes_per_pixel: int, width: int, height: int) -> bytes:
    """The raw buffer of a fakenect PPM/PGM dump after checking its one-line header and size."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise SourceError(f"replay: {path}: listed in INDEX.txt but missing") from None
    except OSError as exc:
        raise SourceError(f"replay: {path}: cannot read: {exc.strerror}") from None
    m = _HEADER.match(data[:64])
    if m is None or m.group(1) != magic:
        raise SourceError(f"replay: {path}: not a {magic.decode()} dump with a one-line header "
                          f"'{magic.decode()} <width> <height> <maxval>'")
    w, h = int(m.group(2)), int(m.group(3))
    if (w, h) != (width, height):
        raise SourceError(f"replay: {path}: image is {w}×{h}, expected {width}×{height}")
    payload = data[m.end():]
    expected = width * height * bytes_per_pixel
    if len(payload) != expected:
        raise SourceError(f"replay: {path}: {len(payload)} bytes of pixels, expected {expected} "
                          f"({'truncated' if len(payload) < expected else 'trailing data'})")
    return payload


def _truth(line: str) -> GloveTruth:
    d = json.loads(line)
    state = GloveState(np.array(d["palm_position_m"]), np.array(d["orientation"]), float(d["aperture_m"]))
    return GloveTruth(state=state, t_s=float(d["t_s"]), markers_m=np.array(d["markers_m"]),
                      pixels=np.array(d["pixels"]), visible=np.array(d["visible"], bool),
                      occluded=np.array(d["occluded"], bool))


def read_truth(path: Path) -> list[GloveTruth] | None:
    """Ground truth of a recording (its ``truth.jsonl`` file ``path``), or None if it has none."""
    if not path.is_file():
        return None
    try:
        return [_truth(line) for line in path.read_text().splitlines() if line.strip()]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SourceError(f"replay: {path}: unreadable ground truth: {exc}") from None


class ReplaySource:
    """Frames of a fakenect directory; see the module docstring."""

    def __init__(self, directory: str | Path, camera: CameraConfig, realtime: bool = True) -> None:
        self.dir = Path(directory)
        self.camera = camera
        self.realtime = realtime
        self.entries = read_index(self.dir)
        self.truth = read_truth(self.dir / "truth.jsonl")
        self._next = 0
        self._pairer = FramePairer()
        self._clock: tuple[float, float, float] | None = None  # first recorded time, monotonic and wall clock then
        self.index = 0

    def read(self) -> Frame:
        intr = self.camera.color
        while self._next < len(self.entries):
            entry = self.entries[self._next]
            self._next += 1
            path = self.dir / entry.name
            if entry.kind == "r":
                image = color_from_rgb_bytes(read_dump(path, b"P6", 3, intr.width, intr.height), intr)
            elif entry.kind == "d":
                d = self.camera.depth
                image = depth_from_raw_bytes(read_dump(path, b"P5", 2, d.width, d.height), d)
            else:
                continue
            pair = self._pairer.push("color" if entry.kind == "r" else "depth", (image, entry.t_s))
            if pair is not None:
                return self._frame(pair)
        raise EndOfStream(f"replay: {self.dir}: end of the recording after {self.index} frames")

    def _frame(self, pair) -> Frame:
        (color, t_rec), (depth_ir, _) = pair
        t = t_rec
        if self.realtime:
            now = time.monotonic()
            if self._clock is None:
                self._clock = (t_rec, now, time.time())
            t0_rec, t0_mono, t0_wall = self._clock
            delay = (t_rec - t0_rec) - (now - t0_mono)
            if delay > 0:
                time.sleep(delay)
            t = t0_wall + (t_rec - t0_rec)
        truth = self.truth[self.index] if self.truth is not None and self.index < len(self.truth) else None
        frame = Frame(self.index, t, color, register_to_color(depth_ir, self.camera), truth)
        self.index += 1
        return frame

    def close(self) -> None:
        pass
