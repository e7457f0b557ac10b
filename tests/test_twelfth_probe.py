"""What the eleventh probe left open and the twelfth independent probe found, each now a rule
(docs/RELIABILITY.md, *Rules added after the twelfth probe*)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest

from ut3_gym._internal.schema import SchemaError
from ut3_gym.cli.app import main
from ut3_gym.world.recorded.common import RecordedDataError


@pytest.fixture(scope="module")
def shift(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("shift") / "s"
    argv = ["export", "--task", "Night", "--length", "4", "--format", "shift"]
    assert main([*argv, "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("value", [["heavy fog"], 3, {"a": "fog"}, True])
def test_a_shift_attribute_that_is_no_string_is_refused(
    shift: Path, tmp_path: Path, value: Any
) -> None:
    """``weather_coarse: ["heavy fog"]`` was read as ``str(["heavy fog"])``: a fog label."""
    data = tmp_path / "s"
    shutil.copytree(shift, data)
    path = data / "det_2d.json"
    labels = json.loads(path.read_text())
    labels["frames"][1]["attributes"]["weather_coarse"] = value
    path.write_text(json.dumps(labels))
    env = gym.make("UT3Stream-Folder-v0", path=str(data), format="shift", length=4)
    with pytest.raises(RecordedDataError, match=r"attribute weather_coarse is a .*not a string"):
        env.reset(seed=0)


def test_a_depth_scale_its_layout_never_reads_is_refused(shift: Path, tmp_path: Path) -> None:
    """``depth_scale`` on a ``shift`` (or ``kitti``) task was accepted and ignored."""
    with pytest.raises(SchemaError, match=r"reads no depth_scale .* only folder takes one"):
        gym.make("UT3Stream-Folder-v0", path=str(shift), format="shift", depth_scale=0.01)
    task = tmp_path / "t.toml"
    task.write_text(
        f'kind = "folder"\n[folder]\npath = "{shift}"\nformat = "shift"\ndepth_scale = 0.01\n'
    )
    from ut3_gym.tasks.files import parse_task

    with pytest.raises(ValueError, match=r"t\.toml: .*reads no depth_scale"):
        parse_task(task)
    task.write_text(f'kind = "folder"\n[folder]\npath = "{shift}"\nformat = "shift"\n')
    assert parse_task(task).folder is not None  # the layout's own unit when none is given


@pytest.mark.parametrize("kind", ["loop", "file", "dangling"])
def test_a_cache_variable_that_is_no_folder_is_named(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    """A link-loop ``$UT3_GYM_CACHE`` made ``render`` name the stream file under it."""
    cache = tmp_path / "cache"
    if kind == "loop":
        cache.symlink_to(cache)
    elif kind == "file":
        cache.write_text("x\n")
    else:
        cache.symlink_to(tmp_path / "nowhere")
    monkeypatch.setenv("UT3_GYM_CACHE", str(cache))
    out = tmp_path / "r.png"
    assert main(["render", "--task", "Night", "--length", "3", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"$UT3_GYM_CACHE = {cache} is" in err and "streams" not in err
    assert not out.exists()
    assert main(["info"]) == 0  # info reports it, never fails on it
    assert "is no folder" in capsys.readouterr().out


def test_a_killed_exports_partial_folder_is_removed(tmp_path: Path) -> None:
    """A killed ``export`` left ``.<out>.partial-<pid>`` for good; the next export to the same
    name removes it (marked, its pid gone), never a user's folder of that name."""
    dead = tmp_path / ".data.partial-999999999"  # past any pid_max: no such process
    users = tmp_path / ".data.partial-999999998"  # no marker: a user's
    for d in (dead, users):
        d.mkdir()
        (d / "x.png").write_bytes(b"x")
    (dead / ".ut3-gym-staging").write_text("999999999\n")
    argv = ["export", "--task", "Night", "--length", "3", "--format", "folder"]
    assert main([*argv, "--out", str(tmp_path / "data")]) == 0
    assert not dead.exists() and (users / "x.png").exists()
    assert not list((tmp_path / "data").rglob(".ut3-gym-staging"))  # the result is unmarked
    assert sorted(p.name for p in tmp_path.iterdir()) == [".data.partial-999999998", "data"]
    assert str(os.getpid()) not in " ".join(p.name for p in tmp_path.iterdir())
