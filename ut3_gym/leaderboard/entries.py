"""Competitor entries: ``*.toml`` files → :class:`Entry` records → policies.

An entry names a policy (built-in or ``module:Class``), the settings it sweeps (``params``:
each becomes the constructor keywords of one policy) and its seeds. A ``module:Class`` policy
is imported with the entry file's folder last on ``sys.path`` while it is imported (a module
of that name found first elsewhere is refused: :func:`check_plugin_origin`), and a relative
``path`` parameter resolves next to the entry file, so a competitor folder is self-contained.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from math import isfinite
from pathlib import Path
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, Field

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.files import read_small, read_toml, sha256_file
from ut3_gym._internal.paths import user_path
from ut3_gym._internal.schema import STRICT, SchemaError, bounded, validate
from ut3_gym.agents.registry import build_policy, policy_class
from ut3_gym.envs.protocols import board_protocol, board_protocol_names, observation_fields
from ut3_gym.tasks import POLICIES_DIR

REFERENCES = ("never", "oracle")
"""Entries the normalized score needs (never = 0, oracle = 1); a board always has them, and an
entry of that name must play that policy."""
MAX_SETTINGS = 1000
"""Most settings (``params`` tables) an entry may sweep."""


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
    protocols: tuple[str, ...] = field(default_factory=lambda: tuple(board_protocol_names()))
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
    """Put ``folder`` last on ``sys.path`` for the duration (no-op for ``None`` or ``""``): a
    plugin module in it is found, but nothing in it shadows an installed package (a
    ``stable_baselines3/`` folder beside an entry is never imported)."""
    if not folder:
        yield
        return
    entry = str(folder)
    sys.path.append(entry)
    try:
        yield
    finally:
        with contextlib.suppress(ValueError):
            sys.path.remove(entry)


def check_plugin_origin(policy: str, folder: str | Path, source: str) -> None:
    """A ``module:Class`` policy whose module lies beside its entry is imported from there:
    one that the import path finds first elsewhere (the working directory under ``python -m``,
    ``$PYTHONPATH``, a module of that name already imported) is refused before it is imported
    (``importlib.util.find_spec`` of the top-level name runs nothing)."""
    import importlib.machinery
    import importlib.util

    top = policy.partition(":")[0].split(".")[0]
    here = Path(folder)
    forms = [here / top, *(here / f"{top}{x}" for x in importlib.machinery.all_suffixes())]
    if not any(f.exists() for f in forms):  # no source, bytecode, extension or package of it
        return  # an installed module: the import path decides, as for any import
    with importable_from(folder):
        try:
            spec = importlib.util.find_spec(top)
        except (ImportError, ValueError):
            spec = None
    origin = (
        None
        if spec is None
        else (spec.origin or next(iter(spec.submodule_search_locations or []), None))
    )
    if origin is not None and not Path(origin).resolve().is_relative_to(here.resolve()):
        raise SchemaError(
            f"{source}: policy {policy!r}: module {top} beside the entry is shadowed by "
            f"{origin}, which the import path finds first; rename the module or run elsewhere"
        )


def entry_policy(
    policy: str, params: dict[str, Any], folder: str | Path | None = None, source: str = ""
) -> Any:
    """The policy of one setting: ``make_policy(policy, **params)`` with a ``module:Class``
    imported relative to ``folder`` (the entry file's folder); ``source`` names the setting in
    errors. Only a ``module:Class`` plugin sees ``folder`` on ``sys.path``: a built-in policy
    imports nothing from it (a ``stable_baselines3/`` folder beside an ``sb3`` entry is
    never imported)."""
    with importable_from(folder if ":" in policy else None):
        return build_policy(policy, params, source or f"policy {policy!r}")


def _beside(params: dict[str, Any], folder: Path, where: str = "") -> dict[str, Any]:
    """Model files named relative to the entry resolve beside it, and only there: a missing one
    is named at that path (never replaced by a file of that name elsewhere, such as a shipped
    model). ``where`` (the entry file and setting) prefixes an error."""
    for name in ("path", "vecnormalize"):
        value, label = params.get(name), f"{where}: {name}" if where else name
        if isinstance(value, str) and value.startswith("~"):  # as a shell would expand it
            value = params[name] = str(user_path(value, label))
        if isinstance(value, str) and not user_path(value, label).is_absolute():
            beside = folder / value
            params[name] = str(beside.resolve() if beside.is_file() else beside.absolute())
    return params


class EntryFile(BaseModel):
    """The schema of an entry ``*.toml`` file (strict: ``"false"`` is not a boolean)."""

    model_config = STRICT

    name: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.+-]+$")]
    policy: Annotated[str, Field(min_length=1, max_length=200)]
    params: Annotated[list[dict[str, Any]], Field(max_length=MAX_SETTINGS)] | dict[str, Any] = (
        Field(default_factory=lambda: [dict[str, Any]()])
    )
    """The settings: each table is the constructor keywords of one policy."""
    seeds: Annotated[list[bounded("seed")], Field(min_length=1, max_length=1000)] = [0]  # type: ignore[valid-type]
    headline: Annotated[int, Field(ge=0)] = 0
    description: Annotated[str, Field(max_length=2000)] = ""
    bound: bool = False
    """An upper bound (the oracle): shown, not ranked."""
    trusted: bool = False
    """``true``: the entry's model files may be unpickled — code the board runs."""
    protocols: Annotated[
        list[Annotated[str, AfterValidator(board_protocol)]], Field(min_length=1, max_length=16)
    ] = Field(default_factory=board_protocol_names)


def _entry_class(entry: Entry, path: Path) -> Any:
    """The class of ``entry``'s policy; an unknown or unimportable one names the entry file."""
    try:
        with importable_from(entry.folder if ":" in entry.policy else None):
            return policy_class(entry.policy)
    except ModuleNotFoundError as err:
        raise SchemaError(
            f"{path}: policy {entry.policy!r}: {err} (a 'module:Class' is imported from "
            f"the entry's folder {entry.folder} or the installed packages)"
        ) from err
    except SchemaError as err:
        raise SchemaError(f"{path}: {err}") from None


def _defaults(cls: Any) -> dict[str, Any]:
    """The constructor defaults of a policy class (none where its signature is unreadable)."""
    import inspect

    try:
        params = inspect.signature(cls).parameters.values()
    except (TypeError, ValueError):
        return {}
    return {p.name: p.default for p in params if p.default is not inspect.Parameter.empty}


def _clairvoyant(policy: str, folder: str) -> bool:
    """Whether ``policy`` is the oracle (by name or as ``module:Class``)."""
    from ut3_gym.agents.baselines import Oracle

    if policy == "oracle":
        return True
    if ":" not in policy:
        return False
    try:
        with importable_from(folder):
            cls = policy_class(policy)
    except Exception:  # an unimportable plugin is reported when its settings are checked
        return False
    return isinstance(cls, type) and issubclass(cls, Oracle)


def _not_plain(value: Any, where: str = "") -> str:
    """What in a setting is no plain JSON value (a TOML date, NaN, ±inf), as ``key = value``;
    ``""`` when all is plain."""
    if isinstance(value, dict):
        return next((b for k, v in value.items() if (b := _not_plain(v, k))), "")
    if isinstance(value, list):
        return next((b for v in value if (b := _not_plain(v, where))), "")
    plain = isinstance(value, str | bool | int) or (isinstance(value, float) and isfinite(value))
    return "" if plain else f"{where} = {value!r} ({type(value).__name__})"


@checked
def load_entry(path: str | Path) -> Entry:
    """One entry file; raises ``ValueError`` (:class:`SchemaError`) naming the file, the field,
    the value and what is valid."""
    path = Path(path)
    raw = validate(EntryFile, read_toml(path), str(path))
    params = [raw.params] if isinstance(raw.params, dict) else list(raw.params)
    if not params:
        raise SchemaError(f"{path}: field 'params' is empty; give at least one setting ({{}})")
    for i, p in enumerate(params):
        if bad := _not_plain(p):  # what results.csv's params column records, as JSON
            raise SchemaError(
                f"{path}: params[{i}] holds {bad}; valid: strings, booleans, integers, finite "
                "numbers and arrays or tables of them"
            )
        if isinstance(p, dict) and "trusted" in p:  # trust is the entry's, said once at the top
            raise SchemaError(
                f"{path}: params[{i}] sets 'trusted'; an entry trusts its model files only "
                "with a top-level `trusted = true`"
            )
    if path.parent.resolve() != POLICIES_DIR.resolve():  # a relative model path: beside it
        where = [f"{path}: params[{i}]" for i in range(len(params))]
        params = [_beside(dict(p), path.parent, w) for p, w in zip(params, where, strict=True)]
    if raw.trusted:
        params = [{**p, "trusted": True} for p in params]
    entry = Entry(
        name=raw.name,
        policy=raw.policy,
        settings=tuple(dict(p) for p in params),
        seeds=tuple(raw.seeds),
        headline=raw.headline,
        description=raw.description,
        bound=raw.bound,
        path=str(path),
        protocols=tuple(raw.protocols),
    )
    check_entry(entry, path)
    return entry


def check_entry(entry: Entry, path: str | Path) -> None:
    """Raise :class:`SchemaError` (naming ``path``: the entry file, or what built the entry in
    code) unless ``entry`` is one an entry file could give: its fields by :class:`EntryFile`'s
    schema, then its policy, settings (each built), seeds, protocols, references and bounds."""
    fields = {**{k: getattr(entry, k) for k in EntryFile.model_fields if hasattr(entry, k)},
              "params": entry.settings}  # fmt: skip
    validate(EntryFile, {k: list(v) if isinstance(v, tuple) else v for k, v in fields.items()},
             str(path))  # fmt: skip
    if not entry.settings or not all(isinstance(p, dict) for p in entry.settings):
        raise SchemaError(f"{path}: settings must be a non-empty tuple of dicts")
    if ":" in entry.policy:
        check_plugin_origin(entry.policy, entry.folder, str(path))
    cls = _entry_class(entry, Path(path))
    keys = [json.dumps(s, sort_keys=True, default=str) for s in entry.settings]
    if len(set(keys)) != len(keys):
        raise SchemaError(f"{path}: field 'params' repeats a setting")
    defaults = _defaults(cls)  # {q = 0.9} and {q = 0.9, k = 16} are one setting
    filled = [{**defaults, **setting} for setting in entry.settings]
    for i, setting in enumerate(filled):
        if setting in filled[:i]:
            raise SchemaError(
                f"{path}: params[{i}] repeats params[{filled.index(setting)}] once the policy's "
                "defaults are filled in; give each setting once"
            )
    if len(set(entry.seeds)) != len(entry.seeds):
        raise SchemaError(f"{path}: field 'seeds' repeats a seed ({list(entry.seeds)})")
    if len(set(entry.protocols)) != len(entry.protocols):
        raise SchemaError(
            f"{path}: field 'protocols' repeats a protocol ({list(entry.protocols)}); "
            "name each once"
        )
    if (ref := entry.name.lower()) in REFERENCES and (entry.name != ref or entry.policy != ref):
        raise SchemaError(  # "Never" playing always had been ranked above the zero, "never"
            f"{path}: the name {entry.name!r} is (up to case) the reference {ref!r} of the "
            f"normalized score: it must be {ref!r} and must play policy {ref!r}; rename it"
        )
    if entry.name in REFERENCES and set(entry.protocols) != set(board_protocol_names()):
        raise SchemaError(
            f"{path}: {entry.name!r} is a reference of the normalized score on every protocol; "
            f"it plays them all (leave 'protocols' out), not only {list(entry.protocols)}"
        )
    if entry.name == "never" and entry.bound:
        raise SchemaError(
            f"{path}: 'never' is the normalized score's zero, ranked like any entry; it is no "
            "bound (leave out `bound`)"
        )
    if _clairvoyant(entry.policy, entry.folder) and not entry.bound:
        raise SchemaError(
            f"{path}: policy {entry.policy!r} is clairvoyant (it reads the table): mark the entry "
            "`bound = true` (shown, not ranked)"
        )
    if not entry.headline < len(entry.settings):
        raise SchemaError(
            f"{path}: field 'headline' = {entry.headline} is not a setting index; valid: "
            f"0 … {len(entry.settings) - 1}"
        )
    observed = observation_fields()
    for i, setting in enumerate(entry.settings):
        # Every setting is built before any work: a model file that cannot load, or one that
        # observes what the entry's protocols do not give, fails here, naming the setting.
        where = f"{path}: params[{i}]"
        try:
            built = entry_policy(entry.policy, setting, entry.folder, where)
        except ModuleNotFoundError as err:
            raise SchemaError(
                f"{path}: policy {entry.policy!r}: {err} (a 'module:Class' is imported from "
                f"the entry's folder {entry.folder} or the installed packages)"
            ) from err
        for name in entry.protocols if hasattr(built, "check_observation") else ():
            try:
                built.check_observation(observed[name], f"protocol {name!r}")
            except ValueError as err:
                raise SchemaError(f"{where}: {err}") from None


def entry_digest(path: str | Path) -> str:
    """sha256 of an entry file and of the model files its settings name (``path``,
    ``vecnormalize``; relative ones beside the entry): what a board's provenance compares with
    the shipped entry of that name."""
    path = Path(path)
    h = hashlib.sha256(read_small(path))
    params = read_toml(path).get("params", [{}])
    for setting in [params] if isinstance(params, dict) else params:
        for key in ("path", "vecnormalize"):
            value = setting.get(key) if isinstance(setting, dict) else None
            if isinstance(value, str):
                f = user_path(value, key)
                f = f if f.is_absolute() else path.parent / f
                h.update(sha256_file(f).encode() if f.is_file() else b"missing")
    return h.hexdigest()


def shipped_digests() -> dict[str, str]:
    """:func:`entry_digest` of every shipped entry, by entry name."""
    out = {}
    for f in sorted(POLICIES_DIR.glob("*.toml")):
        name = read_toml(f).get("name")
        if isinstance(name, str):
            out[name] = entry_digest(f)
    return out


@checked
def load_entries(directory: str | Path | None = None) -> list[Entry]:
    """Every ``*.toml`` entry in ``directory`` (default: the shipped ``policies/``), sorted by
    file name."""
    d = Path(directory) if directory is not None else POLICIES_DIR
    if not d.is_dir():
        what = "is not a folder" if d.exists() else "does not exist"
        raise ValueError(f"policies folder {d} {what}; give a folder of entry *.toml files")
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
    """Raise ``ValueError`` unless every reference entry is among ``entries``, no two share a
    name and each is sound (:func:`check_entry`: an entry built in code is held to an entry
    file's rules; one named ``never`` that plays another policy had been the zero of every
    score)."""
    names = [e.name for e in entries]
    if twice := sorted({n for n in names if names.count(n) > 1}):
        raise ValueError(f"entries {twice} appear twice; each entry name once")
    for e in entries:  # Entry objects: evaluate's signature (@checked)
        check_entry(e, e.path or f"entry {e.name!r}")
    if missing := [n for n in REFERENCES if n not in set(names)]:
        raise ValueError(
            f"the board needs the {list(REFERENCES)} entries for normalization; missing "
            f"{missing} (run_leaderboard adds the shipped ones: see with_references)"
        )
