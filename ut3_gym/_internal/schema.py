"""One strict validation layer for every input surface (files, env keyword arguments, reset
options, CLI arguments, policy settings), built on pydantic v2 in strict mode.

The rules, the same everywhere:

- **No coercion.** ``"false"`` is not a boolean, ``2.9`` is not a length, ``True`` is not an
  integer; an integer is accepted where a float is expected.
- **Ranges and upper bounds stated once** (:data:`BOUNDS`, with units), so that no input can ask
  for an unbounded amount of memory or time.
- **One-line errors** (:class:`SchemaError`, a ``ValueError``) naming the source (a file, an env
  id, a CLI flag), the field, the value given and what is valid.

>>> def policy(k: int = 16) -> int:
...     return k
>>> check_call(policy, {"k": "4"}, "entry.toml: params[0]")  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
ut3_gym._internal.schema.SchemaError: entry.toml: params[0]: field 'k': ... (got '4')
"""

from __future__ import annotations

import inspect
import math
import os
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal, TypeVar

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, create_model

STRICT = ConfigDict(strict=True, extra="forbid", frozen=True, arbitrary_types_allowed=True)
"""The configuration of every schema: strict types, unknown fields refused, immutable."""


@dataclass(frozen=True)
class Bound:
    """An inclusive range of one size, with its unit and why it stops there."""

    lo: float
    hi: float
    unit: str
    why: str

    def check(self, value: float, name: str, source: str = "") -> None:
        """Raise :class:`SchemaError` unless ``lo ≤ value ≤ hi`` (and finite)."""
        if not (isinstance(value, int | float) and math.isfinite(value)):
            raise SchemaError(f"{_prefix(source)}{name} must be a finite number, got {value!r}")
        if not self.lo <= value <= self.hi:
            raise SchemaError(
                f"{_prefix(source)}{name} = {value!r} is out of range; valid: "
                f"{_num(self.lo)} … {_num(self.hi)}{f' {self.unit}' * bool(self.unit)} ({self.why})"
            )


BOUNDS: dict[str, Bound] = {
    "length": Bound(2, 10_000, "frames", "a rendered stream is held in memory: ≈ 0.2 MB a frame"),
    "train_streams": Bound(1, 100_000, "streams", "seeds an env's train split draws from"),
    "seed": Bound(0, 2**31 - 1, "", "a 31-bit seed (numpy's and torch's range)"),
    "reset_seed": Bound(
        0, 2**63 - 1, "", "reset(seed=…): Gymnasium's np_random takes any; SB3 draws < 2³² + i"
    ),
    "seed_range": Bound(
        1, 100_000, "seeds", "seeds a task's split may list (each import reads every split)"
    ),
    "k": Bound(1, 1024, "TTT steps", "one action's adaptation; 1024 steps ≈ 5 min on a CPU"),
    "n_ks": Bound(1, 16, "step counts", "the action space's TTT actions"),
    "threads": Bound(1, 256, "threads", "torch CPU threads"),
    "workers": Bound(1, 256, "processes", "parallel workers"),
    "frame_side": Bound(
        32, 1024, "px", "a frame's height or width, a multiple of 32 (the network's stride)"
    ),
    "lam": Bound(0.0, 1.0, "1/ms", "reward weight λ; 1/ms already prices 1 ms as the worst error"),
    "lr": Bound(0.0, 10.0, "", "a TTT learning rate; larger ones diverge"),
    "speed": Bound(0.01, 1000.0, "×", "the streaming clock's slow-down of the device"),
    "fps": Bound(0.1, 1000.0, "frames/s", "the stream's frame rate"),
    "timesteps": Bound(1, 100_000_000, "steps", "a scheduler's training budget"),
    "episodes": Bound(1, 1_000_000, "episodes", "episodes a run plays"),
    "sheet_frames": Bound(1, 64, "frames", "frames shown on one contact sheet"),
    "steps": Bound(1, 10_000_000, "optimizer steps", "a pretraining run"),
    "batch": Bound(1, 4096, "samples", "a pretraining batch"),
    "fresh": Bound(1, 1000, "streams", "fresh streams a task on the fresh-seed board"),
    "budget_ms": Bound(0.0, 1e9, "ms", "device time an episode may spend"),
    "share": Bound(0.05, 1.0, "", "the adapter's fraction of the device (its oracle's grid)"),
    "ms": Bound(1e-6, 1e7, "ms", "a measured cost in a device profile (each is > 0)"),
    "stride": Bound(1, 10_000, "frames", "a sampling stride: every n-th frame of a stream"),
    "n_boot": Bound(1, 100_000, "resamples", "a bootstrap's draws: n_boot × n positions in memory"),
    "table_length": Bound(
        2, 1000, "frames", "a replay table holds T + n_k·T(T+1)/2 rows: 3.5 M at 1000 frames"
    ),
    "stream_pixels": Bound(
        1, 2**29, "px", "frames × height × width a stream holds in memory (RGB and depth: 3.8 GB)"
    ),
}
"""Every size an input may name, in one table (docs/RELIABILITY.md lists it)."""


def whole(n: Any) -> bool:
    """Whether ``n`` is an integer (numpy's too) and no boolean (``True`` is no count)."""
    return isinstance(n, int | np.integer) and not isinstance(n, bool)


def _step_counts(ks: Any) -> Any:
    hi, most = int(BOUNDS["k"].hi), int(BOUNDS["n_ks"].hi)
    ok = isinstance(ks, tuple | list) and 1 <= len(ks) <= most and list(ks) == sorted(set(ks))
    if not (ok and all(whole(k) and 1 <= k <= hi for k in ks)):
        raise ValueError(f"valid: 1 … {most} increasing step counts in 1 … {hi}")
    return ks


def check_ks(ks: Any, where: str) -> None:
    """Raise :class:`SchemaError` unless ``ks`` is an action set's step counts: a tuple (or a
    file's list) of 1 … ``BOUNDS["n_ks"]`` increasing whole numbers in ``BOUNDS["k"]`` (the
    observation's ``current_k`` is k / ks[-1]; a repeated k maps two actions to one table row,
    permuted ks price one action as another). :data:`Ks` is the same rule as a type."""
    try:
        _step_counts(ks)
    except ValueError as err:
        raise SchemaError(f"{where}: ks = {_short(ks)}; {err}") from None


Ks = Annotated[tuple[int, ...], AfterValidator(_step_counts)]
"""An action set's TTT step counts as an argument's type (:func:`check_ks`'s rule)."""


def repeated(items: Any) -> list[Any]:
    """The items of a sequence given more than once, in the order their repeats appear
    (empty: each once). One rule for every "each once" check: seeds, tasks, ks, CLI lists."""
    items = list(items)
    return [x for i, x in enumerate(items) if x in items[:i]]


def check_stream_pixels(frames: int, height: int, width: int, source: str) -> None:
    """Raise :class:`SchemaError` when ``frames`` frames of ``height`` × ``width`` px are more
    than :data:`BOUNDS` ``stream_pixels`` (each size may be in range while their product is
    not: 10 000 frames of 1024 × 1024 px asked for 29 GiB)."""
    b = BOUNDS["stream_pixels"]
    n = int(frames) * int(height) * int(width)
    if n > b.hi:
        raise SchemaError(
            f"{_prefix(source)}{frames} frames of {width}×{height} px are {n} px; at most "
            f"{_num(b.hi)} {b.unit} ({b.why}): a shorter length or smaller frames"
        )


def check_table_length(length: int, source: str) -> None:
    """Raise :class:`SchemaError` when a replay table of ``length`` frames is longer than
    :data:`BOUNDS` ``table_length`` (its rows and its tabulation grow as T²): before any work."""
    b = BOUNDS["table_length"]
    if not whole(length) or not b.lo <= length <= b.hi:
        raise SchemaError(
            f"{_prefix(source)}a table of {length} frames; valid: {int(b.lo)} … {int(b.hi)} "
            f"{b.unit} ({b.why})"
        )


def _num(x: float) -> str:
    return f"{int(x):,}".replace(",", " ") if float(x).is_integer() else f"{x:g}"


def _prefix(source: str) -> str:
    return f"{source}: " if source else ""


class SchemaError(ValueError):
    """An input that fails its schema: one line naming the source, field, value and the rule."""


FRAME_STRIDE = 32
"""[px] Every frame side is a multiple of it: the shipped network's encoder downsamples by 32."""

FrameSide = Annotated[
    int,
    Field(
        ge=int(BOUNDS["frame_side"].lo),
        le=int(BOUNDS["frame_side"].hi),
        multiple_of=FRAME_STRIDE,
        strict=True,
    ),
]
"""[px] A frame's height or width (a task's, a profile's resolution, a network's check size)."""


def check_frame_size(height: Any, width: Any, source: str) -> tuple[int, int]:
    """``(height, width)`` [px] as ints when each is an integer (numpy's too) that is a multiple
    of :data:`FRAME_STRIDE` in :data:`BOUNDS` ``frame_side``, not both the least; a
    :class:`SchemaError` naming ``source`` otherwise."""
    side = BOUNDS["frame_side"]
    for name, value in (("height", height), ("width", width)):
        if not whole(value) or not side.lo <= value <= side.hi or value % FRAME_STRIDE:
            raise SchemaError(
                f"{_prefix(source)}{name} = {value!r}; valid: a multiple of {FRAME_STRIDE} in "
                f"{int(side.lo)} … {int(side.hi)} px (a task's frame side)"
            )
    if height == width == side.lo:  # the 1/32 bottleneck would be one value a channel
        raise SchemaError(
            f"{_prefix(source)}frames of {width}×{height} px leave the network's 1/"
            f"{FRAME_STRIDE} bottleneck one value per channel, which TTT's BatchNorm cannot "
            f"train on; valid: a height or width of at least {2 * FRAME_STRIDE} px"
        )
    return int(height), int(width)


def bounded(name: str, kind: type = int) -> Any:
    """An ``Annotated`` type for a size of :data:`BOUNDS` (strict ``int`` or ``float``)."""
    b = BOUNDS[name]
    if kind is int:
        return Annotated[int, Field(ge=int(b.lo), le=int(b.hi), strict=True)]
    return Annotated[float, Field(ge=b.lo, le=b.hi, allow_inf_nan=False)]


def format_error(err: ValidationError, source: str) -> str:
    """A pydantic error as one line: ``source: field 'a.b': message (got value)``."""
    parts = []
    for e in err.errors()[:3]:
        loc = ".".join(str(x) for x in e["loc"]) or "(value)"
        msg = e["msg"]
        if e["type"] in ("extra_forbidden", "unexpected_keyword_argument"):
            parts.append(f"unknown field {loc!r}")
            continue
        if e["type"] == "missing":
            parts.append(f"field {loc!r} is required")
            continue
        got = e.get("input")
        valid = (e.get("ctx") or {}).get("expected")
        tail = f"; valid: {valid}" if valid else ""
        parts.append(f"field {loc!r}: {msg} (got {_short(got)}){tail}")
    more = len(err.errors()) - 3
    tail = f"; and {more} more" if more > 0 else ""
    return f"{_prefix(source)}{'; '.join(parts)}{tail}"


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "…"


M = TypeVar("M", bound=BaseModel)


def _fields_at(model: type[BaseModel], loc: tuple[Any, ...]) -> list[str]:
    """The field names of the model at ``loc`` inside ``model`` (``("key",)``: the ``key``
    field's model); ``model``'s own where the path leads to no model."""
    current: Any = model
    for part in loc:
        field = current.model_fields.get(part) if isinstance(part, str) else None
        sub = field.annotation if field is not None else None
        if not (isinstance(sub, type) and issubclass(sub, BaseModel)):
            return list(current.model_fields)
        current = sub
    return list(current.model_fields)


def validate(model: type[M], data: Any, source: str) -> M:
    """``data`` checked against ``model``; a :class:`SchemaError` naming ``source`` if not.

    The valid fields are named when one is unknown."""
    if not isinstance(data, Mapping):
        raise SchemaError(f"{_prefix(source)}expected a table of fields, got {_short(data)}")
    try:
        return model.model_validate(dict(data))
    except ValidationError as err:
        msg = format_error(err, source)
        extra = [e for e in err.errors() if e["type"] == "extra_forbidden"]
        if extra:  # the fields of the table the unknown one is in (a nested model's own)
            msg += f"; valid fields: {sorted(_fields_at(model, extra[0]['loc'][:-1]))}"
        raise SchemaError(msg) from None


_CALL_SCHEMAS: dict[Any, type[BaseModel]] = {}


def call_schema(fn: Callable[..., Any], hinted: bool = False) -> type[BaseModel]:
    """A strict model of ``fn``'s keyword parameters from its signature and type hints
    (unannotated parameters accept anything; ``**kwargs`` accepts extra fields). ``hinted``:
    hints that do not resolve are an error (the functions of :func:`checked`), not ``Any``."""
    if fn in _CALL_SCHEMAS:
        return _CALL_SCHEMAS[fn]
    target = fn.__init__ if inspect.isclass(fn) else fn  # type: ignore[misc]
    try:
        hints = typing.get_type_hints(target, include_extras=True)
    except Exception:  # an annotation that names what its module cannot resolve
        if hinted:
            raise
        hints = {}
    fields: dict[str, Any] = {}
    extra = "forbid"
    params = list(inspect.signature(target).parameters.values())
    if params and params[0].name in ("self", "cls"):
        params = params[1:]
    for p in params:
        if p.kind is inspect.Parameter.VAR_KEYWORD:
            extra = "allow"
            continue
        if p.kind is inspect.Parameter.VAR_POSITIONAL:
            continue
        default = ... if p.default is inspect.Parameter.empty else p.default
        fields[p.name] = (hints.get(p.name, Any), default)
    config = ConfigDict(strict=True, extra=extra, arbitrary_types_allowed=True)  # type: ignore[typeddict-item]
    model = create_model(f"{getattr(fn, '__qualname__', 'call')}", __config__=config, **fields)
    _CALL_SCHEMAS[fn] = model
    return model


def _plain(value: Any, deep: bool = False) -> Any:
    """A numpy scalar as the Python number it holds (``np.int64(5)`` is the integer 5, as for
    seeds and actions; a 0-d boolean array ``np.array(True)`` is ``True``, no float), a path
    object as the path it names (``Path("t")`` is ``"t"``), another number type as a
    :class:`_Foreign` no number field takes; ``deep``: inside lists and tuples too; anything
    else unchanged."""
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if deep and type(value) in (list, tuple):
        return type(value)(_plain(v, deep) for v in value)
    if deep and isinstance(value, tuple) and hasattr(value, "_fields"):  # a NamedTuple (Frame)
        return type(value)(*(_plain(v, deep) for v in value))
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind == "b":
        return value.item()  # a 0-d bool array had passed as the float 1.0
    if isinstance(value, np.generic):  # a complex one had lost its imaginary part
        return value.item() if value.dtype.kind in "biufUS" else _Foreign(value)
    number = any(hasattr(type(value), m) for m in ("__float__", "__index__", "__int__"))
    if number and not isinstance(value, int | float | complex | np.ndarray):
        return _Foreign(value)  # a tensor of any shape, Decimal, Fraction, a class of __index__
    return value


class _Foreign:
    """A number of a type no field takes — ``Decimal``, ``Fraction``, a tensor, a numpy
    complex, a class of ``__index__`` — as
    :func:`_plain` hands it to a model: pydantic's strict ``float`` takes anything with
    ``__float__`` (``lr=Decimal("1e-4")`` had reached torch's Adam, ``lam=torch.tensor(1e-4)``
    been rounded to float32), this is refused by every number field; its ``repr`` is the
    value's, for the message."""

    __slots__ = ("value",)

    def __init__(self, value: Any) -> None:
        self.value = value

    def __repr__(self) -> str:
        return repr(self.value)


def check_call(fn: Callable[..., Any], params: Any, source: str) -> None:
    """Raise :class:`SchemaError` unless ``fn(**params)`` would receive what its signature
    says (:func:`call_schema`; no coercion, but numpy scalars count as the Python numbers
    they hold). Nothing is called."""
    if not isinstance(params, Mapping):
        raise SchemaError(f"{_prefix(source)}expected a table of parameters, got {_short(params)}")
    model = call_schema(fn)
    try:
        model.model_validate({k: _plain(v) for k, v in params.items()})
    except ValidationError as err:
        msg = format_error(err, source)
        if any(
            e["type"] in ("extra_forbidden", "unexpected_keyword_argument") for e in err.errors()
        ):
            msg += f"; valid parameters: {sorted(model.model_fields)}"
        raise SchemaError(msg) from None


class FileManifest(BaseModel):
    """What every manifest beside an artifact holds at least: the artifact's sha256 (tables,
    checkpoints, SB3 zips, traces; each kind adds fields of its own, kept as given)."""

    model_config = ConfigDict(strict=True, extra="allow", frozen=True)

    sha256: Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]
    rebuild: str | None = None
    """The command that regenerates the artifact."""


class TableKeyFields(BaseModel):
    """The schema of a table manifest's ``key`` (:class:`ut3_gym.replay.tables.TableKey`)."""

    model_config = STRICT

    task: str
    task_digest: str
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)]
    length: Annotated[int, Field(ge=2, le=10_000)]
    weights_sha256: str
    ttt_digest: str
    ks: list[Annotated[int, Field(ge=1, le=1024)]]
    code_version: str
    format: int


class TableManifest(FileManifest):
    """The schema of a table's ``.json`` manifest."""

    key: TableKeyFields
    dtype: Literal["float32", "packed"] = "float32"
