"""The one manifest format: every shipped or cached artifact (checkpoint, tables, SB3 models,
the trained scheduler, board traces) has ``<name>.json`` beside it with the artifact's sha256
and what produced it, written atomically after the artifact (no manifest ⇒ an interrupted
write ⇒ rebuilt), and read back with one error naming the file and the rebuild command.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from ut3_gym._internal.files import atomic_write, read_json, sha256_file


def manifest_path(path: Path) -> Path:
    """Where the manifest of ``path`` lives: beside it, ``.json``."""
    return Path(path).with_suffix(".json")


def write_manifest(
    path: Path, fields: dict[str, Any], indent: int = 2, suffix: str = ".tmp"
) -> dict[str, Any]:
    """Write the manifest of ``path`` (already written): ``fields`` and the file's ``sha256``,
    sorted keys, atomically; returns what was written."""
    full = {**fields, "sha256": sha256_file(path)}
    text = json.dumps(full, indent=indent, sort_keys=True) + "\n"
    atomic_write(manifest_path(path), lambda f: f.write(text.encode()), suffix)
    return full


def read_manifest(path: Path, error: type[Exception], hint: str = "") -> dict[str, Any]:
    """The manifest of ``path`` as a dict; ``error`` (naming the manifest and ``hint``, e.g.
    the rebuild command) when it is missing, unreadable or not a JSON object."""
    mpath = manifest_path(path)
    tail = f"; {hint}" if hint else ""
    try:
        data = read_json(mpath)
    except FileNotFoundError as err:
        raise error(
            f"{path} has no manifest {mpath.name} (its sha256 cannot be checked){tail}"
        ) from err
    except (OSError, ValueError) as err:
        raise error(f"manifest {mpath} is unreadable ({err}){tail}") from err
    if not isinstance(data, dict):
        raise error(f"manifest {mpath} is not a JSON object{tail}")
    return data


_REBUILD = re.compile(r"ut3-gym [A-Za-z0-9_./=,:+ -]{1,400}")
"""What a manifest's ``rebuild`` text may be to be shown: one ``ut3-gym`` command line."""


def rebuild_hint(text: object, default: str) -> str:
    """A manifest's ``rebuild`` command when it is one plain ``ut3-gym …`` line, else
    ``default``: an error message never asks a user to run what a file says (``curl … | sh``)."""
    return text if isinstance(text, str) and _REBUILD.fullmatch(text) else default
