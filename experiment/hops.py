"""``python -m experiment.hops``: how many times control crosses a module boundary for one hand sample.

The path of a sample (docs/design.md, section 2) as a maintainer follows it: the station's one
frame (``StationPipeline.process``, the wire message ``to_message``, encoded) and the site's one
control cycle in TRACK that takes it (``SiteCycle.step``: the link's intake, the controller's step;
a cycle without telemetry). A lock-step run (the experiment's, seed 1, AMT, the kinematic world;
the link without Zenoh, given each payload as its drain would) goes until the site has tracked for
``--warm-s``; then the next frame and the cycle that takes its sample run under
``sys.setprofile``, which sees every call of a Python function. A call counts when its caller's module and its callee's are both the project's
(``operator_station``, ``robot_site``, ``shared``) and differ. Printed as one JSON document:

* ``calls``: every such call; ``edges``: the distinct (caller's module → callee's module) pairs;
* ``stage_calls``: the calls between two stages (a stage: a sub-package of ``robot_site`` or
  ``operator_station``, e.g. ``robot_site.mapping``, or a top-level module of either);
* ``hub_calls``: the calls made from the hub's module (the site's ``control.controller``, the
  station's ``pipeline``); ``callbacks``: calls into the hub's module from another (the site's
  cycle calling its controller counts here);
* ``path``: the edges with their counts, in the order first seen.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter

PROJECT = ("operator_station", "robot_site", "shared")
HUBS = {"site": "robot_site.control.controller", "station": "operator_station.pipeline"}


def _stage(module: str) -> str:
    """``robot_site.mapping.amt`` → ``robot_site.mapping``; ``robot_site.site`` → itself."""
    parts = module.split(".")
    return ".".join(parts[:2])


def count_calls(call, hub: str) -> dict:
    """Run ``call()`` under a profiler; the counts of its cross-module calls (module docstring)."""
    edges: Counter[tuple[str, str]] = Counter()

    def profile(frame, event, _arg):
        if event != "call" or frame.f_back is None:
            return
        callee, caller = frame.f_globals.get("__name__", ""), frame.f_back.f_globals.get("__name__", "")
        if callee != caller and callee.startswith(PROJECT) and caller.startswith(PROJECT):
            edges[(caller, callee)] += 1

    sys.setprofile(profile)
    try:
        call()
    finally:
        sys.setprofile(None)
    return {
        "calls": sum(edges.values()),
        "edges": len(edges),
        "stage_calls": sum(n for (a, b), n in edges.items() if _stage(a) != _stage(b)),
        "hub_calls": sum(n for (a, _), n in edges.items() if a == hub),
        "callbacks": sum(n for (a, b), n in edges.items() if b == hub and a != hub),
        "path": [f"{a} -> {b}: {n}" for (a, b), n in edges.items()],
    }


def measure(warm_s: float, seed: int = 1, mapping: str = "amt") -> dict:
    """One frame of the station and the site's cycle that takes its sample (intake, the control
    step; no telemetry in that cycle), after ``warm_s`` of a lock-step trial with the site in TRACK."""
    from experiment.lockstep import site_config
    from operator_station.config import StationConfig
    from operator_station.pipeline import StationPipeline, to_message
    from operator_station.sim.operator import SimulatedOperator
    from operator_station.sim.renderer import GloveRenderer
    from operator_station.sim.source import FPS
    from robot_site.control.controller import SiteController
    from robot_site.control.cycle import SiteCycle
    from robot_site.control.runtime import FixedRateLoop
    from robot_site.intake.link import HandLink
    from robot_site.site import open_site
    from shared.messages import Mode

    class Sink:
        def put(self, payload: bytes) -> None:
            pass

    cfg = site_config(mapping, seed)
    opened = open_site(cfg)
    try:
        controller = SiteController(cfg, opened.model, opened.driver, opened.camera)
        now = [1.0]
        link = HandLink(None, config=cfg.link, clock=lambda: now[0])
        link.station_alive = True  # what the station's liveliness token tells a link on Zenoh
        loop, every = FixedRateLoop(cfg.control.rate_hz), round(cfg.control.rate_hz / cfg.control.telemetry_rate_hz)
        cycle = SiteCycle(controller, opened, link, loop, lambda: now[0], Sink(), Sink(), every)
        station_cfg = StationConfig()
        renderer, station, operator = GloveRenderer(station_cfg.camera.color, seed=seed), \
            StationPipeline(station_cfg), SimulatedOperator(seed=seed)
        dt, frame_every = 1.0 / cfg.control.rate_hz, round(cfg.control.rate_hz / FPS)
        pending, frame, tracked_s = None, 0, 0.0

        def run_cycle(payload: bytes | None) -> None:
            if payload is not None:  # what the link's take() drains from Zenoh's ring
                link.receive_hand(payload)
            cycle.step()

        while now[0] < 61.0:
            t = loop.cycles * dt
            now[0] = 1.0 + t
            if loop.cycles % every == 0:
                operator.observe(t, opened.world.scene(loop.cycles // every, now[0]))
            payload, pending = pending, None
            if loop.cycles % frame_every == 0:
                image = renderer.render(operator.step(t), now[0], frame)
                if tracked_s >= warm_s and (loop.cycles + 1) % every:
                    out: dict[str, bytes] = {}

                    def station_frame():
                        out["payload"] = to_message(station.process(image), seq=frame, t=now[0]).encode()

                    counts = {"station": count_calls(station_frame, HUBS["station"])}
                    run_cycle(payload)
                    loop.cycles += 1
                    now[0] = 1.0 + loop.cycles * dt
                    counts["site"] = count_calls(lambda: run_cycle(out["payload"]), HUBS["site"])
                    if controller.mode != Mode.TRACK or controller.hand_seq != frame:
                        raise SystemExit(f"the counted cycle did not track the frame's sample ({controller.reason})")
                    return {"seed": seed, "mapping": mapping, "warm_s": warm_s, **counts}
                pending = to_message(station.process(image), seq=frame, t=now[0]).encode()
                frame += 1
            run_cycle(payload)
            loop.cycles += 1  # what the loop's run() counts
            tracked_s = tracked_s + dt if controller.mode == Mode.TRACK else 0.0
        raise SystemExit(f"the site never tracked for {warm_s} s in 60 s of the trial")
    finally:
        opened.close()


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m experiment.hops", description=__doc__.split("\n\n")[0])
    p.add_argument("--warm-s", type=float, default=1.0,
                   help="simulated seconds the site tracks before the counted frame and cycle (default 1)")
    args = p.parse_args(argv)
    if not args.warm_s >= 0:
        p.error("--warm-s: must be >= 0")
    print(json.dumps(measure(args.warm_s), indent=1))


if __name__ == "__main__":
    main()
