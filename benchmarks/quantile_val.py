"""Choose the UT³ quantile rule's variant on the *validation* streams, never the test streams.

The rule's knobs beyond q — keyframe k, ``reset_below``, ``revert_above``, ``refresh`` (see
:class:`ut3_gym.agents.baselines.Quantile`) — are swept on val streams through the table backend;
the
selection criterion is fixed here, before any test figure is read:

1. On Night and Foggy the setting reaches ≥ 90 % of always-16's abs_rel gain over never at
   ≤ 35 % of its ms per frame (the issue's headline). Rainy is left out: always-16 barely beats
   never there (val streams 7, 8: 0.1261 vs 0.1275; on test it is worse), so the ratio is
   undefined.
2. On Clear it adapts on ≤ 10 % of the frames.
3. Among the passing settings, the one with the largest worst-case margin
   min(gain − 90 %, 35 % − ms) over the tasks of (1) wins: its variant (k, revert_above,
   refresh; reset_below = −3 throughout) becomes an entry sweeping q, its q the headline.

The val tables are not shipped (the cache holds them); build them first, e.g.
``ut3-gym tabulate --task Night --split val --seeds 7,8,9,10,5,6 --out ~/.cache/ut3_gym/tables``
(≈ 2.2 min per 100-frame stream on 2 cores), likewise Foggy and Clear.

Usage: python benchmarks/quantile_val.py [--seeds 7,8,9,10,5,6] [--csv out.csv]
"""

from __future__ import annotations

import argparse
import itertools

import gymnasium as gym
import numpy as np
import pandas as pd

import ut3_gym  # noqa: F401  (registers the envs)
from ut3_gym.agents.registry import make_policy
from ut3_gym.agents.rollout import rollout
from ut3_gym.replay.tables import TableError

QS = (0.8, 0.9, 0.95, 0.99)
KS = (4, 8, 16)
REFRESH = (None, 3, 5, 10)
REVERT = (None, 0.0)
HEADLINE_TASKS = ("Night", "Foggy")
TASKS = (*HEADLINE_TASKS, "Clear")


def evaluate(env: gym.Env, seeds: list[int], policy: object) -> dict[str, float]:
    """Mean abs_rel, ms per frame and TTT fraction over the val streams ``seeds`` of ``env``."""
    traces = [rollout(env, policy, s) for s in seeds]  # type: ignore[arg-type]
    return {
        "abs_rel": float(np.mean([t["abs_rel"].mean() for t in traces])),
        "ms": float(np.mean([t["cost_ms"].mean() for t in traces])),
        "ttt": float(np.mean([t["keyframe"].mean() for t in traces])),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="7,8,9,10,5,6", help="val stream seeds")
    ap.add_argument("--csv", default=None)
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    envs = {t: gym.make(f"UT3Stream-{t}-v0", split="val", backend="table") for t in TASKS}
    try:
        ref = {
            t: (evaluate(e, seeds, make_policy("never")), evaluate(e, seeds, make_policy("always")))
            for t, e in envs.items()
        }
    except TableError as err:
        raise SystemExit(f"{err}\nbuild the val tables first (see the docstring)") from err
    rows = []
    for k, refresh, revert, q in itertools.product(KS, REFRESH, REVERT, QS):
        params = {"q": q, "k": k, "reset_below": -3.0, "revert_above": revert, "refresh": refresh}
        row: dict[str, object] = {"variant": f"k={k} refresh={refresh} revert={revert}", "q": q}
        for t in TASKS:
            m = evaluate(envs[t], seeds, make_policy("quantile", **params))
            never, always = ref[t]
            row[f"{t}_gain_%"] = (
                100 * (never["abs_rel"] - m["abs_rel"]) / (never["abs_rel"] - always["abs_rel"])
            )
            row[f"{t}_ms_%"] = 100 * m["ms"] / always["ms"]
            row[f"{t}_ttt"] = m["ttt"]
        margin = min(
            min(row[f"{t}_gain_%"] - 90.0, 35.0 - row[f"{t}_ms_%"])  # type: ignore[operator]
            for t in HEADLINE_TASKS
        )
        row["margin"] = margin
        row["passes"] = margin >= 0 and row["Clear_ttt"] <= 0.10  # type: ignore[operator]
        rows.append(row)
    df = pd.DataFrame(rows)
    if args.csv:
        df.to_csv(args.csv, index=False)
    pd.set_option("display.width", 200)
    for t in TASKS:
        never, always = ref[t]
        print(f"{t}: never {never['abs_rel']:.4f}, always-16 {always['abs_rel']:.4f} (val {seeds})")
    print(df.round(3).to_string(index=False))
    passing = df[df["passes"]]
    if passing.empty:
        print("no variant passes on val")
        return
    pick = passing.loc[passing["margin"].idxmax()]
    print(f"\nchosen on val: {pick['variant']}, q = {pick['q']} (margin {pick['margin']:.1f})")


if __name__ == "__main__":
    main()
