"""What every scheduler shares: the :class:`BasePolicy` protocol (``act(obs, info) -> action``,
optional ``reset(env, seed)`` at each episode start, ``env_kwargs`` naming env settings it needs)
and the helpers that read an env's actions and observation fields."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from ut3_gym.envs.common import OBS_NAMES

_MEAN_Z = OBS_NAMES.index("entropy_mean_z")
_SINCE = OBS_NAMES.index("frames_since_keyframe")
_ADAPTED = OBS_NAMES.index("adapted")


def _u(env: gym.Env) -> Any:
    """The unwrapped :class:`~ut3_gym.envs.lam.UT3StreamEnv` (typed loosely: wrappers hide it)."""
    return env.unwrapped


def _reset_action(env: gym.Env) -> int:
    """The reset action: the last one, after skip and the TTT-k of the env's k-set."""
    return len(_u(env).ks) + 1


def _action_of(env: gym.Env, k: int) -> int:
    ks = _u(env).ks
    if k not in ks:
        raise ValueError(f"k={k} is not in the env's k-set {ks}")
    return 1 + ks.index(k)


class BasePolicy:
    """Holds the env between ``reset`` and ``act``; subclasses implement ``act``."""

    name: ClassVar[str] = ""
    env_kwargs: ClassVar[dict[str, Any]] = {}

    def reset(self, env: gym.Env, seed: int | None = None) -> None:
        self.env = env

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:  # pragma: no cover
        raise NotImplementedError

    def __repr__(self) -> str:
        params = ", ".join(
            f"{k}={v!r}"
            for k, v in vars(self).items()
            if k not in ("env",) and not k.startswith("_")
        )
        return f"{type(self).__name__}({params})"
