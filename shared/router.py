"""``hmi-router``: the Zenoh router that station and site connect to (docs/design.md).

A plain Zenoh router (``mode: router``) configured by ``deploy/router.json5`` -- Zenoh's
own JSON5 format, so the official ``zenohd -c deploy/router.json5`` can replace it. The shipped
router configs cap the hand stream with Zenoh's ``downsampling`` (docs/networks.md, "The hand
stream is capped"); at start the router logs each cap it applies, or that there is none, and refuses a
rule whose ``freq`` is not a positive number (Zenoh itself takes a negative one as no cap and 0
as dropping everything, without a word). It logs each session that joins or leaves (polled every
0.2 s) and exits cleanly on SIGINT or SIGTERM.

Closed by default: the shipped ``deploy/router.json5`` and the built-in fallback listen on the
loopback only. A router that would listen on any other address (Zenoh's own default for a router
without ``listen/endpoints`` is ``tcp/[::]:7447``) without authenticating its clients -- no
``transport/auth/usrpwd/dictionary_file`` and not every such endpoint TLS/QUIC with
``transport/link/tls/enable_mtls`` -- is refused (exit 2) unless started with
``--insecure-no-auth``, and then logs a warning naming the open endpoints at every start.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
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
#: where the router listens with no config file and no --listen: the loopback only
BUILTIN_LISTEN = "tcp/127.0.0.1:7447"
INSECURE_FLAG = "--insecure-no-auth"
#: Zenoh link protocols that never leave the host
LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe", "vsock")
#: link protocols on which ``transport/link/tls/enable_mtls`` authenticates the client
MTLS_PROTOCOLS = ("tls", "quic")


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
                   f"else a built-in router on {BUILTIN_LISTEN} without any cap). A config Zenoh refuses, or a "
                   "downsampling freq that is not a positive number: a message and exit status 2")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", default=None,
                   help="endpoint to listen on, repeatable; replaces the file's listen/endpoints "
                   "(e.g. tcp/127.0.0.1:7447, tls/0.0.0.0:7448). An address other than the loopback needs "
                   f"client authentication in the config (usrpwd or mTLS), or {INSECURE_FLAG}")
    p.add_argument(INSECURE_FLAG, action="store_true",
                   help="INSECURE: allow listening on addresses other than the loopback without authenticating "
                   "clients, so that anyone who reaches the port may drive the arm or release its e-stop (a "
                   "warning at every start). Without it such a router refuses to start, exit status 2")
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


def _is_local(endpoint: str) -> bool:
    """True if Zenoh ``endpoint`` (``proto/address[?config][#metadata]``) can only be reached from
    this host: a loopback address, ``localhost``, or a host-local protocol."""
    proto, _, address = endpoint.partition("/")
    if proto in LOCAL_PROTOCOLS:
        return True
    host = address.split("?", 1)[0].split("#", 1)[0].rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name, resolved by Zenoh: possibly any interface
        return False


def unauthenticated_endpoints(cfg: zenoh.Config) -> list[str]:
    """The listen endpoints of router config ``cfg`` reachable from other hosts by a client that
    need not authenticate (module docstring); [] for a closed router."""
    def get(key: str):
        try:
            return json.loads(cfg.get_json(key))
        except Exception:  # zenoh.ZError: a key this Zenoh does not have
            return None

    endpoints = get("listen/endpoints") or []
    if isinstance(endpoints, dict):  # Zenoh's per-mode form, {router: [...], peer: [...]}
        endpoints = endpoints.get("router") or []
    if get("transport/auth/usrpwd/dictionary_file"):
        return []
    mtls = get("transport/link/tls/enable_mtls") is True
    return [e for e in endpoints if not _is_local(e) and not (mtls and e.split("/", 1)[0] in MTLS_PROTOCOLS)]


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
    listen = args.listen or ([] if config_file else [BUILTIN_LISTEN])
    settings = zsession.ZenohSettings(mode="router", connect=args.connect or [], listen=listen,
                                      config_file=config_file)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.set())
    try:
        caps = downsampling_caps(config_file)
        open_endpoints = unauthenticated_endpoints(zsession.zenoh_config(settings))
        if open_endpoints and not args.insecure_no_auth:
            raise ValueError(f"listening on {', '.join(open_endpoints)} without authenticating clients would let "
                             "anyone who reaches the port drive the arm: listen on the loopback, configure usrpwd "
                             f"or mTLS (deploy/router-secure.json5), or start with {INSECURE_FLAG}")
        if open_endpoints:
            log.warning("INSECURE (%s): listening on %s without authentication: anyone who reaches it may drive "
                        "the arm and release its e-stop", INSECURE_FLAG, ", ".join(open_endpoints))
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
