"""The clocks' board: a section per clock beyond λ and latest-output (asynchronous
adaptation, deadline misses, the budgets; one :data:`~ut3_gym.envs.protocols.PROTOCOLS` record
each), then one rank table across every protocol with Kendall's τ between each pair and the
pairs of entries whose order flips.

Each section has the statistics of the λ and streaming sections: per task and ``overall``
(the seen shifted tasks), means with 95 % stratified-bootstrap CIs, the IQM of the score, and
paired verdicts against the next-ranked entry and the best.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import pandas as pd

from ut3_gym.envs.protocols import Protocol, board_protocols
from ut3_gym.leaderboard.entries import Entry
from ut3_gym.leaderboard.evaluation import Streams, evaluate
from ut3_gym.leaderboard.report import (
    comparison_table,
    comparisons,
    headline_rows,
    ranked_rows,
    task_order,
)
from ut3_gym.leaderboard.statistics import aggregate, kendall_tau

OWN_SECTIONS = ("lambda", "streaming")
"""Protocols whose board sections are written elsewhere (the λ board, the streaming board)."""


def clock_protocols() -> list[Protocol]:
    """The board protocols with a section here, in registration order."""
    return [p for p in board_protocols() if p.name not in OWN_SECTIONS]


def clock_tables(
    entries: list[Entry],
    task_names: list[str] | None = None,
    engine: str = "local",
    workers: int = 1,
    progress: bool = True,
    streams: Streams | None = None,
    length: int | None = None,
    cache_dir: str | Path | None = None,
    read_only: tuple[str | Path, ...] | None = None,
) -> dict[str, tuple[pd.DataFrame, pd.DataFrame]]:
    """Per clock: (aggregated table, episodes), each with a ``protocol`` column."""
    out = {}
    for p in clock_protocols():
        eps, _ = evaluate(
            entries, task_names, engine, workers, progress, cache_dir=cache_dir,
            read_only=read_only, protocol=p.name, streams=streams, length=length,
        )  # fmt: skip
        columns = tuple(c for c, _ in p.columns)
        if "return" not in columns:
            columns = (*columns, "return")
        table = aggregate(eps, columns=columns)
        table.insert(0, "protocol", p.name)
        eps.insert(0, "protocol", p.name)
        out[p.name] = (table, eps)
    return out


def clock_markdown(
    entries: list[Entry], p: Protocol, table: pd.DataFrame, episodes: pd.DataFrame
) -> str:
    """One clock's section of ``LEADERBOARD.md``: overall and per task, then its paired
    verdicts."""
    by_name = {e.name: e for e in entries}
    head = headline_rows(entries, table)
    titles = {"score_iqm": "IQM", "regret": "regret/frame", "ttt_fraction": "TTT fraction"}
    names = [titles.get(c, c.replace("_", " ")) for c, _ in p.columns]
    lines = [f"# {p.section.capitalize()}", "", p.about, ""]
    for task in ["overall", *sorted(set(head["task"]) - {"overall"})]:
        g = task_order(head[head["task"] == task], task)
        lines += [
            f"## {p.section.capitalize()}: {task}",
            "",
            "| rank | entry | setting | " + " | ".join(names) + " |",
            "|---|---|---|" + "---|" * len(names),
            *ranked_rows(g, by_name, p.columns),
            "",
        ]
    lines += [
        f"## {p.section.capitalize()}: paired verdicts (overall)",
        "",
        *comparison_table(comparisons(entries, table, episodes)),
        "",
    ]
    return "\n".join(lines) + "\n"


def cross_ranks(
    entries: list[Entry], tables: dict[str, pd.DataFrame]
) -> tuple[pd.DataFrame, pd.DataFrame, list[tuple[str, str, str, str]]]:
    """(ranks, τ, flips): each ranked entry's overall rank under each protocol (``tables``:
    column label → that protocol's aggregated table, headline settings, by score); Kendall's τ
    between every pair of columns; and every (column a, column b, entry x, entry y) where x
    ranks above y under a and below under b."""
    if not tables:
        raise ValueError("cross_ranks: no tables; valid: protocol label → aggregated table")
    ranks: dict[str, pd.Series] = {}
    bounds = {e.name for e in entries if e.bound}
    for label, table in tables.items():
        head = headline_rows(entries, table)
        head = head[(head["task"] == "overall") & ~head["entry"].isin(bounds)]
        ranks[label] = head.set_index("entry")["score"].rank(ascending=False, method="min")
    out = pd.DataFrame(ranks)
    out = out.sort_values(out.columns[0])
    cols = list(out.columns)
    tau = pd.DataFrame(index=cols, columns=cols, dtype=float)
    flips = []
    for a, b in itertools.product(cols, cols):
        if a == b:
            tau.loc[a, b] = 1.0
            continue
        both = out[[a, b]].dropna()
        tau.loc[a, b] = kendall_tau(list(both[a]), list(both[b]))
        if cols.index(a) < cols.index(b):
            for x, y in itertools.combinations(both.index, 2):
                if (both.at[x, a] - both.at[y, a]) * (both.at[x, b] - both.at[y, b]) < 0:
                    first, second = (x, y) if both.at[x, a] < both.at[y, a] else (y, x)
                    flips.append((a, b, first, second))
    return out, tau, flips


def cross_markdown(
    ranks: pd.DataFrame, tau: pd.DataFrame, flips: list[tuple[str, str, str, str]]
) -> str:
    """The cross-protocol rank table, the τ matrix and the flipped pairs."""
    cols = list(ranks.columns)
    lines = [
        "# Ranks across every protocol",
        "",
        "Each ranked entry's overall rank (headline setting, by normalized score against that",
        "protocol's own oracle) under every clock; Kendall's τ between every pair of columns;",
        "then, per pair of clocks, the pairs of entries whose order flips (the first ranks",
        "above the second under the first clock, below under the second).",
        "",
        "| entry | " + " | ".join(cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for name, row in ranks.iterrows():
        lines.append(
            f"| {name} | " + " | ".join("—" if pd.isna(v) else str(int(v)) for v in row) + " |"
        )
    lines += [
        "",
        "Kendall's τ:",
        "",
        "| | " + " | ".join(cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for a in cols:
        lines.append(f"| {a} | " + " | ".join(f"{tau.at[a, b]:.2f}" for b in cols) + " |")
    lines += ["", "Flipped pairs (above under the first clock → below under the second):", ""]
    by_pair: dict[tuple[str, str], list[str]] = {}
    for a, b, x, y in flips:
        by_pair.setdefault((a, b), []).append(f"{x} > {y}")
    for (a, b), pairs in by_pair.items():
        lines.append(f"- {a} → {b} ({len(pairs)}): " + "; ".join(pairs))
    if not by_pair:
        lines.append("- none")
    return "\n".join(lines) + "\n"


__all__ = [
    "clock_markdown",
    "clock_protocols",
    "clock_tables",
    "cross_markdown",
    "cross_ranks",
]
