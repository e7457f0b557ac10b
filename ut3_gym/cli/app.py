"""The ``ut3-gym`` command: one subcommand per job (render, bench, pretrain, eval-source, …).

Each subcommand parses its arguments into a small dataclass-like namespace and calls into the
package; the logic lives in the modules, the CLI only wires it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ut3_gym.cli.args import (
    _bounded,
    _finite,
    _frames,
    _int_list,
    _ks,
    _length,
    _seed,
    _speeds,
    _str_list,
    _table_length,
    _threads,
    _workers,
)
from ut3_gym.cli.commands import (
    Handler,
    _cmd_bench,
    _cmd_calibrate,
    _cmd_eval_source,
    _cmd_export,
    _cmd_info,
    _cmd_leaderboard,
    _cmd_pretrain,
    _cmd_render,
    _cmd_tabulate,
    _cmd_train_scheduler,
    _cmd_ttt_curve,
)
from ut3_gym.cli.precheck import precheck
from ut3_gym.envs.protocols import board_protocol_names, board_protocols


def _own_error(err: BaseException) -> bool:
    """Whether ``err`` is one the CLI reports in one line: the project's error types and
    ``OSError``s (which name their path)."""
    from ut3_gym.model.checkpoint import CheckpointError
    from ut3_gym.replay.tables import TableError
    from ut3_gym.world.recorded import RecordedDataError

    # FloatingPointError: a network or an adaptation that gives non-finite values (DivergedError)
    own = ValueError | OSError | CheckpointError | TableError | RecordedDataError
    return isinstance(err, own | FloatingPointError)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ut3-gym",
        description="A Gymnasium benchmark for compute-aware test-time adaptation (UT³).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("render", help="write a contact sheet of one stream (PNG)")
    p.add_argument("--task", default="Night", help="task name (see envs/)")
    p.add_argument("--seed", type=_seed, default=0, help="stream seed (0 … 2147483647)")
    p.add_argument("--length", type=_length, default=None, help="frames (default: the task's)")
    p.add_argument(
        "--frames",
        type=_bounded("sheet_frames"),
        default=None,
        help="frames shown on the sheet (default: 6, or the stream's length if shorter)",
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
    p.add_argument(
        "--bn-momentum",
        type=_finite,
        default=None,
        help="negative: BatchNorm frozen (write it with '=': --bn-momentum=-1e-3)",
    )
    p.add_argument("--params", choices=["all", "norm"], default=None)
    p.add_argument(
        "--every", type=_bounded("stride"), default=1, help="scratch: every n-th eligible frame"
    )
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
    p.add_argument("--length", type=_table_length, default=None)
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
    p.add_argument("--draw", type=_seed, default=None, metavar="S", help="which fresh streams (0)")
    p.add_argument(
        "--fresh-length", type=_table_length, default=None, help="[frames] of the fresh streams"
    )
    p.add_argument(
        "--speeds",
        type=_speeds,
        default=(1.0, 4.0),
        help="device speed-ups of the streaming board (default 1,4; none: no streaming board)",
    )
    p.add_argument(
        "--no-clocks",
        dest="clocks",
        action="store_false",
        help="leave out the other clocks' sections (asynchronous, deadline misses, budgets), "
        "the rank table across protocols and the generalization section",
    )
    p.set_defaults(func=_cmd_leaderboard)

    p = sub.add_parser("train-scheduler", help="train the learned SB3 scheduler")
    p.add_argument("--algo", choices=["ppo", "dqn"], default="ppo")
    p.add_argument(
        "--protocol",
        choices=board_protocol_names(),
        default="lambda",
        help="the clock it trains on (its env ids): "
        + ", ".join(f"{p.name} ({p.id_prefix}-<Task>-v0)" for p in board_protocols()),
    )
    p.add_argument("--timesteps", type=_bounded("timesteps"), default=None)
    p.add_argument("--seed", type=_seed, default=None)
    p.add_argument(
        "--out", default=None, help="default: policies/sb3_<algo>[_<protocol>][_stream_obs].zip"
    )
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

    for command in sub.choices.values():
        command.set_defaults(command_parser=command)
    return parser


def _given_twice(parser: argparse.ArgumentParser, argv: Sequence[str]) -> str:
    """The first single-valued option ``argv`` gives more than once (argparse keeps the last
    silently: ``--task Night --task Foggy`` had played Foggy), or ``""``."""
    seen: set[str] = set()
    for token in argv:
        if token == "--":
            break
        if not token.startswith("--"):
            continue
        name = token.split("=", 1)[0]
        known = parser._option_string_actions  # argparse's table of option strings
        hits = [a for o, a in known.items() if o == name] or [
            a
            for o, a in known.items()
            if o.startswith(name)  # an abbreviation, as argparse
        ]
        if len({id(a) for a in hits}) != 1 or type(hits[0]).__name__ != "_StoreAction":
            continue
        if hits[0].dest in seen:
            return hits[0].option_strings[-1]
        seen.add(hits[0].dest)
    return ""


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # named by the command they were given to, as its other errors are
        args.command_parser.error(f"unrecognized arguments: {' '.join(extra)}")
    if twice := _given_twice(args.command_parser, sys.argv[1:] if argv is None else argv):
        args.command_parser.error(f"{twice} is given twice; give it once")
    func: Handler = args.func
    try:
        precheck(args)
        return func(args)
    except KeyboardInterrupt:  # Ctrl-C, or SIGINT to this process alone: no traceback
        print(f"ut3-gym {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:
        if not _own_error(err):
            raise
        message = " ".join(str(err).split()) or type(err).__name__
        print(f"ut3-gym {args.command}: error: {message}", file=sys.stderr)
        return 2
