"""What the eleventh independent probe found, each now a rule (docs/RELIABILITY.md, *Rules added
after the eleventh probe*)."""

from __future__ import annotations

import json
import os
import shutil
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest

from ut3_gym.cli.app import main
from ut3_gym.world.recorded.common import RecordedDataError


@pytest.fixture(scope="module")
def shift(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("shift") / "s"
    argv = ["export", "--task", "Night", "--length", "4", "--format", "shift"]
    assert main([*argv, "--out", str(out)]) == 0
    return out


def _copy(shift: Path, tmp_path: Path) -> Path:
    data = tmp_path / "s"
    shutil.copytree(shift, data)
    return data


def _play(data: Path) -> None:
    gym.make("UT3Stream-Folder-v0", path=str(data), format="shift", length=4).reset(seed=0)


def _edit_labels(data: Path, edit: Any) -> None:
    path = data / "det_2d.json"
    labels = json.loads(path.read_text())
    edit(labels)
    path.write_text(json.dumps(labels))


@pytest.mark.parametrize(
    ("case", "needle"),
    [
        ("huge integer", "past float range"),
        ("past float32", "within ±3e38"),
        ("4301 digits", "cannot read label file"),
        ("frames not a list", "frames is a dict"),
        ("a frame labelled twice", "again; give each frame one label"),
    ],
)
def test_bad_shift_labels_are_named(shift: Path, tmp_path: Path, case: str, needle: str) -> None:
    data = _copy(shift, tmp_path)
    if case == "4301 digits":
        path = data / "det_2d.json"
        path.write_text(path.read_text().replace('"frameIndex": 0', '"frameIndex": 1' + "0" * 5000))
    else:

        def edit(labels: dict[str, Any]) -> None:
            first = labels["frames"][0]
            if case == "huge integer":
                first["extrinsics"]["location"][0] = 10**400
            elif case == "past float32":
                first["extrinsics"]["location"][0] = 1e39
            elif case == "frames not a list":
                labels["frames"] = {"a": 1}
            else:
                labels["frames"].append(dict(first))

        _edit_labels(data, edit)
    with pytest.raises(RecordedDataError, match=needle):
        _play(data)


def test_two_archive_members_of_one_frame_are_refused(shift: Path, tmp_path: Path) -> None:
    data = _copy(shift, tmp_path)
    with zipfile.ZipFile(data / "img.zip", "a") as z:
        z.writestr(
            "junk/0000-seq/00000000_img_front.jpg", z.read("0000-seq/00000030_img_front.jpg")
        )
    with pytest.raises(RecordedDataError, match="are both frame 00000000 of 0000-seq"):
        _play(data)


def test_rewritten_labels_with_the_old_time_are_read_again(shift: Path, tmp_path: Path) -> None:
    from ut3_gym.world.recorded.shift import _labels

    data = _copy(shift, tmp_path)
    path = data / "det_2d.json"
    assert _labels(data)  # parsed and kept for the process
    st = path.stat()

    def fog(labels: dict[str, Any]) -> None:
        for f in labels["frames"]:
            f["attributes"] = {"weather_coarse": "heavy foggy weather", "timeofday_coarse": "x"}

    _edit_labels(data, fog)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # as cp -p or rsync -t keep it
    assert all(
        f["attributes"]["weather_coarse"].startswith("heavy") for f in _labels(data).values()
    )


def test_draw_without_fresh_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["leaderboard", "--tasks", "Night", "--draw", "3"]) == 2
    assert "pass --fresh N" in capsys.readouterr().err


def test_info_warns_of_a_cache_that_is_no_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "file").write_text("x\n")
    monkeypatch.setenv("UT3_GYM_CACHE", str(tmp_path / "file"))
    assert main(["info"]) == 0
    assert "is not a folder; point UT3_GYM_CACHE at a folder" in capsys.readouterr().out


def test_a_table_hint_survives_a_link_loop(tmp_path: Path) -> None:
    from ut3_gym.replay.tables import TableKey

    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    key = TableKey("Night", "d", 1, 100, "w", "t", (1, 2))
    assert f"--out {tmp_path / 'loop'}" in key.rebuild_command(tmp_path / "loop" / "tables")
