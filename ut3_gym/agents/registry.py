"""The policy registry: every scheduler by name (:data:`POLICIES`), or a plugin's
``"module:Class"``, built with strictly checked settings (:func:`make_policy`)."""

from __future__ import annotations

import importlib
import inspect
from typing import Any

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.registry import Registry
from ut3_gym._internal.schema import SchemaError, check_call
from ut3_gym.agents.base import (
    BasePolicy,
)
from ut3_gym.agents.baselines import (
    Always,
    Never,
    Oracle,
    Quantile,
    Random,
    Shallow,
    Uniform,
)
from ut3_gym.agents.sb3.policy import SB3
from ut3_gym.tasks.spec import INITS

POLICIES: Registry[type[BasePolicy]] = Registry("policy")
"""Every built-in scheduler class by its ``name`` (the project's one registry type)."""


def register_policy(cls: type[BasePolicy]) -> type[BasePolicy]:
    """Add a policy class to :data:`POLICIES` under its ``name`` (usable as a decorator). A
    policy registered in-process is invisible to spawned workers: name it as
    ``"module:Class"`` in an entry for those. A policy is a class with a callable ``act``
    (a class without it had been registered and built)."""
    if not (isinstance(cls, type) and callable(getattr(cls, "act", None))):
        raise ValueError(f"register_policy: {cls!r} is no policy class (a class with act)")
    return POLICIES.register(cls)


for _cls in (Never, Always, Shallow, Random, Uniform, Quantile, Oracle, SB3):
    register_policy(_cls)


def policy_class(name: str) -> Any:
    """The class of a policy name (see :data:`POLICIES`) or ``"module:Class"`` (the module is
    imported: it runs as your code). Raises ``ValueError`` naming the valid names."""
    if ":" in name:
        module, _, attr = name.partition(":")
        if not module or not attr or module.startswith("."):
            raise SchemaError(f"policy {name!r} must read 'module:Class' (an absolute module)")
        if "__main__" in module.split("."):
            raise SchemaError(f"policy {name!r}: a __main__ module is a program, not a policy")
        try:
            cls = getattr(importlib.import_module(module), attr, None)
        except ModuleNotFoundError:
            raise
        except (Exception, SystemExit) as err:  # the module is the user's code: say what broke
            raise SchemaError(
                f"policy {name!r}: importing {module} failed ({type(err).__name__}: {err})"
            ) from err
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


@checked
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
        policy = cls(**params)
    except TypeError as err:
        raise SchemaError(f"{source}: bad parameters {params}: {err}") from err
    except (ValueError, OSError) as err:  # a constructor's own check, a missing model file:
        if str(err).startswith(source):  # name the setting it came from
            raise
        raise type(err)(f"{source}: {err}") from err
    except Exception as err:  # a plugin's KeyError, RuntimeError, MemoryError …: one line
        raise ValueError(f"{source}: the policy raised {type(err).__name__}: {err}") from err
    check_env_kwargs(policy, source)
    return policy


POLICY_ENV_KWARGS = {"ttt_init": INITS}
"""The env settings a policy may ask for (``env_kwargs``), with their valid values: the board
fixes every other one (a plugin's ``length = 2`` had scored 33 above the oracle, ``lam = 0``
had priced its compute at nothing)."""


def check_env_kwargs(policy: Any, source: str) -> None:
    """Refuse a policy whose ``env_kwargs`` name a setting other than :data:`POLICY_ENV_KWARGS`
    or a value they do not allow, or that are no plain ``dict`` attribute (a property or a
    dict subclass had shown the check one thing and the board another): a
    :class:`SchemaError` naming ``source``."""
    env = inspect.getattr_static(policy, "env_kwargs", None) or {}  # no property, read once
    ok = type(env) is dict and all(
        k in POLICY_ENV_KWARGS and isinstance(v, str) and v in POLICY_ENV_KWARGS[k]
        for k, v in env.items()
    )
    if not ok:
        valid = {k: list(v) for k, v in POLICY_ENV_KWARGS.items()}
        raise SchemaError(f"{source}: env_kwargs = {env!r}; valid: a dict of {valid}")
