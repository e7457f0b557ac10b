"""Everything a command line can be refused for, checked before any work (:func:`precheck`)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from ut3_gym._internal.paths import path_kind, user_path
from ut3_gym._internal.schema import check_table_length
from ut3_gym.agents.sb3.train import SCHEDULER_KIND
from ut3_gym.cli.args import check_writable
from ut3_gym.cli.commands import _ttt_config, scheduler_config
from ut3_gym.model.checkpoint import CHECKPOINT_KIND
from ut3_gym.ttt.cost import PROFILE_NAME
from ut3_gym.ttt.curves import COLUMNS

FILE_OUTPUTS = ("render", "eval-source", "ttt-curve", "calibrate", "pretrain", "train-scheduler")
"""Commands whose ``--out`` is a file (the others write a folder)."""

_KINDS = {"pretrain": CHECKPOINT_KIND, "train-scheduler": SCHEDULER_KIND}
"""The ``kind`` of the manifest each command writes beside its output."""


def _ours(cmd: str, out: Path, sib: Path) -> bool:
    """Whether ``out`` and its sibling ``sib`` are what ``cmd`` writes (a rerun replaces them):
    a manifest of the command's kind, the entry train-scheduler writes, a ttt-curve CSV and a
    PNG the project wrote beside it. Reads at most a few kB of each; never raises."""
    from ut3_gym._internal.files import read_json, read_small
    from ut3_gym._internal.plotting import is_own_picture

    try:
        if not (out.is_file() and sib.is_file()):
            return False
        if sib.suffix == ".json":
            manifest = read_json(sib)
            return isinstance(manifest, dict) and manifest.get("kind") == _KINDS.get(cmd)
        head = read_small(sib, 1 << 20)[:64]
        if sib.suffix == ".toml":
            return head.startswith(b'name = "learned-')
        with out.open("rb") as f:  # ttt-curve: its CSV's header, and a PNG
            first = f.readline(4096).decode("utf-8", "replace").strip()
        return first == ",".join(COLUMNS) and is_own_picture(sib)
    except (OSError, ValueError, TypeError):
        return False


def _own_output(cmd: str, out: Path) -> bool:
    """Whether the existing file ``out`` is what ``cmd`` writes there (a rerun replaces it; any
    other file is the user's): a checkpoint or a scheduler zip with its manifest beside it, a
    CSV with the command's header, a PNG the project wrote, a device profile. Never raises."""
    from ut3_gym._internal.plotting import is_own_picture

    if cmd in _KINDS:
        return _ours(cmd, out, out.with_suffix(".json"))
    if cmd == "render":
        return is_own_picture(out)
    if cmd == "calibrate":
        return True  # checked above, where the profile's own name is known
    from ut3_gym.model.evaluate import COLUMNS as EVAL_COLUMNS

    header = ",".join(COLUMNS if cmd == "ttt-curve" else EVAL_COLUMNS)
    try:
        with out.open("rb") as f:
            return out.is_file() and f.readline(4096).decode("utf-8", "replace").strip() == header
    except OSError:
        return False


def precheck(args: argparse.Namespace) -> None:
    """Everything a command line can be refused for, checked before any work (one-line
    ``ValueError`` / ``OSError``): output paths (file or folder, writable), names, checkpoint
    paths, task names and flag combinations. Ranges are checked by the argument types."""
    import re

    cmd = args.command
    for flag in ("out", "traces", "checkpoint", "policies"):  # '~' as a shell would expand it
        value = getattr(args, flag, None)
        if isinstance(value, str) and value.startswith("~"):
            setattr(args, flag, str(user_path(value, f"--{flag}")))
    out = getattr(args, "out", None)
    if cmd == "calibrate":
        if not re.fullmatch(PROFILE_NAME, args.name):
            raise ValueError(
                f"--name {args.name!r} must be a plain name ({PROFILE_NAME}); "
                "give a path with --out"
            )
        from ut3_gym._internal.paths import PROFILES_DIR

        shipped = {f.stem.lower() for f in PROFILES_DIR.glob("*.json")}
        if args.name.lower() in shipped:  # one name, one set of costs
            raise ValueError(
                f"--name {args.name} is a shipped profile's name; a measured profile needs its "
                "own (results name the profile they were charged by)"
            )
        out = out if out is not None else f"{args.name}.json"
        if user_path(out, "--out", resolve=True).parent == PROFILES_DIR.resolve():
            raise ValueError(
                f"--out {out} is in the shipped profiles folder; a measured profile goes "
                "elsewhere (the shipped ones price every default score)"
            )
        if Path(out).is_file():  # a rerun replaces its profile; any other file is the user's
            from ut3_gym._internal.files import read_json

            try:
                found = read_json(out)
                ours = isinstance(found, dict) and "ms_step" in found
            except (OSError, ValueError, TypeError):
                ours = False
            if not ours:
                raise FileExistsError(
                    f"{out} exists and is no device profile; calibrate would replace it: move "
                    "it or give --out"
                )
    if out is not None:
        if not str(out).strip():
            raise ValueError("--out is empty; give a path")
        kind = "file" if cmd in FILE_OUTPUTS else "folder"
        if kind == "file" and Path(out).is_dir():
            raise IsADirectoryError(f"--out {out} is a folder; {cmd} writes a file: name it")
        if kind == "folder" and Path(out).exists() and not Path(out).is_dir():
            raise NotADirectoryError(f"--out {out} is {path_kind(out)}; {cmd} writes a folder")
        suffix = {"pretrain": ".pt", "ttt-curve": ".csv", "train-scheduler": ".zip"}.get(cmd)
        suffix = ".json" if cmd == "calibrate" else suffix  # profile= reads *.json paths only
        suffix = {"render": ".png", "eval-source": ".csv"}.get(cmd, suffix)  # as they write
        if suffix and Path(out).suffix != suffix:
            # pretrain writes <out>.json beside its checkpoint, ttt-curve <out>.png beside its
            # CSV, train-scheduler .json and .toml beside its zip: another suffix would write
            # the second file over the first, or over a file of the user's.
            raise ValueError(f"--out {out}: {cmd} writes a {suffix} file; name it *{suffix}")
        siblings: dict[str, tuple[str, ...]] = {"pretrain": (".json",), "ttt-curve": (".png",)}
        siblings["train-scheduler"] = (".json", ".toml")
        for sib in (Path(out).with_suffix(x) for x in siblings.get(cmd, ())):
            # A rerun replaces the pair it wrote; a file beside a new output, or one that is
            # not what the command writes there, is the user's.
            if os.path.lexists(sib) and not (Path(out).exists() and _ours(cmd, Path(out), sib)):
                raise FileExistsError(
                    f"--out {out}: {cmd} also writes {sib}, which exists and is not this "
                    "command's earlier output; move it or name another --out"
                )
        if kind == "file" and os.path.lexists(out) and not _own_output(cmd, Path(out)):
            what = "exists" if os.path.exists(out) else f"is {path_kind(out)}"
            raise FileExistsError(
                f"--out {out} {what} and is not an earlier output of {cmd}; {cmd} would "
                "replace it: move it or name another --out"
            )
        if cmd == "export" and Path(out).is_dir() and any(Path(out).iterdir()):
            raise FileExistsError(
                f"--out {out} is a folder that is not empty; export writes a new one"
            )
        check_writable(out)
        if cmd == "export":  # written beside the folder and renamed into place
            check_writable(str(user_path(out, "--out", resolve=True).parent))
    if cmd == "leaderboard":
        from ut3_gym.leaderboard.board import OUTPUTS, check_board_folder
        from ut3_gym.leaderboard.fresh import FRESH_OUTPUTS, fresh_streams
        from ut3_gym.tasks import get_task, tasks

        for name in args.tasks or sorted(tasks()):  # its oracle needs a table, which warm lacks
            if get_task(name).env.init == "warm":
                raise ValueError(
                    f"task {name} uses warm init, which has no table, and the board's oracle "
                    'replays tables: leave it out of --tasks (or set init = "scratch" in its '
                    "task file)"
                )
        # The folder _cmd_leaderboard writes to; a user's files there are never replaced.
        board = Path(out or args.policies or Path.cwd())
        check_board_folder(board)
        if args.fresh:
            fresh_streams(args.fresh, args.draw or 0, args.tasks)  # a recorded task has none
            check_board_folder(board / "fresh", (*OUTPUTS, *FRESH_OUTPUTS))
        traces = board / "traces"
        if args.traces is None and os.path.lexists(traces) and not traces.is_dir():
            raise NotADirectoryError(
                f"{traces} is {path_kind(traces)}; the board keeps its live traces in that "
                "folder: move it or give --traces DIR"
            )
    if getattr(args, "engine", None) == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise ValueError('--engine ray needs Ray: pip install "ut3-gym[ray]"')
    if getattr(args, "traces", None):
        if Path(args.traces).exists() and not Path(args.traces).is_dir():
            raise NotADirectoryError(
                f"--traces {args.traces} is {path_kind(args.traces)}; the trace cache is a folder"
            )
        check_writable(args.traces, "--traces")
    checkpoint = getattr(args, "checkpoint", None)
    if checkpoint is not None:
        what = path_kind(checkpoint)
        if what == "a folder":
            raise IsADirectoryError(f"--checkpoint {checkpoint} is a folder, not a checkpoint")
        if what == "missing":
            raise FileNotFoundError(f"--checkpoint {checkpoint} does not exist")
        if what != "a file":
            raise ValueError(f"--checkpoint {checkpoint} is {what}, not a checkpoint file")
    cores = os.cpu_count() or 1
    if (getattr(args, "workers", None) or 1) > 4 * cores:
        # Each worker holds the network and its tables (≈ 400 MB): more than a few a core only
        # exhausts memory.
        raise ValueError(f"--workers {args.workers}: at most {4 * cores} on this machine")
    if cmd == "leaderboard" and args.fresh_length is not None and args.fresh is None:
        raise ValueError("--fresh-length sets the length of --fresh N streams; pass --fresh N")
    if cmd == "leaderboard" and args.draw is not None and args.fresh is None:
        raise ValueError("--draw picks which --fresh N streams are drawn; pass --fresh N")
    if cmd == "leaderboard" and args.draw is None:
        args.draw = 0
    if cmd == "bench" and args.frames is not None and args.what not in ("world", "tabulate"):
        raise ValueError(
            f"--frames sets the frames of bench world and bench tabulate; bench {args.what} "
            "runs a fixed workload (leave --frames out)"
        )
    if cmd == "ttt-curve" and args.objectives:  # checked before the first stream is adapted
        from ut3_gym.ttt.objectives import get_objective

        for name in args.objectives:
            get_objective(name)
    if cmd == "bench" and args.what == "tabulate" and args.frames is not None:
        check_table_length(args.frames, "bench tabulate --frames")
    if cmd == "bench" and args.what == "env":  # it plays train streams, which a held-out task lacks
        from ut3_gym.tasks import get_task

        if get_task(args.task).held_out is not None:
            raise ValueError(
                f"bench env --task {args.task}: a held-out task has no train split, which bench "
                "env plays; name a seen task"
            )
    if cmd == "pretrain":
        _check_pretrain(args)
    if cmd == "ttt-curve" and args.init == "warm" and args.every != 1:
        raise ValueError(
            "--every thins the frames of --init scratch; --init warm adapts on every frame in "
            "turn (leave --every out)"
        )
    if cmd == "render" and args.frames is not None:
        from ut3_gym.tasks import get_task

        length = args.length or get_task(args.task).length
        if args.frames > length:
            raise ValueError(
                f"--frames {args.frames}: the sheet shows frames of the stream, which has "
                f"{length}; at most {length}"
            )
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
        from ut3_gym.tasks import get_task

        spec = get_task(args.task)
        if spec.kind == "folder":  # its frames' intensity is unknown: none would be scored
            raise ValueError(
                f"ttt-curve scores the frames of a known shift intensity (≥ 0.5); task "
                f"{args.task} is recorded data, whose intensity is unknown: give a synthetic task"
            )
        length = args.length or spec.length
        if args.every > length:
            raise ValueError(f"--every {args.every}: at most the stream's {length} frames")


def _check_pretrain(args: argparse.Namespace) -> None:
    """``pretrain``'s flags: ``--calibrate-only`` reads only ``--streams`` (which train seeds
    the calibration excludes), and the streams fit the split beside its calibration streams."""
    from ut3_gym.model.pretrain_config import PretrainConfig, calibration_seeds

    if args.calibrate_only:
        ignored = [f"--{f.replace('_', '-')}" for f in ("steps", "batch", "stream_length", "seed")]
        given = [flag for flag in ignored if getattr(args, flag[2:].replace("-", "_")) is not None]
        if given:
            raise ValueError(
                f"--calibrate-only keeps the checkpoint's weights and redoes only its entropy "
                f"calibration; {', '.join(given)} set training (leave them out)"
            )
    if args.streams is not None:
        from dataclasses import replace

        calibration_seeds(replace(PretrainConfig(), n_streams=args.streams))
    if not args.calibrate_only:
        from dataclasses import replace

        from ut3_gym.model.checkpoint import SOURCE_CHECKPOINT
        from ut3_gym.model.pretrain import check_work

        sizes = {"n_streams": args.streams, "stream_length": args.stream_length}
        cfg = replace(PretrainConfig(), **{k: v for k, v in sizes.items() if v is not None})
        check_work(cfg, Path(args.out or SOURCE_CHECKPOINT).with_suffix(".work"))
