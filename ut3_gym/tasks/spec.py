"""Task specs: the typed, frozen records a task file becomes (:class:`TaskSpec` and its
parts), and the stream digest that keys everything rendered from one."""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import asdict, dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from ut3_gym._internal.schema import (
    BOUNDS,
    SchemaError,
    check_frame_size,
    check_ks,
    check_stream_pixels,
)

SHIFT_KINDS = ("none", "mixed")
"""Shifts a synthetic task can declare besides a registered one (``ut3_gym.world.shifts.SHIFTS``):
``none`` renders clear streams, ``mixed`` visits several registered shifts (``mixed_kinds``)."""

TASK_KINDS = ("synthetic", "folder")
"""``synthetic``: streams rendered by :mod:`ut3_gym.world`; ``folder``: recorded streams read
from disk (:mod:`ut3_gym.world.recorded`). A folder task's ``shift`` is ``recorded``."""
HELD_OUT = ("near", "far")
"""A held-out task's kind of generalization: ``near`` (a seen mechanism with new parameters)
or ``far`` (a mechanism no seen task shows)."""

SCHEDULE_FAMILIES = ("ramp", "plateau", "fluctuate", "onset")
"""Intensity-curve families a stream can draw from (see :mod:`ut3_gym.world.schedules`)."""

INITS = ("scratch", "warm")
"""TTT init modes: ``scratch`` starts every TTT from the source weights, ``warm`` continues."""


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

    lam: float = 1e-4
    """[1/ms] Reward weight λ: reward = −abs_rel − λ·cost_ms (every shipped task's value)."""
    ks: tuple[int, ...] = (1, 2, 4, 8, 16)
    """TTT step counts of actions 1..len(ks)."""
    objective: str = "photo+mae"
    """TTT objective, a registered one (:data:`ut3_gym.ttt.objectives.OBJECTIVES`)."""
    init: str = "scratch"
    """TTT init mode, one of :data:`INITS`."""
    profile: str = "reference-cpu2"
    """Device profile of the cost model (a shipped name or a path to a JSON file)."""


DEPTH_SCALE_MAX = 1e3
"""[m per unit] The largest ``depth_scale`` of recorded 16-bit depth (any real one is ≤ 1)."""


@dataclass(frozen=True)
class RecordedSpec:
    """Where a ``folder`` task's recorded data lives and how to read it (TOML ``[folder]``)."""

    path: str
    """Root folder of the data (absolute; a TOML file's relative path is resolved against the
    file's folder)."""
    format: str
    """A registered layout, one of :data:`ut3_gym.world.recorded.FORMATS`."""
    depth_scale: float | None = None
    """[m per unit] of 16-bit depth PNGs in the ``folder`` layout (``None``: 1/256, not given;
    a given one is refused by a sequence without depth PNGs)."""

    def __post_init__(self) -> None:
        from ut3_gym.world.recorded import get_format

        if not isinstance(self.path, str) or not self.path:
            raise SchemaError(f"RecordedSpec: path = {_clip(self.path)}; valid: a folder's path")
        if not isinstance(self.format, str):
            raise SchemaError(f"RecordedSpec: format = {_clip(self.format)}; valid: a format name")
        get_format(self.format)  # an unknown format names the registered ones
        d = self.depth_scale
        plain = isinstance(d, float | int) and not isinstance(d, bool)
        if d is not None and not (plain and 0 < d <= DEPTH_SCALE_MAX):
            raise SchemaError(
                f"RecordedSpec: depth_scale = {_clip(d)}; valid: None or a number in "
                f"(0, {DEPTH_SCALE_MAX:g}] [m per unit]"
            )


TASK_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}")
"""What a task name may be (a Gymnasium id part and a file name)."""


RESERVED_TASK_NAMES = ("Folder",)
"""Names a task file may not take: ``UT3Stream-Folder-v0`` plays recorded data by path."""


def _clip(value: Any, most: int = 80) -> str:
    """``repr(value)``, cut to ``most`` characters (a 5000-character name is not echoed)."""
    text = repr(value)
    return text if len(text) <= most else f"{text[: most - 1]}…"


def check_task_name(name: Any, where: str = "") -> str:
    """``name`` when it is a valid task name (:data:`TASK_NAME`); else ``ValueError``."""
    prefix = f"{where}: " if where else ""
    if not isinstance(name, str) or not TASK_NAME.fullmatch(name):
        raise ValueError(
            f"{prefix}task name {_clip(name)} is not an identifier: use letters, digits and _, "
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
    held_out: str | None = None
    """``near`` or ``far`` (:data:`HELD_OUT`) for a shift no entry trains or calibrates on: the
    task is test-only (no train split) and the board scores it apart, in its generalization
    section; ``None`` for the seen tasks."""

    def split_seeds(self, split: str) -> tuple[int, ...]:
        """The seeds an env of ``split`` draws from (the train split's tabulated subset)."""
        self._check_split(split)
        seeds = self.seeds.get(split)
        if split == "train" and self.train_streams is not None:
            seeds = seeds[: self.train_streams]
        return seeds

    def split_length(self, split: str) -> int:
        """[frames] The default episode length of ``split``."""
        self._check_split(split)
        self.seeds.get(split)  # an unknown split names the valid ones
        if split == "train" and self.train_length is not None:
            return self.train_length
        return self.length

    def _check_split(self, split: str) -> None:
        """A held-out task has no train split: asking for one names the splits it has."""
        if split == "train" and self.held_out is not None:
            raise ValueError(
                f"task {self.name} is held out ({self.held_out} generalization): it has no "
                "train split, so that no scheduler trains on it; valid splits: 'val', 'test'"
            )

    def __post_init__(self) -> None:
        # The name becomes a Gymnasium id part and a file-name part (tables, caches): one
        # identifier, so it can neither leave the cache folder nor make a subfolder.
        check_task_name(self.name)
        self._check_fields(f"task {self.name}")
        for n in {self.length, self.train_length or self.length}:
            check_stream_pixels(n, self.height, self.width, f"task {self.name}")

    def _check_fields(self, where: str) -> None:
        """A spec built in code (``dataclasses.replace``) is held to a task file's types and
        bounds: frame sides, lengths, kinds, splits (a 33-px task had rendered, a length of 2.9
        been accepted); a ``SchemaError`` naming the field otherwise."""
        from ut3_gym.world.shifts import SHIFTS  # the registry (a layer below, on first use)

        check_frame_size(self.height, self.width, where)
        lo, hi = int(BOUNDS["length"].lo), int(BOUNDS["length"].hi)
        n_train = len(self.seeds.train) if isinstance(self.seeds, SeedSplits) else 0
        sizes: tuple[tuple[str, Any, int, int, bool], ...] = (
            ("length", self.length, lo, hi, False),
            ("train_length", self.train_length, lo, hi, True),
            ("train_streams", self.train_streams, 1, n_train, True),
        )
        for name, n, least, most, optional in sizes:
            plain = isinstance(n, int) and not isinstance(n, bool)  # stored, hashed as JSON
            if not (optional and n is None) and not (plain and least <= n <= most):
                raise SchemaError(f"{where}: {name} = {n!r}; valid: an integer in {least} … {most}")
        shifts = ("recorded",) if self.kind == "folder" else (*SHIFT_KINDS, *SHIFTS)
        checks = (
            ("kind", self.kind, TASK_KINDS), ("held_out", self.held_out, (None, *HELD_OUT)),
            ("shift", self.shift, shifts),
        )  # fmt: skip
        for name, value, valid in checks:
            if value not in valid:
                raise SchemaError(f"{where}: {name} = {value!r}; valid: {list(valid)}")
        if not isinstance(self.env, EnvSpec) or not isinstance(self.env.ks, tuple):
            raise SchemaError(f"{where}: env = {self.env!r}; valid: an EnvSpec of a ks tuple")
        check_ks(self.env.ks, f"{where}: env")
        if not isinstance(self.seeds, SeedSplits) or not all(k in SHIFTS for k in self.mixed_kinds):
            raise SchemaError(
                f"{where}: seeds must be a SeedSplits and mixed_kinds among {sorted(SHIFTS)}"
            )

    def digest(self) -> str:
        """A stable hash of the whole spec."""
        blob = json.dumps(asdict(self), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def stream_digest(self) -> str:
        """A hash of what a stream's frames depend on (shift, schedule, resolution; for
        recorded data, every file's name, size and time, read afresh on each call), so that
        editing λ, seeds or the default length keeps cached streams and tables valid and
        changed data invalidates them."""
        return _stream_digest(self) if self.folder is None else _folder_digest(self)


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
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _folder_digest(spec: TaskSpec) -> str:
    """:func:`_stream_digest` of a recorded task: the reader's settings and a fingerprint of
    every file under its root (name, size, modification time), so that tables and cached
    streams of changed data are refused, in this process as in a new one."""
    from ut3_gym.world.recorded.files import fingerprint

    assert spec.folder is not None
    root = Path(spec.folder.path)
    files = fingerprint(root) if root.is_dir() else []
    d: dict[str, Any] = {"base": _stream_digest(spec), "kind": spec.kind}
    d.update(folder=asdict(spec.folder), files=[list(f) for f in files])
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]
