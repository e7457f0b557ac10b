"""The fresh-seed board: unseen streams, drawn by a seed, beside the public board."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import ut3_gym
from ut3_gym.leaderboard import load_entries
from ut3_gym.leaderboard.fresh import FRESH_SEEDS, fresh_streams, run_fresh
from ut3_gym.tasks import get_task, tasks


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
