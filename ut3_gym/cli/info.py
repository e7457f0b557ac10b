"""``ut3-gym info``: what this install would stamp on a board, and which tables it holds.

The stamp is :func:`~ut3_gym.provenance.stamp` of every task's test split (the tables a default
board plays); beside it, the tables present per task and split in each table folder, the cache
folder and its size, and torch's thread count.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ut3_gym.provenance import differences, read_manifest, short, stamp, table_folders
from ut3_gym.tasks import get_task, tasks

SPLITS = ("train", "val", "test")
"""The splits of a task's seeds; a seed in none of them counts as ``other`` (fresh seeds)."""
_TABLE_NAME = re.compile(r"(\d+)-(\d+)\.json")


@dataclass
class Count:
    """Tables of one task and split in one folder."""

    present: int = 0
    """Tables whose manifest is there."""
    stale: int = 0
    """Of those, tables keyed to another checkpoint, TTT configuration, task or cell version
    than this install's (an env refuses them)."""


@dataclass
class Info:
    """What ``ut3-gym info`` reports."""

    stamp: dict[str, Any]
    tables: dict[str, dict[str, dict[str, Count]]] = field(default_factory=dict)
    """folder name → task → split → :class:`Count`."""
    folders: dict[str, str] = field(default_factory=dict)
    """folder name → path (this machine's)."""
    cache_dir: str = ""
    cache_mb: float = 0.0
    """[MB] Size of every file under the cache folder (10⁶ bytes)."""
    torch_threads: int = 0
    problems: list[str] = field(default_factory=list)
    """Paths that are set but cannot serve (a cache or table folder that is no folder)."""

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict in a fixed key order."""
        return {
            "stamp": self.stamp,
            "tables": {
                f: {t: {s: c.__dict__.copy() for s, c in by.items()} for t, by in per.items()}
                for f, per in self.tables.items()
            },
            "folders": self.folders,
            "cache_dir": self.cache_dir,
            "cache_mb": self.cache_mb,
            "torch_threads": self.torch_threads,
            "problems": self.problems,
        }


def _split_of(seed: int, seeds: dict[str, set[int]]) -> str:
    return next((s for s in SPLITS if seed in seeds[s]), "other")


def count_tables(folder: Path) -> dict[str, dict[str, Count]]:
    """Tables in ``folder`` per known task and split (every task and split, zeros included;
    ``other``: seeds of no split, only where there are some)."""
    from ut3_gym.envs.lam import UT3StreamEnv

    out: dict[str, dict[str, Count]] = {}
    for name in sorted(tasks()):
        spec = get_task(name)
        seeds = {s: set(spec.seeds.get(s)) for s in SPLITS}
        counts = {s: Count() for s in SPLITS}
        task_dir = folder / name
        manifests = sorted(task_dir.glob("*.json")) if task_dir.is_dir() else []
        template = None
        if manifests and spec.env.init == "scratch":
            env = UT3StreamEnv(task=name, split="test")
            template = env.table_key(0).to_dict()
            env.close()
        for path in manifests:
            m = _TABLE_NAME.fullmatch(path.name)
            if m is None:
                continue
            seed, length = int(m[1]), int(m[2])
            c = counts.setdefault(_split_of(seed, seeds), Count())
            c.present += 1
            read = read_manifest(path)
            expected = {**(template or {}), "seed": seed, "length": length}
            if template is None or read is None or read[0].to_dict() != expected:
                c.stale += 1
        out[name] = counts
    return out


def folder_mb(folder: Path) -> float:
    """[MB] Total size of the files under ``folder`` (0 when it does not exist)."""
    total = 0
    for root, _, files in os.walk(folder):
        for f in files:
            # A file removed while walking (a concurrent writer's temporary file) counts 0.
            with contextlib.suppress(OSError):
                total += (Path(root) / f).stat().st_size
    return round(total / 1e6, 1)


def gather() -> Info:
    """The install's :class:`Info`."""
    import torch

    from ut3_gym._internal.paths import cache_dir

    info = Info(stamp=stamp())
    from ut3_gym.provenance import played_tables
    from ut3_gym.tasks import get_task, tasks

    # A manifest a default board would meet first and refuse (a corrupt cache table).
    played_tables({t: get_task(t).seeds.test for t in tasks()}, problems=info.problems)
    for name, folder in table_folders():
        info.folders[name] = str(folder)
        info.tables[name] = count_tables(folder)
    cache = cache_dir(check=False)  # info reports a bad cache, never fails on it
    try:
        cache_dir()
    except ValueError as err:  # a file, a FIFO, a link loop, a `~user` naming no user
        info.problems.append(f"{err}: nothing is read from it or written to it")
    info.cache_dir = str(cache)
    info.cache_mb = folder_mb(cache)
    info.torch_threads = torch.get_num_threads()
    named = [(f"{n} tables", p) for n, p in table_folders()]
    for what, path in named:
        if os.path.lexists(path) and not Path(path).is_dir():  # a file, FIFO, link loop …
            info.problems.append(f"{what} {path} is no folder: nothing is read from it")
    return info


def info_text(info: Info) -> str:
    """:class:`Info` as the lines ``ut3-gym info`` prints."""
    s = info.stamp
    v = s["versions"]
    lines = [
        f"ut3-gym {s['version']} (Python {v['python']}, torch {v['torch']}, numpy "
        f"{v['numpy']}, gymnasium {v['gymnasium']})",
    ]
    if s["commit"] is None:
        lines.append("commit: none (not run from a git checkout)")
    else:
        dirty = " with uncommitted changes" if s["dirty"] else ""
        lines.append(f"commit: {s['commit']}{dirty}")
    c = s["checkpoint"]
    lines.append(
        f"checkpoint: {c['file']} sha256 {short(c['sha256'])} (weights "
        f"{short(c['weights_sha256'])}), " + ("the shipped one" if c["shipped"] else "not shipped")
    )
    for name, digest in s["profiles"].items():
        users = [t for t, spec in s["tasks"].items() if spec["profile"] == name]
        lines.append(f"device profile: {name} sha256 {short(digest)} ({', '.join(users)})")
    lines.append("tasks (spec digest, stream digest):")
    lines += [f"  {t:<8} {d['digest']}  {d['stream_digest']}" for t, d in s["tasks"].items()]
    t = s["tables"]
    lines.append(
        f"tables a default board plays (every task's test split): {t['count']}, sha256 "
        f"{short(t['sha256'])}, " + ("the shipped set" if t["shipped"] else "not the shipped set")
    )
    lines += [f"  note: {d}" for d in differences(s)]
    folders = list(info.tables)
    lines.append("tables present (stale: keyed to another checkpoint, TTT or task version):")
    header = f"  {'task':<8} {'split':<6}" + "".join(f" {f:>16}" for f in folders)
    lines.append(header)
    for task in sorted(s["tasks"]):
        splits = dict.fromkeys(SPLITS)
        for f in folders:
            splits.update(dict.fromkeys(info.tables[f].get(task, {})))
        for split in splits:
            cells = []
            for f in folders:
                cnt = info.tables[f].get(task, {}).get(split, Count())
                stale = f" ({cnt.stale} stale)" if cnt.stale else ""
                cells.append(f" {str(cnt.present) + stale:>16}")
            lines.append(f"  {task:<8} {split:<6}" + "".join(cells))
    lines += [f"  {f}: {p}" for f, p in info.folders.items()]
    lines.append(f"cache: {info.cache_dir} ({info.cache_mb:.1f} MB)")
    lines.append(f"torch threads: {info.torch_threads}")
    lines += [f"warning: {p}" for p in info.problems]
    return "\n".join(lines) + "\n"


def print_info(as_json: bool = False) -> int:
    """Print the install's provenance stamp and tables (``as_json``: one JSON object);
    returns the exit status (0)."""
    info = gather()
    if as_json:
        print(json.dumps(info.to_dict(), indent=1))
    else:
        print(info_text(info), end="")
    return 0
