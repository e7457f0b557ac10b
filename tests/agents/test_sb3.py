"""The learned scheduler: a tiny training run is reproducible and produces a usable entry."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from ut3_gym.agents.registry import make_policy
from ut3_gym.agents.sb3.config import SchedulerConfig
from ut3_gym.agents.sb3.train import TaskMixEnv, train_scheduler

TINY = SchedulerConfig(
    timesteps=256, train_streams=1, val_streams=1, length=4, n_envs=2, n_steps=64, batch_size=64
)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict]:
    d = tmp_path_factory.mktemp("sb3")
    a = train_scheduler(TINY, out=d / "a.zip", progress=False)
    train_scheduler(TINY, out=d / "b.zip", progress=False)
    return d / "a.zip", d / "b.zip", a


def test_tiny_training_is_reproducible(runs: tuple[Path, Path, dict]) -> None:
    a, b, _ = runs
    pa = make_policy("sb3", path=str(a))._model.policy.state_dict()
    pb = make_policy("sb3", path=str(b))._model.policy.state_dict()
    assert all(torch.equal(pa[k], pb[k]) for k in pa)


def test_entry_and_manifest_are_written(runs: tuple[Path, Path, dict]) -> None:
    a, _, manifest = runs
    assert a.with_suffix(".toml").is_file() and a.with_suffix(".json").is_file()
    scores = manifest["validation_normalized_score"]["learned"]
    assert set(scores) >= {"Night", "Clear", "overall"}
    assert all(np.isfinite(v) for v in scores.values())
    policy = make_policy("sb3", path=str(a))
    assert policy.act(np.zeros(8, np.float32), {"frame": 0}) in range(7)


def test_task_mix_env_visits_every_task() -> None:
    env = TaskMixEnv({"Clear": [100], "Night": [100]}, length=4, tables_dir=None, backend="live")
    seen = set()
    for seed in range(8):
        env.reset(seed=seed)
        seen.add(env._cur.spec_task.name)
    assert seen == {"Clear", "Night"}


def test_rebuild_command_parses_back_to_its_config() -> None:
    import shlex
    from dataclasses import replace

    from ut3_gym.agents.sb3.config import rebuild_command
    from ut3_gym.cli.app import build_parser
    from ut3_gym.cli.commands import scheduler_config

    cfg = replace(SchedulerConfig(), timesteps=12345, seed=3, n_epochs=5, learning_rate=1e-3)
    argv = shlex.split(rebuild_command(cfg))[1:]
    assert scheduler_config(build_parser().parse_args(argv)) == cfg
    assert rebuild_command(SchedulerConfig()) == "ut3-gym train-scheduler --algo ppo"
    with pytest.raises(ValueError, match="KEY=VALUE"):
        scheduler_config(build_parser().parse_args(["train-scheduler", "--set", "nope=1"]))
    with pytest.raises(ValueError, match="integer"):
        scheduler_config(build_parser().parse_args(["train-scheduler", "--set", "n_steps=1.5"]))
    args = build_parser().parse_args(["train-scheduler", "--set", "n_steps=1e3"])
    assert scheduler_config(args).n_steps == 1000


def test_ppo_acts_on_the_most_probable_outcome(runs: tuple[Path, Path, dict]) -> None:
    import gymnasium as gym

    a, _, _ = runs
    policy = make_policy("sb3", path=str(a))
    env = gym.make("UT3Stream-Night-v0", length=4, backend="live")
    policy.reset(env, 0)
    rng = np.random.default_rng(0)
    for _ in range(50):
        obs = rng.normal(size=8).astype(np.float32)
        obs[7] = 0.0  # source weights: skip (0) and reset (6) are one outcome
        obs_t, _ = policy._model.policy.obs_to_tensor(obs)
        with torch.no_grad():
            p = policy._model.policy.get_distribution(obs_t).distribution.probs[0].numpy()
        merged = np.r_[p[0] + p[6], p[1:6]]
        assert policy.act(obs, {}) == int(np.argmax(merged))
        obs[7] = 1.0  # adapted: SB3's own deterministic action
        assert policy.act(obs, {}) == int(policy._model.predict(obs, deterministic=True)[0])


def test_streaming_training_writes_a_streaming_only_entry(
    runs: tuple[Path, Path, dict], tmp_path: Path
) -> None:
    import shlex
    from dataclasses import replace

    from ut3_gym.agents.sb3.config import rebuild_command
    from ut3_gym.cli.app import build_parser
    from ut3_gym.cli.commands import scheduler_config
    from ut3_gym.leaderboard import load_entry

    cfg = replace(TINY, protocol="streaming")  # the λ run's short tables serve both protocols
    manifest = train_scheduler(cfg, out=tmp_path / "rt.zip", progress=False)
    assert all(np.isfinite(v) for v in manifest["validation_normalized_score"]["learned"].values())
    entry = load_entry(tmp_path / "rt.toml")
    assert entry.protocols == ("streaming",)
    policy = make_policy("sb3", path=str(tmp_path / "rt.zip"))
    assert policy.act(np.zeros(10, np.float32), {"frame": 0}) in range(7)
    argv = shlex.split(rebuild_command(cfg))[1:]
    assert "--protocol streaming" in rebuild_command(cfg)
    assert scheduler_config(build_parser().parse_args(argv)) == cfg


@pytest.mark.parametrize("protocol", ["async", "miss", "budget", "budget_low"])
def test_every_clock_trains_a_scheduler(
    protocol: str, runs: tuple[Path, Path, dict], tmp_path: Path
) -> None:
    from dataclasses import replace

    from ut3_gym.envs.protocols import PROTOCOLS
    from ut3_gym.leaderboard import load_entry

    cfg = replace(TINY, protocol=protocol)  # the λ run's short tables serve every clock
    manifest = train_scheduler(cfg, out=tmp_path / f"{protocol}.zip", progress=False)
    assert all(np.isfinite(v) for v in manifest["validation_normalized_score"]["learned"].values())
    assert load_entry(tmp_path / f"{protocol}.toml").protocols == (protocol,)
    env = PROTOCOLS[protocol].env_class()(task="Night", split="train", length=4)
    obs, info = env.reset(seed=0)
    policy = make_policy("sb3", path=str(tmp_path / f"{protocol}.zip"))
    assert policy.act(obs, info) in range(7)


def test_a_scheduler_observing_per_stream_trains_and_plays_as_it_trained(tmp_path: Path) -> None:
    from dataclasses import replace

    from ut3_gym.agents.sb3.observe import StreamRelative
    from ut3_gym.leaderboard import load_entry

    cfg = replace(TINY, observe="stream")
    manifest = train_scheduler(cfg, out=tmp_path / "s.zip", progress=False)
    assert manifest["config"]["observe"] == "stream"
    entry = load_entry(tmp_path / "s.toml")
    assert entry.name == "learned-ppo-stream-obs" and entry.settings[0]["observe"] == "stream"
    t = StreamRelative()
    a = t(np.array([1.0, 2.0, 3.0, 0.5, 9.0, 0, 0, 0], np.float32))
    b = t(np.array([3.0, 2.0, 1.0, 0.5, 9.0, 0, 0, 0], np.float32))
    assert a[:4].tolist() == [0, 0, 0, 0] and b[:4].tolist() == [1, 0, -1, 0] and b[4] == 9
    t.reset()
    assert t(b)[:4].tolist() == [0, 0, 0, 0]
