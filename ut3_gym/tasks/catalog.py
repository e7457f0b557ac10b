"""The task catalog: the shipped ``envs/`` files, a user's ``$UT3_GYM_ENVS`` folders and
tasks added at run time, by name (:func:`tasks`, :func:`get_task`)."""

from __future__ import annotations

import os
import warnings
from functools import cache
from pathlib import Path

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.paths import data_dir
from ut3_gym.tasks.files import (
    parse_task,
)
from ut3_gym.tasks.spec import (
    TaskSpec,
)

ENVS_DIR = data_dir("envs")
"""The shipped task files."""
POLICIES_DIR = data_dir("policies")
"""The shipped leaderboard entries."""

MAX_TASK_FILE = 1 << 20
"""[bytes] The largest task file a ``$UT3_GYM_ENVS`` folder may hold."""


@cache
def _load_tasks(directory: str, lenient: bool = False) -> dict[str, TaskSpec]:
    tasks: dict[str, TaskSpec] = {}
    for path in sorted(Path(directory).glob("*.toml")):
        try:
            # Only regular files of a task file's size: a FIFO would block the import, a link
            # to /dev/zero fill memory.
            if lenient and not (path.is_file() and path.resolve().is_file()):
                raise ValueError("not a regular file")
            if lenient and path.stat().st_size > MAX_TASK_FILE:
                raise ValueError(f"larger than {MAX_TASK_FILE} bytes")
            spec = parse_task(path)
        except Exception as err:
            # A user's folder task whose data is unreachable (an unmounted drive, say) must not
            # break `import ut3_gym`: it is left out, with a warning naming the file. Every
            # error is one (a link loop is a RuntimeError before Python 3.13).
            if not lenient:
                raise
            _warn_once(f"task file {path} skipped: {err}")
            continue
        if spec.name in tasks:
            if not lenient:
                raise ValueError(f"task {spec.name!r} is defined twice (second: {path})")
            _warn_once(
                f"task file {path} skipped: task {spec.name!r} is defined by an earlier file"
            )
            continue
        tasks[spec.name] = spec
    return tasks


_WARNED: set[str] = set()


def _warn_once(message: str) -> None:
    """A ``UserWarning`` the first time ``message`` comes up in this process (task discovery
    runs on every lookup)."""
    if message not in _WARNED:
        _WARNED.add(message)
        warnings.warn(message, stacklevel=3)


_USER_TASKS: dict[str, TaskSpec] = {}
"""Tasks added in this process by :func:`add_task`."""


def _extra_dirs() -> list[str]:
    """Folders named by ``$UT3_GYM_ENVS`` (``os.pathsep``-separated, ``~`` expanded; a ``~user``
    naming no user stays as written and warns as a missing folder): more task TOML files."""
    value = os.environ.get("UT3_GYM_ENVS", "")
    return [os.path.expanduser(d) for d in value.split(os.pathsep) if d]


@checked
def is_shipped(spec: TaskSpec) -> bool:
    """Whether ``spec`` is a task of the shipped ``envs/`` folder (its train tables ship)."""
    return _load_tasks(str(ENVS_DIR)).get(spec.name) == spec


@checked
def tasks(held_out: bool | None = None) -> dict[str, TaskSpec]:
    """Task specs by name: shipped, from ``$UT3_GYM_ENVS`` folders, and added in-process.

    Args:
        held_out: ``None``: every task; ``False``: the seen tasks only (what schedulers train
            on and the board's main sections rank); ``True``: the held-out ones only
            (:attr:`TaskSpec.held_out`, test-only).
    """
    every = _all_tasks()
    if held_out is None:
        return every
    return {n: s for n, s in every.items() if (s.held_out is not None) == held_out}


def _all_tasks() -> dict[str, TaskSpec]:
    out = dict(_load_tasks(str(ENVS_DIR)))
    # A user's folder never breaks `import ut3_gym` or `ut3-gym --help`: what cannot be used is
    # skipped with one warning naming the folder or file and the reason.
    for d in _extra_dirs():
        if d.startswith("~"):  # expanduser leaves a `~user` naming no user as written
            user = d.split("/", 1)[0]
            _warn_once(f"UT3_GYM_ENVS names {d}: {user} names no user's home folder here; skipped")
            continue
        if not Path(d).is_dir():
            _warn_once(f"UT3_GYM_ENVS names {d}, which is not a folder; skipped")
            continue
        for name, spec in _load_tasks(str(Path(d).resolve()), lenient=True).items():
            if name in out and out[name] != spec:
                _warn_once(
                    f"task {name!r} in {d} skipped: it redefines a task of that name (rename it)"
                )
                continue
            twin = _case_twin(name, out)
            if twin:
                _warn_once(f"task {name!r} in {d} skipped: {twin}")
                continue
            out[name] = spec
    for name, spec in _USER_TASKS.items():
        if name in out and out[name] != spec:
            raise ValueError(f"task {name!r} is already defined differently")
        out[name] = spec
    return out


def _case_twin(name: str, known: dict[str, TaskSpec]) -> str:
    """Why ``name`` may not join ``known``: a known task's name that differs only in case
    (their tables and traces would share file names on a case-insensitive disk); else ``""``."""
    twin = next((n for n in known if n != name and n.lower() == name.lower()), None)
    return f"it differs only in case from the task {twin!r} (rename it)" if twin else ""


@checked
def add_task(spec: TaskSpec) -> TaskSpec:
    """Make ``spec`` known to :func:`get_task` in this process (worker processes: put its
    TOML file in a ``$UT3_GYM_ENVS`` folder instead)."""
    known = tasks()
    if spec.name in known and known[spec.name] != spec:
        raise ValueError(f"task {spec.name!r} is already defined differently")
    twin = _case_twin(spec.name, known)
    if twin:
        raise ValueError(f"task {spec.name!r}: {twin}")
    _USER_TASKS[spec.name] = spec
    return spec


@checked
def get_task(task: str | TaskSpec) -> TaskSpec:
    """The spec of ``task`` (a name or a spec).

    Raises:
        ValueError: on an unknown name; the message lists the valid ones.
    """
    if isinstance(task, TaskSpec):
        return task
    known = _load_tasks(str(ENVS_DIR))
    if task not in known:
        known = tasks()
    if task not in known:
        raise ValueError(f"unknown task {task!r}; valid: {sorted(known)}")
    return known[task]
