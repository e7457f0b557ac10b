"""Register one Gymnasium id per task spec: ``UT3Stream-<Task>-v0`` (and a measured-cost twin,
``UT3StreamMeasured-<Task>-v0``, and a multi-objective variant, ``UT3StreamMO-<Task>-v0``).

Called on ``import ut3_gym``; safe to call again (ids already registered are left alone), so
``gym.make("ut3_gym:UT3Stream-Night-v0")`` works without a prior import.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym

from ut3_gym.tasks import TaskSpec, add_task, folder_task, parse_task, tasks

ENTRY_POINT = "ut3_gym.env:UT3StreamEnv"
RT_ENTRY_POINT = "ut3_gym.streaming.env:UT3StreamRTEnv"
MO_ENTRY_POINT = "ut3_gym.mo:UT3StreamMOEnv"
FOLDER_ID = "UT3Stream-Folder-v0"
"""``gym.make(FOLDER_ID, path=…, format="shift"|"kitti"|"folder")``: recorded data, no TOML."""


def env_id(task: str, measured: bool = False) -> str:
    """``UT3Stream-<task>-v0``, or ``UT3StreamMeasured-<task>-v0`` for wall-clock cost."""
    return f"UT3Stream{'Measured' if measured else ''}-{task}-v0"


def rt_env_id(task: str) -> str:
    """``UT3StreamRT-<task>-v0``: the streaming protocol (:mod:`ut3_gym.streaming`)."""
    return f"UT3StreamRT-{task}-v0"


def mo_env_id(task: str) -> str:
    """``UT3StreamMO-<task>-v0``: the multi-objective variant (reward ``[−abs_rel, −cost_ms]``,
    see :mod:`ut3_gym.mo`)."""
    return f"UT3StreamMO-{task}-v0"


def register_task(spec: TaskSpec) -> list[str]:
    """Register the ids of one task; returns those newly registered."""
    new = []
    for measured in (False, True):
        eid = env_id(spec.name, measured)
        if eid in gym.registry:
            continue
        gym.register(
            id=eid,
            entry_point=ENTRY_POINT,
            kwargs={
                "task": spec.name,
                # A recorded task's sequences are test streams unless its file splits them.
                **({"split": "test"} if spec.kind == "folder" else {}),
                **({"cost": "measured"} if measured else {}),
            },
            nondeterministic=measured,
            disable_env_checker=False,
        )
        new.append(eid)
    rid = rt_env_id(spec.name)
    if rid not in gym.registry:
        gym.register(
            id=rid,
            entry_point=RT_ENTRY_POINT,
            kwargs={"task": spec.name, **({"split": "test"} if spec.kind == "folder" else {})},
        )
        new.append(rid)
    eid = mo_env_id(spec.name)
    if eid not in gym.registry:
        split = {"split": "test"} if spec.kind == "folder" else {}
        # Gymnasium's checker expects a scalar reward; MO-Gymnasium's make() disables it too.
        gym.register(
            id=eid,
            entry_point=MO_ENTRY_POINT,
            kwargs={"task": spec.name, **split},
            disable_env_checker=True,
        )
        new.append(eid)
    return new


def register_envs() -> list[str]:
    """Register every known task (shipped and ``$UT3_GYM_ENVS``) and ``UT3Stream-Folder-v0``;
    returns the ids registered by this call."""
    new = [eid for spec in tasks().values() for eid in register_task(spec)]
    if FOLDER_ID not in gym.registry:
        gym.register(id=FOLDER_ID, entry_point="ut3_gym.registration:make_folder_env")
        new.append(FOLDER_ID)
    return new


def register_task_file(path: str | Path) -> list[str]:
    """Parse a task TOML file (synthetic or ``kind = "folder"``), make the task known to this
    process and register its ids; returns them (``UT3Stream-<name>-v0``, its measured twin and its
    multi-objective variant ``UT3StreamMO-<name>-v0``).

    Worker processes (tabulation, the leaderboard) do not see tasks added this way: put the file
    in a folder named by ``$UT3_GYM_ENVS`` for those.
    """
    spec = add_task(parse_task(Path(path)))
    register_task(spec)
    return [*(env_id(spec.name, measured) for measured in (False, True)), mo_env_id(spec.name)]


def make_folder_env(
    path: str | Path,
    format: str,
    name: str = "Folder",
    depth_scale: float = 1.0 / 256.0,
    length: int | None = None,
    split: str = "test",
    **kwargs: Any,
) -> Any:
    """The env of ``UT3Stream-Folder-v0``: every sequence under ``path`` is a test stream
    (stream seed i = the i-th sequence in sorted order); other arguments as for
    :class:`~ut3_gym.env.UT3StreamEnv`."""
    from ut3_gym.env import UT3StreamEnv

    spec = folder_task(path, format, name=name, depth_scale=depth_scale, length=length)
    return UT3StreamEnv(task=spec, split=split, length=length, **kwargs)  # type: ignore[arg-type]  # the env checks it


def env_ids(measured: bool = False) -> list[str]:
    """All registered ut3-gym ids (of one cost kind)."""
    return [env_id(name, measured) for name in tasks()]
