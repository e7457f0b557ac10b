"""What an SB3 zip's pickled ``policy_kwargs`` may hold, read without building anything: plain
data and the *names* of torch layer and optimizer classes and SB3's network parts
(:class:`_ClassRef`), then checked against a bounded schema (:class:`PolicyKwargs`)."""

from __future__ import annotations

import base64
import io
import math
import pickle
from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    ValidationError,
    ValidationInfo,
    field_validator,
)

from ut3_gym._internal.schema import format_error


class UnsafeModelError(ValueError):
    """A model file that is not loaded: it needs unpickling (code from the file would run),
    fails its manifest, or holds a field outside what SB3 writes (:class:`MalformedModelError`)."""


class WrongAlgorithmError(ValueError):
    """An SB3 zip saved by another algorithm than the one asked for."""


class MalformedModelError(UnsafeModelError):
    """A model file holds a field, member or value SB3 never writes (NaN bounds, a compressed
    tensor record, a member of an unknown name): refused naming it, never called "needs
    unpickling"."""


@dataclass(frozen=True)
class _ClassRef:
    """A class named by a pickle, held as a name: not callable, so a pickle that would *call*
    a class (``torch.nn.Linear(100000, 100000)``: a 40 GB allocation) fails to load."""

    module: str
    name: str

    def resolve(self) -> type:
        """The named class, if it is a torch layer or optimizer or one of SB3's network parts
        defined in that module (no dotted names: they walk attributes to anything)."""
        import importlib

        import torch

        allowed = "." not in self.name and (
            self.module.startswith(("torch.nn.modules.", "torch.optim."))
            or self.module == "stable_baselines3.common.torch_layers"
        )
        obj = getattr(importlib.import_module(self.module), self.name, None) if allowed else None
        if not (
            isinstance(obj, type)
            and obj.__module__ == self.module
            and issubclass(obj, torch.nn.Module | torch.optim.Optimizer)
        ):
            raise UnsafeModelError(f"it references {self.module}.{self.name}")
        return obj


class _ClassRefUnpickler(pickle.Unpickler):
    """Unpickles plain data (the pickle opcodes for numbers, strings, lists, tuples and dicts)
    and class *names* (:class:`_ClassRef`); nothing can be imported, called or built."""

    def find_class(self, module: str, name: str) -> Any:
        ref = _ClassRef(module, name)
        ref.resolve()  # refuse a disallowed reference at once, naming it
        return ref


_PLAIN = (str, int, float, bool, type(None), bytes)


_MAX_NODES = 10_000
"""Most values (containers and leaves) a serialized entry may expand to: a pickle's shared
references (``L = [L] * 40``, five times) would otherwise copy into billions."""


def _resolved(value: Any, depth: int = 0, budget: list[int] | None = None) -> Any:
    """``value`` with every :class:`_ClassRef` replaced by its class; anything that is neither
    plain data nor a reference is refused, as is nesting past 16 levels or more than
    :data:`_MAX_NODES` values in all."""
    budget = [_MAX_NODES] if budget is None else budget
    budget[0] -= 1
    if budget[0] < 0:
        raise UnsafeModelError(f"it expands to more than {_MAX_NODES} values")
    if depth > 16:
        raise UnsafeModelError("it nests deeper than 16 levels")
    if isinstance(value, _ClassRef):
        return value.resolve()
    if isinstance(value, _PLAIN):
        return value
    if isinstance(value, list | tuple):
        return type(value)(_resolved(v, depth + 1, budget) for v in value)
    if isinstance(value, dict):
        return {
            _resolved(k, depth + 1, budget): _resolved(v, depth + 1, budget)
            for k, v in value.items()
        }
    raise UnsafeModelError(f"it holds a {type(value).__name__}, not plain data")


def _class_refs(item: dict[str, Any]) -> Any:
    """The value of a serialized entry that holds only data and allowed class references."""
    blob = base64.b64decode(str(item[":serialized:"]).encode())
    try:
        raw = _ClassRefUnpickler(io.BytesIO(blob)).load()
    except UnsafeModelError:
        raise
    except (
        pickle.UnpicklingError,
        EOFError,
        AttributeError,
        ImportError,
        IndexError,
        MemoryError,
        OverflowError,
        RecursionError,
        ValueError,
    ) as err:
        raise UnsafeModelError(f"it cannot be read as plain data ({type(err).__name__})") from err
    except TypeError as err:  # a REDUCE/NEWOBJ on a class name: the pickle calls a class
        raise UnsafeModelError(f"it calls a class it names ({err})") from err
    return _resolved(raw)


_WIDTH = Annotated[int, Field(ge=1, le=2048, strict=True)]
_LAYERS = Annotated[list[_WIDTH], Field(max_length=8)]
_HEADS = Annotated[list[dict[str, _LAYERS]], Field(max_length=8)]
"""SB3's older list-of-dicts ``net_arch``: ≤ 8 entries, as the docs promise (1000 had passed)."""
LOG_STD_MAX = 20.0
"""The largest magnitude of ``log_std_init`` (a std of e^±20; NaN, ±inf and 1e308 had been
accepted)."""

ACTIVATIONS = frozenset(
    {
        "CELU", "ELU", "GELU", "Hardshrink", "Hardsigmoid", "Hardswish", "Hardtanh",
        "LeakyReLU", "LogSigmoid", "Mish", "PReLU", "RReLU", "ReLU", "ReLU6", "SELU", "SiLU",
        "Sigmoid", "Softplus", "Softshrink", "Softsign", "Tanh", "Tanhshrink",
    }
)  # fmt: skip
"""The ``activation_fn`` classes of ``torch.nn`` a file may name: elementwise activations SB3
can build without arguments (``MultiheadAttention`` and ``Threshold`` need arguments;
``Softmax``, ``Softmin``, ``LogSoftmax``, ``Softmax2d`` and ``GLU`` are no elementwise
activation)."""


def _optimizer_value(value: Any) -> Any:
    """One ``optimizer_kwargs`` value: a finite number, a bool, a short string, ``None`` or a
    list of up to 16 finite numbers (``betas``); anything else is refused by name."""

    def number(x: Any) -> bool:
        return isinstance(x, int | float) and (isinstance(x, bool) or math.isfinite(x))

    if value is None or number(value) or (isinstance(value, str) and len(value) <= 200):
        return value
    if (
        isinstance(value, list | tuple)
        and len(value) <= 16
        and all(number(x) and not isinstance(x, bool) for x in value)
    ):
        return value
    raise ValueError(
        "must be a finite number, a bool, a string (≤ 200 characters), None or a list of up "
        "to 16 finite numbers"
    )


_KWARG = Annotated[Any, PlainValidator(_optimizer_value)]


class PolicyKwargs(BaseModel):
    """What an SB3 zip's ``policy_kwargs`` may hold without ``trusted``: plain, bounded data
    (layer widths ≤ 2048, ≤ 8 layers, ≤ 8 entries of a list of dicts, a finite
    ``log_std_init`` in ±:data:`LOG_STD_MAX`) and allow-listed classes (an ``activation_fn`` of
    :data:`ACTIVATIONS`), which SB3 instantiates with its own arguments. A file can name a class
    but never call one."""

    model_config = ConfigDict(strict=True, extra="forbid", arbitrary_types_allowed=True)

    net_arch: _LAYERS | dict[str, _LAYERS] | _HEADS | None = None
    activation_fn: type | None = None
    ortho_init: bool | None = None
    log_std_init: (
        Annotated[float, Field(ge=-LOG_STD_MAX, le=LOG_STD_MAX, allow_inf_nan=False)] | None
    ) = None
    full_std: bool | None = None
    use_sde: bool | None = None
    clip_mean: Annotated[float, Field(ge=0.0, le=100.0)] | None = None
    use_expln: bool | None = None
    squash_output: bool | None = None
    share_features_extractor: bool | None = None
    normalize_images: bool | None = None
    n_critics: Annotated[int, Field(ge=1, le=16)] | None = None
    n_quantiles: Annotated[int, Field(ge=1, le=1024)] | None = None
    features_extractor_class: type | None = None
    features_extractor_kwargs: dict[str, Annotated[int, Field(ge=0, le=4096)] | bool] | None = None
    optimizer_class: type | None = None
    optimizer_kwargs: dict[str, _KWARG] | None = None

    @field_validator("activation_fn", "features_extractor_class", "optimizer_class")
    @classmethod
    def _role(cls, value: type | None, info: ValidationInfo) -> type | None:
        """Each class slot takes only classes of its role (SB3 instantiates them)."""
        if value is None:
            return value
        import torch
        from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

        ok = {
            "activation_fn": lambda c: (
                c.__module__ == "torch.nn.modules.activation" and c.__name__ in ACTIVATIONS
            ),
            "features_extractor_class": lambda c: (
                issubclass(c, BaseFeaturesExtractor) and c is not BaseFeaturesExtractor
            ),
            "optimizer_class": lambda c: (
                issubclass(c, torch.optim.Optimizer) and c is not torch.optim.Optimizer
            ),
        }[str(info.field_name)]
        if not ok(value):
            valid = (
                f"; valid: one of torch.nn's {', '.join(sorted(ACTIVATIONS))}"
                if "activ" in str(info.field_name)
                else ""
            )
            raise ValueError(
                f"{value.__module__}.{value.__name__} is not a {info.field_name}{valid}"
            )
        return value


def _policy_kwargs(item: Any) -> dict[str, Any]:
    """``policy_kwargs`` checked against :class:`PolicyKwargs`: a serialized entry (read by
    :class:`_ClassRefUnpickler`) or plain JSON (held in the zip's data as it is)."""
    value = _class_refs(item) if isinstance(item, dict) and ":serialized:" in item else item
    if not isinstance(value, dict):
        raise UnsafeModelError("policy_kwargs is not a dict")
    try:
        PolicyKwargs.model_validate(value)
    except ValidationError as err:
        raise UnsafeModelError(format_error(err, "policy_kwargs")) from None
    return value
