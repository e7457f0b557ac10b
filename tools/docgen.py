"""Fill the generated sections of ``docs/RESULTS.md`` and ``README.md`` from the committed CSVs.

A generated section is the text between two markers::

    <!-- begin generated: NAME -->
    ...
    <!-- end generated: NAME -->

and ``NAME`` is one of :data:`SECTIONS`, each a table written from one CSV of the repository
(``docs/*.csv``, ``leaderboard/results.csv``) and, for the board, the entries' headline settings
in ``policies/*.toml``. Nothing is measured here: a section changes only when its CSV does, and
``tests/test_docgen.py`` checks that the committed documents equal what this module writes, so
the figures in the prose tables cannot drift from the data.

Usage: ``python -m tools.docgen`` rewrites the documents in place; ``--check`` only reports
(exit status 1) the documents that differ.

>>> fill("a\\n<!-- begin generated: x -->\\nold\\n<!-- end generated: x -->\\nb\\n",
...      {"x": lambda: "new"})
'a\\n<!-- begin generated: x -->\\nnew\\n<!-- end generated: x -->\\nb\\n'
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable, Mapping
from pathlib import Path

import pandas as pd

from ut3_gym._internal.files import read_toml
from ut3_gym._internal.paths import REPOSITORY

ROOT = REPOSITORY
"""The working tree (the committed CSVs and documents are not part of an installed wheel)."""
DOCUMENTS = ("docs/RESULTS.md", "README.md", "docs/RELIABILITY.md")
_MARKER = re.compile(
    r"(<!-- begin generated: (?P<name>[\w-]+) -->\n)(?P<body>.*?)"
    r"(<!-- end generated: (?P=name) -->)",
    flags=re.S,
)


def _pct(x: float, digits: int = 1) -> str:
    """A signed percentage with a typographic minus: ``+0.3 %``, ``−12.8 %``."""
    s = f"{x:+.{digits}f}"
    return s.replace("-", "−") + " %"


def _ci(row: pd.Series, col: str, digits: int) -> str:
    return f"{row[col]:.{digits}f} [{row[col + '_lo']:.{digits}f}, {row[col + '_hi']:.{digits}f}]"


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def source_table(df: pd.DataFrame) -> str:
    """Table 1 from ``docs/source.csv`` (``ut3-gym eval-source``)."""
    digits = {"rmse": 2}
    cols = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"]
    cols += ["entropy_mean", "entropy_auroc"]
    rows = []
    for _, r in df.iterrows():
        cells = [str(r["task"])]
        for c in cols:
            cells.append("" if pd.isna(r[c]) else f"{r[c]:.{digits.get(c, 3)}f}")
        rows.append([*cells, str(int(r["frames"]))])
    return _table(["task", *cols, "frames"], rows)


def ttt_targets_table(df: pd.DataFrame) -> str:
    """TTT on every frame against the source, from ``docs/ttt_targets.csv``.

    Bold: the best k of a task where TTT helps at all.
    """
    ks = sorted(int(k) for k in df["k"].unique() if k > 0)
    rows = []
    for task, g in df.groupby("task", sort=False):
        by_k = g.set_index("k")
        adapted = by_k.loc[ks]
        best = int(adapted["abs_rel"].idxmin()) if adapted["change_%"].min() < 0 else None
        cells = [str(task), f"{by_k.loc[0, 'abs_rel']:.4f}"]
        for k in ks:
            c = f"{by_k.loc[k, 'abs_rel']:.4f} ({_pct(by_k.loc[k, 'change_%'])})"
            cells.append(f"**{c}**" if k == best else c)
        rows.append(cells)
    k_max = ks[-1]
    after = df[df["k"] == k_max]
    entropy = ", ".join(
        f"{r.task} {r.entropy_before:.3f} → {r.entropy_after:.3f}" for r in after.itertuples()
    )
    return (
        _table(["task", "source", *(f"k = {k}" for k in ks)], rows)
        + f"\n\nMean frame entropy [nats] before → after (k = {k_max}): {entropy}."
    )


_BN = {"None": "frozen (eval)"}
_PARAMS = {"all": "all", "norm": "BatchNorm affine only"}


def ttt_sweep_table(df: pd.DataFrame) -> str:
    """The optimizer / BatchNorm grid from ``docs/ttt_sweep.csv`` (``benchmarks/ttt_sweep.py``).

    Rows grouped by learning rate, in the grid's order within one; cells: change of abs_rel
    against the source at k = 16.
    """
    bn = df["bn_momentum"]
    df = df.assign(bn_momentum=bn.astype(object).where(bn.notna(), "None").astype(str))
    task_order = [t for t in ("Clear", "Foggy", "Night", "Rainy") if t in set(df["task"])]
    task_order += [t for t in df["task"].unique() if t not in task_order]
    settings = df[["lr", "bn_momentum", "params"]].drop_duplicates()
    settings = settings.sort_values("lr", kind="stable")
    rows = []
    for s in settings.itertuples(index=False):
        g = df[(df.lr == s.lr) & (df.bn_momentum == s.bn_momentum) & (df.params == s.params)]
        change = g.set_index("task")["change_%"]
        rows.append(
            [
                f"{s.lr:.0e}".replace("e-0", "e-"),
                _BN.get(s.bn_momentum, f"train, momentum {s.bn_momentum}"),
                _PARAMS.get(str(s.params), str(s.params)),
                *(_pct(change[t]) for t in task_order),
            ]
        )
    return _table(["lr", "BatchNorm during TTT", "params", *task_order], rows)


def _headlines(policies: Path) -> dict[str, tuple[int, bool]]:
    """Entry name → (headline setting index, is a bound) from the entries' TOML files."""
    out = {}
    for path in sorted(policies.glob("*.toml")):
        raw = read_toml(path)
        out[str(raw["name"])] = (int(raw.get("headline", 0)), bool(raw.get("bound", False)))
    return out


def _label(params: str) -> str:
    return ", ".join(f"{k}={v}" for k, v in json.loads(params).items()) or "-"


def _overall(results: pd.DataFrame) -> pd.DataFrame:
    return results[results["task"] == "overall"].reset_index(drop=True)


def board_overall_table(results: pd.DataFrame, headlines: Mapping[str, tuple[int, bool]]) -> str:
    """Each entry's headline setting plus the best of its sweep, overall (pooled shifted tasks).

    Entries ordered by their best overall score; CIs as in ``leaderboard/results.csv``.
    """
    o = _overall(results)
    best_score = o.groupby("entry", sort=False)["score"].max()
    order = best_score.sort_values(ascending=False, kind="stable").index
    rows = []
    for name in order:
        g = o[o["entry"] == name]
        head = g[g["setting"] == headlines[name][0]]
        best = g.loc[[g["score"].idxmax()]]
        shown = head if head.index[0] == best.index[0] else pd.concat([head, best])
        for _, r in shown.iterrows():
            rows.append(
                [
                    str(name),
                    _label(str(r["params"])),
                    _ci(r, "score", 3),
                    _ci(r, "abs_rel", 3),
                    _ci(r, "ms_per_frame", 0),
                    _ci(r, "ttt_fraction", 2),
                ]
            )
    return _table(["entry", "setting", "score", "abs_rel", "ms/frame", "TTT fraction"], rows)


def board_headline_table(results: pd.DataFrame, headlines: Mapping[str, tuple[int, bool]]) -> str:
    """The board's overall ranking of each entry's a-priori headline setting (bounds unranked)."""
    o = _overall(results)
    keep = [headlines[n][0] == s for n, s in zip(o["entry"], o["setting"], strict=True)]
    head = o[keep].sort_values("score", ascending=False, kind="stable")
    rows, rank = [], 0
    for _, r in head.iterrows():
        bound = headlines[str(r["entry"])][1]
        rank_s = "bound" if bound else str(rank := rank + 1)
        rows.append(
            [
                rank_s,
                str(r["entry"]),
                _label(str(r["params"])),
                f"{r['score']:.3f}",
                f"{r['abs_rel']:.3f}",
                f"{r['ms_per_frame']:.0f}",
                f"{r['ttt_fraction']:.2f}",
            ]
        )
    header = ["rank", "entry", "headline setting", "score", "abs_rel", "ms/frame", "TTT fraction"]
    return _table(header, rows)


def streaming_overall_table(
    streaming: pd.DataFrame, headlines: Mapping[str, tuple[int, bool]]
) -> str:
    """The streaming board overall (pooled shifted tasks), each entry's headline setting, at
    every speed, with 95 % CIs (``leaderboard/streaming.csv``)."""
    o = _overall(streaming)
    keep = [headlines[n][0] == s for n, s in zip(o["entry"], o["setting"], strict=True)]
    rows = []
    for speed, g in o[keep].groupby("speed", sort=True):
        for _, r in g.sort_values("score", ascending=False, kind="stable").iterrows():
            rows.append(
                [
                    f"×{speed:g}",
                    str(r["entry"]),
                    _label(str(r["params"])),
                    _ci(r, "score", 3),
                    _ci(r, "abs_rel", 3),
                    _ci(r, "lag", 2),
                    _ci(r, "dropped_fraction", 2),
                    _ci(r, "ttt_fraction", 2),
                ]
            )
    header = ["speed", "entry", "setting", "score", "abs_rel", "lag", "dropped", "TTT fraction"]
    return _table(header, rows)


def ranks_table(ranks: pd.DataFrame) -> str:
    """Each entry's overall rank under the λ protocol and under streaming (``ranks.csv``)."""
    cols = [c for c in ranks.columns if c != "entry"]
    rows = [
        [str(r["entry"]), *("—" if pd.isna(r[c]) else f"{r[c]:.0f}" for c in cols)]
        for _, r in ranks.iterrows()
    ]
    return _table(["entry", *cols], rows)


def paired_table(comp: pd.DataFrame) -> str:
    """Each ranked entry against the next-ranked and the best (``leaderboard/comparisons.csv``),
    as on the board."""
    from ut3_gym.leaderboard.report import comparison_table

    return "\n".join(comparison_table(comp))


def hypervolume_table(hv: pd.DataFrame) -> str:
    """Each entry's sweep hypervolume with its 95 % CI (``leaderboard/hypervolume.csv``)."""
    from ut3_gym.leaderboard import report

    return "\n".join(report.hypervolume_table(hv))


def fresh_table(side: pd.DataFrame) -> str:
    """The public test board beside the fresh-seed board (``leaderboard/fresh/side_by_side.csv``,
    written by ``ut3-gym leaderboard --fresh N --draw S``)."""
    rows = []
    for _, r in side.iterrows():
        rank = ["—" if pd.isna(r[c]) else f"{r[c]:.0f}" for c in ("public_rank", "fresh_rank")]
        rows.append(
            [
                str(r["entry"]),
                f"{r['public_score']:.3f} [{r['public_lo']:.3f}, {r['public_hi']:.3f}]",
                rank[0],
                f"{r['fresh_score']:.3f} [{r['fresh_lo']:.3f}, {r['fresh_hi']:.3f}]",
                rank[1],
            ]
        )
    return _table(["entry", "public score", "rank", "fresh score", "rank"], rows)


def key_pairs_table(results: pd.DataFrame, episodes: pd.DataFrame, policies: Path) -> str:
    """The two comparisons the scale issue asks for, paired on the test streams (headline
    settings, overall): the learned scheduler against the best heuristic, and the best
    quantile variant against uniform."""
    from ut3_gym.leaderboard.statistics import paired_difference

    heads = _headlines(policies)
    kinds = {
        str(raw["name"]): str(raw["policy"])
        for raw in (read_toml(p) for p in sorted(policies.glob("*.toml")))
    }
    o = _overall(results)
    o = o[[heads[n][0] == s for n, s in zip(o["entry"], o["setting"], strict=True)]]
    o = o[[not heads[n][1] for n in o["entry"]]].sort_values("score", ascending=False)
    learned = [n for n in o["entry"] if kinds[n] == "sb3" and n in set(episodes["entry"])]
    heuristic = [n for n in o["entry"] if kinds[n] not in ("sb3", "never")]
    quantile = [n for n in o["entry"] if kinds[n] == "quantile"]
    pairs = [(learned[0], heuristic[0]), (quantile[0], "uniform")]
    rows = []
    for a, b in pairs:
        d, lo, hi, v = paired_difference(episodes, (a, heads[a][0]), (b, heads[b][0]))
        rows.append([a, b, f"{d:+.3f} [{lo:+.3f}, {hi:+.3f}]", v])
    return _table(["entry", "against", "Δ overall score [95 % CI]", "verdict"], rows)


def bounds_table() -> str:
    """The schema layer's size bounds (:data:`ut3_gym._internal.schema.BOUNDS`)."""
    from ut3_gym._internal.schema import BOUNDS, _num

    rows = [
        [f"`{name}`", f"{_num(b.lo)} … {_num(b.hi)}", b.unit or "-", b.why]
        for name, b in BOUNDS.items()
    ]
    return _table(["size", "valid", "unit", "why it stops there"], rows)


def sections(root: Path = ROOT) -> dict[str, Callable[[], str]]:
    """Every section name and the function that writes it from the CSVs under ``root``."""

    def csv(rel: str) -> pd.DataFrame:
        return pd.read_csv(root / rel)

    def board(fn: Callable[[pd.DataFrame, Mapping[str, tuple[int, bool]]], str]) -> str:
        return fn(csv("leaderboard/results.csv"), _headlines(root / "policies"))

    return {
        "source": lambda: source_table(csv("docs/source.csv")),
        "ttt-targets": lambda: ttt_targets_table(csv("docs/ttt_targets.csv")),
        "ttt-sweep": lambda: ttt_sweep_table(csv("docs/ttt_sweep.csv")),
        "board-overall": lambda: board(board_overall_table),
        "board-headline": lambda: board(board_headline_table),
        "streaming-overall": lambda: streaming_overall_table(
            csv("leaderboard/streaming.csv"), _headlines(root / "policies")
        ),
        "streaming-ranks": lambda: ranks_table(csv("leaderboard/ranks.csv")),
        "board-paired": lambda: paired_table(csv("leaderboard/comparisons.csv")),
        "board-key-pairs": lambda: key_pairs_table(
            csv("leaderboard/results.csv"), csv("leaderboard/episodes.csv"), root / "policies"
        ),
        "board-hypervolume": lambda: hypervolume_table(csv("leaderboard/hypervolume.csv")),
        "fresh-board": lambda: fresh_table(csv("leaderboard/fresh/side_by_side.csv")),
        "bounds": bounds_table,
    }


def fill(text: str, writers: Mapping[str, Callable[[], str]]) -> str:
    """``text`` with every generated section rewritten; an unknown section name raises."""

    def one(m: re.Match[str]) -> str:
        name = m["name"]
        if name not in writers:
            raise KeyError(f"unknown generated section {name!r}; known: {sorted(writers)}")
        return m[1] + writers[name]().rstrip("\n") + "\n" + m[4]

    return _MARKER.sub(one, text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.docgen", description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=ROOT, help="the working tree")
    ap.add_argument("--check", action="store_true", help="report differences, write nothing")
    args = ap.parse_args(argv)
    writers = sections(args.root)
    stale = []
    for rel in DOCUMENTS:
        path = args.root / rel
        old = path.read_text()
        new = fill(old, writers)
        if new != old:
            stale.append(rel)
            if not args.check:
                path.write_text(new)
    verb = "differ from the CSVs" if args.check else "rewritten"
    print(f"{verb}: {', '.join(stale)}" if stale else "up to date")
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
