"""``video:PATH`` (and the webcam's image fitting) through OpenCV's real ``VideoCapture``: the file's
time line, every frame with ``--fast``, frames skipped as a camera's when the station is slow in real
time, other sizes fitted to 640 × 480 with their aspect kept, no depth."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from operator_station.cameras.base import EndOfStream
from operator_station.cameras.capture import fit_image, open_video


@pytest.fixture
def clip(tmp_path):
    """A 24 fps, 320 × 320 clip of 24 frames, frame k's grey level 10·k."""
    path = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 24, (320, 320))
    for k in range(24):
        writer.write(np.full((320, 320, 3), 10 * k, np.uint8))
    writer.release()
    return path


def test_fast_gives_every_frame_on_the_files_time_line_fitted_and_without_depth(clip):
    source = open_video(str(clip), realtime=False)
    frames = []
    with pytest.raises(EndOfStream):
        while True:
            frames.append(source.read())
    source.close()
    assert [f.index for f in frames] == list(range(24))
    assert np.allclose([f.t_capture_s for f in frames], np.arange(24) / 24)
    f = frames[12]
    assert f.color_bgr.shape == (480, 640, 3) and f.depth_m.shape == (480, 640) and np.isnan(f.depth_m).all()
    assert abs(int(f.color_bgr[240, 320, 0]) - 120) <= 4  # the clip's square, scaled to 480 × 480, centred
    assert f.color_bgr[240, 40].max() == 0 and f.color_bgr[240, 600].max() == 0  # black either side


def test_real_time_paces_at_the_files_rate_and_skips_what_a_slow_station_missed(clip):
    source = open_video(str(clip), realtime=True)
    start = time.time()
    first = source.read()
    time.sleep(0.25)  # a station busy for 6 periods
    late = source.read()
    source.close()
    assert first.index == 0 and abs(first.t_capture_s - start) < 0.1
    assert late.index >= 6  # the missed frames were skipped, as a camera's
    assert late.t_capture_s == pytest.approx(first.t_capture_s + late.index / 24, abs=1e-6)


def test_fit_image_keeps_the_aspect():
    tall = np.full((512, 384, 3), 200, np.uint8)
    fitted = fit_image(tall)
    rows, cols = np.nonzero(fitted[:, :, 0])
    assert fitted.shape == (480, 640, 3)
    assert rows.min() == 0 and rows.max() == 479 and cols.max() - cols.min() + 1 == 360


def test_the_view_draws_the_landmarks_and_the_pinch():
    import dataclasses

    from operator_station.cameras.base import Frame
    from operator_station.cameras.retrying import NO_HAND
    from operator_station.config import CameraIntrinsics, ViewConfig
    from operator_station.view.render import PINCH_BGR, render

    frame = Frame(1, 1.0, np.zeros((480, 640, 3), np.uint8), np.full((480, 640), np.nan, np.float32))
    landmarks = np.column_stack([np.linspace(200, 400, 21), np.linspace(300, 150, 21)])
    estimate = dataclasses.replace(NO_HAND, landmarks_px=landmarks, grip_closed=True)
    image = render(frame, estimate, "color", CameraIntrinsics(), ViewConfig())
    middle = np.round((landmarks[4] + landmarks[8]) / 2).astype(int)
    assert tuple(image[middle[1], middle[0]]) == PINCH_BGR[True]  # the pinch line, red: closed
    assert image[np.round(landmarks[12][1]).astype(int), np.round(landmarks[12][0]).astype(int)].any()
