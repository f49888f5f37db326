"""Helpers for the operator page's tests in Chromium (tests/process/test_view.py): the site's state as
the test reads it from Zenoh, and the page's text and images as WebDriver gets them."""

from __future__ import annotations

import threading

import cv2
import numpy as np

from shared import keys, messages


class StateWatcher:
    """The site's latest RobotState, and the mode of its recent ones, read from Zenoh by the test itself."""

    def __init__(self, zs, robot: str = "arm0"):
        self.lock = threading.Lock()
        self.state: messages.RobotState | None = None
        self.modes: dict[int, str] = {}  # seq → mode of the last 10 s of states at 50 Hz
        self.sub = zs.declare_subscriber(keys.state(robot), self._on_state)

    def _on_state(self, sample) -> None:
        state = messages.decode(sample.payload.to_bytes(), messages.RobotState)
        with self.lock:
            self.state = state
            self.modes[state.seq] = state.mode
            while len(self.modes) > 500:
                del self.modes[next(iter(self.modes))]

    @property
    def mode(self) -> str | None:
        with self.lock:
            return None if self.state is None else self.state.mode

    def mode_of(self, seq: int) -> str | None:
        with self.lock:
            return self.modes.get(seq)

    @property
    def at_rest(self) -> bool:
        """No joint turning faster than 1e-6 rad/s (a stopped arm's joints drift by 1e-15 rad/s)."""
        with self.lock:
            return self.state is not None and max(map(abs, self.state.dq_rad_s)) < 1e-6


def decode_png(png: bytes) -> np.ndarray:
    """A screenshot as a float BGR array."""
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(float)


def change(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute difference of two images of the same element (grey levels, 0-255)."""
    assert a.shape == b.shape, f"the element changed size: {a.shape} → {b.shape}"
    return float(np.abs(a - b).mean())


def page_text(browser, element_id: str) -> str:
    """An element's text as shown, in one WebDriver call (``find_element(...).text`` is two: each
    waits its turn on the page's main thread, which the 3D view keeps busy while the arm moves)."""
    return browser.execute_script("return document.getElementById(arguments[0]).innerText", element_id)


def canvas(browser) -> np.ndarray:
    return decode_png(browser.find_element("css selector", "#scene3d canvas").screenshot_as_png)


def drawn(shot: np.ndarray) -> float:
    """Share of the canvas that is not its background colour (#1c2026)."""
    return float((np.abs(shot - (0x26, 0x20, 0x1C)).sum(axis=2) > 30).mean())


def page_only_from_the_station(browser, port: int) -> None:
    """Everything the page loaded came from the station, and the internet is out of reach."""
    urls = browser.execute_script("return performance.getEntriesByType('resource').map((e) => e.name)")
    assert any(u.endswith("/static/vendor/three/three.core.js") for u in urls)
    assert all(u.startswith(f"http://127.0.0.1:{port}/") or u.startswith(f"ws://127.0.0.1:{port}/") for u in urls), urls
    outside = browser.execute_async_script(
        "const done = arguments[0]; fetch('https://unpkg.com/three').then(() => done('reached'), (e) => done(String(e)))")
    assert outside != "reached" and "Failed to fetch" in outside
