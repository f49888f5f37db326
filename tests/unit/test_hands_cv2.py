"""One ``cv2`` after ``make install``: mediapipe requires ``opencv-contrib-python``, which installs
into the same ``cv2`` folder as ``opencv-python-headless`` would, so the project depends on contrib
alone (docs/hands.md, "The cv2 decision"). Checked here: one distribution owns ``cv2``, every
``cv2`` name the project's code uses exists, and the calls each stage makes run."""

from __future__ import annotations

import ast
import importlib.metadata
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("operator_station", "robot_site", "shared", "experiment", "recording", "tests")


def test_exactly_one_installed_distribution_owns_cv2():
    owners = sorted({dist.metadata["Name"] for dist in importlib.metadata.distributions()
                     if any(str(f) == "cv2/__init__.py" for f in (dist.files or ()))})
    assert owners == ["opencv-contrib-python"], owners
    assert cv2.__version__ == importlib.metadata.version("opencv-contrib-python").rsplit(".", 1)[0]


def _cv2_names() -> set[str]:
    names = set()
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "cv2":
                    names.add(node.attr)
    return names


def test_every_cv2_name_the_project_uses_exists():
    names = _cv2_names()
    assert {"CamShift", "calcBackProject", "solvePnP", "VideoCapture", "imencode"} <= names  # the walk found them
    assert sorted(n for n in names if not hasattr(cv2, n)) == []


def test_the_stages_cv2_calls_run(tmp_path):
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (480, 640, 3), np.uint8)
    cv2.rectangle(image, (200, 150), (320, 300), (0, 200, 255), cv2.FILLED)
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    mask = cv2.inRange(hsv, (18, 90, 50), (38, 255, 255))
    hist = cv2.calcHist([hsv], [0], mask, [30], [0, 180])
    cv2.normalize(hist, hist, 0, 255, cv2.NORM_MINMAX)
    back = cv2.calcBackProject([hsv], [0], hist, [0, 180], 1)
    box, window = cv2.CamShift(back, (190, 140, 140, 170), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 10, 1))
    assert abs(box[0][0] - 260) < 20 and abs(box[0][1] - 225) < 20  # the tracker finds the patch
    ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok and cv2.imdecode(jpeg, cv2.IMREAD_COLOR).shape == image.shape
    assert cv2.applyColorMap(mask, cv2.COLORMAP_TURBO).shape == image.shape
    writer = cv2.VideoWriter(str(tmp_path / "v.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30, (640, 480))
    for _ in range(3):
        writer.write(image)
    writer.release()
    capture = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    assert capture.isOpened() and capture.get(cv2.CAP_PROP_FPS) == 30 and capture.read()[0]
    capture.release()
    obj = rng.normal(0, 0.05, (21, 3)) + [0, 0, 0.6]
    K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    px = (obj[:, :2] / obj[:, 2:]) * 525.0 + [319.5, 239.5]
    ok, rvec, tvec = cv2.solvePnP(obj - [0, 0, 0.6], px, K, None, flags=cv2.SOLVEPNP_SQPNP)
    assert ok and np.allclose(tvec.ravel(), [0, 0, 0.6], atol=1e-6)
