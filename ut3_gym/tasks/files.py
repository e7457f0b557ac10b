"""Task files: a TOML file parsed through the schema layer into a :class:`TaskSpec`
(:func:`parse_task`), and folder tasks over recorded data (:func:`folder_task`)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, Field

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.files import read_toml
from ut3_gym._internal.paths import PROFILES_DIR, user_path
from ut3_gym._internal.schema import (
    BOUNDS,
    STRICT,
    FrameSide,
    SchemaError,
    check_call,
    check_ks,
    repeated,
    validate,
)
from ut3_gym.tasks.spec import (
    DEPTH_SCALE_MAX,
    RESERVED_TASK_NAMES,
    SCHEDULE_FAMILIES,
    SHIFT_KINDS,
    TASK_KINDS,
    EnvSpec,
    RecordedSpec,
    ScheduleSpec,
    SeedSplits,
    TaskSpec,
    check_task_name,
)
from ut3_gym.ttt.objectives import OBJECTIVES


def _parse_seeds(value: Any, where: str) -> tuple[int, ...]:
    """A seed list from a TOML value: a list of ints or a ``"start:stop"`` range string, each
    seed and the count within :data:`~ut3_gym._internal.schema.BOUNDS` (``seed``,
    ``seed_range``: a range of millions of seeds would cost every ``import ut3_gym`` seconds)."""
    top, most = int(BOUNDS["seed"].hi), int(BOUNDS["seed_range"].hi)
    if isinstance(value, str):
        match = re.fullmatch(r"([0-9]+):([0-9]+)", value)  # ASCII digits, as the CLI's
        if match is None:
            raise SchemaError(f"{where}: seed range must look like '1000:1400', got {value!r}")
        start, stop = int(match.group(1)), int(match.group(2))
        if stop <= start:
            raise SchemaError(
                f"{where}: seed range {value!r} is empty or reversed; valid: 'start:stop' with "
                "start < stop (stop excluded)"
            )
        if stop - start > most or stop > top + 1:
            raise SchemaError(
                f"{where}: seed range {value!r} holds {stop - start} seeds; valid: at most "
                f"{most} seeds in 0 … {top}"
            )
        return tuple(range(start, stop))
    if not (isinstance(value, list) and all(type(s) is int for s in value)):
        raise SchemaError(
            f"{where}: seeds must be a list of integers or 'start:stop', got {value!r}"[:300]
        )
    if len(value) > most:
        raise SchemaError(f"{where}: {len(value)} seeds; valid: at most {most}")
    if bad := next(((i, s) for i, s in enumerate(value) if not 0 <= s <= top), None):
        raise SchemaError(f"{where}: seed {bad[1]} (item {bad[0]}); valid: seeds in 0 … {top}")
    if again := repeated(value):
        raise SchemaError(f"{where}: seed {again[0]} is given twice; valid: each seed once")
    return tuple(value)


def _reject_unknown(table: Any, allowed: set[str], where: str) -> None:
    """``table`` must be a TOML table whose keys are among ``allowed``."""
    if not isinstance(table, dict):
        raise SchemaError(
            f"{where} must be a table with keys {sorted(allowed)}, got {str(table)[:40]!r} "
            f"(a {type(table).__name__})"
        )
    unknown = set(table) - allowed
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)}; valid: {sorted(allowed)}")


class _EnvFile(BaseModel):
    """The schema of a task file's ``[env]`` table."""

    model_config = STRICT

    lam: Annotated[float, Field(ge=0.0, le=BOUNDS["lam"].hi, allow_inf_nan=False)] = 1e-4
    ks: Annotated[
        list[Annotated[int, Field(ge=1, le=int(BOUNDS["k"].hi))]],
        Field(min_length=1, max_length=int(BOUNDS["n_ks"].hi)),
    ] = [1, 2, 4, 8, 16]
    objective: str = "photo+mae"
    init: Literal["scratch", "warm"] = "scratch"
    profile: Annotated[str, Field(min_length=1, max_length=500)] = "reference-cpu2"


def _parse_env(env_raw: Any, where: str, folder: Path | None = None) -> EnvSpec:
    """The ``[env]`` table; a relative ``profile`` path resolves against ``folder`` (the task
    file's, as ``[folder] path`` does), never the working directory."""
    raw = validate(_EnvFile, env_raw, f"{where} [env]")
    if raw.objective not in OBJECTIVES:
        raise SchemaError(f"{where} [env]: objective {raw.objective!r}; valid: {tuple(OBJECTIVES)}")
    check_ks(raw.ks, f"{where} [env]")
    # The profile resolves as load_profile resolves it: a shipped name, or a *.json file.
    ref = Path(raw.profile)
    if not ref.suffix and ref.name != raw.profile:  # a path without .json: no shipped name
        raise SchemaError(
            f"{where} [env]: profile {raw.profile!r} is a path without .json; a shipped "
            "profile is a bare name, a profile file a *.json path"
        )
    if ref.suffix and not ref.is_absolute() and folder is not None:
        ref = (folder / ref).resolve()
    found = (ref if ref.suffix else PROFILES_DIR / f"{raw.profile}.json").is_file()
    if ref.suffix not in ("", ".json") or not found:
        shipped = sorted(p.stem for p in PROFILES_DIR.glob("*.json"))
        raise SchemaError(
            f"{where} [env]: profile {raw.profile!r} is neither a shipped profile {shipped} "
            "nor a *.json file written by `ut3-gym calibrate`"
        )
    return EnvSpec(
        lam=float(raw.lam), ks=tuple(raw.ks), objective=raw.objective, init=raw.init,
        profile=str(ref) if ref.suffix else raw.profile,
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


DepthScale = Annotated[float, Field(gt=0.0, le=DEPTH_SCALE_MAX, allow_inf_nan=False)]
"""[m per unit] A recorded 16-bit depth PNG's scale."""


def folder_task(
    path: str | Path,
    format: str,
    name: str = "Folder",
    depth_scale: Annotated[float, Field(gt=0.0, le=DEPTH_SCALE_MAX, allow_inf_nan=False)]
    | None = None,
    length: Annotated[int, Field(ge=2, le=int(BOUNDS["length"].hi))] | None = None,
    height: FrameSide = 64,
    width: FrameSide = 224,
    seeds: SeedSplits | None = None,
    env: EnvSpec | None = None,
    description: Annotated[str, Field(max_length=2000)] = "",
) -> TaskSpec:
    """A ``folder`` task over recorded data at ``path`` (see :mod:`ut3_gym.world.recorded`).

    Stream seed i plays the i-th sequence in sorted order; by default every sequence is in the
    test split. ``length`` [frames] is the episode length, by default the shortest sequence's;
    a sequence shorter than it is an error here, naming the sequence. ``depth_scale`` [m per
    unit] (default 1/256) is for layouts that read it (``folder``'s 16-bit PNGs); another
    layout refuses it rather than ignore it.
    """
    given = dict(locals())  # the arguments, before any other name is bound here
    from ut3_gym.world.recorded import FORMATS, RecordedDataError, frame_counts, get_format

    check_call(folder_task, given, f"folder task {name!r}")  # strict types and bounds
    if depth_scale is not None and not get_format(format).scaled_depth:
        scaled = [name for name, f in FORMATS.items() if f.scaled_depth]
        raise SchemaError(
            f"folder task {name!r}: format {format!r} stores depth in a fixed unit and reads no "
            f"depth_scale (got {depth_scale!r}); only {', '.join(scaled)} takes one"
        )
    scale = None if depth_scale is None else float(depth_scale)
    root = user_path(path, f"folder task {name!r}: path", resolve=True)
    folder = RecordedSpec(str(root), format, scale)
    counts = list(frame_counts(folder).items())
    if seeds is None:
        seeds = SeedSplits(train=(), val=(), test=tuple(range(len(counts))))
    used = sorted({s for split in (seeds.train, seeds.val, seeds.test) for s in split})
    if used and used[-1] >= len(counts):
        raise RecordedDataError(
            f"seed {used[-1]} is out of range: {folder.path} holds {len(counts)} sequences"
        )
    name_short, shortest = min((counts[s] for s in used), key=lambda c: c[1])
    if length is None and shortest > BOUNDS["length"].hi:
        raise RecordedDataError(
            f"every sequence under {folder.path} has at least {shortest} frames, more than an "
            f"episode holds ({int(BOUNDS['length'].hi)}): give length= (2 … "
            f"{int(BOUNDS['length'].hi)}) to play the first frames of each"
        )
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
    if not isinstance(folder_raw["path"], str) or not folder_raw["path"].strip():
        raise SchemaError(
            f"{where} [folder]: path must be a non-empty string (a folder), got "
            f"{folder_raw['path']!r}"
        )
    data = user_path(folder_raw["path"], f"{where} [folder] path")
    if not data.is_absolute():
        data = user_path(path, where, resolve=True).parent / data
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
            depth_scale=folder_raw.get("depth_scale"),
            length=raw.get("length"),
            height=raw.get("height", 64),
            width=raw.get("width", 224),
            seeds=seeds,
            env=_parse_env(raw.get("env", {}), where, path.parent),
            description=raw.get("description", ""),
        )
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from err


_Length = Annotated[int, Field(ge=2, le=int(BOUNDS["length"].hi))]
"""[frames] An episode length."""
_Side = FrameSide
"""[px] A rendered stream's height or width (the ray caster holds a frame's rays in memory)."""


def _once_each(items: list[str]) -> list[str]:
    """A list of names, each named once (a repeat would weigh its item twice)."""
    if repeated(items):
        raise ValueError(f"{items} repeats an item; name each once")
    return items


_Names = Annotated[list[str], Field(min_length=1, max_length=16), AfterValidator(_once_each)]
"""Shift kinds or schedule families, each once."""


class _ScheduleFile(BaseModel):
    model_config = STRICT

    families: _Names = list(ScheduleSpec.families)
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
    mixed_kinds: _Names = ["fog", "night", "rain"]
    schedule: _ScheduleFile = _ScheduleFile()
    seeds: dict[str, Any]
    env: dict[str, Any] = {}
    train: _TrainFile = _TrainFile()
    held_out: Literal["near", "far"] | None = None
    """A test-only task (:attr:`TaskSpec.held_out`): its ``[seeds]`` have no train split."""


@checked
def parse_task(path: str | Path) -> TaskSpec:
    """Parse one task TOML file into a :class:`TaskSpec`, validating every field."""
    path = Path(path)
    where = str(path)
    raw = read_toml(path)
    name = check_task_name(raw.get("name", path.stem), where)
    if name in RESERVED_TASK_NAMES:
        raise ValueError(
            f"{where}: task name {name!r} is taken by a built-in id (UT3Stream-{name}-v0); "
            "choose another"
        )
    if raw.get("kind", "synthetic") == "folder":
        return _parse_folder_task(path, raw)
    if "folder" in raw:  # the schema's "unknown field 'folder'" had not named kind
        raise SchemaError(
            f'{where}: a [folder] table belongs to a recorded task; valid: kind = "folder" '
            f"with it, or no [folder] (kind = {raw.get('kind', 'synthetic')!r})"
        )
    if raw.get("kind", "synthetic") not in TASK_KINDS:
        raise ValueError(f"{where}: kind must be one of {TASK_KINDS}, got {raw.get('kind')!r}")
    file = validate(_SyntheticTaskFile, raw, where)
    shift = file.shift
    from ut3_gym.world import weather  # noqa: F401  registers the shifts beyond the first three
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
    seeds = _parse_splits(raw["seeds"], where, required=file.held_out is None)
    if file.held_out is not None and (seeds.train or "train" in raw):
        raise SchemaError(
            f"{where}: a held-out task (held_out = {file.held_out!r}) has no train split and no "
            "[train] table; remove seeds.train (valid seeds: val, test)"
        )
    if file.held_out is not None and not seeds.test:
        raise SchemaError(f"{where}: seeds.test is missing or empty")
    env = _parse_env(raw.get("env", {}), where, path.parent)
    if file.train.streams is not None and file.train.streams > len(seeds.train):
        raise SchemaError(
            f"{where}: train.streams = {file.train.streams} but the train split has "
            f"{len(seeds.train)} seeds"
        )
    mixed = tuple(file.mixed_kinds)
    if "mixed_kinds" in raw and shift != "mixed":  # read only by a mixed task's streams
        raise SchemaError(
            f'{where}: mixed_kinds is read only by shift = "mixed"; this task\'s shift is '
            f"{shift!r}: remove it"
        )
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
        held_out=file.held_out,
    )
