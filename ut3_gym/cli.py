"""The ``ut3-gym`` command: one subcommand per job (render, bench, pretrain, eval-source, …).

Each subcommand parses its arguments into a small dataclass-like namespace and calls into the
package; the logic lives in the modules, the CLI only wires it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

Handler = Callable[[argparse.Namespace], int]


def _int_list(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError as err:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from err


def _str_list(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def _cmd_render(args: argparse.Namespace) -> int:
    from ut3_gym.world import make_stream
    from ut3_gym.world.sheet import contact_sheet

    stream = make_stream(args.task, args.seed, args.length)
    path = contact_sheet(stream, args.out, n_frames=args.frames)
    print(f"wrote {path} ({stream.task}, seed {stream.seed}, {len(stream)} frames)")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from ut3_gym import bench

    if args.what == "world":
        timing = bench.bench_world(task=args.task, frames=args.frames)
        print(timing.line("frame"))
        return 0
    raise SystemExit(f"unknown benchmark {args.what!r}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ut3-gym",
        description="A Gymnasium benchmark for compute-aware test-time adaptation (UT³).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("render", help="write a contact sheet of one stream (PNG)")
    p.add_argument("--task", default="Night", help="task name (see envs/)")
    p.add_argument("--seed", type=int, default=0, help="stream seed (any non-negative int)")
    p.add_argument("--length", type=int, default=None, help="frames (default: the task's)")
    p.add_argument("--frames", type=int, default=6, help="frames shown on the sheet")
    p.add_argument("--out", default="sheet.png", help="output PNG")
    p.set_defaults(func=_cmd_render)

    p = sub.add_parser("bench", help="benchmarks, printed with a ratio to a reference")
    p.add_argument("what", choices=["world"], help="what to benchmark")
    p.add_argument("--task", default="Night")
    p.add_argument("--frames", type=int, default=40)
    p.set_defaults(func=_cmd_bench)

    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Handler = args.func
    try:
        return func(args)
    except ValueError as err:
        print(f"ut3-gym {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
