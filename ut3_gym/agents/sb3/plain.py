"""The plain (non-serialized) fields of an SB3 zip's ``data``: SB3 copies every field onto the
model as it is and allocates buffers from some, so each is bounded or refused before loading
(:func:`check_plain`)."""

from __future__ import annotations

import functools
import inspect
import math
import re
from pathlib import Path
from typing import Any

from ut3_gym.agents.sb3.refs import MalformedModelError, UnsafeModelError, WrongAlgorithmError

_SIZES = {"n_steps": (0, 10**6), "n_envs": (1, 256), "batch_size": (1, 10**6),
          "buffer_size": (0, 10**7), "n_epochs": (0, 1000), "learning_starts": (0, 10**8),
          "gradient_steps": (0, 10**4)}  # fmt: skip
"""Plain integers of an SB3 zip's data that size what loading allocates (rollout and replay
buffers), with their bounds (a replay buffer divides by ``n_envs``)."""
_BOOLEANS = ("use_sde", "normalize_advantage", "optimize_memory_usage", "use_sde_at_warmup")
"""Plain booleans of an SB3 zip's data that SB3 branches on as they are."""
_NUMBERS = {"gamma": (0.0, 1.0), "gae_lambda": (0.0, 1.0), "learning_rate": (0.0, 1e3),
            "ent_coef": (0.0, 1e3), "vf_coef": (0.0, 1e3), "max_grad_norm": (0.0, 1e9),
            "tau": (0.0, 1.0), "exploration_fraction": (0.0, 1.0),
            "exploration_initial_eps": (0.0, 1.0), "exploration_final_eps": (0.0, 1.0),
            "exploration_rate": (0.0, 1.0), "target_kl": (0.0, 1e9),
            "_current_progress_remaining": (-1e9, 1e9), "start_time": (0.0, 1e20)}  # fmt: skip
"""Plain numbers of an SB3 zip's data (a JSON number or null; ``learning_rate`` may be a
serialized schedule, SAC's ``ent_coef`` ``"auto"``), with their ranges: SB3 computes with them
as they are."""
_COUNT = (0, 2**63 - 1)
_INTEGERS = {"verbose": (0, 2), "num_timesteps": _COUNT, "_total_timesteps": _COUNT,
             "_num_timesteps_at_start": _COUNT, "seed": (0, 2**32 - 1), "_episode_num": _COUNT,
             "sde_sample_freq": (-1, 2**63 - 1), "_stats_window_size": (1, 10**6),
             "_n_updates": _COUNT, "target_update_interval": (1, 2**63 - 1),
             "_n_calls": _COUNT}  # fmt: skip
"""Plain integers of an SB3 zip's data (a JSON integer or null), with their ranges (SB3's
verbosity levels 0 … 2; counts ≥ 0; numpy's seeds)."""
SCHEDULES = frozenset(
    {"lr_schedule", "clip_range", "clip_range_vf", "exploration_schedule", "learning_rate"}
)
"""Entries that are schedules: a serialized schedule or a plain JSON number (``learning_rate``,
``clip_range``) in a zip; a constant where the zip is loaded safely."""
_ROLLOUT_MAX = 10**7
"""[transitions] n_steps × n_envs: the rollout buffer PPO and A2C allocate on load."""
_NEVER_SAVED = ("policy", "device", "env", "replay_buffer", "rollout_buffer",
                "_vec_normalize_env", "_logger", "_custom_logger")  # fmt: skip
"""Fields SB3's ``save`` leaves out (``_excluded_save_params``); ``load`` would act on some
(an ``env`` string goes to ``gym.make``, which imports the module ``"module:Id"`` names)."""
_OBS_VALUES_MAX = 5 * 10**7
"""Values (transitions × (2 observations + an action), every dimension counted) a rollout or
replay buffer may hold when a model loads (200 MB of float32)."""


_INTS = r"\s*(?:\d{1,9}\s*,\s*)*(?:\d{1,9}\s*)?"
_SHAPE = re.compile(rf"\({_INTS}\)|\[{_INTS}\]")
"""A space's readable ``_shape`` as a string: a tuple or list of non-negative integers as
Python prints it."""


def space_shape(value: Any) -> tuple[int, ...] | None:
    """The shape a space's readable ``_shape`` states (SB3 writes a JSON list, ``[8]``; a tuple's
    text, ``"(8,)"``, is read too); ``None`` for anything else (``"(-8,)"``, ``[-8]``, ``[8.5]``,
    ``[true]``)."""
    if isinstance(value, list):
        ok = all(type(v) is int and 0 <= v < 10**9 for v in value)
        return tuple(value) if ok else None
    if not (isinstance(value, str) and _SHAPE.fullmatch(value.strip())):
        return None
    return tuple(int(v) for v in re.findall(r"\d+", value))


def _space_values(data: dict[str, Any], key: str) -> int:
    """Values one element of space ``key`` holds, from its readable ``_shape`` (every
    dimension; 1 for a Discrete space or none)."""
    space = data.get(key)
    text = space.get("_shape", []) if isinstance(space, dict) else []
    shape = space_shape([] if text is None else text)
    if shape is None:
        raise MalformedModelError(
            f"{key}: _shape = {str(text)[:40]!r}; valid: a list of sides like [8]"
        )
    return math.prod(shape)


def check_plain(path: Path, data: dict[str, Any], cls: type) -> None:
    """Bound the plain (non-serialized) fields of a zip's data that SB3 uses as they are, and
    refuse the fields SB3 never saves (:data:`_NEVER_SAVED`) and any that would shadow an
    attribute of ``cls`` (SB3 copies every field onto the model, then calls its methods)."""
    if shadow := sorted(key for key in data if hasattr(cls, key)):
        raise UnsafeModelError(
            f"model {path}: its data sets {shadow}, attributes of {cls.__name__} (methods "
            "loading calls); a saved model holds none: refused"
        )
    if found := [key for key in _NEVER_SAVED if key in data]:
        shown = ", ".join(f"{k} = {repr(data[k])[:40]}" for k in found)
        raise UnsafeModelError(
            f"model {path}: its data holds {shown}, which SB3 never saves; loading would act "
            "on it (an env name is made, importing the module it names; a device is moved "
            "to): refused"
        )
    for key in _BOOLEANS:  # "false" would be taken as true
        if key in data and type(data[key]) is not bool:
            raise UnsafeModelError(
                f"model {path}: {key} = {repr(data[key])[:40]}; valid: a JSON boolean"
            )
    for key, (lo, hi) in _NUMBERS.items():
        v = data.get(key)
        if v is None or (key == "learning_rate" and isinstance(v, dict)):
            continue
        if key == "ent_coef" and isinstance(v, str) and re.fullmatch(r"auto(_[0-9.e-]+)?", v):
            continue  # SAC's learned coefficient (refused later: its actions are no Discrete)
        if not (type(v) in (int, float) and math.isfinite(v) and lo <= v <= hi):
            raise MalformedModelError(
                f"model {path}: {key} = {repr(v)[:40]}; valid: a JSON number in {lo:g} … {hi:g}"
            )
    for key in SCHEDULES - set(_NUMBERS):  # a schedule in a zip is serialized or a number
        v = data.get(key)
        if not (v is None or isinstance(v, dict) or (type(v) in (int, float) and math.isfinite(v))):
            raise MalformedModelError(
                f"model {path}: {key} = {repr(v)[:40]}; valid: a serialized schedule or a JSON "
                "number"
            )
    for key, (lo, hi) in _INTEGERS.items():
        v = data.get(key)
        if v is not None and not (type(v) is int and lo <= v <= hi):
            raise MalformedModelError(
                f"model {path}: {key} = {repr(v)[:40]}; valid: a JSON integer in {lo} … {hi} "
                "(or null)"
            )
    for key, (lo, hi) in _SIZES.items():
        v = data.get(key)
        if v is not None and not (type(v) is int and lo <= v <= hi):
            raise UnsafeModelError(f"model {path}: {key} = {v!r}; valid: an integer in {lo} … {hi}")
    rollout = int(data.get("n_steps") or 0) * int(data.get("n_envs") or 1)
    if rollout > _ROLLOUT_MAX:
        raise UnsafeModelError(
            f"model {path}: n_steps × n_envs = {rollout} transitions; at most {_ROLLOUT_MAX}"
        )
    # A transition holds an observation, the next one (a replay buffer) and an action.
    per = 2 * _space_values(data, "observation_space") + _space_values(data, "action_space")
    for what, n in (("n_steps × n_envs", rollout), ("buffer_size", data.get("buffer_size") or 0)):
        if int(n) * per > _OBS_VALUES_MAX:
            raise UnsafeModelError(
                f"model {path}: {what} = {n} transitions of {per} observation and action "
                f"values; at most {_OBS_VALUES_MAX} values in all"
            )


_EVERY_ALGORITHM = frozenset({"action_noise"})
"""Fields SB3 saves for every algorithm whatever its signature (``None`` where unused)."""


@functools.cache
def _settings(cls: type) -> frozenset[str]:
    """The constructor parameters of ``cls`` and its SB3 base classes (what its zips save)."""
    from stable_baselines3.common.base_class import BaseAlgorithm

    return frozenset(
        name
        for c in cls.__mro__
        if isinstance(c, type) and issubclass(c, BaseAlgorithm)
        for name in inspect.signature(c.__init__).parameters
    )


def check_algorithm(path: Path, data: dict[str, Any], cls: type, algos: dict[str, type]) -> None:
    """Refuse a zip whose data holds settings of another algorithm that ``cls`` has not (a PPO
    zip played as ``a2c`` holds ``n_epochs`` and ``clip_range``: it would be ranked as A2C).
    A zip lacking settings of its own is not detected (an A2C zip saves none PPO lacks)."""
    own = _settings(cls) | _EVERY_ALGORITHM
    owners = {
        name: found
        for name, other in sorted(algos.items())
        if other is not cls and (found := sorted(k for k in data if k in _settings(other) - own))
    }
    if owners:
        best = max(owners, key=lambda n: len(owners[n]))
        raise WrongAlgorithmError(
            f"model {path}: its data sets {owners[best][:5]}, settings of {best} that "
            f"{cls.__name__} has not: it was saved by another algorithm; set algo to "
            f"{' or '.join(repr(n) for n in owners if owners[n] == owners[best])}"
        )
