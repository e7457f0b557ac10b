"""Each clock's exact oracle timed on every test stream, beside the λ oracle on the same table
in the same run (the reference: a DP over frames and weight labels only).

For every task's test streams (shipped tables) and every board clock, one solve per stream:
the clock's oracle through its env's ``optimal_actions`` (λ: the λ oracle; latest output at
speed 1 and 4; asynchronous; deadline misses; the two budgets). Prints one JSON line per clock:
streams, mean and max seconds per stream, and the mean's ratio to the λ oracle's mean. The
issue's target is ≤ 2 s per stream on a quiet 2-core machine; contended machines give
contended times, the ratio is the figure to compare.

Usage: python benchmarks/clock_oracles.py [--tasks Night,Glare]
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import torch

from ut3_gym.envs.protocols import board_protocols
from ut3_gym.tasks import get_task, tasks


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default=None, help="comma-separated (default: every task)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    names = args.tasks.split(",") if args.tasks else list(tasks())
    runs = []
    for p in board_protocols():
        for speed in (1.0, 4.0) if p.speeds else (None,):
            label = p.name if speed is None else f"{p.name} ×{speed:g}"
            runs.append((label, p, {} if speed is None else {"speed": speed}))
    times: dict[str, list[float]] = {label: [] for label, _, _ in runs}
    for task in names:
        for seed in get_task(task).seeds.test:
            for label, p, kw in runs:
                env = gym.make(p.env_id(task), split="test", backend="table", **kw).unwrapped
                env.reset(seed=0, options={"stream_seed": seed})
                t0 = time.perf_counter()
                env.optimal_actions()
                times[label].append(time.perf_counter() - t0)
    ref = float(np.mean(times["lambda"]))
    for label, t in times.items():
        row = {
            "clock": label,
            "streams": len(t),
            "mean_s": round(float(np.mean(t)), 4),
            "max_s": round(float(np.max(t)), 4),
            "mean_over_lambda_oracle": round(float(np.mean(t)) / ref, 2),
        }
        print(json.dumps(row))


if __name__ == "__main__":
    main()
