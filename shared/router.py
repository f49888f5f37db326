"""``hmi-router``: the Zenoh router that station and site connect to (docs/design.md).

A plain Zenoh router (``mode: router``) configured by ``deploy/router.json5`` -- Zenoh's
own JSON5 format, so the official ``zenohd -c deploy/router.json5`` can replace it. It
logs each session that joins or leaves (polled every 0.2 s) and exits cleanly on SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from pathlib import Path

import zenoh

from shared import session as zsession
from shared.logs import setup_logging

log = logging.getLogger("hmi.router")

POLL_S = 0.2
DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "deploy" / "router.json5"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hmi-router",
        description="Zenoh router for the operator station and the robot site. "
        "Both connect to it as clients; it only relays.",
    )
    p.add_argument("--config", metavar="FILE", default=None,
                   help=f"Zenoh JSON5 router config (default: {DEFAULT_CONFIG} if present, "
                   "else listen on tcp/[::]:7447)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", default=None,
                   help="endpoint to listen on, repeatable; replaces the file's listen/endpoints "
                   "(e.g. tcp/0.0.0.0:7447, tls/0.0.0.0:7448)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", default=None,
                   help="another router to link to, repeatable; replaces the file's connect/endpoints "
                   "(e.g. tls/station-router.example.org:7448). The link is retried for ever in the "
                   "background: this router serves its own clients while the other is unreachable")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    return p


def _log_session_changes(session: zenoh.Session, known: dict[str, str]) -> dict[str, str]:
    """Log sessions that joined or left since ``known`` (zid → kind); return the current set."""
    now = {str(t.zid): str(t.whatami).lower() for t in session.info.transports()}
    for zid in now.keys() - known.keys():
        log.info("session %s (%s) joined; %d connected", zid, now[zid], len(now))
    for zid in known.keys() - now.keys():
        log.info("session %s (%s) left; %d connected", zid, known[zid], len(now))
    return now


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    config_file = args.config
    if config_file is None and DEFAULT_CONFIG.is_file():
        config_file = str(DEFAULT_CONFIG)
    listen = args.listen or ([] if config_file else ["tcp/[::]:7447"])
    settings = zsession.ZenohSettings(mode="router", connect=args.connect or [], listen=listen,
                                      config_file=config_file)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.set())
    try:
        session = zsession.open_session(settings)
    except Exception as exc:
        log.error("cannot start the router: %s", exc)
        return 2

    log.info("router %s up (config: %s; listen: %s)", session.zid(), config_file or "built-in",
             ", ".join(listen) if listen else "from config")
    sessions: dict[str, str] = {}
    while not stop.wait(POLL_S):
        sessions = _log_session_changes(session, sessions)
    log.info("stopping router")
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
