"""Regression tests of the twenty-seventh probe's rows on files and envs (27B; the API rows,
27A, are in ``tests/test_api_arguments.py``): docs/RELIABILITY.md, *The argument pass of the
API below the envs, and the twenty-seventh probe*."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import pytest
import torch

import ut3_gym


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.mark.parametrize(
    ("eid", "kwargs", "message"),
    [
        (
            "UT3StreamBudgetLow-Night-v0",
            {"budget_frames": 1.0},
            r"fixes budget_frames=0\.05; budget_frames=1\.0 plays under UT3StreamBudget-Night",
        ),
        (
            "UT3StreamMeasured-Night-v0",
            {"cost": "profile"},
            r"fixes cost='measured'; cost='profile' plays under UT3Stream-Night-v0",
        ),
    ],
)
def test_an_id_fixes_its_protocols_settings(eid: str, kwargs: dict, message: str) -> None:
    """``budget_frames=1.0`` under the 5 % budget's id had played a full budget; a profile
    cost under the measured id a deterministic one."""
    env = gym.make(eid, **kwargs)
    with pytest.raises(ValueError, match=message):
        env.reset(seed=0)
    gym.make(eid).reset(seed=0)  # the id's own settings play


def test_a_setting_no_stream_of_the_task_reads_is_refused(tmp_path: Path) -> None:
    """``mixed_kinds`` on a fog task had been accepted (and entered its fingerprint)."""
    path = tmp_path / "fogmix.toml"
    path.write_text(
        'name = "FogMix27"\nshift = "fog"\nmixed_kinds = ["fog"]\n'
        "[seeds]\ntrain = [0]\nval = [1]\ntest = [2]\n"
    )
    with pytest.raises(ValueError, match=r"mixed_kinds is read only by shift = \"mixed\""):
        ut3_gym.register_task_file(path)
