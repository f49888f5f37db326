"""``hmi-estop``: publish one emergency stop (or its release) for a robot, and exit.

For scripts and hardware: a mushroom button on the platform wired to a small computer on the
platform's network runs ``hmi-estop --robot arm0 --zenoh-config estop-zenoh.json5`` when pressed.
It connects to the nearest router (on a deployment with linked routers, the site-side one, so
the e-stop reaches the site while the wide-area link is down), publishes an ``EStop`` on
``hmi/<robot>/estop`` with the QoS every e-stop has (:data:`shared.session.QOS`: priority
``REAL_TIME``, express, never dropped) and a sequence number from the clock, so that it keeps
rising across runs of the same ``--source`` (the site checks each source's order).

E-stop authority (docs/protocol.md): anyone may engage; ``--release`` releases only the e-stop
its ``--source`` engaged (the site stays in ESTOP while another source holds one);
``--override`` releases every source's e-stop, put on ``hmi/<robot>/estop/override``, which the
shipped secure router configs let only the ``safety`` user put. ``--recover`` asks the site to
clear its FAULT where the cause is gone (a release on ``hmi/<robot>/estop/recover``, the same
right as the override); the site answers in its telemetry (HOLD, or FAULT with the reason it
refused).

Exit status: 0 the e-stop was put while a subscriber of the key (the site) was known to the
router; 1 no router within ``--timeout-s`` (nothing sent), or no subscriber seen within it (put
anyway); 2 bad arguments or Zenoh config (checked before Zenoh is opened). One JSON line on
stdout says what was sent; logs go to stderr.
"""

from __future__ import annotations

import argparse
import json
import logging
import socket
import sys
import time

from shared import keys, messages
from shared import session as zsession
from shared.logs import setup_logging

log = logging.getLogger("hmi.estop")

POLL_S = 0.01


def next_seq(last_seq: int = -1) -> int:
    """Sequence number of a source's next e-stop: UNIX time in µs, or one more than ``last_seq``
    if that is not earlier, so it rises across restarts of the sender."""
    return max(last_seq + 1, time.time_ns() // 1000)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hmi-estop",
        description="Publish one e-stop (or a release, an override release, a recovery request) on "
        "hmi/<robot>/estop (/override, /recover) and exit. "
        "Exit status 0: sent with the site subscribed; 1: no router or no subscriber within "
        "--timeout-s; 2: bad arguments.")
    p.add_argument("--robot", required=True, metavar="ID", help="robot id (1-64 letters, digits, '_', '-')")
    action = p.add_mutually_exclusive_group()
    action.add_argument("--release", action="store_true",
                   help="release the e-stop this --source engaged instead of engaging (the site then holds until "
                   "fresh hand samples; it stays in ESTOP while another source's e-stop is engaged)")
    action.add_argument("--override", action="store_true",
                   help="release every source's e-stop: put on hmi/<robot>/estop/override, which the router's access "
                   "control grants only to override identities (the user safety in deploy/router-secure.json5)")
    action.add_argument("--recover", action="store_true",
                   help="ask the site to clear its FAULT where the cause is gone (the FR3: libfranka's automatic "
                   "error recovery, the arm's process restarted if it ended), then hold from the measured joints: "
                   "put on hmi/<robot>/estop/recover, granted like --override; the telemetry's mode and reason "
                   "say whether it was done or refused, and why")
    p.add_argument("--source", default=f"estop@{socket.gethostname()}"[:messages.MAX_TEXT],
                   help="who sends it, logged by the site (default: estop@<host name>)")
    p.add_argument("--reason", default="", help="why (free text, optional)")
    p.add_argument("--timeout-s", type=float, default=2.0,
                   help="how long to wait for the router and for the site's subscription (default 2)")
    zsession.add_arguments(p, config_flag="--zenoh-config")
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    try:
        key = (keys.estop_override(args.robot) if args.override else keys.estop_recover(args.robot) if args.recover
               else keys.estop(args.robot))
        if not 0 < args.timeout_s <= 3600:
            raise ValueError(f"--timeout-s: expected 0 < seconds <= 3600, got {args.timeout_s}")
        engage = not (args.release or args.override or args.recover)
        reason = args.reason or ("" if engage else "override release with hmi-estop" if args.override
                                 else "recovery requested with hmi-estop" if args.recover
                                 else "released with hmi-estop")
        # Encoding validates every field (source and reason at most 256 characters).
        messages.EStop(seq=0, t=time.time(), engage=engage, source=args.source, reason=reason).encode()
        cfg = zsession.zenoh_config(zsession.settings_from_args(args))
    except (ValueError, messages.ProtocolError) as exc:
        p.error(str(exc))
    setup_logging("warning")
    cfg.insert_json5("connect/timeout_ms", str(int(args.timeout_s * 1000)))
    cfg.insert_json5("connect/exit_on_failure", "true")
    deadline = time.monotonic() + args.timeout_s
    import zenoh

    try:
        session = zenoh.open(cfg)
    except Exception as exc:  # zenoh.ZError: no router reachable, login refused
        log.error("no e-stop sent: cannot reach a router within %.1f s: %s", args.timeout_s, exc)
        return 1
    try:
        publisher = zsession.declare_publisher(session, key, messages.EStop)
        while not publisher.matching_status.matching and time.monotonic() < deadline:
            time.sleep(POLL_S)
        matched = publisher.matching_status.matching
        msg = messages.EStop(seq=next_seq(), t=time.time(), engage=engage, source=args.source, reason=reason)
        publisher.put(msg.encode())
        publisher.undeclare()
    finally:
        session.close()
    print(json.dumps({"key": key, "engage": engage, "seq": msg.seq, "source": msg.source, "matched": matched}),
          flush=True)
    if not matched:
        log.error("e-stop put on %s, but no subscriber (site) was seen within %.1f s", key, args.timeout_s)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
