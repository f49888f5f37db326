"""``hmi-router``: the Zenoh router that station and site connect to (docs/design.md).

A plain Zenoh router (``mode: router``) configured by ``deploy/router.json5`` -- Zenoh's
own JSON5 format, so the official ``zenohd -c deploy/router.json5`` can replace it. The shipped
router configs cap the hand stream with Zenoh's ``downsampling`` (README, "The hand stream is
capped"); at start the router logs each cap it applies, or that there is none, and refuses a
rule whose ``freq`` is not a positive number (Zenoh itself takes a negative one as no cap and 0
as dropping everything, without a word). It logs each session that joins or leaves (polled every
0.2 s) and exits cleanly on SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
from dataclasses import dataclass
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
        description="Zenoh router for the operator station and the robot site. Both connect to it as "
        "clients; it relays, and caps the hand stream as its config says (Zenoh's downsampling: the "
        "shipped configs pass at most 50 hand samples a second from each station and 100 to each site; "
        "e-stops, liveliness, telemetry and video are not capped; edit freq in the file's downsampling section "
        "to change a rate). It logs the caps it applies at start.",
    )
    p.add_argument("--config", metavar="FILE", default=None,
                   help=f"Zenoh JSON5 router config (default: {DEFAULT_CONFIG} if present, with the caps; "
                   "else a built-in router on tcp/[::]:7447 without any cap). A config Zenoh refuses, or a "
                   "downsampling freq that is not a positive number: a message and exit status 2")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", default=None,
                   help="endpoint to listen on, repeatable; replaces the file's listen/endpoints "
                   "(e.g. tcp/0.0.0.0:7447, tls/0.0.0.0:7448)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", default=None,
                   help="another router to link to, repeatable; replaces the file's connect/endpoints "
                   "(e.g. tls/station-router.example.org:7448). The link is retried for ever in the "
                   "background: this router serves its own clients while the other is unreachable")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    return p


@dataclass(frozen=True)
class Cap:
    """One downsampling rule: at most ``freq`` samples a second on ``key_expr``, in ``flows``."""

    key_expr: str
    freq: float
    flows: tuple[str, ...]

    def __str__(self) -> str:
        return f"{self.key_expr}: {self.freq:g}/s {'/'.join(self.flows)}"


def downsampling_caps(config_file: str | Path | None) -> list[Cap]:
    """The downsampling rules of the Zenoh JSON5 file ``config_file``; ValueError naming the file
    and the rule if a ``freq`` is not a positive finite number. A file that does not parse, or
    whose section has another shape, gives what it can: Zenoh itself then says what is wrong."""
    items = zsession.read_config_file(None if config_file is None else str(config_file)).get("downsampling", [])
    caps = []
    for i, item in enumerate(items if isinstance(items, list) else []):
        if not isinstance(item, dict) or not isinstance(item.get("rules"), list):
            continue
        flows = tuple(item.get("flows") or ("ingress", "egress"))
        for j, rule in enumerate(item["rules"]):
            if not isinstance(rule, dict) or "freq" not in rule:
                continue
            freq = rule["freq"]
            if isinstance(freq, bool) or not isinstance(freq, (int, float)) or not math.isfinite(freq) or freq <= 0:
                raise ValueError(f"{config_file}: downsampling[{i}].rules[{j}] ({rule.get('key_expr')}): freq must be "
                                 f"a positive number of samples per second, got {freq!r} (Zenoh would take a negative "
                                 "one as no cap and 0 as dropping everything)")
            caps.append(Cap(str(rule.get("key_expr")), float(freq), flows))
    return caps


def tightest_cap_hz(caps: list[Cap], key: str) -> float | None:
    """The lowest ``freq`` of the ``caps`` whose key expression matches ``key`` (None: uncapped)."""
    matching = [c.freq for c in caps if zenoh.KeyExpr(c.key_expr).intersects(zenoh.KeyExpr(key))]
    return min(matching, default=None)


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
        caps = downsampling_caps(config_file)
        session = zsession.open_session(settings)
    except Exception as exc:
        log.error("cannot start the router: %s", exc)
        return 2

    log.info("router %s up (config: %s; listen: %s)", session.zid(), config_file or "built-in",
             ", ".join(listen) if listen else "from config")
    if caps:
        log.info("downsampling: %s", "; ".join(map(str, caps)))
    else:
        log.warning("no downsampling in the config: the hand stream is not capped")
    sessions: dict[str, str] = {}
    while not stop.wait(POLL_S):
        sessions = _log_session_changes(session, sessions)
    log.info("stopping router")
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
