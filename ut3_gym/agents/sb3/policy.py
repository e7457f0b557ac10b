"""A Stable-Baselines3 model as a scheduler (policy ``sb3``), loaded without running code from
its file (:mod:`ut3_gym.agents.sb3.load`).

How the ``sb3`` policy acts differs from ``model.predict(obs, deterministic=True)`` (what
``ut3_gym.rollout(env, model)`` plays when given the SB3 model itself): under the source
weights (observation ``adapted`` = 0) skip and reset are one outcome — both keep the source
weights and predict the frame alike — so for a model with a categorical policy (PPO, A2C) the
board adds their probabilities and takes the argmax over outcomes. ``predict`` takes the argmax
over actions and can pick a TTT action whose probability is below skip + reset combined. Once
adapted, and for value-based models (DQN), both are SB3's own deterministic action.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from ut3_gym._internal.schema import SchemaError
from ut3_gym.agents.base import (
    _ADAPTED,
    BasePolicy,
    _reset_action,
    _u,
)
from ut3_gym.agents.sb3.observe import observer
from ut3_gym.envs.common import OBS_NAMES
from ut3_gym.envs.protocols import observation_fields


class SB3(BasePolicy):
    """A trained Stable-Baselines3 model (any SB3 algorithm by name), acting deterministically.

    The zip is loaded without unpickling (:func:`ut3_gym.agents.sb3.load.load_sb3`) and checked
    against its manifest's sha256 where one lies next to it; ``trusted=True`` allows a zip that
    needs unpickling (code from the file runs). A model trained under ``VecNormalize`` needs its
    statistics file (``vecnormalize``, resolved like ``path``); without it the model is refused,
    since it would act on unnormalized observations. Under the source weights, skip and reset
    are one outcome: a model with a categorical policy (PPO, A2C …) plays the most probable
    outcome, their probabilities merged (see :mod:`ut3_gym.agents.sb3.train`). ``observe``:
    the observation transform it was trained with (:mod:`ut3_gym.agents.sb3.observe`).
    """

    name = "sb3"

    def __init__(
        self,
        path: str,
        algo: str = "ppo",
        vecnormalize: str | None = None,
        trusted: bool = False,
        observe: Literal["raw", "stream"] = "raw",
    ) -> None:
        from ut3_gym.agents.sb3 import load as sb3_load
        from ut3_gym.agents.sb3 import stats as sb3_stats

        p = _model_path(path)
        if p.suffix.lower() == ".json":  # the manifest beside a model, not the model
            raise ValueError(
                f"SB3 model {path!r} is a JSON file (a model's manifest?); give the model's .zip "
                f"(e.g. path = {str(Path(path).with_suffix('.zip'))!r})"
            )
        self.path, self.algo = str(path), str(algo)
        if not isinstance(trusted, bool):  # bool("false") is True: only a real boolean counts
            raise SchemaError(f"trusted must be true or false, got {trusted!r}")
        self.vecnormalize, self.trusted = vecnormalize, trusted
        self.observe = observe
        self._observe = observer(observe)  # what it was trained to see (agents.sb3.observe)
        sb3_load.algorithm(algo)  # an unknown name fails before the file is read
        config = self._config = _trained_config(p) or {}  # its manifest's (a model of yours: {})
        trained = str(config.get("observe", "raw")) if config else None
        if trained is not None and trained != observe:
            raise ValueError(
                f"SB3 model {p} was trained observing {trained!r} (its manifest's config); "
                f"its entry says observe={observe!r}: set observe = {trained!r}"
            )
        if str(config.get("algo", algo)).lower() != str(algo).lower():
            raise ValueError(
                f"SB3 model {p} was trained with {config['algo']!r} (its manifest's config), "
                f"not algo={algo!r}: set algo = {config['algo']!r}"
            )
        self._reset: int | None = None  # known once reset() has seen the env
        self._model = _loaded(str(Path(p).resolve()), algo, self.trusted, _stamp(p))
        self._normalize: sb3_stats.ObsNormalizer | None = None
        if vecnormalize is not None:
            self._normalize = sb3_stats.load_vecnormalize(
                _model_path(vecnormalize, what="VecNormalize statistics"),
                trusted=self.trusted,
                n_obs=int(np.prod(self._model.observation_space.shape)),
            )
        else:
            why = sb3_load.trained_under_vecnormalize(p, algo)
            if why:
                raise ValueError(
                    f"SB3 model {p} was trained under VecNormalize ({why}); pass its statistics "
                    "file as vecnormalize=PATH (VecNormalize.save), or the model acts on "
                    "unnormalized observations"
                )
        obs_space = self._model.observation_space
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError(
                f"SB3 model {p} observes a {type(obs_space).__name__} of shape "
                f"{getattr(obs_space, 'shape', None)}; ut3-gym's observations are 1-D Boxes "
                f"of {sorted({len(n) for n in observation_fields().values()})} fields"
            )
        space = self._model.action_space
        if not isinstance(space, gym.spaces.Discrete):
            raise ValueError(
                f"SB3 model {p} ({algo}) acts in {space}; ut3-gym's actions are Discrete — "
                "train an algorithm that supports discrete actions (a2c, dqn, ppo)"
            )
        self._categorical = hasattr(self._model.policy, "get_distribution")
        self._logits = numpy_logits(self._model.policy)  # None: act through torch

    def reset(self, env: gym.Env, seed: int | None = None) -> None:
        super().reset(env, seed)
        self.check_actions(env.action_space, "the env")
        names = getattr(_u(env), "obs_names", None)
        shape = env.observation_space.shape
        if names is None or shape is None or len(names) != shape[0]:  # not one of ut3-gym's
            names = tuple(f"field{i}" for i in range(shape[0] if shape else 0))
        self.check_observation(tuple(names), f"this env ({type(_u(env)).__name__})")
        self._reset = _reset_action(env)
        self._observe.reset()
        self._model.policy.set_training_mode(False)

    def check_actions(self, space: Any, what: str) -> None:
        """Refuse an action space ``space`` (a ``Discrete`` or its size) other than the model's;
        ``what`` names the env (or task) in the error."""
        n = space.n if isinstance(space, gym.spaces.Discrete) else space
        if n != self._model.action_space.n:
            raise ValueError(
                f"SB3 model {self.path} has {self._model.action_space.n} actions; {what} has "
                f"{space if isinstance(space, gym.spaces.Space) else f'Discrete({space})'}"
            )

    def check_observation(self, names: tuple[str, ...], what: str) -> None:
        """Refuse an env whose observation fields ``names`` the model cannot read: it reads all
        of them (the very fields of the protocol its manifest names, where it has one), or the
        λ fields (:data:`~ut3_gym.envs.common.OBS_NAMES`) a longer observation starts with.
        ``what`` names the env (or protocol) in the error."""
        n_obs = self._model.observation_space.shape[0]
        config = self._config
        trained = observation_fields().get(str(config.get("protocol")))  # its manifest's
        lam = n_obs == len(OBS_NAMES) and names[:n_obs] == OBS_NAMES
        if lam or (names == trained if trained is not None else n_obs == len(names)):
            return  # the same fields (by name where its manifest says which), or the λ prefix
        protocol = f"the {config['protocol']} protocol" if "protocol" in config else "another env"
        raise ValueError(
            f"SB3 model {self.path} was trained on {protocol} ({n_obs} observation fields); "
            f"{what} observes {len(names)} others (a model reads all of an env's fields, or the "
            f"{len(OBS_NAMES)} λ fields a longer observation starts with): play it on the env "
            "it was trained on (its entry's protocols)"
        )

    def _not_finite(self, obs: np.ndarray) -> ValueError:
        """The error of a network whose output is NaN or infinite on ``obs`` (its weights are
        finite, their products are not): such a network would play action 0 everywhere and be
        ranked as the source model."""
        return ValueError(
            f"SB3 model {self.path}: its network's output is NaN or infinite on the observation "
            f"{np.asarray(obs).tolist()!r:.80} (finite weights whose products overflow); a "
            "trained network's is finite"
        )

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        # A streaming observation extends the λ env's fields: a model trained on the λ env reads
        # the prefix it knows.
        n = self._model.observation_space.shape[0]
        if not (isinstance(obs, np.ndarray) and obs.ndim == 1 and obs.shape[0] >= n
                and np.isfinite(obs).all()):  # fmt: skip  # argmax of NaN logits is action 0
            raise ValueError(
                f"sb3 policy: the observation must be a finite 1-D array of ≥ {n} values, got "
                f"{np.asarray(obs).tolist()!r:.80}"
            )
        obs = self._observe(obs[:n] if obs.shape[0] > n else obs)
        x = obs if self._normalize is None else self._normalize(obs)
        if self._logits is not None:  # the same network in numpy: microseconds, not a ms
            logits = self._logits(np.asarray(x, np.float32))
            if not np.isfinite(logits).all():  # finite weights whose products overflow
                raise self._not_finite(obs)
            if obs[_ADAPTED] > 0.5 or self._reset is None:
                return int(np.argmax(logits))
            e = np.exp(logits.astype(np.float64) - float(logits.max()))
            probs = e / e.sum()
            probs[0] += probs[self._reset]
            probs[self._reset] = 0.0
            return int(np.argmax(probs))
        import torch

        policy = self._model.policy  # in eval mode since it was loaded (set once, in reset)
        with torch.no_grad():
            obs_t, _ = policy.obs_to_tensor(x)
            if not self._categorical or obs[_ADAPTED] > 0.5 or self._reset is None:
                # SB3's predict(x, deterministic=True), without its per-call train(False).
                action = policy._predict(obs_t, deterministic=True)
                if action.is_floating_point() and not bool(torch.isfinite(action).all()):
                    raise self._not_finite(obs)
                return int(action.reshape(-1)[0])
            # The most probable outcome (see the module docstring).
            try:
                dist = policy.get_distribution(obs_t).distribution
            except ValueError:  # torch's Categorical refuses NaN logits
                raise self._not_finite(obs) from None
            probs = dist.probs[0].numpy().astype(np.float64)
        if not np.isfinite(probs).all():
            raise self._not_finite(obs)
        probs[0] += probs[self._reset]
        probs[self._reset] = 0.0
        return int(np.argmax(probs))


def _trained_config(path: Any) -> dict[str, Any] | None:
    """The ``config`` a trained scheduler's manifest records, or ``None`` without a readable
    manifest (a model of your own)."""
    from ut3_gym._internal.files import read_json
    from ut3_gym.agents.sb3.observe import OBSERVATIONS

    manifest = Path(path).with_suffix(".json")
    try:
        data = read_json(manifest) if manifest.is_file() else None
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or "config" not in data:
        return None
    config = data["config"]  # a list had read as "no config": a stream model played raw
    if not isinstance(config, dict) or config.get("observe", "raw") not in OBSERVATIONS:
        got = f"observe {config.get('observe')!r}" if isinstance(config, dict) else config
        raise ValueError(
            f"SB3 model {path}: its manifest's config has {str(got)[:80]}; valid: an object "
            f"whose observe is one of {sorted(OBSERVATIONS)} (rebuild it with `ut3-gym "
            "train-scheduler`)"
        )
    return config


def _stamp(path: Any) -> tuple[int, ...]:
    """(size, mtime [ns]) of a model file and of its manifest: a changed file is loaded (and
    checked) again."""
    out: tuple[int, ...] = ()
    for f in (Path(path), Path(path).with_suffix(".json")):
        st = f.stat() if f.exists() else None
        out += (st.st_size, st.st_mtime_ns) if st is not None else (-1, -1)
    return out


@functools.lru_cache(maxsize=16)
def _loaded(path: str, algo: str, trusted: bool, stamp: tuple[int, ...]) -> Any:
    """The checked, loaded model of ``path`` (:func:`~ut3_gym.agents.sb3.load.load_sb3`),
    once per process and file version: a board builds the same entry once per protocol, and
    acting never changes a model."""
    from ut3_gym.agents.sb3 import load as sb3_load

    return sb3_load.load_sb3(path, algo, trusted=trusted)


def numpy_logits(policy: Any) -> Any:
    """The action logits of an SB3 ``ActorCriticPolicy`` with a categorical head, a flatten
    extractor and an MLP of Linear/Tanh/ReLU layers, as a float32 numpy function of one
    observation [n] → [n_actions]; ``None`` for any other policy (it acts through torch)."""
    from stable_baselines3.common.distributions import CategoricalDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor
    from torch import nn

    if not (
        type(policy) is ActorCriticPolicy
        and isinstance(policy.action_dist, CategoricalDistribution)
        and type(policy.pi_features_extractor) is FlattenExtractor
    ):
        return None
    layers: list[tuple[str, Any, Any]] = []
    for m in [*policy.mlp_extractor.policy_net, policy.action_net]:
        if type(m) is nn.Linear:
            w = m.weight.detach().numpy().astype(np.float32).T.copy()
            b = m.bias.detach().numpy().astype(np.float32).copy()
            layers.append(("linear", w, b))
        elif type(m) in (nn.Tanh, nn.ReLU):
            layers.append((type(m).__name__, None, None))
        else:
            return None

    def logits(x: np.ndarray) -> np.ndarray:
        h = x.reshape(-1)
        with np.errstate(over="ignore", invalid="ignore"):  # act refuses a non-finite output
            return _forward(h)

    def _forward(h: np.ndarray) -> np.ndarray:
        for kind, w, b in layers:
            h = (
                h @ w + b
                if kind == "linear"
                else np.tanh(h)
                if kind == "Tanh"
                else np.maximum(h, 0)
            )
        return h

    return logits


def _model_path(path: str, what: str = "SB3 model") -> Any:
    """``path`` as given, or under the shipped ``policies/`` folder where it is relative and
    absent; ``FileNotFoundError`` naming it when neither exists."""
    from ut3_gym._internal.paths import user_path
    from ut3_gym.tasks import POLICIES_DIR

    p = user_path(path, what)
    if p.is_file():
        return p
    if p.exists():
        raise ValueError(f"{what} {path!r} is not a regular file")
    if p.is_absolute():
        looked = [str(p)]
    else:
        if (POLICIES_DIR / path).is_file():
            return POLICIES_DIR / path
        # From Python only: an entry's relative path is made absolute beside it (entries._beside).
        looked = [f"{path} (relative to the working directory)"]
        looked.append(str(POLICIES_DIR / path))
    raise FileNotFoundError(
        f"{what} {path!r} not found; looked for {' and '.join(looked)}; train one with "
        "`ut3-gym train-scheduler` or fix the entry's path"
    )
