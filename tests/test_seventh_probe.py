"""What the seventh independent probe found, each now a rule (docs/RELIABILITY.md, *Rules added
after the seventh probe*)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import gymnasium as gym
import pytest

from ut3_gym._internal.paths import PROFILES_DIR
from ut3_gym.cli.app import main
from ut3_gym.tasks import POLICIES_DIR


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "deep"])
def test_a_board_folder_stamp_is_read_under_the_settings_caps(tmp_path: Path, kind: str) -> None:
    from ut3_gym.leaderboard.board import check_board_folder

    (tmp_path / "results.csv").write_text("x\n")
    stamp = tmp_path / "provenance.json"
    if kind == "fifo":
        os.mkfifo(stamp)  # reading it would block for ever
    elif kind == "dev-zero":
        stamp.symlink_to("/dev/zero")  # reading it would never end
    else:
        stamp.write_text("[" * 200_000)
    with pytest.raises(FileExistsError, match="which no board wrote"):
        check_board_folder(tmp_path)


def test_staging_folders_of_killed_boards_are_removed(tmp_path: Path) -> None:
    from ut3_gym._internal.files import staged_outputs

    dead = tmp_path / ".staging-999999999-abc"  # past any pid_max: no such process
    alive = tmp_path / f".staging-{os.getpid()}-def"  # a run still writing
    mine = tmp_path / ".staging-999999999-photos"  # a user's folder (no marker): kept
    for d in (dead, alive, mine):
        d.mkdir()
        (d / "results.csv").write_text("partial\n")
    for d in (dead, alive):
        (d / ".ut3-gym-staging").write_text("1\n")  # what staged_outputs marks its folders with
    with staged_outputs(tmp_path, ["results.csv"]) as stage:
        (stage / "results.csv").write_text("whole\n")
    assert not dead.exists() and alive.is_dir() and (mine / "results.csv").is_file()
    assert (tmp_path / "results.csv").read_text() == "whole\n"


def test_an_sb3_entry_of_another_algorithm_is_named_as_such(tmp_path: Path) -> None:
    from ut3_gym.agents.registry import make_policy

    with pytest.raises(ValueError, match=r"trained with 'ppo' .*not algo='a2c'"):
        make_policy("sb3", path="sb3_ppo.zip", algo="a2c")
    own = tmp_path / "own.zip"  # no manifest: the zip's policy class says which algorithm
    shutil.copy(POLICIES_DIR / "sb3_ppo.zip", own)
    with pytest.raises(ValueError, match=r"settings of ppo that DQN has not.*algo to 'ppo'") as err:
        make_policy("sb3", path=str(own), algo="dqn")
    assert "unpickling" not in str(err.value) and "trusted" not in str(err.value)


@pytest.mark.parametrize("field", ["train_streams=100000", "val_streams=1000"])
def test_train_scheduler_refuses_more_streams_than_a_split_holds(
    field: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["train-scheduler", "--set", field]) == 2
    assert "split holds" in capsys.readouterr().err


def test_outputs_replace_a_link_and_never_write_through_it(tmp_path: Path) -> None:
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    (tmp_path / "sheet.png").symlink_to(notes)
    args = ["render", "--task", "Clear", "--length", "3"]
    # A link to a user's file is not the command's own output (the twenty-third probe's rule).
    assert main([*args, "--seed", "1", "--out", str(tmp_path / "sheet.png")]) == 2
    assert notes.read_text() == "my notes\n"
    # A link to its own earlier picture is replaced by the new one, never written through.
    assert main([*args, "--seed", "1", "--out", str(tmp_path / "own.png")]) == 0
    own = (tmp_path / "own.png").read_bytes()
    (tmp_path / "sheet.png").unlink()
    (tmp_path / "sheet.png").symlink_to(tmp_path / "own.png")
    assert main([*args, "--seed", "2", "--out", str(tmp_path / "sheet.png")]) == 0
    assert (tmp_path / "own.png").read_bytes() == own
    assert not (tmp_path / "sheet.png").is_symlink()
    assert (tmp_path / "sheet.png").read_bytes()[:4] == b"\x89PNG"


def test_a_profile_error_names_its_file(tmp_path: Path) -> None:
    data = json.loads((PROFILES_DIR / "reference-cpu2.json").read_text())
    del data["ms_step"]["mae"]
    data["name"] = "g"  # its own name: a shipped name is for the shipped costs
    path = tmp_path / "g.json"
    path.write_text(json.dumps(data))
    # photo+mae falls back to mae on a stream's first frame: refused at construction
    with pytest.raises(ValueError, match=rf"\({path}\) has no cost for objective 'mae'"):
        gym.make("UT3Stream-Clear-v0", profile=str(path))


def test_tabulate_refuses_a_held_out_train_split(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "t"
    argv = ["tabulate", "--task", "Dusty", "--split", "train", "--seeds", "1", "--length", "3"]
    assert main([*argv, "--out", str(out)]) == 2
    assert "has no train split" in capsys.readouterr().err and not out.exists()


def test_an_atomic_write_never_replaces_a_device_or_fifo(tmp_path: Path) -> None:
    import stat

    from ut3_gym._internal.files import atomic_write

    fifo = tmp_path / "pipe.png"
    os.mkfifo(fifo)
    with pytest.raises(OSError, match="not a regular file"):
        atomic_write(fifo, lambda f: f.write(b"x"))
    assert stat.S_ISFIFO(fifo.lstat().st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe.png"]  # no temporary left
