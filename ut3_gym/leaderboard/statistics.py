"""Statistics of the board: per-episode summaries, normalized scores and bootstrap CIs.

The normalized score of an episode is (R − R_never) / (R_oracle − R_never) on the same stream;
its regret per frame is (R_oracle − R) / frames in reward units (no denominator that can
vanish: the Clear control's number). Per task and overall: the mean and the interquartile mean
(IQM: the mean of the middle 50 % of the pooled episodes, rliable's ``aggregate_iqm``) with 95 %
stratified-bootstrap confidence intervals (rliable's method: episodes resampled within each
task; percentile intervals; seeded). Every entry runs on the same streams, so two entries
compare *paired*: the bootstrap of the per-stream score difference (:func:`paired_difference`).
rliable itself is not a dependency: its ``arch`` dependency fails to import beside pandas 3
(``deprecate_kwarg``), so its two definitions used here are written out and tested.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.schema import BOUNDS
from ut3_gym.leaderboard.checks import check_table, finite_number
from ut3_gym.tasks import get_task

N_BOOT = 2000
"""Bootstrap resamples per confidence interval."""
SUMMARY = (
    "abs_rel", "rmse", "a1", "ms_per_frame", "ttt_fraction", "return", "score", "score_iqm",
    "regret",
)  # fmt: skip
"""The per-episode columns aggregated into ``results.csv``."""
STREAMING_SUMMARY = (
    "abs_rel", "a1", "lag", "dropped_fraction", "ttt_fraction", "ms_per_frame", "return", "score",
    "score_iqm", "regret",
)  # fmt: skip
"""The per-episode columns of the streaming board (``streaming.csv``)."""


def _mean(values: Any) -> float:
    """pandas' ``Series.mean``: the sum of the values not NaN over their count (the same sum,
    in the same order, so the same float)."""
    v = np.asarray(values, np.float64)
    nan = np.isnan(v)
    n = len(v) - int(np.count_nonzero(nan))
    return float(_sum(v, nan) / n) if n else float("nan")


def _sum(values: Any, nan: np.ndarray | None = None) -> float:
    """pandas' ``Series.sum``: NaN counts as 0."""
    v = np.asarray(values, np.float64)
    nan = np.isnan(v) if nan is None else nan
    return float(np.where(nan, 0.0, v).sum() if nan.any() else v.sum())


def _fraction(values: Any) -> float:
    """The fraction of positive values (``(x > 0).mean()``)."""
    v = np.asarray(values)
    return float(np.count_nonzero(v > 0) / len(v)) if len(v) else float("nan")


def _check_trace(trace: Any, columns: tuple[str, ...], where: str) -> None:
    """Refuse a trace that lacks ``columns``, whose columns differ in length, or whose rewards
    are not finite (a NaN reward had been summed as 0)."""
    if not isinstance(trace, pd.DataFrame | Mapping) or any(c not in trace for c in columns):
        got = sorted(trace)[:12] if isinstance(trace, pd.DataFrame | Mapping) else type(trace)
        raise ValueError(f"{where}: a trace with the columns {list(columns)}; got {got}")
    if not all(isinstance(trace[c], pd.Series | np.ndarray | list | tuple) for c in columns):
        raise ValueError(f"{where}: every column is a sequence of steps (a list, array or Series)")
    lengths = {c: len(trace[c]) for c in columns}
    reward = np.asarray(trace["reward"])
    if len(set(lengths.values())) > 1 or not lengths["reward"]:
        raise ValueError(f"{where}: columns of {lengths} steps; valid: one length ≥ 1")
    if reward.dtype.kind not in "iuf" or not np.isfinite(reward.astype(float)).all():
        raise ValueError(f"{where}: rewards must be finite numbers")
    k = np.asarray(trace["k"])
    cost = np.asarray(trace["cost_ms"], float)
    if k.dtype.kind not in "iuf" or (k < 0).any() or (k != np.round(k)).any() or (cost < 0).any():
        raise ValueError(f"{where}: k must be whole step counts ≥ 0 and cost_ms ≥ 0")
    if "a1" in trace and (np.asarray(trace["a1"], float) > 1).any():  # NaN: no ground truth
        raise ValueError(f"{where}: a1 is a fraction ≤ 1")


def summarize(trace: pd.DataFrame | Mapping[str, Any]) -> dict[str, float]:
    """One episode's row: mean metrics, mean cost [ms per frame], TTT fraction, return.
    ``trace``: a DataFrame or its columns (:func:`~ut3_gym.agents.rollout.play`)."""
    _check_trace(trace, ("abs_rel", "rmse", "a1", "cost_ms", "k", "reward"), "summarize")
    return {
        "abs_rel": _mean(trace["abs_rel"]),
        "rmse": _mean(trace["rmse"]),
        "a1": _mean(trace["a1"]),
        "ms_per_frame": _mean(trace["cost_ms"]),
        "ttt_fraction": _fraction(trace["k"]),
        "return": _sum(trace["reward"]),
        "frames": len(trace["reward"]),
    }


def summarize_streaming(trace: pd.DataFrame | Mapping[str, Any]) -> dict[str, float]:
    """One streaming episode (a trace of decisions): abs_rel and a1 over every frame as scored
    at its deadline, the mean lag [frames], the fraction of frames never processed, the fraction
    of processed frames adapted on, device time [ms per frame] and the return."""
    names = ("n_scored", "abs_rel_sum", "a1_sum", "lag_sum", "dropped", "k", "cost_ms", "reward")
    _check_trace(trace, names, "summarize_streaming")
    scored = np.asarray(trace["n_scored"], float)
    if (scored < 0).any() or scored.sum() < 1:
        raise ValueError("summarize_streaming: n_scored must be counts ≥ 0 scoring ≥ 1 frame")
    n = _sum(trace["n_scored"])  # every frame of the stream, once
    return {
        "abs_rel": _sum(trace["abs_rel_sum"]) / n,
        "a1": _sum(trace["a1_sum"]) / n,
        "lag": _sum(trace["lag_sum"]) / n,
        "dropped_fraction": _sum(trace["dropped"]) / n,
        "ttt_fraction": _fraction(trace["k"]),
        "ms_per_frame": _sum(trace["cost_ms"]) / n,
        "return": _sum(trace["reward"]),
        "frames": int(n),
    }


def kendall_tau(a: list[float], b: list[float]) -> float:
    """Kendall's τ-b between two rankings (or scores) of the same items; NaN under two items."""
    x, y = _reals(a, "kendall_tau"), _reals(b, "kendall_tau")
    if x.shape != y.shape:
        raise ValueError(f"kendall_tau: rankings of {x.shape} and {y.shape}; valid: one item each")
    if len(x) < 2:
        return float("nan")
    i, j = np.triu_indices(len(x), 1)
    dx, dy = np.sign(x[i] - x[j]), np.sign(y[i] - y[j])
    n0 = len(i)
    tx, ty = np.sum(dx == 0), np.sum(dy == 0)
    denom = np.sqrt((n0 - tx) * (n0 - ty))
    return float(np.sum(dx * dy) / denom) if denom else float("nan")


@checked
def normalized_scores(episodes: pd.DataFrame) -> pd.DataFrame:
    """``episodes`` with a ``score`` column: (R − R_never) / (R_oracle − R_never) per stream
    (0 where the oracle does not beat never by more than 1e-12) and ``regret``:
    (R_oracle − R) / frames [reward per frame]."""
    need = ("entry", "task", "stream_seed", "return", "frames")
    check_table(episodes, need, "normalized_scores", finite=("return", "frames"))
    if (episodes["frames"] < 1).any():
        raise ValueError("normalized_scores: frames must be ≥ 1 (an episode's length)")
    never = episodes[episodes["entry"] == "never"].groupby(["task", "stream_seed"])["return"].mean()
    best = episodes[episodes["entry"] == "oracle"].groupby(["task", "stream_seed"])["return"].mean()
    if never.empty or best.empty:
        raise ValueError("the board needs the 'never' and 'oracle' entries for normalization")
    streams = set(zip(episodes["task"], episodes["stream_seed"], strict=True))
    if lacking := sorted(streams - (set(never.index) & set(best.index)), key=str):
        raise ValueError(
            f"normalized_scores: the streams {lacking[:3]} lack a 'never' or 'oracle' episode"
        )
    key = list(zip(episodes["task"], episodes["stream_seed"], strict=True))
    r_never = np.array([never[k] for k in key])
    r_best = np.array([best[k] for k in key])
    span = r_best - r_never
    episodes["score"] = np.where(
        np.abs(span) > 1e-12,
        (episodes["return"] - r_never) / np.where(np.abs(span) > 1e-12, span, 1.0),
        0.0,
    )
    episodes["regret"] = (r_best - episodes["return"]) / episodes["frames"]
    return episodes


IQM_CUT = 0.25
"""Fraction cut from each end for the interquartile mean (rliable: ``trim_mean(x, 0.25)``)."""


def _reals(values: Any, where: str, ndim: int | None = 1) -> np.ndarray:
    """``values`` as float64 when they are real finite numbers (of ``ndim`` dimensions, ≥ 1
    value); a ``ValueError`` naming ``where`` otherwise (strings had been parsed, NaN sorted
    away)."""
    v = np.asarray(values)
    if v.dtype.kind not in "iuf" or not v.size or (ndim is not None and v.ndim != ndim):
        raise ValueError(f"{where}: {v.dtype} values of shape {v.shape}; valid: real numbers")
    if not np.isfinite(v).all():
        raise ValueError(f"{where}: values must be finite (NaN or inf among them)")
    return v.astype(float)


def iqm(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean along ``axis``: sort, drop ⌊0.25·n⌋ values at each end, average the
    rest (scipy's ``trim_mean(x, 0.25)``, which rliable's ``aggregate_iqm`` calls on the
    flattened runs × tasks matrix). Values are real and finite (a ``ValueError``)."""
    x = np.sort(_reals(values, "iqm", None), axis=axis)
    n = x.shape[axis]
    cut = int(IQM_CUT * n)
    return np.take(x, np.arange(cut, n - cut), axis=axis).mean(axis=axis)


def _draws(strata: np.ndarray, n_boot: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per stratum (sorted): its rows and the [n_boot, n] positions of its resamples among
    them (drawn with replacement, one generator: the same draws for the same strata,
    whatever the values)."""
    rng = np.random.default_rng(seed)
    out = []
    for s in np.unique(strata):
        rows = np.flatnonzero(strata == s)
        out.append((rows, rng.integers(0, len(rows), size=(n_boot, len(rows)))))
    return out


def _mean_cis(values: np.ndarray, draws: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """:func:`stratified_bootstrap_ci`'s ``mean`` of each row of ``values`` [C, n] on the same
    ``draws``: [C, 3] (point, lo, hi). Each number is summed in the order the one-column
    function sums it (reductions along the last, contiguous axis; across strata, the first
    axis), so the floats are the same."""
    c = np.ascontiguousarray  # a reduction sums pairwise along a contiguous axis only
    parts = [(c(values[:, rows]), c(values[:, rows][:, idx])) for rows, idx in draws]
    # [C, strata] → the mean of per-stratum means, as np.mean of a list of scalars
    point = np.stack([g.mean(axis=1) for g, _ in parts], axis=1).mean(axis=1)
    boots = np.mean([b.mean(axis=2) for _, b in parts], axis=0)  # [C, n_boot]
    lo, hi = np.percentile(boots, [2.5, 97.5], axis=1)
    return np.stack([point, lo, hi], axis=1)


def _interval(point: float, boots: np.ndarray) -> tuple[float, float, float]:
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return float(point), float(lo), float(hi)


def _sample(values: Any, strata: Any, n_boot: Any, seed: Any) -> tuple[np.ndarray, np.ndarray]:
    """``values`` [n] as float64 and ``strata`` [n] when they are a bootstrap's sample: real,
    finite, one stratum per value, at least one; ``n_boot`` and ``seed`` whole numbers in their
    :data:`~ut3_gym._internal.schema.BOUNDS`; a ``ValueError`` naming what is not."""
    v, s = np.asarray(values), np.asarray(strata)
    real = v.ndim == 1 and v.dtype.kind in "iuf" and v.size and np.isfinite(v).all()
    if not real or np.abs(v).max() > 1e150:  # beyond it, sums overflow into inf and NaN
        raise ValueError(f"bootstrap: values must be 1-D real numbers within ±1e150, got {v!r:.60}")
    if s.dtype.kind == "f" and np.isnan(s).any():  # NaN strata had given (nan, nan, nan)
        raise ValueError("bootstrap: strata must not be NaN")
    if s.shape != v.shape or (s.dtype.kind == "O" and len({type(x) for x in s}) > 1):
        raise ValueError(
            f"bootstrap: strata {s.shape}: one stratum of one type per value {v.shape}"
        )
    for name, n in (("n_boot", n_boot), ("seed", seed)):  # integers: the callers' @checked
        BOUNDS[name].check(int(n), name, "bootstrap")
    return v.astype(float), s


@checked
def stratified_bootstrap_ci(
    values: np.ndarray,
    strata: np.ndarray,
    n_boot: int = N_BOOT,
    seed: int = 0,
    statistic: str = "mean",
) -> tuple[float, float, float]:
    """A statistic and its 95 % percentile CI, resampling within each stratum: ``mean`` (the
    mean of per-stratum means: each task weighs the same) or ``iqm`` (the IQM of the pooled
    episodes, rliable's definition)."""
    values, strata = _sample(values, strata, n_boot, seed)
    return _ci(values, _draws(strata, n_boot, seed), statistic)


@checked
def bootstrap_means(
    values: np.ndarray, strata: np.ndarray, n_boot: int = N_BOOT, seed: int = 0
) -> tuple[float, np.ndarray]:
    """The mean of per-stratum means of ``values`` [n] and its [n_boot] stratified-bootstrap
    replicates (what :func:`stratified_bootstrap_ci`'s ``mean`` interval is read from; a
    difference of two such replicate sets is a difference's bootstrap)."""
    values, strata = _sample(values, strata, n_boot, seed)
    return _mean_boots(values, _draws(strata, n_boot, seed))


def _mean_boots(
    values: np.ndarray, draws: list[tuple[np.ndarray, np.ndarray]]
) -> tuple[float, np.ndarray]:
    """:func:`bootstrap_means` on given :func:`_draws`."""
    point = float(np.mean([values[rows].mean() for rows, _ in draws]))
    return point, np.mean([values[rows][idx].mean(axis=1) for rows, idx in draws], axis=0)


def _ci(
    values: np.ndarray, draws: list[tuple[np.ndarray, np.ndarray]], statistic: str = "mean"
) -> tuple[float, float, float]:
    """:func:`stratified_bootstrap_ci` on given :func:`_draws`."""
    if statistic == "mean":
        point, boots = _mean_boots(values, draws)
    elif statistic == "iqm":
        parts = [(values[rows], values[rows][idx]) for rows, idx in draws]
        point = float(iqm(np.concatenate([g for g, _ in parts])))
        boots = iqm(np.concatenate([b for _, b in parts], axis=1), axis=1)
    else:
        raise ValueError(f"unknown statistic {statistic!r}; valid: 'mean', 'iqm'")
    return _interval(point, boots)


def _pooled_tasks(episodes: pd.DataFrame) -> list[str]:
    """The tasks ``overall`` pools: the seen shifted ones (held-out tasks are scored apart,
    on the board's generalization section), or every task when none is."""
    present = list(episodes["task"].unique())
    seen = [t for t in present if get_task(t).held_out is None]
    return [t for t in seen if get_task(t).shift != "none"] or seen or present


VERDICTS = ("better", "worse", "not separable")
"""Paired verdicts at 95 %: the CI of the difference above 0, below 0, or containing 0."""


def verdict(lo: float, hi: float, tol: float = 1e-9) -> str:
    """The plain reading of a difference's 95 % CI (:data:`VERDICTS`); a bound within ``tol``
    of 0 (float noise of equal returns) counts as 0; ``lo ≤ hi``, both finite (a
    ``ValueError``)."""
    if not (finite_number(lo) and finite_number(hi) and lo <= hi):
        raise ValueError(f"verdict: lo = {lo!r}, hi = {hi!r}; valid: finite bounds, lo ≤ hi")
    if not (finite_number(tol) and tol >= 0):  # a negative tol had made (−0.5, −0.2) better
        raise ValueError(f"verdict: tol = {tol!r}; valid: a finite number ≥ 0")
    return "better" if lo > tol else "worse" if hi < -tol else "not separable"


@checked
def paired_difference(
    episodes: pd.DataFrame,
    a: tuple[str, int],
    b: tuple[str, int],
    tasks: list[str] | None = None,
    column: str = "score",
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> tuple[float, float, float, str]:
    """Paired comparison of (entry, setting) ``a`` against ``b`` on the streams both ran:
    the mean over ``tasks`` (default: the shifted ones) of the per-task mean difference of
    ``column``, its 95 % stratified-bootstrap CI (streams resampled within tasks; a stream's
    two episodes stay together; several policy seeds are averaged per stream first) and the
    verdict for ``a``.

    Raises:
        ValueError: when the two ran on different streams (no pairing), or ``episodes``
            lacks a column, repeats an episode or holds a non-finite ``column``
            (:func:`~ut3_gym.leaderboard.checks.check_table`).
    """
    cols = ("entry", "setting", "task", "stream_seed", column)
    check_table(episodes, cols, "paired_difference", finite=(column,))
    tasks = _pooled_tasks(episodes) if tasks is None else tasks
    if not tasks or len(set(tasks)) != len(tasks):
        raise ValueError(f"paired_difference: tasks = {tasks!r}; valid: tasks, each once")
    sides = []
    for name, setting in (a, b):
        sel = episodes[(episodes["entry"] == name) & (episodes["setting"] == setting)]
        sel = sel[sel["task"].isin(tasks)]
        # An entry with several policy seeds (random) is averaged over them per stream.
        sides.append(sel.groupby(["task", "stream_seed"])[column].mean())
    if len(sides[0]) == 0 or set(sides[0].index) != set(sides[1].index):
        raise ValueError(f"{a} and {b} did not run on the same streams: no paired comparison")
    diff = sides[0] - sides[1].reindex(sides[0].index)
    strata = diff.index.get_level_values("task").to_numpy()
    point, lo, hi = stratified_bootstrap_ci(diff.to_numpy(float), strata, n_boot, seed)
    return point, lo, hi, verdict(lo, hi)


@checked
def aggregate(
    episodes: pd.DataFrame, seed: int = 0, columns: tuple[str, ...] = SUMMARY
) -> pd.DataFrame:
    """Per (entry, setting) and task, and ``overall``: means with 95 % bootstrap CIs.

    ``overall`` pools the *shifted* tasks (stratified by task). ``Clear`` is the control: its
    oracle barely beats never (adaptation should not pay there), so its normalized score has a
    near-zero denominator and is reported on its own row only.
    """
    values = tuple(c.removesuffix("_iqm") for c in columns)
    check_table(episodes, ("entry", "setting", "task", *values), "aggregate", finite=values)
    shifted = _pooled_tasks(episodes)
    rows = []
    for (name, i), g in episodes.groupby(["entry", "setting"], sort=False):
        pooled = g[g["task"].isin(shifted)]
        for task, gt in [*g.groupby("task", sort=False), ("overall", pooled)]:
            row: dict[str, Any] = {"entry": name, "setting": i, "task": task, "episodes": len(gt)}
            # One set of draws for every column (the same seed and strata: the same draws).
            draws = _draws(gt["task"].to_numpy(), N_BOOT, seed)
            means = [c for c in columns if not c.endswith("_iqm")]
            cis = dict(zip(means, _mean_cis(gt[means].to_numpy(float).T, draws), strict=True))
            for col in columns:
                # ``<column>_iqm``: the IQM of that column's episodes; anything else: the mean.
                if col.endswith("_iqm"):
                    values = gt[col.removesuffix("_iqm")].to_numpy(float)
                    point, lo, hi = _ci(values, draws, "iqm")
                else:
                    point, lo, hi = (float(v) for v in cis[col])
                row[col], row[f"{col}_lo"], row[f"{col}_hi"] = point, lo, hi
            rows.append(row)
    return pd.DataFrame(rows)
