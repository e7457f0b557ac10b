"""Replay tables at scale: packed storage, the train split's tables, the tabulate command."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import ut3_gym
from ut3_gym.replay import storage, tables
from ut3_gym.replay.tabulate import tabulate
from ut3_gym.tasks import get_task, parse_task, tasks

# -- packed storage ----------------------------------------------------------------------------


def _cells(n: int = 400, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    cells = rng.uniform(0.0, 60.0, (n, storage.N_COLS)).astype(np.float32)
    cells[:, storage.FRACTION_COLUMNS] = rng.uniform(0, 1, (n, len(storage.FRACTION_COLUMNS)))
    cells[-5:, storage.N_BASE :] = np.nan  # lags past the stream's end
    return cells


def test_packed_storage_keeps_read_columns_exact_and_bounds_the_rest() -> None:
    cells = _cells()
    back = storage.unpack(storage.pack(cells))
    assert back.dtype == np.float32 and back.shape == cells.shape
    assert np.array_equal(np.isnan(back), np.isnan(cells))
    exact = list(storage.EXACT_COLUMNS)
    assert np.array_equal(back[:, exact], cells[:, exact], equal_nan=True)
    frac = list(storage.FRACTION_COLUMNS)
    assert np.nanmax(np.abs(back[:, frac] - cells[:, frac])) <= 0.5 / storage.FRACTION_SCALE + 1e-7
    half = list(storage.HALF_COLUMNS)
    rel = np.abs(back[:, half] - cells[:, half]) / np.abs(cells[:, half])
    assert np.nanmax(rel) <= 2.0**-11
    assert storage.PACKED_DTYPE.itemsize == 65  # of 104 float32 bytes a row


def test_columns_the_protocols_read_are_exact() -> None:
    names = [storage.COLUMN_NAMES[i] for i in storage.EXACT_COLUMNS]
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
    cols = list(storage.EXACT_COLUMNS)
    assert np.array_equal(back[:, cols], exact[:, cols], equal_nan=True)
    for m in tables.SHIPPED_TABLES.glob("*/*.json"):
        assert json.loads(m.read_text())["dtype"] == "packed", m
    with pytest.raises(ValueError, match="valid"):
        tables.repack(path, "float8")


# -- the train split ---------------------------------------------------------------------------


def test_train_split_is_the_tabulated_subset() -> None:
    for name, spec in tasks(held_out=False).items():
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


# -- the tabulation bench ----------------------------------------------------------------------


def test_bench_tabulate_counts_the_work() -> None:
    from ut3_gym.cli.bench import bench_tabulate

    r = bench_tabulate("Foggy", length=3)
    assert r["passes"] == storage.n_rows(3, 5) == sum(r["batches"])
    assert r["steps"] == 3 * 16 and r["keyframes"] == [0, 1, 2]
    assert r["floor_s"] == pytest.approx(r["floor_passes_s"] + r["floor_steps_s"])
    assert r["wall_s"] >= r["infer_s"] + r["ttt_s"] + r["metrics_s"] > 0
