"""What the eighth independent probe found, each now a rule (docs/RELIABILITY.md, *Rules added
after the eighth probe*)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym
import pytest

from ut3_gym.cli.app import main
from ut3_gym.tasks import ENVS_DIR, parse_task

CLEAR = (ENVS_DIR / "clear.toml").read_text()


def test_a_stream_too_large_for_memory_is_refused_at_once(tmp_path: Path) -> None:
    big = CLEAR.replace('name = "Clear"', 'name = "Bigx"').replace("height = 64 ", "height = 1024 ")
    big = big.replace("length = 100 ", "length = 10000 ")
    path = tmp_path / "big.toml"
    path.write_text(big.replace("width = 224", "width = 1024"))
    with pytest.raises(ValueError, match=r"10000 frames of 1024×1024 px .* at most"):
        parse_task(path)
    # each size in range, the product too: 10 000 frames of the default 64 × 224 px fit
    gym.make("UT3StreamMeasured-Clear-v0", split="test", length=10_000)


def test_tabulate_never_replaces_a_users_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "Clear").mkdir()
    (tmp_path / "Clear" / "7-3.json").write_text("my precious notes\n")
    (tmp_path / "Clear" / "7-3.npy").write_text("userdata\n")
    argv = ["tabulate", "--task", "Clear", "--split", "val", "--seeds", "7", "--length", "3"]
    assert main([*argv, "--out", str(tmp_path)]) == 2
    assert "no tabulation wrote" in capsys.readouterr().err
    assert (tmp_path / "Clear" / "7-3.json").read_text() == "my precious notes\n"


@pytest.mark.parametrize("link", ["loop", "dangling", "under-dangling"])
@pytest.mark.parametrize("cmd", ["export", "tabulate", "leaderboard"])
def test_an_out_through_a_broken_link_is_refused(
    tmp_path: Path, link: str, cmd: str, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    (tmp_path / "dangling").symlink_to(tmp_path / "absent")
    out = tmp_path / ("dangling/sub" if link == "under-dangling" else link)
    argv = {
        "export": ["export", "--task", "Clear", "--length", "3", "--format", "folder"],
        "tabulate": ["tabulate", "--task", "Clear", "--split", "val", "--seeds", "7"],
        "leaderboard": ["leaderboard", "--tasks", "Clear", "--speeds", "none", "--no-clocks"],
    }[cmd]
    assert main([*argv, "--out", str(out)]) == 2
    assert "a dangling link or a loop" in capsys.readouterr().err
    assert not (tmp_path / "absent").exists()


def test_a_table_rebuild_hint_names_its_split_and_folder(tmp_path: Path) -> None:
    from ut3_gym.replay.tables import SHIPPED_TABLES, load_table

    key = load_table(SHIPPED_TABLES / "Clear" / "1-100.npy").key  # test seed 1
    assert key.rebuild_command(SHIPPED_TABLES) == (
        "ut3-gym tabulate --task Clear --seeds 1 --length 100"
    )
    val = dataclasses.replace(key, seed=7, length=3)  # a val seed, in a folder of the user's
    assert val.rebuild_command(tmp_path) == (
        f"ut3-gym tabulate --task Clear --split val --seeds 7 --length 3 --out {tmp_path}"
    )


def test_poses_are_one_line_per_frame(tmp_path: Path) -> None:
    from ut3_gym.world.recorded.common import RecordedDataError

    out = tmp_path / "ex"
    argv = ["export", "--task", "Night", "--length", "4", "--format", "folder"]
    assert main([*argv, "--out", str(out)]) == 0
    (out / "rgb" / "000002.png").unlink()  # three frames left, four poses: each would shift
    with pytest.raises(RecordedDataError, match=r"4 poses for the 3 frames"):
        gym.make("UT3Stream-Folder-v0", path=str(out), format="folder").reset(seed=0)
