"""``hmi-record``: every sample on ``hmi/<robot>/**`` into an MCAP file (``recording.schemas``).

Subscribes ``hmi/<robot>/**`` (hand, state, scene, estop, camera JPEGs, anything else the system
puts there) and the liveliness tokens ``hmi/<robot>/alive/**`` (their current state first, then
every change) and writes each into its key's MCAP channel with the receive time as log time and the
sender's stamp (a message's ``t``, else the receive time) as publish time. A payload on a message
key that does not decode (``shared.messages.decode``) is counted, logged and not written: a
recording holds valid messages only. Ends on SIGINT/SIGTERM or after ``--duration``, then writes
the MCAP summary (counts per channel) and logs the counts per key. Exit status: 0 done, 2 bad
arguments or a file that cannot be written.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import sys
import threading
import time
from pathlib import Path

from mcap.writer import Writer

from recording import cli_support, schemas
from shared import keys, messages
from shared.logs import setup_logging

log = logging.getLogger("hmi.record")

PROFILE = "hmi-teleop"


class McapRecorder:
    """Thread-safe writer of Zenoh samples into one MCAP file; one channel per key, made on first use."""

    def __init__(self, path: Path, robot: str) -> None:
        self.file = open(path, "wb")
        self.writer = Writer(self.file)
        self.writer.start(profile=PROFILE, library=f"hmi-teleop hmi-record (robot {robot})")
        self.lock = threading.Lock()
        self.schema_ids: dict[str, int] = {}
        self.channel_ids: dict[str, int] = {}
        self.counts: collections.Counter[str] = collections.Counter()
        self.rejected: collections.Counter[str] = collections.Counter()
        self.closed = False

    def _channel(self, key: str, channel: schemas.Channel) -> int:
        if key not in self.channel_ids:
            if channel.schema_name not in self.schema_ids:
                self.schema_ids[channel.schema_name] = self.writer.register_schema(
                    channel.schema_name, "jsonschema", json.dumps(channel.schema).encode())
            self.channel_ids[key] = self.writer.register_channel(
                key, "json", self.schema_ids[channel.schema_name], metadata={"kind": channel.kind})
        return self.channel_ids[key]

    def write(self, key: str, record: dict, channel: schemas.Channel, log_time_s: float, publish_time_s: float) -> None:
        data = json.dumps(record, separators=(",", ":")).encode()
        with self.lock:
            if self.closed:
                return
            channel_id = self._channel(key, channel)
            self.writer.add_message(channel_id, log_time=int(log_time_s * 1e9), data=data,
                                    publish_time=int(publish_time_s * 1e9), sequence=self.counts[key])
            self.counts[key] += 1

    def on_sample(self, sample) -> None:
        """Subscriber callback: a put on ``hmi/<robot>/**``."""
        now = time.time()
        key = str(sample.key_expr)
        channel = schemas.channel_for(key)
        if channel is None or channel.kind == "liveliness":
            self._reject(key, "not a key of the protocol")
            return
        payload = sample.payload.to_bytes()
        if channel.kind == "camera":
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            self.write(key, schemas.camera_record(key, payload, attachment, now), channel, now, now)
            return
        try:
            record, t_sent = schemas.message_record(payload)
        except messages.ProtocolError as exc:
            self._reject(key, str(exc))
            return
        self.write(key, record, channel, now, t_sent)

    def on_liveliness(self, sample) -> None:
        """Liveliness subscriber callback: a token on ``hmi/<robot>/alive/**`` appeared or went."""
        import zenoh

        now = time.time()
        key = str(sample.key_expr)
        channel = schemas.channel_for(key)
        if channel is None or channel.kind != "liveliness":
            self._reject(key, "not a liveliness key of the protocol")
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        log.info("liveliness %s %s", key, "appeared" if alive else "gone")
        self.write(key, {"alive": alive}, channel, now, now)

    def _reject(self, key: str, reason: str) -> None:
        with self.lock:
            self.rejected[key] += 1
            n = self.rejected[key]
        if n <= 3 or n % 100 == 0:
            log.warning("not recorded (%d on %s so far): %s", n, key, reason)

    def close(self) -> None:
        with self.lock:
            if not self.closed:
                self.closed = True
                self.writer.finish()
                self.file.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hmi-record",
        description="Record every sample on hmi/<robot>/** (hand, state, scene, estop, liveliness, camera "
                    "JPEGs) into an MCAP file that Foxglove opens and hmi-replay plays back.",
        epilog="Example: hmi-record --robot arm0 --out session.mcap --duration 60")
    cli_support.add_common_arguments(p)
    p.add_argument("--robot", type=cli_support.robot_id, default=keys.DEFAULT_ROBOT,
                   help=f"robot id (default {keys.DEFAULT_ROBOT})")
    p.add_argument("--out", type=Path, required=True, metavar="FILE.mcap", help="MCAP file to write (replaced)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: until SIGINT/SIGTERM)")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    if args.duration is not None and not args.duration > 0:
        parser.error("--duration must be > 0")
    if args.out.suffix != ".mcap":
        parser.error(f"--out {args.out}: expected a file name ending in .mcap")
    if not args.out.parent.is_dir():
        parser.error(f"--out {args.out}: no such directory {args.out.parent}")
    settings = cli_support.settings(parser, args)
    try:
        recorder = McapRecorder(args.out, args.robot)
    except OSError as exc:
        log.error("--out %s: %s", args.out, exc.strerror)
        return 2
    stop = cli_support.stop_on_signals()
    prefix = f"{keys.PREFIX}/{args.robot}"
    try:
        session = cli_support.open_session(settings)
        if session is None:
            return 2
        try:
            declared = [session.declare_subscriber(f"{prefix}/**", recorder.on_sample),
                        session.liveliness().declare_subscriber(f"{prefix}/alive/**", recorder.on_liveliness,
                                                                history=True)]
            log.info("recording %s/** into %s%s", prefix, args.out,
                     f" for {args.duration:g} s" if args.duration else " until SIGINT/SIGTERM")
            stop.wait(args.duration)
            for d in declared:
                d.undeclare()
        finally:
            session.close()
    finally:
        recorder.close()
    log.info("wrote %s: %s", args.out, ", ".join(f"{k} {n}" for k, n in sorted(recorder.counts.items())) or "nothing")
    if recorder.rejected:
        log.warning("not recorded: %s", ", ".join(f"{k} {n}" for k, n in sorted(recorder.rejected.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
