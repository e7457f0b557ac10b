"""Tabulation: every outcome a scratch-mode episode can reach on a stream, computed by the
network once and written as a table (:func:`compute_table`, :func:`tabulate`)."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.paths import SHIPPED_TABLES, path_kind
from ut3_gym._internal.runner import run_jobs
from ut3_gym._internal.schema import BOUNDS, check_table_length
from ut3_gym.metrics import (
    frame_errors,
    frame_targets,
    lag_targets,
    lagged_errors,
)
from ut3_gym.model.checkpoint import SourceModel, load_checkpoint, source_model
from ut3_gym.model.inference import frame_masks, infer, sound, to_tensor, torch_threads
from ut3_gym.replay.storage import N_COLS, PRECISIONS, check_replaceable, n_rows, pack
from ut3_gym.replay.tables import (
    ForeignTableError,
    TableError,
    load_table,
    row_of,
    table_key,
    write_table,
)
from ut3_gym.tasks import TaskSpec, get_task
from ut3_gym.ttt.clock import LAG_MAX
from ut3_gym.ttt.engine import DivergedError, TTTConfig, TTTEngine
from ut3_gym.ttt.frames import frame_from_stream
from ut3_gym.world.stream import make_stream


@dataclass
class Work:
    """What one tabulation did and where its time went (:func:`compute_table` fills it)."""

    passes: int = 0
    """Inference passes (one frame under one weight state; a cell each)."""
    batches: list[int] | None = None
    """Sizes of the inference batches, in order."""
    steps: int = 0
    """TTT steps (one run of max(ks) steps per keyframe)."""
    keyframes: list[int] | None = None
    infer_s: float = 0.0
    """[s] in inference passes."""
    ttt_s: float = 0.0
    """[s] in TTT runs."""
    metrics_s: float = 0.0
    """[s] scoring depth maps against the ground truth (all lags)."""
    wall_s: float = 0.0


def tabulated_ttt(spec: TaskSpec) -> TTTConfig:
    """The TTT settings a task's tables hold (``tabulate`` computes them so): the defaults with
    the task's objective. An env with other settings (another objective, a ``ttt_config``) has
    no table and steps live."""
    return TTTConfig(objective=spec.env.objective)


@checked
def compute_table(
    spec: TaskSpec,
    seed: int,
    length: int,
    source: SourceModel,
    ttt: TTTConfig,
    batch: int = 50,
    progress: bool = False,
    keyframes: list[int] | None = None,
    work: Work | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Every cell of one stream: (cells [n_rows, N_COLS] float32, adapt_ms [T, |K|]).

    For each keyframe j one run of max(k) steps yields every k (exact prefixes); each adapted
    state is then evaluated on frames j..T−1 in batches (BatchNorm in eval mode, so batching
    does not change the values). ``keyframes`` restricts the (j, k) blocks computed (the rest
    stay zero): a cheap spot check of a shipped table. ``work`` is filled with the counts and
    the time split (``ut3-gym bench tabulate``).
    """
    check_table_length(length, f"{spec.name} stream {seed}")
    source.check_size(spec.height, spec.width, f"task {spec.name}'s frames")
    batch = int(batch)  # the signature's check (@checked) took numpy integers as well
    if batch < 1:
        raise ValueError(f"compute_table: batch = {batch!r}; valid: an integer ≥ 1 frames")
    keyframes = None if keyframes is None else [int(j) for j in keyframes]
    bad = [j for j in keyframes or () if not 0 <= j < length]
    if bad:
        raise ValueError(f"compute_table: keyframes {bad[:5]}; valid: frames 0 … {length - 1}")
    t_start = time.perf_counter()
    w = work if work is not None else Work()
    w.batches, w.keyframes = [], list(range(length) if keyframes is None else keyframes)
    stream = make_stream(spec, seed, length)
    ks = tuple(spec.env.ks)
    T, nk = len(stream), len(ks)
    engine = TTTEngine(source, ttt)
    x_all = to_tensor(stream.rgb)  # [T, 3, H, W]
    H, W = x_all.shape[2:]
    masks_all = frame_masks(engine.model, stream.seed, list(range(T)), -1, H, W)
    cells = np.zeros((n_rows(T, nk), N_COLS), np.float32)
    adapt_ms = np.zeros((T, nk), np.float32)

    truth = frame_targets(stream.depth, stream.valid)  # prepared once: ~3x cheaper metrics
    targets = lag_targets(stream.depth, stream.valid)

    def evaluate(t0: int, weights: str) -> np.ndarray:
        out = []
        for a in range(t0, T, batch):
            b = min(T, a + batch)
            c0 = time.perf_counter()
            inf = infer(engine.model, x_all[a:b], masks_all[a:b])
            if not (sound(inf.depth) and torch.isfinite(inf.stats).all()):
                raise DivergedError(
                    f"{spec.name} stream {seed}: the prediction of frames {a}…{b - 1} under "
                    f"{weights} is not finite and positive"
                )
            pred = inf.depth.numpy()
            c1 = time.perf_counter()
            err = frame_errors(truth, pred, a)
            lag = lagged_errors(targets, pred, a, LAG_MAX)  # [n, L, 2]
            w.metrics_s += time.perf_counter() - c1
            w.infer_s += c1 - c0
            w.passes += b - a
            w.batches.append(b - a)  # type: ignore[union-attr]
            lag_cols = lag.transpose(0, 2, 1).reshape(len(pred), -1)  # abs_rel lags, a1 lags
            out.append(np.concatenate([err, inf.stats.double().numpy(), lag_cols], axis=1))
        return np.concatenate(out)

    engine.load(engine.source_state)
    cells[:T] = evaluate(0, "the source weights (before any TTT): the network itself is not sound")
    for j in tqdm(
        w.keyframes,
        desc=f"{spec.name}-{seed}",
        unit="keyframe",
        disable=not progress,
        leave=False,
    ):
        c0 = time.perf_counter()
        results = engine.adapt_many(frame_from_stream(stream, j), ks)
        w.ttt_s += time.perf_counter() - c0
        w.steps += max(ks)
        for i, k in enumerate(ks):
            engine.load(results[k].state)
            r0 = row_of(T, nk, j, i, j)
            cells[r0 : r0 + T - j] = evaluate(
                j, f"TTT-{k} at keyframe {j}: adaptation diverged (TTT {ttt}); lower lr"
            )
            adapt_ms[j, i] = results[k].ms
    w.wall_s = time.perf_counter() - t_start
    return cells, adapt_ms


def _tabulate_one(
    task: str,
    seed: int,
    length: int,
    out_dir: str,
    checkpoint: str | None,
    precision: str,
    threads: int,
) -> tuple[int, float, str]:
    """Tabulate one stream with ``threads`` torch threads (the caller's setting is restored:
    one worker runs in the caller's process)."""
    with torch_threads(threads):
        spec = get_task(task)
        source = load_checkpoint(checkpoint)
        ttt = tabulated_ttt(spec)
        key = table_key(spec, seed, length, source, ttt)
        t0 = time.perf_counter()
        work = Work()
        cells, adapt_ms = compute_table(spec, seed, length, source, ttt, work=work)
        wall = time.perf_counter() - t0
        stored = pack(cells) if precision == "packed" else cells.astype(np.float32)
        write_table(
            Path(out_dir),
            key,
            stored,
            {
                "wall_s": round(wall, 1),
                "threads": threads,
                "adapt_ms_mean": adapt_ms.mean(axis=0).tolist(),
                "work": {
                    "passes": work.passes,
                    "ttt_steps": work.steps,
                    "infer_s": round(work.infer_s, 1),
                    "ttt_s": round(work.ttt_s, 1),
                    "scoring_s": round(work.metrics_s, 1),
                },
                "rebuild": key.rebuild_command()
                + (f" --precision {precision}" if precision != "float32" else ""),
            },
        )
        return seed, wall, str(Path(out_dir) / key.filename())


@checked
def tabulate(
    task: str,
    seeds: list[int],
    length: int | None = None,
    out_dir: str | Path | None = None,
    engine: str = "local",
    workers: int | None = None,
    checkpoint: str | None = None,
    precision: str | None = None,
    progress: bool = True,
    threads: int | None = None,
) -> list[Path]:
    """Tabulate ``seeds`` of ``task``; streams whose valid table exists are skipped (resume).

    Args:
        engine: ``local`` (process pool) or ``ray`` (``pip install "ut3-gym[ray]"``).
        workers: parallel streams (default: as many as cores, up to the number of streams);
            torch threads per worker = ``threads`` or cores // workers.
        precision: a storage of :data:`PRECISIONS`: ``float32`` (every column exact) or
            ``packed`` (exact where observations and rewards read, 62 % of the size); default:
            ``packed`` in the shipped folder (its size budget), else ``float32``.
    """
    spec = get_task(task)
    if spec.env.init != "scratch":
        raise ValueError(f"task {task} uses warm init, which has no table")
    out = Path(out_dir) if out_dir is not None else SHIPPED_TABLES
    if precision is None:
        precision = "packed" if out.resolve() == SHIPPED_TABLES.resolve() else "float32"
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; valid: {list(PRECISIONS)}")
    for name, value in (("threads", threads), ("workers", workers)):  # types: @checked
        if value is not None:  # 10⁶ torch threads had segfaulted
            BOUNDS[name].check(value, name, "tabulate")
    if not seeds or len(set(seeds)) != len(seeds):  # a repeated seed had been tabulated twice
        raise ValueError(f"tabulate: seeds = {seeds!r}; valid: stream seeds, each once")
    from ut3_gym._internal.runner import ENGINES

    if engine not in ENGINES:  # checked before the resume skips every stream
        raise ValueError(f"tabulate: engine = {engine!r}; valid: {list(ENGINES)}")
    length = length if length is not None else spec.length
    check_table_length(length, f"tabulate {task}")
    source = source_model(checkpoint)
    if out.resolve() == SHIPPED_TABLES.resolve() and (
        source.weights_sha256 != source_model().weights_sha256
    ):  # the shipped folder holds the shipped network's tables; another's would replace them
        raise ValueError(
            f"--checkpoint {checkpoint} is another network than the shipped one, whose tables "
            f"{SHIPPED_TABLES} holds; give --out DIR (and tables=DIR to the env)"
        )
    for d in (out, out / task):  # both folders are written into; a file there fails only late
        if os.path.lexists(d) and not d.is_dir():
            raise NotADirectoryError(
                f"{d} is {path_kind(d)}; tabulate writes {task}'s tables into the folder "
                f"{out / task}: move it or give another --out"
            )
    ttt = tabulated_ttt(spec)
    todo, done = [], []
    for seed in seeds:
        key = table_key(spec, seed, length, source, ttt)
        path = out / key.filename()
        try:
            load_table(path, key)
            done.append(path)
        except ForeignTableError as err:  # sound, only not this configuration's: kept
            raise FileExistsError(
                f"{path} holds the table of {err.what}; a folder holds one configuration's "
                "tables, and tabulate would replace it: give another --out DIR (and "
                "$UT3_GYM_TABLES=DIR to the board and envs, or tables=DIR to one env), or remove "
                f"{path} if it is stale"
            ) from None
        except TableError:
            todo.append((seed, path))
    if not todo:
        return done
    for _, path in todo:  # a user's files of a table's name are never replaced
        check_replaceable(path)
    if spec.folder is not None:  # recorded data: every stream read (and cached) before any work
        for seed, _ in todo:
            make_stream(spec, seed, length)
    cores = os.cpu_count() or 1
    workers = max(1, min(workers or cores, len(todo)))
    threads = threads or max(1, cores // workers)
    args = [(task, s, length, str(out), checkpoint, precision, threads) for s, _ in todo]
    bar = tqdm(total=len(todo), desc=f"tabulate {task}", unit="stream", disable=not progress)
    results = run_jobs(
        _tabulate_one, args, engine, workers, ordered=False, ray_options={"num_cpus": threads}
    )
    for _, (_, _, p) in results:  # as each table is written
        done.append(Path(p))
        bar.update()
    bar.close()
    return done
