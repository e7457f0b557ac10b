"""``LEADERBOARD.md``: the headline setting of each entry, per task and overall."""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

import pandas as pd
from pydantic import Field

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.files import atomic_write, read_json
from ut3_gym.leaderboard.checks import check_table, finite_number
from ut3_gym.leaderboard.entries import Entry
from ut3_gym.leaderboard.hypervolume import HV_REFERENCE, sweep_hypervolume
from ut3_gym.leaderboard.statistics import paired_difference
from ut3_gym.provenance import STAMP_FILE, STAMP_FORMAT, short
from ut3_gym.tasks import get_task

STAMP_BEGIN = f"<!-- provenance: begin; the full stamp is in {STAMP_FILE} -->"
STAMP_END = "<!-- provenance: end -->"
"""The lines that bound a board's provenance header (:func:`provenance_markdown`)."""


@checked
def fmt_ci(row: pd.Series, col: str, digits: Annotated[int, Field(ge=0, le=12)] = 3) -> str:
    """``row[col]`` with its CI as ``m [lo, hi]`` (each a finite number: a ``ValueError``)."""
    names = (col, f"{col}_lo", f"{col}_hi")
    bad = [n for n in names if not (n in row and finite_number(row[n]))]
    if bad:
        raise ValueError(f"fmt_ci: {bad[0]} = {row.get(bad[0])}; valid: a finite number")
    if row[names[1]] > row[names[2]]:
        raise ValueError(
            f"fmt_ci: {names[1]} = {row[names[1]]} > {names[2]} = {row[names[2]]}; valid: lo ≤ hi"
        )
    return f"{row[col]:.{digits}f} [{row[col + '_lo']:.{digits}f}, {row[col + '_hi']:.{digits}f}]"


LAMBDA_COLUMNS = (
    ("score", 3), ("score_iqm", 3), ("regret", 4), ("abs_rel", 3), ("rmse", 2), ("a1", 3),
    ("ms_per_frame", 0), ("ttt_fraction", 2), ("return", 2),
)  # fmt: skip
"""The λ board's columns after rank, entry and setting: (column, digits)."""


def ranked_rows(
    g: pd.DataFrame, by_name: dict[str, Entry], columns: tuple[tuple[str, int], ...]
) -> list[str]:
    """Markdown rows ``| rank | entry | setting | col [lo, hi] | … |`` of ``g`` in its order;
    bounds (the oracle) are shown as ``bound``, not ranked; every row's entry is one of
    ``by_name`` (a ``ValueError``)."""
    cols = [f"{c}{end}" for c, _ in columns for end in ("", "_lo", "_hi")]
    check_table(g, ("entry", "setting", *cols), "ranked_rows")
    if unknown := sorted(set(g["entry"]) - set(by_name)):
        raise ValueError(f"ranked_rows: entries {unknown} are not among {sorted(by_name)}")
    for name, s in zip(g["entry"], g["setting"], strict=True):
        if s >= len(by_name[name].settings):  # the label had been an IndexError
            raise ValueError(
                f"ranked_rows: entry {name!r} has {len(by_name[name].settings)} settings; "
                f"setting {s} is none of them"
            )
    rows, rank = [], 0
    for _, r in g.iterrows():
        e = by_name[r["entry"]]
        rank_s = "bound" if e.bound else str(rank := rank + 1)
        cells = [rank_s, e.name, e.label(int(r["setting"]))]
        cells += [fmt_ci(r, col, digits) for col, digits in columns]
        rows.append("| " + " | ".join(cells) + " |")
    return rows


def headline_rows(entries: list[Entry], table: pd.DataFrame) -> pd.DataFrame:
    """The rows of each entry's headline setting (``table``: an aggregated or per-episode
    table, with rows and its ``entry``, ``setting``, ``task`` and ``score`` columns; a
    ``ValueError`` naming what it lacks, not pandas', otherwise)."""
    check_table(table, ("entry", "setting", "task", "score"), "headline_rows", finite=("score",))
    by_name = {e.name: e for e in entries}
    keep = [
        n in by_name and by_name[n].headline == s
        for n, s in zip(table["entry"], table["setting"], strict=True)
    ]
    return table[keep]


def task_order(g: pd.DataFrame, task: str) -> pd.DataFrame:
    """A task's rows best first: by score, or on a control task (shift ``none``, where the
    score's denominator nearly vanishes) by regret per frame."""
    if task != "overall" and get_task(task).shift == "none":
        check_table(g, ("regret",), f"task_order({task!r})")
        return g.sort_values("regret", ascending=True)
    check_table(g, ("score",), f"task_order({task!r})")
    return g.sort_values("score", ascending=False)


def comparisons(entries: list[Entry], table: pd.DataFrame, episodes: pd.DataFrame) -> pd.DataFrame:
    """Each ranked entry's headline setting (overall order) against the next-ranked and
    against the best: paired score differences with 95 % CIs and verdicts."""
    by_name = {e.name: e for e in entries}
    head = headline_rows(entries, table)
    order = head[head["task"] == "overall"].sort_values("score", ascending=False)
    ranked = [(n, int(s)) for n, s in zip(order["entry"], order["setting"], strict=True)]
    ranked = [r for r in ranked if not by_name[r[0]].bound]
    rows = []
    for i, a in enumerate(ranked):
        row: dict[str, object] = {"entry": a[0], "rank": i + 1}
        for label, b in (("next", ranked[i + 1] if i + 1 < len(ranked) else None),
                         ("best", ranked[0] if i else None)):  # fmt: skip
            if b is None:
                continue
            d, lo, hi, v = paired_difference(episodes, a, b)
            row.update({f"{label}": b[0], f"{label}_diff": d, f"{label}_lo": lo,
                        f"{label}_hi": hi, f"{label}_verdict": v})  # fmt: skip
        rows.append(row)
    return pd.DataFrame(rows)


def hypervolumes(entries: list[Entry], episodes: pd.DataFrame) -> pd.DataFrame:
    """Every entry's sweep hypervolume (:func:`sweep_hypervolume`) with its CI, best first."""
    check_table(episodes, ("entry",), "hypervolumes")
    if not {e.name for e in entries} & set(episodes["entry"]):
        raise ValueError(
            f"hypervolumes: no entry of {sorted(e.name for e in entries)[:8]} played these episodes"
        )
    rows = []
    for e in entries:
        if e.name in set(episodes["entry"]):
            hv, lo, hi, n = sweep_hypervolume(episodes, e.name)
            rows.append({"entry": e.name, "settings": n, "hv": hv, "hv_lo": lo, "hv_hi": hi})
    return pd.DataFrame(rows).sort_values("hv", ascending=False)


def _fmt(d: float, lo: float, hi: float) -> str:
    return f"{d:+.3f} [{lo:+.3f}, {hi:+.3f}]"


def comparison_table(comp: pd.DataFrame) -> list[str]:
    """Markdown lines of :func:`comparisons` (header first)."""
    if len(comp):
        check_table(comp, ("entry", "rank"), "comparison_table")
    lines = [
        "| rank | entry | vs next-ranked | Δ score [95 % CI] | verdict | vs best | Δ score "
        "[95 % CI] | verdict |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for _, r in comp.iterrows():
        cells = [str(int(r["rank"])), str(r["entry"])]
        for label in ("next", "best"):
            if isinstance(r.get(label), str):
                cells += [
                    str(r[label]),
                    _fmt(r[f"{label}_diff"], r[f"{label}_lo"], r[f"{label}_hi"]),
                    str(r[f"{label}_verdict"]),
                ]
            else:
                cells += ["-", "-", "-"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def hypervolume_table(hv: pd.DataFrame) -> list[str]:
    """Markdown lines of :func:`hypervolumes` (header first)."""
    if len(hv):
        cols = ("entry", "settings", "hv", "hv_lo", "hv_hi")
        check_table(hv, cols, "hypervolume_table", finite=cols[1:])
    return [
        "| entry | settings | hypervolume [95 % CI] |",
        "|---|---|---|",
        *(
            f"| {r['entry']} | {int(r['settings'])} | {r['hv']:.3f} [{r['hv_lo']:.3f}, "
            f"{r['hv_hi']:.3f}] |"
            for _, r in hv.iterrows()
        ),
    ]


def comparison_markdown(comp: pd.DataFrame, hv: pd.DataFrame) -> list[str]:
    """The paired-comparison and hypervolume sections."""
    rx, ry = HV_REFERENCE
    return [
        "## Paired comparisons (overall score)",
        "",
        "Every entry ran on the same streams, so entries compare per stream: the difference of",
        "overall scores (mean of per-task mean differences) with a 95 % paired stratified",
        "bootstrap CI, and the verdict at 95 % (*better*/*worse*: the CI excludes 0).",
        "",
        *comparison_table(comp),
        "",
        "## Without λ: each sweep's hypervolume",
        "",
        "Each setting of an entry's sweep is a point (abs_rel, ms per frame), means over the",
        "shifted tasks; the hypervolume is the area its front dominates below the fixed",
        f"reference point (abs_rel {rx:g}, {ry:g} ms per frame), as a fraction of that box",
        "(higher is better; 95 % CI: streams resampled within tasks).",
        "",
        *hypervolume_table(hv),
        "",
    ]


def provenance_markdown(stamp: Mapping[str, Any]) -> list[str]:
    """The board's provenance header (a
    :func:`~ut3_gym.provenance.stamp`): version and commit, checkpoint, profiles and tables,
    and in bold what differs from the shipped checkpoint and tables; between
    :data:`STAMP_BEGIN` and :data:`STAMP_END`."""
    if stamp["commit"] is None:
        made = f"ut3-gym {stamp['version']}, not run from a git checkout"
    else:
        dirty = " with uncommitted changes" if stamp["dirty"] else ""
        made = f"ut3-gym {stamp['version']}, commit `{short(stamp['commit'])}`{dirty}"
    ckpt = stamp["checkpoint"]
    ckpt_s = f"checkpoint `{short(ckpt['sha256'])}`: " + (
        "the shipped one"
        if ckpt["shipped"]
        else f"**the checkpoint differs from the shipped one** (`{short(ckpt['shipped_sha256'])}`)"
    )
    profiles = ", ".join(f"{name} `{short(d)}`" for name, d in stamp["profiles"].items())
    tables = stamp["tables"]
    n = tables["count"]
    if tables["shipped"]:
        played = f"{n} tables, the shipped set"
    else:
        where = ", ".join(f"{k}: {v}" for k, v in tables["folders"].items())
        k = len(tables["not_shipped"])
        played = f"{n} tables ({where}); **tables differ from the shipped set** ({k} of {n})"
    board = stamp.get("board", {})
    entries = []
    if "not_shipped" in board:  # the entry files and model files, against the shipped ones
        own, n = board["not_shipped"], len(board["entries"])
        entries = [
            "- entries: the shipped ones"
            if not own
            else f"- entries: **{len(own)} of {n} are not the shipped ones** ({', '.join(own)})"
        ]
    return [
        STAMP_BEGIN,
        f"- {made}",
        f"- {ckpt_s}",
        f"- device profile {profiles}",
        f"- tables `{short(tables['sha256'])}`: {played}",
        *entries,
        STAMP_END,
    ]


def without_stamp(text: str) -> str:
    """A ``LEADERBOARD.md`` without its provenance header: what two boards of the same inputs
    share across commits (the commit is in the header)."""
    pattern = re.escape(STAMP_BEGIN) + r"\n.*?" + re.escape(STAMP_END) + r"\n(\n)?"
    return re.sub(pattern, "", text, flags=re.S)


_OVERALL_SHIFTED = (
    "Regret: (R_oracle − R) per frame, in reward units. `overall` pools the shifted tasks",
    "and excludes `Clear`, the control: there the oracle barely beats never, so scores have",
    "a near-zero denominator; `Clear` is ranked by regret. The setting shown per entry is its",
)
_OVERALL_CLEAR = (
    "Regret: (R_oracle − R) per frame, in reward units. This board plays no shifted task:",
    "`overall` is the pool of the tasks it plays. The setting shown per entry is its",
)
"""The header's sentence on ``overall``: with shifted tasks, and on a board of none."""


@checked
def board_markdown(
    entries: list[Entry],
    table: pd.DataFrame,
    streaming: str = "",
    paired: tuple[pd.DataFrame, pd.DataFrame] | None = None,
    provenance: Mapping[str, Any] | None = None,
    timeline: bool = True,
    pareto: bool = True,
) -> str:
    """The board as Markdown (a function of the entries, the aggregated table, the
    comparisons and the provenance stamp only, so a rerun on unchanged inputs and commit
    writes the same bytes); ``paired``: (:func:`comparisons`, :func:`hypervolumes`);
    ``provenance``: the header of :func:`provenance_markdown` (None: none); ``timeline``:
    whether the board drew ``timeline.png`` (its task was played); ``pareto``: whether
    ``pareto.png`` lies beside it (a link to a picture never drawn had been written)."""
    where = "board_markdown: aggregate(...)'s"
    check_table(table, ("entry", "setting", "task", "score"), where, finite=("score",))
    if not entries:
        raise ValueError("board_markdown: no entries; valid: the entries the table ranks")
    if provenance is not None and (missing := {"commit", "version"} - set(provenance)):
        raise ValueError(f"board_markdown: provenance lacks {sorted(missing)}: give stamp(...)")
    by_name = {e.name: e for e in entries}
    head = headline_rows(entries, table)
    played = set(table["task"]) - {"overall"}
    shifted = any(get_task(t).shift != "none" and get_task(t).held_out is None for t in played)
    overall = _OVERALL_SHIFTED if shifted else _OVERALL_CLEAR
    lines = [
        "# ut3-gym leaderboard",
        "",
        *([*provenance_markdown(provenance), ""] if provenance is not None else []),
        "Generated by `ut3-gym leaderboard` (the shipped board: `python leaderboard/run.py`) from",
        "the tables and traces the header names. Each cell: mean over the task's test",
        "streams with a 95 % stratified-bootstrap CI. Score: (R − R_never) / (R_oracle − R_never)",
        "on the same stream (never = 0, oracle = 1); the oracle is clairvoyant (an upper bound,",
        "not ranked). IQM: the interquartile mean of the same scores (rliable's definition).",
        *overall,
        "a-priori headline setting;",
        "every setting is in `results.csv` and on the Pareto plot. Reward: −abs_rel − λ·cost_ms",
        "with each task's λ (`envs/*.toml`) and the reference device profile.",
        "",
        *(["![Pareto fronts](pareto.png)", ""] if pareto else []),
        *(["![Timeline](timeline.png)", ""] if timeline else []),
    ]
    for task in [*sorted(set(head["task"]) - {"overall"}), "overall"]:
        g = task_order(head[head["task"] == task], task)
        lines += [
            f"## {task}",
            "",
            "| rank | entry | setting | score | IQM | regret/frame | abs_rel | rmse | a1 "
            "| ms/frame | TTT fraction | return |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        lines += ranked_rows(g, by_name, LAMBDA_COLUMNS)
        lines.append("")
    if paired is not None:
        lines += comparison_markdown(*paired)
    lines += ["## Entries", ""]
    # One line each: a description's newlines would start headings of their own.
    lines += [f"- **{e.name}** (`{e.policy}`): {' '.join(e.description.split())}" for e in entries]
    text = "\n".join(lines) + "\n"
    return text + ("\n" + streaming if streaming else "")


def write_board(
    entries: list[Entry],
    table: pd.DataFrame,
    out_dir: Path,
    streaming: str = "",
    paired: tuple[pd.DataFrame, pd.DataFrame] | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``out_dir/LEADERBOARD.md`` (see :func:`board_markdown`; ``streaming``: the
    streaming board's section) atomically (a link there is replaced, never written through);
    returns its path. An existing one is replaced only in a board's folder
    (:func:`is_board_folder`): a user's file of that name is a ``FileExistsError``."""
    path = Path(out_dir) / "LEADERBOARD.md"
    if os.path.lexists(path) and not is_board_folder(Path(out_dir)):
        raise FileExistsError(
            f"{path} exists and {out_dir} is no board's folder (no board's {STAMP_FILE} "
            "beside it): write the board into another folder"
        )
    timeline, pareto = ((Path(out_dir) / name).is_file() for name in ("timeline.png", "pareto.png"))
    text = board_markdown(entries, table, streaming, paired, provenance, timeline, pareto)
    atomic_write(path, lambda f: f.write(text.encode()))
    return path


def is_board_folder(folder: Path) -> bool:
    """Whether ``folder`` holds a board's ``provenance.json`` (read with the bounded reader: a
    link to /dev/zero, a FIFO or deep nesting is no board's). Never raises."""
    try:
        mark = read_json(folder / STAMP_FILE).get("format")
        return type(mark) is int and mark == STAMP_FORMAT  # true, 1.0: no board's stamp
    except (OSError, ValueError, AttributeError):
        return False
