"""Statistics of the board: per-episode summaries, normalized scores and bootstrap CIs.

The normalized score of an episode is (R − R_never) / (R_oracle − R_never) on the same stream.
Per task and overall: the mean over episodes with a 95 % stratified-bootstrap confidence
interval (rliable's method: episodes resampled within each task; seeded).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from ut3_gym.tasks import get_task

N_BOOT = 2000
"""Bootstrap resamples per confidence interval."""
SUMMARY = ("abs_rel", "rmse", "a1", "ms_per_frame", "ttt_fraction", "return", "score")
"""The per-episode columns aggregated into ``results.csv``."""
STREAMING_SUMMARY = (
    "abs_rel", "a1", "lag", "dropped_fraction", "ttt_fraction", "ms_per_frame", "return", "score",
)  # fmt: skip
"""The per-episode columns of the streaming board (``streaming.csv``)."""


def summarize(trace: pd.DataFrame) -> dict[str, float]:
    """One episode's row: mean metrics, mean cost [ms per frame], TTT fraction, return."""
    return {
        "abs_rel": float(trace["abs_rel"].mean()),
        "rmse": float(trace["rmse"].mean()),
        "a1": float(trace["a1"].mean()),
        "ms_per_frame": float(trace["cost_ms"].mean()),
        "ttt_fraction": float((trace["k"] > 0).mean()),
        "return": float(trace["reward"].sum()),
    }


def summarize_streaming(trace: pd.DataFrame) -> dict[str, float]:
    """One streaming episode (a trace of decisions): abs_rel and a1 over every frame as scored
    at its deadline, the mean lag [frames], the fraction of frames never processed, the fraction
    of processed frames adapted on, device time [ms per frame] and the return."""
    n = float(trace["n_scored"].sum())  # every frame of the stream, once
    return {
        "abs_rel": float(trace["abs_rel_sum"].sum()) / n,
        "a1": float(trace["a1_sum"].sum()) / n,
        "lag": float(trace["lag_sum"].sum()) / n,
        "dropped_fraction": float(trace["dropped"].sum()) / n,
        "ttt_fraction": float((trace["k"] > 0).mean()),
        "ms_per_frame": float(trace["cost_ms"].sum()) / n,
        "return": float(trace["reward"].sum()),
    }


def kendall_tau(a: list[float], b: list[float]) -> float:
    """Kendall's τ-b between two rankings (or scores) of the same items; NaN under two items."""
    x, y = np.asarray(a, float), np.asarray(b, float)
    if len(x) < 2:
        return float("nan")
    i, j = np.triu_indices(len(x), 1)
    dx, dy = np.sign(x[i] - x[j]), np.sign(y[i] - y[j])
    n0 = len(i)
    tx, ty = np.sum(dx == 0), np.sum(dy == 0)
    denom = np.sqrt((n0 - tx) * (n0 - ty))
    return float(np.sum(dx * dy) / denom) if denom else float("nan")


def normalized_scores(episodes: pd.DataFrame) -> pd.DataFrame:
    """``episodes`` with a ``score`` column: (R − R_never) / (R_oracle − R_never) per stream
    (0 where the oracle does not beat never by more than 1e-12)."""
    never = episodes[episodes["entry"] == "never"].groupby(["task", "stream_seed"])["return"].mean()
    best = episodes[episodes["entry"] == "oracle"].groupby(["task", "stream_seed"])["return"].mean()
    if never.empty or best.empty:
        raise ValueError("the board needs the 'never' and 'oracle' entries for normalization")
    key = list(zip(episodes["task"], episodes["stream_seed"], strict=True))
    r_never = np.array([never[k] for k in key])
    r_best = np.array([best[k] for k in key])
    span = r_best - r_never
    episodes["score"] = np.where(
        np.abs(span) > 1e-12,
        (episodes["return"] - r_never) / np.where(np.abs(span) > 1e-12, span, 1.0),
        0.0,
    )
    return episodes


def stratified_bootstrap_ci(
    values: np.ndarray, strata: np.ndarray, n_boot: int = N_BOOT, seed: int = 0
) -> tuple[float, float, float]:
    """Mean of per-stratum means and its 95 % CI, resampling within each stratum."""
    rng = np.random.default_rng(seed)
    groups = [values[strata == s] for s in np.unique(strata)]
    point = float(np.mean([g.mean() for g in groups]))
    boots = np.zeros(n_boot)
    for g in groups:
        idx = rng.integers(0, len(g), size=(n_boot, len(g)))
        boots += g[idx].mean(axis=1)
    boots /= len(groups)
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return point, float(lo), float(hi)


def aggregate(
    episodes: pd.DataFrame, seed: int = 0, columns: tuple[str, ...] = SUMMARY
) -> pd.DataFrame:
    """Per (entry, setting) and task, and ``overall``: means with 95 % bootstrap CIs.

    ``overall`` pools the *shifted* tasks (stratified by task). ``Clear`` is the control: its
    oracle barely beats never (adaptation should not pay there), so its normalized score has a
    near-zero denominator and is reported on its own row only.
    """
    shifted = {t for t in episodes["task"].unique() if get_task(t).shift != "none"}
    rows = []
    for (name, i), g in episodes.groupby(["entry", "setting"], sort=False):
        pooled = g[g["task"].isin(shifted)] if shifted else g
        for task, gt in [*g.groupby("task", sort=False), ("overall", pooled)]:
            row: dict[str, Any] = {"entry": name, "setting": i, "task": task, "episodes": len(gt)}
            strata = gt["task"].to_numpy()
            for col in columns:
                point, lo, hi = stratified_bootstrap_ci(gt[col].to_numpy(float), strata, seed=seed)
                row[col], row[f"{col}_lo"], row[f"{col}_hi"] = point, lo, hi
            rows.append(row)
    return pd.DataFrame(rows)
