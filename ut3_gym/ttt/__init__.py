"""Test-time training: the engine (:mod:`~ut3_gym.ttt.engine`), its objectives
(:mod:`~ut3_gym.ttt.objectives`), the device's cost profile (:mod:`~ut3_gym.ttt.cost`), the
streaming clock built from it (:mod:`~ut3_gym.ttt.clock`) and the gain-per-k curve
(:mod:`~ut3_gym.ttt.curves`).

``from ut3_gym.ttt import TTTConfig`` (and the engine's other public names) still works: they
are looked up in :mod:`~ut3_gym.ttt.engine` on first use, so that importing the objectives
(which task files need) does not import torch.
"""

from __future__ import annotations

from typing import Any

_ENGINE = frozenset(
    {"Adaptation", "DivergedError", "Frame", "StateDict", "TTTConfig", "TTTEngine"}
    | {"frame_from_stream"}
)


def __getattr__(name: str) -> Any:
    if name in _ENGINE:
        from ut3_gym.ttt import engine

        return getattr(engine, name)
    raise AttributeError(f"module 'ut3_gym.ttt' has no attribute {name!r}")
