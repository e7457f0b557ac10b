"""Clients nobody here wrote: a fresh worker process, MO-Gymnasium's wrappers, cheap rendering
on the table backend, torch threads, and the measured-cost env's relation to tables."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import ut3_gym

ROOT = Path(__file__).resolve().parent.parent


def test_a_fresh_process_makes_the_env_by_the_module_prefixed_id() -> None:
    """Gymnasium 1.x loads no plugin entry points: `ut3_gym:UT3Stream-…` imports the package in
    whichever process makes the env (RLlib's and other workers)."""
    code = textwrap.dedent(
        """
        import sys
        import gymnasium as gym
        assert "ut3_gym" not in sys.modules
        env = gym.make("ut3_gym:UT3Stream-Night-v0", split="test")
        obs, info = env.reset(options={"stream_seed": 1})
        obs, reward, terminated, truncated, info = env.step(5)
        print(obs.shape, round(info["abs_rel"], 6), info["k"])
        """
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *sys.path])}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300
    )
    assert out.returncode == 0, out.stderr
    here = gym.make("UT3Stream-Night-v0", split="test")
    here.reset(options={"stream_seed": 1})
    _, _, _, _, info = here.step(5)
    assert out.stdout.split() == ["(8,)", str(round(info["abs_rel"], 6)), "16"]


def test_mo_variant_has_a_reward_space_and_the_vector_reward() -> None:
    env = gym.make("ut3_gym:UT3StreamMO-Night-v0", split="test")
    space = env.unwrapped.reward_space  # type: ignore[attr-defined]
    assert space.shape == (2,) and space.dtype == np.float32
    env.reset(options={"stream_seed": 1})
    _, reward, _, _, info = env.step(5)
    assert reward.shape == (2,) and reward in space
    np.testing.assert_array_equal(reward, np.float32([-info["abs_rel"], -info["cost_ms"]]))


def test_mo_gymnasium_linear_reward_reproduces_the_scalar_reward() -> None:
    """`LinearReward([1, λ])` of the MO variant is the scalar env's reward, step by step, and
    `MORecordEpisodeStatistics` records the vector return."""
    pytest.importorskip("mo_gymnasium")
    from mo_gymnasium.wrappers import LinearReward, MORecordEpisodeStatistics

    scalar = gym.make("UT3Stream-Night-v0", split="test")
    mo = gym.make("UT3StreamMO-Night-v0", split="test")
    lam = scalar.unwrapped.lam  # type: ignore[attr-defined]
    linear = LinearReward(MORecordEpisodeStatistics(mo), weight=np.array([1.0, lam]))
    scalar.reset(options={"stream_seed": 2})
    linear.reset(options={"stream_seed": 2})
    actions = [0, 5, 0, 0, 3, 6, 1] * 15
    total, done = np.zeros(2), False
    for a in actions:
        _, r, term, _, _ = scalar.step(a)
        _, r_lin, term_lin, _, info = linear.step(a)
        total += info["vector_reward"]
        assert np.isclose(r_lin, r, rtol=1e-5, atol=1e-6), (a, r_lin, r)
        assert term == term_lin
        if term:
            done = True
            break
    assert done
    np.testing.assert_allclose(info["episode"]["r"], total, rtol=1e-5)


def test_render_on_the_table_backend_runs_no_ttt(monkeypatch: pytest.MonkeyPatch) -> None:
    """After a TTT frame replayed from the table, render() does not re-run TTT (it shows the
    source weights' prediction, labelled so), and its panels have a readable height."""
    from ut3_gym.ttt.engine import TTTEngine

    env = gym.make("UT3Stream-Night-v0", split="test", render_mode="rgb_array")
    env.reset(options={"stream_seed": 1})
    env.step(5)  # TTT-16, from the table

    def no_ttt(*args: object, **kwargs: object) -> None:
        raise AssertionError("render() re-ran TTT")

    monkeypatch.setattr(TTTEngine, "adapt", no_ttt)
    img = env.render()
    assert img is not None and img.dtype == np.uint8
    assert img.shape == (2 * (16 + 64) + 56, 2 * 3 * 224, 3)
    header = img[:32]
    assert len(np.unique(header.reshape(-1, 3), axis=0)) > 2, "the panels are labelled"


def test_threads_keyword_sets_torch_threads() -> None:
    import torch

    before = torch.get_num_threads()
    try:
        env = gym.make("UT3Stream-Night-v0", split="test", threads=1)
        env.reset(options={"stream_seed": 1})
        env.step(0)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
    for bad in (0, -2, 1.5, True, 100_000):
        with pytest.raises(ValueError, match=rf"field 'threads': .*\(got {bad}\)"):
            gym.make("UT3Stream-Night-v0", threads=bad)


def test_measured_cost_refuses_tables_saying_why() -> None:
    with pytest.raises(ValueError, match=r"wall-clock.*table replays outcomes.*cost='profile'"):
        gym.make("UT3StreamMeasured-Night-v0", split="test", backend="table")


def test_registered_ids_include_the_mo_variant() -> None:
    assert "UT3StreamMO-Night-v0" in gym.registry
    assert ut3_gym.envs.registration.mo_env_id("Night") == "UT3StreamMO-Night-v0"


def test_bench_reference_runs_on_one_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    """The reference workload is pinned to one BLAS and one torch thread, then restored."""
    import torch
    from threadpoolctl import threadpool_info

    from ut3_gym.cli import bench

    seen: list[tuple[list[int], int]] = []

    def spy(fn: object, repeats: int = 5, number: int = 1) -> float:
        seen.append(([p["num_threads"] for p in threadpool_info()], torch.get_num_threads()))
        return 1.0

    monkeypatch.setattr(bench, "time_ms", spy)
    before = torch.get_num_threads()
    assert bench.reference_numpy_ms() == 1.0
    ((pools, torch_threads),) = seen
    assert pools and set(pools) == {1} and torch_threads == 1
    assert torch.get_num_threads() == before


def test_mo_gymnasium_vectorizes_the_mo_env_with_a_reward_vector_per_env() -> None:
    """Gymnasium's ``make_vec`` keeps a scalar reward per env; MO-Gymnasium's vector env is
    the one docs/ECOSYSTEM.md names."""
    pytest.importorskip("mo_gymnasium")
    from mo_gymnasium.wrappers.vector import MOSyncVectorEnv

    envs = MOSyncVectorEnv([lambda: gym.make("UT3StreamMO-Night-v0", threads=1)] * 2)
    envs.reset(seed=0)
    _, rewards, _, _, _ = envs.step(np.array([0, 5]))
    assert rewards.shape == (2, 2) and np.isfinite(rewards).all()
    assert rewards[1, 1] < rewards[0, 1]  # TTT-16 costs more milliseconds than a skip
    envs.close()
