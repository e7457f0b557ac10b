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
