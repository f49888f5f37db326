"""Sessions as MCAP: ``hmi-record`` and ``hmi-replay`` through a real router.

A short distributed run (router, ``hmi-site``, ``hmi-station --source synthetic:wave``, an E-stop
from this test) is recorded by an ``hmi-record`` process and read back with the ``mcap`` reader;
then ``hmi-replay`` drives a fresh site from the recording and that site goes through the same
modes. The router has no cap on the hand stream: the recorder is under test, and the cap drops a
real station's sample that follows the previous one by less than 20 ms (a frame that catches up
after a slow one), which the recorder then never sees.
"""

from __future__ import annotations

import base64
import json
import threading
import time

import cv2
import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader

from experiment.processes import Process
from recording import replay, schemas
from recording.record import main as record_main
from recording.replay import main as replay_main
from shared import keys, messages, session

ROBOT, REPLAY_ROBOT = "rec0", "rep0"
FRAMES = 150  # 5 s of station frames at 30 Hz
#: both sites: a dropout only after 1 s without a sample (not 150 ms), so that the modes are the
#: test's events (tracking, e-stop, release, the station gone) and not a stall of this loaded machine
SITE_TOML = "[link]\ntimeout_s = 1.0\nmax_age_s = 2.0\n"


class Modes:
    """The RobotState of ``robot`` received over Zenoh."""

    def __init__(self, zs, robot: str):
        self.states: list[messages.RobotState] = []
        self.lock = threading.Lock()
        self.sub = zs.declare_subscriber(keys.state(robot), self._on_state)

    def _on_state(self, sample) -> None:
        with self.lock:
            self.states.append(messages.decode(sample.payload.to_bytes(), messages.RobotState))

    def wait_for(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if any(predicate(s) for s in self.states):
                    return True
            time.sleep(0.02)
        return False

    def sequence(self) -> list[str]:
        with self.lock:
            return mode_sequence(s.mode for s in self.states)


def mode_sequence(modes) -> list[str]:
    """Modes with consecutive repeats removed."""
    out: list[str] = []
    for mode in modes:
        if not out or out[-1] != mode:
            out.append(mode)
    return out


def wait_for_text(path, text: str, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.is_file() and text in path.read_text():
            return
        time.sleep(0.05)
    raise AssertionError(f"no {text!r} in {path} after {timeout_s} s:\n" + (path.read_text() if path.is_file() else ""))


def run_out(process: Process, modes: Modes, log_file) -> None:
    """Wait for the station (or the replay of one) to end, then for the site's HOLD without its token."""
    process.proc.wait(60)
    assert process.proc.returncode == 0, log_file.read_text()
    assert modes.wait_for(lambda s: s.mode == "HOLD" and "liveliness" in s.reason, 5.0)
    time.sleep(0.3)  # the last states


def read_mcap(path) -> dict[str, list[tuple[str, dict, int, int]]]:
    """Records per topic: (schema name, JSON object, log time ns, publish time ns), in log-time order."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append(
                (schema.name, json.loads(message.data), message.log_time, message.publish_time))
    return out


@pytest.fixture
def zs(uncapped_router_endpoint):
    """A Zenoh client session of the test on the router."""
    z = session.open_session(session.ZenohSettings(connect=[uncapped_router_endpoint]))
    yield z
    z.close()


@pytest.mark.slow
def test_record_a_distributed_run_and_replay_it_into_a_site(uncapped_router_endpoint, zs, tmp_path):
    connect = ["--connect", uncapped_router_endpoint]
    mcap_path = tmp_path / "session.mcap"
    original = Modes(zs, ROBOT)
    recorder = Process("hmi-record", ["--robot", ROBOT, "--out", str(mcap_path), *connect],
                       log_file=tmp_path / "record.log")
    site_toml = tmp_path / "site.toml"
    site_toml.write_text(SITE_TOML)
    # the site's own EE camera stream off: the test's three frames are the camera frames recorded
    site = Process("hmi-site", ["--robot", ROBOT, "--mapping", "direct", "--config", str(site_toml),
                                "--no-camera-stream", *connect],
                   log_file=tmp_path / "site.log")
    station = Process("hmi-station", ["--source", "synthetic:wave", "--frames", str(FRAMES), "--robot", ROBOT,
                                      "--no-view", "--jsonl", str(tmp_path / "station.jsonl"), *connect],
                      log_file=tmp_path / "station.log")
    sent_estops = []
    jpegs = [cv2.imencode(".jpg", np.full((24, 32, 3), 40 * k, np.uint8))[1].tobytes() for k in range(3)]
    try:
        recorder.start()
        wait_for_text(tmp_path / "record.log", "recording hmi/")
        site.start()
        assert original.wait_for(lambda s: True, 30.0), (tmp_path / "site.log").read_text()
        station.start()
        assert original.wait_for(lambda s: s.mode == "TRACK", 30.0), (tmp_path / "station.log").read_text()
        camera = zs.declare_publisher(f"hmi/{ROBOT}/camera/ee")
        for seq in range(3):  # camera frames as the site sends them: JPEG, seq and capture time attached
            camera.put(jpegs[seq], attachment=msgpack.packb({"seq": seq, "t_capture": time.time()}))
        estop = session.declare_publisher(zs, keys.estop(ROBOT), messages.EStop)
        for seq, engage in ((1, True), (2, False)):
            time.sleep(0.8)
            sent_estops.append(messages.EStop(seq=seq, t=time.time(), engage=engage, source="test", reason="drill"))
            estop.put(sent_estops[-1].encode())
        run_out(station, original, tmp_path / "station.log")
    finally:
        station.stop()
        assert recorder.stop() == 0, (tmp_path / "record.log").read_text()
        site.stop()
    records = read_mcap(mcap_path)
    hand, estops, states = (records[f"hmi/{ROBOT}/{k}"] for k in ("hand", "estop", "state"))
    # every message published is there, once, with its fields
    published = [json.loads(line) for line in (tmp_path / "station.jsonl").read_text().splitlines()]
    assert len(published) == FRAMES and len(hand) == FRAMES
    assert [r["seq"] for _, r, _, _ in hand] == list(range(FRAMES))
    for (schema, r, log_ns, publish_ns), p in zip(hand, published):
        assert schema == "hmi.hand" and r["type"] == "hand" and r["v"] == [1, 0]
        assert r["frame"] == p["frame"] and r["tracking"] == p["tracking"] and r["grip_closed"] == p["grip_closed"]
        assert r["position_m"] == pytest.approx(p["position_m"], abs=1e-6)
        assert np.ravel(r["markers_m"]) == pytest.approx(np.ravel(p["markers_m"]), abs=1e-6)
        assert publish_ns == int(r["t"] * 1e9) and 0 <= log_ns - publish_ns < 1e9
    assert [messages.EStop(**{k: v for k, v in r.items() if k not in ("v", "type")}) for _, r, _, _ in estops] \
        == sent_estops
    frames = records[f"hmi/{ROBOT}/camera/ee"]
    assert [schema for schema, _, _, _ in frames] == [schemas.CAMERA_SCHEMA] * 3
    assert [base64.b64decode(r["data"]) for _, r, _, _ in frames] == jpegs
    assert [msgpack.unpackb(base64.b64decode(r["attachment"]))["seq"] for _, r, _, _ in frames] == [0, 1, 2]
    assert all(r["format"] == "jpeg" and r["frame_id"] == "ee" for _, r, _, _ in frames)
    seqs = [r["seq"] for _, r, _, _ in states]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "state messages lost or repeated"
    assert len(records[f"hmi/{ROBOT}/scene"]) > 100
    assert [r["alive"] for _, r, _, _ in records[f"hmi/{ROBOT}/alive/station"]] == [True, False]
    assert [r["alive"] for _, r, _, _ in records[f"hmi/{ROBOT}/alive/site"]][0] is True
    recorded_modes = mode_sequence(r["mode"] for _, r, _, _ in states)
    assert recorded_modes == original.sequence()
    assert {"TRACK", "ESTOP"} <= set(recorded_modes) and recorded_modes[-1] == "HOLD"

    # the recording drives a fresh site (under another robot id) through the same modes
    replayed = Modes(zs, REPLAY_ROBOT)
    site = Process("hmi-site", ["--robot", REPLAY_ROBOT, "--mapping", "direct", "--config", str(site_toml), *connect],
                   log_file=tmp_path / "site-replay.log")
    try:
        site.start()
        assert replayed.wait_for(lambda s: True, 30.0), (tmp_path / "site-replay.log").read_text()
        player = Process("hmi-replay", [str(mcap_path), "--robot", REPLAY_ROBOT, "--keys", "hand,estop,alive/station",
                                        *connect], log_file=tmp_path / "replay.log")
        run_out(player.start(), replayed, tmp_path / "replay.log")
    finally:
        site.stop()
    assert replayed.sequence() == recorded_modes
    assert f"sent {FRAMES + 2 + 2} of {FRAMES + 2 + 2} records" in (tmp_path / "replay.log").read_text()


def test_every_message_type_round_trips_through_its_mcap_record():
    samples = [
        messages.HandSample(seq=3, t=1.7e9, t_capture=1.7e9 - 0.01, frame=3, tracking=True, position_m=(0.1, -0.2, 0.8),
                            orientation_wxyz=(1.0, 0.0, 0.0, 0.0), grip_closed=True, aperture_m=0.02,
                            markers_m=((0.1, -0.2, 0.8), (0.12, -0.2, 0.8), (0.1, -0.25, 0.8))),
        messages.RobotState(seq=9, t=1.7e9, mode="HOLD", reason="x", q_rad=(0.0, 1.0), dq_rad_s=(0.0, 0.0),
                            ee_position_m=(0.5, 0.0, 0.3), ee_orientation_wxyz=(0.0, 1.0, 0.0, 0.0), distance_m=None,
                            amt_scale=1.0, gripper_closed=False, hand_age_s=0.02, overruns=0, rejected=1,
                            violations=0),
        messages.EStop(seq=1, t=1.7e9, engage=True, source="test"),
    ]
    for message in samples:
        key = f"hmi/arm0/{message.TYPE}"
        record, t_sent = schemas.message_record(message.encode())
        channel = schemas.channel_for(key)
        assert t_sent == message.t and set(channel.schema["required"]) <= set(record)
        wire = schemas.to_wire(key, channel.schema_name, json.dumps(record).encode())
        assert wire.message == message and wire.payload == message.encode()
    jpeg, attachment = b"\xff\xd8fake jpeg\xff\xd9", b"\x82\xa3seq\x05"
    key = "hmi/arm0/camera/ee"
    record = schemas.camera_record(key, jpeg, attachment, 1.7e9 + 0.25)
    assert record["frame_id"] == "ee" and record["timestamp"] == {"sec": 1_700_000_000, "nsec": 250_000_000}
    wire = schemas.to_wire(key, schemas.CAMERA_SCHEMA, json.dumps(record).encode())
    assert (wire.payload, wire.attachment) == (jpeg, attachment)


def test_replay_refuses_a_file_that_is_not_a_whole_recording(tmp_path, caplog):
    good = tmp_path / "good.mcap"
    rec = schemas.message_record(messages.EStop(seq=1, t=1.7e9, engage=True, source="t").encode())[0]
    from recording.record import McapRecorder

    writer = McapRecorder(good, "arm0")
    for i in range(200):
        writer.write("hmi/arm0/estop", {**rec, "seq": i + 1}, schemas.channel_for("hmi/arm0/estop"), 1.7e9 + i, 1.7e9 + i)
    writer.close()
    entries, first_s = replay.read_recording(good)
    assert len(entries) == 200 and first_s == pytest.approx(1.7e9) and entries[-1].offset_s == pytest.approx(199)
    truncated, garbage, forged = tmp_path / "truncated.mcap", tmp_path / "garbage.mcap", tmp_path / "forged.mcap"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    garbage.write_bytes(b"not an mcap file at all" * 10)
    writer = McapRecorder(forged, "arm0")
    writer.write("hmi/arm0/estop", {**rec, "engage": "yes"}, schemas.channel_for("hmi/arm0/estop"), 1.7e9, 1.7e9)
    writer.close()
    for path, message in ((truncated, "not a readable MCAP file"), (garbage, "not a readable MCAP file"),
                          (forged, "invalid estop message: estop.engage: Expected `bool`, got `str`"),
                          (tmp_path / "missing.mcap", "cannot read it")):
        caplog.clear()
        # no --connect to a router: the file is refused before Zenoh is opened
        assert replay_main([str(path), "--connect", "tcp/127.0.0.1:1"]) == 2, path
        assert message in caplog.text, caplog.text


@pytest.mark.parametrize("main, argv, message", [
    (record_main, ["--robot", "a/b", "--out", "x.mcap"], "invalid robot id"),
    (record_main, ["--out", "x.json"], "ending in .mcap"),
    (record_main, ["--out", "/no/such/dir/x.mcap"], "no such directory"),
    (record_main, ["--out", "x.mcap", "--duration", "0"], "--duration must be > 0"),
    (replay_main, ["x.mcap", "--rate", "0"], "--rate must be within"),
    (replay_main, ["x.mcap", "--keys", ","], "--keys: give at least one key"),
])
def test_bad_arguments_exit_2(main, argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err
