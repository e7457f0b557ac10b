"""Where things live: the package's own files, a checkout's folders and the user's cache.
Every other module takes its roots from here.

An installed wheel has no checkout: :data:`REPOSITORY` then names the folder that encloses the
package, and the checkout-only paths (``leaderboard/``, ``.git``) do not exist there.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1]
"""The ``ut3_gym`` package folder."""
REPOSITORY = PACKAGE.parent
"""A checkout's root (``envs/``, ``policies/``, ``leaderboard/`` beside the package)."""
SHIPPED_TABLES = PACKAGE / "data" / "tables"
"""The replay tables that ship with the package (the test split and the train split)."""
PROFILES_DIR = PACKAGE / "profiles"
"""The shipped device cost profiles (``<name>.json``)."""
ASSETS = PACKAGE / "model" / "assets"
"""The shipped source checkpoint and its manifest."""
SHIPPED_TRACES = REPOSITORY / "leaderboard" / "traces"
"""A checkout's board trace cache (live traces, the streaming oracle's decisions)."""


def data_dir(name: str) -> Path:
    """The folder holding the shipped ``name`` files (``envs`` or ``policies``): the wheel's
    ``ut3_gym/_data/<name>``, else the checkout's ``<name>/``."""
    packaged = PACKAGE / "_data" / name
    return packaged if packaged.is_dir() else REPOSITORY / name


def cache_dir(check: bool = True) -> Path:
    """Root of the on-disk cache: ``$UT3_GYM_CACHE``, else ``$XDG_CACHE_HOME/ut3_gym``, else
    ``~/.cache/ut3_gym``.

    A leading ``~`` is expanded. With ``check``, a root that exists but is no folder (a file, a
    FIFO, a dangling link or a link loop) is a ``ValueError`` naming the variable it came from,
    before anything is read or written under it; a root that does not exist yet is created
    when first written.
    """
    env = os.environ.get("UT3_GYM_CACHE")
    xdg = os.environ.get("XDG_CACHE_HOME")
    if env:
        root, source = Path(env), "$UT3_GYM_CACHE"
    else:
        root = (Path(xdg) if xdg else Path.home() / ".cache") / "ut3_gym"
        source = "$XDG_CACHE_HOME/ut3_gym" if xdg else "the default cache ~/.cache/ut3_gym"
    try:  # a `~` the shell left as typed (a quoted value) is the home folder, as in every flag
        root = user_path(root, source)
    except ValueError:
        if check:
            raise
    if check and os.path.lexists(root) and not root.is_dir():
        what = "a link that leads to no folder" if root.is_symlink() else "not a folder"
        raise ValueError(
            f"{source} = {root} is {what}; point UT3_GYM_CACHE at a folder (or a path that "
            "does not exist yet)"
        )
    return root


def user_path(value: str | os.PathLike[str], what: str = "path", resolve: bool = False) -> Path:
    """``value`` with ``~`` expanded (and, with ``resolve``, made absolute through its links):
    a ``~user`` naming no user, or a link loop, is a ``ValueError`` naming ``what`` and the
    value (Python raises a bare ``RuntimeError`` for both)."""
    try:
        path = Path(value).expanduser()
    except RuntimeError as err:  # "Could not determine home directory."
        user = str(value).split("/", 1)[0]
        raise ValueError(f"{what} {value}: {user} names no user's home folder here") from err
    if not resolve:
        return path
    try:
        return path.resolve()
    except (RuntimeError, OSError) as err:  # a link loop (OSError from Python 3.13)
        raise ValueError(f"{what} {value} leads through a link loop ({err})") from err


def path_kind(path: str | os.PathLike[str]) -> str:
    """What is at ``path``, for a message: ``"a file"``, ``"a folder"``, ``"missing"``,
    ``"a link that leads to nothing"`` (dangling, or a loop), ``"a FIFO"``, ``"a device"``,
    ``"a socket"``; never raises."""
    try:
        if not os.path.lexists(path):
            return "missing"
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return "a link that leads to nothing (dangling, or a loop)"
    for test, what in (
        (stat.S_ISREG, "a file"),
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a device"),
        (stat.S_ISBLK, "a device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return what
    return "neither file nor folder"
