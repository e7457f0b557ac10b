"""Device profiles: what one inference pass and one TTT step cost on a machine [ms].

The environment's default cost model charges cost_ms = n_inference·ms_inference +
k·ms_step(objective) from a profile, which makes rewards deterministic (seeded episodes repeat
exactly, leaderboards are reproducible). The shipped ``reference-cpu2`` profile was measured on
the reference 2-core CPU by ``ut3-gym calibrate``; run it on your machine and pass
``profile=PATH`` to see what adaptation costs there.
"""

from __future__ import annotations

import hashlib
import json
import platform
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import torch
from pydantic import BaseModel, Field

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.files import read_json
from ut3_gym._internal.paths import PROFILES_DIR, path_kind, user_path
from ut3_gym._internal.schema import BOUNDS, STRICT, FrameSide, SchemaError, validate, whole
from ut3_gym.ttt.objectives import OBJECTIVES, get_objective


@dataclass(frozen=True)
class DeviceProfile:
    """Measured costs of the network's operations on one device."""

    name: str
    ms_inference: float
    """[ms] One inference pass: E on [frame; masked frame], T and S (depth and entropy)."""
    ms_step: dict[str, float]
    """[ms] One TTT step per objective it was calibrated for (a profile older than an objective
    lacks it: it still loads, and charging that objective is an error)."""
    threads: int
    """torch intra-op threads during the measurement (0: not recorded, a hand-written file)."""
    resolution: tuple[int, int]
    """[px] (H, W) measured at."""
    device: str = ""
    """Free-form description of the machine."""
    source: str = field(default="", compare=False)
    """The file it was read from ('' when built in code); not part of its content."""

    def __post_init__(self) -> None:
        # A profile built in code passes the file's schema too (a cost of −5 ms had been
        # charged as −5): names, costs in BOUNDS["ms"], threads, resolution.
        res = self.resolution
        fields = {"name": self.name, "ms_inference": self.ms_inference, "ms_step": self.ms_step,
                  "threads": self.threads, "device": self.device,
                  "resolution": list(res) if isinstance(res, tuple | list) else res}  # fmt: skip
        validate(ProfileFile, fields, f"DeviceProfile {self.name!r}")
        object.__setattr__(self, "resolution", tuple(res))
        # Its own copy: dataclasses.replace had shared the dict, so an edit of a copy's costs
        # had changed the original's after both were checked.
        object.__setattr__(self, "ms_step", dict(self.ms_step))

    def ms_per_step(self, objective: str) -> float:
        """[ms] One TTT step of ``objective``; an objective the profile was not calibrated for
        is an error naming the ones it has."""
        if objective not in self.ms_step:
            raise ValueError(
                f"device profile {self.name!r}{f' ({self.source})' if self.source else ''} "
                f"has no cost for objective {objective!r} (it lists "
                f"{sorted(self.ms_step)}); measure one with `ut3-gym calibrate`"
            )
        return self.ms_step[objective]

    def cost_ms(self, n_inference: int, k: int, objective: str) -> float:
        """[ms] Modeled cost of ``n_inference`` passes and ``k`` TTT steps of ``objective``
        (whole counts ≥ 0)."""
        for name, n in (("n_inference", n_inference), ("k", k)):
            if not whole(n) or n < 0:
                raise ValueError(f"cost_ms: {name} = {n!r}; valid: a whole count ≥ 0")
        if objective not in OBJECTIVES:  # named even where k = 0 charges no step
            raise ValueError(f"cost_ms: objective {objective!r}; valid: {sorted(OBJECTIVES)}")
        return n_inference * self.ms_inference + (k * self.ms_per_step(objective) if k else 0.0)

    def step_cost_ms(self, objective: str, t: int, changed: bool, k: int) -> float:
        """[ms] Modeled cost of one env step: the frame's inference pass, a second pass when the
        action changed the weights, and k TTT steps (``mae`` on a stream's first frame, where
        the photometric objectives fall back)."""
        if not isinstance(changed, bool | np.bool_):  # "no" or 2 had been int()-ed
            raise ValueError(f"step_cost_ms: changed = {changed!r}; valid: True or False")
        if not whole(t) or t < 0:
            raise ValueError(f"step_cost_ms: t = {t!r}; valid: a frame index ≥ 0")
        if t == 0:
            objective = get_objective(objective).for_frame(paired=False).name
        return self.cost_ms(1 + int(changed), k, objective)

    def digest(self) -> str:
        """sha256 of the profile's content (:meth:`to_json`): what its costs are keyed by."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()

    def to_json(self) -> str:
        d = asdict(self)
        del d["source"]  # where it was read from is not what it measured
        d["resolution"] = list(self.resolution)
        return json.dumps(d, indent=2, sort_keys=True) + "\n"


_Cost = Annotated[float, Field(ge=BOUNDS["ms"].lo, le=BOUNDS["ms"].hi, allow_inf_nan=False)]
"""[ms] A measured cost: finite and > 0 (:data:`~ut3_gym._internal.schema.BOUNDS` ``ms``)."""


PROFILE_NAME = r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}"
"""A device profile's name (``calibrate --name``, a profile's ``name``): results name the
profile they were charged by, so a name is plain and no two differ only in case."""


class ProfileFile(BaseModel):
    """The schema of a profile JSON file (``ut3-gym calibrate`` writes it)."""

    model_config = STRICT

    name: Annotated[str, Field(pattern=rf"^{PROFILE_NAME}$")] | None = None
    """Default: the file's stem (which must match the pattern too)."""
    ms_inference: _Cost
    ms_step: Annotated[dict[str, _Cost], Field(min_length=1, max_length=64)]
    threads: Annotated[int, Field(ge=0, le=int(BOUNDS["threads"].hi))] = 0
    resolution: Annotated[
        list[FrameSide],
        Field(min_length=2, max_length=2),
    ] = [64, 224]
    device: Annotated[str, Field(max_length=500)] = ""
    sha256: str | None = None


@checked
def load_profile(profile: str | Path) -> DeviceProfile:
    """A shipped profile by name (``reference-cpu2``) or a JSON file written by ``calibrate``.

    Raises:
        ValueError: naming the shipped profiles when ``profile`` is neither.
    """
    path = user_path(profile, "profile")
    if not path.suffix:
        if path.name != str(profile):  # a path without .json is no shipped name
            raise ValueError(
                f"profile {str(profile)!r} is a path without .json; a shipped profile is a "
                "bare name, a profile file a *.json path"
            )
        path = PROFILES_DIR / f"{profile}.json"
    if not path.is_file():
        shipped = sorted(p.stem for p in PROFILES_DIR.glob("*.json"))
        if path.parent != PROFILES_DIR:  # a path given: say what is there
            raise ValueError(
                f"profile {path} is {path_kind(path)}, not a profile file (a *.json that "
                f"`ut3-gym calibrate` writes); shipped: {shipped}"
            )
        raise ValueError(f"unknown device profile {profile!r}; shipped: {shipped}, or a JSON path")
    try:
        d = read_json(path)
    except (OSError, ValueError) as err:
        raise ValueError(
            f"profile {path} cannot be read ({err}); rewrite it with `ut3-gym calibrate`"
        ) from err
    f = validate(ProfileFile, d, f"profile {path}")
    unknown = sorted(set(f.ms_step) - set(OBJECTIVES))
    if unknown:  # a typo would leave its objective uncharged: named, never kept
        raise SchemaError(
            f"profile {path}: ms_step names no objective {unknown}; valid: {sorted(OBJECTIVES)}"
        )
    loaded = DeviceProfile(
        name=f.name if f.name is not None else path.stem,
        ms_inference=float(f.ms_inference),
        ms_step={k: float(v) for k, v in f.ms_step.items()},
        threads=f.threads,
        resolution=(f.resolution[0], f.resolution[1]),
        device=f.device,
        source=str(path),
    )
    if not re.fullmatch(PROFILE_NAME, loaded.name):
        raise SchemaError(
            f"profile {path}: its name {loaded.name!r} (the file's stem) must match "
            f'{PROFILE_NAME}; set its "name" field'
        )
    namesake = {p.stem.lower(): p for p in PROFILES_DIR.glob("*.json")}.get(loaded.name.lower())
    if (  # results name the profile they were charged by: one name, one set of costs
        namesake is not None
        and path.resolve() != namesake.resolve()
        and load_profile(namesake).digest() != loaded.digest()
    ):
        raise ValueError(
            f"profile {path} names itself {loaded.name!r}, a shipped profile's name, with "
            'other costs: give it a name of its own (its "name" field)'
        )
    recorded = d.get("sha256")
    if recorded is not None and recorded != loaded.digest():
        raise ValueError(
            f"profile {path} does not match its recorded sha256 ({str(recorded)[:12]}… ≠ "
            f"{loaded.digest()[:12]}…): edited or corrupted"
        )
    return loaded


def interleaved_ms(engines: dict[str, Any], stream: Any, t: int, repeats: int) -> dict[str, float]:
    """Medians [ms] of a TTT step of each engine (the mean over 8 steps on frame ``t`` of
    ``stream``) and of an inference pass (key ``inference``, with the first engine's weights).

    Each repeat times 3 inference passes, then 8 steps of every engine in turn, so that a noisy
    neighbour on a shared host slows all of them alike.
    """
    from ut3_gym.ttt.frames import frame_from_stream

    if repeats < 1:
        raise ValueError(f"repeats must be ≥ 1, got {repeats}")
    frame = frame_from_stream(stream, t)
    for eng in engines.values():  # warm-up: allocator, oneDNN kernels
        eng.adapt(frame, 2)
    first = next(iter(engines.values()))
    runs: dict[str, list[float]] = {"inference": [], **{name: [] for name in engines}}
    for _ in range(repeats):
        for _ in range(3):
            t0 = time.perf_counter()
            first.infer(stream.rgb[t : t + 1], stream.seed, [t])
            runs["inference"].append((time.perf_counter() - t0) * 1000.0)
        for name, eng in engines.items():
            runs[name].append(eng.adapt(frame, 8).ms / 8)
    return {name: float(np.median(v)) for name, v in runs.items()}


@checked
def measure_profile(
    name: Annotated[str, Field(pattern=rf"^{PROFILE_NAME}$")] = "local",
    threads: int | None = None,
    repeats: Annotated[int, Field(ge=1, le=1000)] = 15,
    checkpoint: str | None = None,
) -> DeviceProfile:
    """Time an inference pass and a TTT step per objective with the source checkpoint, on a real
    ``Night`` frame, interleaved (:func:`interleaved_ms`); medians over ``repeats`` (1 … 1000;
    the name is checked first, before seconds of timing)."""
    from ut3_gym.model.checkpoint import load_checkpoint
    from ut3_gym.model.inference import apply_threads
    from ut3_gym.ttt.engine import TTTConfig, TTTEngine
    from ut3_gym.world.stream import make_stream

    apply_threads(threads)  # bounded: 10⁶ torch threads segfault
    source = load_checkpoint(checkpoint)
    stream = make_stream("Night", 1, length=3)
    engines = {o: TTTEngine(source, TTTConfig(objective=o)) for o in OBJECTIVES}
    ms = interleaved_ms(engines, stream, 2, repeats)
    H, W = stream.rgb.shape[1:3]
    return DeviceProfile(
        name=name,
        ms_inference=round(ms["inference"], 3),
        ms_step={o: round(ms[o], 3) for o in OBJECTIVES},
        threads=torch.get_num_threads(),
        resolution=(H, W),
        device=f"{platform.machine()} {platform.processor()} torch {torch.__version__}".strip(),
    )
