"""Argument types of the ``ut3-gym`` command: bounded numbers and lists (the bounds table of
:mod:`ut3_gym._internal.schema`), and output paths checked before any work."""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Callable
from typing import Any

from ut3_gym._internal.paths import user_path
from ut3_gym._internal.schema import repeated


def _bound(name: str) -> Any:
    from ut3_gym._internal.schema import BOUNDS

    return BOUNDS[name]


_INTEGER = re.compile(r"-?[0-9]+")
"""A decimal integer in ASCII digits, no ``+`` and no spaces (``int()`` also takes ``+1``,
`` 1``, ``1_000`` and ``٣``)."""


_NUMBER = re.compile(r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?")
"""A decimal number in ASCII (``float()`` also takes ``1_000``, ``٣``, ``inf`` and ``nan``)."""


def number(text: str) -> float:
    """``text`` as a finite number written in ASCII decimal (``1``, ``-2.5``, ``1e-3``), no
    spaces around it (as integers: ``' 0.5'`` had been 0.5 while ``' 3'`` was refused), not so
    small that it would be 0 (``1e-400``); ``ValueError`` otherwise."""
    if not _NUMBER.fullmatch(text):
        raise ValueError(f"expected a number such as 1, 0.5 or 1e-3, got {text!r}")
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"expected a finite number, got {text!r}")
    if value == 0 and any(c in "123456789" for c in re.split("[eE]", text)[0]):
        raise ValueError(f"{text!r} is too small for a float: it would be 0")
    return value


def _integer(text: str) -> int:
    """``text`` as an integer, ASCII digits only; ``ValueError`` otherwise."""
    if not _INTEGER.fullmatch(text):
        raise ValueError(text)
    return int(text)


def exact_integer(text: str) -> int:
    """``text`` as the integer it writes exactly: ASCII digits (``1000``) or a number in
    ASCII decimal whose value is whole (``1e3``, ``2.5e2``; ``5.0000000000000001`` is not, and
    is no longer rounded to 5), at most 30 digits; ``ValueError`` otherwise."""
    from decimal import Decimal

    if _INTEGER.fullmatch(text):
        value = Decimal(text)
    elif _NUMBER.fullmatch(text) and not text.startswith("+"):
        value = Decimal(text)
        if value != value.to_integral_value():
            raise ValueError(f"expected an integer, got {text!r}")
    else:
        raise ValueError(f"expected an integer in ASCII digits, got {text!r}")
    if value and value.adjusted() >= 30:  # 1e999999999 would take the memory it names
        raise ValueError(f"{text!r} is out of range (more than 30 digits)")
    return int(value)


def _no_repeats(values: list[Any] | tuple[Any, ...], text: str) -> None:
    """A list argument names each value once (``1,1`` would count seed 1 twice)."""
    if seen := repeated(values):
        raise argparse.ArgumentTypeError(f"{text!r} repeats {seen[0]!r}; name each value once")


def _int_list(text: str, bound: str = "seed", max_items: int = 10_000) -> list[int]:
    """Comma-separated integers within :data:`~ut3_gym._internal.schema.BOUNDS` ``bound``
    (``1,2,5``); an empty item (``1,,2``) is refused."""
    parts = [x.strip() for x in text.split(",")]
    try:
        if not parts or any(not x for x in parts):
            raise ValueError
        values = [_integer(x) for x in parts]
    except ValueError as err:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers such as 1,2,5, got {text!r}"
        ) from err
    b = _bound(bound)
    bad = [v for v in values if not b.lo <= v <= b.hi]
    if bad:
        raise argparse.ArgumentTypeError(
            f"{bad[0]} is out of range; valid: {int(b.lo)} … {int(b.hi)} {b.unit}".rstrip()
        )
    if len(values) > max_items:
        raise argparse.ArgumentTypeError(f"at most {max_items} values, got {len(values)}")
    _no_repeats(values, text)
    return values


def _ks(text: str) -> list[int]:
    """TTT step counts: comma-separated integers in 0 … BOUNDS['k'] (0: no adaptation)."""
    values = _int_list(text, "seed", max_items=64)
    hi = int(_bound("k").hi)
    if any(v > hi for v in values):
        raise argparse.ArgumentTypeError(f"step counts must lie in 0 … {hi}, got {text!r}")
    return values


def _bounded(name: str, minimum: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in the range of ``BOUNDS[name]`` (or from ``minimum``)."""

    def parse(text: str) -> int:
        b = _bound(name)
        lo = int(b.lo if minimum is None else minimum)
        try:
            value = _integer(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from err
        if not lo <= value <= b.hi:
            raise argparse.ArgumentTypeError(
                f"{value} is out of range; valid: {lo} … {int(b.hi)}{f' {b.unit}' * bool(b.unit)} "
                f"({b.why})"
            )
        return value

    parse.__name__ = f"integer ({name})"
    return parse


def _finite(text: str) -> float:
    """An argparse type: a finite number."""
    try:
        return number(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from err


_length = _bounded("length", minimum=2)
_seed = _bounded("seed")
_threads = _bounded("threads")
_workers = _bounded("workers")
_frames = _bounded("length")  # bench world and bench tabulate render ≥ 2 frames
_table_length = _bounded("table_length", minimum=2)  # a table's rows grow as T²
_count = _bounded("episodes")


def check_writable(path: str, flag: str = "--out") -> None:
    """Fail now, not after the work, when ``path`` (a file or folder to be written) cannot be
    written: its nearest existing ancestor must be a folder in which a file can be created.

    Raises:
        OSError: naming the path.
    """
    import tempfile

    p = user_path(path, flag).absolute()
    for q in (p, *p.parents):  # a dangling link or a loop: nothing could be written through it
        if q.is_symlink() and not q.exists():
            raise OSError(
                f"{flag} {path}: {q} is a link to {os.readlink(q)}, which does not exist (a "
                "dangling link or a loop); give another path"
            )
    if p.exists() and not (p.is_file() or p.is_dir()):
        raise OSError(f"{flag} {path}: exists and is neither a file nor a folder (a device, FIFO)")
    if p.exists() and not p.is_dir() and not os.access(p, os.W_OK):
        raise PermissionError(f"{flag} {path}: the file exists and is not writable")
    probe = p if p.is_dir() else p.parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise NotADirectoryError(f"{flag} {path}: {probe} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as err:
        raise PermissionError(f"{flag} {path}: cannot write in {probe} ({err.strerror})") from err


def _str_list(text: str) -> list[str]:
    """``Night,Foggy`` → ["Night", "Foggy"]; an empty list (it would mean all) or an empty item
    (``Night,``) is refused."""
    items = [x.strip() for x in text.split(",")]
    if not any(items):
        raise argparse.ArgumentTypeError(f"{text!r} names nothing; give comma-separated names")
    if not all(items):
        raise argparse.ArgumentTypeError(
            f"{text!r} has an empty item; give comma-separated names such as Night,Foggy"
        )
    _no_repeats(items, text)
    return items


def _speeds(text: str) -> tuple[float, ...]:
    """``1,4`` → (1.0, 4.0); ``none`` → () (no streaming board)."""
    if text.strip().lower() == "none":
        return ()
    try:
        speeds = tuple(number(x) for x in text.split(","))
    except ValueError as err:
        msg = f"speeds are numbers like 1,4 (or none), got {text!r}"
        raise argparse.ArgumentTypeError(msg) from err
    b = _bound("speed")
    if not speeds or any(not (math.isfinite(v) and b.lo <= v <= b.hi) for v in speeds):
        raise argparse.ArgumentTypeError(
            f"speeds must lie in {b.lo:g} … {b.hi:g} {b.unit}, got {text!r}"
        )
    _no_repeats(speeds, text)
    return speeds
