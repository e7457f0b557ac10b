"""One registry type for the project's extension points: shifts, TTT objectives, recorded
formats (each module keeps its own :class:`Registry` instance and a ``register_…`` function)."""

from __future__ import annotations

from typing import Generic, Protocol, TypeVar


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
        """Add ``item`` (registering the same item twice is a no-op); returns it."""
        if item.name in self.reserved:
            raise ValueError(f"{self.kind} name {item.name!r} is reserved")
        if item.name in self and self[item.name] != item:
            raise ValueError(f"{self.kind} {item.name!r} is already registered")
        self[item.name] = item
        return item

    def lookup(self, name: str) -> T:
        """The item ``name``; an unknown one is a ``ValueError`` naming the valid ones."""
        if name not in self:
            raise ValueError(f"unknown {self.kind} {name!r}; valid: {tuple(self)}")
        return self[name]
