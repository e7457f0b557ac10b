"""Register one Gymnasium id per task spec and protocol (:data:`~ut3_gym.envs.protocols.PROTOCOLS`):
``UT3Stream-<Task>-v0`` (λ), ``UT3StreamMeasured-<Task>-v0`` (measured cost),
``UT3StreamRT-<Task>-v0`` (streaming) and ``UT3StreamMO-<Task>-v0`` (multi-objective).

Called on ``import ut3_gym``; safe to call again (ids already registered are left alone), so
``gym.make("ut3_gym:UT3Stream-Night-v0")`` works without a prior import.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym

from ut3_gym._internal.arguments import checked
from ut3_gym.envs.protocols import PROTOCOLS
from ut3_gym.tasks import TaskSpec, add_task, folder_task, parse_task, tasks

FOLDER_ID = "UT3Stream-Folder-v0"
"""``gym.make(FOLDER_ID, path=…, format="shift"|"kitti"|"folder")``: recorded data, no TOML."""


@checked
def env_id(task: str, measured: bool = False) -> str:
    """``UT3Stream-<task>-v0``, or ``UT3StreamMeasured-<task>-v0`` for wall-clock cost."""
    return PROTOCOLS["measured" if measured else "lambda"].env_id(task)


@checked
def rt_env_id(task: str) -> str:
    """``UT3StreamRT-<task>-v0``: the streaming protocol (:mod:`ut3_gym.envs.streaming`)."""
    return PROTOCOLS["streaming"].env_id(task)


@checked
def mo_env_id(task: str) -> str:
    """``UT3StreamMO-<task>-v0``: the multi-objective variant (reward ``[−abs_rel, −cost_ms]``,
    see :mod:`ut3_gym.envs.multi_objective`)."""
    return PROTOCOLS["mo"].env_id(task)


@checked
def task_ids(spec: TaskSpec) -> list[str]:
    """Every id of one task, one per protocol (:data:`~ut3_gym.envs.protocols.PROTOCOLS`)."""
    return [p.env_id(spec.name) for p in PROTOCOLS.values()]


@checked
def register_task(spec: TaskSpec) -> list[str]:
    """Register the ids of one task, one per protocol; returns those newly registered. A spec
    this process does not know yet is added first (:func:`~ut3_gym.tasks.add_task`: ids that
    ``gym.make`` could not build had been registered)."""
    if tasks().get(spec.name) != spec:
        add_task(spec)
    new = []
    for protocol in PROTOCOLS.values():
        eid = protocol.env_id(spec.name)
        if eid in gym.registry:
            continue
        gym.register(
            id=eid,
            entry_point=protocol.entry_point,
            kwargs={
                "task": spec.name,
                # A recorded task's sequences are test streams unless its file splits them.
                **({"split": "test"} if spec.kind == "folder" else {}),
                **protocol.kwargs,
            },
            nondeterministic=protocol.nondeterministic,
            disable_env_checker=not protocol.env_checker,
        )
        new.append(eid)
    return new


def register_envs() -> list[str]:
    """Register every known task (shipped and ``$UT3_GYM_ENVS``) and ``UT3Stream-Folder-v0``;
    returns the ids registered by this call."""
    new = [eid for spec in tasks().values() for eid in register_task(spec)]
    if FOLDER_ID not in gym.registry:
        gym.register(id=FOLDER_ID, entry_point="ut3_gym.envs.registration:make_folder_env")
        new.append(FOLDER_ID)
    return new


@checked
def register_task_file(path: str | Path) -> list[str]:
    """Parse a task TOML file (synthetic or ``kind = "folder"``), make the task known to this
    process and register its ids; returns them, one per protocol (``UT3Stream-<name>-v0``, its
    measured twin, the streaming ``UT3StreamRT-<name>-v0`` and the multi-objective
    ``UT3StreamMO-<name>-v0``).

    Worker processes (tabulation, the leaderboard) do not see tasks added this way: put the file
    in a folder named by ``$UT3_GYM_ENVS`` for those.
    """
    from ut3_gym._internal.paths import user_path

    path = user_path(path, "task file")
    spec = parse_task(path)
    try:
        add_task(spec)
    except ValueError as err:  # a task of that name already known: say which file it was
        raise ValueError(f"{path}: {err}") from err
    register_task(spec)
    return task_ids(spec)


def make_folder_env(
    path: str | Path | None = None,
    format: str | None = None,
    name: str = "Folder",
    depth_scale: float | None = None,
    length: int | None = None,
    split: str = "test",
    **kwargs: Any,
) -> Any:
    """The env of ``UT3Stream-Folder-v0``: every sequence under ``path`` is a test stream
    (stream seed i = the i-th sequence in sorted order); ``name`` may not be a registered
    task's (its tables would be looked up as that task's); other arguments as for
    :class:`~ut3_gym.envs.lam.UT3StreamEnv`."""
    import inspect
    import os

    from ut3_gym.envs.lam import UT3StreamEnv
    from ut3_gym.world.recorded import FORMATS

    own = ["path", "format", "name", "depth_scale", "length", "split"]
    env = {
        name
        for name, p in inspect.signature(UT3StreamEnv.__init__).parameters.items()
        if p.kind is not p.VAR_KEYWORD and name not in ("self", "task")
    }
    unknown = sorted(set(kwargs) - env)
    if unknown or path is None or format is None:
        what = f"unknown keyword {unknown}" if unknown else "needs path= and format="
        raise ValueError(
            f"{FOLDER_ID}: {what} (its task is the recording at path); valid: "
            f"{own + sorted(env - set(own))}"
            f"; formats: {sorted(FORMATS)}"
        )
    if not isinstance(path, str | os.PathLike):
        raise ValueError(f"{FOLDER_ID}: path must be a folder's path, got {path!r}")
    if name != "Folder" and name in tasks():  # its tables would be looked up as that task's
        raise ValueError(
            f"name={name!r} is a registered task; give the recording a name of its own (or "
            f"gym.make('UT3Stream-{name}-v0') for that task)"
        )
    spec = folder_task(path, format, name=name, depth_scale=depth_scale, length=length)
    return UT3StreamEnv(task=spec, split=split, length=length, **kwargs)  # type: ignore[arg-type]  # the env checks it


@checked
def env_ids(measured: bool = False, protocol: str | None = None) -> list[str]:
    """The ids of every known task under one protocol: ``protocol`` by name, else the λ
    protocol (its measured twin with ``measured=True``; both at once is a ``ValueError``)."""
    if protocol is not None and measured:
        raise ValueError(f"env_ids: measured=True and protocol={protocol!r}; give one of them")
    p = PROTOCOLS.lookup(("measured" if measured else "lambda") if protocol is None else protocol)
    return [p.env_id(name) for name in tasks()]
