"""Replay tables equal the live backend; stale or damaged tables are refused; the oracle is
an upper bound."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import ut3_gym
from ut3_gym.metrics import METRIC_NAMES
from ut3_gym.replay import oracle, storage, tables
from ut3_gym.replay.tabulate import tabulate

LENGTH = 6
SEED = 2


@pytest.fixture(scope="module")
def table_dir(tabulated: Callable[[str, int, int], Path]) -> Path:
    return tabulated("Foggy", SEED, LENGTH)


def _play(backend: str, table_dir: Path, actions: list[int]) -> list[tuple]:
    env = gym.make("UT3Stream-Foggy-v0", length=LENGTH, backend=backend, tables=str(table_dir))
    obs, _ = env.reset(options={"stream_seed": SEED})
    out = [(obs, None, None)]
    for a in actions:
        obs, reward, _, _, info = env.step(a)
        out.append((obs, reward, info))
    return out


def test_table_backend_equals_live(table_dir: Path) -> None:
    rng = np.random.default_rng(0)
    for _ in range(3):
        actions = [int(a) for a in rng.integers(0, 7, LENGTH)]
        live, table = _play("live", table_dir, actions), _play("table", table_dir, actions)
        for (o1, r1, i1), (o2, r2, i2) in zip(live, table, strict=True):
            np.testing.assert_allclose(o1, o2, atol=1e-5)
            if r1 is None:
                continue
            assert r1 == pytest.approx(r2, abs=1e-5)
            for key in (*METRIC_NAMES, "cost_ms", "k", "keyframe", "frame", "intensity"):
                assert i1[key] == pytest.approx(i2[key], abs=1e-5), key


def test_auto_uses_the_table(table_dir: Path) -> None:
    env = gym.make("UT3Stream-Foggy-v0", length=LENGTH, tables=str(table_dir)).unwrapped
    env.reset(options={"stream_seed": SEED})
    assert env.replay_table is not None and env.replay_table.key.seed == SEED
    env.reset(options={"stream_seed": SEED + 1})  # no table: live
    assert env.replay_table is None


def test_tabulate_resumes(table_dir: Path) -> None:
    path = table_dir / "Foggy" / f"{SEED}-{LENGTH}.npy"
    mtime = path.stat().st_mtime_ns
    tabulate("Foggy", [SEED], length=LENGTH, out_dir=table_dir, workers=1, progress=False)
    assert path.stat().st_mtime_ns == mtime


def test_damaged_or_stale_tables_are_refused(table_dir: Path, tmp_path: Path) -> None:
    src = table_dir / "Foggy" / f"{SEED}-{LENGTH}.npy"
    bad = tmp_path / "Foggy"
    bad.mkdir()
    (bad / src.name).write_bytes(src.read_bytes()[:-100])  # truncated
    (bad / src.with_suffix(".json").name).write_text(src.with_suffix(".json").read_text())
    with pytest.raises(tables.TableError, match=r"truncated.*ut3-gym tabulate --task Foggy"):
        tables.load_table(bad / src.name)
    env = gym.make("UT3Stream-Foggy-v0", length=LENGTH, backend="table", tables=str(tmp_path))
    with pytest.raises(tables.TableError, match=str(bad / src.name)):
        env.reset(options={"stream_seed": SEED})
    # A table keyed to other source weights is stale.
    (bad / src.name).write_bytes(src.read_bytes())
    manifest = json.loads(src.with_suffix(".json").read_text())
    manifest["key"]["weights_sha256"] = "0" * 64
    (bad / src.with_suffix(".json").name).write_text(json.dumps(manifest))
    key = tables.TableKey(**{**manifest["key"], "ks": tuple(manifest["key"]["ks"])})
    good = tables.load_table(src)
    with pytest.raises(tables.TableError, match="weights_sha256"):
        tables.load_table(bad / src.name, expected=good.key)
    assert key != good.key


def test_tables_are_memory_mapped_read_only(table_dir: Path) -> None:
    t = tables.load_table(table_dir / "Foggy" / f"{SEED}-{LENGTH}.npy")
    assert isinstance(t.data, np.memmap) and not t.data.flags.writeable


def test_oracle_is_an_upper_bound(table_dir: Path) -> None:
    env = gym.make("UT3Stream-Foggy-v0", length=LENGTH, backend="table", tables=str(table_dir))
    u = env.unwrapped
    t = tables.load_table(table_dir / "Foggy" / f"{SEED}-{LENGTH}.npy")
    best = oracle.solve(t, u.lam, u.profile, u.objective)

    def ret(actions: list[int]) -> float:
        env.reset(options={"stream_seed": SEED})
        return sum(env.step(int(a))[1] for a in actions)

    assert ret(list(best.actions)) == pytest.approx(best.ret, abs=1e-9)
    rng = np.random.default_rng(1)
    candidates = [[a] * LENGTH for a in range(7)] + [
        list(rng.integers(0, 7, LENGTH)) for _ in range(40)
    ]
    for actions in candidates:
        assert ret(actions) <= best.ret + 1e-9
    # At a huge λ the oracle never pays for adaptation; at λ = 0 it adapts.
    assert not oracle.solve(t, 1e3, u.profile, u.objective).actions.any()
    assert oracle.solve(t, 0.0, u.profile, u.objective).actions.any()


def test_row_packing_is_a_bijection() -> None:
    T, nk = 7, 3
    rows = [tables.row_of(T, nk, j, i, t) for j in range(T) for i in range(nk) for t in range(j, T)]
    assert sorted(rows) == list(range(T, storage.n_rows(T, nk)))
    assert ut3_gym  # the package registers the ids the tests make


@pytest.mark.slow
def test_ray_engine_equals_local(table_dir: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray")  # the optional extra: pip install "ut3-gym[ray]"
    tabulate("Foggy", [SEED], length=LENGTH, out_dir=tmp_path, engine="ray", progress=False)
    a = tables.load_table(tmp_path / "Foggy" / f"{SEED}-{LENGTH}.npy").data
    b = tables.load_table(table_dir / "Foggy" / f"{SEED}-{LENGTH}.npy").data
    np.testing.assert_array_equal(a, b)
