"""Time one exact table with whichever ``ut3_gym`` is first on the path: the before/after pair.

``ut3-gym bench tabulate`` times a table of the current code and its floor. To set it beside
an older tabulator on the same machine in the same sitting, check the older commit out beside
this one and run this script twice; ``compute_table(spec, seed, length, source, ttt)`` has had
this signature since the first tables::

    git worktree add ../ut3-before 4ebeeba      # the tabulator before the scale issue
    python benchmarks/table_wall.py             # after
    PYTHONPATH=../ut3-before python benchmarks/table_wall.py   # before

It prints one JSON line: the code it timed, the stream, the table's wall time [s] and rows.

Usage: python benchmarks/table_wall.py [--task Night] [--seed 1] [--length 100] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

import ut3_gym
from ut3_gym.model.checkpoint import source_model
from ut3_gym.replay.tabulate import compute_table
from ut3_gym.tasks import get_task
from ut3_gym.ttt.engine import TTTConfig, TTTEngine
from ut3_gym.ttt.frames import frame_from_stream
from ut3_gym.world.stream import make_stream


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="Night")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--length", type=int, default=100, help="frames")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    spec = get_task(args.task)
    source = source_model()
    ttt = TTTConfig(objective=spec.env.objective)
    stream = make_stream(spec, args.seed, args.length)
    TTTEngine(source, ttt).adapt(frame_from_stream(stream, 0), 1)  # warm-up, as the bench does
    t0 = time.perf_counter()
    cells = compute_table(spec, args.seed, args.length, source, ttt)[0]
    wall = time.perf_counter() - t0
    print(
        json.dumps(
            {
                "code": Path(ut3_gym.__file__).parents[1].name,  # the checkout it imported
                "task": args.task,
                "seed": args.seed,
                "length": args.length,
                "threads": args.threads,
                "wall_s": round(wall, 1),
                "rows": int(cells.shape[0]),
            }
        )
    )


if __name__ == "__main__":
    main()
