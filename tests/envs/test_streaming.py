"""The streaming protocol: the clock's semantics, table replay = live, the streaming oracle is
exact and an upper bound, every policy runs, Gymnasium and SB3 checkers pass."""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import ut3_gym
from ut3_gym.agents.registry import make_policy
from ut3_gym.agents.rollout import rollout
from ut3_gym.envs.registration import rt_env_id
from ut3_gym.envs.streaming import RT_OBS_NAMES, UT3StreamRTEnv
from ut3_gym.replay import tables
from ut3_gym.replay.streaming_oracle import solve_streaming
from ut3_gym.ttt.clock import LAG_MAX, Clock, plan_job
from ut3_gym.ttt.cost import load_profile

LENGTH = 8
SEED = 5000  # a fresh stream: no split of any task uses it
TASK = "Night"


@pytest.fixture(scope="module")
def table_dir(tabulated: Callable[[str, int, int], Path]) -> Path:
    return tabulated(TASK, SEED, LENGTH)


def _env(table_dir: Path, backend: str = "table", **kw) -> UT3StreamRTEnv:
    env = gym.make(
        rt_env_id(TASK), length=LENGTH, backend=backend, tables=str(table_dir), **kw
    ).unwrapped
    assert isinstance(env, UT3StreamRTEnv)
    return env


def _play(env: UT3StreamRTEnv, actions: list[int]) -> tuple[float, list[dict]]:
    env.reset(options={"stream_seed": SEED})
    ret, infos, done, n = 0.0, [], False, 0
    while not done:
        _, r, done, _, info = env.step(actions[n % len(actions)])
        ret, n = ret + r, n + 1
        infos.append(info)
    return ret, infos


# -- the clock -----------------------------------------------------------------------------


def _toy_clock(n_frames: int = 10) -> Clock:
    # Δ = 100 ticks, a pass 10, a TTT step 30; actions: skip, TTT-1, TTT-4, reset.
    extra = (0, 40, 130, 10)
    return Clock(n_frames, 1.0, 100, (10,) * n_frames, (extra,) * n_frames)


def test_clock_takes_the_newest_frame_and_idles_without_one() -> None:
    c = _toy_clock()
    job = plan_job(c, 0, 0, 2)  # TTT-4 on frame 0: ends at 140
    assert (job.published, job.end) == (10, 140)
    assert job.next == (1, 140)  # frame 1 arrived at 100, the newest at 140: no idling
    assert job.before == (0, 0)  # frame 0's deadline (100) falls before the adapted output
    assert job.after == (1, 0)  # nothing else is scored before frame 1's first output (150)
    skip = plan_job(c, 1, 140, 0)  # ends at 150; frame 2 arrives at 200
    assert skip.next == (2, 200) and skip.before == (1, 1)
    slow = plan_job(c, 2, 200, 2)  # ends at 340: frame 3 (arrived at 300) is the newest
    assert slow.next == (3, 340)
    last = plan_job(c, 9, 900, 0)
    assert last.next is None and last.before == (9, 9)


def test_every_frame_is_scored_once_in_order() -> None:
    c = _toy_clock(20)
    rng = np.random.default_rng(0)
    for _ in range(50):
        f, s, seen = 0, 0, []
        while True:
            job = plan_job(c, f, s, int(rng.integers(0, 4)))
            for seg in (job.before, job.after):
                if seg.last >= seg.first:
                    seen += list(range(seg.first, seg.last + 1))
                    assert f <= seg.first and seg.last - f <= c.max_lag()
            if job.next is None:
                break
            f, s = job.next
        assert seen == list(range(20))


def test_a_setting_that_needs_longer_lags_is_refused() -> None:
    profile = load_profile("reference-cpu2")
    ks = (1, 2, 4, 8, 16)
    Clock.from_profile(profile, "photo+mae", ks, 100, fps=10, speed=1)
    with pytest.raises(ValueError, match=f"tables hold lags up to {LAG_MAX}"):
        Clock.from_profile(profile, "photo+mae", ks, 100, fps=30, speed=1)
    with pytest.raises(ValueError, match="does not fit in a frame interval"):
        Clock.from_profile(profile, "photo+mae", ks, 100, fps=200, speed=1)
    with pytest.raises(ValueError, match="speed"):
        UT3StreamRTEnv(task=TASK, speed=0)


# -- the env -------------------------------------------------------------------------------


def test_table_replay_equals_live(table_dir: Path) -> None:
    rng = np.random.default_rng(1)
    for _ in range(2):
        actions = [int(a) for a in rng.integers(0, 7, LENGTH)]
        r_live, live = _play(_env(table_dir, "live"), actions)
        r_table, table = _play(_env(table_dir, "table"), actions)
        assert r_live == pytest.approx(r_table, abs=1e-5)
        for a, b in zip(live, table, strict=True):
            for key in ("frame", "scored", "lags", "dropped", "cost_ms", "k", "n_scored"):
                assert a[key] == b[key], key
            for key in ("abs_rel_sum", "a1_sum"):
                assert a[key] == pytest.approx(b[key], abs=1e-5), key


def test_compute_makes_depth_stale(table_dir: Path) -> None:
    _, infos = _play(_env(table_dir), [5])  # always TTT-16: 250-500 ms a job at 10 fps
    assert max(max(i["lags"]) for i in infos if i["lags"]) >= 2
    assert sum(i["dropped"] for i in infos) > 0
    _, fast = _play(_env(table_dir, speed=4.0), [5])
    assert sum(i["dropped"] for i in fast) < sum(i["dropped"] for i in infos)
    _, skip = _play(_env(table_dir), [0])
    assert all(i["lags"] == [0] and i["dropped"] == 0 for i in skip)
    assert sum(i["n_scored"] for i in infos) == LENGTH == sum(i["n_scored"] for i in skip)


def test_oracle_is_exact_and_an_upper_bound(table_dir: Path) -> None:
    env = _env(table_dir)
    env.reset(options={"stream_seed": SEED})
    res = solve_streaming(env.table(), env.clock)
    ret, _ = _play(env, [int(a) for a in res.actions])
    assert ret == pytest.approx(res.ret, abs=1e-6)
    # Brute force over the first decisions' actions, each followed by skips, and full
    # constant schedules: nothing beats the DP.
    best = -np.inf
    for head in itertools.product(range(7), repeat=3):
        env.reset(options={"stream_seed": SEED})
        total, done, n = 0.0, False, 0
        while not done:
            _, r, done, _, _ = env.step(head[n] if n < len(head) else 0)
            total, n = total + r, n + 1
        best = max(best, total)
    assert best <= res.ret + 1e-9
    for name, params in [
        ("never", {}),
        ("always", {"k": 16}),
        ("always", {"k": 2}),
        ("uniform", {"n": 3, "k": 4}),
        ("random", {"p": 0.3, "k": 8}),
        ("quantile", {"q": 0.9, "k": 4}),
    ]:
        trace = rollout(env, make_policy(name, **params), stream_seed=SEED)
        assert trace["reward"].sum() <= res.ret + 1e-9, name
    oracle_trace = rollout(env, make_policy("oracle"), stream_seed=SEED)
    assert oracle_trace["reward"].sum() == pytest.approx(res.ret, abs=1e-6)


def test_checkers_and_vector_envs(table_dir: Path) -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    # The checkers reset with seeds: a task whose test split is the tabulated stream.
    base = ut3_gym.get_task(TASK)
    spec = dataclasses.replace(base, seeds=dataclasses.replace(base.seeds, test=(SEED,)))
    kw = {"task": spec, "split": "test", "length": LENGTH, "backend": "table"}
    env = UT3StreamRTEnv(**kw, tables=str(table_dir))
    check_env(env, skip_render_check=True)
    sb3_check_env(UT3StreamRTEnv(**kw, tables=str(table_dir)), warn=True)
    assert env.observation_space.shape == (len(RT_OBS_NAMES),)
    vec = gym.vector.SyncVectorEnv(
        [lambda: UT3StreamRTEnv(**kw, tables=str(table_dir)) for _ in range(2)]
    )
    obs, _ = vec.reset(seed=0)
    for _ in range(4):
        obs, *_ = vec.step(np.array([1, 0]))
    assert obs.shape == (2, len(RT_OBS_NAMES))
    vec.close()


def test_same_seed_same_episode(table_dir: Path) -> None:
    a = _play(_env(table_dir), [3, 0, 6, 1])
    b = _play(_env(table_dir), [3, 0, 6, 1])
    assert a[0] == b[0] and [i["scored"] for i in a[1]] == [i["scored"] for i in b[1]]


def test_every_task_has_a_streaming_id() -> None:
    for name in ut3_gym.tasks():
        assert rt_env_id(name) in gym.registry


def test_a_table_of_the_old_format_is_refused_with_the_rebuild_command(
    table_dir: Path, tmp_path: Path
) -> None:
    import json
    import shutil

    for suffix in (".npy", ".json"):
        src = table_dir / TASK / f"{SEED}-{LENGTH}{suffix}"
        (tmp_path / TASK).mkdir(exist_ok=True)
        shutil.copy(src, tmp_path / TASK / src.name)
    manifest = tmp_path / TASK / f"{SEED}-{LENGTH}.json"
    d = json.loads(manifest.read_text())
    d["key"]["format"] = 1
    manifest.write_text(json.dumps(d))
    env = UT3StreamRTEnv(task=TASK, length=LENGTH, backend="table", tables=str(tmp_path))
    with pytest.raises(tables.TableError, match=r"format.*ut3-gym tabulate --task Night"):
        env.reset(options={"stream_seed": SEED})
