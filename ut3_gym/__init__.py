"""ut3-gym: a Gymnasium benchmark for compute-aware test-time adaptation (UT³).

Importing the package registers one environment id per task spec (``UT3Stream-<Task>-v0``).
"""

from ut3_gym._version import __version__
from ut3_gym.registration import env_id, env_ids, register_envs, register_task_file
from ut3_gym.tasks import TaskSpec, get_task, tasks
from ut3_gym.world import Stream, make_stream

register_envs()

from ut3_gym.rollout import Policy, rollout  # noqa: E402

__all__ = [
    "Policy",
    "Stream",
    "TaskSpec",
    "__version__",
    "env_id",
    "env_ids",
    "get_task",
    "make_stream",
    "register_envs",
    "register_task_file",
    "rollout",
    "tasks",
]
