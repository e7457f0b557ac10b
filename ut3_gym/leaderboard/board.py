"""One board end to end: entries → episodes → statistics → ``LEADERBOARD.md``, CSVs, plots.

The board is written where the caller points it (``out_dir``; default: the current directory),
never into the installed package. Only ``leaderboard/run.py`` points at the repository's
``leaderboard/`` folder, the shipped board.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.files import staged_outputs
from ut3_gym._internal.paths import SHIPPED_TRACES, path_kind
from ut3_gym._internal.runner import Beside
from ut3_gym._internal.schema import SchemaError
from ut3_gym.envs.protocols import PROTOCOLS, board_protocols
from ut3_gym.leaderboard.clock_board import (
    OWN_SECTIONS,
    clock_markdown,
    clock_tables,
    cross_markdown,
    cross_ranks,
)
from ut3_gym.leaderboard.entries import (
    Entry,
    entry_digest,
    entry_policy,
    load_entries,
    shipped_digests,
    with_references,
)
from ut3_gym.leaderboard.evaluation import Streams, evaluate
from ut3_gym.leaderboard.generalization import (
    generalization_markdown,
    generalization_table,
    held_out_verdicts,
    task_group,
)
from ut3_gym.leaderboard.plots import plot_pareto, plot_timeline
from ut3_gym.leaderboard.report import comparisons, hypervolumes, is_board_folder, write_board
from ut3_gym.leaderboard.statistics import aggregate
from ut3_gym.leaderboard.streaming_board import (
    SPEEDS,
    plot_streaming_timeline,
    rank_table,
    streaming_markdown,
    streaming_table,
)
from ut3_gym.leaderboard.trace_cache import prune_traces
from ut3_gym.provenance import STAMP_FILE, played_tables, stamp
from ut3_gym.tasks import get_task, tasks

BOARD_DIR = SHIPPED_TRACES.parent
"""The shipped board of a repository checkout (``leaderboard/``; what ``leaderboard/run.py``
writes). An installed wheel has none."""
TRACE_CACHE = SHIPPED_TRACES
"""The shipped trace cache (``leaderboard/traces``)."""
OUTPUTS = (
    "LEADERBOARD.md", "results.csv", "episodes.csv", "pareto.png", "timeline.png",
    "streaming.csv", "streaming_episodes.csv", "ranks.csv", "streaming_timeline.png",
    "comparisons.csv", "hypervolume.csv", "clocks.csv", "clocks_episodes.csv",
    "ranks_all.csv", "kendall_tau.csv", "generalization.csv", STAMP_FILE,
)  # fmt: skip
"""The files a board writes into its folder."""


def check_board_folder(folder: Path, names: tuple[str, ...] = OUTPUTS) -> None:
    """Refuse a board folder that holds files of a board's ``names`` which no board wrote (no
    readable ``provenance.json`` of a board beside them): a board replaces its own files only.

    Raises:
        FileExistsError: naming the files and what to do.
    """
    if os.path.lexists(folder) and not folder.is_dir():
        raise NotADirectoryError(
            f"{folder} is {path_kind(folder)}; a board is written into a folder"
        )
    if not folder.is_dir():
        return
    clash = [n for n in names if os.path.lexists(folder / n)]
    if not clash:
        return
    if not is_board_folder(folder):
        raise FileExistsError(
            f"{folder} holds {', '.join(clash)}, which no board wrote (there is no board's "
            f"{STAMP_FILE} beside them); a board would replace them: give another --out"
        )


def check_tables(
    task_names: list[str] | None, streams: Mapping[str, list[int]] | None, length: int | None
) -> None:
    """Every stream the board plays on a scratch-init task has its table (the oracle, a
    reference of every score, replays it): refused before any episode, naming the command
    that builds it (:class:`~ut3_gym.replay.tables.TableError`)."""
    from ut3_gym.leaderboard.evaluation import _env_for

    names = [t for t in task_names or list(tasks()) if streams is None or t in streams]
    for t in names:
        spec = get_task(t)
        if spec.env.init != "scratch":
            continue
        env = _env_for(None, t, "lambda", 1.0, length)
        u: Any = env.unwrapped
        for seed in (streams or {}).get(t, list(spec.seeds.test)):
            u.find_table(seed, required=True)
        env.close()


def check_actions(entries: list[Entry], task_names: list[str] | None) -> None:
    """Every setting of an entry whose policy knows its action count (a trained model) acts in
    every task's action space (skip, one per k, reset): refused before any episode, naming the
    entry, the setting and the task."""
    counts = {t: len(get_task(t).env.ks) + 2 for t in task_names or list(tasks())}
    for e in entries:
        for i, setting in enumerate(e.settings):
            where = f"{e.path or e.name}: params[{i}]"
            built = entry_policy(e.policy, setting, e.folder, where)
            for t, n in counts.items() if hasattr(built, "check_actions") else ():
                try:
                    built.check_actions(n, f"task {t}'s env")
                except ValueError as err:
                    raise SchemaError(f"{where}: {err}") from None


def _check_timeline(timeline: tuple[str, int], streams: Streams | None) -> None:
    """Raise :class:`SchemaError` unless ``timeline`` names a task and a stream it plays (a
    test seed, or the first of ``streams``' seeds of the task, which replaces it)."""
    task, seed = timeline
    spec = get_task(task)  # an unknown name lists the valid ones
    if streams is None and seed not in spec.seeds.test:
        raise SchemaError(
            f"timeline = {timeline!r}: stream {seed} is not in {task}'s test split "
            f"{list(spec.seeds.test)[:8]}"
        )


@checked
def run_leaderboard(
    out_dir: str | Path | None = None,
    policies_dir: str | Path | None = None,
    task_names: Sequence[str] | None = None,
    engine: str = "local",
    workers: int = 1,
    progress: bool = True,
    timeline: tuple[str, int] = ("Night", 1),
    cache_dir: str | Path | None = None,
    speeds: Sequence[float] = SPEEDS,
    streams: Streams | None = None,
    length: int | None = None,
    about: Mapping[str, Any] | None = None,
    clocks: bool = True,
) -> pd.DataFrame:
    """Evaluate every entry of ``policies_dir`` (default: the shipped ``policies/``) and write
    :data:`OUTPUTS` into ``out_dir`` (default: the current directory). The reference entries
    (never, oracle) are taken from the shipped ones where the folder lacks them.

    Live traces are cached in ``cache_dir`` (default: ``out_dir/traces``) and only there; the
    shipped cache is read where it exists. A full board (default entries, every task) prunes
    the traces its cache no longer uses (:func:`~ut3_gym.leaderboard.trace_cache.prune_traces`).
    The streaming board (:mod:`~ut3_gym.leaderboard.streaming_board`) runs at ``speeds`` (none: no
    streaming board). ``streams`` (seeds per task) and ``length`` [frames] replace the test
    split (the fresh-seed board, :mod:`~ut3_gym.leaderboard.fresh`). The board's provenance
    (:func:`board_provenance`; ``about``: more of it, such as the fresh board's draw) goes into
    ``provenance.json`` and the header of ``LEADERBOARD.md``. ``clocks``: the sections of the
    other clocks (:mod:`~ut3_gym.leaderboard.clock_board`), the rank table across every
    protocol and the generalization section (:mod:`~ut3_gym.leaderboard.generalization`).
    Returns the aggregated table (what ``results.csv`` holds)."""
    if workers < 1:  # the types were checked by @checked
        raise ValueError(f"workers = {workers!r}; valid: an integer ≥ 1 processes")
    if task_names is not None and not task_names:
        raise ValueError(
            f"task_names = {task_names!r}; valid: a non-empty list of task names, or None for "
            "every task"
        )
    task_names = None if task_names is None else list(task_names)
    speeds = tuple(speeds)
    _check_timeline(timeline, streams)
    try:  # provenance.json is written after the board: what it records is checked first
        json.dumps(dict(about or {}), allow_nan=False)
    except (TypeError, ValueError) as err:
        raise ValueError(f"run_leaderboard: about is not plain JSON ({err})") from None
    start = time.time() - 1.0  # file-system timestamps may be coarser than time.time()
    out = Path(out_dir) if out_dir is not None else Path.cwd()
    cache = Path(cache_dir) if cache_dir is not None else out / "traces"
    check_board_folder(out)
    entries = with_references(load_entries(policies_dir))  # every entry checked before a run
    check_tables(task_names, streams, length)
    check_actions(entries, task_names)
    played = {
        p.name
        for p in board_protocols()
        if (speeds or not p.speeds) and (clocks or p.name in OWN_SECTIONS)
    }
    for e in entries:
        if not set(e.protocols) & played:
            why = sorted(  # the flags that leave out this entry's protocols
                {
                    "--speeds none" if PROTOCOLS[name].speeds and not speeds else "--no-clocks"
                    for name in e.protocols
                }
            )
            warnings.warn(
                f"entry {e.name!r} ({e.path}) plays only {list(e.protocols)}, which this board "
                f"does not run ({', '.join(why)}): it is left out",
                stacklevel=3,  # the caller of run_leaderboard (through @checked)
            )
    playing = [e for e in entries if set(e.protocols) & played]  # what the provenance names
    out.mkdir(parents=True, exist_ok=True)
    read_only = (str(SHIPPED_TRACES),) if SHIPPED_TRACES.is_dir() else ()
    # The other clocks play beside the λ and streaming boards on a second core (they need
    # none of their results; the main job's time budget).
    beside = None
    args = (entries, task_names, engine, 1, False, streams, length, cache, read_only)
    if clocks and engine == "local" and workers <= 1 and (os.cpu_count() or 1) > 1:
        beside = Beside(clock_tables, *args)
    with staged_outputs(out, OUTPUTS) as dest:  # one unit: a crash leaves the old board
        episodes, traces = evaluate(
            entries,
            task_names,
            engine,
            workers,
            progress,
            cache_dir=cache,
            read_only=read_only,
            streams=streams,
            length=length,
        )
        provenance = board_provenance(playing, episodes, length, speeds, about)
        (dest / STAMP_FILE).write_text(json.dumps(provenance, indent=1) + "\n")
        table = aggregate(episodes)
        _insert_params(table, entries)
        table.to_csv(dest / "results.csv", index=False, float_format="%.6g")
        episodes.to_csv(dest / "episodes.csv", index=False, float_format="%.6g")
        plot_pareto(entries, table, dest / "pareto.png")
        task, seed = timeline
        if streams is not None and task in streams:
            seed = streams[task][0]
        if task in set(episodes["task"]):
            plot_timeline(traces, entries, task, seed, dest / "timeline.png")
        streaming, st_episodes = "", pd.DataFrame()
        ranked = {"λ": table}
        if speeds:
            st, st_episodes = streaming_table(
                entries, task_names, engine, workers, progress, speeds, streams, length, cache,
                read_only,
            )  # fmt: skip
            _insert_params(st, entries, at=3)
            st.to_csv(dest / "streaming.csv", index=False, float_format="%.6g")
            st_episodes.to_csv(dest / "streaming_episodes.csv", index=False, float_format="%.6g")
            ranks, taus = rank_table(entries, table, st)
            ranks.to_csv(dest / "ranks.csv", float_format="%.6g", index_label="entry")
            streaming = streaming_markdown(entries, st, ranks, taus)
            ranked.update({f"latest output ×{v:g}": st[st["speed"] == v] for v in speeds})
            if task in set(st_episodes["task"]) and length is None:
                path = dest / "streaming_timeline.png"
                plot_streaming_timeline(entries, task, seed, speeds[0], path)
        if clocks:
            if beside is not None:
                clock_results = beside.result()
            else:
                clock_results = clock_tables(
                    entries, task_names, engine, workers, progress, streams, length, cache,
                    read_only,
                )  # fmt: skip
            streaming += _clock_sections(
                dest, entries, clock_results, ranked, episodes, st_episodes
            )
        comp, hv = comparisons(entries, table, episodes), hypervolumes(entries, episodes)
        comp.to_csv(dest / "comparisons.csv", index=False, float_format="%.6g")
        hv.to_csv(dest / "hypervolume.csv", index=False, float_format="%.6g")
        write_board(entries, table, dest, streaming, (comp, hv), provenance)
    if policies_dir is None and task_names is None and streams is None and cache.is_dir():
        prune_traces(cache, before=start)
    return table


def board_provenance(
    entries: list[Entry],
    episodes: pd.DataFrame,
    length: int | None = None,
    speeds: tuple[float, ...] = SPEEDS,
    about: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The :func:`~ut3_gym.provenance.stamp` of a board that played ``episodes`` (the tables
    of its streams, ``length`` [frames]; None: the test split's), with a ``board`` section:
    its entries, streams (seeds per task), length, streaming speeds and ``about``."""
    streams = {
        str(t): sorted({int(s) for s in g}) for t, g in episodes.groupby("task")["stream_seed"]
    }
    out = stamp(streams, played_tables(streams, length))
    shipped = shipped_digests()
    files = {e.name: entry_digest(e.path) if e.path else None for e in entries}
    out["board"] = {
        "entries": [e.name for e in entries],
        # File names only: a board's provenance holds no path of the machine it ran on.
        "entry_files": {
            e.name: {"file": Path(e.path).name if e.path else None, "sha256": files[e.name]}
            for e in entries
        },
        "not_shipped": [n for n, d in files.items() if d is None or shipped.get(n) != d],
        "streams": streams,
        "length": length,
        "speeds": list(speeds),
        **(about or {}),
    }
    return out


def _insert_params(table: pd.DataFrame, entries: list[Entry], at: int = 2) -> None:
    """Insert each row's setting as JSON (column ``params``) at column ``at``."""
    table.insert(
        at,
        "params",
        [
            json.dumps(next(e for e in entries if e.name == n).settings[s])
            for n, s in zip(table["entry"], table["setting"], strict=True)
        ],
    )


def _clock_sections(
    out: Path,
    entries: list[Entry],
    clocks: dict[str, tuple[pd.DataFrame, pd.DataFrame]],
    ranked: dict[str, pd.DataFrame],
    episodes: pd.DataFrame,
    st_episodes: pd.DataFrame,
) -> str:
    """Every other clock's section (``clocks``: :func:`clock_tables`), the rank table across
    protocols and the generalization section, as Markdown; their CSVs written into ``out``."""
    tables = [t for t, _ in clocks.values()]
    clock_episodes = [e for _, e in clocks.values()]
    if tables:
        pd.concat(tables).to_csv(out / "clocks.csv", index=False, float_format="%.6g")
        pd.concat(clock_episodes).to_csv(
            out / "clocks_episodes.csv", index=False, float_format="%.6g"
        )
    text = "".join(clock_markdown(entries, PROTOCOLS[n], t, e) for n, (t, e) in clocks.items())
    ranked = {**ranked, **{PROTOCOLS[n].section: t for n, (t, _) in clocks.items()}}
    ranks, tau, flips = cross_ranks(entries, ranked)
    ranks.to_csv(out / "ranks_all.csv", float_format="%.6g", index_label="entry")
    tau.to_csv(out / "kendall_tau.csv", float_format="%.4f")
    text += "\n" + cross_markdown(ranks, tau, flips)
    played = [episodes.assign(protocol="λ")]
    if not st_episodes.empty:
        for v, g in st_episodes.groupby("speed", sort=True):
            played.append(g.drop(columns="speed").assign(protocol=f"latest output ×{v:g}"))
    played += [e.assign(protocol=PROTOCOLS[n].section) for n, (_, e) in clocks.items()]
    every = pd.concat(played, ignore_index=True)
    groups = {g for t in every["task"].unique() for g in task_group(t)}
    if {"seen", "held-out"} <= groups:  # the section compares the two
        gen = generalization_table(entries, every)
        gen.to_csv(out / "generalization.csv", index=False, float_format="%.6g")
        text += "\n" + generalization_markdown(entries, gen, held_out_verdicts(entries, every))
    return text
