"""The first call a user makes: every registered id with its default arguments (train split).

For each task and each of the λ, streaming and MO ids, prints:

- the first ``reset()`` [s] in a fresh process (imports, the checkpoint, the first table) and a
  later one [ms];
- the raw step rate [steps/s] of the unwrapped env on its shipped train tables, beside
  CartPole-v1 stepped the same way in the same run (the reference, and their ratio);
- how many distinct train streams 60 plain ``reset()`` calls visit.

Usage: ``python benchmarks/default_envs.py [--tasks Night,Foggy]``. Each task runs in its own
fresh process, so its first reset is a cold one.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import gymnasium as gym
import numpy as np
import torch
import ut3_gym
from ut3_gym.cli.bench import _steps_per_s
from ut3_gym.envs.registration import env_id, mo_env_id, rt_env_id

import_s = time.perf_counter() - t0
torch.set_num_threads(1)
task = sys.argv[1]
out = {"import": {"s": import_s}}
for make_id in (env_id, rt_env_id, mo_env_id):
    name = make_id(task)
    t1 = time.perf_counter()
    env = gym.make(name)
    env.reset(seed=0)
    first_s = time.perf_counter() - t1
    t2 = time.perf_counter()
    env.reset()
    again_ms = (time.perf_counter() - t2) * 1000.0
    fresh = gym.make(name)
    seen = {fresh.reset(seed=1)[1]["stream_seed"]}
    seen |= {fresh.reset()[1]["stream_seed"] for _ in range(59)}
    rng = np.random.default_rng(0)
    actions = rng.integers(0, env.action_space.n, 4096)
    rate = _steps_per_s(env.unwrapped, actions, seconds=1.5)
    out[name] = {
        "first_reset_s": first_s, "reset_ms": again_ms, "steps_per_s": rate,
        "distinct_in_60": len(seen),
    }
cart = gym.make("CartPole-v1").unwrapped
cart_actions = np.random.default_rng(0).integers(0, 2, 4096)
out["CartPole-v1"] = {"steps_per_s": _steps_per_s(cart, cart_actions, seconds=1.5)}
print(json.dumps(out))
"""  # fmt: skip


def main() -> int:
    from ut3_gym.tasks import tasks

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--tasks",
        default=",".join(t for t, s in tasks(held_out=False).items() if s.kind == "synthetic"),
    )
    args = ap.parse_args()
    head = ["first make+reset", "reset", "steps/s", "÷ CartPole", "distinct/60"]
    print(f"{'env id':28} {head[0]:>16} {head[1]:>8} {head[2]:>10} {head[3]:>10} {head[4]:>11}")
    for task in args.tasks.split(","):
        run = subprocess.run([sys.executable, "-c", CHILD, task], capture_output=True, text=True)
        if run.returncode != 0:
            print(run.stderr, file=sys.stderr)
            return 1
        res = json.loads(run.stdout.strip().splitlines()[-1])
        cart = res.pop("CartPole-v1")["steps_per_s"]
        imported = res.pop("import")["s"]
        for name, r in res.items():
            print(
                f"{name:28} {r['first_reset_s']:>14.2f} s {r['reset_ms']:>5.1f} ms "
                f"{r['steps_per_s']:>10,.0f} {r['steps_per_s'] / cart:>10.3f} "
                f"{r['distinct_in_60']:>11}"
            )
        print(f"{'(CartPole-v1, same process)':28} {'':>16} {'':>8} {cart:>10,.0f}")
        print(f"{'(import ut3_gym, torch, …)':28} {imported:>14.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
