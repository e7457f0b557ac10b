"""One registry type for the project's extension points: shifts, TTT objectives, recorded
formats (each module keeps its own :class:`Registry` instance and a ``register_…`` function)."""

from __future__ import annotations

import dataclasses
import re
from typing import Generic, Protocol, TypeVar

from ut3_gym._internal.schema import check_call

NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}")
"""A registered item's name: a file-name and id part (shifts, objectives, policies …)."""


class Named(Protocol):
    """Anything registered: it has a ``name``."""

    @property
    def name(self) -> str: ...


T = TypeVar("T", bound=Named)


class Registry(dict[str, T], Generic[T]):
    """``name → item``, a plain dict (``in``, iteration and lookups as usual) that refuses a
    second, different item under a taken or reserved name and names the valid ones on a miss.

    >>> from typing import NamedTuple
    >>> class Thing(NamedTuple):
    ...     name: str
    >>> things: Registry[Thing] = Registry("thing")
    >>> things.register(Thing("a")).name
    'a'
    >>> things.lookup("b")
    Traceback (most recent call last):
    ...
    ValueError: unknown thing 'b'; valid: ('a',)
    """

    def __init__(self, kind: str, reserved: tuple[str, ...] = ()) -> None:
        super().__init__()
        self.kind = kind
        """What is registered, for messages (``shift``, ``objective`` …)."""
        self.reserved = reserved
        """Names no item may take."""

    def register(self, item: T) -> T:
        """Add ``item`` (registering the same item twice is a no-op); returns it. Its name is
        a plain name (:data:`NAME`) no other item's differs from only in case, and a record
        (a dataclass) has every field of its declared type (``check_call``: an ``apply`` of 5
        is no shift function, ``"false"`` no boolean)."""
        name = getattr(item, "name", None)
        if not (isinstance(name, str) and NAME.fullmatch(name)):
            raise ValueError(f"{self.kind} name {name!r} must match {NAME.pattern}")
        if clash := [n for n in self if n.lower() == name.lower() and n != name]:
            raise ValueError(f"{self.kind} name {name!r} differs from {clash[0]!r} only in case")
        if dataclasses.is_dataclass(item) and not isinstance(item, type):
            fields = {f.name: getattr(item, f.name) for f in dataclasses.fields(item) if f.init}
            check_call(type(item), fields, f"{self.kind} {name!r}")
        if item.name in self.reserved:
            raise ValueError(f"{self.kind} name {item.name!r} is reserved")
        if item.name in self and self[item.name] != item:
            raise ValueError(f"{self.kind} {item.name!r} is already registered")
        self[item.name] = item
        return item

    def lookup(self, name: str) -> T:
        """The item ``name``; an unknown one is a ``ValueError`` naming the valid ones."""
        if not isinstance(name, str) or name not in self:
            raise ValueError(f"unknown {self.kind} {name!r}; valid: {tuple(self)}")
        return self[name]
