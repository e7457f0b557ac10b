"""The ``ut3-gym`` command: one subcommand per job (render, bench, pretrain, eval-source, …).

Each subcommand parses its arguments into a small dataclass-like namespace and calls into the
package; the logic lives in the modules, the CLI only wires it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

Handler = Callable[[argparse.Namespace], int]


def _bound(name: str) -> Any:
    from ut3_gym._internal.schema import BOUNDS

    return BOUNDS[name]


def _int_list(text: str, bound: str = "seed", max_items: int = 10_000) -> list[int]:
    """Comma-separated integers within :data:`~ut3_gym._internal.schema.BOUNDS` ``bound``
    (``1,2,5``); an empty item (``1,,2``) is refused."""
    parts = [x.strip() for x in text.split(",")]
    try:
        if not parts or any(not x for x in parts):
            raise ValueError
        values = [int(x) for x in parts]
    except ValueError as err:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers such as 1,2,5, got {text!r}"
        ) from err
    b = _bound(bound)
    bad = [v for v in values if not b.lo <= v <= b.hi]
    if bad:
        raise argparse.ArgumentTypeError(
            f"{bad[0]} is out of range; valid: {int(b.lo)} … {int(b.hi)} {b.unit}".rstrip()
        )
    if len(values) > max_items:
        raise argparse.ArgumentTypeError(f"at most {max_items} values, got {len(values)}")
    return values


def _ks(text: str) -> list[int]:
    """TTT step counts: comma-separated integers in 0 … BOUNDS['k'] (0: no adaptation)."""
    values = _int_list(text, "seed", max_items=64)
    hi = int(_bound("k").hi)
    if any(v > hi for v in values):
        raise argparse.ArgumentTypeError(f"step counts must lie in 0 … {hi}, got {text!r}")
    return values


def _bounded(name: str, minimum: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in the range of ``BOUNDS[name]`` (or from ``minimum``)."""

    def parse(text: str) -> int:
        b = _bound(name)
        lo = int(b.lo if minimum is None else minimum)
        try:
            value = int(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from err
        if not lo <= value <= b.hi:
            raise argparse.ArgumentTypeError(
                f"{value} is out of range; valid: {lo} … {int(b.hi)} {b.unit} ({b.why})"
            )
        return value

    parse.__name__ = f"integer ({name})"
    return parse


def _finite(text: str) -> float:
    """An argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from err
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


_length = _bounded("length", minimum=2)
_seed = _bounded("seed")
_threads = _bounded("threads")
_workers = _bounded("workers")
_frames = _bounded("length", minimum=1)
_count = _bounded("episodes")


def check_writable(path: str) -> None:
    """Fail now, not after the work, when ``path`` (a file or folder to be written) cannot be
    written: its nearest existing ancestor must be a folder in which a file can be created.

    Raises:
        OSError: naming the path.
    """
    import tempfile
    from pathlib import Path

    p = Path(path).expanduser().absolute()
    if p.exists() and not p.is_dir() and not os.access(p, os.W_OK):
        raise PermissionError(f"--out {path}: the file exists and is not writable")
    probe = p if p.is_dir() else p.parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise NotADirectoryError(f"--out {path}: {probe} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as err:
        raise PermissionError(f"--out {path}: cannot write in {probe} ({err.strerror})") from err


def _own_error(err: BaseException) -> bool:
    """Whether ``err`` is one the CLI reports in one line: the project's error types and
    ``OSError``s (which name their path)."""
    from ut3_gym.model.checkpoint import CheckpointError
    from ut3_gym.tables import TableError
    from ut3_gym.ttt import DivergedError
    from ut3_gym.world.recorded import RecordedDataError

    own = ValueError | OSError | CheckpointError | TableError | RecordedDataError | DivergedError
    return isinstance(err, own)


def _str_list(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def _speeds(text: str) -> tuple[float, ...]:
    """``1,4`` → (1.0, 4.0); ``none`` → () (no streaming board)."""
    if text.strip().lower() == "none":
        return ()
    try:
        speeds = tuple(float(x) for x in text.split(","))
    except ValueError as err:
        msg = f"speeds are numbers like 1,4 (or none), got {text!r}"
        raise argparse.ArgumentTypeError(msg) from err
    b = _bound("speed")
    if not speeds or any(not (math.isfinite(v) and b.lo <= v <= b.hi) for v in speeds):
        raise argparse.ArgumentTypeError(
            f"speeds must lie in {b.lo:g} … {b.hi:g} {b.unit}, got {text!r}"
        )
    return speeds


def _cmd_render(args: argparse.Namespace) -> int:
    from ut3_gym.world import make_stream
    from ut3_gym.world.sheet import contact_sheet

    stream = make_stream(args.task, args.seed, args.length)
    path = contact_sheet(stream, args.out, n_frames=args.frames)
    print(f"wrote {path} ({stream.task}, seed {stream.seed}, {len(stream)} frames)")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from ut3_gym.world import make_stream
    from ut3_gym.world.recorded import get_format

    writer = get_format(args.format).write  # an unknown format names the registered ones
    stream = make_stream(args.task, args.seed, args.length)
    path = writer(stream, args.out)
    print(
        f"wrote {stream.stream_id} in the {args.format} layout to {path}; read it back with "
        f"gym.make('UT3Stream-Folder-v0', path='{args.out}', format='{args.format}', "
        f"length={len(stream)})"
    )
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from ut3_gym import bench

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
        from ut3_gym.objectives import OBJECTIVES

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
        table.to_csv(args.out, index=False)
        print(f"wrote {args.out}")
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    return 0


def _ttt_config(args: argparse.Namespace):
    from dataclasses import replace

    from ut3_gym.ttt import TTTConfig

    overrides = {"lr": args.lr, "params": args.params}
    if args.bn_momentum is not None:
        overrides["bn_momentum"] = None if args.bn_momentum < 0 else args.bn_momentum
    return replace(TTTConfig(), **{k: v for k, v in overrides.items() if v is not None})


def _cmd_ttt_curve(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ut3_gym.curves import plot_curve, ttt_curve
    from ut3_gym.model.checkpoint import load_checkpoint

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
    out.parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(out, index=False)
    png = plot_curve(table, out.with_suffix(".png"))
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    print(f"wrote {out} and {png}")
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ut3_gym.profile import measure_profile

    profile = measure_profile(name=args.name, threads=args.threads, checkpoint=args.checkpoint)
    from ut3_gym.io import atomic_write

    out = Path(args.out or f"{args.name}.json")
    recorded = {**json.loads(profile.to_json()), "sha256": profile.digest()}  # checked on load
    text = json.dumps(recorded, indent=2, sort_keys=True) + "\n"
    atomic_write(out, lambda f: f.write(text.encode()))
    print(profile.to_json(), end="")
    print(f"wrote {out}; use it with gym.make(..., profile={str(out)!r})")
    return 0


def _cmd_tabulate(args: argparse.Namespace) -> int:

    from ut3_gym import tables
    from ut3_gym.tasks import get_task, tasks
    from ut3_gym.world.stream import cache_dir

    if args.task is not None:
        names = [args.task]
    else:  # every task a table exists for: synthetic streams, scratch init
        names = [t for t, s in tasks().items() if s.kind == "synthetic" and s.env.init == "scratch"]
    # Test tables ship with the package (packed, the size budget); train and val tables go to
    # the cache, every column float32.
    out = args.out or str(tables.SHIPPED_TABLES if args.split == "test" else cache_dir() / "tables")
    for name in names:
        spec = get_task(name)
        seeds = args.seeds if args.seeds is not None else list(spec.split_seeds(args.split))
        paths = tables.tabulate(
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
    from pathlib import Path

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
        )
        from ut3_gym.leaderboard.fresh import fresh_streams

        about = {
            "command": f"ut3-gym leaderboard --fresh {args.fresh} --draw {args.draw}"
            + (f" --fresh-length {args.fresh_length}" if args.fresh_length else "")
            + (f" --tasks {','.join(args.tasks)}" if args.tasks else ""),
            "n": args.fresh,
            "draw": args.draw,
            "length": args.fresh_length,
            "streams": fresh_streams(args.fresh, args.draw, args.tasks),
            "tabulate_s": round(times["tabulate"], 1),
            "board_s": round(times["board"], 1),
            "kendall_tau": round(times["tau"], 3),
        }
        (fresh_out / "fresh.json").write_text(json.dumps(about, indent=1) + "\n")
        side.to_csv(fresh_out / "side_by_side.csv", float_format="%.6g", index_label="entry")
        print(f"overall score, public test board vs {args.fresh} fresh streams a task (draw "
              f"{args.draw}; {fresh_out}):")  # fmt: skip
        print(side.to_string(float_format=lambda v: f"{v:.3f}"))
        print(
            f"Kendall's τ of the two rankings: {times['tau']:.2f}; fresh tables "
            f"{times['tabulate']:.0f} s, fresh board {times['board']:.0f} s"
        )
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from ut3_gym.info import print_info

    return print_info(as_json=args.json)


def scheduler_config(args: argparse.Namespace) -> Any:
    """The :class:`~ut3_gym.sb3.SchedulerConfig` a ``train-scheduler`` command line asks for."""
    from ut3_gym.sb3 import SchedulerConfig

    replace = dataclasses.replace

    cfg = replace(SchedulerConfig(), algo=args.algo, protocol=args.protocol)
    if args.timesteps is not None:
        cfg = replace(cfg, timesteps=args.timesteps)
    if args.seed is not None:
        cfg = replace(cfg, seed=args.seed)
    keys = {f.name for f in dataclasses.fields(SchedulerConfig)} - {"algo", "protocol"}
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep or key not in keys:
            raise ValueError(f"--set takes KEY=VALUE with KEY one of {sorted(keys)}; got {item!r}")
        kind = type(getattr(cfg, key))
        try:
            parsed = kind(value) if kind is not int else float(value)  # 1e6 is an int too
            if kind is int and parsed != int(parsed):
                raise ValueError(f"{key} takes an integer")
            cfg = replace(cfg, **{key: kind(parsed)})
        except (ValueError, OverflowError) as err:
            raise ValueError(f"--set {item}: {err}") from err
    return cfg


def _cmd_train_scheduler(args: argparse.Namespace) -> int:
    from ut3_gym.sb3 import train_scheduler

    manifest = train_scheduler(scheduler_config(args), out=args.out)
    print(json.dumps(manifest["validation_normalized_score"], indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ut3-gym",
        description="A Gymnasium benchmark for compute-aware test-time adaptation (UT³).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("render", help="write a contact sheet of one stream (PNG)")
    p.add_argument("--task", default="Night", help="task name (see envs/)")
    p.add_argument("--seed", type=_seed, default=0, help="stream seed (any non-negative int)")
    p.add_argument("--length", type=_length, default=None, help="frames (default: the task's)")
    p.add_argument(
        "--frames", type=_bounded("sheet_frames"), default=6, help="frames shown on the sheet"
    )
    p.add_argument("--out", default="sheet.png", help="output PNG")
    p.set_defaults(func=_cmd_render)

    p = sub.add_parser(
        "export", help="write a rendered stream in a recorded layout (shift, kitti, folder, …)"
    )
    p.add_argument("--task", default="Night", help="task name (see envs/)")
    p.add_argument("--seed", type=_seed, default=0, help="stream seed")
    p.add_argument("--length", type=_length, default=None, help="frames (default: the task's)")
    p.add_argument(
        "--format", required=True, help="a recorded layout of ut3_gym.world.recorded.FORMATS"
    )
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("bench", help="benchmarks, printed with a ratio to a reference")
    p.add_argument(
        "what", choices=["world", "env", "ttt", "streaming", "tabulate"], help="what to benchmark"
    )
    p.add_argument("--task", default="Night")
    p.add_argument("--frames", type=_frames, default=None, help="frames (world: 40, tabulate: 100)")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("pretrain", help="train the source checkpoint on Clear train streams")
    p.add_argument("--out", default=None, help="checkpoint path (default: the shipped one)")
    p.add_argument("--seed", type=_seed, default=None)
    p.add_argument("--steps", type=_bounded("steps"), default=None, help="optimizer steps")
    p.add_argument(
        "--streams", type=_bounded("train_streams"), default=None, help="training streams"
    )
    p.add_argument("--stream-length", type=_length, default=None, help="frames per training stream")
    p.add_argument("--batch", type=_bounded("batch"), default=None)
    p.add_argument(
        "--calibrate-only",
        action="store_true",
        help="keep the checkpoint's weights, redo only its entropy calibration (tables stay valid)",
    )
    p.set_defaults(func=_cmd_pretrain)

    p = sub.add_parser("eval-source", help="the source model per task (the paper's Table 1)")
    p.add_argument("--seeds", type=_int_list, default=None, help="default: each task's test seeds")
    p.add_argument("--tasks", type=_str_list, default=["Clear", "Night", "Foggy", "Rainy"])
    p.add_argument("--length", type=_length, default=None)
    p.add_argument("--checkpoint", default=None, help="default: the shipped checkpoint")
    p.add_argument("--out", default=None, help="CSV path")
    p.set_defaults(func=_cmd_eval_source)

    p = sub.add_parser("ttt-curve", help="TTT on every frame against k (the paper's Figure 4)")
    p.add_argument("--task", default="Night")
    p.add_argument("--seeds", type=_int_list, default=None, help="default: the task's test seeds")
    p.add_argument(
        "--objectives", type=_str_list, default=None, help="comma-separated (default: all)"
    )
    p.add_argument("--ks", type=_ks, default=[0, 1, 2, 4, 8, 16, 32])
    p.add_argument("--init", choices=["scratch", "warm"], default="scratch")
    p.add_argument("--length", type=_length, default=None)
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--lr", type=_finite, default=None, help="override the TTT learning rate")
    p.add_argument("--bn-momentum", type=_finite, default=None, help="negative: BatchNorm frozen")
    p.add_argument("--params", choices=["all", "norm"], default=None)
    p.add_argument("--every", type=_frames, default=1, help="scratch: every n-th eligible frame")
    p.add_argument("--out", default="curve.csv", help="CSV path; the PNG goes next to it")
    p.set_defaults(func=_cmd_ttt_curve)

    p = sub.add_parser("calibrate", help="measure a device profile (ms per pass and step)")
    p.add_argument("--name", default="local")
    p.add_argument(
        "--threads", type=_threads, default=None, help="torch threads (default: torch's)"
    )
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--out", default=None, help="JSON path (default: <name>.json)")
    p.set_defaults(func=_cmd_calibrate)

    p = sub.add_parser("tabulate", help="exact replay tables of a task's streams")
    p.add_argument("--task", default=None, help="default: every task with tables")
    p.add_argument("--split", default="test", choices=["train", "val", "test"])
    p.add_argument("--seeds", type=_int_list, default=None, help="default: the split's seeds")
    p.add_argument("--length", type=_length, default=None)
    p.add_argument("--out", default=None, help="default: the shipped folder (test), else the cache")
    p.add_argument("--engine", choices=["local", "ray"], default="local")
    p.add_argument("--workers", type=_workers, default=None)
    p.add_argument("--checkpoint", default=None)
    p.add_argument(
        "--precision",
        choices=["float32", "packed"],
        default=None,
        help="default: packed in the shipped folder, else float32",
    )
    p.add_argument("--threads", type=_threads, default=None, help="torch threads per worker")
    p.set_defaults(func=_cmd_tabulate)

    p = sub.add_parser("leaderboard", help="rank every entry in policies/ on every task")
    p.add_argument("--tasks", type=_str_list, default=None, help="default: all tasks")
    p.add_argument("--engine", choices=["local", "ray"], default="local")
    p.add_argument("--workers", type=_workers, default=1)
    p.add_argument(
        "--out",
        default=None,
        help="folder the board is written to (default: the --policies folder, else the current "
        "directory)",
    )
    p.add_argument(
        "--policies",
        default=None,
        help="folder of entry TOML files (default: the shipped policies/; never and oracle are "
        "added from there when missing)",
    )
    p.add_argument("--traces", default=None, help="live-trace cache folder (default: OUT/traces)")
    p.add_argument(
        "--fresh",
        type=_bounded("fresh"),
        default=None,
        metavar="N",
        help="also rank on N unseen streams per task (tabulated into the cache), beside the board",
    )
    p.add_argument("--draw", type=_seed, default=0, metavar="S", help="which fresh streams")
    p.add_argument(
        "--fresh-length", type=_length, default=None, help="[frames] of the fresh streams"
    )
    p.add_argument(
        "--speeds",
        type=_speeds,
        default=(1.0, 4.0),
        help="device speed-ups of the streaming board (default 1,4; none: no streaming board)",
    )
    p.set_defaults(func=_cmd_leaderboard)

    p = sub.add_parser("train-scheduler", help="train the learned SB3 scheduler")
    p.add_argument("--algo", choices=["ppo", "dqn"], default="ppo")
    p.add_argument(
        "--protocol",
        choices=["lambda", "streaming"],
        default="lambda",
        help="lambda: UT3Stream (−abs_rel − λ·ms); streaming: UT3StreamRT (stale depth, no λ)",
    )
    p.add_argument("--timesteps", type=_bounded("timesteps"), default=None)
    p.add_argument("--seed", type=_seed, default=None)
    p.add_argument("--out", default=None, help="default: policies/sb3_<algo>.zip (…_streaming.zip)")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a SchedulerConfig field (repeatable), e.g. --set n_epochs=5",
    )
    p.set_defaults(func=_cmd_train_scheduler)

    p = sub.add_parser(
        "info", help="version, checkpoint, profile, tables and cache of this install"
    )
    p.add_argument("--json", action="store_true", help="one JSON object instead of text")
    p.set_defaults(func=_cmd_info)

    return parser


FILE_OUTPUTS = ("render", "eval-source", "ttt-curve", "calibrate", "pretrain", "train-scheduler")
"""Commands whose ``--out`` is a file (the others write a folder)."""
PROFILE_NAME = r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}"
"""A device profile's name (``calibrate --name``): it becomes a file name."""


def precheck(args: argparse.Namespace) -> None:
    """Everything a command line can be refused for, checked before any work (one-line
    ``ValueError`` / ``OSError``): output paths (file or folder, writable), names, checkpoint
    paths, task names and flag combinations. Ranges are checked by the argument types."""
    import re
    from pathlib import Path

    cmd = args.command
    out = getattr(args, "out", None)
    if cmd == "calibrate":
        if not re.fullmatch(PROFILE_NAME, args.name):
            raise ValueError(
                f"--name {args.name!r} must be a plain name ({PROFILE_NAME}); "
                "give a path with --out"
            )
        out = out if out is not None else f"{args.name}.json"
    if out is not None:
        if not str(out).strip():
            raise ValueError("--out is empty; give a path")
        kind = "file" if cmd in FILE_OUTPUTS else "folder"
        if kind == "file" and Path(out).is_dir():
            raise IsADirectoryError(f"--out {out} is a folder; {cmd} writes a file: name it")
        if kind == "folder" and Path(out).exists() and not Path(out).is_dir():
            raise NotADirectoryError(f"--out {out} is a file; {cmd} writes a folder")
        suffix = {"pretrain": ".pt", "ttt-curve": ".csv", "train-scheduler": ".zip"}.get(cmd)
        if suffix and Path(out).suffix != suffix:
            # pretrain writes <out>.json beside its checkpoint, ttt-curve <out>.png beside its
            # CSV, train-scheduler .json and .toml beside its zip: another suffix would write
            # the second file over the first, or over a file of the user's.
            raise ValueError(f"--out {out}: {cmd} writes a {suffix} file; name it *{suffix}")
        if cmd == "export" and Path(out).is_dir() and any(Path(out).iterdir()):
            raise FileExistsError(
                f"--out {out} is a folder that is not empty; export writes a new one"
            )
        check_writable(out)
    if cmd == "leaderboard":
        from ut3_gym.leaderboard.board import check_board_folder

        # The folder _cmd_leaderboard writes to; a user's files there are never replaced.
        check_board_folder(Path(out or args.policies or Path.cwd()))
        if args.fresh:
            check_board_folder(Path(out or args.policies or Path.cwd()) / "fresh")
    if getattr(args, "traces", None):
        check_writable(args.traces)
    checkpoint = getattr(args, "checkpoint", None)
    if checkpoint is not None:
        if Path(checkpoint).is_dir():
            raise IsADirectoryError(f"--checkpoint {checkpoint} is a folder, not a checkpoint")
        if not Path(checkpoint).is_file():
            raise FileNotFoundError(f"--checkpoint {checkpoint} does not exist")
    cores = os.cpu_count() or 1
    if (getattr(args, "workers", None) or 1) > 4 * cores:
        # Each worker holds the network and its tables (≈ 400 MB): more than a few a core only
        # exhausts memory.
        raise ValueError(f"--workers {args.workers}: at most {4 * cores} on this machine")
    if cmd == "tabulate" and args.task is None and args.seeds is not None:
        raise ValueError("--seeds needs --task (seeds differ between tasks)")
    if getattr(args, "task", None) is not None or getattr(args, "tasks", None):
        from ut3_gym.tasks import get_task

        for name in [getattr(args, "task", None), *(getattr(args, "tasks", None) or [])]:
            if name is not None:
                get_task(name)  # an unknown name lists the valid ones
    if cmd == "train-scheduler":
        scheduler_config(args)  # --set values through the schema, before any tabulation
    if cmd == "ttt-curve":
        _ttt_config(args)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Handler = args.func
    try:
        precheck(args)
        return func(args)
    except Exception as err:
        if not _own_error(err):
            raise
        message = " ".join(str(err).split()) or type(err).__name__
        print(f"ut3-gym {args.command}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
