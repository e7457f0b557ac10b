"""The board's checks: of the tables its functions read (episodes, aggregated results: what a
function reads must be there, once, and be numbers it can use), and of what a plugin policy
may change (the env settings it is scored under)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

KEY_COLUMNS = ("protocol", "speed", "entry", "setting", "task", "stream_seed", "seed")
"""The columns that name a row (those a table has): no two rows share them (a repeated
episode had been counted twice, a repeated result ranked twice)."""


def check_table(
    table: Any, columns: tuple[str, ...], where: str, finite: tuple[str, ...] = ()
) -> None:
    """Raise ``ValueError`` unless ``table`` is a DataFrame with rows and ``columns``; its
    ``setting`` (when it has one) holds whole numbers ≥ 0, its :data:`KEY_COLUMNS` name each
    row once, and the ``finite`` columns hold finite numbers. The message names ``where``,
    the column and the first bad row."""
    if not isinstance(table, pd.DataFrame) or table.empty or set(columns) - set(table.columns):
        got = sorted(table.columns)[:8] if isinstance(table, pd.DataFrame) else type(table)
        rows = f"{len(table)} rows, " if isinstance(table, pd.DataFrame) else ""
        raise ValueError(
            f"{where}: a table with rows and the columns {list(columns)}; got {rows}{got}"
        )
    if clash := [n for n in table.index.names if n is not None and n in table.columns]:
        raise ValueError(f"{where}: index levels {clash} are also columns; reset_index() first")
    key = [c for c in KEY_COLUMNS if c in table.columns]
    if missing := [c for c in key if table[c].isna().any()]:
        raise ValueError(f"{where}: {missing[0]} is missing (NaN or NA) in some rows")
    if "setting" in table.columns:
        s = table["setting"]
        if s.dtype.kind not in "iu" or (s < 0).any():
            bad = next((v for v in s if not _index(v)), s.iloc[0])
            raise ValueError(
                f"{where}: setting = {bad!r} ({s.dtype}); valid: a setting index, whole and ≥ 0"
            )
    dup = table.duplicated(key)
    if dup.any():
        row = table.loc[dup, key].iloc[0].to_dict()
        raise ValueError(f"{where}: the row {row} appears more than once; each row once")
    for c in finite:
        v = table[c]
        if v.dtype.kind not in "iuf":
            raise ValueError(f"{where}: {c} holds {v.dtype} values; valid: finite numbers")
        if not np.isfinite(v.to_numpy(float)).all():
            first = next(x for x in v if not finite_number(x))
            raise ValueError(f"{where}: {c} = {first}; valid: finite numbers")


def _index(x: Any) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool | np.bool_) and bool(x >= 0)


def finite_number(x: Any) -> bool:
    """Whether ``x`` is a finite real number (numpy's too; no boolean)."""
    number = isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool)
    return number and bool(np.isfinite(x))


def env_settings(u: Any) -> dict[str, str]:
    """What the board scores an episode under, of an unwrapped env: λ, the cost model and its
    profile, the clock and its inputs, the action set, the stream's task, split and length (as
    text: a profile or clock replaced by an equal one is the same setting)."""
    names = ("lam", "cost", "profile", "objective", "ks", "length", "split", "clock", "share",
             "_budget", "spec_task")  # fmt: skip
    return {n: repr(getattr(u, n, None)) for n in names}


def plugin_error(job: Any, err: BaseException, changed: tuple[str, ...] = ()) -> Exception:
    """One line naming a plugin entry's job (entry, setting, policy, task, stream) for ``err``,
    its type kept for a documented error (``ValueError``, ``OSError``), or for ``changed``:
    the env settings (:func:`env_settings`) the policy changed during its episode."""
    at = f"entry {job.entry!r} (setting {job.setting}, policy {job.policy}) on {job.task} "
    at += f"stream {job.stream_seed}: "
    if changed:  # a plugin's reset had set lam = 0 for itself, and for the entries after it
        return ValueError(
            f"{at}the policy changed the env's {', '.join(changed)}; a policy may not change "
            "what the board scores it under (ask for ttt_init through env_kwargs)"
        )
    if isinstance(err, ValueError | OSError):
        return type(err)(f"{at}{err}")
    return ValueError(f"{at}the policy raised {type(err).__name__}: {err}")
