"""The clocks beyond λ and latest-output: asynchronous adaptation, deadline misses and the
compute budgets. Each replays its table exactly as it steps live on a fresh stream, its oracle
is exact (a brute force over every schedule of a short stream agrees), the checkers pass with
default arguments, and the masks do what the docstrings say."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import ut3_gym
from ut3_gym.envs.protocols import PROTOCOLS

TASK = "Night"
SEED = 5000  # a fresh stream: no split of any task uses it
CLOCKS = {
    "async": {},
    "miss": {},
    "budget": {"budget_ms": 150.0},  # 15 units: binds on a short stream
    "budget_low": {},
}
"""The new protocols and the keywords their short-stream tests add."""


def _make(protocol: str, **kw) -> gym.Env:
    return gym.make(PROTOCOLS[protocol].env_id(TASK), **kw).unwrapped


def _play(env: gym.Env, actions: list[int], seed: int = SEED) -> tuple[float, list[dict]]:
    env.reset(seed=0, options={"stream_seed": seed})
    ret, infos, done, n = 0.0, [], False, 0
    while not done:
        _, r, done, _, info = env.step(actions[n % len(actions)])
        ret, n = ret + r, n + 1
        infos.append(info)
    return ret, infos


@pytest.mark.parametrize("protocol", sorted(CLOCKS))
def test_default_arguments_pass_the_checkers_and_replay_the_train_tables(protocol: str) -> None:
    env = _make(protocol)  # the train split, from its shipped tables
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=True)
    env.reset(seed=3)
    assert env._backend.__class__.__name__ == "TableBackend"


@pytest.mark.parametrize("protocol", sorted(CLOCKS))
def test_table_replay_equals_live_on_a_fresh_stream(
    protocol: str, tabulated: Callable[[str, int, int], Path]
) -> None:
    tables = str(tabulated(TASK, SEED, 8))
    kw = {"length": 8, "threads": 1, **CLOCKS[protocol]}
    actions = [int(a) for a in np.random.default_rng(1).integers(0, 7, 12)]
    replay = _play(_make(protocol, backend="table", tables=tables, **kw), actions)
    live = _play(_make(protocol, backend="live", **kw), actions)
    assert replay[0] == pytest.approx(live[0], abs=1e-5)
    assert len(replay[1]) == len(live[1])
    for a, b in zip(replay[1], live[1], strict=True):
        assert a["k"] == b["k"] and a["frame"] == b["frame"]
        for key in ("abs_rel", "a1", "served_a1", "cost_ms"):
            if key in a and a[key] == a[key]:
                assert a[key] == pytest.approx(b[key], abs=1e-5), key


@pytest.mark.parametrize("protocol", sorted(CLOCKS))
def test_the_oracle_is_the_best_schedule_of_a_short_stream(
    protocol: str, tabulated: Callable[[str, int, int], Path]
) -> None:
    length = 4
    env = _make(
        protocol, backend="table", tables=str(tabulated(TASK, SEED, length)), length=length,
        **CLOCKS[protocol],
    )  # fmt: skip
    env.reset(seed=0, options={"stream_seed": SEED})
    oracle = [int(a) for a in env.optimal_actions()]
    best = max(_play(env, list(seq))[0] for seq in itertools.product(range(7), repeat=length))
    got, _ = _play(env, oracle)
    assert got == pytest.approx(best, abs=1e-9)


def test_async_publishes_when_the_job_ends_and_masks_ttt_while_busy(
    tabulated: Callable[[str, int, int], Path],
) -> None:
    env = _make("async", backend="table", tables=str(tabulated(TASK, SEED, 8)), length=8)
    env.reset(options={"stream_seed": SEED})
    _, _, _, _, info = env.step(5)  # TTT-16 on frame 0
    ready = env.ready_tick(0, 5)
    assert info["k"] == 16 and info["action_mask"].tolist() == [1, 0, 0, 0, 0, 0, 1]
    published_at = None
    for i in range(1, 8):
        _, _, done, _, info = env.step(1)  # TTT-1 requests: skips while the adapter is busy
        if info["published"] is not None and published_at is None:
            published_at = i + 1
        if env._job is not None and env._job[3] == 16:
            assert info["masked"]
        if done:
            break
    assert published_at == -(-ready // env.clock.frame)  # the first frame arriving after it
    env.reset(options={"stream_seed": SEED})
    env.step(5)
    env.step(6)  # reset: the source at once, the job cancelled
    assert env._label is None and env._job is None


def test_budget_masks_what_it_cannot_pay_and_the_observation_says_what_is_left(
    tabulated: Callable[[str, int, int], Path],
) -> None:
    env = _make(
        "budget", backend="table", tables=str(tabulated(TASK, SEED, 8)), length=8, budget_ms=150.0
    )
    obs, info = env.reset(options={"stream_seed": SEED})
    assert info["budget_left"] == 15 and obs[-1] == 1.0
    _, _, _, _, info = env.step(3)  # TTT-4 at frame 0 (mae: 10 ms + 4 × 14.5 ms → 7 units)
    assert info["spent_units"] == env.units(0, 3, True) and not info["masked"]
    obs, _, _, _, info = env.step(5)  # TTT-16 costs 48 units: masked, played as skip
    assert info["masked"] and info["k"] == 0 and info["spent_units"] == 0
    assert obs[-1] == pytest.approx(info["budget_left"] / 15)
    assert info["action_mask"][5] == 0 and info["action_mask"][0] == 1


def test_miss_serves_a_frame_only_with_its_own_output(
    tabulated: Callable[[str, int, int], Path],
) -> None:
    env = _make("miss", backend="table", tables=str(tabulated(TASK, SEED, 8)), length=8)
    _, infos = _play(env, [5])  # TTT-16 on every frame it takes: frames are dropped
    served = sum(i["n_served"] for i in infos)
    assert sum(i["n_scored"] for i in infos) == 8 and 0 < served < 8
    for info in infos:
        assert info["served_a1"] == (info["scored_a1"][0] if info["served"] else 0.0)


def test_every_new_clock_is_a_board_protocol_with_its_section() -> None:
    for name in CLOCKS:
        p = PROTOCOLS[name]
        assert p.board and p.section and p.columns and p.about and p.env_id(TASK) in gym.registry
    assert gym.make("UT3StreamAsync-Night-v0", split="test").unwrapped.share == 0.9


@pytest.mark.slow
@pytest.mark.parametrize("protocol", sorted(CLOCKS))
def test_each_oracle_bounds_every_baseline_on_every_test_stream(protocol: str) -> None:
    from ut3_gym.agents.registry import make_policy

    policies = [make_policy(n) for n in ("never", "always", "uniform", "random", "quantile")]
    for task in ut3_gym.tasks():
        env = gym.make(PROTOCOLS[protocol].env_id(task), split="test", backend="table")
        for seed in ut3_gym.get_task(task).seeds.test:
            env.reset(seed=0, options={"stream_seed": seed})
            oracle = [int(a) for a in env.unwrapped.optimal_actions()]  # timed: benchmarks/
            bound, _ = _play(env.unwrapped, oracle, seed)
            for policy in policies:
                obs, info = env.reset(seed=0, options={"stream_seed": seed})
                policy.reset(env, 0)
                ret, done = 0.0, False
                while not done:
                    obs, r, done, _, info = env.step(int(policy.act(obs, info)))
                    ret += r
                assert ret <= bound + 1e-6, (task, seed, type(policy).__name__)
