"""Exact replay tables: every outcome a scratch-mode episode can see, tabulated once per stream.

In scratch mode the weights at frame t are the source weights or "TTT-k on an earlier frame j
from the source weights", so every outcome is a cell ``outcome[state, t]`` with state ∈
{source} ∪ {(j, k) : j ≤ t}. A table stores, per cell, the seven depth metrics and the three raw
entropy statistics, then (for the streaming protocol, :mod:`ut3_gym.envs.streaming`) abs_rel and a1
of that depth map against the ground truth of frames t + 1 … t + L (L = ``LAG_MAX`` = 8; NaN
past the stream's end): 26 float32 columns, T + |K|·T(T+1)/2 rows, 25 350 for T = 100 and five
ks. One format serves both protocols; its number is in the manifest's key, so a table of an
older format is refused with the command that rebuilds it.

Rows are packed: the source's T rows first, then for each j a block of |K|·(T − j) rows,
(j, i, t) at ``T + |K|·(j·T − j(j−1)/2) + i·(T − j) + (t − j)``.

Files: ``<dir>/<task>/<seed>-<length>.npy`` and a ``.json`` manifest (task spec hash,
source-weights sha256, TTT config hash, k-set, code version, the array's sha256). A table whose
manifest mismatches, or whose file is truncated or altered, is refused with a message naming the
file and the command that rebuilds it.

Columns and storages (``float32``, ``packed``): :mod:`ut3_gym.replay.storage`.
"""

from __future__ import annotations

import contextlib
import json
import os
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.files import atomic_write, read_json
from ut3_gym._internal.manifest import write_manifest
from ut3_gym._internal.paths import SHIPPED_TABLES, cache_dir, path_kind, user_path
from ut3_gym._internal.schema import SchemaError, TableManifest, validate, whole
from ut3_gym.model.checkpoint import SourceModel
from ut3_gym.replay.live import Label
from ut3_gym.replay.storage import (
    N_COLS,
    PACKED_DTYPE,
    PRECISIONS,
    TABLE_FORMAT,
    check_cells,
    check_key,
    check_replaceable,
    n_rows,
    pack,
    read_cells,
    unpack,
)
from ut3_gym.tasks import TaskSpec, get_task, is_shipped
from ut3_gym.ttt.engine import TTTConfig


class TableError(RuntimeError):
    """A table is missing, stale, truncated or corrupted; ``path``: the table file that failed
    its check (None: none was found)."""

    path: Path | None = None


class ForeignTableError(TableError):
    """A sound table of the stream under another configuration (weights, TTT settings);
    ``what`` names that configuration ("another network's weights", …)."""

    def __init__(self, message: str, what: str) -> None:
        super().__init__(message)
        self.what = what


CONFIGURATION_FIELDS = {
    "weights_sha256": "another network's weights",
    "ttt_digest": "other TTT settings",
}
"""Key fields a user's configuration sets (``checkpoint``/``source``, ``ttt_config``)."""


def row_of(T: int, n_k: int, j: Any, i: Any, t: Any) -> Any:
    """Row of cell (state (j, ks[i]), frame t ≥ j); ``j``, ``i``, ``t`` may be int arrays."""
    return T + n_k * (j * T - j * (j - 1) // 2) + i * (T - j) + (t - j)


def held_rows(T: int, n_k: int, t: int) -> np.ndarray:
    """[1 + t·n_k] rows of frame t under every weight state a scratch episode can hold when it
    reaches t: index 0 the source, 1 + j·n_k + i the state (j, ks[i]) for j < t (the label
    indexing both oracles use)."""
    rows = np.empty(1 + t * n_k, np.int64)
    rows[0] = t
    if t:
        j = np.repeat(np.arange(t), n_k)
        i = np.tile(np.arange(n_k), t)
        rows[1:] = row_of(T, n_k, j, i, t)
    return rows


CODE_VERSION = "0.1.0+cells1"
"""Version of the code that determines cell values, independent of the package's version (a
release that leaves every cell as it is keeps every table valid). Bump the suffix when TTT,
inference or the metrics change what a cell holds; ``tests/replay/test_tables.py`` recomputes
cells of a shipped table and compares, so a silent drift fails CI."""


@dataclass(frozen=True)
class TableKey:
    """Everything a table's cells depend on."""

    task: str
    task_digest: str
    seed: int
    length: int
    weights_sha256: str
    """The source weights (:func:`~ut3_gym.model.checkpoint.weights_digest`), not the file: a new
    entropy calibration leaves every cell as it is."""
    ttt_digest: str
    ks: tuple[int, ...]
    code_version: str = CODE_VERSION
    format: int = TABLE_FORMAT

    def __post_init__(self) -> None:
        check_key(self)  # a key built in code or read from a manifest: ks, seed, length

    def to_dict(self) -> dict[str, Any]:
        d = self.__dict__.copy()
        d["ks"] = list(self.ks)
        return d

    def filename(self) -> str:
        return f"{self.task}/{self.seed}-{self.length}.npy"

    def rebuild_command(self, folder: Path | None = None) -> str:
        """The ``ut3-gym tabulate`` line that writes this table: with the split that lists the
        seed (it decides the default folder) and, where ``folder`` (the tables folder it lives
        in) is not that default, ``--out folder``."""
        try:
            seeds = get_task(self.task).seeds
        except (ValueError, KeyError):  # a recording played by path: no task the CLI knows
            return (
                f'a task file for the recording (kind = "folder", its own name) in '
                f"$UT3_GYM_ENVS, then ut3-gym tabulate --task <its name> --seeds {self.seed} "
                f"--length {self.length}"
            )
        split = next((s for s in ("test", "val", "train") if self.seed in seeds.get(s)), "test")
        shipped = split == "test" and is_shipped(get_task(self.task))  # a user's task: the cache
        cmd = f"ut3-gym tabulate --task {self.task}"
        cmd += f" --split {split}" if split != "test" else ""
        cmd += f" --seeds {self.seed} --length {self.length}"
        default = SHIPPED_TABLES if shipped else cache_dir() / "tables"
        try:
            elsewhere = folder is not None and Path(folder).resolve() != default.resolve()
        except (OSError, RuntimeError):  # a link loop: name the folder as given
            elsewhere = True
        if elsewhere:
            cmd += f" --out {shlex.quote(str(folder))}"
        return cmd


@checked
def table_key(
    spec: TaskSpec, seed: int, length: int, source: SourceModel, ttt: TTTConfig
) -> TableKey:
    """The key of the table of stream ``seed`` (``length`` frames; integers within their
    bounds, never coerced: ``2.9`` or ``True`` is refused by ``@checked``, a range by
    :func:`~ut3_gym.replay.storage.check_key`) under ``source`` and ``ttt``."""
    return TableKey(
        task=spec.name,
        task_digest=spec.stream_digest(),
        seed=int(seed),
        length=int(length),
        weights_sha256=source.weights_sha256,
        ttt_digest=ttt.digest(),
        ks=tuple(spec.env.ks),
    )


@dataclass(frozen=True)
class Table:
    """A loaded table: read-only float32 cells [n_rows, N_COLS] and its key."""

    key: TableKey
    data: np.ndarray
    path: Path

    @property
    def T(self) -> int:
        return self.key.length

    def rebuild_command(self) -> str:
        """The line that rewrites this table where it lies (:meth:`TableKey.rebuild_command`)."""
        return self.key.rebuild_command(self.path.parent.parent)

    def row(self, label: Label, t: int) -> int:
        """The row of frame ``t`` under weights ``label``: ``None`` (the source weights) or
        ``(j, k)``, TTT-k adapted on keyframe j ≤ t; a ``ValueError`` naming what is outside
        the table (its frames 0 … T − 1, its step counts ``key.ks``)."""
        T, ks = self.T, self.key.ks
        if not (whole(t) and 0 <= t < T):
            raise ValueError(f"Table.row: t = {t!r}; valid: a frame in 0 … {T - 1}")
        if label is None:
            return int(t)
        ok = isinstance(label, tuple) and len(label) == 2 and whole(label[0]) and whole(label[1])
        if not (ok and 0 <= label[0] <= t and label[1] in ks):
            raise ValueError(
                f"Table.row: label = {label!r} at t = {t}; valid: None or (j, k) with a keyframe "
                f"j in 0 … {t} and k in {list(ks)}"
            )
        j, k = label
        return row_of(T, len(ks), int(j), ks.index(k), int(t))


_OPENED: dict[tuple[str, int, int], Table] = {}


@checked
def load_table(path: str | Path, expected: TableKey | None = None) -> Table:
    """Open a table read-only (memory-mapped) after checking its manifest and checksum.

    A table is verified once per process and file version (path, size, mtime).

    Raises:
        TableError: naming the file and the command that rebuilds it.
    """
    path = Path(path)
    try:
        st = path.stat()
        memo = (str(path), st.st_size, st.st_mtime_ns)
    except OSError:
        memo = None
    if memo is not None and memo in _OPENED:
        table = _OPENED[memo]
        if expected is None or table.key == expected:
            return table
    try:
        table = _load_table(path, expected)
    except TableError as err:
        err.path = path
        raise
    if memo is not None:
        _OPENED[memo] = table
    return table


def _load_table(path: Path, expected: TableKey | None) -> Table:
    mpath = path.with_suffix(".json")
    folder = path.parent.parent  # <folder>/<task>/<seed>-<length>.npy
    fix = f"; rebuild it with `{expected.rebuild_command(folder)}`" if expected else ""
    try:
        manifest = read_json(mpath)
        m = validate(TableManifest, manifest, f"manifest {mpath}")
    except SchemaError as err:
        raise TableError(f"{err}{fix}") from None
    except (OSError, ValueError) as err:
        raise TableError(f"table {path} has no readable manifest ({err}){fix}") from err
    key = TableKey(**{**m.key.model_dump(), "ks": tuple(m.key.ks)})
    # The rebuild hint names the table this file should hold: the expected key where there is
    # one (a manifest swapped in from another seed names that seed, not this file's).
    hint = f"rebuild it with `{(expected or key).rebuild_command(folder)}`"
    if expected is not None and key != expected:
        differ = {f for f in key.__dict__ if getattr(key, f) != getattr(expected, f)}
        if differ <= set(CONFIGURATION_FIELDS):  # not stale: another configuration's table
            what = " and ".join(CONFIGURATION_FIELDS[f] for f in sorted(differ))
            build = " (tabulate computes the task's own TTT settings only; a stale one: remove it)"
            if "weights_sha256" in differ:
                build = (f"; or build one with `ut3-gym tabulate --task {expected.task} --seeds "
                         f"{expected.seed} --length {expected.length} --checkpoint <your "
                         "checkpoint> --out DIR` (a network of your own: compute_table and "
                         "write_table, docs/GUIDE.md) and pass tables=DIR")  # fmt: skip
            raise ForeignTableError(
                f"table {path} holds {what} (its manifest differs in {', '.join(sorted(differ))})"
                f": no table of this configuration there; step live with backend='live'{build}",
                what,
            )
        diff = [
            f"{f} {getattr(key, f)!r} ≠ {getattr(expected, f)!r}"
            if f in ("task", "seed", "length")
            else f
            for f in key.__dict__
            if getattr(key, f) != getattr(expected, f)
        ]
        raise TableError(
            f"table {path} is stale or not this file's (its manifest differs in "
            f"{', '.join(diff)}); {hint}"
        )
    try:
        data = read_cells(path, m.dtype, key.length, len(key.ks), m.sha256)
    except ValueError as err:
        raise TableError(f"table {path} {err}; {hint}") from None
    return Table(key=key, data=data, path=path)


def search_dirs(extra: str | Path | None = None) -> list[Path]:
    """Where tables are looked for, in order: ``extra``, ``$UT3_GYM_TABLES``, the cache, shipped."""
    dirs = []
    if extra:
        dirs.append(user_path(extra, "tables"))
    if os.environ.get("UT3_GYM_TABLES"):
        dirs.append(user_path(os.environ["UT3_GYM_TABLES"], "$UT3_GYM_TABLES"))
    # Only read here: a cache root that is no folder holds nothing (writers refuse it), nor
    # one whose `~user` names no user (never read as a relative path).
    with contextlib.suppress(ValueError):
        dirs.append(cache_dir() / "tables")
    return [*dirs, SHIPPED_TABLES]


@checked
def find_table(
    key: TableKey, tables_dir: str | Path | None = None, required: bool = False
) -> Table | None:
    """The table of ``key`` in :func:`search_dirs` (``tables_dir`` first: a folder, or a path
    where none is yet), if one exists; ``required``: a missing one is a :class:`TableError`
    naming the rebuild command. The first table found decides: one that fails its check is an
    error, not skipped."""
    if tables_dir is not None:
        if not str(tables_dir):
            raise ValueError("find_table: tables_dir is ''; valid: a folder, or None")
        d = user_path(tables_dir, "tables")
        if os.path.lexists(d) and not d.is_dir():
            raise NotADirectoryError(f"find_table: tables_dir {d} is {path_kind(d)}, no folder")
    foreign: ForeignTableError | None = None
    for d in search_dirs(tables_dir):
        path = d / key.filename()
        # No manifest: an interrupted write, no table. One that is there but no regular file
        # (a folder, a link to a device) is named, not passed over.
        if os.path.lexists(path.with_suffix(".json")):
            # A table that fails its check is an error under every backend (a fall-back to
            # live would hide the damage); another configuration's is none: search on.
            try:
                return load_table(path, key)
            except ForeignTableError as err:
                foreign = foreign or err
    if required and foreign is not None:
        raise foreign
    if required:
        raise TableError(
            f"no table for {key.filename()} in {[str(d) for d in search_dirs(tables_dir)]}"
            f"; build it with `{key.rebuild_command(Path(tables_dir) if tables_dir else None)}`"
        )
    return None


@checked
def write_table(
    out_dir: str | Path, key: TableKey, cells: np.ndarray, extra: dict[str, Any]
) -> Path:
    """Write cells then manifest, each atomically (no manifest ⇒ incomplete ⇒ rebuilt).
    ``extra``: more manifest fields, JSON data, none of the manifest's own (``key``,
    ``dtype``, ``sha256``, ``format``). The cells are what :func:`load_table` accepts for
    ``key`` (float32 or packed, its rows, :func:`~ut3_gym.replay.storage.check_cells`); all is
    checked before anything is written (a sound table there is never replaced by a refused
    one)."""
    shape = (n_rows(key.length, len(key.ks)), N_COLS)
    if not isinstance(cells, np.ndarray) or cells.dtype not in (np.float32, PACKED_DTYPE):
        raise ValueError(
            f"write_table: cells of dtype {getattr(cells, 'dtype', type(cells).__name__)}; "
            "valid: float32 [rows, columns] or storage.pack(...) records"
        )
    unpacked = unpack(cells) if cells.dtype == PACKED_DTYPE else cells
    if unpacked.shape != shape:
        raise ValueError(f"write_table: cells of shape {unpacked.shape}; key {key} needs {shape}")
    check_cells(unpacked, key.length, len(key.ks))
    own = sorted(set(extra) & {"key", "dtype", "sha256", "format"})
    if own:
        raise ValueError(f"write_table: extra sets {own}, which the manifest writes itself")
    try:
        json.dumps(extra, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise ValueError(f"write_table: extra is no JSON data ({err})") from None
    path = Path(out_dir) / key.filename()
    for d in (Path(out_dir), path.parent):  # both folders are written into
        if os.path.lexists(d) and not d.is_dir():
            raise NotADirectoryError(f"write_table: {d} is {path_kind(d)}; tables go in folders")
    check_replaceable(path)  # a user's files of a table's name are never replaced
    flat = np.ascontiguousarray(cells)  # C order: what load_table reads (Fortran had been refused)
    atomic_write(path, lambda f: np.save(f, flat, allow_pickle=False), ".npy.tmp")
    dtype = "packed" if cells.dtype == PACKED_DTYPE else str(cells.dtype)
    write_manifest(path, {"key": key.to_dict(), "dtype": dtype, **extra}, 1, ".json.tmp")
    return path


@checked
def repack(path: str | Path, precision: str = "packed", out_dir: str | Path | None = None) -> Path:
    """Rewrite a table's storage (``float32`` ⇄ ``packed``) under the same key, keeping its
    manifest's other fields; into ``out_dir`` (default: in place). No cell is recomputed."""
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; valid: {list(PRECISIONS)}")
    path = Path(path).absolute()  # a bare name: its folders are the working directory's
    table = load_table(path)
    manifest = read_json(path.with_suffix(".json"))
    cells = np.asarray(table.data, np.float32)
    stored = pack(cells) if precision == "packed" else cells
    extra = {k: v for k, v in manifest.items() if k not in ("key", "sha256", "dtype")}
    extra["rebuild"] = table.key.rebuild_command() + (
        f" --precision {precision}" if precision != "float32" else ""
    )
    _OPENED.clear()
    return write_table(out_dir or path.parent.parent, table.key, stored, extra)
