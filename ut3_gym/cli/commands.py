"""The ``ut3-gym`` subcommands' handlers: each reads its parsed arguments and calls into the
package (the logic lives in the modules; a handler only wires it)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ut3_gym._internal.files import atomic_write, staged_folder
from ut3_gym._internal.paths import user_path
from ut3_gym.cli.args import exact_integer, number

Handler = Callable[[argparse.Namespace], int]


def _cmd_render(args: argparse.Namespace) -> int:
    from ut3_gym.world import make_stream
    from ut3_gym.world.sheet import contact_sheet

    stream = make_stream(args.task, args.seed, args.length)
    path = contact_sheet(stream, args.out, n_frames=args.frames or 6)  # cut to the length
    print(f"wrote {path} ({stream.task}, seed {stream.seed}, {len(stream)} frames)")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from ut3_gym.world import make_stream
    from ut3_gym.world.recorded import get_format

    writer = get_format(args.format).write  # an unknown format names the registered ones
    stream = make_stream(args.task, args.seed, args.length)
    out = user_path(args.out, "--out", resolve=True)  # through a link: the folder it names
    with staged_folder(out) as stage:  # whole or not at all; a killed run's is removed later
        written = Path(writer(stream, stage)).absolute()
    path = out / written.relative_to(stage) if written.is_relative_to(stage) else out
    print(
        f"wrote {stream.stream_id} in the {args.format} layout to {path}; read it back with "
        f"gym.make('ut3_gym:UT3Stream-Folder-v0', path={str(out)!r}, format={args.format!r}, "
        f"length={len(stream)})"
    )
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from ut3_gym.cli import bench

    if args.what == "world":
        timing = bench.bench_world(task=args.task, frames=args.frames or 40)
        print(timing.line("frame"))
        return 0
    if args.what == "env":
        ours, cart = bench.bench_env_table(task=args.task)
        print(
            f"table-backend env: {ours:,.0f} steps/s on one core; CartPole-v1 stepped the same "
            f"way: {cart:,.0f} steps/s (ratio {ours / cart:.3f})"
        )
        ms, ref = bench.bench_oracle(task=args.task)
        print(
            f"oracle: {ms:.1f} ms per stream (reference workload {ref:.2f} ms, "
            f"ratio {ms / ref:.2f})"
        )
        env_ms, raw_ms = bench.bench_env_live(task=args.task)
        print(
            f"live env: {env_ms:.2f} ms/step; the same network operations called directly: "
            f"{raw_ms:.2f} ms/step (ratio {env_ms / raw_ms:.3f})"
        )
        return 0
    if args.what == "streaming":
        times = bench.bench_streaming(task=args.task)
        for key in (k for k in times if k.startswith("streaming")):
            speed = key.split()[-1]
            print(
                f"streaming oracle {speed}: {times[key]:.0f} ms per 100-frame stream, "
                f"{times['states ' + speed]:.0f} decision points (λ oracle on the same table: "
                f"{times['lambda']:.0f} ms, ratio {times[key] / times['lambda']:.1f})"
            )
        return 0
    if args.what == "ttt":
        steps = bench.bench_ttt(task=args.task)
        print(f"inference pass: {steps['inference']:.1f} ms (64×224, 2 threads)")
        from ut3_gym.ttt.objectives import OBJECTIVES

        for objective in OBJECTIVES:
            line = f"TTT step {objective}: {steps[objective]:.1f} ms"
            reference = steps.get(f"{objective} (per-step terms)")
            if reference is not None:
                line += (
                    f" (depth-independent terms recomputed every step, same run: "
                    f"{reference:.1f} ms; ratio {steps[objective] / reference:.2f})"
                )
            print(line)
        return 0
    if args.what == "tabulate":
        r = bench.bench_tabulate(task=args.task, length=args.frames or 100)
        print(
            f"one {r['length']}-frame table ({r['task']} seed {r['seed']}, {r['threads']} torch "
            f"thread): {r['wall_s']:.1f} s; {r['passes']:,} inference passes in "
            f"{len(r['batches'])} batches, {r['steps']:,} TTT steps ({len(r['keyframes'])} "
            f"keyframes × {r['steps'] // max(1, len(r['keyframes']))})"
        )
        rest = r["wall_s"] - r["infer_s"] - r["ttt_s"] - r["metrics_s"]
        print(
            f"  inside the table: passes {r['infer_s']:.1f} s, TTT {r['ttt_s']:.1f} s, scoring "
            f"{r['metrics_s']:.1f} s, the rest {rest:.1f} s"
        )
        print(
            f"floor (the same passes and steps timed alone, same run): passes "
            f"{r['floor_passes_s']:.1f} s + steps {r['floor_steps_s']:.1f} s = "
            f"{r['floor_s']:.1f} s; table / floor = {r['ratio']:.3f}"
        )
        return 0
    raise SystemExit(f"unknown benchmark {args.what!r}")


def _cmd_pretrain(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from ut3_gym.model.checkpoint import SOURCE_CHECKPOINT
    from ut3_gym.model.pretrain import PretrainConfig, pretrain, recalibrate

    cfg = PretrainConfig()
    overrides = {
        "seed": args.seed,
        "steps": args.steps,
        "n_streams": args.streams,
        "stream_length": args.stream_length,
        "batch": args.batch,
    }
    cfg = replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
    out = args.out or SOURCE_CHECKPOINT
    if args.calibrate_only:
        manifest = recalibrate(cfg, out)
        c = manifest["calibration"]
        print(f"recalibrated {out} on {c['n_frames']} frames; entropy mean {c['entropy_mean']}")
        return 0
    manifest = pretrain(cfg, out=out)
    m = manifest["val_metrics"]
    print(
        f"wrote {out} ({manifest['parameters']} parameters, {manifest['wall_s']} s); "
        f"Clear val abs_rel {m['abs_rel']:.4f}, a1 {m['a1']:.4f}"
    )
    return 0


def _cmd_eval_source(args: argparse.Namespace) -> int:
    from ut3_gym.model.checkpoint import load_checkpoint
    from ut3_gym.model.evaluate import eval_source

    source = load_checkpoint(args.checkpoint)
    table = eval_source(source, tasks=tuple(args.tasks), seeds=args.seeds, length=args.length)
    if args.out:
        atomic_write(Path(args.out), lambda f: table.to_csv(f, index=False))
        print(f"wrote {args.out}")
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    return 0


def _ttt_config(args: argparse.Namespace):
    from dataclasses import replace

    from ut3_gym.ttt.engine import TTTConfig

    overrides = {"lr": args.lr, "params": args.params}
    if args.bn_momentum is not None:
        overrides["bn_momentum"] = None if args.bn_momentum < 0 else args.bn_momentum
    return replace(TTTConfig(), **{k: v for k, v in overrides.items() if v is not None})


def _cmd_ttt_curve(args: argparse.Namespace) -> int:
    from ut3_gym.model.checkpoint import load_checkpoint
    from ut3_gym.ttt.curves import plot_curve, ttt_curve

    source = load_checkpoint(args.checkpoint)
    table = ttt_curve(
        source,
        args.task,
        seeds=args.seeds,
        objectives=args.objectives,
        ks=args.ks,
        init=args.init,
        length=args.length,
        config=_ttt_config(args),
        every=args.every,
    )
    out = Path(args.out)
    atomic_write(out, lambda f: table.to_csv(f, index=False))  # a link is replaced, not followed
    png = plot_curve(table, out.with_suffix(".png"))
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    print(f"wrote {out} and {png}")
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from ut3_gym.ttt.cost import measure_profile

    profile = measure_profile(name=args.name, threads=args.threads, checkpoint=args.checkpoint)
    from ut3_gym._internal.files import atomic_write

    out = Path(args.out or f"{args.name}.json")
    recorded = {**json.loads(profile.to_json()), "sha256": profile.digest()}  # checked on load
    text = json.dumps(recorded, indent=2, sort_keys=True) + "\n"
    atomic_write(out, lambda f: f.write(text.encode()))
    print(profile.to_json(), end="")
    print(f"wrote {out}; use it with gym.make(..., profile={str(out)!r})")
    return 0


def _cmd_tabulate(args: argparse.Namespace) -> int:

    from ut3_gym._internal.paths import cache_dir
    from ut3_gym.replay import tables
    from ut3_gym.replay import tabulate as tabulation
    from ut3_gym.tasks import get_task, is_shipped, tasks

    if args.task is not None:
        names = [args.task]
    else:  # every task a table exists for: synthetic streams, scratch init
        held_out = None if args.split == "test" else False  # no train split to tabulate
        names = [
            t
            for t, s in tasks(held_out=held_out).items()
            if s.kind == "synthetic" and s.env.init == "scratch"
        ]
    # Test tables of the shipped tasks ship with the package (packed, the size budget); train
    # and val tables, and a user's task's, go to the cache, every column float32.
    for name in names:  # a held-out task has no train split, however the seeds are given
        get_task(name).split_seeds(args.split)
    for name in names:
        spec = get_task(name)
        shipped = args.split == "test" and is_shipped(spec)
        out = args.out or str(tables.SHIPPED_TABLES if shipped else cache_dir() / "tables")
        seeds = args.seeds if args.seeds is not None else list(spec.split_seeds(args.split))
        paths = tabulation.tabulate(
            name,
            seeds,
            length=args.length or spec.split_length(args.split),
            out_dir=out,
            engine=args.engine,
            workers=args.workers,
            checkpoint=args.checkpoint,
            precision=args.precision,
            threads=args.threads,
        )
        which = "" if args.seeds is not None else f"{args.split} "
        print(f"{len(paths)} {which}tables for {name} in {out}")
    return 0


def _cmd_leaderboard(args: argparse.Namespace) -> int:
    import time

    from ut3_gym.leaderboard import run_leaderboard

    # A user's board goes to --out, else to its --policies folder, else the current directory;
    # only leaderboard/run.py points --out at the shipped board.
    out = Path(args.out or args.policies or Path.cwd())
    t0 = time.perf_counter()
    table = run_leaderboard(
        out_dir=out,
        policies_dir=args.policies,
        task_names=args.tasks,
        engine=args.engine,
        workers=args.workers,
        cache_dir=args.traces,
        speeds=args.speeds,
        clocks=args.clocks,
    )
    wall_s = time.perf_counter() - t0
    overall = table[table["task"] == "overall"].sort_values("score", ascending=False)
    cols = ["entry", "params", "score", "abs_rel", "ms_per_frame", "ttt_fraction"]
    print(overall[cols].to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(f"wrote {out}/LEADERBOARD.md, results.csv, episodes.csv and plots in {wall_s:.0f} s")
    ranks = out / "ranks.csv"
    if args.speeds and ranks.is_file():
        print("ranks (overall, headline settings), λ protocol vs streaming:")
        import pandas as pd

        print(pd.read_csv(ranks).to_string(index=False, float_format=lambda v: f"{v:.0f}"))
    if args.fresh:
        from ut3_gym.leaderboard.fresh import run_fresh

        fresh_out = out / "fresh"
        _, side, times = run_fresh(
            args.fresh,
            args.draw,
            fresh_out,
            table,
            policies_dir=args.policies,
            task_names=args.tasks,
            length=args.fresh_length,
            workers=args.workers,
            speeds=args.speeds,
            clocks=args.clocks,
            engine=args.engine,
            cache_dir=args.traces,
        )
        from ut3_gym.leaderboard.fresh import fresh_command, fresh_streams

        about = {
            "command": fresh_command(args, out),
            "n": args.fresh,
            "draw": args.draw,
            "length": args.fresh_length,
            "streams": fresh_streams(args.fresh, args.draw, args.tasks),
            "tabulate_s": round(times["tabulate"], 1),
            "board_s": round(times["board"], 1),
            "kendall_tau": round(times["tau"], 3) if math.isfinite(times["tau"]) else None,
        }
        # Each replaces its file (a link there is replaced, never written through).
        text = json.dumps(about, indent=1) + "\n"
        atomic_write(fresh_out / "fresh.json", lambda f: f.write(text.encode()))
        csv = side.to_csv(float_format="%.6g", index_label="entry")
        atomic_write(fresh_out / "side_by_side.csv", lambda f: f.write(csv.encode()))
        print(f"overall score, public test board vs {args.fresh} fresh streams a task (draw "
              f"{args.draw}; {fresh_out}):")  # fmt: skip
        print(side.to_string(float_format=lambda v: f"{v:.3f}"))
        tau = (
            f"{times['tau']:.2f}"
            if math.isfinite(times["tau"])
            else "undefined (fewer than two ranked entries, or every one tied)"
        )
        print(
            f"Kendall's τ of the two rankings: {tau}; fresh tables "
            f"{times['tabulate']:.0f} s, fresh board {times['board']:.0f} s"
        )
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from ut3_gym.cli.info import print_info

    return print_info(as_json=args.json)


def scheduler_config(args: argparse.Namespace) -> Any:
    """The :class:`~ut3_gym.agents.sb3.config.SchedulerConfig` a ``train-scheduler`` command line
    asks for."""
    from ut3_gym.agents.sb3.config import SchedulerConfig, training_streams

    replace = dataclasses.replace

    cfg = SchedulerConfig()
    flags = {"timesteps": args.timesteps, "seed": args.seed}
    keys = {f.name for f in dataclasses.fields(SchedulerConfig)} - {"algo", "protocol"}
    given: set[str] = set()
    # Applied at once: a bound over two keys (n_steps × n_envs, timesteps ≥ a rollout) sees
    # every value given, in any order.
    updates: dict[str, Any] = {"algo": args.algo, "protocol": args.protocol}
    updates.update({k: v for k, v in flags.items() if v is not None})
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep or key not in keys:
            raise ValueError(f"--set takes KEY=VALUE with KEY one of {sorted(keys)}; got {item!r}")
        if key in given or flags.get(key) is not None:
            raise ValueError(f"--set {item}: {key} is given twice; give it once")
        given.add(key)
        kind = type(getattr(cfg, key))
        try:
            if kind is str:
                parsed: Any = value
            elif kind is int:  # exactly: 1e6 is an int too, 5.0000000000000001 is not
                parsed = exact_integer(value)
            else:  # ASCII decimal only
                parsed = number(value)
            updates[key] = kind(parsed)
        except (ValueError, OverflowError) as err:
            raise ValueError(f"--set {item}: {err}") from err
    try:
        cfg = replace(cfg, **updates)
    except (ValueError, OverflowError) as err:
        shown = [f"--{k} {v}" for k, v in flags.items() if v is not None]
        shown += [f"--set {item}" for item in args.set or []]
        raise ValueError(f"{' '.join(shown) or 'train-scheduler'}: {err}") from err
    training_streams(cfg)  # a split smaller than asked for: refused before any work
    return cfg


def _cmd_train_scheduler(args: argparse.Namespace) -> int:
    from ut3_gym.agents.sb3.train import train_scheduler

    manifest = train_scheduler(scheduler_config(args), out=args.out)
    print(json.dumps(manifest["validation_normalized_score"], indent=2))
    return 0
