"""Measure how often the oracle adapts at each reward weight λ (the basis of each task's λ).

For every task, every table found for it (default: the shipped test tables) and every λ on a
grid, solve the oracle and report the fraction of frames it adapts on (TTT fraction) and its
mean abs_rel. The rule (``docs/DESIGN.md``): the oracle should adapt on roughly 10–40 % of
the frames of a shifted task and on almost none of Clear.

Usage: python benchmarks/lambda_sweep.py [--tables DIR] [--length 100]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from ut3_gym._internal.paths import SHIPPED_TABLES
from ut3_gym.replay import oracle
from ut3_gym.replay.tables import load_table
from ut3_gym.tasks import get_task, tasks
from ut3_gym.ttt.cost import load_profile

GRID = (0.0, 3e-5, 1e-4, 2e-4, 3e-4, 5e-4, 1e-3, 2e-3, 5e-3)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tables", default=str(SHIPPED_TABLES))
    ap.add_argument("--length", type=int, default=100)
    args = ap.parse_args()
    rows = []
    for name in tasks(held_out=False):  # λ is chosen on seen tasks; held-out ones keep it
        spec = get_task(name)
        profile = load_profile(spec.env.profile)
        paths = sorted(Path(args.tables, name).glob(f"*-{args.length}.npy"))
        for lam in GRID:
            fr, err = [], []
            for p in paths:
                t = load_table(p)
                res = oracle.solve(t, lam, profile, spec.env.objective)
                fr.append(float(np.mean((res.actions >= 1) & (res.actions <= len(spec.env.ks)))))
                err.append(_abs_rel(t, res.actions, spec.env.ks))
            if paths:
                rows.append(
                    {
                        "task": name,
                        "lam": lam,
                        "streams": len(paths),
                        "ttt_fraction": np.mean(fr),
                        "abs_rel": np.mean(err),
                    }
                )
    df = pd.DataFrame(rows)
    print(df.pivot_table(index="lam", columns="task", values="ttt_fraction").round(3))
    print(df.pivot_table(index="lam", columns="task", values="abs_rel").round(4))


def _abs_rel(table, actions: np.ndarray, ks: tuple[int, ...]) -> float:
    label, errs = None, []
    for t, a in enumerate(actions):
        if 1 <= a <= len(ks):
            label = (t, ks[a - 1])
        elif a == len(ks) + 1:
            label = None
        errs.append(float(table.data[table.row(label, t), 0]))
    return float(np.mean(errs))


if __name__ == "__main__":
    main()
