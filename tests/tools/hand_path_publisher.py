"""Scripted operator station for the network tests: streams a known hand path.

Publishes ``HandSample`` messages on ``hmi/<robot>/hand`` at ``--rate-hz`` with the
station's QoS (``shared.session.declare_publisher``) and holds the station's
liveliness token ``hmi/<robot>/alive/station`` while it runs, like ``hmi-station``.

The palm moves on a circle of ``--radius-m`` in the console frame's x-y plane
(camera axes, metres) around (0, 0, 0.8) m, one turn per ``--period-s``; the
orientation is constant and the grip open. Sample ``k`` is the camera's frame ``k``,
taken ``k / --rate-hz`` s after the start: when this process stalls, the frames it
missed are skipped (a gap in ``seq``), as a camera drops them, so ``seq`` tells the
time of the path. Sequence numbers start at ``--seq-start``, so a test can tell two
publishers' samples apart; ``--key`` puts them on another key (to test that the
router refuses it).

Runs for ``--duration-s`` (0: until SIGTERM/SIGINT). Logs to stderr; prints one
JSON line ``{"ready": true}`` once the session is open and ``{"sent": N}`` at the end.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import threading
import time

from shared import keys, messages, session
from shared.logs import setup_logging

log = logging.getLogger("hmi.test.hand_path")

#: Palm → thumb tip and palm → index tip in the console frame (m), open hand.
THUMB_OFFSET_M = (0.06, -0.02, 0.0)
INDEX_OFFSET_M = (0.02, -0.09, 0.0)


def hand_sample(seq: int, frame: int, elapsed_s: float, radius_m: float, period_s: float) -> messages.HandSample:
    """The sample of the circular path at ``elapsed_s`` after the start."""
    phase = 2.0 * math.pi * elapsed_s / period_s
    palm = (radius_m * math.cos(phase), radius_m * math.sin(phase), 0.8)
    thumb = tuple(p + o for p, o in zip(palm, THUMB_OFFSET_M))
    index = tuple(p + o for p, o in zip(palm, INDEX_OFFSET_M))
    now = time.time()
    return messages.HandSample(
        seq=seq, t=now, t_capture=now, frame=frame, tracking=True,
        position_m=palm, orientation_wxyz=(1.0, 0.0, 0.0, 0.0),
        grip_closed=False, aperture_m=math.dist(thumb, index),
        markers_m=(palm, thumb, index),
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    session.add_arguments(p)
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT, help="robot id (default %(default)s)")
    p.add_argument("--key", default=None,
                   help="publish on this key instead of hmi/<robot>/hand (to test access control)")
    p.add_argument("--rate-hz", type=float, default=30.0, help="samples per second (default 30)")
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this long (default: on SIGTERM)")
    p.add_argument("--radius-m", type=float, default=0.05, help="radius of the palm's circle (default 0.05)")
    p.add_argument("--period-s", type=float, default=4.0, help="time for one turn (default 4)")
    p.add_argument("--seq-start", type=int, default=0, help="first sequence number (default 0)")
    args = p.parse_args(argv)
    if args.rate_hz <= 0 or args.period_s <= 0 or args.duration_s < 0 or args.seq_start < 0:
        p.error("--rate-hz and --period-s must be > 0, --duration-s and --seq-start ≥ 0")
    setup_logging("info")
    try:
        settings = session.settings_from_args(args)
        zs = session.open_session(settings)
    except Exception as exc:
        log.error("cannot open the zenoh session: %s", exc)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    token = zs.liveliness().declare_token(keys.alive(args.robot, "station"))
    pub = session.declare_publisher(zs, args.key or keys.hand(args.robot), messages.HandSample)
    print(json.dumps({"ready": True}), flush=True)
    period = 1.0 / args.rate_hz
    start = time.monotonic()
    sent, frame = 0, -1
    while not stop.is_set():
        elapsed = time.monotonic() - start
        if args.duration_s and elapsed >= args.duration_s:
            break
        # as a camera: frame k at k periods; after a stall of this process the frames it missed
        # are gone (a gap in seq), not sent late in a burst
        frame = max(frame + 1, int(elapsed / period))
        pub.put(hand_sample(args.seq_start + frame, frame, elapsed, args.radius_m, args.period_s).encode())
        sent += 1
        stop.wait(max(0.0, start + (frame + 1) * period - time.monotonic()))
    token.undeclare()
    pub.undeclare()
    zs.close()
    log.info("sent %d hand samples", sent)
    print(json.dumps({"sent": sent}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
