"""Register one Gymnasium id per task spec: ``UT3Stream-<Task>-v0`` (and a measured-cost twin).

Called on ``import ut3_gym``; safe to call again (ids already registered are left alone), so
``gym.make("ut3_gym:UT3Stream-Night-v0")`` works without a prior import.
"""

from __future__ import annotations

import gymnasium as gym

from ut3_gym.tasks import TaskSpec, tasks

ENTRY_POINT = "ut3_gym.env:UT3StreamEnv"


def env_id(task: str, measured: bool = False) -> str:
    """``UT3Stream-<task>-v0``, or ``UT3StreamMeasured-<task>-v0`` for wall-clock cost."""
    return f"UT3Stream{'Measured' if measured else ''}-{task}-v0"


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
            kwargs={"task": spec.name, **({"cost": "measured"} if measured else {})},
            nondeterministic=measured,
            disable_env_checker=False,
        )
        new.append(eid)
    return new


def register_envs() -> list[str]:
    """Register every shipped task; returns the ids registered by this call."""
    return [eid for spec in tasks().values() for eid in register_task(spec)]


def env_ids(measured: bool = False) -> list[str]:
    """All registered ut3-gym ids (of one cost kind)."""
    return [env_id(name, measured) for name in tasks()]
