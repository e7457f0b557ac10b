"""Scheduler policies: the baselines of the paper, UT³'s uncertainty-quantile rule, the oracle,
and a Stable-Baselines3 model — each built by :func:`make_policy`.

A policy is any object with ``act(obs, info) -> action`` and optionally ``reset(env, seed)``,
called at each episode start. ``env_kwargs`` (optional) names environment settings a policy
needs, e.g. ``{"ttt_init": "warm"}`` for warm uniform keyframes.
"""

from __future__ import annotations

import importlib
import inspect
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from ut3_gym._internal.schema import SchemaError, check_call
from ut3_gym.env import OBS_NAMES, SINCE_CAP

_MEAN_Z = OBS_NAMES.index("entropy_mean_z")
_SINCE = OBS_NAMES.index("frames_since_keyframe")
_ADAPTED = OBS_NAMES.index("adapted")


def _u(env: gym.Env) -> Any:
    """The unwrapped :class:`~ut3_gym.env.UT3StreamEnv` (typed loosely: wrappers hide it)."""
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


class Never(BasePolicy):
    """The source model only: never adapt."""

    name = "never"

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        return 0


class Always(BasePolicy):
    """TTT-k on every frame (scratch: each frame adapted from the source weights)."""

    name = "always"

    def __init__(self, k: int = 16) -> None:
        self.k = int(k)

    def reset(self, env: gym.Env, seed: int | None = None) -> None:
        super().reset(env, seed)
        self._a = _action_of(env, self.k)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        return self._a


class Shallow(Always):
    """Few TTT steps on every frame (the cheap end of always-k)."""

    name = "shallow"

    def __init__(self, k: int = 1) -> None:
        super().__init__(k)


class Random(BasePolicy):
    """The paper's Random-TTT: TTT-k with probability p on each frame (seeded per episode)."""

    name = "random"

    def __init__(self, p: float = 0.2, k: int = 16) -> None:
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"p must lie in [0, 1], got {p}")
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

    def __init__(self, n: int = 5, k: int = 16, init: str = "scratch") -> None:
        if n < 1:
            raise ValueError(f"n must be ≥ 1, got {n}")
        if init not in ("scratch", "warm"):
            raise ValueError(f"init must be 'scratch' or 'warm', got {init!r}")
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

    def __init__(
        self,
        q: float = 0.95,
        k: int = 16,
        reset_below: float | None = None,
        revert_above: float | None = None,
        refresh: int | None = None,
    ) -> None:
        if not 0.0 <= q <= 1.0:
            raise ValueError(f"q must lie in [0, 1], got {q}")
        if refresh is not None and not 1 <= refresh < SINCE_CAP:
            raise ValueError(f"refresh must lie in [1, {SINCE_CAP}) frames, got {refresh}")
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


class SB3(BasePolicy):
    """A trained Stable-Baselines3 model (any SB3 algorithm by name), acting deterministically.

    The zip is loaded without unpickling (:func:`ut3_gym.sb3_load.load_sb3`) and checked
    against its manifest's sha256 where one lies next to it; ``trusted=True`` allows a zip that
    needs unpickling (code from the file runs). A model trained under ``VecNormalize`` needs its
    statistics file (``vecnormalize``, resolved like ``path``); without it the model is refused,
    since it would act on unnormalized observations. Under the source weights, skip and reset
    are one outcome: a model with a categorical policy (PPO, A2C …) plays the most probable
    outcome, their probabilities merged (see :mod:`ut3_gym.sb3`).
    """

    name = "sb3"

    def __init__(
        self,
        path: str,
        algo: str = "ppo",
        vecnormalize: str | None = None,
        trusted: bool = False,
    ) -> None:
        from ut3_gym import sb3_load

        p = _model_path(path)
        self.path, self.algo = str(path), str(algo)
        if not isinstance(trusted, bool):  # bool("false") is True: only a real boolean counts
            raise SchemaError(f"trusted must be true or false, got {trusted!r}")
        self.vecnormalize, self.trusted = vecnormalize, trusted
        self._reset: int | None = None  # known once reset() has seen the env
        sb3_load.algorithm(algo)  # an unknown name fails before the file is read
        self._model = sb3_load.load_sb3(p, algo, trusted=self.trusted)
        self._normalize: sb3_load.ObsNormalizer | None = None
        if vecnormalize is not None:
            self._normalize = sb3_load.load_vecnormalize(
                _model_path(vecnormalize, what="VecNormalize statistics"),
                trusted=self.trusted,
                n_obs=int(np.prod(self._model.observation_space.shape)),
            )
        else:
            why = sb3_load.trained_under_vecnormalize(p)
            if why:
                raise ValueError(
                    f"SB3 model {p} was trained under VecNormalize ({why}); pass its statistics "
                    "file as vecnormalize=PATH (VecNormalize.save), or the model acts on "
                    "unnormalized observations"
                )
        space = self._model.action_space
        if not isinstance(space, gym.spaces.Discrete):
            raise ValueError(
                f"SB3 model {p} ({algo}) acts in {space}; ut3-gym's actions are Discrete — "
                "train an algorithm that supports discrete actions (a2c, dqn, ppo)"
            )
        self._categorical = hasattr(self._model.policy, "get_distribution")

    def reset(self, env: gym.Env, seed: int | None = None) -> None:
        super().reset(env, seed)
        n = env.action_space.n if isinstance(env.action_space, gym.spaces.Discrete) else None
        if n != self._model.action_space.n:
            raise ValueError(
                f"SB3 model {self.path} has {self._model.action_space.n} actions; the env has "
                f"{env.action_space}"
            )
        n_obs = self._model.observation_space.shape[0]
        env_obs = env.observation_space.shape
        if env_obs is None or env_obs[0] < n_obs:
            import json
            from pathlib import Path

            manifest = Path(self.path).with_suffix(".json")
            protocol = "another protocol"
            if manifest.is_file():
                try:
                    cfg = json.loads(manifest.read_text()).get("config", {})
                    protocol = f"the {cfg.get('protocol', '?')} protocol"
                except (OSError, ValueError, AttributeError):
                    pass
            raise ValueError(
                f"SB3 model {self.path} was trained on {protocol} ({n_obs} observation fields); "
                f"this env ({type(_u(env)).__name__}) observes {env_obs}: play it on the env it "
                "was trained on (its entry's protocols)"
            )
        self._reset = _reset_action(env)
        self._model.policy.set_training_mode(False)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        # A streaming observation extends the λ env's fields: a model trained on the λ env reads
        # the prefix it knows.
        n = self._model.observation_space.shape[0]
        obs = obs[:n] if obs.shape[0] > n else obs
        x = obs if self._normalize is None else self._normalize(obs)
        import torch

        policy = self._model.policy  # in eval mode since it was loaded (set once, in reset)
        with torch.no_grad():
            obs_t, _ = policy.obs_to_tensor(x)
            if not self._categorical or obs[_ADAPTED] > 0.5 or self._reset is None:
                # SB3's predict(x, deterministic=True), without its per-call train(False).
                return int(policy._predict(obs_t, deterministic=True).reshape(-1)[0])
            # Deterministic = the most probable *outcome*: under the source weights, skip and
            # reset are the same action, so their probabilities add up (SB3's argmax would
            # split them).
            probs = policy.get_distribution(obs_t).distribution.probs[0].numpy().astype(np.float64)
        probs[0] += probs[self._reset]
        probs[self._reset] = 0.0
        return int(np.argmax(probs))


def _model_path(path: str, what: str = "SB3 model") -> Any:
    """``path`` as given, or under the shipped ``policies/`` folder where it is relative and
    absent; ``FileNotFoundError`` naming it when neither exists."""
    from pathlib import Path

    from ut3_gym.tasks import POLICIES_DIR

    p = Path(path)
    if p.is_file():
        return p
    if p.is_absolute():
        looked = [str(p)]
    else:
        if (POLICIES_DIR / path).is_file():
            return POLICIES_DIR / path
        # An entry resolves a relative path beside itself first (entries._beside); reaching
        # here means it lies in neither place.
        looked = [f"{path} (relative to the entry's folder or the working directory)"]
        looked.append(str(POLICIES_DIR / path))
    raise FileNotFoundError(
        f"{what} {path!r} not found; looked for {' and '.join(looked)}; train one with "
        "`ut3-gym train-scheduler` or fix the entry's path"
    )


POLICIES: dict[str, type[BasePolicy]] = {
    cls.name: cls for cls in (Never, Always, Shallow, Random, Uniform, Quantile, Oracle, SB3)
}


def policy_class(name: str) -> Any:
    """The class of a policy name (see :data:`POLICIES`) or ``"module:Class"`` (the module is
    imported: it runs as your code). Raises ``ValueError`` naming the valid names."""
    if ":" in name:
        module, _, attr = name.partition(":")
        if not module or not attr:
            raise SchemaError(f"policy {name!r} must read 'module:Class'")
        cls = getattr(importlib.import_module(module), attr, None)
        # Only a policy class: a data file must not name any callable (`shutil:rmtree`,
        # `os:system`) and have the board call it with the file's parameters.
        if not (inspect.isclass(cls) and callable(getattr(cls, "act", None))):
            raise SchemaError(
                f"policy {name!r}: {module}.{attr} is not a policy class (a class with an "
                "act(obs, info) method)"
            )
        return cls
    if name in POLICIES:
        return POLICIES[name]
    raise SchemaError(f"unknown policy {name!r}; valid: {sorted(POLICIES)} or 'module:Class'")


def validate_params(cls: Any, params: Any, source: str = "") -> None:
    """Check a policy's settings against its constructor's signature and type hints, strictly
    (:func:`ut3_gym._internal.schema.check_call`: ``"false"`` is no boolean, ``2.9`` no
    integer)."""
    check_call(cls, params, source or f"policy {getattr(cls, '__name__', cls)}")


def make_policy(name: str, /, **params: Any) -> Any:
    """Build a policy by name (see :data:`POLICIES`) or ``"module:Class"`` (a plugin class: the
    module is imported and runs as your code), after :func:`validate_params`.

    >>> make_policy("quantile", q=0.9, k=8)
    Quantile(q=0.9, k=8, reset_below=None, revert_above=None, refresh=None)
    """
    return build_policy(name, params, f"policy {name!r}")


def build_policy(name: str, params: dict[str, Any], source: str) -> Any:
    """:func:`make_policy` with ``source`` naming the setting in errors (an entry's file and
    setting index)."""
    cls = policy_class(name)
    validate_params(cls, params, source)
    try:
        return cls(**params)
    except TypeError as err:
        raise SchemaError(f"{source}: bad parameters {params}: {err}") from err
