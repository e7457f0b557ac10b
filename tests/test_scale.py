"""Issue 17: packed tables, the tabulated train split, fresh seeds, paired statistics, IQM,
regret and hypervolumes."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

import ut3_gym
from ut3_gym.leaderboard import load_entries
from ut3_gym.leaderboard.fresh import FRESH_SEEDS, fresh_streams, run_fresh
from ut3_gym.leaderboard.report import task_order
from ut3_gym.leaderboard.statistics import (
    HV_REFERENCE,
    hypervolume,
    iqm,
    normalized_scores,
    paired_difference,
    stratified_bootstrap_ci,
    sweep_hypervolume,
    verdict,
)
from ut3_gym.replay import tables
from ut3_gym.replay.tabulate import tabulate
from ut3_gym.tasks import get_task, parse_task, tasks

# -- packed storage ----------------------------------------------------------------------------


def _cells(n: int = 400, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    cells = rng.uniform(0.0, 60.0, (n, tables.N_COLS)).astype(np.float32)
    cells[:, tables.FRACTION_COLUMNS] = rng.uniform(0, 1, (n, len(tables.FRACTION_COLUMNS)))
    cells[-5:, tables.N_BASE :] = np.nan  # lags past the stream's end
    return cells


def test_packed_storage_keeps_read_columns_exact_and_bounds_the_rest() -> None:
    cells = _cells()
    back = tables.unpack(tables.pack(cells))
    assert back.dtype == np.float32 and back.shape == cells.shape
    assert np.array_equal(np.isnan(back), np.isnan(cells))
    exact = list(tables.EXACT_COLUMNS)
    assert np.array_equal(back[:, exact], cells[:, exact], equal_nan=True)
    frac = list(tables.FRACTION_COLUMNS)
    assert np.nanmax(np.abs(back[:, frac] - cells[:, frac])) <= 0.5 / tables.FRACTION_SCALE + 1e-7
    half = list(tables.HALF_COLUMNS)
    rel = np.abs(back[:, half] - cells[:, half]) / np.abs(cells[:, half])
    assert np.nanmax(rel) <= 2.0**-11
    assert tables.PACKED_DTYPE.itemsize == 65  # of 104 float32 bytes a row


def test_columns_the_protocols_read_are_exact() -> None:
    names = [tables.COLUMN_NAMES[i] for i in tables.EXACT_COLUMNS]
    assert names[:4] == ["abs_rel", "entropy_mean", "entropy_std", "entropy_p90"]
    assert names[4:] == [f"abs_rel@{lag}" for lag in range(1, 9)]


def test_repack_round_trip_and_every_shipped_table_is_packed(tmp_path: Path) -> None:
    tabulate("Foggy", [2], length=3, out_dir=tmp_path, workers=1, progress=False)
    path = tmp_path / "Foggy" / "2-3.npy"
    exact = np.asarray(tables.load_table(path).data)
    packed = tables.repack(path, "packed", tmp_path / "p")
    manifest = json.loads(packed.with_suffix(".json").read_text())
    assert manifest["dtype"] == "packed" and "--precision packed" in manifest["rebuild"]
    back = tables.load_table(packed).data
    cols = list(tables.EXACT_COLUMNS)
    assert np.array_equal(back[:, cols], exact[:, cols], equal_nan=True)
    for m in tables.SHIPPED_TABLES.glob("*/*.json"):
        assert json.loads(m.read_text())["dtype"] == "packed", m
    with pytest.raises(ValueError, match="valid"):
        tables.repack(path, "float8")


# -- the train split ---------------------------------------------------------------------------


def test_train_split_is_the_tabulated_subset() -> None:
    for name, spec in tasks().items():
        if spec.kind != "synthetic":
            continue
        assert len(spec.split_seeds("train")) == 50, name
        assert spec.split_length("train") == 20 and spec.split_length("test") == 100
    drift = {len(get_task(t).seeds.test) for t in ("Night", "Foggy", "Rainy")}
    control = {len(get_task(t).seeds.test) for t in ("Clear", "Mixed")}
    assert drift == {12} and control == {8}  # equal within a family: rectangular matrices


@pytest.mark.parametrize(
    "train, message",
    [("streams = 0", "train.streams"), ("streams = 50\nlength = 1", "train.length"),
     ("streams = 2000", "has 1000 seeds"), ("streams = 50\nframes = 3", "unknown")],
)  # fmt: skip
def test_bad_train_table_is_refused(tmp_path: Path, train: str, message: str) -> None:
    text = (Path(ut3_gym.__file__).parent.parent / "envs" / "night.toml").read_text()
    text = text.replace("length = 20 ", "# ").replace("streams = 50", train)
    path = tmp_path / "night.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        parse_task(path)


def test_default_env_raises_naming_the_build_command_when_train_tables_are_missing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("UT3_GYM_CACHE", str(tmp_path))  # an empty cache
    monkeypatch.setattr(tables, "SHIPPED_TABLES", tmp_path / "none")  # and no shipped tables
    env = gym.make("UT3Stream-Night-v0")
    with pytest.raises(tables.TableError, match="ut3-gym tabulate --split train"):
        env.reset(seed=0)
    live = gym.make("UT3Stream-Night-v0", backend="live").unwrapped
    assert live.length == 20 and set(live.seeds) == set(range(100, 150))
    # A seed the split does not tabulate still falls back to live on auto.
    env.reset(options={"stream_seed": 5000})
    assert env.unwrapped.replay_table is None


def test_tabulate_command_builds_the_train_split_into_the_cache(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from ut3_gym.cli import app as cli
    from ut3_gym.replay import tabulate as tabulation

    monkeypatch.setenv("UT3_GYM_CACHE", str(tmp_path))
    calls = []
    monkeypatch.setattr(
        tabulation, "tabulate", lambda task, seeds, **kw: calls.append((task, seeds, kw)) or []
    )
    assert cli.main(["tabulate", "--split", "train"]) == 0
    assert {c[0] for c in calls} == {"Night", "Foggy", "Rainy", "Clear", "Mixed"}
    for _, seeds, kw in calls:
        assert seeds == list(range(100, 150)) and kw["length"] == 20
        assert kw["out_dir"] == str(tmp_path / "tables") and kw["precision"] is None
    calls.clear()
    assert cli.main(["tabulate", "--task", "Night"]) == 0
    assert calls[0][2]["out_dir"] == str(tables.SHIPPED_TABLES) and len(calls[0][1]) == 12


# -- statistics --------------------------------------------------------------------------------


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


# -- fresh seeds -------------------------------------------------------------------------------


def test_fresh_streams_are_unseen_seeded_and_distinct() -> None:
    a = fresh_streams(4, 0)
    assert set(a) == {t for t, s in tasks().items() if s.kind == "synthetic"}
    for t, seeds in a.items():
        spec = get_task(t)
        used = {*spec.seeds.train, *spec.seeds.val, *spec.seeds.test}
        assert len(set(seeds)) == 4 and not set(seeds) & used
        assert all(FRESH_SEEDS[0] <= s < FRESH_SEEDS[1] for s in seeds)
    assert fresh_streams(4, 0) == a and fresh_streams(4, 1) != a
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="integer"):
            fresh_streams(bad, 0)  # type: ignore[arg-type]


def test_fresh_board_runs_beside_the_public_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("UT3_GYM_CACHE", str(tmp_path / "cache"))
    policies = tmp_path / "policies"
    policies.mkdir()
    shipped = Path(ut3_gym.__file__).parent.parent / "policies"
    (policies / "always.toml").write_text((shipped / "always.toml").read_text())
    head = {e.name: e.headline for e in load_entries(policies)}
    public = pd.DataFrame(
        [{"entry": e, "setting": head.get(e, 0), "task": "overall", "score": v,
          "score_lo": v - 0.1, "score_hi": v + 0.1}
         for e, v in (("never", 0.0), ("oracle", 1.0), ("always", 0.3))]
    )  # fmt: skip
    fresh, side, times = run_fresh(
        1, 0, tmp_path / "board", public, policies_dir=policies, task_names=["Foggy"],
        length=3, workers=1, progress=False,
    )  # fmt: skip
    seed = fresh_streams(1, 0, ["Foggy"])["Foggy"][0]
    assert (tmp_path / "cache" / "tables" / "Foggy" / f"{seed}-3.npy").is_file()
    assert (tmp_path / "board" / "LEADERBOARD.md").is_file()
    assert set(side.index) == {"never", "oracle", "always"}
    assert side.loc["always", "public_rank"] == 1 and np.isnan(side.loc["oracle", "fresh_rank"])
    assert set(fresh[fresh.task == "overall"]["episodes"]) == {1}
    assert times["tabulate"] > 0 and times["board"] > 0


# -- the tabulation bench ----------------------------------------------------------------------


def test_bench_tabulate_counts_the_work() -> None:
    from ut3_gym.cli.bench import bench_tabulate

    r = bench_tabulate("Foggy", length=3)
    assert r["passes"] == tables.n_rows(3, 5) == sum(r["batches"])
    assert r["steps"] == 3 * 16 and r["keyframes"] == [0, 1, 2]
    assert r["floor_s"] == pytest.approx(r["floor_passes_s"] + r["floor_steps_s"])
    assert r["wall_s"] >= r["infer_s"] + r["ttt_s"] + r["metrics_s"] > 0
