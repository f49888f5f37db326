"""``hmi-station``: the operator station process.

Reads frames from a source, runs the pipeline on each (``--tracker glove``: CamShift → markers →
filter → pose → gripper; ``--tracker hands``: MediaPipe's hand landmarks → palm pose → filter →
pinch) and publishes one ``HandSample`` per frame on ``hmi/<robot>/hand`` with a
liveliness token, at the source's rate (30 Hz for the Kinect and, unless ``--fast``,
for synthetic and replayed sources). ``--record DIR`` also writes the source's frames as a
fakenect directory, ``--record FILE.db3`` as a RealSense SDK recording (a live RealSense records
its own streams), ``--jsonl FILE`` each frame's estimate. A RealSense source's colour intrinsics
replace the configured ones unless ``[camera.color]`` differs from the built-in defaults. Exit status: 0 done, 2 bad
arguments, configuration or source, or a tracker that cannot run (``hands`` without MediaPipe or its model: said
before anything opens), 1 no router answered within ``--router-timeout-s`` (default 30 s; logged every 5 s
while waiting; SIGINT/SIGTERM end the wait at once, exit 0). A Kinect or RealSense that goes away mid-stream does not end the station:
it is logged, ``tracking = false`` is published and the camera is reopened with back-off
(:mod:`operator_station.cameras.retrying`). ``--calibrate OUT.toml`` learns the glove's and
markers' colour thresholds from a few seconds of frames instead of publishing
(:mod:`operator_station.calibration`).

This module parses the arguments and wires the parts: the loop is
:meth:`operator_station.runner.StationRunner.run`, and anything that wants each (frame,
estimate) — a recorder, a JSONL writer, the publisher, an operator view — is a consumer added
to the runner.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from pathlib import Path

import numpy as np

from operator_station import calibration
from operator_station.cameras.base import FrameSource, SourceError
from operator_station.cameras.factory import COLOUR_ONLY, OPERATOR_SPEC, SPEC_FORMS, needs_session, open_source
from operator_station.cameras.realsense import RECORDING_SUFFIX
from operator_station.cameras.recorder import Recorder, RecorderError
from operator_station.cameras.retrying import LIVE_SOURCES, NotTrackingReporter, RetryingSource
from operator_station.config import FILTER_KINDS, CameraIntrinsics, StationConfig, TrackerKind
from operator_station.estimate import to_message
from operator_station.jsonl import JsonlWriter
from operator_station.pipeline import StationPipeline
from operator_station.publisher import HandPublisher
from operator_station.runner import StationRunner
from operator_station.trackers.factory import tracker_problem
from operator_station.trackers.hands.config import Handedness
from operator_station.trackers.hands.model import MODEL_PATH
from operator_station.view.address import DEFAULT_ADDRESS as DEFAULT_VIEW
from operator_station.view.address import parse_address
from shared import config as shared_config
from shared import keys
from shared import session as zsession
from shared.logs import setup_logging

log = logging.getLogger("hmi.station")

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "deploy" / "station.toml"
CAPTURE_S = 3.0  # --calibrate: seconds of frames
LEAD_S = 3.0     # --calibrate with a live camera: seconds to bring the hand into the box first


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hmi-station",
        description="Operator station: tracks the glove in RGB-D frames (--tracker glove) or a bare hand in "
                    "colour or RGB-D frames (--tracker hands) and publishes the hand pose and gripper command "
                    "(HandSample) for a robot over Zenoh.")
    zsession.add_arguments(p, config_flag="--zenoh-config", give_up_flag=True)
    p.add_argument("--source", default="kinect",
                   help=f"frame source: {', '.join(SPEC_FORMS)} (scenarios: wave, occlusion, and operator: "
                        "the simulated operator doing the pick-and-place task, watching hmi/<robot>/scene; "
                        "webcam and video have no depth and need --tracker hands; default: kinect)")
    p.add_argument("--tracker", choices=tuple(TrackerKind), default=None,
                   help="glove: CamShift on the yellow glove and its markers (the paper's); hands: a bare hand by "
                        "MediaPipe's hand landmarks, from any source (default: config, glove)")
    p.add_argument("--hand", choices=tuple(Handedness), default=None,
                   help="--tracker hands: which of your hands to follow (default: config, any)")
    p.add_argument("--hand-model", metavar="FILE.task", default=None,
                   help=f"--tracker hands: a MediaPipe hand-landmarker bundle, a zip stored without compression "
                        f"holding hand_detector.tflite and hand_landmarks_detector.tflite, as Google's "
                        f"hand_landmarker.task is (default: {MODEL_PATH}, which make install builds)")
    p.add_argument("--operator-log", metavar="FILE", default=None,
                   help=f"with --source {OPERATOR_SPEC}: write the operator's log (corrections, phases) as JSON")
    p.add_argument("--robot", default=None, help=f"robot id: keys hmi/<robot>/… (default: {keys.DEFAULT_ROBOT})")
    p.add_argument("--frames", type=int, default=None, metavar="N", help="stop after N frames")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds of capture time (a synthetic scenario then lasts S s, "
                        "instead of its own 30 s)")
    p.add_argument("--seed", type=int, default=0, help="seed of a synthetic source and of the particle filter")
    p.add_argument("--filter", choices=FILTER_KINDS, default=None,
                   help="marker filter: pf particle filter, kf Kalman baseline, none raw (default: config, pf)")
    p.add_argument("--config", dest="station_config", metavar="TOML", default=None,
                   help=f"station configuration (default: {DEFAULT_CONFIG} if present, else built-in defaults)")
    p.add_argument("--record", metavar="DIR|FILE.db3", default=None,
                   help="also write the source's frames: to DIR as a fakenect recording (+ truth.jsonl), or to "
                        "FILE.db3 as a RealSense SDK recording (+ FILE.db3.truth.jsonl; a live realsense source "
                        "records its own streams)")
    p.add_argument("--jsonl", metavar="FILE", default=None,
                   help="write each frame's estimate as a JSON line to FILE")
    p.add_argument("--calibrate", metavar="OUT.toml", default=None,
                   help="learn the colour thresholds of your glove and light instead of publishing: hold the gloved "
                        "hand, markers towards the camera, in the box drawn on the operator view, opening and "
                        f"pinching, for --duration s (default {CAPTURE_S:g}; a live camera first waits {LEAD_S:g} s); "
                        "writes OUT.toml (the --config file with [tracker.glove], [markers.palm], [markers.tips] "
                        "replaced; load it with --config OUT.toml) and OUT.masks.png. A bad capture writes nothing "
                        "(exit 2, with the reason)")
    p.add_argument("--no-publish", action="store_true", help="run without Zenoh (no session, nothing published)")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--view", nargs="?", metavar="HOST:PORT", type=parse_address, default=DEFAULT_VIEW,
                      const=parse_address(DEFAULT_VIEW),
                      help=f"serve the operator view (live annotated image, robot state, E-stop) on HOST:PORT "
                           f"(default: on, {DEFAULT_VIEW}); a port in use only disables the view")
    view.add_argument("--no-view", dest="view", action="store_const", const=None, help="no operator view")
    p.add_argument("--fast", "--no-realtime", dest="fast", action="store_true",
                   help="synthetic and recorded sources (replay, realsense-file, video): every frame as fast as "
                        "possible instead of at the recorded rate")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    return p


def _fail(message: str) -> int:
    log.error("%s", message)
    return 2


def _open_camera(args: argparse.Namespace, config: StationConfig, sdk_records: bool,
                 stop: threading.Event) -> FrameSource:
    """The source of ``--source`` (not the simulated operator: it needs the session); a live camera
    is wrapped to be retried. A stream's own intrinsics replace the default ones in ``config``."""
    record_to = [args.record] if sdk_records else []

    def reopen() -> FrameSource:
        # a live RealSense records from its first opening only: a reopening must not overwrite it
        return open_source(args.source, config, seed=args.seed, realtime=not args.fast,
                           record_to=record_to.pop() if record_to else None, duration_s=args.duration)

    # a live camera that goes away is reported (tracking = false) and retried with back-off
    source = RetryingSource(reopen, stop) if args.source.partition(":")[0] in LIVE_SOURCES else reopen()
    stream_intrinsics = getattr(getattr(source, "source", source), "intrinsics", None)
    if stream_intrinsics is not None and config.camera.color == CameraIntrinsics():
        config.camera.color = config.camera.depth = stream_intrinsics
    return source


def _open_recorder(path: str, config: StationConfig) -> Recorder:
    if path.endswith(RECORDING_SUFFIX):
        from operator_station.cameras.realsense import RealSenseRecorder

        return RealSenseRecorder(path, config.camera)
    return Recorder(path, config.camera)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    if args.frames is not None and args.frames < 1:
        parser.error("--frames must be ≥ 1")
    if args.duration is not None and not args.duration > 0:
        parser.error("--duration must be > 0")
    config_path = args.station_config or (str(DEFAULT_CONFIG) if DEFAULT_CONFIG.is_file() else None)
    try:
        config = shared_config.load(StationConfig, config_path, {
            "robot": args.robot, "filter.kind": args.filter, "filter.seed": args.seed, "tracker.kind": args.tracker,
            "tracker.hands.hand": args.hand, "tracker.hands.model": args.hand_model})
    except shared_config.ConfigError as exc:
        return _fail(f"bad configuration: {exc}")
    if (problem := tracker_problem(config)) is not None:
        return _fail(problem)
    kind, _, arg = args.source.partition(":")
    if kind in COLOUR_ONLY and arg:  # a bare "webcam" is a bad source spec, said when it is opened
        if config.tracker.kind != TrackerKind.HANDS:
            parser.error(f"--source {args.source} has no depth: the glove tracker needs it; use --tracker hands")
        if args.record or args.calibrate:
            parser.error(f"--source {args.source}: --record and --calibrate need an RGB-D source")
    settings = None
    if args.calibrate:
        if needs_session(args.source):
            parser.error(f"--calibrate needs a camera, a recording or a synthetic scenario, not {args.source}")
        if (problem := calibration.output_problem(args.calibrate)) is not None:
            return _fail(problem)
    elif not args.no_publish:
        try:
            settings = zsession.settings_from_args(args)
        except ValueError as exc:
            return _fail(f"bad connection settings: {exc}")

    sdk_records = args.source.partition(":")[0] == "realsense" and bool(args.record) \
        and args.record.endswith(RECORDING_SUFFIX)
    if needs_session(args.source) and settings is None:
        parser.error(f"--source {args.source} watches the remote scene over Zenoh: it cannot run with --no-publish")
    if args.operator_log:
        if args.source != OPERATOR_SPEC:
            parser.error(f"--operator-log goes with --source {OPERATOR_SPEC}")
        try:  # refused now, not after the run
            Path(args.operator_log).touch()
        except OSError as exc:
            return _fail(f"--operator-log {args.operator_log}: {exc.strerror}")
    capture, duration_s = None, args.duration
    with StationRunner() as runner:
        try:
            if args.calibrate:
                lead_s = LEAD_S if args.source.partition(":")[0] in LIVE_SOURCES else 0.0
                capture = calibration.CalibrationCapture(lead_s)
                runner.add(capture)
                duration_s = lead_s + (args.duration or CAPTURE_S)
            # everything that can be refused is opened before Zenoh (a client waits for its router)
            source = None if needs_session(args.source) else runner.own(_open_camera(args, config, sdk_records,
                                                                                    runner.stop))
            if args.record and not sdk_records:
                recorder = runner.own(_open_recorder(args.record, config))
                runner.add(lambda frame, estimate: recorder.write(frame))
            if args.jsonl:
                try:
                    runner.add(runner.own(JsonlWriter(args.jsonl)))
                except OSError as exc:
                    return _fail(f"--jsonl {args.jsonl}: {exc.strerror}")
            session = None
            if settings is not None:
                try:
                    session = zsession.open_session(settings, runner.stop)
                except zsession.RouterUnreachable as exc:
                    log.error("%s: giving up (--router-timeout-s)", exc)
                    return 1
                except Exception as exc:  # zenoh.ZError and config errors
                    return _fail(f"cannot open the Zenoh session: {exc}")
                if session is None:
                    log.info("stopped before a router answered")
                    return 0
                runner.own(session)
            if source is None:
                source = runner.own(open_source(args.source, config, seed=args.seed, session=session,
                                                operator_log=args.operator_log))
            if session is not None:
                publisher = runner.own(HandPublisher(session, config.robot))
                runner.add(lambda frame, estimate: publisher.publish(to_message(estimate)))
                if isinstance(source, RetryingSource):
                    reporter = NotTrackingReporter(lambda estimate: publisher.publish(to_message(estimate)))
                    runner.add(reporter)
                    source.on_outage.append(reporter.report)
                log.info("publishing HandSample on %s", publisher.key)
            if args.view is not None:
                # imported here, not at the top: aiohttp is a third of the station's start-up, and --no-view needs none
                from operator_station.view.server import open_view

                operator_view = open_view(args.view, session, config.robot, config.camera.color)
                if operator_view is not None:
                    runner.own(operator_view)
                    runner.add(operator_view if capture is None else
                               calibration.showing_box(operator_view, config.camera.color))
            log.info("station for robot %s: source %s, tracker %s, filter %s%s", config.robot, args.source,
                     config.tracker.kind, config.filter.kind,
                     "" if settings is not None else " (calibrating the colours)" if capture else " (not publishing)")
            stats = runner.run(source, runner.own(StationPipeline(config)), args.frames, duration_s)
        except (SourceError, RecorderError) as exc:
            return _fail(str(exc))
    log.info("done (%s): %d frames, tracking in %.1f %%, %d bad frames, pipeline median %.2f ms",
             stats.ended, stats.frames, 100.0 * stats.tracked / max(stats.frames, 1), stats.errors,
             1e3 * float(np.median(stats.pipeline_s)) if stats.pipeline_s else float("nan"))
    return 0 if capture is None else _save_calibration(capture, config, config_path, args)


def _save_calibration(capture: calibration.CalibrationCapture, config: StationConfig, config_path: str | None,
                      args: argparse.Namespace) -> int:
    """``--calibrate``: the thresholds learnt from the captured frames, written; 2 if refused."""
    try:
        learnt = calibration.calibrate(capture.frames, config)
        calibration.save(learnt, args.calibrate, config_path, args.source, config)
    except calibration.CalibrationError as exc:
        return _fail(f"calibration refused: {exc}; nothing written")
    except OSError as exc:
        return _fail(f"--calibrate {args.calibrate}: {exc.strerror}")
    log.info("calibrated from %d of %d frames (glove, palm and both tips found in %.0f %% of them): %s",
             learnt.frames_used, learnt.frames_total, 100 * learnt.detected_fraction, calibration.describe(learnt))
    log.info("wrote %s and its masks %s: use it with hmi-station --config %s", args.calibrate,
             calibration.masks_path(args.calibrate), args.calibrate)
    return 0


if __name__ == "__main__":
    sys.exit(main())
