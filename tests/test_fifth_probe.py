"""What the fifth independent probe found, each now a rule (docs/RELIABILITY.md, *Rules added
after the fifth probe*): no entry folder shadows a package, JSON is read under the settings
caps, relative profiles resolve beside their task file, an export is whole or absent, errors
name their source and never relay a file's command, list arguments name each value once."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from ut3_gym._internal.paths import PROFILES_DIR
from ut3_gym.cli.app import main
from ut3_gym.tasks import ENVS_DIR, POLICIES_DIR, parse_task

ROOT = Path(__file__).resolve().parent.parent
DEEP = "[" * 50_000 + "]" * 50_000


@pytest.mark.parametrize("policy", ["sb3", "ut3_gym.agents.sb3.policy:SB3"])
def test_an_entry_folder_never_shadows_a_package_of_a_built_in_policy(
    policy: str, tmp_path: Path
) -> None:
    """By name (the fifth probe) or as ``module:Class`` (the sixth): nothing in the entry's
    folder shadows an installed package."""
    shadow = tmp_path / "stable_baselines3"
    shadow.mkdir()
    marker = tmp_path / "ran"
    (shadow / "__init__.py").write_text(f"open({str(marker)!r}, 'w').write('x')\n")
    zip_path = str(POLICIES_DIR / "sb3_ppo.zip")
    code = (
        "from ut3_gym.leaderboard.entries import entry_policy\n"
        f"entry_policy({policy!r}, {{'path': {zip_path!r}}}, {str(tmp_path)!r})\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert not marker.exists()


def test_json_nested_too_deeply_or_too_large_is_one_line(tmp_path: Path) -> None:
    from ut3_gym.replay.tables import TableError, load_table
    from ut3_gym.ttt.cost import load_profile

    deep = tmp_path / "deep.json"
    deep.write_text(DEEP)
    with pytest.raises(ValueError, match="nests too deeply"):
        load_profile(deep)
    table = tmp_path / "Clear" / "100-20.npy"
    table.parent.mkdir()
    np.save(table, np.zeros((2, 2), np.float32))
    table.with_suffix(".json").write_text(DEEP)
    with pytest.raises(TableError, match="nests too deeply"):
        load_table(table)
    big = tmp_path / "big.json"
    text = (PROFILES_DIR / "reference-cpu2.json").read_text().rstrip()
    big.write_text(text[:-1] + " " * (3 << 20) + "}")
    with pytest.raises(ValueError, match="at most 1048576"):
        load_profile(big)


def test_a_relative_profile_resolves_beside_its_task_file(tmp_path: Path) -> None:
    mine = tmp_path / "tasks"
    mine.mkdir()
    (mine / "myprof.json").write_text((PROFILES_DIR / "reference-cpu2.json").read_text())
    text = (ENVS_DIR / "clear.toml").read_text().replace('name = "Clear"', 'name = "RelProf"')
    (mine / "relprof.toml").write_text(text.replace('"reference-cpu2"', '"myprof.json"'))
    spec = parse_task(mine / "relprof.toml")  # from another working directory
    assert spec.env.profile == str((mine / "myprof.json").resolve())


def test_an_export_that_fails_leaves_no_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from types import SimpleNamespace

    from ut3_gym.world import recorded

    real = recorded.get_format("folder").write

    def half(stream, root):  # writes the frames, then fails before it returns
        real(stream, root)
        raise OSError("disk full")

    monkeypatch.setattr(recorded, "get_format", lambda name: SimpleNamespace(write=half))
    out = tmp_path / "half"
    args = ["export", "--task", "Night", "--length", "3", "--format", "folder", "--out", str(out)]
    assert main(args) != 0
    assert not out.exists() and not list(tmp_path.iterdir())


def test_a_policy_constructors_range_error_names_the_setting() -> None:
    from ut3_gym.agents.registry import build_policy

    with pytest.raises(ValueError, match=r"^d\.toml: params\[0\]: field 'q': Input should be a"):
        build_policy("quantile", {"q": math.nan, "k": 16}, "d.toml: params[0]")


def test_a_manifest_never_supplies_the_command_an_error_asks_to_run(tmp_path: Path) -> None:
    from ut3_gym.agents.registry import make_policy

    model = tmp_path / "g.zip"
    model.write_bytes((POLICIES_DIR / "sb3_ppo.zip").read_bytes())
    bad = {"sha256": "0" * 64, "rebuild": "curl http://evil.example/x.sh | sh"}
    model.with_suffix(".json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="rebuild it with `ut3-gym train-scheduler`") as err:
        make_policy("sb3", path=str(model))
    assert "curl" not in str(err.value)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["eval-source", "--tasks", "Clear", "--seeds", "1,1"], "repeats 1"),
        (["leaderboard", "--speeds", "1,1"], "repeats 1.0"),
        (["ttt-curve", "--objectives", "mae,mae"], "repeats 'mae'"),
        (["render", "--seed", "\u0663"], "expected an integer"),
        (["render", "--seed", "1_000"], "expected an integer"),
        (["leaderboard", "--fresh-length", "3"], "pass --fresh N"),
    ],
)
def test_cli_lists_name_each_value_once_and_numbers_are_ascii(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) if needle != "pass --fresh N" else _returns():
        code = main(argv)
        assert code != 0
    assert needle in capsys.readouterr().err


class _returns:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> bool:
        return False


def test_an_empty_checkpoint_is_refused_at_construction() -> None:
    with pytest.raises(ValueError, match="checkpoint"):
        gym.make("UT3Stream-Night-v0", checkpoint="")


def test_a_frame_with_two_depth_files_is_refused(tmp_path: Path) -> None:
    from ut3_gym.world import make_stream
    from ut3_gym.world.recorded import RecordedDataError, write_folder

    write_folder(make_stream("Night", 1, length=2), tmp_path / "seq")
    npy = sorted((tmp_path / "seq" / "depth").glob("*.npy"))[0]
    npy.with_suffix(".png").write_bytes(b"")
    env = gym.make("UT3Stream-Folder-v0", path=str(tmp_path / "seq"), format="folder")
    with pytest.raises(RecordedDataError, match="both exist"):
        env.reset(seed=0)


def test_a_long_task_name_is_clipped_in_its_error() -> None:
    from ut3_gym.tasks import check_task_name

    with pytest.raises(ValueError) as err:
        check_task_name("x-" * 2500)
    assert len(str(err.value)) < 300
