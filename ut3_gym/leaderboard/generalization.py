"""The board's generalization section: does a scheduler generalize to a shift it never saw?

Per protocol and headline entry: the normalized score on the seen drift tasks (the shifted
tasks schedulers train, tune and calibrate on) and on the held-out tasks (test-only shifts:
:attr:`~ut3_gym.tasks.TaskSpec.held_out`), near and far apart, each with a 95 %
stratified-bootstrap CI; the generalization gap (seen − held-out) with its CI (the two groups
resampled independently, streams within tasks); paired verdicts on the held-out tasks for the
questions fixed before any held-out figure was read (the learned scheduler against the best
heuristic, the best quantile variant against uniform; "best" by the seen score); and the
rank table seen vs held-out with Kendall's τ. The oracle (1) and never (0) are the
references, as elsewhere.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ut3_gym.leaderboard.checks import check_table
from ut3_gym.leaderboard.entries import Entry
from ut3_gym.leaderboard.statistics import (
    bootstrap_means,
    kendall_tau,
    paired_difference,
    stratified_bootstrap_ci,
)
from ut3_gym.tasks import get_task

GROUPS = ("seen", "held-out near", "held-out far", "held-out")
"""The task groups scored apart."""


def task_group(task: str) -> tuple[str, ...]:
    """The :data:`GROUPS` a task counts in (none for a control task)."""
    spec = get_task(task)
    if spec.held_out is None:
        return ("seen",) if spec.shift != "none" else ()
    return (f"held-out {spec.held_out}", "held-out")


_EPISODE_COLUMNS = ("entry", "setting", "task", "stream_seed", "score", "protocol")
"""The per-episode columns the generalization section reads."""


def _headline(entries: list[Entry], episodes: pd.DataFrame) -> pd.DataFrame:
    check_table(episodes, _EPISODE_COLUMNS, "generalization: episodes", finite=("score",))
    keep = {(e.name, e.headline) for e in entries}
    mask = [
        (n, int(s)) in keep for n, s in zip(episodes["entry"], episodes["setting"], strict=True)
    ]
    return episodes[mask]


def generalization_table(entries: list[Entry], episodes: pd.DataFrame) -> pd.DataFrame:
    """One row per (protocol, entry): score [lo, hi] per group and the gap [lo, hi].
    ``episodes``: every protocol's per-episode rows with a ``protocol`` column and ``score``."""
    rows = []
    head = _headline(entries, episodes)
    head = head.assign(group=[task_group(t) for t in head["task"]])
    for (protocol, name), g in head.groupby(["protocol", "entry"], sort=False):
        # Policy seeds averaged per stream first (a stream is one observation).
        per = g.groupby(["task", "stream_seed"], sort=False)["score"].mean().reset_index()
        per["group"] = [task_group(t) for t in per["task"]]
        row: dict[str, object] = {"protocol": protocol, "entry": name}
        boots = {}
        for group in GROUPS:
            sel = per[[group in gs for gs in per["group"]]]
            if sel.empty:
                continue
            values, strata = sel["score"].to_numpy(float), sel["task"].to_numpy()
            point, lo, hi = stratified_bootstrap_ci(values, strata)
            row.update({group: point, f"{group}_lo": lo, f"{group}_hi": hi})
            _, replicates = bootstrap_means(values, strata, seed=1 + GROUPS.index(group))
            boots[group] = (point, replicates)
        if "seen" in boots and "held-out" in boots:
            gap = boots["seen"][1] - boots["held-out"][1]
            lo, hi = np.percentile(gap, [2.5, 97.5])
            row.update(gap=boots["seen"][0] - boots["held-out"][0], gap_lo=lo, gap_hi=hi)
        rows.append(row)
    return pd.DataFrame(rows)


def held_out_verdicts(entries: list[Entry], episodes: pd.DataFrame) -> list[dict[str, object]]:
    """The a-priori questions on the held-out tasks, per protocol: learned vs the best
    heuristic and the best quantile variant vs uniform ("best": by the seen score)."""
    out = []
    by_name = {e.name: e for e in entries}
    check_table(episodes, _EPISODE_COLUMNS, "held_out_verdicts: episodes")
    for protocol, eps in episodes.groupby("protocol", sort=False):
        held = sorted({t for t in eps["task"] if "held-out" in task_group(t)})
        seen = sorted({t for t in eps["task"] if "seen" in task_group(t)})
        if not held or not seen:
            continue
        present = set(eps["entry"])

        ranked = [e for e in entries if e.name in present and not e.bound and e.name != "never"]
        learned = [e.name for e in ranked if e.policy == "sb3"]
        heuristics = [e.name for e in ranked if e.policy != "sb3"]
        quantiles = [e.name for e in ranked if e.policy == "quantile"]
        pairs: list[tuple[str | None, str | None]] = [
            (n, _seen_best(eps, heuristics, by_name, seen)) for n in learned
        ]
        if "uniform" in present:
            pairs.append((_seen_best(eps, quantiles, by_name, seen), "uniform"))
        for a, b in pairs:
            if a is None or b is None or a == b:
                continue
            d, lo, hi, v = paired_difference(
                eps, (a, by_name[a].headline), (b, by_name[b].headline), tasks=held
            )
            out.append({"protocol": protocol, "a": a, "b": b, "diff": d, "lo": lo, "hi": hi,
                        "verdict": v})  # fmt: skip
    return out


def _seen_best(
    eps: pd.DataFrame, names: list[str], by_name: dict[str, Entry], seen: list[str]
) -> str | None:
    """The entry of ``names`` whose headline setting scores best on the ``seen`` tasks."""
    scores = {}
    for n in names:
        sel = eps[(eps["entry"] == n) & (eps["setting"] == by_name[n].headline)]
        scores[n] = sel[sel["task"].isin(seen)]["score"].mean()
    return max(scores, key=lambda n: scores[n]) if scores else None


def generalization_markdown(
    entries: list[Entry], table: pd.DataFrame, verdicts: list[dict[str, object]]
) -> str:
    """The generalization section of ``LEADERBOARD.md``."""
    check_table(table, ("protocol", "entry"), "generalization_markdown")
    lines = [
        "# Generalization to held-out shifts",
        "",
        "Normalized scores on the seen drift tasks (those schedulers train, tune and calibrate",
        "on) and on the held-out tasks, which no entry ever trained on: near (a seen mechanism",
        "with new parameters) and far (a new mechanism). Gap: seen − held-out, both groups",
        "resampled independently (95 % CI). Verdicts: paired on the held-out streams, for",
        'questions fixed before any held-out figure was read; "best" means best on the seen',
        "tasks. Oracle = 1 and never = 0 by construction on every task.",
        "",
    ]
    for protocol, g in table.groupby("protocol", sort=False):
        lines += [
            f"## {protocol}",
            "",
            "| entry | seen | held-out near | held-out far | held-out | gap (seen − held-out) |",
            "|---|---|---|---|---|---|",
        ]
        g = g.sort_values("seen", ascending=False)
        for _, r in g.iterrows():
            cells = [_cell(r, c) for c in (*GROUPS, "gap")]
            lines.append(f"| {r['entry']} | " + " | ".join(cells) + " |")
        bounds = {e.name for e in entries if e.bound} | {"never"}
        ranked = g[~g["entry"].isin(bounds)].dropna(subset=["seen", "held-out"])
        tau = kendall_tau(list(ranked["seen"]), list(ranked["held-out"]))
        seen_rank = ranked["seen"].rank(ascending=False, method="min")
        held_rank = ranked["held-out"].rank(ascending=False, method="min")
        lines += ["", f"Ranks seen → held-out (Kendall's τ = {tau:.2f}): " + "; ".join(
            f"{n} {int(a)} → {int(b)}"
            for n, a, b in zip(ranked["entry"], seen_rank, held_rank, strict=True)
        ), ""]  # fmt: skip
        for v in [v for v in verdicts if v["protocol"] == protocol]:
            lines.append(
                f"- held-out: **{v['a']}** vs **{v['b']}**: Δ score {v['diff']:+.3f} "
                f"[{v['lo']:+.3f}, {v['hi']:+.3f}], {v['verdict']}"
            )
        lines.append("")
    return "\n".join(lines) + "\n"


def _cell(row: pd.Series, col: str) -> str:
    if col not in row or pd.isna(row[col]):
        return "—"
    return f"{row[col]:.3f} [{row[col + '_lo']:.3f}, {row[col + '_hi']:.3f}]"


__all__ = [
    "GROUPS",
    "generalization_markdown",
    "generalization_table",
    "held_out_verdicts",
    "task_group",
]
