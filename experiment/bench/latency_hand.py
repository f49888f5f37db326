"""The operator's hand of ``hmi-bench latency``: a scripted station, as a process of its own.

Publishes one ``HandSample`` per camera frame (``--rate-hz``, default 30) on ``hmi/<robot>/hand``
with the station's QoS and holds the station's liveliness token, as ``hmi-station`` does. Frame
``k`` is captured at ``--start + k / rate`` (UNIX s, this machine's clock, the site's too): its
``t_capture`` is that instant and the palm is where the path puts it then; ``t`` is stamped just
before the sample is published. A frame this process missed (a stall) is skipped, not sent late.

The path (:func:`palm_position`): the palm rests at (0, 0, 0.8) m in the console frame and makes
the moves of ``--moves`` (a JSON list of ``[onset_s, speed_m_s, duration_s]``, onsets after
``--start``): a step in velocity to ``speed_m_s`` at ``onset_s`` along image-up (console −y),
held for ``duration_s``, then rest; the moves alternate forth and back. Runs until the last move
has ended and ``--tail-s`` more, or SIGTERM; prints ``{"sent": N}`` on stdout at the end.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

import numpy as np

from shared import keys, messages, session
from shared.logs import setup_logging

#: the rest position of the palm (console frame, m) and the direction of the moves (image-up)
REST_M = np.array([0.0, 0.0, 0.8])
UP_IN_IMAGE = np.array([0.0, -1.0, 0.0])
#: the open hand's thumb and index tips from the palm (console frame, m)
THUMB_OFFSET_M = np.array([0.06, -0.02, 0.0])
INDEX_OFFSET_M = np.array([0.02, -0.09, 0.0])


def palm_position(t_s: float, moves: list[tuple[float, float, float]]) -> np.ndarray:
    """The palm (console frame, m) at ``t_s`` (s after the start) on the path of the module
    docstring: move ``i`` goes forth (even ``i``) or back along image-up."""
    along = 0.0
    for i, (onset_s, speed_m_s, duration_s) in enumerate(moves):
        along += (1.0 if i % 2 == 0 else -1.0) * speed_m_s * min(max(t_s - onset_s, 0.0), duration_s)
    return REST_M + along * UP_IN_IMAGE


def hand_sample(seq: int, t_capture: float, palm: np.ndarray) -> messages.HandSample:
    """The open, level hand with its palm at ``palm``, captured at ``t_capture``."""
    thumb, index = palm + THUMB_OFFSET_M, palm + INDEX_OFFSET_M
    return messages.HandSample(
        seq=seq, t=time.time(), t_capture=t_capture, frame=seq, tracking=True,
        position_m=tuple(palm.tolist()), orientation_wxyz=(1.0, 0.0, 0.0, 0.0), grip_closed=False,
        aperture_m=float(np.linalg.norm(thumb - index)),
        markers_m=(tuple(palm.tolist()), tuple(thumb.tolist()), tuple(index.tolist())))


def _moves(text: str) -> list[tuple[float, float, float]]:
    moves = json.loads(text)
    if not isinstance(moves, list) or not all(
            isinstance(m, list) and len(m) == 3 and all(isinstance(x, (int, float)) and x >= 0 for x in m) for m in moves):
        raise argparse.ArgumentTypeError("expected a JSON list of [onset_s, speed_m_s, duration_s], all >= 0")
    return [tuple(float(x) for x in m) for m in moves]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiment.bench.latency_hand", description=__doc__.split("\n\n")[0])
    session.add_arguments(p)
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT, help="robot id (default %(default)s)")
    p.add_argument("--rate-hz", type=float, default=30.0, help="camera frames per second (default 30)")
    p.add_argument("--start", type=float, required=True, help="UNIX time (s) of frame 0 and of the moves' origin")
    p.add_argument("--moves", type=_moves, required=True, help="JSON list of [onset_s, speed_m_s, duration_s]")
    p.add_argument("--tail-s", type=float, default=1.0, help="rest after the last move (s, default 1)")
    args = p.parse_args(argv)
    if not 1.0 <= args.rate_hz <= 1000.0 or args.tail_s < 0:
        p.error("--rate-hz within [1, 1000], --tail-s >= 0")
    setup_logging("warning")
    zs = session.open_session(session.settings_from_args(args))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    token = zs.liveliness().declare_token(keys.alive(args.robot, "station"))
    pub = session.declare_publisher(zs, keys.hand(args.robot), messages.HandSample)
    period = 1.0 / args.rate_hz
    end_s = max((onset + duration for onset, _, duration in args.moves), default=0.0) + args.tail_s
    sent, frame = 0, -1
    while not stop.is_set():
        elapsed = time.time() - args.start
        if elapsed >= end_s:
            break
        if elapsed >= 0.0:
            frame = max(frame + 1, int(elapsed / period))
            t_capture = frame * period
            pub.put(hand_sample(frame + 1, args.start + t_capture, palm_position(t_capture, args.moves)).encode())
            sent += 1
        stop.wait(max(0.0, args.start + (frame + 1) * period - time.time()))
    token.undeclare()
    pub.undeclare()
    zs.close()
    print(json.dumps({"sent": sent}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
