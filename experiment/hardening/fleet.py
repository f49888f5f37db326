"""Lightweight stations and sites for ``hmi-bench fleet``: real Zenoh sessions, no pipeline.

``python -m experiment.hardening.fleet station|site --endpoint E --robots ID,ID,...`` opens one Zenoh
client session per robot id (a fleet of N operators or N platforms joining the router), prints
``{"ready": true}`` and waits for ``go`` on stdin, then:

- ``station``: per robot, a ``HandSample`` at ``--hand-hz`` (the station's QoS, its liveliness
  token held), the robots' phases spread evenly over the period, for ``--duration-s``; it
  subscribes to each robot's ``RobotState`` and counts it (decoded) while its streams run. Prints
  ``{"sent": {robot: n}, "states": {robot: n}}``.
- ``site``: per robot, subscribes to the hand key, decodes each sample and records its one-way
  latency (receive time − the sample's ``t``, the same host clock); with ``--publish-state`` it
  also puts a ``RobotState`` at ``--state-hz`` per robot (robots driven by a real ``hmi-site``
  are left out of that list: the real site publishes its own). Runs until ``stop`` on stdin;
  prints ``{"latency_ms": {robot: [...]}, "received": {robot: n}}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import msgspec

from experiment.bench.samples import hand_now
from shared import keys, messages, session
from shared.messages import Mode

STATE = messages.RobotState(
    seq=0, t=0.0, mode=Mode.TRACK, reason="fleet benchmark", q_rad=(0.0,) * 6, dq_rad_s=(0.0,) * 6,
    ee_position_m=(0.4, 0.0, 0.3), ee_orientation_wxyz=(0.0, 1.0, 0.0, 0.0), distance_m=None, amt_scale=1.0,
    gripper_closed=False, hand_age_s=0.02, overruns=0, rejected=0)


def _open(endpoint: str, n: int) -> list:
    settings = session.ZenohSettings(connect=[endpoint])
    return [session.open_session(settings) for _ in range(n)]


def _schedule(rate_hz: float, count: int, duration_s: float, start: float):
    """(time, index) events: ``count`` streams at ``rate_hz``, phases spread over the period."""
    period = 1.0 / rate_hz
    n = int(duration_s * rate_hz)
    return sorted((start + k * period + i * period / count, i) for k in range(n) for i in range(count))


def _run_events(events, act) -> None:
    for t, i in events:
        delay = t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        act(i)


def station(args, robots: list[str]) -> dict:
    sessions = _open(args.endpoint, len(robots))
    states = {r: 0 for r in robots}
    lock = threading.Lock()
    counting = threading.Event()  # states are counted while the hand streams run

    def on_state(robot: str, sample) -> None:
        messages.decode(sample.payload.to_bytes(), messages.RobotState)
        if counting.is_set():
            with lock:
                states[robot] += 1

    subs = [zs.declare_subscriber(keys.state(r), lambda s, r=r: on_state(r, s)) for zs, r in zip(sessions, robots)]
    tokens = [zs.liveliness().declare_token(keys.alive(r, "station")) for zs, r in zip(sessions, robots)]
    pubs = [session.declare_publisher(zs, keys.hand(r), messages.HandSample) for zs, r in zip(sessions, robots)]
    sent = [0] * len(robots)
    print(json.dumps({"ready": True}), flush=True)
    sys.stdin.readline()

    def put(i: int) -> None:
        pubs[i].put(hand_now(sent[i]).encode())
        sent[i] += 1

    counting.set()
    _run_events(_schedule(args.hand_hz, len(robots), args.duration_s, time.monotonic()), put)
    counting.clear()
    time.sleep(0.3)
    with lock:
        result = {"sent": dict(zip(robots, sent)), "states": dict(states)}
    for entity in (*subs, *tokens, *pubs):
        entity.undeclare()
    for zs in sessions:
        zs.close()
    return result


def site(args, robots: list[str]) -> dict:
    sessions = _open(args.endpoint, len(robots))
    latency_ms = {r: [] for r in robots}
    lock = threading.Lock()

    def on_hand(robot: str, sample) -> None:
        msg = messages.decode(sample.payload.to_bytes(), messages.HandSample)
        dt_ms = (time.time() - msg.t) * 1e3
        with lock:
            latency_ms[robot].append(dt_ms)

    subs = [zs.declare_subscriber(keys.hand(r), lambda s, r=r: on_hand(r, s)) for zs, r in zip(sessions, robots)]
    state_robots = [r for r in robots if r in set(args.publish_state)]
    pubs = [session.declare_publisher(zs, keys.state(r), messages.RobotState)
            for zs, r in zip(sessions, robots) if r in set(state_robots)]
    print(json.dumps({"ready": True}), flush=True)
    sys.stdin.readline()
    stop = threading.Event()
    seq = [0] * len(pubs)

    def put(i: int) -> None:
        if not stop.is_set():
            seq[i] += 1
            pubs[i].put(msgspec.structs.replace(STATE, seq=seq[i], t=time.time()).encode())

    publisher = threading.Thread(target=_run_events, args=(
        _schedule(args.state_hz, len(pubs), args.duration_s, time.monotonic()), put), daemon=True)
    if pubs:
        publisher.start()
    sys.stdin.readline()
    stop.set()
    with lock:
        result = {"latency_ms": {r: [round(x, 4) for x in v] for r, v in latency_ms.items()},
                  "received": {r: len(v) for r, v in latency_ms.items()}}
    for entity in (*subs, *pubs):
        entity.undeclare()
    for zs in sessions:
        zs.close()
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("role", choices=["station", "site"])
    p.add_argument("--endpoint", required=True)
    p.add_argument("--robots", required=True, help="comma-separated robot ids")
    p.add_argument("--publish-state", default="", help="site: comma-separated robots whose state it puts")
    p.add_argument("--hand-hz", type=float, default=30.0)
    p.add_argument("--state-hz", type=float, default=50.0)
    p.add_argument("--duration-s", type=float, default=10.0)
    args = p.parse_args(argv)
    robots = [keys.check_robot_id(r) for r in args.robots.split(",")]
    args.publish_state = [r for r in args.publish_state.split(",") if r]
    result = (station if args.role == "station" else site)(args, robots)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
