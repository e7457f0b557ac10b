"""Run the shipped leaderboard: every entry in policies/ × every task × its test streams × seeds.

Usage: ``python leaderboard/run.py [--engine local|ray] [--workers N] [--tasks Night,Foggy]
[--policies DIR] [--out DIR]`` (the same as ``ut3-gym leaderboard``, except that without
``--out`` or ``--policies`` this script writes LEADERBOARD.md, results.csv, episodes.csv, the
plots and the trace cache next to itself: the shipped board is rewritten only from here).
"""

from __future__ import annotations

import sys
from pathlib import Path

from ut3_gym.cli.app import main

if __name__ == "__main__":
    args = sys.argv[1:]
    if not any(a.split("=")[0] in ("--out", "--policies") for a in args):
        args = ["--out", str(Path(__file__).resolve().parent), *args]
    raise SystemExit(main(["leaderboard", *args]))
