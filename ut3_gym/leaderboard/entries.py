"""Competitor entries: ``*.toml`` files → :class:`Entry` records → policies.

An entry names a policy (built-in or ``module:Class``), the settings it sweeps (``params``:
each becomes the constructor keywords of one policy) and its seeds. A ``module:Class`` policy
is imported with the entry file's folder first on ``sys.path``, and a relative ``path``
parameter resolves next to the entry file, so a competitor folder is self-contained.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ut3_gym.io import read_toml
from ut3_gym.policies import make_policy
from ut3_gym.tasks import POLICIES_DIR

REFERENCES = ("never", "oracle")
"""Entries the normalized score needs (never = 0, oracle = 1); a board always has them."""
ENTRY_KEYS = (
    "name", "policy", "params", "seeds", "headline", "description", "bound", "trusted",
    "protocols",
)  # fmt: skip
"""``trusted = true``: the entry's model files may be unpickled — code the board runs."""


@dataclass(frozen=True)
class Entry:
    """A competitor: a policy and the settings it sweeps."""

    name: str
    policy: str
    settings: tuple[dict[str, Any], ...]
    seeds: tuple[int, ...] = (0,)
    headline: int = 0
    """Index of the setting shown in the headline table (chosen a priori, not on test)."""
    description: str = ""
    bound: bool = False
    """An upper bound (the oracle), shown but not ranked."""
    path: str = ""
    """The entry's TOML file."""
    protocols: tuple[str, ...] = ("lambda", "streaming")
    """The boards the entry plays (a scheduler trained on one protocol's observation plays
    that one)."""

    def label(self, i: int) -> str:
        """The ``i``-th setting as ``key=value, …`` (``-`` when it has none)."""
        s = self.settings[i]
        return ", ".join(f"{k}={v}" for k, v in s.items()) or "-"

    @property
    def folder(self) -> str:
        """The folder of the entry file (where its ``module:Class`` is imported from)."""
        return str(Path(self.path).resolve().parent) if self.path else ""


@contextlib.contextmanager
def importable_from(folder: str | Path | None) -> Iterator[None]:
    """Put ``folder`` first on ``sys.path`` for the duration (no-op for ``None`` or ``""``)."""
    if not folder:
        yield
        return
    entry = str(folder)
    sys.path.insert(0, entry)
    try:
        yield
    finally:
        with contextlib.suppress(ValueError):
            sys.path.remove(entry)


def entry_policy(policy: str, params: dict[str, Any], folder: str | Path | None = None) -> Any:
    """The policy of one setting: ``make_policy(policy, **params)`` with a ``module:Class``
    imported relative to ``folder`` (the entry file's folder)."""
    with importable_from(folder):
        return make_policy(policy, **params)


def _beside(params: dict[str, Any], folder: Path) -> dict[str, Any]:
    for name in ("path", "vecnormalize"):  # model files named relative to the entry
        value = params.get(name)
        if isinstance(value, str) and not Path(value).is_absolute() and (folder / value).is_file():
            params[name] = str((folder / value).resolve())
    return params


def load_entry(path: str | Path) -> Entry:
    """One entry file; raises ``ValueError`` naming the file and what is wrong."""
    path = Path(path)
    raw = read_toml(path)
    unknown = set(raw) - set(ENTRY_KEYS)
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)}; valid: {sorted(ENTRY_KEYS)}")
    if "name" not in raw or "policy" not in raw:
        raise ValueError(f"{path}: an entry needs 'name' and 'policy'")
    params = raw.get("params", [{}])
    if isinstance(params, dict):
        params = [params]
    if path.parent.resolve() != POLICIES_DIR.resolve():
        # A file named by a relative ``path`` (a trained model) lives next to its entry.
        params = [_beside(dict(p), path.parent) for p in params]
    if raw.get("trusted", False) is True:
        params = [{**p, "trusted": True} for p in params]
    entry = Entry(
        name=str(raw["name"]),
        policy=str(raw["policy"]),
        settings=tuple(dict(p) for p in params),
        seeds=tuple(int(s) for s in raw.get("seeds", [0])),
        headline=int(raw.get("headline", 0)),
        description=str(raw.get("description", "")),
        bound=bool(raw.get("bound", False)),
        path=str(path),
        protocols=tuple(str(p) for p in raw.get("protocols", ("lambda", "streaming"))),
    )
    bad = set(entry.protocols) - {"lambda", "streaming"}
    if bad or not entry.protocols:
        raise ValueError(
            f"{path}: protocols {list(entry.protocols)} must be a non-empty subset of "
            "['lambda', 'streaming']"
        )
    if not 0 <= entry.headline < len(entry.settings):
        raise ValueError(f"{path}: headline {entry.headline} is not a setting index")
    try:
        entry_policy(entry.policy, entry.settings[0], entry.folder)  # fail early on a bad entry
    except ModuleNotFoundError as err:
        raise ValueError(
            f"{path}: policy {entry.policy!r}: {err} (a 'module:Class' is imported from the "
            f"entry's folder {entry.folder} or the installed packages)"
        ) from err
    return entry


def load_entries(directory: str | Path | None = None) -> list[Entry]:
    """Every ``*.toml`` entry in ``directory`` (default: the shipped ``policies/``), sorted by
    file name."""
    d = Path(directory) if directory is not None else POLICIES_DIR
    if not d.is_dir():
        raise ValueError(f"policies folder {d} does not exist")
    if not any(d.glob("*.toml")):
        raise ValueError(f"policies folder {d} holds no entry *.toml files")
    entries = [load_entry(path) for path in sorted(d.glob("*.toml"))]
    names = [e.name for e in entries]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate entry names in {d}: {names}")
    return entries


def with_references(entries: list[Entry]) -> list[Entry]:
    """``entries`` plus the shipped reference entries (:data:`REFERENCES`) they lack, first."""
    have = {e.name for e in entries}
    missing = [n for n in REFERENCES if n not in have]
    if not missing:
        return entries
    shipped = {e.name: e for e in load_entries(POLICIES_DIR)}
    return [shipped[n] for n in missing] + entries


def check_references(entries: list[Entry]) -> None:
    """Raise ``ValueError`` unless every reference entry is among ``entries``."""
    missing = [n for n in REFERENCES if n not in {e.name for e in entries}]
    if missing:
        raise ValueError(
            f"the board needs the {list(REFERENCES)} entries for normalization; missing "
            f"{missing} (run_leaderboard adds the shipped ones: see with_references)"
        )
