"""The leaderboard on the shipped tables: the oracle bounds every baseline on every stream,
scores are normalized, and the board, results and plots are written."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from ut3_gym.leaderboard import evaluate, load_entries, run_leaderboard


@pytest.fixture(scope="module")
def entries() -> list:
    keep = {"never", "oracle", "always", "random", "uniform", "ut3-quantile", "shallow"}
    return [e for e in load_entries() if e.name in keep]


def test_oracle_bounds_every_baseline_on_every_stream(entries: list) -> None:
    episodes, _ = evaluate(entries, ["Night", "Clear"], progress=False)
    best = episodes[episodes.entry == "oracle"].set_index(["task", "stream_seed"])["return"]
    for _, row in episodes.iterrows():
        assert row["return"] <= best[(row["task"], row["stream_seed"])] + 1e-9, row.to_dict()
    never = episodes[episodes.entry == "never"]["score"]
    assert (never.abs() < 1e-12).all()
    assert (episodes[episodes.entry == "oracle"]["score"] == 1.0).all()


def test_board_is_written(entries: list, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    policies = tmp_path / "policies"
    policies.mkdir()
    for e in entries:
        if e.name in ("never", "oracle", "ut3-quantile"):
            (policies / Path(e.path).name).write_text(Path(e.path).read_text())
    table = run_leaderboard(
        out_dir=tmp_path,
        policies_dir=policies,
        task_names=["Foggy"],
        progress=False,
        timeline=("Foggy", 1),
    )
    for name in ("LEADERBOARD.md", "results.csv", "pareto.png", "timeline.png"):
        assert (tmp_path / name).is_file(), name
    results = pd.read_csv(tmp_path / "results.csv")
    assert {"score_lo", "score_hi", "abs_rel_lo", "ms_per_frame"} <= set(results.columns)
    assert set(table["task"]) == {"Foggy", "overall"}
    board = (tmp_path / "LEADERBOARD.md").read_text()
    assert "| bound | oracle |" in board and "ut3-quantile" in board


def test_prune_traces_keeps_what_the_run_used(tmp_path: Path) -> None:
    import os
    import time

    from ut3_gym.leaderboard import prune_traces

    old, used = tmp_path / "Night-1-old.csv", tmp_path / "Night-1-used.csv"
    for p in (old, used, old.with_suffix(".json"), used.with_suffix(".json")):
        p.write_text("x")
        os.utime(p, (time.time() - 3600, time.time() - 3600))
    start = time.time() - 1.0
    for p in (used, used.with_suffix(".json")):
        os.utime(p)  # what run_job does to a trace it reads
    gone = prune_traces(tmp_path, before=start)
    assert sorted(p.name for p in gone) == ["Night-1-old.csv", "Night-1-old.json"]
    assert used.is_file() and used.with_suffix(".json").is_file()


def test_entry_files_resolve_next_to_their_entry(tmp_path: Path) -> None:
    """A competitor's own trained model, named relative to its entry, is the one that runs."""
    import shutil

    from ut3_gym.tasks import POLICIES_DIR

    shutil.copy(POLICIES_DIR / "sb3_ppo.zip", tmp_path / "mine.zip")
    (tmp_path / "mine.toml").write_text(
        'name = "mine"\npolicy = "sb3"\nparams = [{ path = "mine.zip", algo = "ppo" }]\n'
    )
    (entry,) = load_entries(tmp_path)
    assert entry.settings[0]["path"] == str((tmp_path / "mine.zip").resolve())


@pytest.mark.slow
def test_ray_engine_equals_local(entries: list) -> None:
    pytest.importorskip("ray")
    chosen = [e for e in entries if e.name in ("never", "oracle", "ut3-quantile", "random")]
    local, _ = evaluate(chosen, ["Night"], progress=False)
    ray_, _ = evaluate(chosen, ["Night"], engine="ray", workers=2, progress=False)
    key = ["entry", "setting", "task", "stream_seed", "seed"]
    a, b = (
        local.sort_values(key).reset_index(drop=True),
        ray_.sort_values(key).reset_index(drop=True),
    )
    pd.testing.assert_frame_equal(a, b)
