"""Task specs: one TOML file per task in ``envs/``, parsed into a typed, frozen :class:`TaskSpec`.

Adding a task is adding a file. The files are the single source of truth for what
:func:`ut3_gym.make_stream` and ``gym.make`` offer. In a source checkout they are read from the
repository's ``envs/`` folder; in an installed wheel from ``ut3_gym/_data/envs``.
"""

from __future__ import annotations

from ut3_gym.tasks.catalog import (
    ENVS_DIR,
    MAX_TASK_FILE,
    POLICIES_DIR,
    add_task,
    get_task,
    is_shipped,
    tasks,
)
from ut3_gym.tasks.files import (
    folder_task,
    parse_task,
)
from ut3_gym.tasks.spec import (
    HELD_OUT,
    INITS,
    SCHEDULE_FAMILIES,
    SHIFT_KINDS,
    TASK_KINDS,
    TASK_NAME,
    EnvSpec,
    RecordedSpec,
    ScheduleSpec,
    SeedSplits,
    TaskSpec,
    check_task_name,
)

__all__ = [
    "ENVS_DIR",
    "HELD_OUT",
    "INITS",
    "MAX_TASK_FILE",
    "POLICIES_DIR",
    "SCHEDULE_FAMILIES",
    "SHIFT_KINDS",
    "TASK_KINDS",
    "TASK_NAME",
    "EnvSpec",
    "RecordedSpec",
    "ScheduleSpec",
    "SeedSplits",
    "TaskSpec",
    "add_task",
    "check_task_name",
    "folder_task",
    "get_task",
    "is_shipped",
    "parse_task",
    "tasks",
]
