"""Publishing the station's estimates over Zenoh (docs/design.md).

One ``HandSample`` per frame on ``hmi/<robot>/hand`` (real-time, express, dropped under
congestion: see ``shared.session.QOS``) and a liveliness token on
``hmi/<robot>/alive/station`` for as long as the publisher is open, so that the site notices
a vanished station at once.
"""

from __future__ import annotations

import time

import msgspec
import zenoh

from shared import keys, messages
from shared.session import declare_publisher


class HandPublisher:
    """Publishes ``HandSample`` messages (``operator_station.estimate.to_message``) for robot ``robot``."""

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self.key = keys.hand(robot)
        self.publisher = declare_publisher(session, self.key, messages.HandSample)
        self.token = session.liveliness().declare_token(keys.alive(robot, "station"))
        self.seq = 0

    def publish(self, sample: messages.HandSample) -> messages.HandSample:
        """Stamp ``sample`` (this publisher's sequence number, UNIX time now), encode and put it; returns
        the stamped sample."""
        sample = msgspec.structs.replace(sample, seq=self.seq, t=time.time())
        self.publisher.put(sample.encode())
        self.seq += 1
        return sample

    def close(self) -> None:
        self.token.undeclare()
        self.publisher.undeclare()
