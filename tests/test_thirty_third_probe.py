"""Regression tests of the thirty-third probe round and of the leftovers it started from
(a clock env's ``clock``, the board's Pareto link, ``RecordedSpec`` and the baselines built in
code): docs/RELIABILITY.md, *Rules added after the thirty-third probe*."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch

from ut3_gym._internal.arguments import ArgumentError


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.mark.parametrize("family", ["UT3StreamRT", "UT3StreamAsync", "UT3StreamMiss"])
def test_a_clock_envs_clock_is_checked_whenever_it_is_set(family: str) -> None:
    """``env.unwrapped.clock = None`` had failed at the next step with an AttributeError; a
    clock of three actions on a seven-action env with an IndexError."""
    env = gym.make(f"{family}-Night-v0", length=3)
    env.reset(seed=0)
    u = env.unwrapped
    clock = u.clock
    short = dataclasses.replace(clock, extra=tuple(row[:3] for row in clock.extra))
    for bad, message in ((None, r"clock = None; valid: a ut3_gym"), (short, r"of 3 actions")):
        with pytest.raises(ValueError, match=message):
            u.clock = bad
    assert u.clock is clock
    u.clock = clock  # the env's own clock is taken back
    assert np.isfinite(env.step(0)[1])


def test_the_board_links_only_the_pictures_it_drew(tmp_path: Path) -> None:
    """``write_board`` into a folder without ``pareto.png`` had linked it anyway."""
    from ut3_gym.leaderboard import load_entries
    from ut3_gym.leaderboard.report import board_markdown, write_board

    table = pd.read_csv(Path(__file__).parents[1] / "leaderboard" / "results.csv")
    entries = load_entries()
    assert "pareto.png" in board_markdown(entries, table)
    assert "pareto.png" not in board_markdown(entries, table, pareto=False)
    text = write_board(entries, table, tmp_path).read_text()
    assert "pareto.png" not in text and "timeline.png" not in text


def test_a_recorded_spec_built_in_code_is_held_to_the_task_files_types() -> None:
    """``RecordedSpec(path=3)``, ``depth_scale=True`` / ``inf`` / ``"1"`` had been built (a
    string scale then a raw TypeError)."""
    from ut3_gym.tasks import RecordedSpec

    for kwargs, field in (
        ({"path": 3, "format": "folder"}, "path"),
        ({"path": "", "format": "folder"}, "path"),
        ({"path": "/x", "format": 3}, "format"),
        ({"path": "/x", "format": "folder", "depth_scale": True}, "depth_scale"),
        ({"path": "/x", "format": "folder", "depth_scale": float("inf")}, "depth_scale"),
        ({"path": "/x", "format": "folder", "depth_scale": "1"}, "depth_scale"),
        ({"path": "/x", "format": "folder", "depth_scale": 0.0}, "depth_scale"),
    ):
        with pytest.raises(ValueError, match=rf"RecordedSpec: {field} = "):
            RecordedSpec(**kwargs)  # type: ignore[arg-type]
    assert RecordedSpec("/x", "folder", 0.5).depth_scale == 0.5


def test_baselines_built_in_code_are_checked_as_entries_are() -> None:
    """``Always(k=2.9)``, ``Always(k=True)``, ``Random(p=nan)`` and ``Uniform(init="x")`` had
    been built in code (the entries' check held only for files); the bounds are now one
    annotation read by both."""
    from ut3_gym.agents.baselines import Always, Quantile, Random, Shallow, Uniform
    from ut3_gym.agents.registry import validate_params

    cases = (
        (Always, {"k": 2.9}), (Always, {"k": True}), (Always, {"k": 0}), (Shallow, {"k": "1"}),
        (Random, {"p": float("nan")}), (Random, {"p": 2}), (Uniform, {"init": "x"}),
        (Uniform, {"n": 0}), (Quantile, {"refresh": 10**6}),
        (Quantile, {"reset_below": float("inf")}),
    )  # fmt: skip
    for cls, kwargs in cases:
        name = next(iter(kwargs))
        with pytest.raises(ArgumentError, match=rf"{cls.__name__}.__init__: {name} = "):
            cls(**kwargs)
        with pytest.raises(ValueError, match=rf"field '{name}'"):
            validate_params(cls, kwargs)
    assert Quantile(q=0.9, k=np.int64(4)).k == 4  # a numpy integer is the number it holds
    assert Uniform(3, 2, "warm").env_kwargs == {"ttt_init": "warm"}
