"""``hmi-station --tracker hands``: refused with exit 2, before anything opens, without MediaPipe or a
usable hand model, and with a colour-only source for the glove; the installed model loads."""

from __future__ import annotations

import subprocess
import sys
import zipfile

import pytest

from operator_station.cli import main
from operator_station.config import StationConfig
from operator_station.trackers.hands.model import INSTALL_HINT, MEMBERS, MODEL_PATH, model_problem


def test_make_install_built_a_model_that_loads():
    assert model_problem(MODEL_PATH) is None, INSTALL_HINT
    from operator_station.pipeline import StationPipeline

    config = StationConfig()
    config.tracker.kind = "hands"
    StationPipeline(config).close()


def test_a_missing_model_exits_2_naming_how_to_build_it(tmp_path, caplog):
    assert main(["--tracker", "hands", "--hand-model", str(tmp_path / "none.task"), "--source", "kinect",
                 "--no-publish", "--no-view"]) == 2
    assert "does not exist" in caplog.text and "make install" in caplog.text


def test_a_compressed_or_incomplete_bundle_exits_2(tmp_path, caplog):
    compressed = tmp_path / "compressed.task"
    with zipfile.ZipFile(compressed, "w", zipfile.ZIP_DEFLATED) as bundle:
        for member in MEMBERS:
            bundle.writestr(member, b"x" * 1000)
    assert main(["--tracker", "hands", "--hand-model", str(compressed), "--no-publish", "--no-view"]) == 2
    assert "compressed" in caplog.text
    partial = tmp_path / "partial.task"
    with zipfile.ZipFile(partial, "w", zipfile.ZIP_STORED) as bundle:
        bundle.writestr("hand_detector.tflite", b"x")
    assert main(["--tracker", "hands", "--hand-model", str(partial), "--no-publish", "--no-view"]) == 2
    assert "lacks hand_landmarks_detector.tflite" in caplog.text
    (tmp_path / "text.task").write_text("not a zip")
    assert main(["--tracker", "hands", "--hand-model", str(tmp_path / "text.task"), "--no-publish", "--no-view"]) == 2
    assert "not a .task bundle" in caplog.text


def test_without_mediapipe_it_exits_2_naming_what_to_install():
    # the import of mediapipe fails as it does where it is not installed
    done = subprocess.run([sys.executable, "-c", "import sys; sys.modules['mediapipe'] = None; "
                           "from operator_station.cli import main; sys.exit(main())",
                           "--tracker", "hands", "--source", "kinect", "--no-publish", "--no-view"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "needs MediaPipe" in done.stderr and "pip install" in done.stderr


@pytest.mark.parametrize("source", ["webcam:0", "video:clip.mp4"])
def test_a_colour_only_source_with_the_glove_exits_2(source, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--source", source, "--no-publish", "--no-view"])
    assert exc.value.code == 2
    assert "has no depth" in capsys.readouterr().err


@pytest.mark.parametrize("source, message", [("video:/nonexistent.mp4", "no such file"),
                                             ("webcam:/dev/nonexistent", "no such device")])
def test_a_missing_video_or_camera_exits_2(source, message, caplog):
    assert main(["--tracker", "hands", "--source", source, "--no-publish", "--no-view"]) == 2
    assert message in caplog.text


def test_a_file_that_is_no_video_exits_2(tmp_path, caplog):
    (tmp_path / "notes.mp4").write_text("not a video")
    assert main(["--tracker", "hands", "--source", f"video:{tmp_path / 'notes.mp4'}", "--no-publish",
                 "--no-view"]) == 2
    assert "cannot read it as a video" in caplog.text


def test_a_bad_hand_setting_exits_2(tmp_path, caplog):
    toml = tmp_path / "station.toml"
    toml.write_text('[tracker]\nkind = "hands"\n[tracker.hands]\nhand = "both"\n')
    assert main(["--config", str(toml), "--no-publish", "--no-view"]) == 2
    assert "hand: expected one of any, left, right" in caplog.text
