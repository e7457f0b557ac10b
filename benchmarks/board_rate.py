"""The λ board's step rate beside a raw table env's, measured in the same run.

The board (``leaderboard/run.py``'s first part: every shipped entry × setting × task × test
stream × seed, from the shipped tables and trace cache, one process) does more per step than
``env.step``: the policy acts, the trace is recorded, each episode is reset and summarized.
The raw rate is ``ut3-gym bench``'s: the unwrapped table env stepped with precomputed actions
(:func:`ut3_gym.cli.bench.bench_env_table`). The ratio is the board's cost of a step in raw steps
(the goal: at most 5). Nothing is written: live traces are read from the shipped cache.

It prints one JSON line: episodes, steps, the board's wall time [s], both rates [steps/s]
and their ratio. Contended machines give contended rates; the ratio is the figure to compare.

Usage: python benchmarks/board_rate.py [--tasks Night,Foggy]
"""

from __future__ import annotations

import argparse
import json
import time

from ut3_gym.cli.bench import bench_env_table
from ut3_gym.leaderboard import evaluate, load_entries, with_references


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default=None, help="comma-separated (default: every task)")
    args = ap.parse_args()
    tasks = args.tasks.split(",") if args.tasks else None
    entries = with_references(load_entries())
    raw_before, _ = bench_env_table()
    t0 = time.perf_counter()
    episodes, _ = evaluate(entries, tasks, progress=False)
    wall = time.perf_counter() - t0
    raw_after, _ = bench_env_table()  # 2 s each side of the board: the load drifts
    raw = (raw_before + raw_after) / 2
    steps = int(episodes["frames"].sum())
    board = steps / wall
    print(
        json.dumps(
            {
                "episodes": len(episodes),
                "steps": steps,
                "board_s": round(wall, 1),
                "episodes_per_s": round(len(episodes) / wall, 1),
                "board_steps_per_s": round(board),
                "raw_steps_per_s": round(raw),
                "ratio": round(raw / board, 2),
            }
        )
    )


if __name__ == "__main__":
    main()
