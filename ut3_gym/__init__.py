"""ut3-gym: a Gymnasium benchmark for compute-aware test-time adaptation (UT³)."""

from ut3_gym.tasks import TaskSpec, get_task, tasks
from ut3_gym.world import Stream, make_stream

__version__ = "0.1.0"

__all__ = ["Stream", "TaskSpec", "__version__", "get_task", "make_stream", "tasks"]
