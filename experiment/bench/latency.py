"""``hmi-bench latency``: how late the arm follows the hand, stage by stage, against the arm's
physical limit, on the kinematic driver and on the FR3 (franky-sim) in the same run.

A router (``hmi-router``, the shipped capped config) and a scripted station
(:mod:`experiment.bench.latency_hand`, a process of its own: one ``HandSample`` per 30 Hz frame)
run as processes; the site runs here, as ``hmi-site`` runs it: its link on a Zenoh session
through the router (:class:`~robot_site.intake.link.HandLink`), :class:`~robot_site.control.cycle.SiteCycle`
(the control step and the 50 Hz telemetry) in :class:`~robot_site.control.runtime.FixedRateLoop` at
500 Hz, on the ``fr3`` model, without an EE camera (AMT at its neutral scale). The hand rests,
then starts moving image-up (the robot's +x) with a step in velocity, ``--speed`` for
``STEP_S``, rests, comes back; and the same with a brisk reach (``--reach-speed`` for
``REACH_S``); ``--pairs`` of each kind per driver, every onset at a random phase of the camera's
frame (so the onset waits half a frame for its capture on average), ``REST_S`` of rest before.

Each move is stamped stage by stage on this machine's clock (the stages are
:mod:`experiment.bench.latency_budget`'s): the first frame after the onset captured, published,
taken by the site's intake, the mapping's virtual pose moving, the Ruckig command moving and
``d`` along, libfranka's commanded position ``d`` along (the FR3), the measured arm ``d`` along.
The site's stages are stamped at the end of its control cycles (2 ms apart); the FR3's measured
joints are libfranka's newest state (1 kHz). The latency is the last stage; the limit is
Ruckig's earliest time for the TCP to be ``d`` along at the arm's limits plus half a frame.

JSON: per driver (``kinematic``, ``franka``) ``median_ms``, ``p95_ms``, ``limit_ms``,
``latency_over_limit``, ``stages`` (``{stage: {median_ms, p95_ms}}``, ms after the onset), the
moves measured and missed, and ``reach`` (the same for the brisk reach); the FR3's
``simulator_real_time_factor`` (franky-sim's clock against the wall clock) beside it, and
``arm_after_libfranka_simulated_ms``, the median over all its moves of the time from libfranka's ``q_d``
to the measured arm ``d`` along, in the simulator's own time (wall time × the factor); at the top
``franka_over_kinematic`` (the ratio of the step's medians) and the 1-minute load average
before and after. A driver that faults (franky-sim starved past ``state_timeout_s``) says so in
``fault``; its moves after the fault are ``moves_not_run``. ``--picture`` writes the waterfall
(one bar per stage, median and p95, the drivers side by side). Stage and key names are stable
(``docs/latency.md``). ``--lockstep`` runs none of this: the site's stages on a simulated clock
(:mod:`experiment.bench.latency_lockstep`), which the host's load does not move.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import threading
import time

import numpy as np

from experiment.bench import latency_budget
from experiment.bench.latency_hand import UP_IN_IMAGE
from experiment.bench.stats import percentile
from experiment.processes import Router, free_port

log = logging.getLogger("hmi.bench.latency")

RATE_HZ, CAMERA_HZ = 500.0, 30.0
MODEL = "fr3"
#: rest before each move (s): the arm settles, the mapping's velocity window holds only rest
REST_S = 1.5
#: how long the step and the reach move (s)
STEP_S, REACH_S = 0.4, 0.15
#: from the publisher's start to the first move (s): sessions, the site's TRACK, rest
FIRST_ONSET_S = 3.0
#: a move whose arm is not ``d`` along this long after the onset is missed (s)
GIVE_UP_S = 1.0
DRIVERS = ("kinematic", "franka")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--pairs", type=int, default=4,
                        help="forth-and-back pairs of each kind (step, reach) per driver (default 4: 8 moves each)")
    parser.add_argument("--speed", type=float, default=0.1, help="the step's hand speed (m/s, default 0.1)")
    parser.add_argument("--reach-speed", type=float, default=0.5, help="the brisk reach's hand speed (m/s, default 0.5)")
    parser.add_argument("--distance-mm", type=float, default=0.5,
                        help="how far along the arm must be to count as moving (mm, default 0.5)")
    parser.add_argument("--mapping", default="amt", choices=["amt", "direct"], help="hand mapping (default amt)")
    parser.add_argument("--drivers", default=",".join(DRIVERS), metavar="D,...",
                        help="drivers to run (default kinematic,franka; franka needs franky-sim)")
    parser.add_argument("--picture", default="latency.png", metavar="PNG",
                        help="where to write the waterfall picture (default latency.png; '' writes none)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the onsets' phases (default 0)")
    parser.add_argument("--lockstep", action="store_true",
                        help="instead: the site's stages on a simulated clock, which the host's load does not move "
                             "(kinematic driver, at the model's home and at franky-sim's start posture; no processes)")


class _Move:
    """One move of the hand: its onset (UNIX s), base-frame direction, kind, and stamps."""

    def __init__(self, onset: float, direction: np.ndarray, kind: str):
        self.onset, self.direction, self.kind = onset, direction, kind
        self.stamps: dict[str, float] = {}
        self.rest: dict[str, np.ndarray] = {}
        self.q_rest: np.ndarray | None = None

    def stamp(self, stage: str, t: float) -> None:
        self.stamps.setdefault(stage, t - self.onset)


def _schedule(args, rng: np.random.Generator) -> list[tuple[float, float, float, str]]:
    """``(onset_s, speed_m_s, duration_s, kind)`` after the publisher's start: step forth, step
    back, reach forth, reach back, ... each after ``REST_S`` and a random phase of a frame."""
    kinds = [("step", args.speed, STEP_S), ("reach", args.reach_speed, REACH_S)]
    out, t = [], FIRST_ONSET_S
    for k in range(4 * args.pairs):
        kind, speed, duration = kinds[(k // 2) % 2]
        onset = t + rng.uniform(0.0, 1.0 / CAMERA_HZ)
        out.append((round(onset, 6), speed, duration, kind))
        t = onset + duration + REST_S
    return out


def _site_link(session, config):
    """The site's :class:`HandLink` with the intake stamp: when the first sample captured after
    the current move's onset is taken (its capture and publish stamps with it)."""
    from robot_site.intake.link import HandLink

    class StampedLink(HandLink):
        move: _Move | None = None

        def take(self):
            sample = super().take()
            move = self.move
            if sample is not None and move is not None and sample.t_capture >= move.onset and "intake" not in move.stamps:
                move.stamp("capture", sample.t_capture)
                move.stamp("published", sample.t)
                move.stamp("intake", time.time())
            return sample

    return StampedLink(session, config.robot.id, config.link)


def _drive(driver_name: str, driver, model, config, endpoint: str, args) -> dict:
    """The site on ``driver`` while the scripted hand makes its moves (module docstring)."""
    from robot_site.control.controller import SiteController
    from robot_site.control.cycle import SiteCycle
    from robot_site.control.runtime import FixedRateLoop, SlewedClock
    from robot_site.site import Site
    from shared import keys, session
    from shared.messages import Mode, RobotState

    schedule = _schedule(args, np.random.default_rng(args.seed))
    start = time.time() + 2.0  # the publisher's import and session
    R_bc = np.asarray(config.amt.console_to_base, float)
    forward = R_bc @ UP_IN_IMAGE / np.linalg.norm(UP_IN_IMAGE)
    moves = [_Move(start + onset, (1.0 if k % 2 == 0 else -1.0) * forward, kind)
             for k, (onset, _, _, kind) in enumerate(schedule)]
    hand = subprocess.Popen([sys.executable, "-m", "experiment.bench.latency_hand", "--connect", endpoint,
                             "--start", str(start), "--moves", json.dumps([list(m[:3]) for m in schedule])],
                            stdout=subprocess.DEVNULL, start_new_session=True)
    zs = session.open_session(session.ZenohSettings(connect=[endpoint]))
    controller = SiteController(config, model, driver)
    link = _site_link(zs, config)
    state_out = session.declare_publisher(zs, keys.state(config.robot.id), RobotState)
    loop = FixedRateLoop(RATE_HZ)
    site = Site(model, driver, None, None)  # no world to publish, no EE camera
    cycle = SiteCycle(controller, site, link, loop, SlewedClock(), state_out, None, round(RATE_HZ / 50.0))
    distance_m = args.distance_mm * 1e-3
    pending = list(moves)
    has_qd = hasattr(driver, "commanded_joints")
    #: (stage, position it watches, how far along the move's direction it must be, m)
    site_stages = [("mapping", "mapping", latency_budget.MOVED_M), ("ruckig_start", "command", latency_budget.MOVED_M),
                   ("command_at_d", "command", distance_m)]
    site_stages += [("libfranka_at_d", "libfranka", distance_m)] if has_qd else []
    site_stages += [("arm_at_d", "arm", distance_m)]
    names = ["intake", *(stage for stage, _, _ in site_stages)]
    fault_at: list[float] = []
    done = threading.Event()
    previous = dict(zip(names[1:], names))

    def tcp(q) -> np.ndarray:
        return model.fk(q)[:3, 3].copy()

    def positions() -> dict[str, np.ndarray]:
        p = {"mapping": controller.virtual_pose[:3, 3], "command": tcp(controller.out.q),
             "arm": tcp(driver.read_joints()[0])}
        if has_qd:
            p["libfranka"] = tcp(driver.commanded_joints())
        return p

    def body() -> None:
        cycle.step()
        now = time.time()
        if controller.mode == Mode.FAULT:  # nothing moves any more: the moves ahead are not run
            fault_at.append(now)
            pending.clear()
        if not pending:
            done.set()
            return
        move = link.move = pending[0]
        if now < move.onset:  # still at rest: the references of the next move
            move.rest, move.q_rest = positions(), controller.out.q.copy()
            return
        p = positions()
        along = {k: float(np.dot(p[k] - move.rest[k], move.direction)) for k in p}
        # each of the site's stages is looked for once the stage ahead of it is stamped
        for stage, key, bar in site_stages:
            if stage not in move.stamps and previous[stage] in move.stamps and along[key] >= bar:
                move.stamp(stage, now)
        if "arm_at_d" in move.stamps or now - move.onset > GIVE_UP_S:
            pending.pop(0)
            link.move = None

    t_robot, t_wall = (driver.robot_time_s(), time.perf_counter()) if has_qd else (None, None)
    seconds = moves[-1].onset + GIVE_UP_S - time.time()
    log.info("%s: %d moves over %.0f s", driver_name, len(moves), seconds)
    try:
        loop.run(body, done, seconds)
    finally:
        hand.terminate()
        hand.wait(5.0)
        link.close()
        state_out.undeclare()
        zs.close()
    run_moves = [m for m in moves if m.q_rest is not None and not (fault_at and m.onset >= fault_at[0])]
    limits = {id(m): latency_budget.limit_s(model, m.q_rest, m.direction, distance_m, CAMERA_HZ) for m in run_moves}
    by_kind = {kind: [{"stamps": m.stamps, "limit_s": limits[id(m)]} for m in moves
                      if m.kind == kind and id(m) in limits] for kind in ("step", "reach")}
    out = latency_budget.summary(by_kind["step"])
    out["reach"] = latency_budget.summary(by_kind["reach"])
    if not out["moves"] and not out["reach"]["moves"]:
        raise SystemExit(f"hmi-bench latency: {driver_name}: no move reached the arm (mode {controller.mode}: "
                         f"{controller.reason or driver.fault() or 'no reason given'}; the hand's process "
                         f"exited with {hand.returncode})")
    out.update({"moves_not_run": len(moves) - len(run_moves), "cycles": loop.cycles, "miss_pct": round(100.0 * loop.overruns / max(loop.cycles, 1), 3),
                "mode_at_end": controller.mode, "fault": driver.fault(), "violations": driver.violations})
    if has_qd:
        factor = (driver.robot_time_s() - t_robot) / (time.perf_counter() - t_wall)
        out["simulator_real_time_factor"] = round(factor, 3)
        # the simulated arm's own lag behind libfranka's command, in the simulator's time
        lag = [factor * 1e3 * (m.stamps["arm_at_d"] - m.stamps["libfranka_at_d"]) for m in run_moves
               if "arm_at_d" in m.stamps]
        out["arm_after_libfranka_simulated_ms"] = percentile(lag, 50, 1)
    return out


def _lockstep(args, model, config, load_before: float) -> dict:
    """``--lockstep``: :mod:`experiment.bench.latency_lockstep` at both postures."""
    from experiment.bench import latency_lockstep
    from experiment.franka_sim import START_Q_RAD

    kinds = [("step", args.speed, STEP_S), ("reach", args.reach_speed, REACH_S)]
    postures = {"home": model.q_home, "franky_sim_start": np.asarray(START_Q_RAD, float)}
    results = latency_lockstep.run(model, config, postures, kinds, args.distance_mm * 1e-3, RATE_HZ, CAMERA_HZ)
    return {"benchmark": "latency", "lockstep": True, "model": MODEL, "mapping": args.mapping, "rate_hz": RATE_HZ,
            "camera_hz": CAMERA_HZ, "distance_mm": args.distance_mm, "speed_m_s": args.speed,
            "reach_speed_m_s": args.reach_speed, "moves_per_kind": latency_lockstep.PHASES,
            "load_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)], **results}


def run(args: argparse.Namespace) -> dict:
    drivers = [d for d in args.drivers.split(",") if d]
    if not drivers or set(drivers) - set(DRIVERS):
        raise SystemExit(f"hmi-bench latency: --drivers: expected some of {', '.join(DRIVERS)}, got {args.drivers!r}")
    if not 1 <= args.pairs <= 100 or not 0.0 < args.speed <= 2.0 or not 0.0 < args.reach_speed <= 2.0:
        raise SystemExit("hmi-bench latency: --pairs within 1..100, --speed and --reach-speed within (0, 2] m/s")
    if not 0.0 < args.distance_mm <= 20.0:
        raise SystemExit("hmi-bench latency: --distance-mm within (0, 20]")
    from robot_site.config import SiteConfig
    from robot_site.drivers.sim import SimDriver
    from robot_site.kinematics.loader import load_robot

    config = SiteConfig()
    config.robot.model, config.amt.mapping, config.control.rate_hz = MODEL, args.mapping, RATE_HZ
    model = load_robot(MODEL)
    load_before = os.getloadavg()[0]
    if args.lockstep:
        return _lockstep(args, model, config, load_before)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    results = {}
    with Router(listen=[endpoint]):
        for name in drivers:
            if name == "kinematic":
                results[name] = _drive(name, SimDriver(model, None, RATE_HZ), model, config, endpoint, args)
                continue
            from experiment.bench.site_franka import simulated_fr3

            with simulated_fr3(model, "hmi-bench latency") as driver:
                results[name] = _drive(name, driver, model, config, endpoint, args)
    out = {"benchmark": "latency", "model": MODEL, "mapping": args.mapping, "rate_hz": RATE_HZ,
           "camera_hz": CAMERA_HZ, "distance_mm": args.distance_mm, "speed_m_s": args.speed,
           "reach_speed_m_s": args.reach_speed, "load_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
           **results}
    k, f = results.get("kinematic"), results.get("franka")
    out["franka_over_kinematic"] = (round(f["median_ms"] / k["median_ms"], 2)
                                    if k and f and k["median_ms"] and f["median_ms"] is not None else None)
    out["targets"] = {"kinematic_latency_over_limit": 1.5, "franka_over_kinematic": 1.3}
    out["met"] = {
        "kinematic": None if not k or k["latency_over_limit"] is None else k["latency_over_limit"] <= 1.5,
        "franka": None if out["franka_over_kinematic"] is None else out["franka_over_kinematic"] <= 1.3,
    }
    if args.picture and all(r["stages"] for r in results.values()):
        latency_budget.waterfall(results, f"hand to arm, {MODEL}, {args.mapping} mapping, step at {args.speed} m/s, "
                                 f"d = {args.distance_mm} mm, load {out['load_1min'][0]}", args.picture)
        out["picture"] = args.picture
    return out
