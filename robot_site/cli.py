"""``hmi-site``: the robot site process. It parses the flags and the configuration and wires the
stages; the cycle itself is :class:`robot_site.control.cycle.SiteCycle`, run by
:class:`robot_site.control.runtime.FixedRateLoop`.

A fixed-rate real-time loop (default 500 Hz) calls :meth:`SiteController.step` with the newest
hand sample from Zenoh (:class:`~robot_site.intake.link.HandLink`), the station's liveliness and any
e-stop; it declares the site's liveliness token ``hmi/<robot>/alive/site`` and publishes
``RobotState`` on ``hmi/<robot>/state`` and, with the simulated driver, ``SceneState`` on
``hmi/<robot>/scene`` (both at ``telemetry_rate_hz``, default 50 Hz). It answers the queryable
``hmi/<robot>/model`` with the robot's description (:mod:`robot_site.model_server`) and streams
the EE camera as JPEG on ``hmi/<robot>/camera/ee`` (:mod:`robot_site.camera.stream`, its own
thread; ``[stream]`` in site.toml, ``--no-camera-stream`` to switch it off). ``--jsonl`` logs the same
telemetry, one JSON object per line (``{"state": {...}, "scene": {...}, "counters": {...}}``);
``counters`` are the site's own: loop cycles, overruns and skipped cycles, payloads received per
key, hand samples accepted, superseded and passed over unexamined, payloads rejected (total and
per reason), driver commands and limit violations. Telemetry also goes out at once on every mode
change (an e-stop shows in the telemetry within one control period).
A control cycle that raises (a bug, a driver's I/O error) latches FAULT: no further command, the
reason in the telemetry and the log; the process keeps running and reporting.

Scheduling (:mod:`robot_site.control.runtime`): cycle k is released at ``t0 + k·T``; a cycle that ends
after the next release is an *overrun*, and a loop a whole period behind skips the lost releases.
The controller's clock is UNIX time that never jumps. SIGINT/SIGTERM (or ``--duration``) end the
loop cleanly; bad arguments or configuration exit 2 (before Zenoh opens), a real arm that cannot
be driven (``--driver franka:HOST``: unreachable, in an error state, outside its limits) exits 1.
No router at start: the site logs so every 5 s and keeps trying for ``--router-timeout-s``
(default 30 s; the arm, already opened, is never commanded meanwhile), then exits 1; SIGINT or
SIGTERM while it waits end it at once (exit 0). Every resource opened here (driver, cameras, the
``--jsonl`` file, Zenoh entities and session) is closed on every way out, in reverse order.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
import threading
from pathlib import Path

from robot_site.camera.stream import open_ee_stream
from robot_site.config import DRIVERS, MAPPINGS, SiteConfig
from robot_site.control.controller import SiteController
from robot_site.control.cycle import SiteCycle
from robot_site.control.runtime import FixedRateLoop, SlewedClock
from robot_site.drivers.base import ArmUnavailable
from robot_site.drivers.sim_config import WORLD_KINDS
from robot_site.intake.link import HandLink
from robot_site.kinematics.loader import available_robots
from robot_site.model_server import ModelServer, describe
from robot_site.site import open_site
from shared import config as cfg
from shared import keys
from shared import session as zsession
from shared.logs import setup_logging
from shared.messages import RobotState, SceneState

log = logging.getLogger("hmi.site")

ZENOH_SUFFIXES = (".json5", ".json")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hmi-site",
        description="Robot site: follows the operator's hand samples from Zenoh with AMT, "
        "damped-least-squares IK and Ruckig jerk-limited joint commands, on a simulated arm and world "
        "or a Franka Research 3 (--driver franka:HOST).",
    )
    p.add_argument("--config", action="append", metavar="FILE", default=[],
                   help="settings file, repeatable: a .toml file is the site's configuration "
                   "(see deploy/site.toml; defaults without one), a .json5/.json file is the Zenoh "
                   "config (same as --zenoh-config)")
    p.add_argument("--robot", default=None, metavar="ID",
                   help=f"robot id on the wire, hmi/<ID>/... (robot.id; default {keys.DEFAULT_ROBOT})")
    p.add_argument("--model", default=None, metavar="NAME|FILE",
                   help=f"arm model: {', '.join(available_robots())}, a robot .toml or a .urdf "
                   "(robot.model; default grb3016)")
    p.add_argument("--limits", default=None, metavar="FILE",
                   help="robot file (no DH columns) overriding a .urdf model's limits, TCP, home or cell, "
                   "which otherwise come from the URDF (robot.limits)")
    p.add_argument("--tcp-frame", default=None, metavar="LINK",
                   help="URDF link of the TCP (robot.tcp_frame; default the last link of the chain)")
    p.add_argument("--tcp-offset", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                   help="TCP offset from the TCP frame or a DH robot's flange, m (robot.tcp_offset_m; "
                   "default the robot file's [tool], none for a URDF)")
    p.add_argument("--mapping", choices=MAPPINGS, default=None,
                   help="hand → robot mapping: amt (velocity, adaptive scale K(d)), direct (velocity, scale 1) "
                   "or position (pose 1:1, the paper's baseline) (amt.mapping; default amt)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="control rate (control.rate_hz; default 500)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="run the control loop's thread under SCHED_FIFO at priority N, 1-99; 0 = the normal "
                   "scheduler (control.rt_priority; default 0)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--jsonl", default=None, metavar="FILE", help="write the telemetry to FILE, one JSON per line")
    p.add_argument("--driver", type=_driver_spec, default=None, metavar="KIND[:HOST]",
                   help="the arm: sim (the simulated arm in --world) or franka:HOST, a Franka Research 3 at its FCI "
                   "address through libfranka, with --model fr3 (driver.kind, driver.host; default sim)")
    p.add_argument("--recover", action="store_true",
                   help="with --driver franka: run libfranka's automatic error recovery before starting, the "
                   "operator's explicit request to clear the arm's errors (driver.franka.recover); while the site runs, "
                   "hmi-estop --recover clears a FAULT")
    p.add_argument("--world", choices=WORLD_KINDS, default=None,
                   help="simulated world: kinematic (the block moves with the closed gripper) or mujoco "
                   "(physics: servoed arm, gripper, contact and friction) (driver.world.kind; default kinematic)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the simulated world's block and target placement (driver.world.seed; default 0)")
    p.add_argument("--no-camera-stream", action="store_true",
                   help="do not stream the EE camera to the operator (stream.enabled = false)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    zsession.add_arguments(p, config_flag="--zenoh-config", give_up_flag=True)
    return p


def _driver_spec(text: str) -> tuple[str, str | None]:
    """``--driver KIND[:HOST]`` as (kind, host or None); an unknown kind is refused here."""
    kind, colon, host = text.partition(":")
    if kind not in DRIVERS:
        raise argparse.ArgumentTypeError(f"unknown driver {kind!r}: expected {' or '.join(DRIVERS)}[:HOST]")
    return kind, host if colon else None


def _split_configs(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Path | None:
    """The site TOML among ``--config`` files (the Zenoh ones go to ``args.zenoh_config``)."""
    site = [f for f in args.config if Path(f).suffix == ".toml"]
    zenoh = [f for f in args.config if Path(f).suffix in ZENOH_SUFFIXES]
    other = [f for f in args.config if f not in site and f not in zenoh]
    if other:
        parser.error(f"--config {other[0]}: expected a .toml (site) or .json5/.json (Zenoh) file")
    if len(site) > 1 or len(zenoh) + (args.zenoh_config is not None) > 1:
        parser.error("--config: give at most one site .toml and one Zenoh config")
    if zenoh:
        args.zenoh_config = zenoh[0]
    return Path(site[0]) if site else None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    site_toml = _split_configs(args, parser)
    if args.duration is not None and args.duration <= 0:
        parser.error("--duration: must be > 0")
    overrides = {"robot.id": args.robot, "robot.model": args.model, "robot.limits": args.limits,
                 "robot.tcp_frame": args.tcp_frame, "robot.tcp_offset_m": args.tcp_offset,
                 "amt.mapping": args.mapping, "control.rate_hz": args.rate, "control.rt_priority": args.rt_priority,
                 "driver.world.seed": args.seed, "driver.world.kind": args.world,
                 "driver.franka.recover": True if args.recover else None}
    if args.driver is not None:
        overrides["driver.kind"], overrides["driver.host"] = args.driver
    try:
        config = cfg.load(SiteConfig, site_toml, overrides)
        settings = zsession.settings_from_args(args)
        if args.no_camera_stream:
            config.stream.enabled = False
    except (cfg.ConfigError, ValueError, OSError) as exc:
        log.error("%s", exc)
        return 2
    with contextlib.ExitStack() as resources:  # closed in reverse order on every way out
        try:
            site = open_site(config)
            resources.callback(site.close)
            controller = SiteController(config, site.model, site.driver, site.camera)
            description = describe(site.model, config.robot.id, config.camera,
                                   config.robot.model if Path(config.robot.model).suffix == ".urdf" else None)
            # line-buffered: readable while running
            jsonl = resources.enter_context(open(args.jsonl, "w", buffering=1)) if args.jsonl else None
        except (cfg.ConfigError, ValueError, OSError) as exc:
            log.error("%s", exc)
            return 2
        except ArmUnavailable as exc:  # a real arm: unreachable, in an error state or outside its limits
            log.error("%s", exc)
            return 1
        except KeyboardInterrupt:
            log.warning("interrupted while starting; nothing was commanded")
            return 1
        model, world, robot = site.model, site.world, config.robot.id
        log.info("robot %s: model %s%s, mapping %s, %.0f Hz, %s", robot, model.name,
                 " (NOMINAL ESTIMATE)" if model.nominal_estimate else "", config.amt.mapping, config.control.rate_hz,
                 f"{config.driver.world.kind} world seed {config.driver.world.seed}" if world is not None
                 else f"{config.driver.kind} driver at {config.driver.host}")
        stop = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda signum, frame: stop.set())
        try:
            zs = zsession.open_session(settings, stop)
        except zsession.RouterUnreachable as exc:
            log.error("%s: giving up (--router-timeout-s); the arm was never commanded", exc)
            return 1
        except Exception as exc:  # zenoh.ZError: says what is wrong with the endpoints
            log.error("cannot open the zenoh session: %s", exc)
            return 2
        if zs is None:
            log.info("stopped before a router answered; the arm was never commanded")
            return 0
        resources.callback(zs.close)
        link = HandLink(zs, robot, config.link)
        resources.callback(link.close)
        resources.callback(zs.liveliness().declare_token(keys.alive(robot, "site")).undeclare)
        pub_state = zsession.declare_publisher(zs, keys.state(robot), RobotState)
        resources.callback(pub_state.undeclare)
        pub_scene = zsession.declare_publisher(zs, keys.scene(robot), SceneState)
        resources.callback(pub_scene.undeclare)
        resources.callback(ModelServer(zs, description).close)
        stream, sim_frames = open_ee_stream(zs, robot, config.stream, config.camera, site.camera)
        if stream is not None:
            resources.callback(stream.close)
        loop = FixedRateLoop(config.control.rate_hz, config.control.rt_priority)
        telemetry_every = max(1, round(config.control.rate_hz / config.control.telemetry_rate_hz))
        cycle = SiteCycle(controller, site, link, loop, SlewedClock(), pub_state, pub_scene, telemetry_every,
                          sim_frames, jsonl)
        resources.callback(cycle.close)
        try:
            loop.run(cycle.step, stop, args.duration)
        finally:
            log.info("stopped after %d cycles: %d overruns (%d cycles skipped), %d samples accepted, "
                     "%d rejected %s, %d reporting errors, mode %s", loop.cycles, loop.overruns, loop.skipped,
                     link.accepted, link.rejected, dict(link.rejected_by_reason), cycle.report_errors,
                     controller.mode)
    return 0


if __name__ == "__main__":
    sys.exit(main())
