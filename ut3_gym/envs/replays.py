"""How a λ-protocol env answers its questions about a stream: from the stream's replay table
where one exists for its configuration, else live (the network), and which table that is.

:class:`Replays` is a mixin of :class:`~ut3_gym.envs.lam.UT3StreamEnv`: it reads the env's
settings (declared below) and keeps, per env, the table keys and where each table was found.
"""

from __future__ import annotations

import functools
import warnings
from functools import cached_property
from pathlib import Path

import numpy as np

from ut3_gym.model.checkpoint import SourceModel, source_model
from ut3_gym.replay.live import Backend, Label, LiveBackend
from ut3_gym.replay.tables import Table, TableKey
from ut3_gym.tasks import TaskSpec
from ut3_gym.ttt.cost import DeviceProfile
from ut3_gym.ttt.engine import TTTConfig


class Replays:
    """Backend choice and table lookup for the env (see the module docstring)."""

    spec_task: TaskSpec
    split: str
    seeds: tuple[int, ...]
    length: int
    lam: float
    init: str
    cost: str
    objective: str
    profile: DeviceProfile
    ttt_config: TTTConfig
    backend_name: str
    tables_dir: str | None
    checkpoint: str | None
    _source: SourceModel | None
    _live: LiveBackend | None
    _backend: Backend | None
    _keys: dict[int, TableKey]
    _found: dict[int, Path]
    _checked: dict[Path, Table]
    _seen: tuple[int, Label, list[float]] | None

    @property
    def source(self) -> SourceModel:
        if self._source is None:
            self._source = source_model(self.checkpoint)
        return self._source

    def _live_backend(self) -> LiveBackend:
        if self._live is None:
            self._live = LiveBackend(self.source, self.ttt_config, self.init)
        return self._live

    @cached_property
    def _no_tables(self) -> str:
        """Why this configuration has no tables ('' when it has): tables hold scratch init,
        the profile cost model and the task's own TTT settings only (fixed when the env is
        built, so worked out once, not at every reset)."""
        from ut3_gym.replay.tabulate import tabulated_ttt

        if self.init != "scratch" or self.cost != "profile":
            return "tables exist for scratch init with the profile cost model only"
        if self.ttt_config != tabulated_ttt(self.spec_task):
            return (
                f"tables hold the task's own TTT settings (objective "
                f"{self.spec_task.env.objective!r}, default ttt_config); objective "
                f"{self.ttt_config.objective!r} with these settings has none: use backend='live'"
            )
        return ""

    def _choose_backend(self, stream_seed: int) -> Backend:
        if self.backend_name == "live" or self.init == "warm":
            return self._live_backend()
        if self._no_tables and self.backend_name == "auto":  # no table can exist: live
            return self._live_backend()
        from ut3_gym.replay import tables

        # A stream the split's tables cover is never stepped live behind the user's back:
        # ``auto`` raises, naming the command that builds them and the live keyword.
        from ut3_gym.tasks import is_shipped

        covered = (  # a user's task's train tables do not ship: it steps live
            self.split == "train"
            and is_shipped(self.spec_task)
            and self.cost == "profile"
            and stream_seed in self.seeds
            and self.length == self.spec_task.split_length("train")
        )
        try:
            table = self.find_table(stream_seed, required=self.backend_name == "table" or covered)
        except tables.ForeignTableError as err:  # only another configuration's tables
            if self.backend_name == "table":
                raise
            self._warn_live(stream_seed, f"its table there is another configuration's ({err})")
            return self._live_backend()
        except tables.TableError as err:
            found = err.path.parent.parent.resolve() if err.path is not None else None
            shipped = found in (None, tables.SHIPPED_TABLES.resolve())
            if not covered or self.backend_name == "table" or not shipped:
                raise  # a table found elsewhere: its own hint rebuilds it where it lies
            raise tables.TableError(
                f"{err}. The train split's tables ship with the package; rebuild a task's "
                f"with `ut3-gym tabulate --split train --task {self.spec_task.name} --out "
                f"{tables.SHIPPED_TABLES}` (every task: leave out --task); or step live with "
                f"backend='live' (seconds a step)"
            ) from err
        if table is None:
            self._warn_live(stream_seed, "it has no table there")
            return self._live_backend()
        from ut3_gym.replay.table_backend import TableBackend

        # A partial, not a lambda: an env stays picklable after reset().
        return TableBackend(
            table, functools.partial(LiveBackend, self.source, self.ttt_config, "scratch")
        )

    def _warn_live(self, stream_seed: int, why: str) -> None:
        """Warn (once a stream) that a stream of an env given ``tables=`` steps live."""
        warned: set[int] = self.__dict__.setdefault("_warned_live", set())
        if self.tables_dir is None or stream_seed in warned:
            return
        warned.add(stream_seed)
        warnings.warn(
            f"tables={self.tables_dir!r}: {self.spec_task.name} stream {stream_seed} of "
            f"{self.length} frames ({self.split} split) steps live: {why} — a table of this "
            f"configuration is {self.table_key(stream_seed).filename()}",
            stacklevel=4,
        )

    def table_key(self, stream_seed: int) -> TableKey:
        """The key of the replay table of ``stream_seed`` under this env's configuration."""
        from ut3_gym.replay import tables

        key = self._keys.get(stream_seed)
        if key is None:  # the rest of the key is fixed when the env is built
            key = tables.table_key(
                self.spec_task, stream_seed, self.length, self.source, self.ttt_config
            )
            self._keys[stream_seed] = key
        return key

    def find_table(self, stream_seed: int, required: bool = False) -> Table | None:
        """The replay table of ``stream_seed`` for this configuration, if one exists (tables
        exist for scratch init with the profile cost model only)."""
        from ut3_gym.replay import tables

        if why := self._no_tables:
            if required:
                raise tables.TableError(why)
            return None
        key = self.table_key(stream_seed)
        table = None
        found = self._found.get(stream_seed)
        if found is not None:  # where it was found before: one stat, not a search
            try:
                table = tables.load_table(found, key)
            except tables.TableError:
                table = None
        if table is None:
            table = tables.find_table(key, self.tables_dir, required)
        if table is not None:
            self._found[stream_seed] = table.path
        # A rendered stream has ground truth on every frame: a NaN abs_rel would score as "no
        # ground truth" (the cost-only reward), so it is refused.
        if table is None or self._checked.get(table.path) is table:  # once per table version
            return table
        if self.spec_task.kind == "synthetic" and np.isnan(table.data[:, 0]).any():
            raise tables.TableError(
                f"table {table.path} has frames without abs_rel, which a rendered stream "
                f"never has; rebuild it with `{table.rebuild_command()}`"
            )
        self._checked[table.path] = table
        return table

    @property
    def replay_table(self) -> Table | None:
        """The table the current episode replays, or ``None`` when it runs live."""
        from ut3_gym.replay.table_backend import TableBackend

        return self._backend.table if isinstance(self._backend, TableBackend) else None

    def table(self) -> Table:
        """:attr:`replay_table`, required.

        Raises:
            ResetNeeded: before the first ``reset()``.
            TableError: when the episode runs live (no table for its stream).
        """
        from ut3_gym.envs.common import ResetNeeded
        from ut3_gym.replay.tables import TableError

        if getattr(self, "_backend", None) is None:
            raise ResetNeeded("call reset() first: the oracle solves the episode reset() begins")
        table = self.replay_table
        if table is None:
            raise TableError(
                "this episode runs live; the oracle needs the table of the stream "
                "(backend='table', or 'auto' with a table present)"
            )
        return table

    def optimal_actions(self) -> np.ndarray:
        """[T] the clairvoyant oracle's actions for the current episode (from its table)."""
        from ut3_gym.replay import oracle

        return oracle.solve(self.table(), self.lam, self.profile, self.objective).actions

    def _values(self, label: Label, t: int) -> list[float]:
        """Frame t under ``label``: 7 metrics and 3 statistics as Python floats (the frame
        observed last is kept: a skip scores the frame it observed)."""
        seen = self._seen
        if seen is not None and seen[0] == t and seen[1] == label:
            return seen[2]
        assert self._backend is not None
        v = self._backend.values(label, t)
        self._seen = (t, label, v)
        return v
