"""The source model on each task: the paper's Table 1 for this world (``ut3-gym eval-source``)."""

from __future__ import annotations

import numpy as np
import pandas as pd
from tqdm import tqdm

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.schema import repeated
from ut3_gym.metrics import METRIC_NAMES, auroc, batch_errors
from ut3_gym.model.calibration import stream_stats
from ut3_gym.model.checkpoint import SourceModel
from ut3_gym.model.inference import to_tensor
from ut3_gym.tasks import get_task
from ut3_gym.world.stream import make_stream

SHIFT_THRESHOLD = 0.5
"""Frames of shifted tasks enter Table 1 when their intensity is at least this."""
COLUMNS = ("task", *METRIC_NAMES, "entropy_mean", "entropy_auroc", "frames")


@checked
def stream_errors(
    source: SourceModel, rgb: np.ndarray, depth: np.ndarray, valid: np.ndarray, batch: int = 50
) -> np.ndarray:
    """Per-frame depth metrics [T, 7] of the source model on one stream (``rgb`` [T, H, W, 3]
    uint8, ``depth`` and ``valid`` [T, H, W]; ``batch`` ≥ 1 frames)."""
    import torch

    if batch < 1:  # an integer: @checked
        raise ValueError(f"stream_errors: batch = {batch}; valid: an integer ≥ 1 frames")
    shapes = (np.shape(rgb), np.shape(depth), np.shape(valid))
    if len(shapes[0]) != 4 or shapes[0][3] != 3 or not shapes[1] == shapes[2] == shapes[0][:3]:
        raise ValueError(  # one frame had been read as a batch of 64 rows
            f"stream_errors: rgb {list(shapes[0])}, depth {list(shapes[1])}, valid "
            f"{list(shapes[2])}; valid: rgb [T, H, W, 3], depth and valid [T, H, W]"
        )
    if not len(rgb) or len(depth) != len(rgb) or len(valid) != len(rgb):
        raise ValueError(
            f"stream_errors: {len(rgb)} frames, {len(depth)} depths, {len(valid)} masks; valid: "
            "one of each per frame, at least one"
        )
    out = []
    with torch.no_grad():
        for a in range(0, len(rgb), batch):
            model = source.model
            x = to_tensor(rgb[a : a + batch])
            pred = model.predict_depth(model.encode(x)).depth[:, 0].numpy()
            out.append(batch_errors(depth[a : a + batch], pred, valid[a : a + batch]))
    return np.concatenate(out)


@checked
def eval_source(
    source: SourceModel,
    tasks: tuple[str, ...] = ("Clear", "Night", "Foggy", "Rainy"),
    seeds: list[int] | None = None,
    length: int | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """One row per task: mean per-frame metrics and entropy on shifted frames (s ≥ 0.5; all
    frames for ``Clear``), and the AUROC of the frame entropy for telling them from ``Clear``.

    Args:
        source: the loaded checkpoint.
        tasks: task names; ``Clear`` is always evaluated (the AUROC's negatives).
        seeds: stream seeds (default: each task's test seeds).
        length: [frames] stream length (default: the task's).
        progress: show a progress bar.
    """
    names = ["Clear", *[t for t in tasks if t != "Clear"]]
    per_task: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if seeds is not None and not seeds:  # an empty list had meant every test seed
        raise ValueError("eval_source: seeds is empty; valid: a list of seeds, or None (test)")
    for what, given in (("tasks", list(tasks)), ("seeds", list(seeds or []))):
        if again := repeated(given):
            raise ValueError(  # a repeated stream had counted twice in the means and AUROC
                f"eval_source: {what} repeat {again[0]!r}; valid: each once"
            )
    jobs = [(t, s) for t in names for s in (seeds or list(get_task(t).seeds.test))]
    for task, seed in tqdm(jobs, desc="eval-source", unit="stream", disable=not progress):
        stream = make_stream(task, seed, length)
        keep = (
            np.ones(len(stream), bool) if task == "Clear" else stream.intensity >= SHIFT_THRESHOLD
        )
        if not keep.any():
            continue
        errs = stream_errors(source, stream.rgb[keep], stream.depth[keep], stream.valid[keep])
        ent = stream_stats(source.model, stream.rgb, seed)[keep, 0]
        e0, n0 = per_task.get(task, (np.zeros((0, 7)), np.zeros(0)))
        per_task[task] = (np.concatenate([e0, errs]), np.concatenate([n0, ent]))
    rows = []
    clear_ent = per_task["Clear"][1]
    for task in names:
        if task not in per_task:
            continue
        errs, ent = per_task[task]
        row: dict[str, object] = {"task": task}
        row.update(
            {n: float(v) for n, v in zip(METRIC_NAMES, np.nanmean(errs, axis=0), strict=True)}
        )
        row["entropy_mean"] = float(ent.mean())
        row["entropy_auroc"] = np.nan if task == "Clear" else auroc(ent, clear_ent)
        row["frames"] = len(ent)
        rows.append(row)
    if not [t for t in names if t in per_task and t != "Clear"] and len(names) > 1:
        raise ValueError("no shifted frames with intensity ≥ 0.5 in the chosen streams")
    return pd.DataFrame(rows, columns=list(COLUMNS))
