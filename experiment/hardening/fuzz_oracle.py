"""The fuzzer's oracle: the verdict the site's intake (``robot_site.intake.link``) must give a payload,
worked out with the same codec and admission rules as the site's, so that every rejection of the
fuzz campaign (:mod:`experiment.hardening.fuzz`) is accounted for.

A fuzzed payload that would be *admitted* -- well-formed, fresh and newer than the station's
last sample, or any well-formed e-stop engage -- is by definition indistinguishable from the
sender's own: it is never sent (a valid-but-extreme sample is given a replayed or stale envelope
instead). Keeping strangers off
the keys is the router's access control (README, "Across networks"), not the decoder's (what
extreme values do when they are admitted is the campaign's ``wild`` phase).
"""

from __future__ import annotations

from dataclasses import dataclass

from robot_site.config import LinkConfig
from shared.messages import EStop, HandSample, ProtocolError, Rejection, decode

INVALID, STALE, FUTURE, REPLAYED = Rejection.INVALID, Rejection.STALE, Rejection.FUTURE, Rejection.REPLAYED
ACCEPTED = "accepted"
#: the fuzzer's clock and the site's are this machine's; delivery takes less than this (s)
DELIVERY_MARGIN_S = 0.2
#: the fuzzer's own e-stop source, whose order it keeps (the others it makes up are unknown to the site)
FUZZ_SOURCE = "fuzz"


def order_verdict(seq: int, t: float, last_seq: int | None, last_t: float | None, now: float,
                  cfg: LinkConfig) -> str | None:
    """What ``robot_site.intake.link``'s admission does with a well-formed message, seen from a sender
    whose clock is the site's and whose payload arrives within ``DELIVERY_MARGIN_S``: a rejection
    reason, ``ACCEPTED``, or None where delivery time could decide either way."""
    age = now - t
    if age > cfg.max_age_s:
        return STALE
    if -age > cfg.max_future_s + DELIVERY_MARGIN_S:
        return FUTURE
    if age > cfg.max_age_s - DELIVERY_MARGIN_S or -age > cfg.max_future_s:
        return None
    if last_seq is not None and seq <= last_seq:
        return REPLAYED if t < last_t + cfg.restart_after_s else None
    if last_t is not None and t <= last_t:
        return REPLAYED
    return ACCEPTED


@dataclass
class SenderOrder:
    """The newest ``seq`` and time one sender sent, and the ones before (as that sender knows
    them): the site may not have used the newest yet when a fuzzed payload overtakes it."""

    seq: int | None = None
    t: float | None = None
    previous_seq: int | None = None
    previous_t: float | None = None

    def sent(self, seq: int, t: float) -> None:
        self.previous_seq, self.previous_t = self.seq, self.t
        self.seq, self.t = seq, t


class Verdicts:
    """Expected verdict of a fuzzed payload on each key, from the codec and the admission rules."""

    def __init__(self, cfg: LinkConfig, hand: SenderOrder, estop: SenderOrder):
        self.cfg, self.hand, self.estop = cfg, hand, estop

    def of(self, key: str, payload: bytes, now: float) -> str | None:
        try:
            msg = decode(payload, expect=HandSample if key == "hand" else EStop)
        except ProtocolError:
            return INVALID
        if key == "hand":  # the site decodes its hand ring newest first: the newest legitimate
            # sample may still wait behind this payload, then the one before is its reference
            verdict = order_verdict(msg.seq, msg.t_capture, self.hand.seq, self.hand.t, now, self.cfg)
            before = order_verdict(msg.seq, msg.t_capture, self.hand.previous_seq, self.hand.previous_t, now, self.cfg)
            return verdict if before == verdict else None
        if msg.engage:  # a valid engage is honoured however late or out of order (robot_site.intake.link)
            return ACCEPTED
        known = self.estop if msg.source == FUZZ_SOURCE else SenderOrder()
        return order_verdict(msg.seq, msg.t, known.seq, known.t, now, self.cfg)
