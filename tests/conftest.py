"""Fixtures shared across the test packages."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tabulated(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str, int, int], Path]:
    """``tabulated(task, seed, length)``: a folder holding that stream's table, tabulated once
    per session (one worker at the session's one torch thread, so that live steps reproduce
    its cells bit for bit; no progress bar)."""
    from ut3_gym.replay.tabulate import tabulate

    made: dict[tuple[str, int, int], Path] = {}

    def make(task: str, seed: int, length: int) -> Path:
        key = (task, seed, length)
        if key not in made:
            out = tmp_path_factory.mktemp(f"tables-{task}-{seed}-{length}")
            tabulate(task, [seed], length, out_dir=out, workers=1, threads=1, progress=False)
            made[key] = out
        return made[key]

    return make
