"""Shipped artifacts: each has a manifest, and a small part of it is regenerated and compared."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from ut3_gym._internal.paths import SHIPPED_TABLES
from ut3_gym.model.checkpoint import load_checkpoint
from ut3_gym.replay.storage import EXACT_COLUMNS, FRACTION_COLUMNS, FRACTION_SCALE, HALF_COLUMNS
from ut3_gym.replay.tables import load_table, row_of, table_key
from ut3_gym.replay.tabulate import compute_table
from ut3_gym.tasks import POLICIES_DIR, get_task, tasks
from ut3_gym.ttt.engine import TTTConfig


def _shipped() -> list:
    return sorted(SHIPPED_TABLES.glob("*/*.npy"))


def test_every_task_ships_its_test_tables() -> None:
    source = load_checkpoint()
    for name in tasks():
        spec = get_task(name)
        for seed in spec.seeds.test:
            key = table_key(
                spec, seed, spec.length, source, TTTConfig(objective=spec.env.objective)
            )
            load_table(SHIPPED_TABLES / key.filename(), expected=key)  # raises if stale
    total = sum(p.stat().st_size for p in SHIPPED_TABLES.glob("*/*.npy"))
    # The budget of every shipped table (packed: 1.65 MB a 100-frame test stream, 70 kB a
    # 20-frame train stream), held-out tasks' test tables included.
    assert total <= 160 * 10**6


def test_a_shipped_table_regenerates() -> None:
    """Recompute the source rows and the last keyframe's block of one table and compare."""
    path = _shipped()[0]
    table = load_table(path)
    spec = get_task(table.key.task)
    T, nk = table.T, len(table.key.ks)
    j = T - 2
    cells, _ = compute_table(
        spec,
        table.key.seed,
        T,
        load_checkpoint(),
        TTTConfig(objective=spec.env.objective),
        keyframes=[j],
    )
    rows = np.r_[0:T, row_of(T, nk, j, 0, j) : row_of(T, nk, j, nk - 1, T - 1) + 1]
    got, shipped = cells[rows], np.asarray(table.data)[rows]
    # Packed storage: float32 where observations and rewards read (exact up to float noise),
    # float16 and 1/254 codes where only reports do (tables.py).
    exact, half, frac = (list(c) for c in (EXACT_COLUMNS, HALF_COLUMNS, FRACTION_COLUMNS))
    np.testing.assert_allclose(got[:, exact], shipped[:, exact], atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(got[:, half], shipped[:, half], rtol=2.0**-11 + 1e-5)
    np.testing.assert_allclose(got[:, frac], shipped[:, frac], atol=0.5 / FRACTION_SCALE + 1e-5)


def test_learned_scheduler_matches_its_manifest() -> None:
    manifest_path = POLICIES_DIR / "sb3_ppo.json"
    if not manifest_path.is_file():
        pytest.fail("policies/sb3_ppo.json is missing; rebuild with `ut3-gym train-scheduler`")
    manifest = json.loads(manifest_path.read_text())
    data = (POLICIES_DIR / manifest["file"]).read_bytes()
    assert hashlib.sha256(data).hexdigest() == manifest["sha256"]
    assert manifest["config"]["algo"] == "ppo"
    for split in ("train_seeds", "val_seeds"):
        for task, seeds in manifest[split].items():
            assert get_task(task).held_out is None, f"it saw the held-out task {task}"
            assert not set(seeds) & set(get_task(task).seeds.test), f"it saw a {task} test stream"
    assert set(manifest["train_seeds"]) == set(tasks(held_out=False))  # every seen task
