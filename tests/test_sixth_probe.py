"""What the sixth independent probe found, each now a rule (docs/RELIABILITY.md, *Rules added
after the sixth probe*; the entry-folder rule is tested with the fifth probe's)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import pytest

from ut3_gym.tasks import ENVS_DIR, POLICIES_DIR, parse_task

ROOT = Path(__file__).resolve().parent.parent


def test_a_board_of_held_out_tasks_only_renders(tmp_path: Path) -> None:
    from ut3_gym.leaderboard import run_leaderboard

    policies = tmp_path / "policies"
    policies.mkdir()
    for name in ("never.toml", "oracle.toml", "shallow.toml"):
        (policies / name).write_text((POLICIES_DIR / name).read_text())
    run_leaderboard(
        out_dir=tmp_path / "b", policies_dir=policies, task_names=["Glare"], progress=False,
        speeds=(), streams={"Glare": [2]},
    )  # fmt: skip
    assert "# Asynchronous adaptation" in (tmp_path / "b" / "LEADERBOARD.md").read_text()


def test_an_sb3_entry_observes_what_its_model_was_trained_with() -> None:
    from ut3_gym.agents.registry import make_policy

    with pytest.raises(ValueError, match="trained observing 'raw'"):
        make_policy("sb3", path="sb3_ppo.zip", observe="stream")
    with pytest.raises(ValueError, match="trained observing 'stream'"):
        make_policy("sb3", path="sb3_ppo_stream_obs.zip")


def test_async_share_and_budget_keywords_are_bounded_and_exclusive() -> None:
    with pytest.raises(ValueError, match="share"):
        gym.make("UT3StreamAsync-Night-v0", split="test", share=1e-5)
    with pytest.raises(ValueError, match="not both"):
        gym.make("UT3StreamBudget-Night-v0", split="test", budget_ms=10.0, budget_frames=0.5)
    env = gym.make("UT3StreamBudget-Night-v0", split="test", budget_ms=25.0).unwrapped
    with pytest.raises(gym.error.ResetNeeded):
        env.action_masks()
    _, info = env.reset(options={"stream_seed": 1})
    assert info["budget_left"] == 2  # whole 10 ms units, rounded down


def test_a_profile_name_without_json_is_a_shipped_name_only(tmp_path: Path) -> None:
    from ut3_gym.ttt.cost import load_profile

    with pytest.raises(ValueError, match=r"path without \.json"):
        load_profile("../../../tmp/reference-cpu2")
    text = (ENVS_DIR / "clear.toml").read_text().replace('name = "Clear"', 'name = "P6"')
    path = tmp_path / "p6.toml"
    path.write_text(text.replace('"reference-cpu2"', '"../x/reference-cpu2"'))
    with pytest.raises(ValueError, match=r"path without \.json"):
        parse_task(path)


def _board_folder(tmp_path: Path, extra: dict[str, str] | None = None) -> Path:
    policies = tmp_path / "policies"
    policies.mkdir(exist_ok=True)
    for name in ("never.toml", "oracle.toml", "shallow.toml"):
        (policies / name).write_text((POLICIES_DIR / name).read_text())
    for name, text in (extra or {}).items():
        (policies / name).write_text(text)
    return policies


def test_a_board_is_written_as_one_unit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from ut3_gym.leaderboard import board

    only_async = 'name = "only_async"\npolicy = "shallow"\nprotocols = ["async"]\n'
    policies = _board_folder(tmp_path, {"only_async.toml": only_async})
    out = tmp_path / "b"
    kw = dict(out_dir=out, policies_dir=policies, task_names=["Clear"], progress=False,
              streams={"Clear": [1]}, clocks=False)  # fmt: skip
    with pytest.warns(UserWarning, match=r"does not run \(--no-clocks\)"):
        board.run_leaderboard(speeds=(1.0,), **kw)  # type: ignore[arg-type]
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert "streaming.csv" in before and "LEADERBOARD.md" in before

    def crash(*args: object, **kwargs: object) -> None:
        raise RuntimeError("crash while writing LEADERBOARD.md")

    monkeypatch.setattr(board, "write_board", crash)
    with pytest.warns(UserWarning), pytest.raises(RuntimeError, match="crash"):
        board.run_leaderboard(speeds=(), **kw)  # type: ignore[arg-type]
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert after == before, "a crash part-way leaves the earlier board as it was"
    assert not [p for p in out.iterdir() if p.name.startswith(".staging-")]
    monkeypatch.undo()
    with pytest.warns(UserWarning, match=r"plays only \['async'\].*\(--no-clocks\)"):
        board.run_leaderboard(speeds=(), **kw)  # type: ignore[arg-type]
    assert not (out / "streaming.csv").exists(), "no stale output of an earlier board stays"
    assert (out / "LEADERBOARD.md").read_bytes() != before["LEADERBOARD.md"]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["train-scheduler", "--set", "n_envs=1_000"], "expected an integer"),
        (["train-scheduler", "--set", "gamma=\u0663"], "expected a number"),
        (["train-scheduler", "--set", "gamma=nan"], "expected a number"),
        (["train-scheduler", "--set", "n_envs=2", "--set", "n_envs=3"], "given twice"),
        (["train-scheduler", "--seed", "1", "--set", "seed=2"], "given twice"),
        (["leaderboard", "--tasks", "Night,"], "empty item"),
        (["leaderboard", "--speeds", "1_0"], "speeds are numbers"),
    ],
)
def test_cli_numbers_are_ascii_decimals_and_keys_are_given_once(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from ut3_gym.cli.app import main

    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse's own errors
        code = exit_.code
    assert code not in (0, None)
    assert needle in capsys.readouterr().err


def test_train_scheduler_help_names_every_board_protocol(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from ut3_gym.cli.app import main
    from ut3_gym.envs.protocols import board_protocols

    with pytest.raises(SystemExit):
        main(["train-scheduler", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for p in board_protocols():
        assert f"{p.name} ({p.id_prefix}-<Task>-v0)" in text


def test_an_entry_names_each_protocol_once(tmp_path: Path) -> None:
    from ut3_gym.leaderboard.entries import load_entries

    twice = 'name = "twice"\npolicy = "shallow"\nprotocols = ["lambda", "lambda"]\n'
    with pytest.raises(ValueError, match="'protocols' repeats a protocol"):
        load_entries(_board_folder(tmp_path, {"twice.toml": twice}))


def test_an_sb3_path_to_its_manifest_is_named_as_such() -> None:
    from ut3_gym.agents.registry import make_policy

    with pytest.raises(ValueError, match=r"is a JSON file .*'sb3_ppo\.zip'"):
        make_policy("sb3", path="sb3_ppo.json")


def test_export_through_a_link_to_an_empty_folder(tmp_path: Path) -> None:
    from ut3_gym.cli.app import main

    (tmp_path / "empty").mkdir()
    (tmp_path / "link").symlink_to("empty")
    args = ["export", "--task", "Clear", "--length", "3", "--format", "folder"]
    assert main([*args, "--out", str(tmp_path / "link")]) == 0
    assert (tmp_path / "link").is_symlink() and any((tmp_path / "empty").iterdir())


def test_a_json_key_given_twice_is_refused(tmp_path: Path) -> None:
    from ut3_gym._internal.paths import PROFILES_DIR
    from ut3_gym.ttt.cost import load_profile

    text = (PROFILES_DIR / "reference-cpu2.json").read_text()
    path = tmp_path / "twice.json"
    path.write_text(text.replace("{", '{"name": "a", ', 1))
    with pytest.raises(ValueError, match=r"twice\.json: the key 'name' appears twice"):
        load_profile(path)


def test_held_out_and_oracle_messages_name_what_to_do() -> None:
    with pytest.raises(
        ValueError, match=r"gym\.make\('UT3StreamBudgetLow-Glare-v0', split='test'\)"
    ):
        gym.make("UT3StreamBudgetLow-Glare-v0")
    with pytest.raises(
        ValueError, match=r"gym\.make\('UT3StreamMeasured-Glare-v0', split='test'\)"
    ):
        gym.make("UT3StreamMeasured-Glare-v0")
    env = gym.make("UT3StreamRT-Night-v0", split="test").unwrapped
    with pytest.raises(gym.error.ResetNeeded, match=r"call reset\(\) first"):
        env.optimal_actions()
