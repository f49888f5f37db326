"""Opening Zenoh sessions and declaring publishers with per-key QoS (docs/design.md).

Station and site are Zenoh *clients* of a router by default: each needs only an
outbound connection, which is how the system crosses networks and NATs.

Configuration precedence: Zenoh's defaults < ``--config FILE`` (Zenoh's own JSON5
format, as ``zenohd`` reads it) < ``--mode`` / ``--connect`` / ``--listen`` flags.

Reconnection: unless the config file sets them, connecting retries for ever
(``connect/timeout_ms = -1``, ``connect/exit_on_failure = false``) with a short
back-off, so a client started before its router connects once the router appears,
and a session whose router restarts reconnects by itself.

Waiting for the router (:func:`open_session` with ``stop`` or ``settings.give_up_s``, what
``hmi-site`` and ``hmi-station`` do): Zenoh's ``open`` blocks in native code, where no Python
signal handler runs, so it runs in a thread of its own while the caller's thread waits: it logs
every ``WAIT_LOG_EVERY_S`` that no router answers yet, returns None within ``WAIT_POLL_S`` of
``stop`` being set (SIGINT and SIGTERM set it while it waits, in the main thread), and raises
:class:`RouterUnreachable` after ``give_up_s`` (``--router-timeout-s``, default
``DEFAULT_GIVE_UP_S``; 0: wait for ever). The session is opened once; after that Zenoh
reconnects by itself as above.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import re
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from shared import messages

log = logging.getLogger(__name__)

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
MODES = ("client", "peer", "router")

#: Retry back-off while connecting and reconnecting.
RETRY_JSON5 = "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}"
#: how long hmi-site and hmi-station wait for their router at start before exit 1 (s)
DEFAULT_GIVE_UP_S = 30.0
WAIT_POLL_S = 0.05
WAIT_LOG_EVERY_S = 5.0


class RouterUnreachable(TimeoutError):
    """No router answered within ``give_up_s`` (:func:`open_session`)."""


@dataclass
class ZenohSettings:
    """Where and how a process joins the Zenoh network."""

    mode: str = "client"
    connect: list[str] = field(default_factory=lambda: [DEFAULT_ROUTER])
    listen: list[str] = field(default_factory=list)
    config_file: str | None = None
    #: give up opening the session after this long (s); None: wait as Zenoh does, 0: for ever
    give_up_s: float | None = None

    def validate(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {self.mode!r}")
        if self.mode == "client" and not self.connect and self.config_file is None:
            raise ValueError("connect: a client needs at least one router endpoint")
        if self.give_up_s is not None and not 0 <= self.give_up_s <= 86400:
            raise ValueError(f"--router-timeout-s: expected 0 (for ever) to 86400 s, got {self.give_up_s}")
        for endpoint in [*self.connect, *self.listen]:
            if "/" not in endpoint:
                raise ValueError(f"endpoint {endpoint!r}: expected <proto>/<address>, e.g. {DEFAULT_ROUTER}")


@dataclass(frozen=True)
class QoS:
    priority: zenoh.Priority
    congestion_control: zenoh.CongestionControl
    express: bool


#: Per-message-type QoS. Hand samples are express and dropped under congestion: a late sample is
#: worth less than the next one. An E-stop is never dropped and has the one priority above the
#: hand stream's, so that Zenoh's per-priority queues send it ahead of a backlog of hand samples.
#: Camera frames (JPEG payload, :class:`~shared.messages.CameraFrame` attachment) yield to
#: everything else.
QOS: dict[str, QoS] = {
    messages.HandSample.TYPE: QoS(zenoh.Priority.INTERACTIVE_HIGH, zenoh.CongestionControl.DROP, True),
    messages.EStop.TYPE: QoS(zenoh.Priority.REAL_TIME, zenoh.CongestionControl.BLOCK, True),
    messages.RobotState.TYPE: QoS(zenoh.Priority.DATA_HIGH, zenoh.CongestionControl.DROP, False),
    messages.SceneState.TYPE: QoS(zenoh.Priority.DATA, zenoh.CongestionControl.DROP, False),
    # camera frames: lowest data priority, dropped under congestion, never ahead of a hand sample
    messages.CameraFrame.TYPE: QoS(zenoh.Priority.DATA_LOW, zenoh.CongestionControl.DROP, False),
}


def add_arguments(parser: argparse.ArgumentParser, default_mode: str = "client",
                  config_flag: str = "--config", give_up_flag: bool = False) -> None:
    """Add ``--mode``, ``--connect``, ``--listen``, ``--config`` to a CLI.

    ``config_flag`` renames the Zenoh config file flag (e.g. ``--zenoh-config``) for a CLI whose
    ``--config`` is its own settings file; the value is ``args.zenoh_config`` either way.
    ``give_up_flag`` adds ``--router-timeout-s`` for a CLI that opens its session with a ``stop``
    (:func:`open_session`)."""
    g = parser.add_argument_group("zenoh connection")
    g.add_argument("--mode", choices=MODES, default=None,
                   help=f"Zenoh mode of this process (default: {default_mode})")
    g.add_argument("--connect", action="append", metavar="ENDPOINT", default=None,
                   help=f"endpoint to connect to, repeatable (default: {DEFAULT_ROUTER} for a client)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT", default=None,
                   help="endpoint to listen on, repeatable (e.g. tcp/0.0.0.0:7447)")
    g.add_argument(config_flag, dest="zenoh_config", metavar="FILE", default=None,
                   help="Zenoh JSON5 config file (the format zenohd reads); flags override it")
    if give_up_flag:
        g.add_argument("--router-timeout-s", dest="give_up_s", type=float, default=DEFAULT_GIVE_UP_S, metavar="S",
                       help="at start, wait at most S seconds for the router (logging every "
                       f"{WAIT_LOG_EVERY_S:g} s that none answers), then exit with status 1; 0 = wait for ever "
                       f"(default {DEFAULT_GIVE_UP_S:g}). SIGINT/SIGTERM end the wait at once. Once connected, a lost "
                       "router is reconnected for ever")
    parser.set_defaults(_zenoh_default_mode=default_mode)


def settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    """The :class:`ZenohSettings` that the CLI flags of :func:`add_arguments` describe."""
    mode = args.mode or args._zenoh_default_mode
    connect = args.connect
    if connect is None:
        connect = [DEFAULT_ROUTER] if mode == "client" and args.zenoh_config is None else []
    s = ZenohSettings(mode=mode, connect=connect, listen=args.listen or [], config_file=args.zenoh_config,
                      give_up_s=getattr(args, "give_up_s", None))
    s.validate()
    return s


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """Build the ``zenoh.Config`` for ``settings`` (file first, then flags, then retry defaults)."""
    settings.validate()
    if settings.config_file is not None:
        path = Path(settings.config_file)
        if not path.is_file():
            raise ValueError(f"{path}: no such Zenoh config file")
        try:
            cfg = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh.ZError; message says what is wrong
            key = _refused_key(read_config_file(str(path)))
            where = f" (key '{key}')" if key else ""
            raise ValueError(f"{path}: not a usable Zenoh config{where}: {zenoh_message(exc)}") from None
    else:
        cfg = zenoh.Config()
        # No multicast scouting unless asked for: the topology is explicit (clients → router).
        cfg.insert_json5("scouting/multicast/enabled", "false")
    explicit_file = read_config_file(settings.config_file)
    cfg.insert_json5("mode", json.dumps(settings.mode))
    if settings.connect:
        cfg.insert_json5("connect/endpoints", json.dumps(settings.connect))
    if settings.listen:
        cfg.insert_json5("listen/endpoints", json.dumps(settings.listen))
    if "connect" not in explicit_file or "timeout_ms" not in explicit_file.get("connect", {}):
        cfg.insert_json5("connect/timeout_ms", "-1")
        cfg.insert_json5("connect/exit_on_failure", "false")
        cfg.insert_json5("connect/retry", RETRY_JSON5)
    return cfg


def zenoh_message(exc: Exception) -> str:
    """What a Zenoh error says, without its Rust wrapping: ``JSON error: Message { msg: "unknown
    field `frequency`, expected `key_expr` or `freq`", location: Some(Location { line: 2, column:
    73 }) } at /root/.cargo/.../lib.rs:1484.`` → ``unknown field `frequency`, expected `key_expr`
    or `freq` (line 2, column 73)``; another text as it is, less the source location."""
    text = str(exc)
    found = re.search(r'msg: "(.*?)", location: (?:Some\(Location \{ line: (\d+), column: (\d+) \}\)|None)', text,
                      re.DOTALL)
    if found is None:
        return re.sub(r" at \S+\.rs:\d+\.?$", "", text.strip())
    message, line, column = found.groups()
    message = re.sub(r" at \S+\.rs:\d+\.?$", "", message)
    return f"{message} (line {line}, column {column})" if line else message


def read_config_file(path: str | None) -> dict:
    """The parsed JSON5 config file ({} without one, or if it does not parse: Zenoh says why)."""
    if path is None:
        return {}
    import json5

    try:
        data = json5.loads(Path(path).read_text())
    except Exception:
        return {}
    return data if isinstance(data, dict) else {}


def _refused_key(data: dict, prefix: str = "") -> str | None:
    """The first (deepest) key of a parsed Zenoh config file that Zenoh refuses, e.g.
    ``listen/endpoints``: Zenoh's own message gives only a line and column for a bad value."""
    for key, value in data.items():
        path = f"{prefix}{key}"
        try:
            zenoh.Config().insert_json5(path, json.dumps(value))
        except Exception:  # zenoh.ZError: an unknown key, or a bad value somewhere below a known one
            try:
                zenoh.Config().get_json(path)
            except Exception:
                return path
            return (_refused_key(value, path + "/") if isinstance(value, dict) else None) or path
    return None


def open_session(settings: ZenohSettings, stop: threading.Event | None = None) -> zenoh.Session | None:
    """Open a Zenoh session; a client blocks until its router answers (retrying).

    With ``stop`` or ``settings.give_up_s`` (module docstring): None once ``stop`` is set (by
    the caller, or SIGINT/SIGTERM while waiting in the main thread), :class:`RouterUnreachable`
    after ``give_up_s``; Zenoh's errors (a bad endpoint, a refused login) are raised as they are."""
    cfg = zenoh_config(settings)
    where = ", ".join(settings.connect) or "(config file endpoints)"
    log.info("opening zenoh %s session (connect: %s; listen: %s)", settings.mode, where,
             ", ".join(settings.listen) or "-")
    if stop is None and settings.give_up_s is None:
        session = zenoh.open(cfg)
    else:
        session = _open_interruptibly(cfg, where, stop or threading.Event(), settings.give_up_s or 0.0)
        if session is None:
            return None
    log.info("zenoh session %s open", session.zid())
    return session


def _open_interruptibly(cfg: zenoh.Config, where: str, stop: threading.Event, give_up_s: float):
    """``zenoh.open(cfg)`` in a thread, waited for as :func:`open_session` says."""
    done = threading.Event()
    lock = threading.Lock()
    outcome: list = []  # [session or exception], or [None] once the waiter gave up

    def opener() -> None:
        try:
            result = zenoh.open(cfg)
        except Exception as exc:  # zenoh.ZError: a bad endpoint, a refused login
            result = exc
        with lock:
            abandoned = bool(outcome)
            if not abandoned:
                outcome.append(result)
        if abandoned and isinstance(result, zenoh.Session):
            result.close()  # the waiter has gone: nobody else would close it
        done.set()

    restore = contextlib.ExitStack()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            restore.callback(signal.signal, sig, signal.signal(sig, lambda signum, frame: stop.set()))
    with restore:
        threading.Thread(target=opener, name="zenoh-open", daemon=True).start()
        start = last_log = time.monotonic()
        while not done.wait(WAIT_POLL_S):
            now = time.monotonic()
            give_up = bool(give_up_s) and now - start >= give_up_s
            if stop.is_set() or give_up:
                with lock:
                    if not outcome:
                        outcome.append(None)
                if outcome[0] is not None:
                    break  # opened meanwhile
                if give_up:
                    raise RouterUnreachable(f"no router answered at {where} within {give_up_s:g} s")
                log.warning("stopped while waiting for a router at %s", where)
                return None
            if now - last_log >= WAIT_LOG_EVERY_S:
                last_log = now
                log.warning("no router answers at %s after %.0f s; retrying%s", where, now - start,
                            f" (giving up after {give_up_s:g} s)" if give_up_s else "")
    result = outcome[0]
    if isinstance(result, Exception):
        raise result
    return result


def declare_publisher(session: zenoh.Session, key: str, message_type: type[messages.Message]):
    """Publisher on ``key`` with the QoS of ``message_type`` (see :data:`QOS`)."""
    qos = QOS[message_type.TYPE]
    return session.declare_publisher(
        key,
        priority=qos.priority,
        congestion_control=qos.congestion_control,
        express=qos.express,
    )
