"""The streaming board: every table-playable entry on ``UT3StreamRT`` at speed 1 and 4, its
normalized score against the streaming oracle, the rank table (λ protocol vs streaming, with
Kendall's τ) and a timeline of one stream under streaming.

Per episode (:func:`~ut3_gym.leaderboard.statistics.summarize_streaming`): abs_rel and a1 of
every frame as scored at its deadline, the mean lag [frames], the fraction of frames dropped,
the fraction of processed frames adapted on, device time per frame and the return; the score is
(R − R_never) / (R_oracle − R_never) on the same stream and speed.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd

from ut3_gym._internal.plotting import pyplot, save_png
from ut3_gym.envs.registration import rt_env_id
from ut3_gym.leaderboard.entries import Entry, entry_policy
from ut3_gym.leaderboard.evaluation import Streams, evaluate
from ut3_gym.leaderboard.plots import TIMELINE_COLOURS
from ut3_gym.leaderboard.report import headline_rows, ranked_rows, task_order
from ut3_gym.leaderboard.statistics import STREAMING_SUMMARY, aggregate, kendall_tau

SPEEDS = (1.0, 4.0)
"""Device speed-ups the streaming board runs at (1: the reference profile)."""
STREAMING_COLUMNS = (
    ("score", 3), ("score_iqm", 3), ("regret", 4), ("abs_rel", 3), ("a1", 3), ("lag", 2),
    ("dropped_fraction", 2), ("ttt_fraction", 2),
)  # fmt: skip
"""The streaming board's columns after rank, entry and setting: (column, digits)."""
TIMELINE_ENTRIES = ("never", "always", "ut3-quantile-refresh", "learned-ppo", "oracle")
"""Entries the streaming timeline shows, when present."""


def streaming_table(
    entries: list[Entry],
    task_names: list[str] | None = None,
    engine: str = "local",
    workers: int = 1,
    progress: bool = True,
    speeds: tuple[float, ...] = SPEEDS,
    streams: Streams | None = None,
    length: int | None = None,
    cache_dir: str | Path | None = None,
    read_only: tuple[str | Path, ...] | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(aggregated table, episodes) of the streaming board, a ``speed`` column in each
    (``streams``, ``length``: other streams than the test split's). The streaming oracle's
    decisions are cached in ``cache_dir`` and read from there or ``read_only`` (see
    :func:`~ut3_gym.leaderboard.evaluation.evaluate`)."""
    if not speeds:
        raise ValueError("streaming_table: speeds = (); valid: one clock speed or more")
    tables, episodes = [], []
    for speed in speeds:
        eps, _ = evaluate(
            entries,
            task_names,
            engine,
            workers,
            progress,
            cache_dir=cache_dir,
            read_only=read_only,
            protocol="streaming",
            speed=speed,
            streams=streams,
            length=length,
        )
        table = aggregate(eps, columns=STREAMING_SUMMARY)
        table.insert(0, "speed", speed)
        eps.insert(0, "speed", speed)
        tables.append(table)
        episodes.append(eps)
    return pd.concat(tables, ignore_index=True), pd.concat(episodes, ignore_index=True)


def _headline(entries: list[Entry], table: pd.DataFrame) -> pd.DataFrame:
    """The ranked entries' headline rows (bounds left out)."""
    bounds = {e.name for e in entries if e.bound}
    head = headline_rows(entries, table)
    return head[~head["entry"].isin(bounds)]


def rank_table(
    entries: list[Entry], lam_table: pd.DataFrame, stream_table: pd.DataFrame
) -> tuple[pd.DataFrame, dict[str, float]]:
    """Each ranked entry's overall rank (its headline setting, by score) under the λ protocol
    and under streaming at each speed; and Kendall's τ between the rankings (entries present
    in both)."""
    ranks: dict[str, pd.Series] = {}
    lam = _headline(entries, lam_table)
    lam = lam[lam["task"] == "overall"].set_index("entry")["score"]
    ranks["λ protocol"] = lam.rank(ascending=False, method="min")
    for speed in sorted(set(stream_table["speed"])):
        st = _headline(entries, stream_table[stream_table["speed"] == speed])
        st = st[st["task"] == "overall"].set_index("entry")["score"]
        ranks[f"streaming ×{speed:g}"] = st.rank(ascending=False, method="min")
    out = pd.DataFrame(ranks)
    cols = list(out.columns)
    out = out.sort_values(cols[min(1, len(cols) - 1)])
    taus: dict[str, float] = {}
    for a, b in [(cols[0], c) for c in cols[1:]] + list(itertools.pairwise(cols[1:])):
        both = out[[a, b]].dropna()
        taus[f"{a} vs {b}"] = kendall_tau(list(both[a]), list(both[b]))
    return out, taus


def streaming_markdown(
    entries: list[Entry], table: pd.DataFrame, ranks: pd.DataFrame, taus: dict[str, float]
) -> str:
    """The streaming section of ``LEADERBOARD.md``."""
    by_name = {e.name: e for e in entries}
    lines = [
        "# Streaming protocol",
        "",
        "`UT3StreamRT-<Task>-v0`: frames arrive at 10 fps while the device works; each frame is",
        "scored at its deadline with the latest published depth (of an earlier frame when the",
        "device is busy), so compute costs staleness and dropped frames instead of a λ. Score:",
        "(R − R_never) / (R_oracle − R_never) against the streaming oracle (exact DP). ×4: a",
        "device four times faster than the reference profile. Warm-init entries have no table",
        "and are not on this board. lag: mean frames between a scored frame and the frame its",
        "depth came from; dropped: fraction of frames never processed; TTT fraction: of",
        "processed frames.",
        "",
        "![Streaming timeline](streaming_timeline.png)",
        "",
        "## Ranks: λ protocol vs streaming (overall, headline settings)",
        "",
        "| entry | " + " | ".join(ranks.columns) + " |",
        "|---|" + "---|" * len(ranks.columns),
    ]
    for name, row in ranks.iterrows():
        cells = ["—" if pd.isna(v) else str(int(v)) for v in row]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "Kendall's τ: " + "; ".join(f"{k}: {v:.2f}" for k, v in taus.items()), ""]
    head = headline_rows(entries, table)
    for speed in sorted(set(head["speed"])):
        hs = head[head["speed"] == speed]
        for task in ["overall", *sorted(set(hs["task"]) - {"overall"})]:
            g = task_order(hs[hs["task"] == task], task)
            lines += [
                f"## Streaming ×{speed:g}: {task}",
                "",
                "| rank | entry | setting | score | IQM | regret/frame | abs_rel | a1 | lag "
                "| dropped | TTT fraction |",
                "|---|---|---|---|---|---|---|---|---|---|---|",
            ]
            lines += ranked_rows(g, by_name, STREAMING_COLUMNS)
            lines.append("")
    return "\n".join(lines) + "\n"


def frame_record(entry: Entry, task: str, stream_seed: int, speed: float) -> pd.DataFrame:
    """One streaming episode of ``entry``'s headline setting, one row per *frame*: its abs_rel
    as scored, its lag and what was done on it (``dropped``, ``skip``, ``ttt-k``, ``reset``)."""
    policy = entry_policy(entry.policy, entry.settings[entry.headline], entry.folder)
    env = gym.make(rt_env_id(task), split="test", backend="table", speed=speed)
    obs, info = env.reset(seed=entry.seeds[0], options={"stream_seed": stream_seed})
    if hasattr(policy, "reset"):
        policy.reset(env, entry.seeds[0])
    u: Any = env.unwrapped
    T = u.length
    abs_rel, lag, action = np.full(T, np.nan), np.full(T, np.nan), ["dropped"] * T
    done = False
    while not done:
        a = int(policy.act(obs, info))
        obs, _, done, _, info = env.step(a)
        action[info["frame"]] = u.action_meanings[a]
        abs_rel[info["scored"]] = info["scored_abs_rel"]
        lag[info["scored"]] = info["lags"]
    env.close()
    return pd.DataFrame({"frame": np.arange(T), "abs_rel": abs_rel, "lag": lag, "action": action})


def plot_streaming_timeline(
    entries: list[Entry], task: str, stream_seed: int, speed: float, path: Path
) -> Path:
    """One stream under streaming, a panel per chosen entry: each frame's abs_rel as scored
    and its lag, and which frames were processed (skip, TTT, reset) or dropped."""
    plt = pyplot()

    by_name = {e.name: e for e in entries}
    chosen = [by_name[n] for n in TIMELINE_ENTRIES if n in by_name]
    records = [frame_record(e, task, stream_seed, speed) for e in chosen]
    top = max(0.5, max(float(np.nanmax(r["abs_rel"])) for r in records) * 1.05)
    fig, axes = plt.subplots(len(chosen), 1, figsize=(8, 1.5 * len(chosen) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    for n, (ax, e, rec) in enumerate(zip(axes, chosen, records, strict=True)):
        colour = "black" if e.bound else TIMELINE_COLOURS[n % len(TIMELINE_COLOURS)]
        ax.plot(rec["frame"], rec["abs_rel"], color=colour, lw=1.4, label="abs_rel as scored")
        ax.set_ylabel("abs_rel")
        ax.set_ylim(0, top)
        lag_ax = ax.twinx()
        lag_ax.step(rec["frame"], rec["lag"], where="mid", color="0.5", lw=0.8, label="lag")
        lag_ax.set_ylim(0, 8)
        lag_ax.set_ylabel("lag [frames]", color="0.4", fontsize=8)
        marks = {"dropped": ("|", "0.8"), "skip": ("|", "0.3"), "reset": ("x", "#D55E00")}
        for frame, a in zip(rec["frame"], rec["action"], strict=True):
            marker, c = marks.get(a, ("^", "black"))
            ax.plot(frame, 0.01, marker, color=c, ms=5)
        ttt = int(rec["action"].str.startswith("ttt").sum())
        dropped = int((rec["action"] == "dropped").sum())
        ax.set_title(
            f"{e.name} ({e.label(e.headline)}): abs_rel {np.nanmean(rec['abs_rel']):.3f}, "
            f"{ttt} TTT, {dropped} dropped",
            fontsize=9,
            loc="left",
        )
    axes[-1].set_xlabel(
        f"frame ({task} test stream {stream_seed}, speed ×{speed:g}; ticks: ▲ TTT, | skip, "
        "grey | dropped, x reset)"
    )
    fig.tight_layout()
    return save_png(fig, path, dpi=100)
