"""Choose the TTT optimizer and BatchNorm policy by measurement (on validation streams).

TTT-16, scratch, on every 4th frame with intensity ≥ 0.5 of one val stream per shifted task
(all frames of Clear, every 4th), for a grid of learning rates, BatchNorm policies and
parameter sets. Prints abs_rel per task and its change against the source model (k = 0).

The committed ``docs/ttt_sweep.csv`` is this script's output for the main grid;
``python -m tools.docgen`` turns it into the sweep table of ``docs/RESULTS.md`` (printed here
too).

Usage: python benchmarks/ttt_sweep.py [--seed 7] [--out runs/ttt_sweep.csv]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import pandas as pd
import torch

from tools.docgen import ttt_sweep_table
from ut3_gym.model.checkpoint import load_checkpoint
from ut3_gym.ttt.curves import ttt_curve
from ut3_gym.ttt.engine import TTTConfig

GRID = [
    {"lr": 1e-4, "bn_momentum": 0.3},
    {"lr": 3e-4, "bn_momentum": 0.3},
    {"lr": 1e-3, "bn_momentum": 0.3},
    {"lr": 1e-4, "bn_momentum": None},
    {"lr": 3e-4, "bn_momentum": None},
    {"lr": 1e-4, "bn_momentum": 1.0},
    {"lr": 1e-3, "bn_momentum": 0.3, "params": "norm"},
]
FINE = [  # the second, low-learning-rate sweep (--fine: every 8th frame, k = 1, 4, 16)
    {"lr": 3e-5, "bn_momentum": 0.3},
    {"lr": 3e-5, "bn_momentum": 0.1},
    {"lr": 1e-5, "bn_momentum": 0.3},
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=7, help="a val seed (never tune on test)")
    ap.add_argument("--tasks", default="Night,Foggy,Rainy,Clear")
    ap.add_argument("--every", type=int, default=4)
    ap.add_argument("--out", default="runs/ttt_sweep.csv")
    ap.add_argument("--fine", action="store_true", help="the low-lr grid, k = 1, 4, 16")
    args = ap.parse_args()
    grid, ks = (FINE, [0, 1, 4, 16]) if args.fine else (GRID, [0, 16])
    if args.fine:
        args.every = 8
    torch.set_num_threads(2)
    source = load_checkpoint()
    rows = []
    for params in grid:
        cfg = replace(TTTConfig(), **params)
        for task in args.tasks.split(","):
            t = ttt_curve(
                source,
                task,
                seeds=[args.seed],
                objectives=[cfg.objective],
                ks=ks,
                config=cfg,
                every=args.every,
                progress=False,
            )
            src, ttt = t[t.k == 0].iloc[0], t[t.k == ks[-1]].iloc[0]
            rows.append(
                {
                    "lr": cfg.lr,
                    "bn_momentum": str(cfg.bn_momentum),
                    "params": cfg.params,
                    "task": task,
                    "source": src.abs_rel,
                    "ttt16": ttt.abs_rel,
                    "change_%": 100 * (ttt.abs_rel / src.abs_rel - 1),
                    "ms_per_step": ttt.ms_per_step,
                }
            )
            print(rows[-1], flush=True)
    df = pd.DataFrame(rows)
    df.to_csv(args.out, index=False)
    print(
        df.pivot_table(
            index=["lr", "bn_momentum", "params"], columns="task", values="change_%"
        ).round(1)
    )
    if not args.fine:
        print(ttt_sweep_table(df))


if __name__ == "__main__":
    main()
