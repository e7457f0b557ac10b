"""The λ-free summary of a sweep: the hypervolume of its (abs_rel, ms per frame) front below a
fixed reference point, with a stratified-bootstrap CI (the board's ``hypervolume.csv``)."""

from __future__ import annotations

from typing import Annotated

import numpy as np
import pandas as pd
from pydantic import Field

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.schema import BOUNDS
from ut3_gym.leaderboard.checks import check_table
from ut3_gym.leaderboard.statistics import N_BOOT, _interval, _pooled_tasks

HV_REFERENCE = (0.40, 1000.0)
"""The fixed reference point of every hypervolume: (abs_rel, ms per frame), worse than every
shipped setting on both axes (the worst, quantile rules without reset, reach ≈ 0.36 on the
shifted tasks; always-16 costs ≈ 490 ms a frame); a point beyond it on either axis adds
nothing. Fixed in code, so hypervolumes compare across boards and runs."""


Reference = tuple[
    Annotated[float, Field(gt=0.0, allow_inf_nan=False)],
    Annotated[float, Field(gt=0.0, allow_inf_nan=False)],
]
"""(abs_rel, ms per frame) of a hypervolume's reference point: both finite and > 0 (a zero
side had divided the area by 0)."""


@checked
def hypervolume(points: np.ndarray, reference: Reference = HV_REFERENCE) -> float:
    """Area dominated by ``points`` [n, 2] (both coordinates minimized, finite, ≥ 0) inside the
    box below ``reference``, as a fraction of the box's area (0: nothing better than the
    reference on both axes; 1: a point at (0, 0))."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1:] != (2,):  # a [2, 3] array had been read as 3 points
        raise ValueError(f"hypervolume: points of shape {p.shape}; valid: [n, 2] (abs_rel, ms)")
    return float(hypervolumes(p[None], reference)[0])


@checked
def hypervolumes(fronts: np.ndarray, reference: Reference = HV_REFERENCE) -> np.ndarray:
    """:func:`hypervolume` of each of ``fronts`` [B, n, 2]: [B]. Sweep by x (then y) with the
    running best y; a point outside the box is moved to its corner (rx, ry), where it adds
    exactly 0 after the last point inside. Coordinates are real, finite and ≥ 0 (a NaN had
    counted as nothing, a negative one had made the fraction exceed 1): a ``ValueError``."""
    rx, ry = reference
    p = np.asarray(fronts)
    if p.ndim != 3 or p.shape[2] != 2 or p.shape[1] < 1 or p.dtype.kind not in "iuf":
        raise ValueError(
            f"hypervolumes: fronts of {p.dtype} {p.shape}; valid: real [B, n ≥ 1, 2] (abs_rel, ms)"
        )
    p = p.astype(float)
    if not (np.isfinite(p).all() and (p >= 0).all()):
        raise ValueError("hypervolumes: every coordinate is finite and ≥ 0 (abs_rel, ms)")
    inside = (p[..., 0] < rx) & (p[..., 1] < ry)
    x = np.where(inside, p[..., 0], rx)
    y = np.where(inside, p[..., 1], ry)
    order = np.lexsort((y, x), axis=-1)  # by x, then y
    x, y = np.take_along_axis(x, order, -1), np.take_along_axis(y, order, -1)
    x_next = np.concatenate([x[:, 1:], np.full((len(x), 1), rx)], axis=1)
    area, best_y = np.zeros(len(x)), np.full(len(x), ry)
    for i in range(x.shape[1]):
        best_y = np.minimum(best_y, y[:, i])
        area += (x_next[:, i] - x[:, i]) * (ry - best_y)
    return area / (rx * ry)


@checked
def sweep_hypervolume(
    episodes: pd.DataFrame,
    entry: str,
    tasks: list[str] | None = None,
    reference: Reference = HV_REFERENCE,
    n_boot: Annotated[int, Field(ge=1, le=int(BOUNDS["n_boot"].hi))] = N_BOOT,
    seed: Annotated[int, Field(ge=0, le=int(BOUNDS["seed"].hi))] = 0,
) -> tuple[float, float, float, int]:
    """The λ-free summary of one entry: the hypervolume of its sweep's (abs_rel, ms per
    frame) front — each setting's mean over ``tasks`` (default: the shifted ones) of per-task
    means — with a 95 % stratified-bootstrap CI (streams resampled within tasks, the same draws
    for every setting); and the number of settings. Every setting ran on the same streams of
    each task, once per policy seed (a ``ValueError`` otherwise: a setting with a missing
    stream had been dropped, a repeated task weighted twice)."""
    cols = ("entry", "setting", "task", "stream_seed", "seed", "abs_rel", "ms_per_frame")
    check_table(episodes, cols, "sweep_hypervolume", finite=cols[-2:])
    tasks = _pooled_tasks(episodes) if tasks is None else tasks
    if not tasks or len(set(tasks)) != len(tasks):
        raise ValueError(f"sweep_hypervolume: tasks = {tasks!r}; valid: tasks, each once")
    e = episodes[(episodes["entry"] == entry) & episodes["task"].isin(tasks)]
    missing = sorted(set(tasks) - set(e["task"]))
    if missing:
        raise ValueError(f"sweep_hypervolume: entry {entry!r} has no episodes of {missing}")
    settings = sorted(e["setting"].unique())
    rng = np.random.default_rng(seed)
    point = np.zeros((len(settings), 2))
    boots = np.zeros((len(settings), 2, n_boot))
    for task in tasks:
        g = e[e["task"] == task].pivot_table(
            index=["stream_seed", "seed"], columns="setting", values=["abs_rel", "ms_per_frame"]
        )
        if g.isna().to_numpy().any():  # a setting without a stream the others ran
            raise ValueError(
                f"sweep_hypervolume: {entry!r}'s settings did not all run on the same {task} "
                "streams and seeds"
            )
        # [2, settings, streams]: every setting ran on the same streams
        arr = np.stack([g[m][settings].to_numpy(float).T for m in ("abs_rel", "ms_per_frame")])
        idx = rng.integers(0, arr.shape[2], size=(n_boot, arr.shape[2]))
        point += arr.mean(axis=2).T / len(tasks)
        boots += arr[:, :, idx].mean(axis=3).transpose(1, 0, 2) / len(tasks)
    hv = hypervolume(point, reference)
    hvs = hypervolumes(boots.transpose(2, 0, 1), reference)  # [n_boot]
    _, lo, hi = _interval(hv, hvs)
    return hv, lo, hi, len(settings)
