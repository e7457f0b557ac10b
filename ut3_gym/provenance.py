"""Provenance: which version, commit, checkpoint, profile, tasks and tables produced a result.

A board writes its stamp beside its CSVs (``provenance.json``) and a short header into
``LEADERBOARD.md``; ``ut3-gym info`` prints the stamp of the current install. Two boards
compare safely when their stamps agree on everything but the commit.

"Shipped" means what the package holds as committed: in a git checkout, the files of ``HEAD``
(a table or checkpoint rebuilt in place and not committed is not the shipped one), elsewhere
(an installed wheel) the package's own files.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ut3_gym._internal.files import read_json
from ut3_gym._internal.paths import REPOSITORY, SHIPPED_TABLES, cache_dir
from ut3_gym._version import __version__
from ut3_gym.model.checkpoint import SOURCE_CHECKPOINT, SourceModel, source_model
from ut3_gym.replay.tables import TableKey, search_dirs
from ut3_gym.tasks import get_task, tasks
from ut3_gym.ttt.cost import load_profile

STAMP_FORMAT = 1
"""Version of the stamp's layout (bumped when a field changes meaning or goes)."""
STAMP_FILE = "provenance.json"
"""The stamp's file name beside a board's ``results.csv``."""
GIT_TIMEOUT_S = 5.0
"""[s] Longest wait for one ``git`` call; a slower or failing git reads as no checkout."""
DIGEST_CHARS = 12
"""Hex digits of a digest shown to a reader (files hold the full digest)."""


@dataclass(frozen=True)
class PlayedTable:
    """One table a result was computed from: its key and its cells' sha256 (manifest)."""

    key: TableKey
    sha256: str
    """sha256 of the ``.npy`` file, as its manifest records it (checked when it is loaded)."""
    folder: str
    """Where it was found: ``shipped``, ``cache`` or ``UT3_GYM_TABLES`` (:func:`table_folders`)."""


# -- git --------------------------------------------------------------------------------------


def _git(args: list[str], stdin: bytes | None = None) -> bytes | None:
    """Output of ``git -C REPOSITORY <args>``, or ``None`` when the package does not run from
    a git checkout or git fails or takes longer than :data:`GIT_TIMEOUT_S`."""
    if not (REPOSITORY / ".git").exists():  # a wheel: no checkout, whatever encloses it
        return None
    try:
        done = subprocess.run(
            # No optional locks: a status that refreshes the index would take index.lock
            # and could fail a commit running beside the board.
            ["git", "--no-optional-locks", "-C", str(REPOSITORY), *args],
            input=stdin,
            capture_output=True,
            timeout=GIT_TIMEOUT_S,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout


def git_state() -> tuple[str | None, bool | None]:
    """(commit, dirty) of the checkout the package runs from: ``HEAD``'s full hash and whether
    ``git status --porcelain`` lists anything (untracked files too); (None, None) outside git."""
    head = _git(["rev-parse", "HEAD"])
    if head is None:
        return None, None
    status = _git(["status", "--porcelain"])
    return head.decode().strip(), None if status is None else bool(status.strip())


def committed_files(paths: Iterable[str]) -> dict[str, bytes | None] | None:
    """The ``HEAD`` contents of ``paths`` (relative to the repository, POSIX separators; a
    path not in ``HEAD`` maps to None), read by one ``git cat-file --batch``; None outside git."""
    wanted = list(dict.fromkeys(paths))
    if bad := [p for p in wanted if not isinstance(p, str) or not p or set(p) & {"\n", "\r", "\0"}]:
        raise ValueError(
            f"committed_files: path {bad[0]!r:.80}; valid: repository paths, one line each"
        )  # a newline had put a second query to git cat-file
    if not wanted:
        return {}
    out = _git(["cat-file", "--batch"], "".join(f"HEAD:{p}\n" for p in wanted).encode())
    if out is None:
        return None
    found: dict[str, bytes | None] = dict.fromkeys(wanted)
    at = 0
    for path in wanted:  # each answer: "<oid> <type> <size>\n<bytes>\n" or "<name> missing\n"
        end = out.find(b"\n", at)
        if end < 0:  # a short answer: the rest reads as absent
            break
        header = out[at:end].split()
        at = end + 1
        if len(header) == 3 and header[2].isdigit():
            size = int(header[2])
            if header[1] == b"blob":
                found[path] = out[at : at + size]
            at += size + 1
    return found


def _relative(path: Path) -> str | None:
    """``path`` relative to the repository (POSIX), or None when outside it."""
    try:
        return path.resolve().relative_to(REPOSITORY).as_posix()
    except ValueError:
        return None


def _shipped_json(paths: list[Path]) -> list[dict[str, Any] | None]:
    """The shipped version of each JSON file (``HEAD``'s in a git checkout, else the file on
    disk) parsed; None where it is absent or not JSON."""
    rel = [_relative(p) for p in paths]
    committed = committed_files(r for r in rel if r is not None)
    out: list[dict[str, Any] | None] = []
    for path, r in zip(paths, rel, strict=True):
        try:
            if committed is not None and r is not None:
                blob = committed.get(r)
                data = json.loads(blob) if blob is not None else None
            else:
                data = read_json(path) if path.is_file() else None
        except (OSError, ValueError, RecursionError):
            data = None
        out.append(data if isinstance(data, dict) else None)
    return out


# -- tables -----------------------------------------------------------------------------------


def tables_digest(played: Iterable[PlayedTable | tuple[TableKey, str]]) -> str:
    """sha256 over a set of tables: each table's key and cells' sha256, in sorted order (the
    order tables were played in, and the folder they came from, do not count)."""
    lines = sorted(
        json.dumps({"key": key.to_dict(), "sha256": sha}, sort_keys=True)
        for key, sha in ((p.key, p.sha256) if isinstance(p, PlayedTable) else p for p in played)
    )
    return hashlib.sha256("\n".join(lines).encode()).hexdigest()


def table_folders() -> list[tuple[str, Path]]:
    """The table folders in search order (:func:`~ut3_gym.replay.tables.search_dirs`), each named:
    ``shipped``, ``cache`` or ``UT3_GYM_TABLES``."""
    names = {SHIPPED_TABLES: "shipped", cache_dir(check=False) / "tables": "cache"}
    return [(names.get(d, "UT3_GYM_TABLES"), d) for d in search_dirs()]


def _key_sha(manifest: Any) -> tuple[TableKey, str] | None:
    """(key, cells' sha256) of a parsed table manifest, or None when it holds neither."""
    try:
        key = manifest["key"]
        return TableKey(**{**key, "ks": tuple(key["ks"])}), str(manifest["sha256"])
    except (KeyError, TypeError):
        return None


def read_manifest(path: Path) -> tuple[TableKey, str] | None:
    """(key, cells' sha256) of a table manifest file, or None when it cannot be read."""
    try:
        return _key_sha(read_json(path))
    except (OSError, ValueError):
        return None


def locate_table(key: TableKey, problems: list[str] | None = None) -> PlayedTable | None:
    """The table an env would replay for ``key``, searched as
    :func:`~ut3_gym.replay.tables.find_table` does: another configuration's table is passed
    over, and the first other manifest decides: it
    counts only when it holds ``key`` (else the env refuses the stream, which ``problems``
    records). Reads manifests only; the cells' checksum is checked when a table is loaded."""
    for name, folder in table_folders():
        path = (folder / key.filename()).with_suffix(".json")
        if not os.path.lexists(path):
            continue
        read = read_manifest(path) if path.is_file() else None
        if read is not None and read[0] == key:
            return PlayedTable(key=key, sha256=read[1], folder=name)
        differ = {
            f for f in key.__dict__ if read is not None and getattr(read[0], f) != getattr(key, f)
        }
        if read is not None and differ <= {"weights_sha256", "ttt_digest"}:
            continue  # another network's or TTT settings' table: the search goes on
        if problems is not None:
            problems.append(
                f"table {path} is unreadable or not its stream's ({name} folder): an env "
                "refuses that stream; rebuild or remove it"
            )
        return None
    return None


def played_tables(
    streams: Mapping[str, Iterable[int]],
    length: int | None = None,
    source: SourceModel | None = None,
    problems: list[str] | None = None,
) -> list[PlayedTable]:
    """The tables an env of the test split (``length`` [frames]; None: each task's) replays on
    ``streams`` (stream seeds per task): scratch-init tasks only, streams without a table left
    out (they ran live); ``problems`` collects the manifests an env would refuse."""
    from ut3_gym._internal.schema import whole
    from ut3_gym.envs.lam import UT3StreamEnv

    if not isinstance(streams, Mapping):
        raise ValueError(f"played_tables: streams = {streams!r:.80}; valid: task → stream seeds")
    streams = {task: list(seeds) for task, seeds in streams.items()}  # "1", 1.9: no seed 1
    for task, seeds in streams.items():
        if not all(whole(s) for s in seeds):
            raise ValueError(
                f"played_tables: the seeds of task {task!r:.40} are {seeds!r:.80}; valid: "
                "whole numbers"
            )
    found = []
    for task, seeds in streams.items():
        env = UT3StreamEnv(task=task, split="test", length=length, source=source)
        if env.init == "scratch":
            for seed in seeds:
                table = locate_table(env.table_key(int(seed)), problems)
                if table is not None:
                    found.append(table)
        env.close()
    return sorted(found, key=lambda p: p.key.filename())


def tables_section(played: list[PlayedTable]) -> dict[str, Any]:
    """The stamp's ``tables``: how many, their digest, where they came from, and whether they
    are the shipped ones (the digest of the shipped tables of the same streams equals theirs;
    ``not_shipped`` names the tables that are not)."""
    manifests = [(SHIPPED_TABLES / p.key.filename()).with_suffix(".json") for p in played]
    shipped = [_key_sha(m) for m in _shipped_json(manifests)]
    differ = [
        p.key.filename()
        for p, s in zip(played, shipped, strict=True)
        if s is None or s != (p.key, p.sha256)
    ]
    whole = all(s is not None for s in shipped)
    folders = sorted({p.folder for p in played})
    return {
        "count": len(played),
        "sha256": tables_digest(played),
        "shipped_sha256": tables_digest(s for s in shipped if s is not None) if whole else None,
        "shipped": not differ,
        "not_shipped": differ,
        "folders": {f: sum(p.folder == f for p in played) for f in folders},
    }


# -- the stamp --------------------------------------------------------------------------------


def shipped_checkpoint_sha256() -> str | None:
    """The sha256 of the shipped checkpoint file, as its shipped manifest records it."""
    (manifest,) = _shipped_json([SOURCE_CHECKPOINT.with_suffix(".json")])
    sha = (manifest or {}).get("sha256")
    return sha if isinstance(sha, str) else None


def checkpoint_section(source: SourceModel) -> dict[str, Any]:
    """The stamp's ``checkpoint``: the file's and the weights' sha256, its name (relative to
    the repository when inside it: no machine's path) and whether it is the shipped one."""
    shipped = shipped_checkpoint_sha256()
    name = None
    if source.path is not None:
        name = _relative(Path(source.path)) or Path(source.path).name
    return {
        "file": name,
        "sha256": source.sha256,
        "weights_sha256": source.weights_sha256,
        "shipped_sha256": shipped,
        "shipped": source.sha256 == shipped,
    }


def versions() -> dict[str, str]:
    """Versions of the package and of what its results depend on."""
    import gymnasium
    import numpy
    import torch

    return {
        "ut3_gym": __version__,
        "python": platform.python_version(),
        "torch": str(torch.__version__),
        "numpy": numpy.__version__,
        "gymnasium": gymnasium.__version__,
    }


def stamp(
    task_names: Iterable[str] | None = None,
    played: list[PlayedTable] | None = None,
    source: SourceModel | None = None,
) -> dict[str, Any]:
    """The provenance of a result, a JSON-serialisable dict in a fixed key order.

    Args:
        task_names: the tasks the result covers (None: every known task).
        played: the tables it was computed from (None: those a default board would play, the
            test split of ``task_names``, :func:`played_tables`).
        source: the source model (None: the shipped checkpoint, what a board uses).

    Returns:
        ``format``, ``version``, ``commit`` and ``dirty`` (None outside a git checkout),
        ``checkpoint`` (:func:`checkpoint_section`), ``profiles`` (name → sha256 of each
        profile the tasks charge), ``tasks`` (name → spec digest, stream digest, profile name),
        ``tables`` (:func:`tables_section`) and ``versions`` (:func:`versions`).
    """
    if isinstance(task_names, str) or not all(isinstance(t, str) for t in task_names or ()):
        raise ValueError(  # "Night" had been the tasks N, i, g, h, t
            f"stamp: task_names = {task_names!r:.80}; valid: task names, e.g. ['Night']"
        )
    if played is not None and not all(isinstance(p, PlayedTable) for p in played):
        raise ValueError(f"stamp: played = {played!r:.80}; valid: PlayedTable rows (played_tables)")
    if source is not None and not isinstance(source, SourceModel):
        raise ValueError(f"stamp: source = {source!r:.80}; valid: a SourceModel or None")
    names = sorted(task_names) if task_names is not None else sorted(tasks())
    source = source if source is not None else source_model()
    if played is None:
        played = played_tables({t: get_task(t).seeds.test for t in names}, source=source)
    commit, dirty = git_state()
    profiles: dict[str, str] = {}
    task_section: dict[str, dict[str, str]] = {}
    for name in names:
        spec = get_task(name)
        profile = load_profile(spec.env.profile)
        profiles[profile.name] = profile.digest()
        task_section[name] = {
            "digest": spec.digest(),
            "stream_digest": spec.stream_digest(),
            "profile": profile.name,
        }
    return {
        "format": STAMP_FORMAT,
        "version": __version__,
        "commit": commit,
        "dirty": dirty,
        "checkpoint": checkpoint_section(source),
        "profiles": dict(sorted(profiles.items())),
        "tasks": task_section,
        "tables": tables_section(played),
        "versions": versions(),
    }


def short(digest: str | None) -> str:
    """The first :data:`DIGEST_CHARS` hex digits of a digest (``none`` for None)."""
    if digest is not None and not isinstance(digest, str):
        raise ValueError(f"short: digest = {digest!r:.80}; valid: a hex digest or None")
    return digest[:DIGEST_CHARS] if digest else "none"


def differences(stamp: Mapping[str, Any]) -> list[str]:
    """What sets a stamp's result apart from one on the shipped checkpoint and tables, as
    sentences (empty: nothing)."""
    parts = {"checkpoint": "shipped", "tables": "shipped"}
    if not isinstance(stamp, Mapping) or not all(
        isinstance(stamp.get(k), Mapping) and n in stamp[k] for k, n in parts.items()
    ):
        raise ValueError(
            f"differences: {stamp!r:.80} is no stamp; valid: stamp(...)'s, or a board's "
            f"{STAMP_FILE}"
        )
    out = []
    if not stamp["checkpoint"]["shipped"]:
        out.append("the checkpoint differs from the shipped one")
    tables = stamp["tables"]
    if not tables["shipped"]:
        n, k = tables["count"], len(tables["not_shipped"])
        out.append(f"tables differ from the shipped set ({k} of the {n} tables played)")
    return out
