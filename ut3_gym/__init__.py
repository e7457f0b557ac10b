"""ut3-gym: a Gymnasium benchmark for compute-aware test-time adaptation (UT³).

Importing the package registers one environment id per task spec (``UT3Stream-<Task>-v0``).
"""

from ut3_gym._internal import moved
from ut3_gym._version import __version__
from ut3_gym.envs.registration import env_id, env_ids, register_envs, register_task_file
from ut3_gym.tasks import TaskSpec, get_task, tasks
from ut3_gym.world import Stream, make_stream

register_envs()
moved.install()  # the 0.1 import paths, with a DeprecationWarning

from ut3_gym.agents.rollout import Policy, rollout  # noqa: E402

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
