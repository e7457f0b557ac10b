"""The first call a user makes: every registered id with its default arguments replays the
shipped train tables on a fresh clone (no tabulation first), visiting the whole split.

The speed of these envs is a benchmark, not a test: ``python benchmarks/default_envs.py``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import ut3_gym  # noqa: F401  (registers the ids)
from ut3_gym._internal.paths import SHIPPED_TABLES
from ut3_gym.envs.registration import env_id, mo_env_id, rt_env_id
from ut3_gym.model.checkpoint import load_checkpoint
from ut3_gym.replay.tables import load_table, table_key
from ut3_gym.tasks import get_task, tasks
from ut3_gym.ttt.engine import TTTConfig

PENDING: tuple[str, ...] = ()
"""Tasks whose train tables are still being tabulated (`ut3-gym tabulate --split train --out
ut3_gym/data/tables --workers 2 --threads 1` resumes where it stopped): their cases are strict
xfails, so they fail the suite once the tables ship and this tuple must be emptied."""
SYNTHETIC = [
    pytest.param(
        t,
        marks=pytest.mark.xfail(strict=True, reason="train tables not yet shipped")
        if t in PENDING
        else (),
    )
    for t, s in tasks(held_out=False).items()
    if s.kind == "synthetic"
]


@pytest.mark.parametrize("task", SYNTHETIC)
def test_every_task_ships_its_train_tables(task: str) -> None:
    spec, source = get_task(task), load_checkpoint()
    seeds = spec.split_seeds("train")
    assert len(seeds) >= 50
    length = spec.split_length("train")
    for seed in seeds:
        key = table_key(spec, seed, length, source, TTTConfig(objective=spec.env.objective))
        load_table(SHIPPED_TABLES / key.filename(), expected=key)  # raises if missing or stale


@pytest.mark.parametrize("task", SYNTHETIC)
@pytest.mark.parametrize("make_id", [env_id, rt_env_id, mo_env_id])
def test_default_env_replays_the_train_split(task: str, make_id: object) -> None:
    torch.set_num_threads(1)
    env = gym.make(make_id(task))  # type: ignore[operator]
    obs, info = env.reset(seed=0)
    assert env.unwrapped._backend.__class__.__name__ == "TableBackend"  # no live network
    seen = {info["stream_seed"]}
    seen |= {env.reset()[1]["stream_seed"] for _ in range(59)}
    assert len(seen) >= 50
    rng = np.random.default_rng(0)
    for _ in range(25):
        obs, reward, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        assert np.isfinite(obs).all() and np.isfinite(np.asarray(reward)).all()
        if terminated or truncated:
            env.reset()


def test_same_seed_same_draws() -> None:
    a, b = gym.make(env_id("Clear")), gym.make(env_id("Clear"))
    draws = [
        [e.reset(seed=7)[1]["stream_seed"], *(e.reset()[1]["stream_seed"] for _ in range(5))]
        for e in (a, b)
    ]
    assert draws[0] == draws[1]
