"""Import paths of version 0.1 that moved in 0.2 (the role subpackages): importing one still
works for one minor version, returns the module at its new path and warns.

``import ut3_gym.tables`` gives :mod:`ut3_gym.replay.tables` (the same module object) with a
``DeprecationWarning`` naming the new path. ``ut3_gym.rollout`` stays the function it always
was (the module is :mod:`ut3_gym.agents.rollout`).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from types import ModuleType

MOVED = {
    "ut3_gym.io": "ut3_gym._internal.files",
    "ut3_gym.registry": "ut3_gym._internal.registry",
    "ut3_gym.objectives": "ut3_gym.ttt.objectives",
    "ut3_gym.profile": "ut3_gym.ttt.cost",
    "ut3_gym.curves": "ut3_gym.ttt.curves",
    "ut3_gym.backends": "ut3_gym.replay.live",
    "ut3_gym.tables": "ut3_gym.replay.tables",
    "ut3_gym.oracle": "ut3_gym.replay.oracle",
    "ut3_gym.env": "ut3_gym.envs.lam",
    "ut3_gym.mo": "ut3_gym.envs.multi_objective",
    "ut3_gym.registration": "ut3_gym.envs.registration",
    "ut3_gym.policies": "ut3_gym.agents.baselines",
    "ut3_gym.sb3": "ut3_gym.agents.sb3.train",
    "ut3_gym.sb3_load": "ut3_gym.agents.sb3.load",
    "ut3_gym.animation": "ut3_gym.leaderboard.animation",
    "ut3_gym.bench": "ut3_gym.cli.bench",
    "ut3_gym.info": "ut3_gym.cli.info",
}
"""Old module path → new module path (removed in 0.3)."""


class _Alias(importlib.abc.Loader):
    def __init__(self, new: str) -> None:
        self.new = new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        warnings.warn(
            f"{spec.name} moved to {self.new} in ut3-gym 0.2; import it from there (the old "
            "path goes in 0.3)",
            DeprecationWarning,
            stacklevel=2,
        )
        return importlib.import_module(self.new)

    def exec_module(self, module: ModuleType) -> None:
        pass  # the module at its new path is already executed

    def get_code(self, fullname: str) -> object:
        """The new module's code (``python -m <old path>`` runs it, warning)."""
        warnings.warn(f"{fullname} moved to {self.new}", DeprecationWarning, stacklevel=2)
        spec = importlib.util.find_spec(self.new)
        loader = getattr(spec, "loader", None)
        return loader.get_code(self.new) if loader is not None else None  # type: ignore[attr-defined]

    def is_package(self, fullname: str) -> bool:
        return False


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> importlib.machinery.ModuleSpec | None:
        new = MOVED.get(fullname)
        if new is None:
            return None
        return importlib.util.spec_from_loader(fullname, _Alias(new))


def install() -> None:
    """Let the old paths import (once per process)."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
