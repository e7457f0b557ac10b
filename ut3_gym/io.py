"""Small shared plumbing: atomic file writes and Ray start-up."""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def atomic_write(path: Path, write: Callable[[IO[bytes]], Any], suffix: str = ".tmp") -> None:
    """Write ``path`` via a temporary file in the same folder and an atomic rename, so a crash
    never leaves a half-written file under the final name."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=suffix)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def ray_module() -> Any:
    """Ray, initialized: an existing cluster via ``RAY_ADDRESS``, else a local instance bound to
    loopback only. Raises ``ValueError`` naming the extra when Ray is not installed."""
    try:
        import ray
    except ImportError as err:
        raise ValueError('engine "ray" needs Ray: pip install "ut3-gym[ray]"') from err
    if not ray.is_initialized():
        if os.environ.get("RAY_ADDRESS"):
            ray.init()
        else:
            ray.init(include_dashboard=False, _node_ip_address="127.0.0.1")
    return ray
