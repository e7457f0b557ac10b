"""The argument check of the Python API below the envs (:func:`checked`): each public
function's arguments validated against its own signature, by the strict call schema the env
keyword arguments use (:func:`~ut3_gym._internal.schema.call_schema`)."""

from __future__ import annotations

import functools
import inspect
import re
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from ut3_gym._internal.schema import SchemaError, _num, _plain, _short, call_schema


class ArgumentError(SchemaError, TypeError):
    """An argument of a :func:`checked` function that its signature refuses (a ``ValueError``
    and a ``TypeError``: of the wrong type, or out of its bounds)."""


def _bounds(metadata: Any) -> str:
    """`` in lo … hi`` of a field's ``ge``/``le`` constraints (``FieldInfo`` or bare), or ``""``."""
    flat = [m for x in metadata for m in (getattr(x, "metadata", None) or [x])]
    lo = next((m.ge for m in flat if getattr(m, "ge", None) is not None), None)
    hi = next((m.le for m in flat if getattr(m, "le", None) is not None), None)
    return f" in {_num(lo)} … {_num(hi)}" if lo is not None and hi is not None else ""


def _type_text(ann: Any) -> str:
    """``ann`` as a reader writes it: ``int | None``, ``tuple[int in 1 … 1 024, ...]``,
    ``TaskSpec`` (no module paths, ``Annotated`` bounds as ranges)."""
    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if origin is typing.Annotated:
        return _type_text(args[0]) + _bounds(args[1:])
    if ann is type(None):
        return "None"
    if ann is Ellipsis:
        return "..."
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_text(a) for a in args)
    if origin is typing.Literal:
        return " | ".join(repr(a) for a in args)
    if args:
        return f"{getattr(origin, '__name__', str(origin))}[{', '.join(map(_type_text, args))}]"
    if isinstance(ann, type) and getattr(ann, "_is_protocol", False):  # a duck type: its methods
        attrs = sorted(n for n, v in vars(ann).items() if callable(v) and not n.startswith("_"))
        return f"{ann.__name__} (an object with {', '.join(f'{a}()' for a in attrs)})"
    text = ann.__name__ if isinstance(ann, type) else str(ann)
    return re.sub(r"\b(?:[A-Za-z_]\w*\.)+([A-Za-z_]\w*)", r"\1", text)  # module paths


def _describe(field: Any) -> str:
    """A parameter's type as a reader writes it (``int | None``, ``list[int]``, ``TaskSpec``)
    with its bounds, from a model field."""
    return _type_text(field.annotation) + _bounds(field.metadata)


def _call_error(
    err: ValidationError, model: type[BaseModel], given: Mapping[str, Any], name: str
) -> str:
    """One line per refused parameter (the first three): its value, what is wrong with it
    where one type is expected, and its valid type and bounds."""
    parts: list[str] = []
    for e in err.errors():
        top = str(e["loc"][0]) if e["loc"] else "(value)"
        if any(p.startswith(f"{top} ") for p in parts) or len(parts) == 3:
            continue
        field = model.model_fields.get(top)
        if field is None:
            parts.append(f"{top} is no parameter; valid: {sorted(model.model_fields)}")
            continue
        inner = [x for x in e["loc"][1:] if isinstance(x, int)]
        union = any(isinstance(x, str) for x in e["loc"][1:])  # a union member's tag
        what = "" if union else f": {e['msg'][0].lower()}{e['msg'][1:]}"
        at = f" (item {inner[0]})" if inner and not union else ""
        if e["type"] == "value_error" and not inner:  # a rule's own words say what is valid
            parts.append(f"{top} = {_short(given.get(top))}; {e['ctx']['error']}")
            continue
        parts.append(f"{top} = {_short(given.get(top))}{what}{at}; valid: {_describe(field)}")
    return f"{name}: " + "; ".join(parts)


CHECKED: list[Callable[..., Any]] = []
"""Every function of the Python API that :func:`checked` guards (the suite resolves each one's
schema, so that no annotation silently accepts anything)."""

F = TypeVar("F", bound=Callable[..., Any])


def checked(fn: F) -> F:
    """``fn`` with every call's arguments checked against its signature and type hints first
    (:func:`call_schema`, strict: ``[True]`` is no list of ints, ``5`` no path, ``"Night"`` no
    :class:`~ut3_gym.tasks.TaskSpec`; numpy scalars, inside lists too, count as the numbers they
    hold): an :class:`ArgumentError` naming ``fn``, the parameter, the value and what is valid.
    The arguments are passed on unchanged; what a type cannot say (shapes, finite values,
    orderings) ``fn`` still checks itself. For the API below the envs, not for hot paths
    (a check costs ≈ 10 µs on the reference CPU, more for long lists)."""
    sig = inspect.signature(fn)
    first = next(iter(sig.parameters), "")
    skip = {first} if first in ("self", "cls") else set()
    skip |= {p.name for p in sig.parameters.values() if p.kind is p.VAR_POSITIONAL}
    var_kw = next((p.name for p in sig.parameters.values() if p.kind is p.VAR_KEYWORD), None)
    name = fn.__qualname__.split("<locals>.")[-1]

    @functools.wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        try:
            bound = sig.bind(*args, **kwargs)
        except TypeError as err:
            raise TypeError(f"{name}: {err}") from None
        given = {k: v for k, v in bound.arguments.items() if k not in skip and k != var_kw}
        extra = bound.arguments.get(var_kw, {}) if var_kw else {}
        # A **kwargs key of a parameter's name (a policy setting "name") is the function's own
        # to judge: it never stands in for the parameter given by position.
        given.update({k: v for k, v in extra.items() if k not in sig.parameters})
        model = call_schema(fn, hinted=True)
        try:
            model.model_validate({k: _plain(v, deep=True) for k, v in given.items()})
        except ValidationError as err:
            raise ArgumentError(_call_error(err, model, given, name)) from None
        return fn(*args, **kwargs)

    CHECKED.append(fn)
    return typing.cast(F, run)
