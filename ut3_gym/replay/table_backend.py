"""The table backend: the env's questions about a stream answered from its table (a live
backend renders on demand)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ut3_gym.metrics import (
    STREAM_METRIC_INDEX,
)
from ut3_gym.replay.live import Label, LiveBackend, Outcome
from ut3_gym.replay.storage import N_BASE
from ut3_gym.replay.tables import Table, TableError, row_of
from ut3_gym.ttt.clock import LAG_MAX

_LAG_COLUMNS = np.array(
    [list(STREAM_METRIC_INDEX)] + [[N_BASE + i, N_BASE + LAG_MAX + i] for i in range(LAG_MAX)]
)
"""[LAG_MAX + 1, 2] the columns of a row holding abs_rel and a1 at lags 0 … LAG_MAX."""


class TableBackend:
    """Answers the env's questions from a table; a live backend renders on demand.

    Args:
        table: the stream's table.
        live: makes the scratch-mode :class:`~ut3_gym.replay.live.LiveBackend` that rendering
            uses (called once, on the first :meth:`maps`).
    """

    def __init__(self, table: Table, live: Callable[[], LiveBackend]) -> None:
        self.table = table
        self._make_live = live
        self.wall_ms = 0.0
        self._T = table.T
        self._nk = len(table.key.ks)
        self._kindex = {k: i for i, k in enumerate(table.key.ks)}
        self._data = np.asarray(table.data)  # a plain view of the read-only map: fast rows
        self._live: LiveBackend | None = None
        self._stream: Any = None

    def begin(self, stream) -> None:
        if stream.seed != self.table.key.seed or len(stream) != self._T:
            raise TableError(f"table {self.table.path} is for another stream")
        self._stream = stream
        self.wall_ms = 0.0

    def _row(self, label: Label, t: int) -> int:
        if label is None:
            return t
        j, k = label
        return row_of(self._T, self._nk, j, self._kindex[k], t)

    def outcome(self, label: Label, t: int) -> Outcome:
        row = self._data[self._row(label, t)]
        return Outcome(metrics=row[:7], stats=row[7:N_BASE])

    def values(self, label: Label, t: int) -> list[float]:
        """:meth:`outcome` as 10 Python floats (the 7 metrics, the 3 statistics)."""
        return self._data[self._row(label, t), :N_BASE].tolist()

    def lagged(self, label: Label, t: int) -> np.ndarray:
        """[LAG_MAX + 1, 2] abs_rel and a1 of frame t's depth under ``label`` against frames
        t … t + LAG_MAX (NaN past the stream's end)."""
        return self._data[self._row(label, t)][_LAG_COLUMNS]  # float32: the table's values

    def adapt(self, label: Label, t: int, k: int, keep: Label = None) -> Label:
        return (t, k)

    def maps(self, label: Label, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Rendering needs the weights: adapt live (once per label) and infer."""
        if self._live is None:
            self._live = self._make_live()
            self._live.begin(self._stream)  # a LazyStream renders here
        live = self._live
        if label is not None and not live.holds(label):
            live.adapt(None, label[0], label[1])
        return live.maps(label, t)

    def take_wall_ms(self) -> float:
        return 0.0
