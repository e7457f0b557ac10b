"""The multi-objective variant (MO-Gymnasium's API): ``UT3StreamMO-<Task>-v0``.

The same env as ``UT3Stream-<Task>-v0`` with a vector reward ``[−abs_rel, −cost_ms]`` (float32,
[1] and [ms]) and a ``reward_space``, so MO-Gymnasium's wrappers apply. With
``mo_gymnasium.wrappers.LinearReward(env, weight=np.array([1.0, λ]))`` (λ =
``env.unwrapped.lam``) the scalarized reward is the scalar env's ``−abs_rel − λ·cost_ms``.

>>> import gymnasium as gym
>>> env = gym.make("ut3_gym:UT3StreamMO-Night-v0", split="test")
>>> env.unwrapped.reward_space.shape
(2,)
>>> obs, info = env.reset(options={"stream_seed": 1})
>>> obs, reward, terminated, truncated, info = env.step(5)
>>> bool(reward[0] == np.float32(-info["abs_rel"]) and reward[1] == np.float32(-info["cost_ms"]))
True
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from ut3_gym.envs.lam import UT3StreamEnv

REWARD_NAMES = ("neg_abs_rel", "neg_cost_ms")
"""The reward vector's components: −abs_rel [1] and −cost_ms [ms]."""


class UT3StreamMOEnv(UT3StreamEnv):
    """:class:`~ut3_gym.envs.lam.UT3StreamEnv` with the reward vector ``[−abs_rel, −cost_ms]``
    (``info["reward_vector"]`` of the scalar env) as the reward; ``reward_space`` is
    ``Box([-inf, -inf], [0, 0], (2,), float32)``. Arguments as for the scalar env; a frame
    without valid ground truth contributes −abs_rel = 0, as there."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.reward_space = spaces.Box(
            low=np.array([-np.inf, -np.inf], np.float32),
            high=np.zeros(2, np.float32),
            dtype=np.float32,
        )
        self.reward_dim = 2

    def step(self, action: Any) -> tuple[np.ndarray, np.ndarray, bool, bool, dict[str, Any]]:  # type: ignore[override]
        """One frame; the reward is the float32 vector ``[−abs_rel, −cost_ms]``."""
        obs, _, terminated, truncated, info = super().step(action)
        reward = np.asarray(info["reward_vector"], dtype=np.float32)
        return obs, reward, terminated, truncated, info
