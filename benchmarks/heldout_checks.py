"""The checks every shift task passes, on the held-out tasks' test streams: the source model
degrades (abs_rel ≥ 1.5× Clear's on the same scenes) and the frame entropy flags it (AUROC ≥
0.85 against the Clear frames of the same scenes).

Per held-out task: ``ut3-gym eval-source`` on its test seeds, with ``Clear`` on the same seeds
(the same scenes and camera paths), frames with intensity ≥ 0.5 (all of Clear's). Writes one
row per task to ``--out`` (default ``docs/heldout_checks.csv``) and prints it.

Usage: python benchmarks/heldout_checks.py [--split test] [--out docs/heldout_checks.csv]
"""

from __future__ import annotations

import argparse

import pandas as pd
import torch

from ut3_gym.model.checkpoint import load_checkpoint
from ut3_gym.model.evaluate import eval_source
from ut3_gym.tasks import get_task, tasks


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", default="test", choices=["val", "test"])
    ap.add_argument("--out", default="docs/heldout_checks.csv")
    args = ap.parse_args()
    torch.set_num_threads(2)
    source = load_checkpoint()
    rows = []
    for name, spec in tasks(held_out=True).items():
        seeds = list(get_task(name).seeds.get(args.split))
        df = eval_source(source, tasks=("Clear", name), seeds=seeds, progress=False)
        clear, shifted = df.iloc[0], df.iloc[1]
        rows.append(
            {
                "task": name,
                "held_out": spec.held_out,
                "split": args.split,
                "seeds": " ".join(map(str, seeds)),
                "abs_rel": round(float(shifted["abs_rel"]), 4),
                "clear_abs_rel": round(float(clear["abs_rel"]), 4),
                "ratio": round(float(shifted["abs_rel"] / clear["abs_rel"]), 2),
                "a1": round(float(shifted["a1"]), 4),
                "clear_a1": round(float(clear["a1"]), 4),
                "entropy_auroc": round(float(shifted["entropy_auroc"]), 4),
                "frames": int(shifted["frames"]),
                "passes": bool(
                    shifted["abs_rel"] >= 1.5 * clear["abs_rel"]
                    and shifted["entropy_auroc"] >= 0.85
                ),
            }
        )
    table = pd.DataFrame(rows)
    table.to_csv(args.out, index=False)
    print(table.to_string(index=False))


if __name__ == "__main__":
    main()
