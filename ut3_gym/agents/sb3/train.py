"""The learned scheduler: a Stable-Baselines3 agent trained on the train streams of all seen tasks
through the table backend (``ut3-gym train-scheduler``).

Training streams are shorter than test streams (``length``, default 20 frames) so that their
tables fit the compute budget; they are tabulated on demand into the cache
(``$UT3_GYM_CACHE/tables``). Validation uses the tasks' val streams, never a test stream.

Any SB3 model plays on the board through the built-in ``sb3`` policy
(:class:`ut3_gym.agents.sb3.policy.SB3`): ``algo`` names any SB3 algorithm (``a2c``, ``dqn``,
``ppo`` …;
looked up in SB3, an unknown name lists the valid ones; a model with a continuous action space
is refused, ut3-gym's actions are discrete). The zip is loaded without unpickling
(:mod:`ut3_gym.agents.sb3.load`); a model trained under ``VecNormalize`` needs
``vecnormalize = "stats.pkl"`` (its ``VecNormalize.save`` file, resolved next to the entry like
``path``) and is refused without it — detected by the ``_last_original_obs`` SB3 saves for a
normalized env, or by a ``*vecnormalize*.pkl`` file next to the zip.

How the ``sb3`` policy acts (skip and reset as one outcome under the source weights) is in
:mod:`ut3_gym.agents.sb3.policy`.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.files import atomic_write, read_json
from ut3_gym._internal.manifest import write_manifest
from ut3_gym._internal.paths import cache_dir
from ut3_gym.agents.registry import make_policy
from ut3_gym.agents.rollout import rollout
from ut3_gym.agents.sb3.config import (
    DQN_LEARNING_STARTS,
    SchedulerConfig,
    default_out,
    rebuild_command,
    scheduler_entry,
    training_streams,
    used_settings,
)
from ut3_gym.agents.sb3.observe import observer
from ut3_gym.envs.lam import UT3StreamEnv
from ut3_gym.envs.protocols import PROTOCOLS, board_protocol
from ut3_gym.replay.tabulate import tabulate
from ut3_gym.tasks import get_task


class TaskMixEnv(gym.Env):
    """Each episode plays one stream of a task drawn uniformly (table backend).

    Observation and action spaces are those of :class:`~ut3_gym.envs.lam.UT3StreamEnv`; each task
    keeps its own reward weight λ.
    """

    metadata = {"render_modes": []}  # noqa: RUF012 (Gymnasium API)

    def __init__(
        self,
        seeds: dict[str, list[int]],
        length: int,
        tables_dir: str | None,
        backend: str = "table",
        protocol: str = "lambda",
        observe: str = "raw",
    ) -> None:
        self.observe = observer(observe)  # what the learner sees (agents.sb3.observe)
        self.envs = {
            t: protocol_env(
                protocol, task=t, split="train", length=length, backend=backend, tables=tables_dir
            )
            for t in seeds
        }
        self.seeds = seeds
        first = next(iter(self.envs.values()))
        self.observation_space = first.observation_space
        self.action_space = first.action_space
        self._names = sorted(seeds)
        self._cur = first

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        task = self._names[int(self.np_random.integers(len(self._names)))]
        pool = self.seeds[task]
        stream = int(pool[int(self.np_random.integers(len(pool)))])
        self._cur = self.envs[task]
        obs, info = self._cur.reset(options={"stream_seed": stream})
        self.observe.reset()
        return self.observe(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self._cur.step(action)
        return self.observe(obs), reward, terminated, truncated, info


def _shipped(task: str, seeds: list[int], length: int) -> set[int]:
    """The ``seeds`` of ``task`` whose tables the package ships (their exact columns, which
    training reads, are float32 in every storage)."""
    from ut3_gym.model.checkpoint import load_checkpoint
    from ut3_gym.replay.tables import SHIPPED_TABLES, table_key
    from ut3_gym.replay.tabulate import tabulated_ttt

    spec, source = get_task(task), load_checkpoint()
    ttt = tabulated_ttt(spec)
    keys = {s: table_key(spec, s, length, source, ttt) for s in seeds}
    return {s for s, key in keys.items() if (SHIPPED_TABLES / key.filename()).is_file()}


def env_class(protocol: str) -> type[UT3StreamEnv]:
    """The env class of a board protocol (its :data:`~ut3_gym.envs.protocols.PROTOCOLS` record)."""
    return PROTOCOLS[board_protocol(protocol)].env_class()


def protocol_env(protocol: str, **kwargs: Any) -> UT3StreamEnv:
    """An env of a board protocol with the keywords its ids add (a budget's fraction, …)."""
    return env_class(protocol)(**{**PROTOCOLS[protocol].kwargs, **kwargs})


def _score(env: UT3StreamEnv, policy: Any, stream: int) -> tuple[float, float, float]:
    """(return, never's return, oracle's return) on one stream."""
    ret = float(rollout(env, policy, stream)["reward"].sum())
    never = float(rollout(env, make_policy("never"), stream)["reward"].sum())
    best = float(rollout(env, make_policy("oracle"), stream)["reward"].sum())
    return ret, never, best


def validate(
    policy: Any,
    seeds: dict[str, list[int]],
    length: int,
    tables_dir: str,
    protocol: str = "lambda",
) -> dict[str, float]:
    """Mean normalized score of ``policy`` per task on the given val streams."""
    out = {}
    for task, ss in seeds.items():
        env = protocol_env(
            protocol, task=task, split="val", length=length, backend="table", tables=tables_dir
        )
        scores = []
        for s in ss:
            r, n, b = _score(env, policy, s)
            scores.append((r - n) / (b - n) if abs(b - n) > 1e-12 else 0.0)
        out[task] = float(np.mean(scores))
    # As on the board: ``overall`` pools the shifted tasks (Clear's oracle headroom is ~0).
    shifted = [t for t in out if get_task(t).shift != "none" and get_task(t).held_out is None]
    out["overall"] = float(np.mean([out[t] for t in shifted] or list(out.values())))
    return out


SCHEDULER_KIND = "ut3-gym learned scheduler"
"""The ``kind`` of a trained scheduler's manifest (``ut3-gym train-scheduler`` writes it)."""


def check_outputs(out: Path) -> None:
    """Refuse, before any work, a model path that is no ``.zip`` or whose zip, ``.json`` or
    ``.toml`` exists and is no scheduler the project trained (its manifest of
    :data:`SCHEDULER_KIND`): a user's ``mine.json`` had been replaced after training."""
    if out.suffix != ".zip":
        raise ValueError(f"train_scheduler: {out} must end in .zip (its .json and .toml beside)")
    siblings = (out, out.with_suffix(".json"), out.with_suffix(".toml"))
    if any(os.path.lexists(p) for p in siblings):
        try:
            ours = read_json(out.with_suffix(".json")).get("kind") == SCHEDULER_KIND
        except (OSError, ValueError, AttributeError):
            ours = False
        if not ours:
            raise FileExistsError(
                f"train_scheduler: {', '.join(str(p) for p in siblings if os.path.lexists(p))} "
                "exist and are no scheduler ut3-gym trained: choose another --out"
            )


@checked
def train_scheduler(
    cfg: SchedulerConfig, out: str | Path | None = None, progress: bool = True
) -> dict[str, Any]:
    """Tabulate (cached) train and val streams, train, validate, save the zip and its entry."""
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.env_util import make_vec_env

    t0 = time.perf_counter()
    env_class(cfg.protocol)  # refuse an unknown protocol before any work
    out = Path(out) if out is not None else default_out(cfg)
    check_outputs(out)
    tables_dir = str(cache_dir() / "tables")
    train, val = training_streams(cfg)
    names = list(train)
    for t in names:  # the shipped train tables serve as they are; the rest into the cache
        shipped = _shipped(t, train[t] + val[t], cfg.length)
        missing = [s for s in train[t] + val[t] if s not in shipped]
        tabulate(t, missing, length=cfg.length, out_dir=tables_dir, progress=progress)
    torch.manual_seed(cfg.seed)
    venv = make_vec_env(
        lambda: TaskMixEnv(
            train, cfg.length, tables_dir, protocol=cfg.protocol, observe=cfg.observe
        ),
        n_envs=cfg.n_envs,
        seed=cfg.seed,
    )
    common: dict[str, Any] = {
        "gamma": cfg.gamma,
        "learning_rate": cfg.learning_rate,
        "seed": cfg.seed,
        "device": "cpu",
        "verbose": 0,
    }
    model: Any
    if cfg.algo == "ppo":
        model = sb3.PPO(
            "MlpPolicy",
            venv,
            ent_coef=cfg.ent_coef,
            n_steps=cfg.n_steps,
            batch_size=cfg.batch_size,
            n_epochs=cfg.n_epochs,
            **common,
        )
    elif cfg.algo == "dqn":
        model = sb3.DQN(
            "MlpPolicy",
            venv,
            learning_starts=DQN_LEARNING_STARTS,
            batch_size=cfg.batch_size,
            **common,
        )
    else:
        raise ValueError(f"unknown algo {cfg.algo!r}; valid: 'ppo', 'dqn'")
    model.learn(total_timesteps=cfg.timesteps, progress_bar=progress)
    out.parent.mkdir(parents=True, exist_ok=True)
    # The old manifest names the old zip's sha256: the new zip would be refused by it.
    out.with_suffix(".json").unlink(missing_ok=True)
    # SB3 writes the zip in place; a crash mid-write must not leave a half zip under its name.
    tmp = out.with_name(f".{out.stem}.partial.zip")
    model.save(str(tmp))
    os.replace(tmp, out)
    return record_scheduler(cfg, out, train, val, tables_dir, time.perf_counter() - t0)


def record_scheduler(
    cfg: SchedulerConfig,
    out: Path,
    train: dict[str, list[int]],
    val: dict[str, list[int]],
    tables_dir: str,
    train_s: float,
) -> dict[str, Any]:
    """Validate the saved scheduler ``out`` and write its manifest and entry (the end of
    :func:`train_scheduler`; ``train_s`` [s]: the time to tabulate and train)."""
    t0 = time.perf_counter()
    observe = {} if cfg.observe == "raw" else {"observe": cfg.observe}
    learned = make_policy("sb3", path=str(out), algo=cfg.algo, **observe)
    proto = cfg.protocol
    scores = {
        "learned": validate(learned, val, cfg.length, tables_dir, proto),
        "ut3-quantile q=0.9": validate(
            make_policy("quantile", q=0.9, k=16), val, cfg.length, tables_dir, proto
        ),
        "uniform n=5": validate(
            make_policy("uniform", n=5, k=16), val, cfg.length, tables_dir, proto
        ),
    }
    manifest = {
        "kind": SCHEDULER_KIND,
        "rebuild": rebuild_command(cfg, out),
        "config": used_settings(cfg),
        "train_seeds": train,
        "val_seeds": val,
        "validation_normalized_score": scores,
        "wall_s": round(train_s + time.perf_counter() - t0, 1),
        "file": out.name,
    }
    manifest = write_manifest(out, manifest)
    entry = out.with_suffix(".toml")
    entry_text = scheduler_entry(cfg, out)
    atomic_write(entry, lambda f: f.write(entry_text.encode()))
    return manifest
