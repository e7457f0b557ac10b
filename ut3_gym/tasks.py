"""Task specs: one TOML file per task in ``envs/``, parsed into a typed, frozen :class:`TaskSpec`.

Adding a task is adding a file. The files are the single source of truth for what
:func:`ut3_gym.make_stream` and ``gym.make`` offer. In a source checkout they are read from the
repository's ``envs/`` folder; in an installed wheel from ``ut3_gym/_data/envs``.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import warnings
from dataclasses import asdict, dataclass, field
from functools import cache
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field

from ut3_gym._internal.schema import BOUNDS, STRICT, SchemaError, check_call, validate
from ut3_gym.io import REPOSITORY, read_toml
from ut3_gym.objectives import OBJECTIVES

SHIFT_KINDS = ("none", "mixed")
"""Shifts a synthetic task can declare besides a registered one (``ut3_gym.world.shifts.SHIFTS``):
``none`` renders clear streams, ``mixed`` visits several registered shifts (``mixed_kinds``)."""

TASK_KINDS = ("synthetic", "folder")
"""``synthetic``: streams rendered by :mod:`ut3_gym.world`; ``folder``: recorded streams read
from disk (:mod:`ut3_gym.world.recorded`). A folder task's ``shift`` is ``recorded``."""

SCHEDULE_FAMILIES = ("ramp", "plateau", "fluctuate", "onset")
"""Intensity-curve families a stream can draw from (see :mod:`ut3_gym.world.schedules`)."""

INITS = ("scratch", "warm")
"""TTT init modes: ``scratch`` starts every TTT from the source weights, ``warm`` continues."""


def _data_dir(name: str) -> Path:
    """The folder holding the shipped ``name`` files (``envs`` or ``policies``)."""
    packaged = Path(__file__).resolve().parent / "_data" / name
    if packaged.is_dir():
        return packaged
    return REPOSITORY / name


ENVS_DIR = _data_dir("envs")
POLICIES_DIR = _data_dir("policies")


@dataclass(frozen=True)
class ScheduleSpec:
    """How a stream's intensity curve s(t) is drawn from its seed."""

    families: tuple[str, ...] = ("ramp", "plateau", "fluctuate", "onset")
    """Families a stream picks from, uniformly, by its seed."""
    level: tuple[float, float] = (0.6, 1.0)
    """[-] Range of the peak intensity s ∈ [0, 1]."""


@dataclass(frozen=True)
class SeedSplits:
    """Disjoint stream seeds per split. Any non-negative seed is a valid stream, listed or not."""

    train: tuple[int, ...]
    val: tuple[int, ...]
    test: tuple[int, ...]

    def get(self, split: str) -> tuple[int, ...]:
        """Seeds of ``split`` (``train``, ``val`` or ``test``)."""
        if split not in ("train", "val", "test"):
            raise ValueError(f"unknown split {split!r}; valid: 'train', 'val', 'test'")
        return getattr(self, split)


@dataclass(frozen=True)
class EnvSpec:
    """Environment settings of a task (reward weight, action set, TTT configuration)."""

    lam: float = 1e-3
    """[1/ms] Reward weight λ: reward = −abs_rel − λ·cost_ms."""
    ks: tuple[int, ...] = (1, 2, 4, 8, 16)
    """TTT step counts of actions 1..len(ks)."""
    objective: str = "photo+mae"
    """TTT objective, a registered one (:data:`ut3_gym.objectives.OBJECTIVES`)."""
    init: str = "scratch"
    """TTT init mode, one of :data:`INITS`."""
    profile: str = "reference-cpu2"
    """Device profile of the cost model (a shipped name or a path to a JSON file)."""


@dataclass(frozen=True)
class RecordedSpec:
    """Where a ``folder`` task's recorded data lives and how to read it (TOML ``[folder]``)."""

    path: str
    """Root folder of the data (absolute; a TOML file's relative path is resolved against the
    file's folder)."""
    format: str
    """A registered layout, one of :data:`ut3_gym.world.recorded.FORMATS`."""
    depth_scale: float = 1.0 / 256.0
    """[m per unit] of 16-bit depth PNGs in the ``folder`` layout."""

    def __post_init__(self) -> None:
        from ut3_gym.world.recorded import get_format

        get_format(self.format)  # an unknown format names the registered ones
        if not self.depth_scale > 0:
            raise ValueError(f"depth_scale must be positive, got {self.depth_scale!r}")


TASK_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}")
"""What a task name may be (a Gymnasium id part and a file name)."""


def check_task_name(name: Any, where: str = "") -> str:
    """``name`` when it is a valid task name (:data:`TASK_NAME`); else ``ValueError``."""
    if not isinstance(name, str) or not TASK_NAME.fullmatch(name):
        prefix = f"{where}: " if where else ""
        raise ValueError(
            f"{prefix}task name {name!r} is not an identifier: use letters, digits and _, "
            f"starting with a letter (pattern {TASK_NAME.pattern})"
        )
    return name


@dataclass(frozen=True)
class TaskSpec:
    """A task: which shift, how its intensity evolves, how long streams are, which seeds."""

    name: str
    """Task name, e.g. ``Night``; the env id is ``UT3Stream-<name>-v0``."""
    shift: str
    """A registered shift's name (``ut3_gym.world.shifts.SHIFTS``) or one of :data:`SHIFT_KINDS`."""
    seeds: SeedSplits
    schedule: ScheduleSpec = field(default_factory=ScheduleSpec)
    mixed_kinds: tuple[str, ...] = ("fog", "night", "rain")
    """Kinds a ``mixed`` task visits, in an order drawn per stream."""
    length: int = 100
    """[frames] Default stream length (10 fps)."""
    height: int = 64
    """[px] Frame height."""
    width: int = 224
    """[px] Frame width."""
    env: EnvSpec = field(default_factory=EnvSpec)
    description: str = ""
    kind: str = "synthetic"
    """One of :data:`TASK_KINDS`."""
    folder: RecordedSpec | None = None
    """The recorded data of a ``folder`` task."""
    train_streams: int | None = None
    """The env's train split: the first ``train_streams`` train seeds (TOML ``[train]
    streams``; None: all of them). ``ut3-gym tabulate --split train`` tabulates exactly these,
    so the default env steps on tables; pretraining draws on the whole train range."""
    train_length: int | None = None
    """[frames] Episode length of the train split (TOML ``[train] length``; None: ``length``)."""

    def split_seeds(self, split: str) -> tuple[int, ...]:
        """The seeds an env of ``split`` draws from (the train split's tabulated subset)."""
        seeds = self.seeds.get(split)
        if split == "train" and self.train_streams is not None:
            seeds = seeds[: self.train_streams]
        return seeds

    def split_length(self, split: str) -> int:
        """[frames] The default episode length of ``split``."""
        self.seeds.get(split)  # an unknown split names the valid ones
        if split == "train" and self.train_length is not None:
            return self.train_length
        return self.length

    def __post_init__(self) -> None:
        # The name becomes a Gymnasium id part and a file-name part (tables, caches): one
        # identifier, so it can neither leave the cache folder nor make a subfolder.
        check_task_name(self.name)

    def digest(self) -> str:
        """A stable hash of the whole spec."""
        blob = json.dumps(asdict(self), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def stream_digest(self) -> str:
        """A hash of what a stream's frames depend on (shift, schedule, resolution), so that
        editing λ, seeds or the default length keeps cached streams and tables valid."""
        return _stream_digest(self)


@cache
def _stream_digest(spec: TaskSpec) -> str:
    d: dict[str, Any] = {
        "name": spec.name,
        "shift": spec.shift,
        "schedule": asdict(spec.schedule),
        "mixed_kinds": list(spec.mixed_kinds),
        "height": spec.height,
        "width": spec.width,
    }
    from ut3_gym.world.shifts import shift_fingerprint

    # A user-registered shift's code (absent for the package's shifts: shipped keys unchanged).
    code = {k: f for k in (spec.shift, *spec.mixed_kinds) if (f := shift_fingerprint(k))}
    if code:
        d["shift_code"] = code
    if spec.folder is not None:
        # Recorded data: the reader's settings and a fingerprint of the root's entries (name,
        # size, modification time), so that tables of changed data are refused.
        root = Path(spec.folder.path)
        entries = []
        if root.is_dir():
            for e in sorted(root.iterdir()):
                st = e.stat()
                entries.append([e.name, st.st_size if e.is_file() else -1, st.st_mtime_ns])
        d.update(kind=spec.kind, folder=asdict(spec.folder), entries=entries)
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _parse_seeds(value: Any, where: str) -> tuple[int, ...]:
    """A seed list from a TOML value: a list of ints or a ``"start:stop"`` range string, each
    seed and the count within :data:`~ut3_gym._internal.schema.BOUNDS` (``seed``,
    ``seed_range``: a range of millions of seeds would cost every ``import ut3_gym`` seconds)."""
    top, most = int(BOUNDS["seed"].hi), int(BOUNDS["seed_range"].hi)
    if isinstance(value, str):
        match = re.fullmatch(r"\s*(\d+)\s*:\s*(\d+)\s*", value)
        if match is None:
            raise SchemaError(f"{where}: seed range must look like '1000:1400', got {value!r}")
        start, stop = int(match.group(1)), int(match.group(2))
        if not 0 <= stop - start <= most or stop > top + 1:
            raise SchemaError(
                f"{where}: seed range {value!r} holds {stop - start} seeds; valid: at most "
                f"{most} seeds in 0 … {top}"
            )
        return tuple(range(start, stop))
    if not (isinstance(value, list) and all(type(s) is int for s in value)):
        raise SchemaError(
            f"{where}: seeds must be a list of integers or 'start:stop', got {value!r}"[:300]
        )
    if len(value) > most or any(not 0 <= s <= top for s in value):
        raise SchemaError(f"{where}: seeds must be at most {most} integers in 0 … {top}")
    return tuple(value)


def _reject_unknown(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = set(table) - allowed
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)}; valid: {sorted(allowed)}")


class _EnvFile(BaseModel):
    """The schema of a task file's ``[env]`` table."""

    model_config = STRICT

    lam: Annotated[float, Field(ge=0.0, le=BOUNDS["lam"].hi, allow_inf_nan=False)] = 1e-3
    ks: Annotated[
        list[Annotated[int, Field(ge=1, le=int(BOUNDS["k"].hi))]],
        Field(min_length=1, max_length=int(BOUNDS["n_ks"].hi)),
    ] = [1, 2, 4, 8, 16]
    objective: str = "photo+mae"
    init: Literal["scratch", "warm"] = "scratch"
    profile: Annotated[str, Field(min_length=1, max_length=500)] = "reference-cpu2"


def _parse_env(env_raw: Any, where: str) -> EnvSpec:
    raw = validate(_EnvFile, env_raw, f"{where} [env]")
    if raw.objective not in OBJECTIVES:
        raise SchemaError(f"{where} [env]: objective {raw.objective!r}; valid: {tuple(OBJECTIVES)}")
    if len(set(raw.ks)) != len(raw.ks):
        raise SchemaError(f"{where} [env]: ks {raw.ks} repeats a step count")
    return EnvSpec(
        lam=float(raw.lam), ks=tuple(raw.ks), objective=raw.objective, init=raw.init,
        profile=raw.profile,
    )  # fmt: skip


def _parse_splits(seeds_raw: dict[str, Any], where: str, required: bool) -> SeedSplits:
    _reject_unknown(seeds_raw, {"train", "val", "test"}, f"{where} [seeds]")
    splits = {k: _parse_seeds(seeds_raw.get(k, []), f"{where} seeds.{k}") for k in seeds_raw}
    for k in ("train", "val", "test"):
        if required and not splits.get(k):
            raise ValueError(f"{where}: seeds.{k} is missing or empty")
        splits.setdefault(k, ())
    sets = {k: set(v) for k, v in splits.items()}
    if sets["train"] & sets["val"] or sets["train"] & sets["test"] or sets["val"] & sets["test"]:
        raise ValueError(f"{where}: train, val and test seeds must be disjoint")
    return SeedSplits(**splits)


def folder_task(
    path: str | Path,
    format: str,
    name: str = "Folder",
    depth_scale: Annotated[float, Field(gt=0.0, le=1e3, allow_inf_nan=False)] = 1.0 / 256.0,
    length: Annotated[int, Field(ge=2, le=int(BOUNDS["length"].hi))] | None = None,
    height: Annotated[int, Field(ge=16, le=1024)] = 64,
    width: Annotated[int, Field(ge=16, le=1024)] = 224,
    seeds: SeedSplits | None = None,
    env: EnvSpec | None = None,
    description: str = "",
) -> TaskSpec:
    """A ``folder`` task over recorded data at ``path`` (see :mod:`ut3_gym.world.recorded`).

    Stream seed i plays the i-th sequence in sorted order; by default every sequence is in the
    test split. ``length`` [frames] is the episode length, by default the shortest sequence's;
    a sequence shorter than it is an error here, naming the sequence.
    """
    from ut3_gym.world.recorded import RecordedDataError, frame_counts

    given = {k: v for k, v in locals().items() if k not in ("RecordedDataError", "frame_counts")}
    check_call(folder_task, given, f"folder task {name!r}")  # strict types and bounds
    folder = RecordedSpec(str(Path(path).expanduser().resolve()), format, float(depth_scale))
    counts = list(frame_counts(folder).items())
    if seeds is None:
        seeds = SeedSplits(train=(), val=(), test=tuple(range(len(counts))))
    used = sorted({s for split in (seeds.train, seeds.val, seeds.test) for s in split})
    if used and used[-1] >= len(counts):
        raise RecordedDataError(
            f"seed {used[-1]} is out of range: {folder.path} holds {len(counts)} sequences"
        )
    name_short, shortest = min((counts[s] for s in used), key=lambda c: c[1])
    if length is None:
        length = shortest
    if shortest < 2:
        raise RecordedDataError(
            f"sequence {name_short} under {folder.path} has {shortest} frame(s); an episode "
            "needs at least 2, so no length helps: add frames to it, or leave its seed out "
            "with a [seeds] table"
        )
    if shortest < length:
        raise RecordedDataError(
            f"sequence {name_short} under {folder.path} has {shortest} frames; episodes need "
            f"{length} (set a shorter length, at least 2, or leave those seeds out)"
        )
    spec = TaskSpec(
        name=name,
        shift="recorded",
        seeds=seeds,
        length=int(length),
        height=int(height),
        width=int(width),
        env=env or EnvSpec(),
        description=description or f"{format} recordings under {folder.path}",
        kind="folder",
        folder=folder,
    )
    if spec.length < 2 or spec.height < 16 or spec.width < 16:
        raise ValueError("length ≥ 2 and a resolution of at least 16×16 are required")
    return spec


def _parse_folder_task(path: Path, raw: dict[str, Any]) -> TaskSpec:
    where = str(path)
    top = {"name", "kind", "description", "length", "height", "width"}
    _reject_unknown(raw, top | {"folder", "seeds", "env"}, where)
    folder_raw = raw.get("folder")
    if not isinstance(folder_raw, dict) or "path" not in folder_raw or "format" not in folder_raw:
        raise ValueError(f"{where}: a folder task needs a [folder] table with path and format")
    _reject_unknown(folder_raw, {"path", "format", "depth_scale"}, f"{where} [folder]")
    data = Path(str(folder_raw["path"])).expanduser()
    if not data.is_absolute():
        data = path.resolve().parent / data
    seeds = None
    if "seeds" in raw:
        seeds = _parse_splits(raw["seeds"], where, required=False)
        if not seeds.test:
            raise ValueError(f"{where}: seeds.test is missing or empty")
    try:
        return folder_task(
            data,
            folder_raw["format"],
            name=raw.get("name", path.stem),
            depth_scale=folder_raw.get("depth_scale", 1.0 / 256.0),
            length=raw.get("length"),
            height=raw.get("height", 64),
            width=raw.get("width", 224),
            seeds=seeds,
            env=_parse_env(raw.get("env", {}), where),
            description=raw.get("description", ""),
        )
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from err


_Length = Annotated[int, Field(ge=2, le=int(BOUNDS["length"].hi))]
"""[frames] An episode length."""
_Side = Annotated[int, Field(ge=16, le=1024)]
"""[px] A rendered stream's height or width (the ray caster holds a frame's rays in memory)."""


class _ScheduleFile(BaseModel):
    model_config = STRICT

    families: Annotated[list[str], Field(min_length=1, max_length=16)] = list(ScheduleSpec.families)
    level: Annotated[
        list[Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]],
        Field(min_length=2, max_length=2),
    ] = list(ScheduleSpec.level)


class _TrainFile(BaseModel):
    model_config = STRICT

    streams: Annotated[int, Field(ge=1, le=int(BOUNDS["train_streams"].hi))] | None = None
    length: _Length | None = None


class _SyntheticTaskFile(BaseModel):
    """The schema of a synthetic task file (``envs/*.toml``); seeds and ``[env]`` are parsed by
    :func:`_parse_splits` and :func:`_parse_env`."""

    model_config = STRICT

    name: str | None = None
    """Default: the file's stem."""
    kind: Literal["synthetic"] = "synthetic"
    shift: str
    description: Annotated[str, Field(max_length=2000)] = ""
    length: _Length = 100
    height: _Side = 64
    width: _Side = 224
    mixed_kinds: Annotated[list[str], Field(min_length=1, max_length=16)] = ["fog", "night", "rain"]
    schedule: _ScheduleFile = _ScheduleFile()
    seeds: dict[str, Any]
    env: dict[str, Any] = {}
    train: _TrainFile = _TrainFile()


def parse_task(path: Path) -> TaskSpec:
    """Parse one task TOML file into a :class:`TaskSpec`, validating every field."""
    where = str(path)
    raw = read_toml(path)
    check_task_name(raw.get("name", path.stem), where)
    if raw.get("kind", "synthetic") == "folder":
        return _parse_folder_task(path, raw)
    if raw.get("kind", "synthetic") not in TASK_KINDS:
        raise ValueError(f"{where}: kind must be one of {TASK_KINDS}, got {raw.get('kind')!r}")
    file = validate(_SyntheticTaskFile, raw, where)
    shift = file.shift
    from ut3_gym.world.shifts import SHIFTS  # the registry; imported when a file is parsed

    valid = (*SHIFT_KINDS, *SHIFTS)
    if shift not in valid:
        raise SchemaError(f"{where}: shift must be one of {valid}, got {shift!r}")
    families = tuple(file.schedule.families)
    bad = [f for f in families if f not in SCHEDULE_FAMILIES]
    if bad:
        raise SchemaError(f"{where}: schedule families {bad} invalid; valid: {SCHEDULE_FAMILIES}")
    level = tuple(float(x) for x in file.schedule.level)
    if not level[0] <= level[1]:
        raise SchemaError(f"{where}: schedule level must be [lo, hi] with 0 ≤ lo ≤ hi ≤ 1")
    seeds = _parse_splits(raw["seeds"], where, required=True)
    env = _parse_env(raw.get("env", {}), where)
    if file.train.streams is not None and file.train.streams > len(seeds.train):
        raise SchemaError(
            f"{where}: train.streams = {file.train.streams} but the train split has "
            f"{len(seeds.train)} seeds"
        )
    mixed = tuple(file.mixed_kinds)
    if any(k not in SHIFTS for k in mixed):
        raise SchemaError(f"{where}: mixed_kinds must be among {tuple(SHIFTS)}, got {mixed}")
    return TaskSpec(
        name=file.name or path.stem,
        shift=shift,
        seeds=seeds,
        schedule=ScheduleSpec(families=families, level=(level[0], level[1])),
        mixed_kinds=mixed,
        length=file.length,
        height=file.height,
        width=file.width,
        env=env,
        description=file.description,
        train_streams=file.train.streams,
        train_length=file.train.length,
    )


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
        except (ValueError, TypeError, OSError, RecursionError) as err:
            # A user's folder task whose data is unreachable (an unmounted drive, say) must not
            # break `import ut3_gym`: it is left out, with a warning naming the file.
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
    """Folders named by ``$UT3_GYM_ENVS`` (``os.pathsep``-separated): more task TOML files."""
    value = os.environ.get("UT3_GYM_ENVS", "")
    return [d for d in value.split(os.pathsep) if d]


def tasks() -> dict[str, TaskSpec]:
    """All task specs by name: shipped, from ``$UT3_GYM_ENVS`` folders, and added in-process."""
    out = dict(_load_tasks(str(ENVS_DIR)))
    # A user's folder never breaks `import ut3_gym` or `ut3-gym --help`: what cannot be used is
    # skipped with one warning naming the folder or file and the reason.
    for d in _extra_dirs():
        if not Path(d).is_dir():
            _warn_once(f"UT3_GYM_ENVS names {d}, which is not a folder; skipped")
            continue
        for name, spec in _load_tasks(str(Path(d).resolve()), lenient=True).items():
            if name in out and out[name] != spec:
                _warn_once(
                    f"task {name!r} in {d} skipped: it redefines a task of that name (rename it)"
                )
                continue
            out[name] = spec
    for name, spec in _USER_TASKS.items():
        if name in out and out[name] != spec:
            raise ValueError(f"task {name!r} is already defined differently")
        out[name] = spec
    return out


def add_task(spec: TaskSpec) -> TaskSpec:
    """Make ``spec`` known to :func:`get_task` in this process (worker processes: put its
    TOML file in a ``$UT3_GYM_ENVS`` folder instead)."""
    known = tasks()
    if spec.name in known and known[spec.name] != spec:
        raise ValueError(f"task {spec.name!r} is already defined differently")
    _USER_TASKS[spec.name] = spec
    return spec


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
