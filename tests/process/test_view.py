"""The operator view (``operator_station.view``): served by aiohttp, watched in a real headless
Chromium (selenium), with a real router, site and station as subprocesses. The browser reaches
nothing but loopback (a dead proxy and a resolver that finds no name): the page, three.js
included, must come from the station alone."""

from __future__ import annotations

import asyncio
import json
import logging
import re
import shutil
import socket
import threading
import time

import aiohttp
import cv2
import numpy as np
import pytest

from experiment.processes import Process, Router, free_port, wait_for_port
from operator_station.cli import main
from operator_station.config import StationConfig
from operator_station.pipeline import StationPipeline
from operator_station.config import ViewConfig
from operator_station.sim.source import SyntheticSource
from operator_station.view.address import parse_address
from operator_station.view.remote_site import RemoteSite
from operator_station.view.render import render
from operator_station.view.server import OperatorView, open_view
from operator_station.view.speed import SpeedMeter
from robot_site.config import EECameraConfig
from robot_site.kinematics.loader import load_robot
from robot_site.model_server import describe
from shared import keys, messages, session
from tests.support.page import (StateWatcher, canvas, change, decode_png, drawn, page_only_from_the_station,
                                page_text)
from tests.support.site import write_urdf_arm

try:
    from selenium.webdriver import ActionChains
except ImportError:  # the Chromium tests are skipped without selenium too
    ActionChains = None

CHROMIUM, CHROMEDRIVER = shutil.which("chromium"), shutil.which("chromedriver")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None or CHROMEDRIVER is None or ActionChains is None,
    reason="needs Debian's chromium and chromium-driver (apt-get install chromium chromium-driver) and the "
           "selenium package (pip install -e '.[test]')")
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--window-size=1280,1000",
                  # no network but the station's: every name unresolvable, every non-loopback URL to a dead proxy
                  "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1", "--proxy-server=http://127.0.0.1:9")
#: how long the page may take to show something (s): under load every WebDriver call on this page
#: has taken 1-2 s, so a few seconds allowed only two or three looks
PAGE_WAIT_S = 20.0
VIEWPORT = {"width": 1280, "height": 800, "deviceScaleFactor": 1, "mobile": False}


def test_address_argument():
    assert parse_address("127.0.0.1:8080") == ("127.0.0.1", 8080)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for bad in ("8080", "host:", ":80", "h:99999", "h:-1"):
        with pytest.raises(Exception, match="expected HOST:PORT"):
            parse_address(bad)
    with pytest.raises(SystemExit) as exc:
        main(["--view", "nowhere", "--no-publish"])
    assert exc.value.code == 2


def test_port_in_use_disables_the_view_not_the_station(caplog):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert open_view(("127.0.0.1", port), None, "arm0", StationConfig().camera.color) is None
        assert f"operator view disabled: cannot listen on 127.0.0.1:{port}" in caplog.text
        caplog.clear()
        with caplog.at_level(logging.INFO):
            assert main(["--source", "synthetic:wave", "--fast", "--frames", "5", "--no-publish",
                         "--view", f"127.0.0.1:{port}"]) == 0
    assert "operator view disabled" in caplog.text and "done (5 frames done)" in caplog.text


def test_speed_meter_is_the_secant_over_its_window():
    meter = SpeedMeter(window_s=0.2)
    speeds = [meter.update(i / 30, (0.5 * i / 30, 0.0, 1.0)) for i in range(20)]
    assert speeds[0] is None and speeds[-1] == pytest.approx(0.5)
    span_s = meter.samples[-1][0] - meter.samples[0][0]
    assert 0.2 - 1e-9 <= span_s < 0.2 + 1 / 30  # the shortest span of at least the window
    assert meter.update(0.1, (0.0, 0.0, 1.0)) is None  # time went back: start again


def _frames(n: int):
    config = StationConfig()
    source, pipeline = SyntheticSource("wave", seed=1), StationPipeline(config)
    return [(frame, pipeline.process(frame)) for frame in (source.read() for _ in range(n))]


async def _watch(url: str, seconds: float, kind: str | None = None) -> tuple[list[bytes], list[dict]]:
    """A browser-less client: the JPEGs and statuses received in ``seconds``."""
    jpegs, statuses = [], []
    async with aiohttp.ClientSession() as client, client.ws_connect(url + "ws") as ws:
        await ws.send_str("not json")  # ignored
        if kind is not None:
            await ws.send_str(json.dumps({"type": "view", "kind": kind}))
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                msg = await ws.receive(timeout=left)
            except asyncio.TimeoutError:
                break
            if msg.type == aiohttp.WSMsgType.BINARY:
                jpegs.append(msg.data)
            elif msg.type == aiohttp.WSMsgType.TEXT:
                statuses.append(json.loads(msg.data))
    return jpegs, statuses


def test_encoder_keeps_only_the_newest_frame_at_most_15_fps():
    """Frames offered at 100 Hz: at most 15 per second are encoded, the rest dropped; the
    depth toggle switches that client to the colourised depth image."""
    pairs = _frames(12)
    intr = StationConfig().camera.color
    view = OperatorView("127.0.0.1", 0, None, "arm0", intr, ViewConfig(max_fps=15.0))
    assert view.start()
    stop = threading.Event()

    def feed():
        i = 0
        while not stop.is_set():
            view(*pairs[i % len(pairs)])
            i += 1
            time.sleep(0.01)

    feeder = threading.Thread(target=feed)
    feeder.start()
    try:
        colour, statuses = asyncio.run(_watch(view.url, 2.0))
        depth, _ = asyncio.run(_watch(view.url, 1.0, kind="depth"))
    finally:
        stop.set()
        feeder.join()
        view.close()
    assert 10 <= len(colour) <= 15 * 2.0 + 2
    assert view.frames_in >= 150 and view.frames_dropped >= 0.7 * view.frames_in
    last = statuses[-1]
    assert last["link"] == "none" and "camera only" in last["note"] and last["robot"] is None
    assert last["hand"]["tracking"] and last["view"]["max_fps"] == 15.0

    def nearest_kind(jpeg: bytes) -> str:
        image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR).astype(float)
        errors = {kind: min(np.abs(image - render(f, e, kind, intr, view.config)).mean() for f, e in pairs)
                  for kind in ("color", "depth")}
        return min(errors, key=errors.get)

    assert nearest_kind(colour[-1]) == "color" and nearest_kind(depth[-1]) == "depth"


def _state(mode: str, seq: int, x_m: float) -> messages.RobotState:
    return messages.RobotState(seq=seq, t=time.time(), mode=mode, reason="test", q_rad=(0.0,) * 6,
                               dq_rad_s=(0.0,) * 6, ee_position_m=(x_m, 0.0, 0.5),
                               ee_orientation_wxyz=(1.0, 0.0, 0.0, 0.0), distance_m=0.3, amt_scale=0.8,
                               gripper_closed=True, hand_age_s=0.02, overruns=0, rejected=0,
                               min_distance_m=0.034, closest_pair="link_2–table",
                               slowed=(messages.SlowDown.COLLISION, messages.SlowDown.JOINT_LIMIT))


def test_telemetry_bad_payloads_dropped_and_link_timeout(router_endpoint):
    zs = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
    view = OperatorView("127.0.0.1", 0, zs, "arm3", StationConfig().camera.color, ViewConfig(link_timeout_s=0.3))
    try:
        assert view.start()
        pub = zs.declare_publisher(keys.state("arm3"))
        time.sleep(0.3)
        pub.put(b"\x93garbage")
        pub.put(messages.HandSample(seq=1, t=time.time(), t_capture=time.time(), frame=0, tracking=True,
                                    position_m=(0, 0, 1), orientation_wxyz=(1, 0, 0, 0), grip_closed=False,
                                    aperture_m=0.05, markers_m=((0, 0, 1),) * 3).encode())  # wrong type
        for i in range(6):
            pub.put(_state("TRACK", i, 0.01 * i).encode())
            time.sleep(0.02)
        time.sleep(0.2)
        status = view.status()
        assert status["states_rejected"] == 2 and status["states_received"] == 6
        assert status["link"] == "up" and status["robot"]["mode"] == "TRACK"
        assert status["robot"]["amt_scale"] == 0.8 and status["robot"]["gripper_closed"] is True
        assert status["robot"]["min_distance_m"] == 0.034 and status["robot"]["closest_pair"] == "link_2–table"
        assert status["robot"]["slowed"] == ["collision", "joint_limit"]
        assert 0.2 < status["robot"]["ee_speed_m_s"] < 0.8  # 1 cm per ~20-25 ms
        time.sleep(0.4)
        assert view.status()["link"] == "down"
        pub.undeclare()
    finally:
        view.close()
        zs.close()


def test_remote_site_shows_only_valid_models_scenes_and_frames(router_endpoint):
    """What the page's 3D view and EE image get: bad payloads dropped and counted, the rest pushed."""
    site, station = (session.open_session(session.ZenohSettings(connect=[router_endpoint])) for _ in range(2))
    pushed, lock = [], threading.Lock()

    def push(slot, value):
        with lock:
            pushed.append((slot, value))

    def slots():
        with lock:
            return [slot for slot, _ in pushed]

    answer = [b"\x93garbage"]
    queryable = site.declare_queryable(keys.model("arm4"), lambda q: q.reply(keys.model("arm4"), answer[0]))
    remote = RemoteSite(station, "arm4", push, retry_s=0.3)
    try:
        camera, scene = site.declare_publisher(keys.camera("arm4", "ee")), site.declare_publisher(keys.scene("arm4"))
        time.sleep(0.5)
        ok, jpeg = cv2.imencode(".jpg", np.full((24, 32), 128, np.uint8))
        meta = messages.CameraFrame(seq=0, t=time.time(), t_capture=time.time(), width_px=32, height_px=24, quality=80)
        camera.put(b"not a jpeg", attachment=meta.encode())
        camera.put(jpeg.tobytes())  # no attachment
        camera.put(jpeg.tobytes(), attachment=b"junk")
        scene.put(b"junk")
        scene.put(messages.SceneState(seq=1, t=time.time(), ee_position_m=(0.4, 0, 0.3), ee_orientation_wxyz=(1, 0, 0, 0),
                                      gripper_closed=False, grasped=False, block_position_m=(0.4, 0.1, 0.025),
                                      block_yaw_rad=0.2, block_size_m=(0.18, 0.09, 0.05),
                                      target_position_m=(0.45, -0.1, 0.0), target_yaw_rad=0.0).encode())
        camera.put(jpeg.tobytes(), attachment=meta.encode())
        _until(lambda: "ee" in slots() and "scene" in slots() and remote.rejected["model"] >= 1, 5, "frame, scene, bad model")
        assert remote.rejected["camera frame"] == 3 and remote.rejected["scene"] == 1 and remote.ee_frames == 1
        assert "model" not in slots() and remote.description is None
        (text, data), = [v for slot, v in pushed if slot == "ee"]
        assert data == jpeg.tobytes() and json.loads(text)["width_px"] == 32
        answer[0] = describe(load_robot("puma560"), "arm4", EECameraConfig()).encode()
        _until(lambda: "model" in slots(), 5, "the description after the site answered properly")
        model = json.loads([v for slot, v in pushed if slot == "model"][0])
        assert model["type"] == "model" and model["name"] == "puma560" and len(model["joints"]) == 6
        assert set(remote.latest()) == {"ee", "scene", "model"}
    finally:
        remote.close()
        queryable.undeclare()
        site.close()
        station.close()


# ---------------------------------------------------------------------------
# The page in a real browser, against a real site
# ---------------------------------------------------------------------------
def _until(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if value := predicate():
            return value
        time.sleep(0.1)
    raise AssertionError(f"not within {timeout_s:.0f} s: {what}")


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    """One Chromium for the module's page tests (each loads its own station's page): its start
    takes seconds on a loaded machine."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (*CHROMIUM_FLAGS, f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    # the page loads three.js (1 MB of modules) and starts WebGL in software: on a loaded 2-core
    # machine that has taken longer than 20 s
    driver.set_page_load_timeout(60)
    driver.execute_cdp_cmd("Emulation.setDeviceMetricsOverride", VIEWPORT)  # the layout's target size
    try:
        yield driver
    finally:
        driver.quit()


@needs_chromium
@pytest.mark.slow
def test_page_in_chromium_shows_the_site_and_e_stops_it(tmp_path, browser):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    view_port = free_port()
    with Router(listen=[endpoint], log_file=tmp_path / "router.log"):
        zs = session.open_session(session.ZenohSettings(connect=[endpoint]))
        site = Process("hmi-site", ["--connect", endpoint], log_file=tmp_path / "site.log")
        station = Process("hmi-station", ["--source", "synthetic:wave", "--duration", "300", "--view", f"127.0.0.1:{view_port}",
                                          "--connect", endpoint], log_file=tmp_path / "station.log")
        watcher = StateWatcher(zs)
        try:
            site.start()
            station.start()
            wait_for_port(view_port, timeout_s=20.0)
            browser.get(f"http://127.0.0.1:{view_port}/")
            assert browser.title == "HMI operator view"
            text = lambda element_id: page_text(browser, element_id)  # noqa: E731
            script = browser.execute_script
            camera = browser.find_element("id", "camera")
            _until(lambda: script("return arguments[0].naturalWidth", camera) == 640, PAGE_WAIT_S,
                   "a camera frame on the page")
            first = decode_png(camera.screenshot_as_png)
            assert first.shape[1] >= 300
            _until(lambda: change(first, decode_png(camera.screenshot_as_png)) > 0.5, PAGE_WAIT_S, "the camera image changing")
            # the whole page fits 1280 × 800
            assert script("return [innerWidth, innerHeight]") == [1280, 800]
            assert script("return [document.documentElement.scrollWidth, document.documentElement.scrollHeight]") \
                == [1280, 800], "the page does not fit 1280 × 800"

            # the mode shown is the site's (the site tracks the synthetic hand)
            _until(lambda: watcher.mode == "TRACK", 20, f"the site in TRACK (last mode {watcher.mode})")
            _until(lambda: text("mode") == watcher.mode, PAGE_WAIT_S, "the page showing the site's mode")
            assert text("link") == "LINK UP" and text("tracking") == "TRACKING"
            assert float(text("amt-scale")) > 0
            # the collision model's nearest pair and why the arm is slowed, from the site's telemetry
            _until(lambda: re.fullmatch(r"-?\d+ mm \S+–\S+", text("clearance")), PAGE_WAIT_S,
                   f"the nearest pair on the page (shown: {text('clearance')!r})")
            assert text("slowed") in ("no", "collision", "singularity", "joint limit", "workspace") or "," in text("slowed")

            # the 3D view: the arm from the site's description, moving with its joint positions
            _until(lambda: script("return window.hmi3d.model") == "grb3016", PAGE_WAIT_S, "the 3D view built from hmi/arm0/model")
            assert script("return window.hmi3d.error") is None
            assert text("scene3d-label").startswith("grb3016 (DH, nominal estimate) · ")

            def label_shows_the_sites_mode() -> bool:
                # the mode of the pose the page shows, as the site reported it: under load the site goes
                # from TRACK to HOLD and back every second, faster than the page can be asked
                label, seq = script("return [document.getElementById('scene3d-label').textContent, window.hmiSite.pose.seq]")
                return f" · {watcher.mode_of(seq)} · " in label

            _until(label_shows_the_sites_mode, PAGE_WAIT_S, "the site's mode on the 3D view")
            _until(lambda: watcher.mode == "TRACK", 20, f"the site in TRACK (last mode {watcher.mode})")
            poses, counted_from = script("return window.hmi3d.poses"), time.monotonic()
            moving = canvas(browser)
            assert drawn(moving) > 0.2, "the 3D canvas is (nearly) empty"
            time.sleep(max(0.0, 0.8 - (time.monotonic() - counted_from)))
            assert script("return window.hmi3d.poses") >= poses + 10, "fewer poses than the 50 Hz telemetry"
            _until(lambda: change(moving, canvas(browser)) > 0.2, PAGE_WAIT_S, "the 3D view changing as the arm moves")

            # the EE camera image updates and shows its age
            ee = browser.find_element("id", "ee-camera")
            _until(lambda: script("return arguments[0].naturalWidth", ee) == 320, PAGE_WAIT_S, "an EE camera frame")
            src = ee.get_attribute("src")
            _until(lambda: ee.get_attribute("src") != src, PAGE_WAIT_S, "a new EE camera frame")
            assert re.search(r"EE camera · age \d+ ms · \d+\.\d fps", text("ee-caption")), text("ee-caption")
            fps = float(re.search(r"(\d+\.\d) fps", text("ee-caption")).group(1))
            assert 3.0 <= fps <= 15.0 * 1.1

            browser.find_element("id", "estop").click()
            _until(lambda: watcher.mode == "ESTOP", PAGE_WAIT_S, f"the site in ESTOP (mode {watcher.mode})")
            _until(lambda: text("mode") == "ESTOP", PAGE_WAIT_S, "the page showing ESTOP")
            assert "station-view" in text("reason")
            # the site says the arm stands and the page has its resting pose: then 0.8 s of poses at 50 Hz
            # change nothing on the view
            _until(lambda: watcher.at_rest, PAGE_WAIT_S, "the arm at rest after its jerk-limited stop")
            rest = watcher.state.seq
            _until(lambda: script("return window.hmiSite.pose.seq") >= rest, PAGE_WAIT_S, "the page at the arm's rest")
            poses = script("return window.hmi3d.poses")
            still = [canvas(browser)]
            _until(lambda: script("return window.hmi3d.poses") >= poses + 40, PAGE_WAIT_S, "0.8 s of poses at rest")
            still.append(canvas(browser))
            assert change(*still) < 0.05, "the 3D view changed while the arm stood still"
            browser.save_screenshot(str(tmp_path / "estop.png"))
            # mouse orbit moves the view; reset view brings it back (the arm still stands). Each is looked
            # for until it shows: a loaded page draws it late
            ActionChains(browser).drag_and_drop_by_offset(browser.find_element("css selector", "#scene3d canvas"),
                                                          120, 40).perform()
            _until(lambda: change(canvas(browser), still[1]) > 0.5, PAGE_WAIT_S, "the drag orbiting the view")
            browser.find_element("id", "reset-view").click()
            _until(lambda: change(canvas(browser), still[1]) < 0.05, PAGE_WAIT_S, "reset view restoring the view")
            browser.find_element("id", "release").click()
            _until(lambda: text("estop-result").startswith("release"), PAGE_WAIT_S,
                   f"the page sending the release (page says {text('estop-result')!r})")
            _until(lambda: watcher.mode in ("HOLD", "TRACK"), PAGE_WAIT_S, f"the site released (mode {watcher.mode})")
            _until(lambda: text("mode") in ("HOLD", "TRACK") and text("mode") == watcher.mode, PAGE_WAIT_S,
                   "the page showing HOLD/TRACK")

            page_only_from_the_station(browser, view_port)  # needs only the loaded page
            assert site.alive()  # the station's scenario lasts 300 s: still streaming on a slow machine
            assert station.stop() == 0, "the station did not stop cleanly with a browser connected"
        finally:
            station.stop()
            site.stop()
            watcher.sub.undeclare()
            zs.close()
    log = (tmp_path / "station.log").read_text()
    assert "operator view on http://127.0.0.1:" in log and "e-stop ENGAGE published" in log
    assert "description of grb3016 (dh, 6 joints)" in log


@needs_chromium
@pytest.mark.slow
@pytest.mark.parametrize("robot", ["puma560", "urdf"])
def test_page_draws_other_arms(robot, tmp_path, browser):
    """The PUMA 560 (DH) and a URDF arm (one joint axis not along x, y or z, primitive visuals) on the 3D view."""
    model = ["--model", robot]
    if robot == "urdf":
        urdf, limits = write_urdf_arm(tmp_path)
        model = ["--model", str(urdf), "--limits", str(limits)]
    endpoint, view_port = f"tcp/127.0.0.1:{free_port()}", free_port()
    with Router(listen=[endpoint], log_file=tmp_path / "router.log"):
        site = Process("hmi-site", ["--connect", endpoint, *model], log_file=tmp_path / "site.log")
        station = Process("hmi-station", ["--source", "synthetic:wave", "--duration", "300", "--view", f"127.0.0.1:{view_port}",
                                          "--connect", endpoint], log_file=tmp_path / "station.log")
        try:
            site.start()
            station.start()
            wait_for_port(view_port, timeout_s=20.0)
            browser.get(f"http://127.0.0.1:{view_port}/")
            name = "urdf_arm" if robot == "urdf" else robot
            _until(lambda: browser.execute_script("return window.hmi3d.model") == name, PAGE_WAIT_S, f"{name} on the 3D view")
            _until(lambda: browser.execute_script("return window.hmi3d.poses") > 10, PAGE_WAIT_S, "poses from the telemetry")
            label = page_text(browser, "scene3d-label")
            assert label.startswith(f"{name} ({'URDF' if robot == 'urdf' else 'DH'})")
            assert drawn(canvas(browser)) > 0.2
            # the URDF's <visual> box, cylinder and sphere are drawn (its mesh file is not)
            assert browser.execute_script("return window.hmi3d.visuals") == (3 if robot == "urdf" else 0)
        finally:
            station.stop()
            site.stop()
