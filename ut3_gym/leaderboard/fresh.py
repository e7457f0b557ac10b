"""The fresh-seed board: N unseen streams per task, drawn by a seed S, tabulated into the
cache and ranked beside the public test board.

An entry tuned while its author read the public test board (the shipped quantile variants
were) can fit those streams; streams nobody has seen cannot be fitted. The seeds come from
:data:`FRESH_SEEDS`, a range no split of any shipped task uses (``tests/test_fresh.py``
checks it, and a user task whose splits reach into it has those seeds skipped).
"""

from __future__ import annotations

import shlex
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ut3_gym._internal.paths import SHIPPED_TRACES
from ut3_gym._internal.schema import BOUNDS, whole
from ut3_gym.leaderboard.evaluation import Streams
from ut3_gym.leaderboard.statistics import kendall_tau
from ut3_gym.tasks import get_task, tasks

FRESH_OUTPUTS = ("fresh.json", "side_by_side.csv")
"""What ``ut3-gym leaderboard --fresh`` writes beside the fresh board's own files."""
FRESH_SEEDS = (100_000, 1_000_000)
"""[start, stop) of the fresh-seed range; every split of a shipped task lies below 1 100."""


def fresh_streams(n: int, draw: int, task_names: list[str] | None = None) -> Streams:
    """``n`` seeds per task from :data:`FRESH_SEEDS`, a pure function of (``n``, ``draw``,
    task name): the same command draws the same streams, another ``draw`` others.

    Raises:
        ValueError: ``n`` or ``draw`` not a non-negative integer (``n`` ≥ 1).
    """
    for name, value, low in (("n", n, 1), ("draw", draw, 0)):
        if not whole(value) or value < low:
            raise ValueError(f"{name} must be an integer ≥ {low}, got {value!r}")
    BOUNDS["fresh"].check(int(n), "n", "fresh_streams")  # streams a task; 2000 had been drawn
    if isinstance(task_names, str) or (task_names is not None and not task_names):
        raise ValueError(f"task_names = {task_names!r}; valid: a non-empty list, or None (all)")
    if task_names is not None and len(set(task_names)) != len(task_names):
        raise ValueError(f"task_names {task_names} repeat a task; name each once")
    start, stop = FRESH_SEEDS
    out: Streams = {}
    for t in task_names or [t for t, s in tasks().items() if s.kind == "synthetic"]:
        spec = get_task(t)
        if spec.kind != "synthetic":  # its streams are its recorded sequences: none is fresh
            raise ValueError(
                f"task {t} is recorded ({spec.kind}): it has no fresh streams; leave it out of "
                "the fresh board's tasks"
            )
        used = {*spec.seeds.train, *spec.seeds.val, *spec.seeds.test}
        # One generator per (draw, task): adding a task does not change another's streams.
        rng = np.random.default_rng([draw, *t.encode()])
        seeds: list[int] = []
        while len(seeds) < n:
            s = int(rng.integers(start, stop))
            if s not in used and s not in seeds:
                seeds.append(s)
        out[t] = sorted(seeds)
    return out


def fresh_command(args: Any, out: Path) -> str:
    """The command line that reruns a fresh board of ``ut3-gym leaderboard``'s parsed ``args``
    written into ``out``: every flag given (no path of the shipped board's folder, which
    leaderboard/run.py passes as --out)."""
    speeds = ",".join(f"{v:g}" for v in args.speeds) or "none"
    return (
        f"ut3-gym leaderboard --fresh {args.fresh} --draw {args.draw}"
        + (f" --fresh-length {args.fresh_length}" if args.fresh_length else "")
        + (f" --tasks {','.join(args.tasks)}" if args.tasks else "")
        + f" --speeds {speeds}"
        + ("" if args.clocks else " --no-clocks")
        + "".join(
            f" --{flag} {shlex.quote(str(getattr(args, flag)))}"
            for flag in ("policies", "out", "traces", "workers", "engine")
            if getattr(args, flag) not in (None, 1, "local")
            and not (flag == "out" and out.resolve() == SHIPPED_TRACES.parent.resolve())
        )
    )


def run_fresh(
    n: int,
    draw: int,
    out_dir: str | Path,
    public: pd.DataFrame,
    policies_dir: str | Path | None = None,
    task_names: list[str] | None = None,
    length: int | None = None,
    workers: int | None = None,
    speeds: tuple[float, ...] = (),
    progress: bool = True,
    clocks: bool = True,
    engine: str = "local",
    cache_dir: str | Path | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, float]]:
    """Tabulate the fresh streams into the cache (skipped where present), run the board on
    them into ``out_dir`` and set it beside ``public`` (the test board's aggregated table).
    The board's ``provenance.json`` and header name the draw and the cache tables it played.
    ``workers`` processes tabulate (None: the tabulator's default) and play the board (None: 1);
    ``clocks``: the clock protocols' sections too (``--no-clocks`` leaves them out);
    ``engine`` and ``cache_dir`` (the live-trace cache) as :func:`run_leaderboard`'s.

    Returns:
        (the fresh board's aggregated table, the side-by-side overall table, timings [s]:
        ``tabulate``, ``board``, and Kendall's ``tau`` of the two rankings).
    """
    from ut3_gym._internal.paths import cache_dir as cache_root
    from ut3_gym.leaderboard.board import check_actions, run_leaderboard
    from ut3_gym.leaderboard.entries import load_entries, with_references
    from ut3_gym.replay.tabulate import tabulate

    streams = fresh_streams(n, draw, task_names)
    check_actions(with_references(load_entries(policies_dir)), list(streams))  # before tabulation
    t0 = time.perf_counter()
    for t, seeds in streams.items():
        spec = get_task(t)
        if spec.env.init == "scratch":
            tabulate(
                t,
                seeds,
                length=length or spec.length,
                out_dir=cache_root() / "tables",
                engine=engine,
                workers=workers,
                progress=progress,
            )
    t1 = time.perf_counter()
    fresh = run_leaderboard(
        out_dir=out_dir,
        policies_dir=policies_dir,
        task_names=list(streams),
        engine=engine,
        workers=workers or 1,
        cache_dir=cache_dir,
        progress=progress,
        speeds=speeds,
        clocks=clocks,
        streams=streams,
        length=length,
        about={"fresh": {"n": n, "draw": draw}},
    )
    t2 = time.perf_counter()
    entries = with_references(load_entries(policies_dir))
    side = side_by_side(entries, public, fresh)
    ranked = side.dropna(subset=["public_rank", "fresh_rank"])
    tau = kendall_tau(list(ranked["public_rank"]), list(ranked["fresh_rank"]))
    return fresh, side, {"tabulate": t1 - t0, "board": t2 - t1, "tau": tau}


def side_by_side(entries: list, public: pd.DataFrame, fresh: pd.DataFrame) -> pd.DataFrame:
    """Each entry's headline setting: overall score with CI and rank (bounds unranked) on
    both boards, by public score (an entry one board lacks: NaN there, unranked)."""
    from ut3_gym.leaderboard.checks import check_table
    from ut3_gym.leaderboard.report import headline_rows

    for label, table in (("public", public), ("fresh", fresh)):
        check_table(table, ("entry", "setting", "task", "score", "score_lo", "score_hi"),
                    f"side_by_side: the {label} board's", finite=("score",))  # fmt: skip

    bounds = {e.name for e in entries if e.bound}
    parts = []
    for label, table in (("public", public), ("fresh", fresh)):
        head = headline_rows(entries, table)
        o = head[head["task"] == "overall"].set_index("entry")
        part = pd.DataFrame(
            {
                f"{label}_score": o["score"],
                f"{label}_lo": o["score_lo"],
                f"{label}_hi": o["score_hi"],
                f"{label}_rank": o["score"]
                .where(~o.index.isin(bounds))
                .rank(ascending=False, method="min"),
            }
        )
        parts.append(part)
    return pd.concat(parts, axis=1).sort_values("public_score", ascending=False)
