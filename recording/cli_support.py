"""What ``hmi-record`` and ``hmi-replay`` share as command-line programs."""

from __future__ import annotations

import argparse
import logging
import signal
import threading

from shared import keys
from shared import session as zsession

log = logging.getLogger("hmi.recording")


def robot_id(text: str) -> str:
    """argparse type of ``--robot``: a valid robot id, else the reason as the usage error."""
    try:
        return keys.check_robot_id(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """The Zenoh connection flags and ``--log-level``."""
    zsession.add_arguments(parser)
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def settings(parser: argparse.ArgumentParser, args: argparse.Namespace) -> zsession.ZenohSettings:
    """The Zenoh settings of the flags; a usage error (exit 2) for bad ones."""
    try:
        return zsession.settings_from_args(args)
    except ValueError as exc:
        parser.error(f"bad connection settings: {exc}")


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (when called on the main thread)."""
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda signum, frame: stop.set())
    return stop


def open_session(settings: zsession.ZenohSettings):
    """A Zenoh session, or None after logging why it cannot be opened."""
    try:
        return zsession.open_session(settings)
    except Exception as exc:  # zenoh.ZError and config errors
        log.error("cannot open the Zenoh session: %s", exc)
        return None
