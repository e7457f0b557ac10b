"""Play one episode with a policy and return its trace, one row per frame."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
import pandas as pd

from ut3_gym.env import OBS_NAMES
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

        def act(obs: np.ndarray, info: dict[str, Any]) -> int:
            action, _ = policy.predict(obs, deterministic=True)
            return int(np.asarray(action).reshape(-1)[0])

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
    u = env.unwrapped
    obs_names = tuple(getattr(u, "obs_names", OBS_NAMES))
    columns = trace_columns(obs_names, tuple(getattr(u, "trace_info", ())))
    act = _actor(policy)
    obs, info = env.reset(seed=seed, options={"stream_seed": stream_seed})
    if hasattr(policy, "act") and hasattr(policy, "reset"):
        policy.reset(env, seed)
    rows = []
    done = False
    while not done:
        action = int(act(obs, info))
        next_obs, reward, terminated, truncated, info = env.step(action)
        row = {"action": action, "reward": reward}
        row.update(zip(obs_names, (float(v) for v in obs), strict=True))
        row.update({c: info[c] for c in columns if c in info})
        row["wall_ms"] = float(getattr(env.unwrapped, "last_wall_ms", np.nan))
        rows.append(row)
        obs, done = next_obs, terminated or truncated
    return pd.DataFrame(rows, columns=list(columns))
