"""The board's figures: Pareto fronts (abs_rel against cost, per task) and one stream's
timeline (what each scheduler saw and did)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ut3_gym.leaderboard.entries import Entry
from ut3_gym.leaderboard.evaluation import TraceKey


def plot_pareto(entries: list[Entry], table: pd.DataFrame, out: Path) -> Path:
    """abs_rel against ms per frame per task; each entry's sweep is one curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    task_names = [t for t in table["task"].unique() if t != "overall"]
    fig, axes = plt.subplots(
        1, len(task_names), figsize=(3.4 * len(task_names), 3.2), dpi=130, squeeze=False
    )
    for ax, task in zip(axes[0], task_names, strict=True):
        g = table[table["task"] == task]
        for n, e in enumerate(entries):
            ge = g[g["entry"] == e.name].sort_values("ms_per_frame")
            if ge.empty:
                continue
            style = {"marker": "*", "ms": 9, "ls": "none"} if e.bound else {"marker": "o", "ms": 3}
            color = entry_color(n)
            ax.plot(ge["ms_per_frame"], ge["abs_rel"], label=e.name, color=color, **style)
        ax.set_xscale("log")
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("ms per frame (device profile)", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("abs_rel")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(out)
    plt.close(fig)
    return out


def entry_color(index: int) -> tuple[float, float, float, float]:
    """The colour of the ``index``-th entry on every plot: tab20, distinct up to 20 entries
    (tab10's cycle repeats at the 11th)."""
    import matplotlib

    return matplotlib.colormaps["tab20"](index % 20)


def plot_timeline(
    traces: dict[TraceKey, pd.DataFrame],
    entries: list[Entry],
    task: str,
    stream_seed: int,
    out: Path,
) -> Path:
    """One stream: intensity, frame entropy, keyframes and abs_rel per policy (Figure 6)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    chosen = [e for e in entries if (e.name, e.headline, task, stream_seed, e.seeds[0]) in traces]
    fig, axes = plt.subplots(
        3, 1, figsize=(8, 5.5), dpi=130, sharex=True, gridspec_kw={"height_ratios": [1, 1.2, 1.6]}
    )
    base = traces[(chosen[0].name, chosen[0].headline, task, stream_seed, chosen[0].seeds[0])]
    axes[0].plot(base["frame"], base["intensity"], color="tab:blue")
    axes[0].set_ylabel("intensity s")
    for i, e in enumerate(chosen):
        tr = traces[(e.name, e.headline, task, stream_seed, e.seeds[0])]
        color = entry_color(entries.index(e))  # as on the Pareto plot
        axes[1].plot(tr["frame"], tr["entropy_mean_z"], color=color, lw=1, label=e.name)
        keys = tr["frame"][tr["k"] > 0]
        axes[1].scatter(keys, np.full(len(keys), -1.5 - 0.5 * i), marker="|", color=color, s=25)
        axes[2].plot(tr["frame"], tr["abs_rel"], color=color, lw=1, label=e.name)
    axes[1].set_ylabel("entropy (z) / keyframes")
    axes[2].set_ylabel("abs_rel")
    axes[2].set_xlabel("frame")
    axes[2].legend(fontsize=6, ncol=3)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"{task} stream {stream_seed}: what each scheduler saw and did", fontsize=9)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out
