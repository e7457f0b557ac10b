"""A stream whose conditions are known at once and whose pixels are made on first use: what a
table replay needs (it looks every answer up and touches pixels only in ``render()``)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ut3_gym.tasks import TaskSpec
from ut3_gym.world.stream import Stream, _draw_conditions, _stream_args, _task_code, make_stream


@lru_cache(maxsize=4096)
def _conditions(spec: TaskSpec, seed: int, length: int) -> tuple[np.ndarray, tuple[str, ...]]:
    """A synthetic stream's read-only intensity [length] float32 and kinds (memoized: an
    episode's reset must cost microseconds)."""
    rng = np.random.default_rng([seed, 2, _task_code(spec.name)])
    intensity, kind = _draw_conditions(spec, rng, length)
    out = intensity.astype(np.float32)
    out.setflags(write=False)
    return out, tuple(kind)


class LazyStream:
    """A synthetic stream whose conditions are drawn at once and whose pixels are rendered (or
    read from the cache) on first use: what a table replay needs, which looks up every answer
    and touches pixels only in ``render()``.

    It has :class:`Stream`'s attributes; ``intensity`` and ``kind`` equal the rendered
    stream's (the schedule's draws come first and are made the same way).
    """

    def __init__(self, spec: TaskSpec, seed: int, length: int) -> None:
        if not isinstance(spec, TaskSpec):
            raise TypeError(f"LazyStream: spec is a {type(spec).__name__}; valid: a TaskSpec")
        if spec.kind == "folder":
            raise ValueError(f"task {spec.name!r} is recorded; use make_stream")
        seed, length = _stream_args(spec, seed, length)  # make_stream's bounds (2.9 is no seed)
        self.task, self.seed = spec.name, seed
        self._spec, self._length = spec, length
        self.intensity, self.kind = _conditions(spec, self.seed, self._length)
        self._full: Stream | None = None

    def __len__(self) -> int:
        return self._length

    @property
    def stream_id(self) -> str:
        """``<task>-<seed>-<length>``, as :attr:`Stream.stream_id`."""
        return f"{self.task}-{self.seed}-{self._length}"

    @property
    def full(self) -> Stream:
        """The rendered stream (cached on disk and in memory like :func:`make_stream`'s)."""
        if self._full is None:
            self._full = make_stream(self._spec, self.seed, self._length)
        return self._full

    @property
    def rgb(self) -> np.ndarray:
        return self.full.rgb

    @property
    def depth(self) -> np.ndarray:
        return self.full.depth

    @property
    def valid(self) -> np.ndarray:
        return self.full.valid

    @property
    def poses(self) -> np.ndarray:
        return self.full.poses

    @property
    def K(self) -> np.ndarray:
        return self.full.K
