"""The leaderboard on the shipped tables: the oracle bounds every baseline on every stream,
scores are normalized, and the board, results and plots are written."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from ut3_gym.leaderboard import evaluate, load_entries, run_leaderboard

SOME = {"Night": [1, 2, 11], "Clear": [1, 2, 11], "Foggy": [1, 2]}
"""Test streams the default suite plays (the slow test plays every one)."""


@pytest.fixture(scope="module")
def entries() -> list:
    keep = {"never", "oracle", "always", "random", "uniform", "ut3-quantile", "shallow"}
    return [e for e in load_entries() if e.name in keep]


def test_oracle_bounds_every_baseline_on_every_stream(entries: list) -> None:
    episodes, _ = evaluate(entries, ["Night", "Clear"], progress=False, streams=SOME)
    best = episodes[episodes.entry == "oracle"].set_index(["task", "stream_seed"])["return"]
    for _, row in episodes.iterrows():
        assert row["return"] <= best[(row["task"], row["stream_seed"])] + 1e-9, row.to_dict()
    never = episodes[episodes.entry == "never"]["score"]
    assert (never.abs() < 1e-12).all()
    assert (episodes[episodes.entry == "oracle"]["score"] == 1.0).all()


@pytest.mark.parametrize("speed", [1.0, 4.0])
def test_streaming_oracle_bounds_every_baseline_on_every_stream(
    entries: list, speed: float
) -> None:
    episodes, _ = evaluate(
        entries, ["Night", "Clear"], progress=False, protocol="streaming", speed=speed,
        streams=SOME,
    )  # fmt: skip
    best = episodes[episodes.entry == "oracle"].set_index(["task", "stream_seed"])["return"]
    for _, row in episodes.iterrows():
        assert row["return"] <= best[(row["task"], row["stream_seed"])] + 1e-9, row.to_dict()
    assert (episodes[episodes.entry == "oracle"]["score"] == 1.0).all()
    always16 = episodes[(episodes.entry == "always") & (episodes.setting == 4)]
    never = episodes[episodes.entry == "never"]
    slow = 1.0 if speed == 1.0 else 0.1  # TTT-16 every frame: ≈ 2 frames stale at speed 1
    assert (always16["lag"] > slow).all() and (always16["dropped_fraction"] > 0.0).all()
    assert (never["lag"] == 0.0).all() and (never["dropped_fraction"] == 0.0).all()


def test_streaming_oracle_decisions_are_cached(
    entries: list, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The streaming oracle's decisions go to the trace cache; a second board replays them
    without solving again, to the same episodes."""
    import ut3_gym.replay.streaming_oracle as streaming_oracle

    refs = [e for e in entries if e.name in ("never", "oracle")]
    kw: dict[str, Any] = {"progress": False, "protocol": "streaming", "streams": {"Clear": [1, 2]}}
    first, _ = evaluate(refs, ["Clear"], cache_dir=tmp_path, read_only=(), **kw)
    assert len(list(tmp_path.glob("Clear-*.csv"))) == 2  # one schedule per stream
    assert list(pd.read_csv(next(tmp_path.glob("*.csv"))).columns) == ["action"]

    def no_solve(*args: object, **kwargs: object) -> None:
        raise AssertionError("the oracle was solved again")

    monkeypatch.setattr(streaming_oracle, "solve_streaming", no_solve)
    second, _ = evaluate(refs, ["Clear"], cache_dir=tmp_path, read_only=(), **kw)
    pd.testing.assert_frame_equal(first, second, check_exact=True)


@pytest.mark.slow
def test_streaming_oracle_bounds_every_shipped_entry_on_every_test_stream() -> None:
    for speed in (1.0, 4.0):
        episodes, _ = evaluate(load_entries(), progress=False, protocol="streaming", speed=speed)
        best = episodes[episodes.entry == "oracle"].set_index(["task", "stream_seed"])["return"]
        for _, row in episodes.iterrows():
            assert row["return"] <= best[(row["task"], row["stream_seed"])] + 1e-9, row.to_dict()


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
        streams=SOME,
    )
    for name in ("LEADERBOARD.md", "results.csv", "pareto.png", "timeline.png"):
        assert (tmp_path / name).is_file(), name
    results = pd.read_csv(tmp_path / "results.csv")
    assert {"score_lo", "score_hi", "abs_rel_lo", "ms_per_frame"} <= set(results.columns)
    assert set(table["task"]) == {"Foggy", "overall"}
    board = (tmp_path / "LEADERBOARD.md").read_text()
    assert "| bound | oracle |" in board and "ut3-quantile" in board
    for name in ("streaming.csv", "streaming_episodes.csv", "ranks.csv", "streaming_timeline.png"):
        assert (tmp_path / name).is_file(), name
    streaming = pd.read_csv(tmp_path / "streaming.csv")
    assert set(streaming["speed"]) == {1.0, 4.0}
    assert {"lag", "dropped_fraction", "score_lo"} <= set(streaming.columns)
    ranks = pd.read_csv(tmp_path / "ranks.csv", index_col="entry")
    assert list(ranks.columns) == ["λ protocol", "streaming ×1", "streaming ×4"]
    clocks = pd.read_csv(tmp_path / "clocks.csv")
    assert set(clocks["protocol"]) == {"async", "miss", "budget", "budget_low"}
    every = pd.read_csv(tmp_path / "ranks_all.csv", index_col="entry")
    assert list(every.columns)[:3] == ["λ", "latest output ×1", "latest output ×4"]
    tau = pd.read_csv(tmp_path / "kendall_tau.csv", index_col=0)
    assert tau.shape == (7, 7) and (tau.to_numpy().diagonal() == 1).all()
    for title in ("# Asynchronous adaptation", "# Deadline misses", "# Budget 20 %",
                  "# Budget 5 %", "# Ranks across every protocol"):  # fmt: skip
        assert title in board, title
    assert "# Streaming protocol" in board and "Kendall's τ" in board


def test_prune_traces_keeps_what_the_run_used(tmp_path: Path) -> None:
    import os
    import time

    from ut3_gym.leaderboard import prune_traces

    old, used = tmp_path / f"Night-1-{'a' * 20}.csv", tmp_path / f"Night-1-{'b' * 20}.csv"
    for p in (old, used):
        p.write_text("x")
        p.with_suffix(".json").write_text('{"job": {}, "sha256": "0"}')
    for p in (old, used, old.with_suffix(".json"), used.with_suffix(".json")):
        os.utime(p, (time.time() - 3600, time.time() - 3600))
    start = time.time() - 1.0
    for p in (used, used.with_suffix(".json")):
        os.utime(p)  # what run_job does to a trace it reads
    gone = prune_traces(tmp_path, before=start)
    assert sorted(p.name for p in gone) == [old.name, old.with_suffix(".json").name]
    assert used.is_file() and used.with_suffix(".json").is_file()


def test_prune_traces_never_deletes_a_users_file(tmp_path: Path) -> None:
    """Reliability row 2: a folder given as ``--traces`` may hold the user's own files; only
    the board's traces (name pattern and manifest) are ever pruned."""
    import os
    import time

    from ut3_gym.leaderboard import prune_traces

    mine = {
        "my_results.csv": "a,b\n1,2\n",
        "settings.json": '{"lr": 1}',
        f"Night-1-{'c' * 20}.csv": "x",  # a trace's name, but no manifest of the board's
        f"Night-2-{'d' * 20}.csv": "x",
        f"Night-2-{'d' * 20}.json": '{"lr": 1}',  # a manifest that is not the board's
        "Night-3-notahexkey.csv": "x",
    }
    for name, text in mine.items():
        (tmp_path / name).write_text(text)
        os.utime(tmp_path / name, (time.time() - 3600, time.time() - 3600))
    assert prune_traces(tmp_path, before=time.time()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(mine)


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
    local, _ = evaluate(chosen, ["Night"], progress=False, streams=SOME)
    ray_, _ = evaluate(chosen, ["Night"], engine="ray", workers=2, progress=False, streams=SOME)
    key = ["entry", "setting", "task", "stream_seed", "seed"]
    a, b = (
        local.sort_values(key).reset_index(drop=True),
        ray_.sort_values(key).reset_index(drop=True),
    )
    pd.testing.assert_frame_equal(a, b)


def _shipped(name: str) -> str:
    from ut3_gym.tasks import POLICIES_DIR

    return (POLICIES_DIR / name).read_text()


def test_user_board_goes_to_its_folder_not_the_shipped_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`ut3-gym leaderboard --policies DIR` writes its board into DIR (or --out), never into
    the shipped leaderboard/; the wall time is printed, not written into LEADERBOARD.md."""
    import re

    import ut3_gym.leaderboard as lb
    from ut3_gym.cli.app import main
    from ut3_gym.leaderboard.report import without_stamp

    shipped = tmp_path / "shipped"  # stands in for the repository's leaderboard/
    monkeypatch.setattr(lb, "BOARD_DIR", shipped, raising=False)
    monkeypatch.setattr(lb, "TRACE_CACHE", shipped / "traces", raising=False)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "quantile.toml").write_text(_shipped("quantile.toml"))
    monkeypatch.chdir(tmp_path)
    quick = ["--tasks", "Foggy", "--speeds", "none"]  # where the board goes is under test
    assert main(["leaderboard", "--policies", str(mine), *quick]) == 0
    for name in ("LEADERBOARD.md", "results.csv", "episodes.csv", "pareto.png"):
        assert (mine / name).is_file(), name
    assert not shipped.exists() and not (tmp_path / "results.csv").exists()
    assert re.search(r"in \d+ s", capsys.readouterr().out)
    board = (mine / "LEADERBOARD.md").read_text()
    assert not re.search(r"\d s\.", board), "the wall time belongs on stdout"
    out = tmp_path / "elsewhere"
    argv = ["leaderboard", "--policies", str(mine), *quick, "--out", str(out)]
    assert main(argv) == 0
    assert (out / "results.csv").read_bytes() == (mine / "results.csv").read_bytes()
    # The same board but for its provenance header (the commit may move between the runs).
    assert without_stamp((out / "LEADERBOARD.md").read_text()) == without_stamp(board)


def test_references_come_from_the_shipped_entries(tmp_path: Path) -> None:
    """A folder with only the user's entry gets never and oracle from the shipped entries."""
    (tmp_path / "mine.toml").write_text(_shipped("quantile.toml").replace("ut3-quantile", "mine"))
    run_leaderboard(
        out_dir=tmp_path, policies_dir=tmp_path, task_names=["Clear"], progress=False, speeds=(),
        streams={"Clear": [1, 2]}, clocks=False,
    )  # fmt: skip
    results = pd.read_csv(tmp_path / "results.csv")
    assert {"never", "oracle", "mine"} == set(results["entry"])


def test_missing_references_fail_before_any_episode(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import ut3_gym.leaderboard.evaluation as ev

    def no_episode(*args: object, **kwargs: object) -> None:
        raise AssertionError("an episode ran before the check")

    monkeypatch.setattr(ev, "run_job", no_episode)
    (tmp_path / "mine.toml").write_text(_shipped("quantile.toml"))
    with pytest.raises(ValueError, match=r"'never', 'oracle'.*missing"):
        evaluate(load_entries(tmp_path), ["Clear"], progress=False)


def test_module_class_imports_from_the_entry_folder(tmp_path: Path) -> None:
    """`policy = "pkg.mod:Class"` is imported relative to the entry file's folder, and its
    `params` become constructor keywords (also in spawned workers)."""
    import sys

    pkg = tmp_path / "ut3_test_entry_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "schedulers.py").write_text(
        "class MyScheduler:\n"
        "    def __init__(self, threshold: float) -> None:\n"
        "        self.threshold = threshold\n"
        "    def act(self, obs, info):\n"
        "        return 3 if obs[0] > self.threshold else 0\n"
    )
    (tmp_path / "mine.toml").write_text(
        'name = "mine"\npolicy = "ut3_test_entry_pkg.schedulers:MyScheduler"\n'
        "params = [{ threshold = 2.0 }, { threshold = 1e9 }]\n"
    )
    from ut3_gym.leaderboard import with_references

    entries = with_references(load_entries(tmp_path))
    assert str(tmp_path) not in sys.path
    episodes, _ = evaluate(entries, ["Clear"], progress=False, workers=2, streams={"Clear": [1, 2]})
    mine = episodes[episodes.entry == "mine"]
    assert len(mine) == 4
    assert (mine[mine.setting == 1]["ttt_fraction"] == 0).all()  # threshold 1e9: never adapts
    assert str(tmp_path) not in sys.path


def _warm_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "entries"
    folder.mkdir(exist_ok=True)
    (folder / "warm.toml").write_text(
        'name = "warm"\npolicy = "uniform"\nparams = [{ n = 7, k = 16, init = "warm" }]\n'
    )
    return folder


@pytest.fixture
def cheap_live(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Live episodes replaced by a table-backed `never` episode of the same stream (the cache,
    not the network, is under test); returns the list the number of live runs is counted in."""
    import gymnasium as gym

    import ut3_gym.leaderboard.evaluation as ev
    from ut3_gym.agents.registry import make_policy
    from ut3_gym.agents.rollout import rollout

    calls: list[int] = []

    def fake(env: gym.Env, policy: Any, stream_seed: int, seed: int = 0) -> pd.DataFrame:
        if env.unwrapped.init != "warm":  # type: ignore[attr-defined]
            return rollout(env, policy, stream_seed, seed=seed)  # a table episode
        calls.append(stream_seed)
        task = env.unwrapped.spec_task.name  # type: ignore[attr-defined]
        table_env = gym.make(f"UT3Stream-{task}-v0", split="test", backend="table")
        return rollout(table_env, make_policy("never"), stream_seed, seed=seed)

    monkeypatch.setattr(ev, "rollout", fake)
    return calls


def test_traces_go_only_to_the_chosen_cache(tmp_path: Path, cheap_live: list[int]) -> None:
    from ut3_gym._internal.paths import SHIPPED_TRACES

    before = sorted(p.name for p in SHIPPED_TRACES.glob("*"))
    out = tmp_path / "board"
    run_leaderboard(
        out_dir=out, policies_dir=_warm_folder(tmp_path), task_names=["Clear"], speeds=(),
        streams={"Clear": [1, 2]}, clocks=False,
    )  # fmt: skip
    assert len(cheap_live) == 2  # the two Clear test streams, live
    assert len(list((out / "traces").glob("*.csv"))) == 2
    assert len(list((out / "traces").glob("*.json"))) == 2
    assert sorted(p.name for p in SHIPPED_TRACES.glob("*")) == before
    run_leaderboard(
        out_dir=out, policies_dir=_warm_folder(tmp_path), task_names=["Clear"], speeds=(),
        streams={"Clear": [1, 2]}, clocks=False,
    )  # fmt: skip
    assert len(cheap_live) == 2, "the second board reads the cache"


def test_corrupt_trace_manifest_is_named_and_rebuilt(tmp_path: Path, cheap_live: list[int]) -> None:
    import json

    out = tmp_path / "board"
    folder = _warm_folder(tmp_path)
    run_leaderboard(
        out_dir=out,
        policies_dir=folder,
        task_names=["Clear"],
        speeds=(),
        clocks=False,
        streams={"Clear": [1, 2]},
    )
    first = (out / "results.csv").read_bytes()
    manifest = sorted((out / "traces").glob("*.json"))[0]
    manifest.write_text('{"sha256": "trunc')
    with pytest.warns(
        UserWarning, match=rf"corrupt cached trace .*{manifest.stem}.*not valid JSON"
    ):
        run_leaderboard(
            out_dir=out,
            policies_dir=folder,
            task_names=["Clear"],
            speeds=(),
            streams={"Clear": [1, 2]},
        )
    assert len(cheap_live) == 3  # only the corrupt one was rebuilt
    assert "sha256" in json.loads(manifest.read_text())
    assert (out / "results.csv").read_bytes() == first


def test_plot_styles_are_distinct_and_outliers_do_not_squash_a_panel() -> None:
    import itertools

    import numpy as np

    from ut3_gym.leaderboard.plots import entry_style, robust_top

    pairs = [(s["color"], s["marker"]) for s in map(entry_style, range(20))]
    assert len(set(pairs)) == 20
    assert all(a[0] != b[0] and a[1] != b[1] for a, b in itertools.pairwise(pairs))
    mixed = np.array([*np.linspace(0.2, 0.3, 18), 0.7, 0.76])  # Mixed: one entry far above
    top = robust_top(mixed)
    assert top is not None and 0.3 < top < 0.7
    assert robust_top(np.array([0.2, 0.21, 0.25, 0.3, 0.33, 0.31])) is None


def test_trace_manifests_name_no_machine_path(tmp_path: Path) -> None:
    """A manifest records the policies folder relative to the repository (shipped traces are
    committed); a folder elsewhere, a user's cache, keeps its path."""
    import json

    from ut3_gym._internal.paths import REPOSITORY, SHIPPED_TRACES
    from ut3_gym.leaderboard.trace_cache import _portable

    assert _portable(REPOSITORY / "policies") == "policies"
    assert _portable(tmp_path) == str(tmp_path)
    manifests = [
        *SHIPPED_TRACES.glob("*.json"),
        *(REPOSITORY / "leaderboard/fresh/traces").glob("*.json"),
    ]
    assert manifests
    for m in manifests:
        folder = json.loads(m.read_text())["job"].get("folder", "")
        assert not Path(folder).is_absolute(), (m.name, folder)


def test_a_board_never_replaces_a_users_files(tmp_path: Path) -> None:
    """A folder holding files of a board's names that no board wrote (no board's
    provenance.json beside them) is refused before any work; a board's own folder is
    rewritten."""
    import json

    from ut3_gym.cli.app import main
    from ut3_gym.leaderboard.board import check_board_folder
    from ut3_gym.provenance import STAMP_FILE, STAMP_FORMAT

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "quantile.toml").write_text(_shipped("quantile.toml"))
    (mine / "results.csv").write_text("my,own\n1,2\n")
    argv = ["leaderboard", "--policies", str(mine), "--tasks", "Foggy", "--speeds", "none"]
    assert main(argv) == 2  # one-line error, nothing written
    assert (mine / "results.csv").read_text() == "my,own\n1,2\n"
    assert not (mine / "LEADERBOARD.md").exists()
    with pytest.raises(FileExistsError, match=r"holds results\.csv, which no board wrote"):
        check_board_folder(mine)
    (mine / STAMP_FILE).write_text('{"format": "mine"}')
    with pytest.raises(FileExistsError, match="no board wrote"):
        check_board_folder(mine)
    (mine / STAMP_FILE).write_text(json.dumps({"format": STAMP_FORMAT}))
    check_board_folder(mine)  # a board's folder: its files are the board's to replace


def test_the_generalization_section_scores_held_out_tasks_apart(
    entries: list, tmp_path: Path
) -> None:
    policies = tmp_path / "policies"
    policies.mkdir()
    for e in entries:
        if e.name in ("never", "oracle", "ut3-quantile", "uniform", "shallow"):
            (policies / Path(e.path).name).write_text(Path(e.path).read_text())
    run_leaderboard(
        out_dir=tmp_path, policies_dir=policies, task_names=["Foggy", "Glare"], progress=False,
        speeds=(1.0,), streams={"Foggy": [1, 2], "Glare": [2, 3]},
    )  # fmt: skip
    gen = pd.read_csv(tmp_path / "generalization.csv")
    assert set(gen["protocol"]) >= {"λ", "latest output ×1", "asynchronous adaptation"}
    row = gen[(gen["protocol"] == "λ") & (gen["entry"] == "uniform")].iloc[0]
    assert row["gap"] == pytest.approx(row["seen"] - row["held-out"], abs=1e-5)  # CSV: 6 digits
    assert row["held-out far"] == pytest.approx(row["held-out"])  # Glare is the only one
    results = pd.read_csv(tmp_path / "results.csv")
    overall = results[(results["task"] == "overall") & (results["entry"] == "uniform")]
    foggy = results[(results["task"] == "Foggy") & (results["entry"] == "uniform")]
    assert overall["score"].tolist() == foggy["score"].tolist()  # held out: not in overall
    board = (tmp_path / "LEADERBOARD.md").read_text()
    assert "# Generalization to held-out shifts" in board
    assert "**ut3-quantile** vs **uniform**" in board  # the a-priori question, on held-out
