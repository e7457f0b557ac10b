"""TTT on every frame against the number of steps k: the paper's Figure 4 (``ut3-gym ttt-curve``).

Scratch: every frame is adapted from the source weights and predicted with its own adapted
weights; frames are independent, so only the evaluated frames (intensity ≥ 0.5 on shifted tasks,
all frames on ``Clear``) are adapted, and one run of max(k) steps yields every k (prefixes).
Warm: the weights carry over from frame to frame, so the whole stream is adapted in order, once
per k.
"""

from __future__ import annotations

import io
import os
import sys
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import pandas as pd
from pydantic import Field
from tqdm import tqdm

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.files import read_small
from ut3_gym._internal.plotting import is_own_picture, pyplot, save_png
from ut3_gym._internal.schema import BOUNDS, repeated
from ut3_gym.metrics import ABS_REL_MAX, METRIC_NAMES, batch_errors
from ut3_gym.model.checkpoint import SourceModel
from ut3_gym.model.evaluate import SHIFT_THRESHOLD
from ut3_gym.tasks import get_task
from ut3_gym.ttt.engine import TTTConfig, TTTEngine
from ut3_gym.ttt.frames import frame_from_stream
from ut3_gym.ttt.objectives import OBJECTIVES
from ut3_gym.world.stream import Stream, make_stream

COLUMNS = (
    "task", "objective", "init", "k", "abs_rel", "rmse_log", "a1",
    "entropy_before", "entropy_after", "ms_per_step", "frames",
)  # fmt: skip


_K = Annotated[int, Field(ge=0, le=int(BOUNDS["k"].hi))]
"""A curve's step count: 0 (the source model) … ``BOUNDS["k"]``'s largest."""
_SEED = Annotated[int, Field(ge=0, le=int(BOUNDS["seed"].hi))]


def _eval_frames(stream: Stream, every: int = 1) -> list[int]:
    if stream.task == "Clear" or get_task(stream.task).shift == "none":
        frames = list(range(len(stream)))
    else:
        frames = [int(t) for t in np.nonzero(stream.intensity >= SHIFT_THRESHOLD)[0]]
    return frames[::every]


def _metrics(engine: TTTEngine, stream: Stream, t: int) -> tuple[np.ndarray, float]:
    inf = engine.infer(stream.rgb[t : t + 1], stream.seed, [t])
    err = batch_errors(stream.depth[t : t + 1], inf.depth.numpy(), stream.valid[t : t + 1])[0]
    return err, float(inf.stats[0, 0])


@checked
def stream_curve(
    source: SourceModel,
    stream: Stream,
    objective: str,
    ks: list[_K],
    init: str,
    config: TTTConfig | None = None,
    every: int = 1,
) -> list[dict[str, float]]:
    """Per (k, evaluated frame): metrics, entropy before/after and ms per step.

    ``every`` > 1 evaluates every n-th eligible frame only (scratch: a cheaper estimate).
    """
    cfg = config or TTTConfig()
    engine = TTTEngine(source, TTTConfig(**{**cfg.__dict__, "objective": objective}))
    if not 1 <= every <= len(stream):  # an integer: @checked
        raise ValueError(f"stream_curve: every = {every}; valid: 1 … {len(stream)} frames")
    frames = _eval_frames(stream, every if init == "scratch" else 1)
    rows: list[dict[str, float]] = []
    if init == "scratch":
        for t in frames:
            engine.load(engine.source_state)
            _, ent_before = _metrics(engine, stream, t)
            results = engine.adapt_many(frame_from_stream(stream, t), ks)
            for k, res in results.items():
                engine.load(res.state)
                err, ent_after = _metrics(engine, stream, t)
                rows.append(_row(t, k, err, ent_before, ent_after, res.ms / max(k, 1)))
        return rows
    if init != "warm":
        raise ValueError(f"init must be 'scratch' or 'warm', got {init!r}")
    keep = set(frames)
    for k in ks:
        state = engine.source_state
        for t in range(len(stream)):
            engine.load(state)
            if t in keep:
                _, ent_before = _metrics(engine, stream, t)
            res = engine.adapt(frame_from_stream(stream, t), k, init=state)
            state = res.state
            if t in keep:
                err, ent_after = _metrics(engine, stream, t)
                rows.append(_row(t, k, err, ent_before, ent_after, res.ms / max(k, 1)))
    return rows


def _row(t: int, k: int, err: np.ndarray, before: float, after: float, ms: float) -> dict:
    row = {"frame": t, "k": k, "entropy_before": before, "entropy_after": after, "ms": ms}
    row.update(dict(zip(METRIC_NAMES, err, strict=True)))
    return row


@checked
def ttt_curve(
    source: SourceModel,
    task: str,
    seeds: list[_SEED] | None = None,
    objectives: list[str] | None = None,
    ks: list[_K] | None = None,
    init: str = "scratch",
    length: int | None = None,
    config: TTTConfig | None = None,
    progress: bool = True,
    every: int = 1,
) -> pd.DataFrame:
    """One row per (objective, k): mean metrics over evaluated frames of all streams
    (``objectives``: ``None`` for every one; ``every``: TTT on every n-th frame, n ≥ 1; each
    seed and each k once: a repeated seed had doubled its stream's weight in the means)."""
    for name, values in (("seeds", seeds), ("ks", ks)):
        if values is not None and (not values or repeated(values)):
            raise ValueError(f"ttt_curve: {name} = {values!r}; valid: a non-empty list, each once")
    if objectives is not None and not objectives:
        raise ValueError(f"objectives = {objectives!r}; valid: a non-empty list, or None for all")
    if every < 1:
        raise ValueError(f"every = {every!r}; valid: an integer ≥ 1 frames")
    objectives = objectives or list(OBJECTIVES)
    ks = ks if ks is not None else [0, 1, 2, 4, 8, 16, 32]
    seeds = seeds if seeds is not None else list(get_task(task).seeds.test)
    out = []
    jobs = [(o, s) for o in objectives for s in seeds]
    bar = tqdm(jobs, desc=f"ttt-curve {task}", unit="stream", disable=not progress)
    for objective, seed in bar:
        stream = make_stream(task, seed, length)
        for row in stream_curve(source, stream, objective, ks, init, config, every):
            out.append({"objective": objective, "seed": seed, **row})
    per_frame = pd.DataFrame(out)
    if per_frame.empty:
        raise ValueError(f"no evaluated frames (intensity ≥ {SHIFT_THRESHOLD}) in {task} {seeds}")
    agg = per_frame.groupby(["objective", "k"], sort=False).agg(
        abs_rel=("abs_rel", "mean"),
        rmse_log=("rmse_log", "mean"),
        a1=("a1", "mean"),
        entropy_before=("entropy_before", "mean"),
        entropy_after=("entropy_after", "mean"),
        ms_per_step=("ms", "mean"),
        frames=("frame", "size"),
    )
    agg = agg.reset_index()
    agg.insert(0, "task", task)
    agg.insert(2, "init", init)
    agg.loc[agg["k"] == 0, "ms_per_step"] = 0.0
    return agg[list(COLUMNS)]


def curve_figure(table: pd.DataFrame) -> Any:
    """The figure of :func:`plot_curve`: abs_rel and rmse_log against k, ticks at each k
    (``table``: a :func:`ttt_curve` table, with rows and its :data:`COLUMNS`)."""
    import matplotlib.ticker

    if not isinstance(table, pd.DataFrame) or table.empty or set(COLUMNS) - set(table.columns):
        raise ValueError(f"curve_figure: a ttt_curve table with rows and the columns {COLUMNS}")
    _check_values(table, "curve_figure")
    plt = pyplot()

    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2), dpi=130)
    for (task, objective, init), g in table.groupby(["task", "objective", "init"], sort=False):
        g = g.sort_values("k")
        for ax, col in zip(axes, ("abs_rel", "rmse_log"), strict=True):
            ax.plot(g["k"], g[col], marker="o", ms=3, label=f"{task} {objective} ({init})")
    ks = sorted(int(k) for k in table["k"].unique())
    for ax, col in zip(axes, ("abs_rel", "rmse_log"), strict=True):
        # symlog keeps k = 0 (the source model) on the axis; ticks at the measured k only
        ax.set_xscale("symlog", linthresh=1, linscale=0.5)
        ax.set_xticks(ks, [str(k) for k in ks])
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_xlabel("TTT steps k per frame (0: source model)")
        ax.set_ylabel(col)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("TTT on every frame", fontsize=9)
    fig.tight_layout()
    return fig


@checked
def plot_curve(table: pd.DataFrame, out: str | Path) -> Path:
    """abs_rel and rmse_log against k, one curve per objective (PNG)."""
    return save_png(curve_figure(table), out)


@checked
def replot(csv: str | Path) -> Path:
    """Redraw the PNG beside a ``ttt-curve`` CSV from the CSV alone (nothing is recomputed).

    The CSV is a regular ``.csv`` file of at most 1 MiB (a FIFO had hung, ``/dev/zero`` run out
    of memory) with the curve's columns and finite numbers in their ranges (whole step counts
    in 0 … 1024, abs_rel ≥ 0, a1 in 0 … 1, frames ≥ 1: ``_RANGES``); the PNG
    beside it is replaced only when the project wrote it (a user's had been)."""
    path = Path(csv)
    if path.suffix.lower() != ".csv":  # its PNG is the same name with .png: never the input
        raise ValueError(f"{path}: replot reads a ttt-curve .csv; valid: a path ending in .csv")
    out = path.with_suffix(".png")
    if os.path.lexists(out) and not is_own_picture(out):
        raise FileExistsError(f"{out} exists and no ut3-gym command wrote it: move it away first")
    try:
        table = pd.read_csv(io.BytesIO(read_small(path)))
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise ValueError(
            f"{path} is not a ttt-curve CSV ({' '.join(str(err).split())[:80]})"
        ) from None
    missing = [c for c in COLUMNS if c not in table.columns]
    if missing:
        raise ValueError(f"{path} is not a ttt-curve CSV: it lacks the columns {missing}")
    _check_values(table, str(path))
    return plot_curve(table, out)


_RANGES = {
    "k": (0.0, BOUNDS["k"].hi),
    "abs_rel": (0.0, ABS_REL_MAX),
    "rmse_log": (0.0, np.inf),
    "a1": (0.0, 1.0),
    "ms_per_step": (0.0, np.inf),
    "frames": (1.0, np.inf),
}
"""What each of a curve's numbers may be, finite in every case (entropies: any finite
number)."""


def _check_values(table: pd.DataFrame, where: str) -> None:
    """Refuse a curve whose k are no whole counts in 0 … ``BOUNDS["k"]``, whose frames are no
    whole counts ≥ 1, whose metrics are not finite numbers in their range or that gives one
    (task, objective, init, k) twice (NaN, k = −5, abs_rel = −1 and rmse_log = inf had been
    drawn, a repeated k drawn as a zigzag, k = 10³⁰ failed inside matplotlib, a string k been
    a raw ``int()`` error); a refused value is shown as read (``k = 'True'``, not NaN)."""
    numbers: dict[str, np.ndarray] = {}
    for col in COLUMNS[3:]:
        raw = table[col].to_numpy()
        boolean = np.array([isinstance(v, bool | np.bool_) for v in raw], bool)
        x = np.where(boolean, np.nan, pd.to_numeric(table[col], errors="coerce"))
        x = numbers[col] = np.asarray(x, dtype=float)
        lo, hi = _RANGES.get(col, (-np.inf, np.inf))
        whole_count = col in ("k", "frames")
        bad = ~(np.isfinite(x) & (x >= lo) & (x <= hi))
        if whole_count:
            bad |= x != np.round(x)
        if bad.any():
            top = "∞" if hi == np.inf else f"{hi:g}"
            kind = "whole counts" if whole_count else "finite values"
            i = np.flatnonzero(bad)[0]
            number = isinstance(raw[i], int | float | np.number) and not boolean[i]
            shown = f"{x[i]:g}" if number else repr(raw[i])  # as read: 'True', not nan
            span = f" in {lo:g} … {top}" if lo > -np.inf else " [nats]"
            raise ValueError(
                f"{where}: its k are not whole counts ≥ 0 or its metrics not finite numbers in "
                f"their ranges: {col} = {shown}; valid: {kind}{span}"
            )
    keys = pd.DataFrame({c: table[c].astype(str) for c in ("task", "objective", "init")})
    twice = np.flatnonzero(keys.assign(k=numbers["k"]).duplicated())
    if twice.size:  # drawn as a zigzag through both values
        names = ", ".join(str(v) for v in keys.iloc[twice[0]])
        raise ValueError(
            f"{where}: (task, objective, init, k) = ({names}, {numbers['k'][twice[0]]:g}) is given "
            "twice; valid: one row each"
        )


def main(argv: list[str] | None = None) -> int:
    """``python -m ut3_gym.ttt.curves CSV [CSV …]``: redraw each curve's PNG from its CSV (a
    refused file: one line on stderr and exit status 2)."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m ut3_gym.ttt.curves", description=main.__doc__)
    ap.add_argument("csv", nargs="+", help="CSV files written by `ut3-gym ttt-curve --out`")
    for csv in ap.parse_args(argv).csv:
        try:
            print(f"wrote {replot(csv)}")
        except (ValueError, OSError) as err:  # one line and exit 2, as ``ut3-gym`` reports
            # replot's errors (the CLI's ``_own_error`` is not imported: cli imports this)
            print(f"{ap.prog}: error: {' '.join(str(err).split())}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
