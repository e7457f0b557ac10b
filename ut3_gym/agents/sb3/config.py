"""The settings of a ``train-scheduler`` run (:class:`SchedulerConfig`, checked when made), the
streams it trains and validates on, where it writes and the command line that rebuilds it."""

from __future__ import annotations

import json
import shlex
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, Field

from ut3_gym._internal.schema import BOUNDS, SchemaError, check_call
from ut3_gym.envs.protocols import board_protocol
from ut3_gym.tasks import POLICIES_DIR, get_task, tasks


@dataclass(frozen=True)
class SchedulerConfig:
    """Training run of the learned scheduler."""

    algo: Literal["ppo", "dqn"] = "ppo"
    """``ppo`` or ``dqn`` (for training here; the ``sb3`` policy plays any SB3 algorithm)."""
    protocol: Annotated[str, AfterValidator(board_protocol)] = "lambda"
    """A board protocol (:func:`~ut3_gym.envs.protocols.board_protocols`): ``lambda``
    (``UT3Stream``, reward −abs_rel − λ·ms) or ``streaming`` (``UT3StreamRT``)."""
    timesteps: Annotated[int, Field(ge=1, le=int(BOUNDS["timesteps"].hi))] = 1_000_000
    """Environment steps to train; PPO rounds up to whole rollouts (n_steps × n_envs), so it
    needs at least one."""
    seed: Annotated[int, Field(ge=0, le=int(BOUNDS["seed"].hi))] = 0
    train_streams: Annotated[int, Field(ge=1, le=int(BOUNDS["train_streams"].hi))] = 50
    """Train streams per task: the first seeds of each task's train split, the env's train
    split (``[train] streams``; 5 were too few: the policy trained on them adapted on 71 % of
    the Clear test frames; the scheduler shipped before had 10)."""
    val_streams: Annotated[int, Field(ge=1, le=1000)] = 2
    """Val streams per task."""
    length: Annotated[int, Field(ge=2, le=int(BOUNDS["table_length"].hi))] = 20
    """[frames] Length of training and validation streams (tables are O(T²); the train
    split's ``[train] length``)."""
    n_envs: Annotated[int, Field(ge=1, le=256)] = 4
    gamma: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 0.97
    ent_coef: Annotated[float, Field(ge=0.0, le=10.0, allow_inf_nan=False)] = 0.01
    learning_rate: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 3e-4
    n_steps: Annotated[int, Field(ge=1, le=1_000_000)] = 2048
    """PPO: steps per env between updates. With 4 envs, 8 192 steps per update: the TTT-1 that
    a clear frame does not need costs ~0.003 reward, and smaller rollouts (512 steps, minibatch
    256) left the policy adapting on 23 % of the Clear val frames (14 % with these)."""
    batch_size: Annotated[int, Field(ge=1, le=1_000_000)] = 1024
    """PPO, DQN: minibatch size."""
    n_epochs: Annotated[int, Field(ge=1, le=1000)] = 10
    """PPO: passes over each rollout."""
    observe: Literal["raw", "stream"] = "raw"
    """What the scheduler observes (:mod:`ut3_gym.agents.sb3.observe`): the env's observation,
    or its entropy fields relative to their running mean over the stream (built for shifts
    it never saw)."""

    def __post_init__(self) -> None:
        # The schema layer: strict types and the ranges above (``--set n_envs=0`` is refused
        # before any tabulation starts).
        check_call(type(self), asdict(self), "SchedulerConfig")
        rollout = self.n_steps * self.n_envs
        if rollout > ROLLOUT_MAX:  # the buffer SB3 allocates: bounded before any work
            raise SchemaError(
                f"SchedulerConfig: n_steps × n_envs = {rollout} transitions; at most "
                f"{ROLLOUT_MAX} (lower n_steps or n_envs)"
            )
        if self.algo == "dqn":  # settings DQN would ignore, and a run too short to learn
            default = SchedulerConfig.__dataclass_fields__
            ignored = [f for f in _PPO_ONLY if getattr(self, f) != default[f].default]
            if ignored:
                raise SchemaError(
                    f"SchedulerConfig: {', '.join(ignored)} set PPO only; DQN ignores them"
                )
            if self.timesteps <= DQN_LEARNING_STARTS:
                raise SchemaError(
                    f"SchedulerConfig: DQN learns only after {DQN_LEARNING_STARTS} steps; "
                    f"timesteps = {self.timesteps} would save an untrained network"
                )
        if self.algo == "ppo" and min(rollout, self.batch_size) < 2:  # SB3 asserts both
            raise SchemaError(
                f"SchedulerConfig: PPO needs n_steps × n_envs ≥ 2 and batch_size ≥ 2 (it "
                f"normalizes advantages over a minibatch), got {rollout} and {self.batch_size}"
            )
        if self.algo == "ppo" and self.batch_size > rollout:  # SB3 would truncate it silently
            raise SchemaError(
                f"SchedulerConfig: batch_size = {self.batch_size} is larger than one rollout "
                f"(n_steps × n_envs = {rollout}); PPO would train on minibatches of {rollout} "
                "while the manifest recorded the setting: set batch_size ≤ "
                f"{rollout}"
            )
        if self.algo == "ppo" and self.timesteps < rollout:  # PPO learns whole rollouts
            raise SchemaError(
                f"SchedulerConfig: timesteps = {self.timesteps} is less than one PPO rollout "
                f"(n_steps × n_envs = {rollout}), which PPO would collect and train anyway: "
                f"give timesteps ≥ {rollout}, or lower n_steps or n_envs"
            )


_PPO_ONLY = ("ent_coef", "n_steps", "n_epochs")
"""Settings only PPO reads (DQN's run refuses them rather than record them unused)."""
DQN_LEARNING_STARTS = 2000
"""[steps] DQN's replay warm-up before its first gradient step."""
ROLLOUT_MAX = 1_000_000
"""[transitions] The largest rollout a training run may hold (n_steps × n_envs; ≈ 40 MB of
observations): the probe's n_steps = 10⁶ × 256 envs needed 7.6 GiB after minutes of work."""


def training_streams(cfg: SchedulerConfig) -> tuple[dict[str, list[int]], dict[str, list[int]]]:
    """The train and val seeds per task a run of ``cfg`` plays: the first ``train_streams``
    and ``val_streams`` of each synthetic seen task's splits (a recorded task has no train
    split to learn from; a held-out task none at all).

    Raises:
        SchemaError: a task's split holds fewer streams than asked (a larger number would be
            cut silently while the manifest records it).
    """
    names = [t for t, spec in tasks(held_out=False).items() if spec.kind == "synthetic"]
    out: tuple[dict[str, list[int]], dict[str, list[int]]] = ({}, {})
    for t in names:
        for split, n, picked in (
            ("train", cfg.train_streams, out[0]),
            ("val", cfg.val_streams, out[1]),
        ):
            seeds = list(get_task(t).split_seeds(split))
            if len(seeds) < n:
                raise SchemaError(
                    f"SchedulerConfig: {split}_streams={n}, but task {t}'s {split} split holds "
                    f"{len(seeds)} streams; valid: 1 … {len(seeds)}"
                )
            picked[t] = seeds[:n]
    return out


def default_out(cfg: SchedulerConfig) -> Path:
    """Where ``train-scheduler`` writes ``cfg``'s zip without ``--out``: the shipped folder's
    ``sb3_<algo>[_<protocol>][_<observe>_obs].zip``."""
    suffix = "" if cfg.protocol == "lambda" else f"_{cfg.protocol}"
    suffix += "" if cfg.observe == "raw" else f"_{cfg.observe}_obs"
    return POLICIES_DIR / f"sb3_{cfg.algo}{suffix}.zip"


def rebuild_command(cfg: SchedulerConfig, out: Path | None = None) -> str:
    """The ``ut3-gym train-scheduler`` command line that trains ``cfg`` into ``out`` (``--out``
    only where it is not :func:`default_out`: a hint never rewrites the shipped model)."""
    default = SchedulerConfig()
    cmd = f"ut3-gym train-scheduler --algo {cfg.algo}"
    for key, value in asdict(cfg).items():
        if key == "algo" or value == getattr(default, key):
            continue
        flag = key in ("timesteps", "seed", "protocol")
        cmd += f" --{key} {value}" if flag else f" --set {key}={value}"
    if out is not None and Path(out).absolute() != default_out(cfg).absolute():
        cmd += f" --out {shlex.quote(str(Path(out).absolute()))}"
    return cmd


def used_settings(cfg: SchedulerConfig) -> dict[str, Any]:
    """The settings a run of ``cfg`` used, as its manifest records them (DQN reads no
    PPO-only setting: :data:`_PPO_ONLY` is left out of a DQN run's)."""
    return {k: v for k, v in asdict(cfg).items() if cfg.algo == "ppo" or k not in _PPO_ONLY}


def _toml_string(text: str) -> str:
    """``text`` as a TOML basic string: JSON's escapes are TOML's, and TOML escapes DEL too."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def scheduler_entry(cfg: SchedulerConfig, out: Path) -> str:
    """The leaderboard entry (TOML) of the scheduler ``cfg`` trained into ``out``."""
    name = f"learned-{cfg.algo}" + ("" if cfg.protocol == "lambda" else f"-{cfg.protocol}")
    name += "" if cfg.observe == "raw" else f"-{cfg.observe}-obs"
    about = (
        f"Stable-Baselines3 {cfg.algo.upper()} trained on the train streams of all seen tasks "
        f"(none held out) through the table backend, {cfg.protocol} protocol "
        f"(`{rebuild_command(cfg, out)}`)."
    )
    return (  # strings as JSON's: valid TOML basic strings, whatever the names hold
        f'name = "{name}"\npolicy = "sb3"\n'
        f"description = {_toml_string(about)}\n"
        # A λ-trained scheduler plays both boards (the streaming observation extends the λ
        # one); a streaming-trained one only the streaming board.
        + (f'protocols = ["{cfg.protocol}"]\n' if cfg.protocol != "lambda" else "")
        + f'params = [{{ path = {_toml_string(out.name)}, algo = "{cfg.algo}"'
        + (f', observe = "{cfg.observe}"' if cfg.observe != "raw" else "")
        + " }]\n"
    )
