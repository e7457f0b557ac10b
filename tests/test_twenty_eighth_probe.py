"""Regression tests of the twenty-eighth probe (28A: the API beside the envs — entries,
statistics, reports, traces, storage, tasks, policies, pictures): docs/RELIABILITY.md,
*Rules added after the twenty-eighth probe*."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import torch

from ut3_gym._internal.arguments import ArgumentError
from ut3_gym._internal.schema import SchemaError


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _shipped_table() -> Any:
    from ut3_gym.replay import tables

    return tables.load_table(tables.SHIPPED_TABLES / "Night" / "100-20.npy")


def test_write_board_replaces_no_users_file_and_writes_through_no_link(tmp_path: Path) -> None:
    from ut3_gym.leaderboard.report import write_board

    user = tmp_path / "userfile.txt"
    user.write_text("mine")
    board = tmp_path / "board"
    board.mkdir()
    os.symlink(user, board / "LEADERBOARD.md")
    with pytest.raises(FileExistsError, match=r"no board's folder"):
        write_board([], pd.DataFrame(), board)
    assert user.read_text() == "mine"


def test_a_users_files_of_a_tables_name_are_never_replaced(tmp_path: Path) -> None:
    from ut3_gym.replay import tables

    table = _shipped_table()
    path = tmp_path / table.key.filename()
    path.parent.mkdir(parents=True)
    path.with_suffix(".json").write_text('{"my": "settings"}')
    with pytest.raises(FileExistsError, match=r"hold files no tabulation wrote"):
        tables.write_table(tmp_path, table.key, np.array(table.data), {})
    assert path.with_suffix(".json").read_text() == '{"my": "settings"}'
    with pytest.raises(FileExistsError, match=r"hold files no tabulation wrote"):
        tables.repack(table.path, "float32", out_dir=tmp_path)


def test_a_predictors_action_is_an_integer_as_given() -> None:
    """``predict`` returning 1.7 had played action 1; True action 1; an empty array was an
    ``IndexError``."""
    import gymnasium as gym

    from ut3_gym.agents.rollout import rollout
    from ut3_gym.envs.common import ActionError

    class Predict:
        def __init__(self, action: Any) -> None:
            self.action = action

        def predict(self, obs: Any, deterministic: bool = True) -> Any:
            return self.action, None

    env = gym.make("UT3Stream-Night-v0", split="test")
    for action, message in (
        (np.array([1.7]), r"got np\.float64\(1\.7\)"),
        (np.array([True]), r"got np\.True_"),
        (np.array([], dtype=np.int64), r"an action of shape \(0,\)"),
    ):
        with pytest.raises(ActionError, match=message):
            rollout(env, Predict(action), 1)
    assert len(rollout(env, Predict(np.array([0])), 1)) == 100
    with pytest.raises(TypeError, match=r"rollout: env = 'Foggy': input should be an instance"):
        rollout("Foggy", Predict(np.array([0])), 1)  # type: ignore[arg-type]


def test_entries_built_in_code_are_held_to_an_entry_files_rules() -> None:
    """A code-built ``never`` that played always-16 had been every score's zero; an unbound
    oracle was ranked; two entries of one name merged."""
    from ut3_gym.leaderboard import evaluate
    from ut3_gym.leaderboard.entries import Entry

    never, oracle = Entry("never", "never", ({},)), Entry("oracle", "oracle", ({},), bound=True)
    streams = {"Foggy": [1]}
    for entries, message in (
        ([Entry("never", "always", ({},)), oracle], r"must play policy 'never'"),
        ([never, Entry("oracle", "oracle", ({},))], r"is clairvoyant .*bound = true"),
        ([never, oracle, Entry("a", "never", ({},)), Entry("a", "always", ({},))], r"twice"),
        ([never, oracle, Entry("b", "never", ({},), seeds=(0, 0))], r"repeats a seed"),
        ([never, oracle, Entry("c", "never", ({},), headline=5)], r"'headline' = 5"),
        ([never, oracle, Entry("d", "never", ())], r"settings must be a non-empty"),
    ):
        with pytest.raises(ValueError, match=message):
            evaluate(entries, ["Foggy"], streams=streams, progress=False, read_only=())
    for kwargs, message in (
        ({"task_names": "Foggy"}, r"task_names = 'Foggy'"),
        ({"streams": {"Foggy": []}}, r"a task of it holds no seed"),
        ({"task_names": ["Foggy"], "streams": {"Night": [1]}}, r"no task to play"),
    ):
        with pytest.raises(ValueError, match=message):
            evaluate([never, oracle], **{"progress": False, "read_only": (), **kwargs})
    with pytest.raises(ArgumentError, match=r"evaluate: workers = True"):
        evaluate([never, oracle], ["Foggy"], workers=True, streams=streams, progress=False)


def test_statistics_refuse_samples_they_would_misread() -> None:
    from ut3_gym.leaderboard.statistics import (
        aggregate,
        normalized_scores,
        stratified_bootstrap_ci,
    )

    v = np.array([1.0, 2.0, 3.0])
    for args, kwargs, message in (
        ((v, np.array(["a"])), {}, r"one stratum of one type per value"),
        ((np.array(["1", "2"]), np.array(["a", "a"])), {}, r"1-D real numbers within"),
        ((np.array([1.0, np.inf]), np.array(["a", "a"])), {}, r"1-D real numbers within"),
        ((v, np.array(["a"] * 3)), {"n_boot": 10**12}, r"n_boot = 1000000000000 is out of"),
        ((v, np.array(["a"] * 3)), {"n_boot": 0}, r"n_boot = 0 is out of range"),
        ((v, np.array(["a"] * 3)), {"seed": -1}, r"seed = -1 is out of range"),
    ):
        with pytest.raises(ValueError, match=message):
            stratified_bootstrap_ci(*args, **kwargs)
    columns = {"entry": ["never", "oracle", "x"], "task": "Foggy", "stream_seed": 1}
    episodes = pd.DataFrame({**columns, "return": [np.nan, -1.0, -2.0], "frames": 100})
    with pytest.raises(ValueError, match=r"return = nan; valid: finite numbers"):
        normalized_scores(episodes)  # every score had been 0.0
    with pytest.raises(ValueError, match=r"a table with rows and the columns"):
        normalized_scores(pd.DataFrame({"entry": ["never"]}))
    with pytest.raises(ArgumentError, match=r"aggregate: columns = 'score'"):
        aggregate(pd.DataFrame(), columns="score")  # type: ignore[arg-type]


def test_a_task_spec_built_in_code_is_held_to_a_task_files_rules() -> None:
    from ut3_gym.tasks import get_task

    foggy = get_task("Foggy")
    for change, message in (
        ({"length": 2.9}, r"length = 2\.9; valid: an integer in 2 … 10000"),
        ({"height": 33}, r"height = 33; valid: a multiple of 32"),
        ({"kind": "weird"}, r"kind = 'weird'; valid: \['synthetic', 'folder'\]"),
        ({"held_out": "mid"}, r"held_out = 'mid'"),
        ({"mixed_kinds": ("lava",)}, r"mixed_kinds among"),
        ({"train_streams": -5}, r"train_streams = -5; valid: an integer in 1 … 1000"),
        ({"shift": "lava"}, r"shift = 'lava'"),
    ):
        with pytest.raises(SchemaError, match=message):
            dataclasses.replace(foggy, name="P28", **change)


def test_oracle_sb3_storage_and_pictures_check_what_they_are_given(tmp_path: Path) -> None:
    from ut3_gym.agents.registry import make_policy
    from ut3_gym.leaderboard.plots import plot_pareto
    from ut3_gym.replay import storage
    from ut3_gym.replay.oracle import solve
    from ut3_gym.ttt.cost import load_profile
    from ut3_gym.world import make_stream
    from ut3_gym.world.sheet import contact_sheet

    table, profile = _shipped_table(), load_profile("reference-cpu2")
    for lam in (float("nan"), -1.0, True):
        with pytest.raises(SchemaError, match=r"solve: lam"):
            solve(table, lam, profile, "photo+mae")  # NaN had solved to all-skip
    sb3 = make_policy("sb3", path="policies/sb3_ppo.zip")
    with pytest.raises(ValueError, match=r"sb3 policy: the observation must be a finite 1-D"):
        sb3.act(np.full(8, np.nan), {})  # argmax of NaN logits had been action 0
    cells = np.array(table.data)
    bad = cells.copy()
    bad[:, storage.FRACTION_COLUMNS[0]] = 1.7
    with pytest.raises(ValueError, match=r"pack: fractions outside \[0, 1\]"):
        storage.pack(bad)  # had been stored as 1.0
    with pytest.raises(ValueError, match=r"n_rows: T = 2\.5"):
        storage.n_rows(2.5, 5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"unpack: records of dtype float32"):
        storage.unpack(cells)
    with pytest.raises(ValueError, match=r"a picture is written as a \.png file"):
        plot_pareto([], pd.DataFrame(), tmp_path / "p3.txt")
    stream = make_stream("Clear", 0, length=3)
    for n in (0, True, 2.5):
        with pytest.raises(ValueError, match=r"contact_sheet: n_frames"):
            contact_sheet(stream, tmp_path / "s.png", n)  # type: ignore[arg-type]
    assert not list(tmp_path.iterdir())


def test_public_functions_beside_the_envs_name_a_wrong_argument() -> None:
    from ut3_gym.agents.registry import make_policy
    from ut3_gym.leaderboard.trace_cache import prune_traces, read_cached_trace
    from ut3_gym.tasks import add_task, parse_task

    for call, message in (
        (lambda: make_policy(5), r"make_policy: name = 5"),
        (lambda: add_task("Foggy"), r"add_task: spec = 'Foggy'"),
        (lambda: parse_task(5), r"parse_task: path = 5"),
        (lambda: prune_traces(5, 0.0), r"prune_traces: cache = 5"),
        (lambda: read_cached_trace(None), r"read_cached_trace: path = None"),
    ):
        with pytest.raises(ArgumentError, match=message):
            call()


def test_a_cached_trace_of_values_no_episode_writes_is_rebuilt(tmp_path: Path) -> None:
    """28B: a trace edited to abs_rel −5 with its sha256 recomputed had scored 4.4, above the
    oracle."""
    from ut3_gym._internal.manifest import write_manifest
    from ut3_gym.leaderboard.trace_cache import read_cached_trace

    path = tmp_path / "Clear-1-abc.csv"
    good = pd.DataFrame({"action": [0, 1], "abs_rel": [0.1, np.nan], "reward": [-0.1, -0.2],
                         "cost_ms": [9.5, 20.0]})  # fmt: skip
    for edit, message in (
        ({"abs_rel": [-5.0, 0.1]}, r"abs_rel outside \[0, 80000\]"),
        ({"reward": [np.nan, -0.2]}, r"a reward that is not finite"),
        ({"cost_ms": [-1.0, 0.0]}, r"a cost that is not a finite number ≥ 0"),
    ):
        path.write_text(good.assign(**edit).to_csv(index=False))
        write_manifest(path, {"job": {}})
        with pytest.warns(UserWarning, match=message):
            assert read_cached_trace(path) is None
    path.write_text(good.to_csv(index=False))
    write_manifest(path, {"job": {}})
    assert len(read_cached_trace(path)) == 2


def test_pretraining_sizes_and_an_entrys_model_path_are_named_before_work(
    tmp_path: Path,
) -> None:
    from dataclasses import replace

    from tests.model.test_pretrain import TINY
    from ut3_gym.leaderboard.entries import load_entry
    from ut3_gym.model.pretrain import pretrain

    with pytest.raises(ValueError, match=r"batch \(--batch\) = 3 frames exceeds the 2 training"):
        pretrain(replace(TINY, n_streams=1, stream_length=2, batch=3), tmp_path / "m.pt")
    assert not list(tmp_path.iterdir())
    entry = tmp_path / "x.toml"
    entry.write_text('name = "x"\npolicy = "sb3"\nparams = [{ path = "~nosuchuser27/x.zip" }]\n')
    with pytest.raises(ValueError, match=r"x\.toml: params\[0\]: path ~nosuchuser27"):
        load_entry(entry)
