"""The environment: Gymnasium and SB3 checks on every id, step semantics, reward, determinism."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import ut3_gym
from ut3_gym.envs.common import OBS_NAMES
from ut3_gym.envs.lam import UT3StreamEnv

IDS = ut3_gym.env_ids()


class Cycle:
    """A policy that cycles through a fixed action list."""

    def __init__(self, actions: list[int]) -> None:
        self.actions = actions

    def reset(self, env, seed) -> None:
        self.i = 0

    def act(self, obs, info) -> int:
        a = self.actions[self.i % len(self.actions)]
        self.i += 1
        return a


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_and_sb3_checks(env_id: str) -> None:
    task = env_id.split("-")[1]
    split = "test" if ut3_gym.get_task(task).held_out else "train"  # held out: test only
    env = gym.make(env_id, length=4, backend="live", split=split)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)
    env.close()


def test_make_without_import() -> None:
    code = (
        "import gymnasium as gym; e = gym.make('ut3_gym:UT3Stream-Night-v0'); print(e.action_space)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "Discrete(7)"


def test_registration_is_idempotent() -> None:
    assert ut3_gym.register_envs() == []
    assert all(i in gym.registry for i in IDS)
    assert gym.spec("UT3StreamMeasured-Night-v0").nondeterministic
    assert not gym.spec("UT3Stream-Night-v0").nondeterministic


def test_spaces_and_meanings() -> None:
    env = gym.make("UT3Stream-Foggy-v0", length=3, backend="live").unwrapped
    assert env.action_space == gym.spaces.Discrete(7)
    assert env.action_meanings == ("skip", "ttt-1", "ttt-2", "ttt-4", "ttt-8", "ttt-16", "reset")
    assert env.observation_space.shape == (len(OBS_NAMES),)


def test_live_episode_reward_and_info() -> None:
    env = gym.make("UT3Stream-Night-v0", length=20, backend="live")
    lam = env.unwrapped.lam
    obs, info = env.reset(seed=0, options={"stream_seed": 5})
    actions = [0, 1, 0, 3, 6, 0, 2, 0, 0, 1] * 2
    for t, a in enumerate(actions):
        obs, reward, terminated, truncated, info = env.step(a)
        assert reward == pytest.approx(-info["abs_rel"] - lam * info["cost_ms"], abs=1e-12)
        np.testing.assert_allclose(info["reward_vector"], [-info["abs_rel"], -info["cost_ms"]])
        assert info["frame"] == t and info["stream_seed"] == 5
        assert info["k"] == (0, 1, 2, 4, 8, 16, 0)[a] and info["keyframe"] == (info["k"] > 0)
        for key in ("sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "kind", "intensity"):
            assert key in info
        assert "wall_ms" not in info and env.unwrapped.last_wall_ms > 0
        assert env.observation_space.contains(obs)
        assert terminated == (t == 19) and not truncated
    with pytest.raises(RuntimeError):
        env.step(0)


def test_cost_model_counts_passes_and_steps() -> None:
    env = gym.make("UT3Stream-Night-v0", length=4, backend="live").unwrapped
    p = env.profile
    env.reset(options={"stream_seed": 1})
    assert env.step(0)[4]["cost_ms"] == pytest.approx(p.ms_inference)  # skip: one pass
    info = env.step(4)[4]
    assert info["cost_ms"] == pytest.approx(2 * p.ms_inference + 8 * p.ms_step["photo+mae"])
    assert env.step(6)[4]["cost_ms"] == pytest.approx(2 * p.ms_inference)  # reset: re-predict
    assert env.step(6)[4]["cost_ms"] == pytest.approx(p.ms_inference)  # already at the source


def test_adaptation_changes_the_prediction_of_the_current_frame() -> None:
    s = ut3_gym.make_stream("Foggy", 2, length=60)
    t = int(np.argmax(s.intensity))
    envs = [gym.make("UT3Stream-Foggy-v0", length=60, backend="live").unwrapped for _ in "ab"]
    for env in envs:
        env.reset(options={"stream_seed": 2})
        for _ in range(t):
            env.step(0)
    adapted, skipped = envs[0].step(5)[4], envs[1].step(0)[4]
    assert adapted["frame"] == skipped["frame"] == t
    assert adapted["abs_rel"] != skipped["abs_rel"]


@pytest.mark.parametrize("bad", [-1, 7, 1.5, 100])
def test_out_of_range_action_raises(bad) -> None:
    env = gym.make("UT3Stream-Clear-v0", length=3, backend="live").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"ttt_init": "lukewarm"}, "valid"),
        ({"objective": "dino"}, "valid"),
        ({"cost": "free"}, "valid"),
        ({"backend": "gpu"}, "valid"),
        ({"split": "dev"}, "valid"),
        ({"profile": "toaster"}, "shipped"),
        ({"ttt_init": "warm", "backend": "table"}, "warm"),
    ],
)
def test_bad_arguments_name_the_valid_ones(kwargs: dict, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        UT3StreamEnv(task="Night", **kwargs)


def test_unknown_keyword_names_the_valid_ones() -> None:
    with pytest.raises(TypeError, match="ttt_init"):
        gym.make("UT3Stream-Night-v0", lr=3)


def test_same_seed_same_episode() -> None:
    def run() -> list:
        env = gym.make("UT3Stream-Rainy-v0", length=8, backend="live")
        return ut3_gym.rollout(env, Cycle([1, 0, 6, 2]), stream_seed=4).drop(columns="wall_ms")

    a, b = run(), run()
    assert a.equals(b)


def test_reset_draws_from_the_split() -> None:
    env = gym.make("UT3Stream-Clear-v0", length=3, backend="live", split="test")
    seen = {env.reset(seed=s)[1]["stream_seed"] for s in range(12)}
    assert seen <= set(ut3_gym.get_task("Clear").seeds.test) and len(seen) > 1
    with pytest.raises(ValueError, match="stream_seed"):
        env.reset(options={"stream_seed": -3})
    with pytest.raises(ValueError, match="valid"):
        env.reset(options={"stream": 3})


def test_rollout_trace_columns() -> None:
    env = gym.make("UT3Stream-Mixed-v0", length=5, backend="live")
    trace = ut3_gym.rollout(env, Cycle([0, 1]), stream_seed=0)
    assert len(trace) == 5 and list(trace["frame"]) == [0, 1, 2, 3, 4]
    assert {"action", "abs_rel", "cost_ms", "reward", *OBS_NAMES, "kind"} <= set(trace.columns)
    assert list(trace["k"]) == [0, 1, 0, 1, 0]


def test_render_rgb_array() -> None:
    env = gym.make("UT3Stream-Night-v0", length=3, backend="live", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(1)
    img = env.render()
    assert img.dtype == np.uint8 and img.shape == (2 * (16 + 64) + 56, 2 * 3 * 224, 3)


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_vector_envs_step(mode: str) -> None:
    envs = gym.make_vec(
        "UT3Stream-Clear-v0", num_envs=2, vectorization_mode=mode, length=3, backend="live"
    )
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (2, len(OBS_NAMES))
    obs, reward, _, _, _ = envs.step(np.array([0, 1]))
    assert reward.shape == (2,) and np.all(np.isfinite(reward))
    envs.close()


@pytest.mark.slow
def test_wheel_in_a_fresh_venv(tmp_path: Path) -> None:
    root = Path(__file__).resolve().parents[2]
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "-w",
            str(tmp_path / "dist"),
            str(root),
        ],
        check=True,
        capture_output=True,
    )
    wheel = next((tmp_path / "dist").glob("ut3_gym-*.whl"))
    venv = tmp_path / "venv"
    # System site packages provide torch & co.; the venv's own ut3_gym (the wheel) shadows the
    # editable checkout, which the test asserts.
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run(
        [str(py), "-m", "pip", "install", "--no-deps", str(wheel)], check=True, capture_output=True
    )
    code = textwrap.dedent(
        """
        import gymnasium as gym, ut3_gym, sys
        assert "site-packages" in ut3_gym.__file__, ut3_gym.__file__
        for i in ut3_gym.env_ids():
            # The test split: a held-out task (Dusty, Snowy, Glare) has no train split.
            env = gym.make("ut3_gym:" + i, length=2, backend="live", split="test")
            env.reset(seed=0)
            env.step(0)
        print(len(ut3_gym.env_ids()))
        """
    )
    out = subprocess.run([str(py), "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(len(ut3_gym.env_ids()))


def test_measured_cost_charges_wall_clock() -> None:
    env = gym.make("UT3StreamMeasured-Night-v0", length=3, backend="live")
    env.reset(seed=0)
    info = env.step(1)[4]
    assert info["cost_ms"] == info["wall_ms"] > 0


def test_calibrated_profile_is_accepted(tmp_path: Path) -> None:
    from ut3_gym.ttt.cost import measure_profile

    profile = measure_profile(name="mine", repeats=1)
    path = tmp_path / "mine.json"
    path.write_text(profile.to_json())
    env = gym.make("UT3Stream-Night-v0", length=3, backend="live", profile=str(path)).unwrapped
    env.reset(seed=0)
    assert env.profile.name == "mine"
    assert env.step(0)[4]["cost_ms"] == pytest.approx(profile.ms_inference)


def test_a_protocol_registered_from_a_test_module_gets_an_id_per_task() -> None:
    """A new protocol is one record: registration gives it ids for every task (CONTRIBUTING's
    extension table)."""
    from ut3_gym.envs.protocols import PROTOCOLS, Protocol, register_protocol
    from ut3_gym.envs.registration import env_ids, register_envs

    toy = Protocol(
        name="toy",
        id_prefix="UT3StreamToy",
        entry_point="ut3_gym.envs.lam:UT3StreamEnv",
        description="the λ protocol without a compute price",
        kwargs={"lam": 0.0},
    )
    register_protocol(toy)
    try:
        new = register_envs()
        assert "UT3StreamToy-Clear-v0" in new and "UT3StreamToy-Clear-v0" in env_ids(protocol="toy")
        env = gym.make("UT3StreamToy-Clear-v0")
        assert env.unwrapped.lam == 0.0
        env.reset(seed=0)
        _, reward, _, _, info = env.step(5)  # TTT-16: free when λ = 0
        assert info["cost_ms"] > 0 and reward == -info["abs_rel"]
    finally:
        del PROTOCOLS["toy"]
        for eid in [e for e in gym.registry if e.startswith("UT3StreamToy-")]:
            del gym.registry[eid]


def test_the_resolved_configuration_is_one_frozen_record() -> None:
    """The env's arguments merged with the task's spec, checked once (issue: one config)."""
    import dataclasses

    from ut3_gym.envs.common import EnvConfig

    env = gym.make("UT3Stream-Night-v0", lam=1e-3, length=5)
    cfg = env.unwrapped.config
    assert isinstance(cfg, EnvConfig) and dataclasses.is_dataclass(cfg)
    assert (cfg.task, cfg.split, cfg.lam, cfg.length) == ("Night", "train", 1e-3, 5)
    assert cfg.ks == (1, 2, 4, 8, 16) and cfg.profile == env.unwrapped.profile.name
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.lam = 0.0  # type: ignore[misc]
    with pytest.raises(TypeError, match=r"unknown arguments \['lamda'\]; valid: \['task'"):
        gym.make("UT3Stream-Night-v0", lamda=1e-3)
