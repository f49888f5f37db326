"""Colour calibration: the glove's and its markers' HSV thresholds learnt from a few seconds of frames.

The station finds the glove (``[tracker.glove]``) and its markers (``[markers.palm]``,
``[markers.tips]``) by colour (paper §3.1, §3.3); a glove of other colours, or the same glove under
other light, needs other thresholds. The operator holds the gloved hand, markers towards the
camera, inside the calibration box (:func:`calibration_box`, drawn on the image) for a few seconds,
opening and pinching; :func:`calibrate` learns the thresholds from those frames:

1. **the hand**: the box's pixels within ``HAND_DEPTH_SPAN_M`` of the nearest surface in it (the
   2nd percentile of its depth), so that the room behind does not count;
2. **the glove**: the strongest peak of the hue histogram of the hand's saturated pixels
   (S ≥ ``SATURATED``) over every frame; its pixels are those within ``HUE_BAND`` of that hue and at
   least ``S_FRACTION`` of their median saturation, the glove of a frame their largest connected
   region after a morphological opening (not isolated pixels of skin), with the pixels the opening
   took from its thin edges. A frame whose glove touches the box's edge
   (the hand partly out of the box) is not used;
3. **the markers**: the blobs of saturated pixels on the glove (:func:`_marker_blobs`) whose hue is
   more than ``HUE_BAND`` from the glove's: the two strongest peaks of the hue histogram of their
   cores are the two marker colours, each colour's pixels those of the blobs within ``HUE_BAND`` of
   its peak; the palm marker's colour is the one whose largest blob is the larger (10 mm radius against the
   tips' 7 mm, README "Making the glove");
4. **each colour's range**: its pixels' hues from the 1st to the 99th percentile (on the hue
   circle) widened by ``HUE_MARGIN`` but not past half-way to another colour; ``s_min`` and
   ``v_min`` fractions (``S_FRACTION``, ``V_FRACTION``) of the 5th percentile of its pixels'
   saturation and value — room for highlights and dimmer light — and ``s_min`` above the
   saturation of the hand's pixels off the glove of the same hue (the forearm, a sleeve) but for
   ``OFF_GLOVE_SHARE`` as many as the colour has, unless that leaves less than half the colour's own
   pixels (then refused);
5. **the check**: the station's own tracker and marker detector with those thresholds, run on the
   same frames, must find the glove, the palm marker and both tips in ``CHECK_FRACTION`` of them.

A capture that cannot give thresholds (nothing in the box, no saturated glove colour, the hand out
of the box, fewer than two marker colours distinct from the glove's, a marker colour also off the
glove, a failed check) raises :class:`CalibrationError` with the reason; nothing is written.
:func:`write_config` writes the thresholds into a copy of the station TOML (comments kept, by
``tomlkit``) that ``hmi-station --config`` loads; :func:`mask_image` shows what each threshold picks.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import tomlkit

from operator_station.cameras.base import Frame
from operator_station.config import CameraIntrinsics, HsvRange, StationConfig
from operator_station.markers import MarkerDetector
from operator_station.pipeline import HandEstimate
from operator_station.pose import INDEX, PALM, THUMB
from operator_station.tracker import CamShiftTracker, hsv_mask

log = logging.getLogger("hmi.station.calibration")

BOX_FRACTION = (2 / 3, 5 / 6)  # of the image's width and height, centred
HAND_DEPTH_SPAN_M = 0.25       # the hand tilted 40° over its 0.2 m, and a margin
SATURATED = 100                # S (0–255) of a glove or marker colour: a coloured, not a greyish, material
V_FLOOR = 40                   # darker pixels have no reliable hue
HUE_BAND = 12                  # half-width (OpenCV hue, 0–179) of one colour when picking its pixels
HUE_MARGIN = 8                 # added either side of the observed hues (the light's colour drifts; brighter
                               # light clips a channel and shifts the hue)
S_FRACTION = 0.6               # s_min = S_FRACTION · 5th percentile of the colour's saturation
V_FRACTION = 0.3               # v_min = V_FRACTION · 5th percentile of its value (light 0.5× dimmer, shading)
MIN_GLOVE_PX = 300             # a glove region smaller than this is not the glove
MIN_CORE_PX = 2                # a marker colour needs this many core pixels per frame on average
USABLE_FRACTION = 0.5          # of the frames must have the whole glove in the box
OFF_GLOVE_SHARE = 0.01         # off-glove pixels a colour's s_min may let through, per pixel of the colour
CHECK_FRACTION = 0.8           # of the usable frames must give the glove, palm and both tips
MARKER_REACH_PX = 15           # a marker may stick out this far beyond the glove's hull (a tip marker 14 mm
                               # across at 0.6 m); off the glove starts there


class CalibrationError(ValueError):
    """A capture that gives no thresholds; the message says why and what to do."""


@dataclass
class Calibration:
    """What :func:`calibrate` learnt: the three thresholds, how many frames it used, the check's
    detection rate (0–1) and a frame to show the masks on."""

    glove: HsvRange
    palm: HsvRange
    tips: HsvRange
    frames_used: int
    frames_total: int
    detected_fraction: float
    sample: Frame

    def apply(self, config: StationConfig) -> StationConfig:
        """A copy of ``config`` with these thresholds."""
        out = copy.deepcopy(config)
        out.tracker.glove, out.markers.palm, out.markers.tips = (copy.deepcopy(r) for r in (self.glove, self.palm,
                                                                                           self.tips))
        return out


class CalibrationCapture:
    """Consumer of the station's frame loop: keeps the frames that come ``lead_s`` or more after the
    first (time for the operator to bring the hand into the box), for :func:`calibrate`."""

    def __init__(self, lead_s: float) -> None:
        self.lead_s = lead_s
        self.frames: list[Frame] = []
        self._t_first: float | None = None

    def __call__(self, frame: Frame, estimate: HandEstimate) -> None:
        if self._t_first is None:
            self._t_first = frame.t_capture_s
            log.info("hold the gloved hand, markers towards the camera, in the box shown on the operator view; "
                     "open and pinch%s", f": the capture starts in {self.lead_s:g} s" if self.lead_s > 0 else "")
        if frame.t_capture_s - self._t_first >= self.lead_s - 1e-6:
            self.frames.append(frame)


def showing_box(consumer: Callable[[Frame, HandEstimate], None], intr: CameraIntrinsics
                ) -> Callable[[Frame, HandEstimate], None]:
    """``consumer`` (the operator view) given each frame with the calibration box drawn on a copy."""
    x0, y0, x1, y1 = calibration_box(intr)

    def show(frame: Frame, estimate: HandEstimate) -> None:
        color = frame.color_bgr.copy()
        cv2.rectangle(color, (x0, y0), (x1 - 1, y1 - 1), (255, 255, 255), 2)
        consumer(dataclasses.replace(frame, color_bgr=color), estimate)

    return show


def calibration_box(intr: CameraIntrinsics) -> tuple[int, int, int, int]:
    """The box (x0, y0, x1, y1, pixels) the hand is held in: the middle of the image."""
    w, h = int(intr.width * BOX_FRACTION[0]), int(intr.height * BOX_FRACTION[1])
    x0, y0 = (intr.width - w) // 2, (intr.height - h) // 2
    return x0, y0, x0 + w, y0 + h


def _hue_offset(hue: np.ndarray, centre: float) -> np.ndarray:
    """Signed distance on the hue circle (OpenCV's 180 steps) from ``centre``."""
    return (hue.astype(np.int16) - int(round(centre)) + 90) % 180 - 90


def _peaks(hues: np.ndarray, n: int, exclude: list[float]) -> list[tuple[int, int]]:
    """Up to ``n`` (hue, pixels within HUE_BAND) peaks of the circular hue histogram, strongest
    first, each more than HUE_BAND from ``exclude`` and from each other."""
    counts = np.bincount(hues.ravel(), minlength=180)[:180].astype(float)
    smooth = sum(np.roll(counts, k) for k in range(-2, 3))
    found: list[tuple[int, int]] = []
    taken = list(exclude)
    for _ in range(n):
        masked = smooth.copy()
        for h in taken:
            masked[np.abs(_hue_offset(np.arange(180), h)) <= HUE_BAND] = 0
        if masked.max() <= 0:
            break
        peak = int(np.argmax(masked))
        found.append((peak, int(counts[np.abs(_hue_offset(np.arange(180), peak)) <= HUE_BAND].sum())))
        taken.append(peak)
    return found


@dataclass
class _View:
    """One frame's box: HSV, the hand (near) and the room (far) masks, the glove region, its hull and
    the hull widened by ``MARKER_REACH_PX`` (None until found)."""

    hsv: np.ndarray
    near: np.ndarray
    far: np.ndarray
    glove: np.ndarray | None = None
    hull: np.ndarray | None = None
    reach: np.ndarray | None = None


def _hand(frame: Frame, box) -> _View | None:
    x0, y0, x1, y1 = box
    depth = frame.depth_m[y0:y1, x0:x1]
    valid = np.isfinite(depth)
    if valid.mean() < 0.05:
        return None
    z_near = float(np.percentile(depth[valid], 2))
    hsv = cv2.cvtColor(frame.color_bgr[y0:y1, x0:x1], cv2.COLOR_BGR2HSV)
    near = depth < z_near + HAND_DEPTH_SPAN_M  # NaN compares False
    return _View(hsv, near, valid & ~near)


def _saturated(hsv: np.ndarray) -> np.ndarray:
    return (hsv[..., 1] >= SATURATED) & (hsv[..., 2] >= V_FLOOR)


def _find_glove(view: _View, glove_hue: int) -> str | None:
    """Sets the view's glove region and hull; the reason it is unusable, or None."""
    band = _saturated(view.hsv) & (np.abs(_hue_offset(view.hsv[..., 0], glove_hue)) <= HUE_BAND) & view.near
    if band.any():  # the glove is as saturated as its median pixel allows; not the odd noisy pixel of skin
        band &= view.hsv[..., 1] >= S_FRACTION * np.median(view.hsv[..., 1][band])
    opened = cv2.morphologyEx(band.view(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
    if n < 2:
        return "no glove"
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y, w, h, area = stats[best]
    if area < MIN_GLOVE_PX:
        return "no glove"
    height, width = band.shape
    if x == 0 or y == 0 or x + w == width or y + h == height:
        return "out of the box"
    # the region with the thin glove edges the opening took back (beside a tip marker, 1–2 px)
    view.glove = band & (cv2.dilate((labels == best).view(np.uint8), np.ones((3, 3), np.uint8)) > 0)
    points = cv2.findNonZero(view.glove.view(np.uint8))
    hull = np.zeros(band.shape, np.uint8)
    cv2.fillConvexPoly(hull, cv2.convexHull(points), 1)
    view.hull = hull > 0
    view.reach = cv2.dilate(hull, np.ones((2 * MARKER_REACH_PX + 1,) * 2, np.uint8)) > 0
    return None


def _marker_blobs(view: _View, glove_hue: int) -> tuple[np.ndarray, np.ndarray]:
    """(pixels of the distinct-colour blobs on the glove, their cores) of one frame (module docstring, 3).

    A blob is on the glove if it lies within ``MARKER_REACH_PX`` of the glove's hull (a tip marker
    reaches the finger's end) without reaching that far (the forearm, a sleeve: they go on), and has a
    core: a pixel whose 3 × 3 neighbourhood is all of it (a marker's edge blends its colour with the
    glove's into a hue of neither, a ring that is no marker). Not the room seen between the fingers."""
    d = np.abs(_hue_offset(view.hsv[..., 0], glove_hue))
    distinct = (view.reach & ~view.glove & (d > HUE_BAND) & _saturated(view.hsv) & ~view.far).view(np.uint8)
    core = cv2.erode(distinct, np.ones((3, 3), np.uint8)) > 0
    _, labels = cv2.connectedComponents(distinct, connectivity=8)
    edge = view.reach & ~(cv2.erode(view.reach.view(np.uint8), np.ones((3, 3), np.uint8)) > 0)
    keep = np.setdiff1d(np.unique(labels[core]), np.unique(labels[edge]))
    return np.isin(labels, keep[keep > 0]), core & np.isin(labels, keep[keep > 0])


def _hsv_range(pixels: np.ndarray, peak: int, half_width: float, off: np.ndarray) -> HsvRange:
    """The HsvRange of a colour's ``pixels`` (N×3 HSV) around hue ``peak`` (module docstring, 4),
    at most ``half_width`` from it; ``off`` (M×3) the hand's pixels off the glove."""
    d = _hue_offset(pixels[:, 0], peak)
    lo = max(float(np.percentile(d, 1)) - HUE_MARGIN, -half_width)
    hi = min(float(np.percentile(d, 99)) + HUE_MARGIN, half_width)
    lo_h, hi_h = int(np.floor(peak + lo)), int(np.ceil(peak + hi))
    if lo_h < 0:
        ranges = [(lo_h + 180, 179), (0, hi_h)]
    elif hi_h > 179:
        ranges = [(lo_h, 179), (0, hi_h - 180)]
    else:
        ranges = [(lo_h, hi_h)]
    s_min = max(int(S_FRACTION * np.percentile(pixels[:, 1], 5)), SATURATED // 2)
    v_min = max(int(V_FRACTION * np.percentile(pixels[:, 2], 5)), V_FLOOR // 2)
    d_off = _hue_offset(off[:, 0], peak)
    same = off[(d_off >= lo) & (d_off <= hi) & (off[:, 2] >= v_min)]
    allowed = max(1, int(OFF_GLOVE_SHARE * len(pixels)))
    if len(same) > allowed:  # above all but ``allowed`` of them
        s_min = max(s_min, int(np.partition(same[:, 1], -allowed)[-allowed]) + 1)
    if s_min > np.median(pixels[:, 1]):
        raise CalibrationError(f"the colour of hue {peak} on the glove is also on the hand off the glove (a sleeve, "
                               "the forearm) as saturated: use marker and glove colours unlike skin and clothing")
    return HsvRange(hue_ranges=ranges, s_min=s_min, v_min=v_min)


def calibrate(frames: list[Frame], config: StationConfig) -> Calibration:
    """The thresholds of the glove held in the calibration box in ``frames`` (module docstring);
    CalibrationError with the reason if the capture cannot give them."""
    if not frames:
        raise CalibrationError("no frames captured")
    box = calibration_box(config.camera.color)
    views = [_hand(f, box) for f in frames]
    hands = [v for v in views if v is not None]
    if not hands:
        raise CalibrationError("no depth in the box: hold the gloved hand in the box, 0.6–1.5 m from the camera")
    coloured = np.concatenate([v.hsv[..., 0][v.near & _saturated(v.hsv)] for v in hands])
    glove_peaks = _peaks(coloured, 1, [])
    if not glove_peaks or glove_peaks[0][1] < MIN_GLOVE_PX * len(hands) // 2:
        raise CalibrationError("no saturated colour in the box: the glove must be of a strong colour "
                               "(README \"Making the glove\") and held in the box")
    glove_hue = glove_peaks[0][0]
    reasons = [_find_glove(v, glove_hue) if v is not None else "no depth" for v in views]
    used = [(f, v) for f, v, r in zip(frames, views, reasons) if r is None]
    if len(used) < USABLE_FRACTION * len(frames):
        out = sum(r == "out of the box" for r in reasons)
        raise CalibrationError(f"the glove was out of the box (or not found) in {len(frames) - len(used)} of "
                               f"{len(frames)} frames ({out} partly out of the box): hold the whole hand inside it")
    candidates, cores, glove_px, off_px = [], [], [], []
    for _, v in used:
        blobs, core = _marker_blobs(v, glove_hue)
        candidates.append(v.hsv[blobs])
        cores.append(v.hsv[..., 0][core])
        glove_px.append(v.hsv[v.glove])
        off_px.append(v.hsv[~v.reach & v.near])
    candidates_hsv = np.concatenate(candidates)
    off = np.concatenate(off_px)
    marker_peaks = [p for p in _peaks(np.concatenate(cores), 2, [glove_hue]) if p[1] >= MIN_CORE_PX * len(used)]
    if len(marker_peaks) < 2:
        raise CalibrationError(f"{len(marker_peaks)} marker colour(s) distinct from the glove's found on it, "
                               "2 needed (the palm marker and the tip markers): markers towards the camera, "
                               "of strong colours other than the glove's")
    hues = [glove_hue] + [p for p, _ in marker_peaks]

    def half_width(h: int) -> float:
        return min(abs(int(_hue_offset(np.array([o]), h)[0])) for o in hues if o != h) / 2 - 1

    ranges = [_hsv_range(np.concatenate(glove_px), glove_hue, half_width(glove_hue), off)]
    for hue in hues[1:]:
        mine = candidates_hsv[np.abs(_hue_offset(candidates_hsv[:, 0], hue)) <= HUE_BAND]
        ranges.append(_hsv_range(mine, hue, half_width(hue), off))
    glove, a, b = ranges
    largest = [np.median([_largest_blob(v, r) for _, v in used]) for r in (a, b)]
    palm, tips = (a, b) if largest[0] >= largest[1] else (b, a)
    calibration = Calibration(glove, palm, tips, len(used), len(frames), 0.0, used[len(used) // 2][0])
    found = _check(calibration, [f for f, _ in used], config)
    calibration.detected_fraction = found["all"]
    if calibration.detected_fraction < CHECK_FRACTION:
        raise CalibrationError(
            f"with the learnt thresholds the station finds the glove, the palm and both tips in only "
            f"{100 * found['all']:.0f} % of the frames ({100 * CHECK_FRACTION:.0f} % needed; glove "
            f"{100 * found['glove']:.0f} %, palm {100 * found['palm']:.0f} %, tips {100 * found['tips']:.0f} %: "
            f"the tracker takes the largest region of the glove's colour, is something else of that colour larger?): "
            f"{describe(calibration)}")
    return calibration


def _largest_blob(view: _View, colour: HsvRange) -> int:
    mask = hsv_mask(view.hsv, colour) & view.hull.view(np.uint8) * 255
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    return int(stats[1:, cv2.CC_STAT_AREA].max()) if n > 1 else 0


def _check(calibration: Calibration, frames: list[Frame], config: StationConfig) -> dict[str, float]:
    """Fractions of ``frames`` in which the station's tracker and detector find the glove, the palm,
    both tips, and all of them."""
    learnt = calibration.apply(config)
    tracker = CamShiftTracker(learnt.tracker)
    detector = MarkerDetector(learnt.markers, learnt.tracker.glove, learnt.camera.color)
    found = np.zeros((len(frames), 3), bool)
    for row, frame in zip(found, frames):
        window = tracker.update(frame)
        valid = detector.detect(frame, window).valid
        row[:] = window.found, valid[PALM], valid[THUMB] and valid[INDEX]
    glove, palm, tips = found.mean(axis=0)
    return {"glove": glove, "palm": palm, "tips": tips, "all": float(found.all(axis=1).mean())}


def describe(calibration: Calibration) -> str:
    """One line: each threshold."""
    def one(r: HsvRange) -> str:
        return f"hue {' + '.join(f'{lo}-{hi}' for lo, hi in r.hue_ranges)}, S >= {r.s_min}, V >= {r.v_min}"

    return "; ".join(f"{name} {one(r)}" for name, r in (("glove", calibration.glove), ("palm", calibration.palm),
                                                        ("tips", calibration.tips)))


def output_problem(out: str | Path) -> str | None:
    """Why the calibration cannot be written to ``out`` (checked before the capture), or None."""
    out = Path(out)
    if out.suffix != ".toml":
        return f"--calibrate {out}: the station configuration needs the .toml suffix"
    if out.exists():
        return f"--calibrate {out}: already exists; use a new file name"
    if not out.parent.is_dir():
        return f"--calibrate {out}: no such directory {out.parent}"
    return None


def masks_path(out: str | Path) -> Path:
    """Where the mask image of a calibration written to ``out`` goes: ``OUT.masks.png``."""
    return Path(out).with_suffix(".masks.png")


def save(calibration: Calibration, out: str | Path, base: str | Path | None, source: str,
         config: StationConfig) -> None:
    """The thresholds as a station TOML (:func:`write_config`) and their masks (:func:`mask_image`)
    as ``OUT.masks.png``."""
    write_config(calibration, out, base, source)
    cv2.imwrite(str(masks_path(out)), mask_image(calibration, config))


def write_config(calibration: Calibration, out: str | Path, base: str | Path | None, source: str) -> None:
    """``base`` (a station TOML, or none) with the learnt thresholds, written to ``out``."""
    document = tomlkit.parse(Path(base).read_text()) if base is not None else tomlkit.document()
    for table, key, r in (("tracker", "glove", calibration.glove), ("markers", "palm", calibration.palm),
                          ("markers", "tips", calibration.tips)):
        if table not in document:
            document[table] = tomlkit.table(is_super_table=True)
        if key not in document[table]:
            document[table][key] = tomlkit.table()
        entry = document[table][key]
        entry.comment(f"{key}: learnt by hmi-station --calibrate")
        entry["hue_ranges"] = [list(pair) for pair in r.hue_ranges]
        entry["s_min"], entry["v_min"] = r.s_min, r.v_min
    header = (f"# colour thresholds by hmi-station --calibrate from {calibration.frames_used} frames of {source} "
              f"(glove, palm and both tips found in {100 * calibration.detected_fraction:.0f} % of them)"
              f"{f'; every other setting from {base}' if base is not None else ''}\n")
    Path(out).write_text(header + tomlkit.dumps(document))


def mask_image(calibration: Calibration, config: StationConfig) -> np.ndarray:
    """The sample frame with the box, beside what each threshold picks in it (glove, palm, tips): BGR."""
    frame = calibration.sample
    hsv = cv2.cvtColor(frame.color_bgr, cv2.COLOR_BGR2HSV)
    x0, y0, x1, y1 = calibration_box(config.camera.color)
    shown = frame.color_bgr.copy()
    cv2.rectangle(shown, (x0, y0), (x1 - 1, y1 - 1), (255, 255, 255), 2)
    tiles = [shown]
    for name, r in (("glove", calibration.glove), ("palm", calibration.palm), ("tips", calibration.tips)):
        tile = cv2.cvtColor(hsv_mask(hsv, r), cv2.COLOR_GRAY2BGR)
        cv2.putText(tile, name, (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (0, 200, 255), 2)
        tiles.append(tile)
    return np.vstack([np.hstack(tiles[:2]), np.hstack(tiles[2:])])
