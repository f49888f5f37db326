"""``hmi-replay``: republish an MCAP recording of ``hmi-record`` with its timing.

Each record is sent at its log time (receive time in the recorded session) relative to the first,
divided by ``--rate``: messages are re-encoded through the codec and put with their type's QoS
(``shared.session.QOS``), camera JPEGs with their attachment, and recorded liveliness changes
become this process's own tokens (declared, undeclared), so a site sees a station come and go.
Message stamps (``t``, and ``t_capture`` of hand samples) are moved onto the replay's clock by the
same map as the send times (``t' = start + (t - first) / rate``) so that a site's freshness checks
accept them; ``--no-restamp`` sends them as recorded. ``--keys hand,estop,alive/station`` replays
only those keys (to drive a site: its own ``state``/``scene`` would collide), ``--robot`` replays
under another robot id.

The whole file is read and checked before Zenoh is opened: a file that is not MCAP, is truncated, or
holds a record ``hmi-record`` does not write ends with a message and exit status 2.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader

from recording import cli_support
from recording.schemas import RecordingError, WireSample, to_wire
from shared import keys, messages
from shared import session as zsession
from shared.logs import setup_logging

log = logging.getLogger("hmi.replay")


@dataclass(frozen=True)
class Entry:
    """One record to send: ``offset_s`` after the first record's log time."""

    offset_s: float
    suffix: str  # the key after hmi/<robot>/
    sample: WireSample


def read_recording(path: Path, only: list[str] | None = None) -> tuple[list[Entry], float]:
    """Every record of an ``hmi-record`` file in log-time order, and the first log time (UNIX s).

    ``only``: key suffixes (after ``hmi/<robot>/``) to keep. Raises RecordingError."""
    entries: list[Entry] = []
    first_ns = None
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                parts = channel.topic.split("/", 2)
                if len(parts) != 3 or parts[0] != keys.PREFIX:
                    raise RecordingError(f"channel {channel.topic!r} is not an hmi/<robot>/... key")
                if only is not None and parts[2] not in only:
                    continue
                sample = to_wire(channel.topic, schema.name if schema else "", message.data)
                first_ns = message.log_time if first_ns is None else first_ns
                entries.append(Entry((message.log_time - first_ns) * 1e-9, parts[2], sample))
    except OSError as exc:
        raise RecordingError(f"cannot read it: {exc.strerror}") from None
    except (McapError, EOFError, ValueError, KeyError, IndexError) as exc:  # mcap's errors for broken files
        if isinstance(exc, RecordingError):
            raise
        raise RecordingError(f"not a readable MCAP file ({type(exc).__name__}: {exc})") from None
    return entries, (first_ns or 0) * 1e-9


class Replayer:
    """Sends entries on a Zenoh session under ``robot``, on a clock ``start + offset / rate``."""

    def __init__(self, session, robot: str, rate: float, restamp: bool, first_s: float) -> None:
        self.session, self.robot, self.rate, self.restamp, self.first_s = session, robot, rate, restamp, first_s
        self.publishers: dict[str, object] = {}
        self.tokens: dict[str, object] = {}
        self.start_s = 0.0
        self.sent = 0

    def _publisher(self, key: str, sample: WireSample):
        if key not in self.publishers:
            if sample.kind == "message":
                self.publishers[key] = zsession.declare_publisher(self.session, key, type(sample.message))
            else:  # camera frames: low priority, dropped under congestion
                import zenoh

                self.publishers[key] = self.session.declare_publisher(
                    key, priority=zenoh.Priority.DATA_LOW, congestion_control=zenoh.CongestionControl.DROP)
        return self.publishers[key]

    def _moved(self, t_s: float) -> float:
        return self.start_s + (t_s - self.first_s) / self.rate

    def send(self, entry: Entry) -> None:
        key = f"{keys.PREFIX}/{self.robot}/{entry.suffix}"
        sample = entry.sample
        if sample.kind == "liveliness":
            if sample.alive and key not in self.tokens:
                self.tokens[key] = self.session.liveliness().declare_token(key)
            elif not sample.alive and key in self.tokens:
                self.tokens.pop(key).undeclare()
        elif sample.kind == "camera":
            self._publisher(key, sample).put(sample.payload, attachment=sample.attachment)
        else:
            payload = sample.payload
            if self.restamp:
                moved = {"t": self._moved(sample.message.t)}
                if isinstance(sample.message, messages.HandSample):
                    moved["t_capture"] = self._moved(sample.message.t_capture)
                payload = messages.replace(sample.message, **moved).encode()
            self._publisher(key, sample).put(payload)
        self.sent += 1

    def run(self, entries: list[Entry], stop: threading.Event) -> None:
        self.start_s = time.time()
        t0 = time.monotonic()
        for entry in entries:
            delay = t0 + entry.offset_s / self.rate - time.monotonic()
            if delay > 0 and stop.wait(delay):
                break
            self.send(entry)

    def close(self) -> None:
        for token in self.tokens.values():
            token.undeclare()
        for publisher in self.publishers.values():
            publisher.undeclare()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hmi-replay",
        description="Republish an hmi-record MCAP file over Zenoh with its timing, so that a site or the "
                    "operator page can be driven from a recorded session.",
        epilog="Example (drive a site): hmi-replay session.mcap --keys hand,estop,alive/station")
    cli_support.add_common_arguments(p)
    p.add_argument("file", type=Path, metavar="FILE.mcap", help="recording made by hmi-record")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed, 2 = twice as fast (default 1)")
    p.add_argument("--keys", default=None, metavar="K1,K2",
                   help="only these keys, as the part after hmi/<robot>/ (e.g. hand,estop,alive/station; "
                        "default: all)")
    p.add_argument("--robot", type=cli_support.robot_id, default=None,
                   help="replay under this robot id (default: the recorded one)")
    p.add_argument("--no-restamp", dest="restamp", action="store_false",
                   help="send message stamps (t, t_capture) as recorded instead of moved to now")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    if not 0.01 <= args.rate <= 100:
        parser.error("--rate must be within 0.01..100")
    settings = cli_support.settings(parser, args)
    only = [k.strip() for k in args.keys.split(",") if k.strip()] if args.keys is not None else None
    if only is not None and not only:
        parser.error("--keys: give at least one key")
    try:
        entries, first_s = read_recording(args.file, only)
    except RecordingError as exc:
        log.error("%s: %s", args.file, exc)
        return 2
    if not entries:
        log.error("%s: no records%s", args.file, f" on keys {', '.join(only)}" if only else "")
        return 2
    recorded = {e.sample.key.split("/")[1] for e in entries}
    if args.robot is None and len(recorded) > 1:
        log.error("%s: records of several robots (%s): choose one with --robot", args.file, ", ".join(sorted(recorded)))
        return 2
    robot = args.robot or recorded.pop()
    stop = cli_support.stop_on_signals()
    session = cli_support.open_session(settings)
    if session is None:
        return 2
    replayer = Replayer(session, robot, args.rate, args.restamp, first_s)
    log.info("replaying %d records (%.1f s) of %s as robot %s at rate %g", len(entries),
             entries[-1].offset_s, args.file, robot, args.rate)
    try:
        replayer.run(entries, stop)
    finally:
        replayer.close()
        session.close()
    log.info("sent %d of %d records%s", replayer.sent, len(entries), " (stopped)" if stop.is_set() else "")
    return 0


if __name__ == "__main__":
    sys.exit(main())
