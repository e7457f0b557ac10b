"""What the tenth independent probe found, each now a rule (docs/RELIABILITY.md, *Rules added
after the tenth probe*)."""

from __future__ import annotations

import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from ut3_gym.cli.app import main
from ut3_gym.tasks import parse_task
from ut3_gym.world.recorded.common import RecordedDataError

DRIVE = "2011_09_26/2011_09_26_drive_0001_sync"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("recorded")
    for fmt in ("folder", "kitti"):
        argv = ["export", "--task", "Night", "--length", "3", "--format", fmt]
        assert main([*argv, "--out", str(root / fmt)]) == 0
    return {"folder": root / "folder", "kitti": root / "kitti"}


def test_an_edit_deep_in_a_recording_changes_its_digest_in_this_process(
    recorded: dict[str, Path], tmp_path: Path
) -> None:
    from ut3_gym.tasks import folder_task
    from ut3_gym.world.recorded.files import Files

    data = tmp_path / "f"
    shutil.copytree(recorded["folder"], data)
    spec = folder_task(data, "folder", name="Rec10")
    before = spec.stream_digest()
    depth = sorted((data / "depth").glob("*.npy"))[0]
    np.save(depth, np.load(depth) * 10)  # one level down: the root's own entries unchanged
    assert spec.stream_digest() != before, "tables and cached streams of the old data refused"
    (data / "depth" / "extra.txt").write_text("x\n")
    assert "depth/extra.txt" in Files(data).names()  # listed afresh, in this process


@pytest.mark.parametrize("case", ["not utf-8", "singular P_rect", "lat -90", "inf yaw"])
def test_a_bad_kitti_file_is_named(recorded: dict[str, Path], tmp_path: Path, case: str) -> None:
    data = tmp_path / "k"
    shutil.copytree(recorded["kitti"], data)
    calib = data / "2011_09_26" / "calib_cam_to_cam.txt"
    packet = data / DRIVE / "oxts" / "data" / "0000000000.txt"
    if case == "not utf-8":
        calib.write_bytes(calib.read_bytes() + b"\xff")
    elif case == "singular P_rect":
        lines = [ln for ln in calib.read_text().splitlines() if not ln.startswith("P_rect_02")]
        calib.write_text("\n".join([*lines, "P_rect_02: " + " ".join(["0"] * 12)]) + "\n")
    else:
        values = packet.read_text().split()
        values[0 if case == "lat -90" else 5] = "-90.0" if case == "lat -90" else "inf"
        packet.write_text(" ".join(values) + "\n")
    where = calib.name if case in ("not utf-8", "singular P_rect") else packet.name
    with pytest.raises(RecordedDataError, match=where):
        gym.make("UT3Stream-Folder-v0", path=str(data), format="kitti").reset(seed=0)


def test_a_kitti_frame_stem_of_non_ascii_digits_is_no_frame(
    recorded: dict[str, Path], tmp_path: Path
) -> None:
    data = tmp_path / "k"
    shutil.copytree(recorded["kitti"], data)
    img = data / DRIVE / "image_02" / "data"
    shutil.copy(img / "0000000000.png", img / "\u00b25.png")  # ²5: str.isdigit() says yes
    env = gym.make("UT3Stream-Folder-v0", path=str(data), format="kitti")
    env.reset(seed=0)
    assert env.unwrapped.length == 3


def test_a_recording_never_borrows_a_registered_tasks_name(recorded: dict[str, Path]) -> None:
    from ut3_gym.replay.tables import TableKey

    with pytest.raises(ValueError, match="name='Night' is a registered task"):
        gym.make("UT3Stream-Folder-v0", path=str(recorded["folder"]), format="folder", name="Night")
    key = TableKey("Folder", "d", 0, 2, "w", "t", (1, 2))
    assert "a task file for the recording" in key.rebuild_command()


def test_calibrate_never_replaces_a_users_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "notes.json").write_text("my notes\n")
    assert main(["calibrate", "--threads", "1", "--name", "notes"]) == 2
    assert "is no device profile" in capsys.readouterr().err
    assert (tmp_path / "notes.json").read_text() == "my notes\n"


def test_a_folder_tasks_path_is_a_string(tmp_path: Path) -> None:
    path = tmp_path / "rec.toml"
    path.write_text('name = "RecA"\nkind = "folder"\n[folder]\npath = 123\nformat = "folder"\n')
    with pytest.raises(ValueError, match="path must be a non-empty string"):
        parse_task(path)
