"""Loopback integration through a real ``hmi-router`` subprocess: real Zenoh client sessions."""

from __future__ import annotations

import queue
import subprocess
import sys
import threading
import time

import pytest

from experiment.processes import Router, free_port
from shared import keys, messages, session


def _hand(seq: int) -> messages.HandSample:
    return messages.HandSample(
        seq=seq, t=time.time(), t_capture=time.time(), frame=seq, tracking=True,
        position_m=(1e-5 * seq, 0.0, 1.0), orientation_wxyz=(1, 0, 0, 0), grip_closed=seq % 2 == 0,
        aperture_m=0.05, markers_m=((0, 0, 1), (0.05, 0, 1), (0, 0.05, 1)),
    )


class Receiver:
    """Subscribes to the hand key and queues decoded samples."""

    def __init__(self, zsession, robot: str = "arm0"):
        self.samples: queue.Queue = queue.Queue()
        self.seqs: list[int] = []
        self.sub = zsession.declare_subscriber(keys.hand(robot), self._on_sample)

    def _on_sample(self, sample) -> None:
        msg = messages.decode(sample.payload.to_bytes(), messages.HandSample)
        self.seqs.append(msg.seq)
        self.samples.put(msg)

    def wait_for(self, predicate, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                msg = self.samples.get(timeout=0.05)
            except queue.Empty:
                continue
            if predicate(msg):
                return msg
        return None


def _stream_until(pub, receiver: Receiver, first_seq: int, timeout_s: float):
    """Publish increasing samples every 20 ms until one arrives; return (seq received, seconds)."""
    t0 = time.monotonic()
    seq = first_seq
    while time.monotonic() - t0 < timeout_s:
        pub.put(_hand(seq).encode())
        got = receiver.wait_for(lambda m: m.seq >= first_seq, 0.02)
        if got is not None:
            return got.seq, time.monotonic() - t0
        seq += 1
    return None, timeout_s


def _wait_for_text(path, text: str, timeout_s: float = 5.0, count: int = 1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.read_text().count(text) >= count:
            return True
        time.sleep(0.05)
    return False


def test_two_clients_exchange_hand_samples(uncapped_router_endpoint):
    settings = session.ZenohSettings(connect=[uncapped_router_endpoint])
    a, b = session.open_session(settings), session.open_session(settings)
    try:
        rx = Receiver(b)
        pub = session.declare_publisher(a, keys.hand("arm0"), messages.HandSample)
        seq, _ = _stream_until(pub, rx, 0, 5.0)
        assert seq is not None, "no sample crossed the router"
        for i in range(1000, 1100):  # paced like a camera running fast (500 Hz)
            pub.put(_hand(i).encode())
            time.sleep(0.002)
        last = rx.wait_for(lambda m: m.seq == 1099, 3.0)
        assert last is not None and last.position_m[0] == pytest.approx(0.01099)
        assert last.grip_closed is False
        burst = [q for q in rx.seqs if q >= 1000]
        assert burst == sorted(set(burst)), "samples arrived out of order or twice"
        assert len(burst) >= 90, f"only {len(burst)} of 100 paced samples arrived"
    finally:
        a.close()
        b.close()


def test_sessions_reconnect_after_router_restart(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = Router(listen=[endpoint], log_file=tmp_path / "router.log").start()
    settings = session.ZenohSettings(connect=[endpoint])
    a, b = session.open_session(settings), session.open_session(settings)
    try:
        rx = Receiver(b)
        pub = session.declare_publisher(a, keys.hand("arm0"), messages.HandSample)
        assert _stream_until(pub, rx, 0, 5.0)[0] is not None
        assert _wait_for_text(tmp_path / "router.log", "(client) joined"), "router did not log the sessions"
        router.kill()  # a crash, not a clean shutdown
        time.sleep(0.5)
        router = Router(listen=[endpoint], log_file=tmp_path / "router.log").start()
        seq, took_s = _stream_until(pub, rx, 10_000, 10.0)
        assert seq is not None, "traffic did not resume after the router restarted"
        assert took_s < 5.0
        assert _wait_for_text(tmp_path / "router.log", "(client) joined", count=4)
    finally:
        a.close()
        b.close()
        assert _wait_for_text(tmp_path / "router.log", "(client) left"), "router did not log sessions leaving"
        router.stop()


def test_client_started_before_router_connects_when_it_appears(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = session.ZenohSettings(connect=[endpoint])
    opened: list = []
    opener = threading.Thread(target=lambda: opened.append(session.open_session(settings)), daemon=True)
    opener.start()
    time.sleep(1.0)
    assert not opened, "a client session opened without any router"
    with Router(listen=[endpoint], log_file=tmp_path / "router.log"):
        opener.join(timeout=10.0)
        assert opened, "client did not connect once the router appeared"
        b = session.open_session(settings)
        a = opened[0]
        try:
            rx = Receiver(b)
            pub = session.declare_publisher(a, keys.hand("arm0"), messages.HandSample)
            assert _stream_until(pub, rx, 0, 5.0)[0] is not None
        finally:
            a.close()
            b.close()


def test_router_exits_cleanly_on_sigterm_and_refuses_bad_config(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = Router(listen=[endpoint], log_file=tmp_path / "router.log").start()
    assert _wait_for_text(tmp_path / "router.log", "up (config")
    assert router.stop() == 0
    assert "stopping router" in (tmp_path / "router.log").read_text()
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 'router', listen: { endpoints: 42 } }")
    out = subprocess.run([sys.executable, "-m", "shared.router", "--config", str(bad)],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 2
    assert "bad.json5" in out.stderr


def test_protocol_doc_example_is_understood_by_the_codec(router_endpoint, tmp_path):
    """The plain Zenoh + msgpack client in docs/protocol.md produces valid HandSamples."""
    from pathlib import Path

    doc = (Path(__file__).parents[2] / "docs" / "protocol.md").read_text()
    code = doc.split("```python\n", 1)[1].split("```", 1)[0]
    script = tmp_path / "client.py"
    script.write_text(code.replace("tcp/127.0.0.1:7447", router_endpoint))
    listener = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
    try:
        rx = Receiver(listener)
        alive: list = []
        listener.liveliness().declare_subscriber(keys.alive("arm0", "station"), lambda s: alive.append(s.kind))
        out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        time.sleep(0.3)
        assert len(rx.seqs) >= 25 and rx.seqs == sorted(rx.seqs)
        assert alive, "the example's liveliness token was not seen"
    finally:
        listener.close()
