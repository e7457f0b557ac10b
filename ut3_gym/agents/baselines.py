"""The baseline schedulers: never, always, shallow, random and uniform keyframes, UT³'s
uncertainty-quantile rule and the clairvoyant oracle."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import gymnasium as gym
import numpy as np
from pydantic import Field

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.schema import BOUNDS
from ut3_gym.agents.base import (
    _ADAPTED,
    _MEAN_Z,
    _SINCE,
    BasePolicy,
    _action_of,
    _reset_action,
    _u,
)
from ut3_gym.envs.common import SINCE_CAP

K = Annotated[int, Field(ge=1, le=int(BOUNDS["k"].hi))]
"""A TTT step count; the env's action set must hold it (checked at ``reset``)."""
Probability = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
ZScore = Annotated[float, Field(allow_inf_nan=False)]
"""[σ] A finite entropy z-score."""


class Never(BasePolicy):
    """The source model only: never adapt."""

    name = "never"

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        return 0


class Always(BasePolicy):
    """TTT-k on every frame (scratch: each frame adapted from the source weights)."""

    name = "always"

    @checked
    def __init__(self, k: K = 16) -> None:
        self.k = int(k)

    def reset(self, env: gym.Env, seed: int | None = None) -> None:
        super().reset(env, seed)
        self._a = _action_of(env, self.k)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        return self._a


class Shallow(Always):
    """Few TTT steps on every frame (the cheap end of always-k)."""

    name = "shallow"

    @checked
    def __init__(self, k: K = 1) -> None:
        super().__init__(k)


class Random(BasePolicy):
    """The paper's Random-TTT: TTT-k with probability p on each frame (seeded per episode)."""

    name = "random"

    @checked
    def __init__(self, p: Probability = 0.2, k: K = 16) -> None:
        self.p, self.k = float(p), int(k)

    def reset(self, env: gym.Env, seed: int | None = None) -> None:
        super().reset(env, seed)
        self._a = _action_of(env, self.k)
        self._rng = np.random.default_rng([0 if seed is None else seed, 77])

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        return self._a if self._rng.random() < self.p else 0


class Uniform(BasePolicy):
    """A keyframe every n-th frame (the paper's Naive Strategies 1 (scratch) and 2 (warm))."""

    name = "uniform"

    @checked
    def __init__(
        self,
        n: Annotated[int, Field(ge=1, le=int(BOUNDS["length"].hi))] = 5,
        k: K = 16,
        init: Literal["scratch", "warm"] = "scratch",
    ) -> None:
        self.n, self.k, self.init = int(n), int(k), init
        self.env_kwargs = {"ttt_init": init}  # type: ignore[misc]

    def reset(self, env: gym.Env, seed: int | None = None) -> None:
        super().reset(env, seed)
        if _u(env).init != self.init:
            raise ValueError(
                f"uniform(init={self.init!r}) needs an env with ttt_init={self.init!r}"
            )
        self._a = _action_of(env, self.k)
        self._t = 0  # the frame about to be predicted (act is called once per frame)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        t, self._t = self._t, self._t + 1
        return self._a if t % self.n == 0 else 0


class Quantile(BasePolicy):
    """UT³: TTT-k when the frame's mean entropy exceeds τ_q = quantile(S_val, q).

    The observation carries the mean entropy z-scored against the source; τ_q is z-scored the
    same way at reset, so the comparison is exact. The adapted weights are kept until the next
    keyframe (scratch init).

    Three optional knobs address what the one-sided rule does with adapted weights, whose
    entropy is not on the source's scale (``benchmarks/quantile_val.py`` measures them on val
    streams):

    - ``reset_below`` (a z-score), in the spirit of MADNet's reset: adapted weights make the
      entropy *fall* on the frames after a keyframe — also when the shift has passed and they
      no longer fit — so the rule alone never lets go of them. Adapted weights whose frame
      entropy drops below ``reset_below`` are reset.
    - ``revert_above`` (in σ of the source calibration): on the frame after a keyframe that
      the entropy triggered, when the entropy under the new weights exceeds the keyframe
      frame's entropy (under the weights before it) by more than ``revert_above``, the
      adaptation raised the uncertainty instead of lowering it — as adapting an in-domain frame
      does — and the weights are reset, so the next decision is made on the source's scale.
      Without it, one keyframe on a clear frame lifts the entropy of the next frame above τ_q
      and pulls in the next keyframe.
    - ``refresh`` (frames): held weights are re-adapted that many frames after their keyframe:
      the domain drifts on, and below τ_q the entropy of adapted weights cannot say whether
      they still fit; ``reset_below`` lets go of them. A refresh is scheduled, not triggered by
      the entropy, so ``revert_above`` does not judge it.
    """

    name = "quantile"

    @checked
    def __init__(
        self,
        q: Probability = 0.95,
        k: K = 16,
        reset_below: ZScore | None = None,
        revert_above: ZScore | None = None,
        refresh: Annotated[int, Field(ge=1, lt=SINCE_CAP)] | None = None,
    ) -> None:
        """``refresh`` [frames]: below the observation's frame counter's cap."""
        self.q, self.k = float(q), int(k)
        self.reset_below = None if reset_below is None else float(reset_below)
        self.revert_above = None if revert_above is None else float(revert_above)
        self.refresh = None if refresh is None else int(refresh)

    def reset(self, env: gym.Env, seed: int | None = None) -> None:
        super().reset(env, seed)
        self._a = _action_of(env, self.k)
        cal = _u(env).source.calibration
        self._tau_z = (cal.tau(self.q) - cal.mean[0]) / cal.scale[0]
        self._reset = _reset_action(env)
        self._z_keyframe: float | None = None  # entropy z of the frame just adapted on

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        z = float(obs[_MEAN_Z])
        z_keyframe, self._z_keyframe = self._z_keyframe, None
        adapted = obs[_ADAPTED] > 0.5
        if (
            self.revert_above is not None
            and z_keyframe is not None
            and adapted
            and z - z_keyframe > self.revert_above
        ):
            return self._reset
        if z > self._tau_z:
            self._z_keyframe = z
            return self._a
        if self.reset_below is not None and adapted and z < self.reset_below:
            return self._reset
        if (
            self.refresh is not None
            and adapted
            and round(float(obs[_SINCE]) * SINCE_CAP) >= self.refresh
        ):
            return self._a
        return 0


class Oracle(BasePolicy):
    """The clairvoyant bound: the exact optimal schedule from the stream's table (the env's
    ``optimal_actions``: the λ oracle, or the streaming oracle on ``UT3StreamRT`` envs)."""

    name = "oracle"

    def reset(self, env: gym.Env, seed: int | None = None) -> None:
        super().reset(env, seed)
        self._actions = _u(env).optimal_actions()  # λ or streaming oracle, by the env
        self._t = 0

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        t, self._t = self._t, self._t + 1
        return int(self._actions[t])
