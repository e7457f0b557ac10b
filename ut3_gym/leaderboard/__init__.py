"""The leaderboard: every competitor entry × every task × its test streams × seeds.

Entries are TOML files in ``policies/`` (see the README, *Adding a competitor*). The engine is
in parts, one module each:

- :mod:`~ut3_gym.leaderboard.entries`: TOML → :class:`Entry` → policy;
- :mod:`~ut3_gym.leaderboard.evaluation`: the episodes and the live-trace cache;
- :mod:`~ut3_gym.leaderboard.statistics`: normalized scores and stratified-bootstrap CIs;
- :mod:`~ut3_gym.leaderboard.report`: ``LEADERBOARD.md``;
- :mod:`~ut3_gym.leaderboard.plots`: the Pareto fronts and the timeline;
- :mod:`~ut3_gym.leaderboard.board`: :func:`run_leaderboard`, all of it into one folder.
"""

from ut3_gym._internal.paths import SHIPPED_TRACES
from ut3_gym.leaderboard.board import BOARD_DIR, OUTPUTS, TRACE_CACHE, run_leaderboard
from ut3_gym.leaderboard.entries import (
    REFERENCES,
    Entry,
    check_references,
    entry_policy,
    load_entries,
    load_entry,
    with_references,
)
from ut3_gym.leaderboard.evaluation import Job, evaluate, run_job
from ut3_gym.leaderboard.plots import entry_color, plot_pareto, plot_timeline
from ut3_gym.leaderboard.report import board_markdown, write_board
from ut3_gym.leaderboard.statistics import (
    N_BOOT,
    SUMMARY,
    aggregate,
    normalized_scores,
    stratified_bootstrap_ci,
    summarize,
)
from ut3_gym.leaderboard.trace_cache import prune_traces, read_cached_trace

__all__ = [
    "BOARD_DIR",
    "N_BOOT",
    "OUTPUTS",
    "REFERENCES",
    "SHIPPED_TRACES",
    "SUMMARY",
    "TRACE_CACHE",
    "Entry",
    "Job",
    "aggregate",
    "board_markdown",
    "check_references",
    "entry_color",
    "entry_policy",
    "evaluate",
    "load_entries",
    "load_entry",
    "normalized_scores",
    "plot_pareto",
    "plot_timeline",
    "prune_traces",
    "read_cached_trace",
    "run_job",
    "run_leaderboard",
    "stratified_bootstrap_ci",
    "summarize",
    "with_references",
    "write_board",
]
