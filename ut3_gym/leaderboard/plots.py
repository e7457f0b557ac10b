"""The board's figures: Pareto fronts (abs_rel against cost, per task) and one stream's
timeline (what a few schedulers saw and did), drawn to be read at README width.

Every entry keeps one style on every plot: a colour of the Okabe–Ito palette (colour-blind
safe) and a marker, the pair distinct per entry; bounds (the oracle) are black stars.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.plotting import png_path, pyplot, save_png
from ut3_gym.leaderboard.entries import Entry
from ut3_gym.leaderboard.evaluation import TraceKey

OKABE_ITO = ("#E69F00", "#56B4E9", "#009E73", "#0072B2", "#D55E00", "#CC79A7", "#F0E442")
"""Okabe & Ito's colour-blind-safe palette (black is kept for bounds)."""
MARKERS = ("o", "s", "^", "D", "v", "P", "X")
TIMELINE_ENTRIES = (
    "never",
    "uniform",
    "ut3-quantile",
    "ut3-quantile-refresh",
    "learned-ppo",
    "oracle",
)
"""The entries the timeline shows when present (a few, so each line can be followed)."""
TIMELINE_COLOURS = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00")
"""Okabe–Ito colours in the order the timeline's (at most six) entries take them."""
COLUMNS = 3
"""Pareto panels per row."""


def entry_style(index: int) -> dict[str, Any]:
    """Colour and marker of the ``index``-th non-bound entry: distinct (colour, marker) pairs
    for up to 49 entries, neighbours differing in both."""
    n = len(OKABE_ITO)
    return {"color": OKABE_ITO[index % n], "marker": MARKERS[(index + index // n) % len(MARKERS)]}


def entry_styles(entries: list[Entry]) -> dict[str, dict[str, Any]]:
    """Each entry's style by name (bounds: a black star)."""
    styles: dict[str, dict[str, Any]] = {}
    i = 0
    for e in entries:
        if e.bound:
            styles[e.name] = {"color": "black", "marker": "*"}
        else:
            styles[e.name] = entry_style(i)
            i += 1
    return styles


def entry_color(index: int) -> str:
    """The colour of the ``index``-th non-bound entry (see :func:`entry_style`)."""
    return str(entry_style(index)["color"])


def _pyplot() -> Any:
    return pyplot()


def robust_top(values: np.ndarray) -> float | None:
    """An upper y-limit that keeps a few outliers from squashing a panel: 1.5 × the 80th
    percentile when the maximum exceeds twice it, else ``None`` (no clipping)."""
    v = values[np.isfinite(values)]
    if len(v) < 5:
        return None
    p80 = float(np.percentile(v, 80))
    return 1.5 * p80 if p80 > 0 and float(v.max()) > 2.0 * p80 else None


@checked
def plot_pareto(entries: list[Entry], table: pd.DataFrame, out: str | Path) -> Path:
    """abs_rel against ms per frame per task, :data:`COLUMNS` panels a row; each entry's sweep
    is one curve. Points above a clipped panel are drawn as triangles on its top edge."""
    out = png_path(out)
    if table.empty or {"entry", "setting", "task", "abs_rel", "ms_per_frame"} - set(table.columns):
        raise ValueError(f"plot_pareto: table holds no aggregate(...) rows ({len(table)} rows)")
    plt = _pyplot()
    styles = entry_styles(entries)
    task_names = [t for t in table["task"].unique() if t != "overall"]
    cols = min(COLUMNS, max(len(task_names), 1))
    rows = -(-(len(task_names) + 1) // cols)  # one more cell for the legend
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 2.9 * rows), dpi=140, squeeze=False)
    flat = list(axes.flat)
    for ax, task in zip(flat, task_names, strict=False):
        g = table[table["task"] == task]
        top = robust_top(g["abs_rel"].to_numpy(float))
        for e in entries:
            ge = g[g["entry"] == e.name].sort_values("ms_per_frame")
            if ge.empty:
                continue
            st = styles[e.name]
            kw = {"ms": 11, "ls": "none"} if e.bound else {"ms": 4.5, "lw": 1.3}
            ax.plot(ge["ms_per_frame"], ge["abs_rel"], label=e.name, **st, **kw)
            if top is not None:
                above = ge[ge["abs_rel"] > top]
                if not above.empty:
                    ax.plot(above["ms_per_frame"], np.full(len(above), top), ls="none",
                            marker="^", color=st["color"], ms=7, clip_on=False)  # fmt: skip
        if top is not None:
            ax.set_ylim(top=top)
            ax.text(0.98, 0.97, "▲ off scale", transform=ax.transAxes, ha="right", va="top",
                    fontsize=7.5, color="0.3")  # fmt: skip
        ax.set_xscale("log")
        ax.set_title(task, fontsize=10)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
    for i, ax in enumerate(flat[: len(task_names)]):
        if i % cols == 0:
            ax.set_ylabel("abs_rel", fontsize=9)
        if i >= len(task_names) - cols:
            ax.set_xlabel("ms per frame (device profile)", fontsize=9)
    legend_ax = flat[len(task_names)]
    handles, labels = flat[0].get_legend_handles_labels()
    for ax in flat[len(task_names) :]:
        ax.axis("off")
    legend_ax.legend(handles, labels, loc="center", fontsize=8.5, frameon=False, ncol=1)
    fig.tight_layout()
    return save_png(fig, out)


@checked
def plot_timeline(
    traces: Mapping[TraceKey, pd.DataFrame],
    entries: list[Entry],
    task: str,
    stream_seed: int,
    out: str | Path,
    names: tuple[str, ...] = TIMELINE_ENTRIES,
) -> Path:
    """One stream: intensity, frame entropy, keyframes (one labelled row per entry) and abs_rel
    of the entries in ``names`` that have a trace (the first six, when fewer than two have),
    each in its own colour (bounds black)."""
    out = png_path(out)
    plt = _pyplot()

    def key(e: Entry) -> TraceKey:
        return (e.name, e.headline, task, stream_seed, e.seeds[0])

    present = [e for e in entries if key(e) in traces]
    by_name = {e.name: e for e in present}
    chosen = [by_name[n] for n in names if n in by_name]
    if len(chosen) < 2:
        chosen = present[:6]
    # Colours distinct among the few shown (the Pareto plot's pairs also need the marker).
    ranked = [e for e in chosen if not e.bound]
    n = len(TIMELINE_COLOURS)
    styles = {e.name: {"color": TIMELINE_COLOURS[ranked.index(e) % n]} for e in ranked}
    styles.update({e.name: {"color": "black"} for e in chosen if e.bound})
    fig, axes = plt.subplots(
        4,
        1,
        figsize=(8, 7.2),
        dpi=130,
        sharex=True,
        gridspec_kw={"height_ratios": [0.8, 1.3, 0.25 * len(chosen) + 0.3, 1.5]},
    )
    base = traces[key(chosen[0])]
    axes[0].plot(base["frame"], base["intensity"], color="0.3")
    axes[0].set_ylabel("shift\nintensity", fontsize=9)
    for row, e in enumerate(chosen):
        tr = traces[key(e)]
        st = styles[e.name]
        axes[1].plot(tr["frame"], tr["entropy_mean_z"], color=st["color"], lw=1.2, label=e.name)
        keys = tr["frame"][tr["k"] > 0]
        axes[2].scatter(keys, np.full(len(keys), row), marker="|", color=st["color"], s=60)
        axes[3].plot(tr["frame"], tr["abs_rel"], color=st["color"], lw=1.2, label=e.name)
    axes[1].set_ylabel("frame entropy\n(z-score)", fontsize=9)
    axes[2].set_yticks(range(len(chosen)), [e.name for e in chosen], fontsize=8)
    axes[2].set_ylim(len(chosen) - 0.5, -0.5)
    axes[2].set_ylabel("keyframes", fontsize=9)
    axes[3].set_ylabel("abs_rel", fontsize=9)
    axes[3].set_xlabel("frame", fontsize=9)
    axes[1].legend(fontsize=8, ncol=3, loc="lower left", framealpha=0.9)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    fig.suptitle(f"{task} stream {stream_seed}: what each scheduler saw and did", fontsize=10)
    fig.tight_layout()
    return save_png(fig, out)
