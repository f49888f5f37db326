"""Zenoh subscriber for the network tests: prints what arrives, one JSON line each.

``--key K`` subscribes to samples (``--decode hand|state`` decodes them with
``shared.messages`` and prints the fields), ``--liveliness K`` to liveliness tokens.
The first line is ``{"ready": true}`` once the session is open and the subscriber
declared, or ``{"ready": false, "error": ...}`` (exit 1) if the session does not open
within ``--open-timeout-s`` (a refused login, for instance). Then one line per
sample: ``{"rx_t": UNIX s, "key": ..., "kind": "PUT"|"DELETE", "msg": {...}}``
(or ``"error"`` for a payload that does not decode). Runs until SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

import zenoh

from shared import messages, session

DECODERS = {"hand": messages.HandSample, "state": messages.RobotState}
_print_lock = threading.Lock()


def emit(doc: dict) -> None:
    with _print_lock:
        print(json.dumps(doc), flush=True)


def on_sample(decode: type[messages.Message] | None, sample: zenoh.Sample) -> None:
    doc = {"rx_t": time.time(), "key": str(sample.key_expr), "kind": str(sample.kind).rsplit(".", 1)[-1]}
    if decode is not None:
        try:
            doc["msg"] = messages.to_dict(messages.decode(sample.payload.to_bytes(), expect=decode))
        except messages.ProtocolError as exc:
            doc["error"] = str(exc)
    emit(doc)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    session.add_arguments(p)
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--key", help="key expression to subscribe to")
    what.add_argument("--liveliness", metavar="KEY", help="liveliness key expression to watch")
    p.add_argument("--decode", choices=sorted(DECODERS), help="decode payloads as this message type")
    p.add_argument("--open-timeout-s", type=float, default=None,
                   help="give up opening the session after this long (default: the config's)")
    args = p.parse_args(argv)
    cfg = session.zenoh_config(session.settings_from_args(args))
    if args.open_timeout_s is not None:
        cfg.insert_json5("connect/timeout_ms", str(int(args.open_timeout_s * 1000)))
        cfg.insert_json5("connect/exit_on_failure", "true")
    try:
        zs = zenoh.open(cfg)
    except Exception as exc:  # zenoh.ZError: login refused, router unreachable
        emit({"ready": False, "error": str(exc)})
        return 1
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    decode = DECODERS.get(args.decode)
    if args.key:
        sub = zs.declare_subscriber(args.key, lambda s: on_sample(decode, s))
    else:
        sub = zs.liveliness().declare_subscriber(args.liveliness, lambda s: on_sample(None, s), history=True)
    emit({"ready": True, "zid": str(zs.zid())})
    stop.wait()
    sub.undeclare()
    zs.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
