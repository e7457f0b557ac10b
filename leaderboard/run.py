"""Run the leaderboard: every entry in policies/ × every task × its test streams × seeds.

Usage: ``python leaderboard/run.py [--engine local|ray] [--workers N] [--tasks Night,Foggy]
[--policies DIR] [--out DIR]``
(the same as ``ut3-gym leaderboard``). Writes LEADERBOARD.md, results.csv, episodes.csv and the
plots next to this file.
"""

from __future__ import annotations

import sys

from ut3_gym.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["leaderboard", *sys.argv[1:]]))
