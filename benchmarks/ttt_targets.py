"""TTT on every frame (scratch) against the source model, read exactly from the shipped tables.

Cell (state (t, k), frame t) of a table is "TTT-k on frame t from the source weights, then
predict frame t", so the tables hold the paper's *TTT on every frame* for every k of the k-set.
Frames: intensity ≥ 0.5 on shifted tasks, all frames on Clear (as in Table 1). Also reports the
mean frame entropy before (source weights) and after (adapted weights) on those frames.

Writes ``--out`` (the committed ``docs/ttt_targets.csv``, which ``python -m tools.docgen``
turns into the TTT table of ``docs/RESULTS.md``).

Usage: python benchmarks/ttt_targets.py [--tables DIR] [--out docs/ttt_targets.csv]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from tools.docgen import ttt_targets_table
from ut3_gym._internal.paths import SHIPPED_TABLES
from ut3_gym.replay.tables import load_table, row_of
from ut3_gym.tasks import get_task, tasks
from ut3_gym.world.stream import make_stream


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tables", default=str(SHIPPED_TABLES))
    ap.add_argument("--out", default="runs/ttt_targets.csv")
    args = ap.parse_args()
    rows = []
    for name in tasks():
        spec = get_task(name)
        if spec.shift == "mixed":
            continue
        per_k: dict[int, list[float]] = {0: []}
        ent: dict[int, list[float]] = {0: []}
        for path in sorted(Path(args.tables, name).glob(f"*-{spec.length}.npy")):
            t = load_table(path)
            s = make_stream(spec, t.key.seed, t.T)
            frames = np.arange(t.T) if spec.shift == "none" else np.nonzero(s.intensity >= 0.5)[0]
            nk = len(t.key.ks)
            per_k[0] += list(t.data[frames, 0])
            ent[0] += list(t.data[frames, 7])
            for i, k in enumerate(t.key.ks):
                r = [row_of(t.T, nk, int(f), i, int(f)) for f in frames]
                per_k.setdefault(k, []).extend(t.data[r, 0])
                ent.setdefault(k, []).extend(t.data[r, 7])
        if not per_k[0]:
            continue
        src = float(np.mean(per_k[0]))
        for k in sorted(per_k):
            m = float(np.mean(per_k[k]))
            rows.append(
                {
                    "task": name,
                    "k": k,
                    "abs_rel": m,
                    "change_%": 100 * (m / src - 1),
                    "entropy_before": float(np.mean(ent[0])),
                    "entropy_after": float(np.mean(ent[k])),
                    "frames": len(per_k[k]),
                }
            )
    df = pd.DataFrame(rows)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(args.out, index=False)
    print(df.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    best = df[df.k > 0].loc[lambda d: d.groupby("task")["abs_rel"].idxmin()]
    print("\nbest k per task:")
    print(best.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    print("\n" + ttt_targets_table(df))


if __name__ == "__main__":
    main()
