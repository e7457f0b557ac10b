"""The board's trace cache: live traces and the streaming oracle's decisions, each a CSV with a
manifest (its SHA-256 and the job), keyed by everything its content depends on (the policy's
code, the checkpoint, the task, the table and the solver's code), read from a read-only shipped
cache too, and pruned only by name pattern and manifest (:func:`prune_traces`)."""

from __future__ import annotations

import ast
import contextlib
import functools
import hashlib
import importlib
import inspect
import json
import os
import re
import textwrap
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import pandas as pd

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.files import atomic_write, read_json, sha256_file
from ut3_gym._internal.manifest import write_manifest
from ut3_gym._internal.paths import REPOSITORY
from ut3_gym.leaderboard.entries import importable_from
from ut3_gym.metrics import ABS_REL_MAX

if TYPE_CHECKING:
    from ut3_gym.leaderboard.evaluation import Job


def _policy_code(name: str, folder: str = "") -> str:
    """Hash of the policy class's source: a changed policy invalidates its cached traces."""
    from ut3_gym.agents.registry import POLICIES

    cls = POLICIES.get(name)
    if cls is None:
        module, _, attr = name.partition(":")
        with importable_from(folder):
            cls = getattr(importlib.import_module(module), attr)
    try:
        src = inspect.getsource(cls)
    except (OSError, TypeError):
        src = name
    if name not in POLICIES:  # a plugin: every module of its folder (a helper it imports had
        src += _plugin_sources(cls)  # been changed under its cached traces)
    return hashlib.sha256(src.encode()).hexdigest()[:12]


def _plugin_sources(cls: Any) -> str:
    """The ``*.py`` files (path and content, up to 1 MiB each) under the folder holding a plugin
    class's module, subfolders included: what its code imports beside it, as a rule; and every
    other file there by path, size and modification time (a data file the plugin reads had
    been edited under its cached traces)."""
    try:
        here = Path(inspect.getfile(cls)).resolve().parent
    except (OSError, TypeError):
        return ""
    parts = []  # its subfolders' too (a package of helpers beside it), at most 1000 files each
    every = sorted(p for p in here.rglob("*") if "__pycache__" not in p.parts)
    for f in [p for p in every if p.suffix == ".py"][:1000]:
        with contextlib.suppress(OSError):
            name = f.relative_to(here).as_posix()
            parts.append(f"{name}\n{f.read_bytes()[: 1 << 20].decode('utf-8', 'replace')}")
    for f in [p for p in every if p.suffix != ".py"][:1000]:
        with contextlib.suppress(OSError):
            st = f.stat()
            parts.append(f"{f.relative_to(here).as_posix()} {st.st_size} {st.st_mtime_ns}\n")
    return "".join(parts)


def _trace_key(job: Job, env: gym.Env) -> str:
    u: Any = env.unwrapped
    key: dict[str, Any] = {}
    model = job.params.get("path")
    if isinstance(model, str) and Path(model).is_file():
        key["model_sha256"] = sha256_file(Path(model))  # a retrained model invalidates its traces
    blob = json.dumps(
        {
            **key,
            "policy": job.policy,
            "policy_code": _policy_code(job.policy, job.folder),
            "params": job.params,
            "task": u.spec_task.stream_digest(),
            "ks": list(u.ks),
            "stream_seed": job.stream_seed,
            "seed": job.seed,
            "length": u.length,
            "init": u.init,
            "checkpoint": u.source.sha256,
            "ttt": u.ttt_config.digest(),
            "profile": u.profile.to_json(),
        },
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


@checked
def read_cached_trace(path: str | Path, touch: bool = True) -> pd.DataFrame | None:
    """The cached trace at ``path`` (a ``.csv`` beside its ``.json`` manifest), or ``None`` when
    it is absent. A present trace whose manifest is unreadable or whose SHA-256 does not match
    is named in a ``UserWarning`` and ``None`` is returned (the caller rebuilds it). ``touch``
    marks a good trace as in use (see :func:`prune_traces`)."""
    path = Path(path)
    manifest_path = path.with_suffix(".json")
    if not path.is_file() and not manifest_path.is_file():
        return None
    problem = None
    if not path.is_file():
        problem = "its trace is missing"
    elif not manifest_path.is_file():
        problem = "its manifest is missing"
    else:
        try:
            manifest = read_json(manifest_path)
            if not isinstance(manifest, dict) or "sha256" not in manifest:
                problem = "its manifest has no 'sha256'"
            elif manifest["sha256"] != sha256_file(path):
                problem = "its SHA-256 does not match the manifest"
        except (OSError, ValueError) as err:
            problem = f"its manifest cannot be read ({err})"
    trace = None
    if problem is None:
        try:
            trace = pd.read_csv(path)
            problem = _impossible(trace)
        except (OSError, ValueError) as err:  # pandas' parser errors are ValueErrors
            problem = f"it cannot be read as CSV ({' '.join(str(err).split())[:120]})"
    if problem is not None:
        warnings.warn(f"corrupt cached trace {path}: {problem}; rebuilding it", stacklevel=3)
        return None
    if touch:
        for used in (path, manifest_path):
            os.utime(used)
    return trace


def _impossible(trace: pd.DataFrame) -> str | None:
    """What in ``trace`` no episode writes (its sha256 is only the file's own hash: an edited
    trace with a recomputed one had scored above the oracle), or ``None``: of the columns it
    has, abs_rel in [0, ``ABS_REL_MAX``] or NaN (no ground truth), rewards finite, costs
    finite and ≥ 0."""

    def column(name: str) -> np.ndarray:  # an oracle's decision trace holds actions only
        return trace[name].to_numpy(float) if name in trace.columns else np.zeros(0)

    abs_rel, cost = column("abs_rel"), column("cost_ms")
    if ((abs_rel < 0) | (abs_rel > ABS_REL_MAX)).any():
        return f"it holds abs_rel outside [0, {ABS_REL_MAX:g}]"
    if not np.isfinite(column("reward")).all():
        return "it holds a reward that is not finite"
    if not (np.isfinite(cost).all() and (cost >= 0).all()):
        return "it holds a cost that is not a finite number ≥ 0"
    return None


def _portable(folder: str | Path) -> str:
    """``folder`` relative to the repository when inside it (a shipped manifest names no
    machine's path), else as given."""
    try:
        return str(Path(folder).resolve().relative_to(REPOSITORY))
    except ValueError:
        return str(folder)


def write_cached_trace(path: Path, trace: pd.DataFrame, job: Job) -> None:
    """Write ``trace`` and its manifest (the job and the trace's SHA-256) atomically."""
    atomic_write(path, lambda f: f.write(trace.to_csv(index=False).encode()))
    job_fields = {k: v for k, v in job.__dict__.items() if not (k == "folder" and not v)}
    if job_fields.get("folder"):
        job_fields["folder"] = _portable(job_fields["folder"])
    write_manifest(path, {"job": job_fields}, indent=1)


def _cached(
    name: str, cache_dir: str | Path | None, read_only: tuple[str | Path, ...]
) -> tuple[Path | None, pd.DataFrame | None]:
    """(where ``name`` goes in ``cache_dir``, the cached trace of that name in ``cache_dir`` or
    else in a ``read_only`` cache, or None)."""
    path = Path(cache_dir) / name if cache_dir is not None else None
    found = read_cached_trace(path) if path is not None else None
    for other in read_only:
        if found is None and Path(other).resolve() != Path(cache_dir or "").resolve():
            found = read_cached_trace(Path(other) / name, touch=False)
    return path, found


class _Schedule:
    """A fixed schedule played as a policy: the streaming oracle's decisions as cached."""

    def __init__(self, actions: list[int]) -> None:
        self.actions = actions

    def reset(self, env: gym.Env, seed: int | None = None) -> None:
        self._t = 0

    def act(self, obs: Any, info: dict[str, Any]) -> int:
        t, self._t = self._t, self._t + 1
        return self.actions[t]


@functools.cache
def _solver_code(protocol: str = "streaming") -> str:
    """Hash of the code a board oracle's decisions depend on: its dynamic program, the
    clock, the tables' row layout and the env's call of the solver (for a clock of its own
    module, the whole module, whose env and solver sit together)."""
    import sys

    from ut3_gym.agents.baselines import Oracle
    from ut3_gym.envs.protocols import PROTOCOLS
    from ut3_gym.envs.streaming import UT3StreamRTEnv
    from ut3_gym.replay import streaming_oracle, tables
    from ut3_gym.ttt import clock

    own: tuple[Any, ...] = (UT3StreamRTEnv.optimal_actions,)
    if protocol != "streaming":
        cls = PROTOCOLS[protocol].env_class()
        own = tuple(
            sys.modules[c.__module__] for c in cls.__mro__ if c.__module__ == cls.__module__
        )
    parts = (streaming_oracle, clock, tables.row_of, tables.held_rows, Oracle, *own)
    src = "".join(_logic(inspect.getsource(part)) for part in parts)
    return hashlib.sha256(src.encode()).hexdigest()[:12]


def _logic(source: str) -> str:
    """``source`` without its import statements, normalized by :func:`ast.unparse`: what a
    module does, not where it sits (a move or a reordered import keeps the cache)."""
    tree = ast.parse(textwrap.dedent(source))
    tree.body = [n for n in tree.body if not isinstance(n, ast.Import | ast.ImportFrom)]
    return ast.unparse(tree)


def _streaming_oracle(
    env: gym.Env, job: Job, cache_dir: str | Path | None, read_only: tuple[str | Path, ...]
) -> _Schedule:
    """A board oracle's decisions on the job's stream (the streaming clock's, or another
    clock's): cached like a live trace, keyed by the solver's code, the table (its key and
    SHA-256), the clock and λ or the clock's ``oracle_inputs`` (one dynamic
    program is a second or two; the 104 of a board, most of the streaming board's time). A
    cached schedule is the ``action`` column of a trace-named CSV."""
    env.reset(seed=job.seed, options={"stream_seed": job.stream_seed})  # its table and clock
    u: Any = env.unwrapped
    table = u.table()
    manifest = read_json(table.path.with_suffix(".json"))
    fields: dict[str, Any] = {
        "policy": "oracle",
        "solver": _solver_code(job.protocol),
        "table": table.key.to_dict(),
        "table_sha256": manifest["sha256"],
    }
    if job.protocol == "streaming":
        fields.update(clock=repr(u.clock), lam=u.lam)
    else:  # the clock's own inputs (its clock, share, budget, …)
        fields.update(protocol=job.protocol, inputs=u.oracle_inputs)
    blob = json.dumps(fields, sort_keys=True)
    name = f"{job.task}-{job.stream_seed}-{hashlib.sha256(blob.encode()).hexdigest()[:20]}.csv"
    path, found = _cached(name, cache_dir, read_only)
    if found is not None:
        return _Schedule([int(a) for a in found["action"]])
    actions = [int(a) for a in u.optimal_actions()]
    if path is not None:
        write_cached_trace(path, pd.DataFrame({"action": actions}), job)
    return _Schedule(actions)


TRACE_NAME = re.compile(r"[A-Za-z0-9_.]+-\d+-[0-9a-f]{20}")
"""The stem of a cached trace the board writes: ``<task>-<stream seed>-<trace key>``."""


def is_board_trace(path: Path) -> bool:
    """Whether ``path`` (a ``.csv`` or its ``.json``) is one half of a trace the board wrote: a
    :data:`TRACE_NAME` stem whose manifest is a JSON object with ``job`` and ``sha256``."""
    if path.suffix not in (".csv", ".json") or not TRACE_NAME.fullmatch(path.stem):
        return False
    try:
        manifest = read_json(path.with_suffix(".json"))
    except (OSError, ValueError):
        return False
    return isinstance(manifest, dict) and {"job", "sha256"} <= set(manifest)


@checked
def prune_traces(cache: str | Path, before: float) -> list[Path]:
    """Delete cached traces not used since ``before`` (a ``time.time()``): after a full board
    every trace still valid was read or written, so the rest belong to changed entries,
    checkpoints, profiles or tasks. Only the board's own traces are candidates
    (:func:`is_board_trace`: name pattern and manifest); any other file in ``cache`` is left
    alone, whatever its age. Returns the deleted files."""
    cache = Path(cache)
    old = [
        p for p in sorted(cache.glob("*.csv")) if is_board_trace(p) and p.stat().st_mtime < before
    ]
    gone = []
    for path in old:
        for half in (path, path.with_suffix(".json")):
            half.unlink(missing_ok=True)
            gone.append(half)
    return gone
