"""The board's statistics: IQM and its interval, paired differences, normalized scores and
hypervolume."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from ut3_gym.leaderboard.hypervolume import HV_REFERENCE, hypervolume, sweep_hypervolume
from ut3_gym.leaderboard.report import task_order
from ut3_gym.leaderboard.statistics import (
    iqm,
    normalized_scores,
    paired_difference,
    stratified_bootstrap_ci,
    verdict,
)


def test_iqm_is_rliables_trimmed_mean() -> None:
    x = np.array([5.0, -100.0, 1.0, 2.0, 3.0, 4.0, 100.0, 6.0])
    assert iqm(x) == pytest.approx(np.mean([2.0, 3.0, 4.0, 5.0]))  # 2 cut at each end
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(1)
    for n in (4, 7, 36, 44):
        v = rng.normal(size=n)
        assert iqm(v) == pytest.approx(stats.trim_mean(v, 0.25))


def test_iqm_interval_is_seeded_and_resists_outliers() -> None:
    rng = np.random.default_rng(0)
    values = np.concatenate([rng.normal(0.5, 0.1, 12), [-40.0]])
    strata = np.array(["a"] * 6 + ["b"] * 7)
    point, lo, hi = stratified_bootstrap_ci(values, strata, n_boot=500, statistic="iqm")
    assert lo <= point <= hi and 0.3 < point < 0.7  # the mean is ≈ −2.6
    assert stratified_bootstrap_ci(values, strata, n_boot=500, statistic="iqm") == (point, lo, hi)
    with pytest.raises(ValueError, match="valid"):
        stratified_bootstrap_ci(values, strata, statistic="median")


def _episodes(shift: float, noise: float = 0.05, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows = []
    for task in ("Night", "Foggy"):
        for s in range(12):
            base = rng.normal(0.5, 0.2)
            for entry, value in (("a", base + shift + rng.normal(0, noise)), ("b", base)):
                rows.append({"entry": entry, "setting": 0, "task": task, "stream_seed": s,
                             "seed": 0, "score": value})  # fmt: skip
    return pd.DataFrame(rows)


def test_paired_difference_separates_what_unpaired_intervals_cannot() -> None:
    ep = _episodes(0.1)
    d, lo, _, v = paired_difference(ep, ("a", 0), ("b", 0))
    assert v == "better" and lo > 0 and d == pytest.approx(0.1, abs=0.05)
    # Unpaired, the two entries' intervals overlap (stream-to-stream spread 0.2 ≫ 0.1).
    a = stratified_bootstrap_ci(
        ep[ep.entry == "a"]["score"].to_numpy(), ep[ep.entry == "a"]["task"].to_numpy()
    )
    b = stratified_bootstrap_ci(
        ep[ep.entry == "b"]["score"].to_numpy(), ep[ep.entry == "b"]["task"].to_numpy()
    )
    assert a[1] < b[2]
    assert paired_difference(ep, ("b", 0), ("a", 0))[3] == "worse"
    assert paired_difference(_episodes(0.0), ("a", 0), ("b", 0))[3] == "not separable"
    with pytest.raises(ValueError, match="same streams"):
        paired_difference(ep[~((ep.entry == "a") & (ep.stream_seed == 3))], ("a", 0), ("b", 0))
    assert verdict(1e-12, 1.0) == "not separable"  # float noise is not a difference


def test_normalization_gives_regret_per_frame_and_clear_ranks_by_it() -> None:
    ep = pd.DataFrame(
        [
            {"entry": e, "setting": 0, "task": "Clear", "stream_seed": 1, "seed": 0,
             "return": r, "frames": 100}
            for e, r in (("never", -7.0), ("oracle", -6.999), ("x", -8.0))
        ]
    )  # fmt: skip
    ep = normalized_scores(ep)
    x = ep[ep.entry == "x"].iloc[0]
    assert x["score"] == pytest.approx(-1000.0)  # explodes: the oracle barely beats never
    assert x["regret"] == pytest.approx(1.001 / 100)
    table = pd.DataFrame({"entry": ["a", "b"], "score": [-5.0, 0.0], "regret": [0.001, 0.01]})
    assert list(task_order(table, "Clear")["entry"]) == ["a", "b"]
    assert list(task_order(table, "Night")["entry"]) == ["b", "a"]


def test_hypervolume_geometry() -> None:
    rx, ry = HV_REFERENCE
    assert hypervolume(np.array([[rx / 2, ry / 2]])) == pytest.approx(0.25)
    two = np.array([[rx / 2, ry / 2], [rx / 4, 3 * ry / 4]])
    assert hypervolume(two) == pytest.approx(1 / 16 + 1 / 4)  # two rectangles
    dominated = np.vstack([two, [[0.9 * rx, 0.9 * ry]]])
    assert hypervolume(dominated) == pytest.approx(hypervolume(two))
    assert hypervolume(np.array([[rx * 1.1, 0.0]])) == 0.0


def test_sweep_hypervolume_has_an_interval() -> None:
    rng = np.random.default_rng(0)
    rows = []
    for task in ("Night", "Foggy"):
        for s in range(8):
            for setting, (a, ms) in enumerate(((0.2, 100.0), (0.15, 400.0))):
                rows.append({"entry": "e", "setting": setting, "task": task, "stream_seed": s,
                             "seed": 0, "abs_rel": a + rng.normal(0, 0.02),
                             "ms_per_frame": ms})  # fmt: skip
    hv, lo, hi, n = sweep_hypervolume(pd.DataFrame(rows), "e", n_boot=300)
    assert n == 2 and lo <= hv <= hi and 0.0 < hv < 1.0
