"""Play one episode with a policy and return its trace, one row per frame."""

from __future__ import annotations

import operator
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
import pandas as pd

from ut3_gym._internal.arguments import checked
from ut3_gym.envs.common import OBS_NAMES, ActionError, action_index
from ut3_gym.metrics import METRIC_NAMES


@runtime_checkable
class Policy(Protocol):
    """A scheduler: ``act(obs, info) -> action``; optionally ``reset(env, seed)`` per episode."""

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int: ...


@runtime_checkable
class Predictor(Protocol):
    """A Stable-Baselines3-style model: ``predict(obs, deterministic=True) -> (action, state)``."""

    def predict(self, observation: Any, *args: Any, **kwargs: Any) -> Any: ...


def _actor(policy: Policy | Predictor) -> Any:
    """``obs, info -> int`` for a policy with ``act`` or a model with SB3's ``predict``."""
    if hasattr(policy, "act"):
        return policy.act
    if hasattr(policy, "predict"):

        def act(obs: np.ndarray, info: dict[str, Any]) -> Any:
            out = policy.predict(obs, deterministic=True)
            if not (isinstance(out, tuple) and len(out) == 2):
                raise TypeError(
                    f"{type(policy).__name__}.predict returned {type(out).__name__}; SB3's "
                    "predict returns (action, state)"
                )
            action = np.asarray(out[0])
            if action.size != 1:
                raise ActionError(
                    f"{type(policy).__name__}.predict returned an action of shape "
                    f"{action.shape}; valid: one integer action"
                )
            return action.reshape(-1)[0]  # its type as given: 1.7 or True is no action

        return act
    raise TypeError(
        f"{type(policy).__name__} is no policy: it needs act(obs, info) or SB3's "
        "predict(obs, deterministic=True)"
    )


def trace_columns(obs_names: tuple[str, ...] = OBS_NAMES, extra: tuple[str, ...] = ()) -> tuple:
    """A trace's columns for an env with these observation fields and extra ``info`` keys."""
    return (
        "frame", "action", "k", *METRIC_NAMES, "cost_ms", "wall_ms", "reward", "keyframe",
        *obs_names, "intensity", "kind", "stream_seed", *extra,
    )  # fmt: skip


TRACE_COLUMNS = trace_columns()
"""The columns of a λ-protocol trace (a streaming trace adds its fields)."""


@checked
def rollout(
    env: gym.Env, policy: Policy | Predictor, stream_seed: int, seed: int = 0
) -> pd.DataFrame:
    """Play ``policy`` on the stream ``stream_seed`` of ``env``'s task.

    Each row holds the action taken at frame t, the outcome of frame t (metrics, cost, reward)
    and the observation the policy acted on (computed before the action).

    Args:
        env: a ut3-gym environment (wrapped or not).
        policy: an object with ``act(obs, info) -> int`` and optional ``reset(env, seed)``,
            or a model with SB3's ``predict(obs, deterministic=True)`` (e.g. ``PPO.load(…)``),
            which plays SB3's own deterministic action.
        stream_seed: which stream to play.
        seed: passed to ``env.reset`` and ``policy.reset`` (policy randomness).
    """
    return trace_frame(play(env, policy, stream_seed, seed))


Columns = dict[str, Any]
"""A trace by column (name → [steps] array or list), in :func:`trace_columns` order."""


@checked
def play(env: gym.Env, policy: Policy | Predictor, stream_seed: int, seed: int = 0) -> Columns:
    """:func:`rollout`'s episode by column, without the DataFrame (what a board that keeps
    only each episode's summary needs: a trace's DataFrame costs more than its 100 table
    steps). :func:`trace_frame` makes it the same DataFrame as :func:`rollout`'s."""
    if not isinstance(env, gym.Env):
        raise TypeError(f"env is a {type(env).__name__}; valid: a Gymnasium env (gym.make(...))")
    u = env.unwrapped
    obs_names = tuple(getattr(u, "obs_names", OBS_NAMES))
    columns = trace_columns(obs_names, tuple(getattr(u, "trace_info", ())))
    info_names = tuple(c for c in columns if c != "wall_ms")  # wall_ms: the env's, always
    act = _actor(policy)
    space = getattr(env, "action_space", None)
    n_actions = int(space.n) if isinstance(space, gym.spaces.Discrete) else 1 << 30
    obs, info = env.reset(seed=seed, options={"stream_seed": stream_seed})
    if hasattr(policy, "act") and hasattr(policy, "reset"):
        policy.reset(env, seed)
    actions: list[int] = []
    rewards: list[Any] = []  # as the env returns them (a float, as a rule)
    walls: list[float] = []
    observed: list[list[float]] = []
    keys: list[tuple[str, ...]] = []
    values: list[tuple] = []
    seen: set[str] | None = None
    names: tuple[str, ...] = ()
    pick = _picker(names)
    done = False
    while not done:
        action = action_index(act(obs, info), n_actions)  # "3", True, 5.9 are no actions
        next_obs, reward, terminated, truncated, info = env.step(action)
        actions.append(action)
        rewards.append(reward)
        o = np.asarray(obs, np.float64).tolist()  # exactly float(v) of each value
        if len(o) != len(obs_names):
            raise ValueError(f"an observation of {len(o)} values; the env names {obs_names}")
        observed.append(o)
        if info.keys() != seen:  # the keys of a step's info: the same every step, as a rule
            seen = set(info)
            names = tuple(c for c in info_names if c in seen)
            pick = _picker(names)
        keys.append(names)
        values.append(pick(info))
        walls.append(float(getattr(u, "last_wall_ms", np.nan)))
        obs, done = next_obs, terminated or truncated
    if not actions or len(set(keys)) > 1:  # steps that differ in their keys: rows decide
        rows = []
        for i, names in enumerate(keys):
            row = {"action": actions[i], "reward": rewards[i]}
            row.update(zip(obs_names, observed[i], strict=True))
            row.update(zip(names, values[i], strict=True))
            row["wall_ms"] = walls[i]
            rows.append(row)
        return {ROWS: rows, **dict.fromkeys(columns)}
    by_name: dict[str, Any] = {"action": actions, "reward": rewards}
    by_name.update(zip(obs_names, map(list, zip(*observed, strict=True)), strict=True))
    if keys[0]:  # info wins over an observation of the same name, as in a row
        by_name.update(zip(keys[0], map(list, zip(*values, strict=True)), strict=True))
    by_name["wall_ms"] = walls
    n = len(actions)
    return {c: _typed(by_name[c]) if c in by_name else np.full(n, np.nan) for c in columns}


def _picker(names: tuple[str, ...]) -> Any:
    """``info -> (info[n] for n in names)`` as a tuple, in C."""
    if len(names) == 1:
        name = names[0]
        return lambda info: (info[name],)
    return operator.itemgetter(*names) if names else lambda info: ()


ROWS = "_rows"
"""The key of a :func:`play` kept as rows (its steps differ in their info keys)."""


_DTYPES: dict[type, type] = {float: np.float64, int: np.int64, bool: np.bool_}


def _typed(values: list) -> Any:
    """``values`` as the array pandas infers for a column of them, where that is plain
    (Python floats, ints or bools only); else the list, for pandas to infer."""
    kinds = set(map(type, values))
    kind = kinds.pop() if len(kinds) == 1 else None
    if kind in _DTYPES:
        try:
            return np.array(values, dtype=_DTYPES[kind])
        except OverflowError:  # an int beyond int64: pandas decides
            return values
    return values


def trace_frame(columns: Columns) -> pd.DataFrame:
    """The DataFrame of a :func:`play` (what :func:`rollout` returns)."""
    if ROWS in columns:
        names = [c for c in columns if c != ROWS]
        return pd.DataFrame(columns[ROWS], columns=names)
    return pd.DataFrame(columns, columns=list(columns))
