"""What every env family shares: the observation layout, the reset options' schema and the
action check."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import gymnasium as gym
import numpy as np
from pydantic import BaseModel, Field

from ut3_gym._internal.paths import path_kind, user_path
from ut3_gym._internal.schema import (
    BOUNDS,
    STRICT,
    SchemaError,
    check_stream_pixels,
    check_table_length,
)
from ut3_gym.ttt.objectives import get_objective

if TYPE_CHECKING:
    from ut3_gym.tasks import TaskSpec
    from ut3_gym.ttt.clock import Clock
    from ut3_gym.ttt.cost import DeviceProfile

OBS_NAMES = (
    "entropy_mean_z",
    "entropy_std_z",
    "entropy_p90_z",
    "entropy_quantile",
    "entropy_delta",
    "frames_since_keyframe",
    "current_k",
    "adapted",
)
"""Observation layout (index → name); see :class:`~ut3_gym.envs.lam.UT3StreamEnv`."""
Z_MAX = 100.0
"""z-scores are clipped to ±Z_MAX (the space's bounds)."""
SINCE_CAP = 100
"""[frames] frames_since_keyframe saturates here (observation 1.0)."""
COSTS = ("profile", "measured")
BACKENDS = ("auto", "live", "table")


def task_name(task: Any) -> str:
    """A task's name for messages (a :class:`~ut3_gym.tasks.TaskSpec` or a string), ≤ 40 chars."""
    return str(getattr(task, "name", task))[:40]


class ResetOptions(BaseModel):
    """The schema of ``reset(options=...)``."""

    model_config = STRICT

    stream_seed: Annotated[int, Field(ge=0, le=int(BOUNDS["seed"].hi))] | None = None
    """The stream to play (any seed, listed in a split or not); default: drawn from the split."""


_OPTIONS = tuple(ResetOptions.model_fields)


class ActionError(ValueError):
    """An action that is none of the action space's (a board names the entry that played it)."""


def action_index(action: Any, n: int) -> int:
    """``action`` as an int in [0, n), accepting Python and numpy integers (also a 0-d array,
    as SB3's ``predict`` returns); ``ValueError`` naming the value otherwise (bool, float,
    NaN, an array of shape (1,) …)."""
    kind = type(action)
    if (kind is int or kind is np.int64) and 0 <= action < n:  # the common cases, first
        return int(action)
    value = action
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    ok = isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)
    if not ok or not 0 <= int(value) < n:
        shape = f" (an array of shape {action.shape})" if isinstance(action, np.ndarray) else ""
        raise ActionError(
            f"action must be an integer in [0, {n - 1}] (one of the action_space), got "
            f"{action!r}{shape}"
        )
    return int(value)


def reset_seed(seed: Any) -> int | None:
    """``reset(seed=…)``: a non-negative integer (numpy's too) or ``None``; ``True`` is no
    seed."""
    if seed is None:
        return None
    hi = int(BOUNDS["reset_seed"].hi)  # SB3's VecEnv.seed(None) draws up to 2³² − 1
    if (
        isinstance(seed, bool | np.bool_)
        or not isinstance(seed, int | np.integer)
        or not 0 <= seed <= hi
    ):
        raise ValueError(f"seed must be an integer in 0 … {hi} or None, got {seed!r}")
    return int(seed)


def check_settings(
    spec: TaskSpec,
    profile: DeviceProfile,
    objective: str,
    cost: str,
    backend: str,
    init: str,
    tables: str | None = None,
    length: int | None = None,
) -> None:
    """Refuse settings that cannot go together, each with a one-line reason: a profile without
    the objective's step cost or measured at another resolution than the task's, a table
    backend with measured cost or warm init, a table folder that is not one, an episode of
    ``length`` [frames] that a live stream could not hold in memory."""
    if length is not None and spec.kind == "synthetic":
        check_stream_pixels(length, spec.height, spec.width, f"task {spec.name}, length={length}")
    if length is not None and backend == "table":  # no table is longer (backend='live' is)
        check_table_length(length, f"task {spec.name}, backend='table', length={length}")
    if tables is not None and not Path(tables).is_dir():
        raise NotADirectoryError(f"tables={tables!r} is not a folder of replay tables")
    if cost == "profile":  # a profile calibrated without the objective: a clear error
        profile.ms_per_step(objective)
        # ... nor without the one a stream's first frame falls back to (no previous frame)
        profile.ms_per_step(get_objective(objective).for_frame(paired=False).name)
        shape = (spec.height, spec.width)
        if tuple(profile.resolution) != shape:
            where = f" ({profile.source})" if profile.source else ""
            raise SchemaError(
                f"device profile {profile.name!r}{where} was measured at "
                f"{profile.resolution[0]}×{profile.resolution[1]} px; task "
                f"{spec.name} runs at {shape[0]}×{shape[1]} px (its costs would "
                "not apply): measure one with `ut3-gym calibrate` or pass cost='measured'"
            )
    if backend == "table" and cost == "measured":
        raise ValueError(
            "cost='measured' charges the wall-clock of the network work a step does, and a "
            "table replays outcomes without doing it (microseconds, nothing to measure); "
            "use cost='profile' to replay tables (`ut3-gym calibrate` measures a profile "
            "of your machine) or backend='live'"
        )
    if backend == "table" and init == "warm":
        raise ValueError(
            "warm init has no table (its weights depend on the whole history); use backend='live'"
        )


def refuse_unknown(unknown: dict[str, Any], env: Any) -> None:
    """A ``TypeError`` naming ``unknown`` keywords and the valid ones
    (:func:`~ut3_gym.envs.protocols.init_keywords` of ``env``'s class)."""
    from ut3_gym.envs.protocols import init_keywords

    if unknown:
        raise TypeError(f"unknown arguments {sorted(unknown)}; valid: {init_keywords(type(env))}")


@dataclass(frozen=True)
class EnvConfig:
    """An env's settings once resolved (its arguments merged with the task's spec) and checked
    (the schema layer against the env's signature, then :func:`check_settings`): everything an
    episode depends on besides the stream and the actions (and the source weights)."""

    task: str
    split: str
    lam: float
    """[1/ms] the price of compute."""
    init: str
    objective: str
    length: int
    """[frames] the episode length."""
    cost: str
    profile: str
    """The device profile's name."""
    backend: str
    tables: str | None
    ks: tuple[int, ...]
    """TTT step counts of the actions 1 … len(ks)."""
    threads: int | None

    @classmethod
    def of(cls, env: Any) -> EnvConfig:
        """The configuration of a built :class:`~ut3_gym.envs.lam.UT3StreamEnv`."""
        return cls(
            task=env.spec_task.name,
            split=env.split,
            lam=env.lam,
            init=env.init,
            objective=env.objective,
            length=env.length,
            cost=env.cost,
            profile=env.profile.name,
            backend=env.backend_name,
            tables=env.tables_dir,
            ks=tuple(env.ks),
            threads=env.threads,
        )


def _get_lam(self: Any) -> float:
    return float(self._lam)


def _set_lam(self: Any, value: Any) -> None:
    b = BOUNDS["lam"]
    number = isinstance(value, int | float | np.integer | np.floating)
    if isinstance(value, bool | np.bool_) or not number or not b.lo <= value <= b.hi:
        raise ValueError(f"lam = {value!r}; valid: a number in {b.lo:g} … {b.hi:g} [1/ms]")
    self._lam = float(value)


LAM = property(_get_lam, _set_lam, doc="[1/ms] The reward weight λ, checked on every assignment.")
"""An env's ``lam``: a number in ``BOUNDS["lam"]`` whenever it is set (a NaN set by a plugin
mid-episode had made every reward NaN, 100 had been accepted)."""


def _get_clock(self: Any) -> Clock:
    return self._clock  # type: ignore[no-any-return]


def _set_clock(self: Any, value: Any) -> None:
    from ut3_gym.ttt.clock import Clock

    space = getattr(self, "action_space", None)
    n = getattr(space, "n", None)
    if not isinstance(value, Clock):
        raise ValueError(
            f"clock = {value!r:.80}; valid: a ut3_gym.ttt.clock.Clock (Clock.from_profile)"
        )
    if n is not None and len(value.extra[0]) != int(n):
        raise ValueError(
            f"clock = a Clock of {len(value.extra[0])} actions; valid: a clock of "
            f"this env's {int(n)} actions (Clock.from_profile with its ks)"
        )
    frames = getattr(self, "_T", None)  # the episode's frames, once reset
    if frames is not None and value.n_frames != frames:
        raise ValueError(
            f"clock = a Clock of {value.n_frames} frames; valid: a clock of the episode's "
            f"{frames} frames (a shorter one had ended the episode early)"
        )
    self._clock = value


CLOCK = property(_get_clock, _set_clock, doc="The episode's :class:`~ut3_gym.ttt.clock.Clock`.")
"""A clock env's ``clock``: a :class:`~ut3_gym.ttt.clock.Clock` of the env's actions and the
episode's frames whenever it is set (``clock = None`` had failed at the next step with an
``AttributeError``, a shorter clock ended the episode early)."""


class ResetNeeded(gym.error.ResetNeeded, RuntimeError):
    """``step()`` before the first ``reset()`` or after the episode's last frame (Gymnasium's
    :class:`~gymnasium.error.ResetNeeded`, and a ``RuntimeError`` as before)."""


def check_can_step(env: Any) -> None:
    """Raise :class:`ResetNeeded` unless ``env`` (a λ or streaming env) has an episode running
    with frames left: ``reset()`` gave it a stream and a backend, and ``_t`` < ``_T``."""
    if getattr(env, "_stream", None) is None or getattr(env, "_backend", None) is None:
        raise ResetNeeded("call reset() before step()")
    if env._t >= env._T:
        raise ResetNeeded(
            f"the episode has ended: its {env._T} frames were played (terminated or truncated "
            "was True on the last step); call reset() to start the next one"
        )


def check_source(source: Any, checkpoint: Any = None, task: Any = None) -> None:
    """``source`` must be ``None`` or a :class:`~ut3_gym.model.checkpoint.SourceModel`; a
    ``TypeError`` saying how to wrap a network otherwise. With the env's ``checkpoint`` and task
    spec ``task``: not both a source and a checkpoint, and a source checked at the task's frame
    size (``ValueError``)."""
    from ut3_gym.model.checkpoint import SourceModel

    if source is not None and not isinstance(source, SourceModel):
        raise TypeError(
            "source must be a SourceModel; wrap your network with "
            "ut3_gym.model.checkpoint.source_from_model"
        )
    if source is not None and checkpoint is not None:
        raise ValueError("pass a checkpoint path or a source model, not both")
    path = None if checkpoint is None else user_path(checkpoint, "checkpoint")
    if path is not None and not path.is_file():
        raise FileNotFoundError(  # at make, not at the first reset
            f"checkpoint={str(checkpoint)!r} is {path_kind(path)}; valid: a *.pt file "
            "`ut3-gym pretrain --out` wrote"
        )
    if source is not None and task is not None:
        source.check_size(task.height, task.width, f"task {task.name}'s frames")


def split_seeds(env: Any, split: str, given: dict[str, Any]) -> tuple[int, ...]:
    """The seeds of ``split`` of ``env.spec_task``; a held-out task asked for its train split
    is a ``ValueError`` naming the call that works (the env's id under its protocol, from its
    class and keywords ``given``; a subclass's own keywords are attributes set already)."""
    from ut3_gym.envs.protocols import env_id_of

    try:
        return tuple(env.spec_task.split_seeds(split))
    except ValueError as err:
        if env.spec_task.held_out is None or split != "train":
            raise
        eid = env_id_of(type(env), env.spec_task.name, {**vars(env), **given}) or "<its id>"
        raise ValueError(f"{err}: gym.make({eid!r}, split='test')") from None


def resolve_ttt(objective: str | None, ttt_config: Any, task_objective: str) -> Any:
    """The env's :class:`~ut3_gym.ttt.engine.TTTConfig`: ``ttt_config`` (default settings when
    ``None``) with the objective ``objective``, else ``ttt_config``'s own where it is not the
    default, else the task's. Two different objectives given are refused (one would be
    dropped), and a ``ttt_config`` left at the default objective never overrides the task's."""
    from dataclasses import replace

    from ut3_gym.ttt.engine import TTTConfig
    from ut3_gym.ttt.objectives import get_objective

    if ttt_config is not None and not isinstance(ttt_config, TTTConfig):
        raise TypeError(f"ttt_config must be a TTTConfig, got {type(ttt_config).__name__}")
    base = ttt_config or TTTConfig()
    default = TTTConfig().objective
    if objective is not None and base.objective not in (default, objective):
        raise ValueError(
            f"objective={objective!r} and ttt_config.objective={base.objective!r} differ; "
            "give the objective once"
        )
    chosen = objective or (base.objective if base.objective != default else task_objective)
    get_objective(chosen)  # an unknown name lists the registered ones
    return replace(base, objective=chosen)


def check_id_task(env: Any) -> None:
    """Refuse an env made from an id of one task with ``task=`` another
    (``gym.make("UT3Stream-Night-v0", task="Foggy")``: its results would carry the id's task),
    or with another value of a setting its protocol's id fixes (``budget_frames`` of
    ``UT3StreamBudgetLow``, ``cost`` of ``UT3StreamMeasured``).

    Raises:
        ValueError: naming the id and the id of the task given.
    """
    from ut3_gym.envs.protocols import PROTOCOLS, env_id_of

    spec, task = getattr(env, "spec", None), env.spec_task.name
    eid = getattr(spec, "id", None)
    if not isinstance(eid, str) or eid == "UT3Stream-Folder-v0":
        return
    if eid.endswith(f"-{task}-v0"):  # an id also fixes its protocol's settings
        protocol = next((p for p in PROTOCOLS.values() if p.env_id(task) == eid), None)
        for key, value in (protocol.kwargs if protocol else {}).items():
            given = getattr(env, key, value)
            if given != value:
                other = env_id_of(type(env), task, {key: given}) or "another id"
                raise ValueError(
                    f"{eid} fixes {key}={value!r}; {key}={given!r} plays under {other}"
                )
        return
    fixed = eid.rsplit("-", 2)
    raise ValueError(
        f"{eid} fixes task {fixed[-2] if len(fixed) == 3 else '?'}; task={task!r} plays under "
        f"another id ({eid.replace(f'-{fixed[-2]}-', f'-{task}-')})"
    )
