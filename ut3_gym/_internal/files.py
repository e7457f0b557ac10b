"""Small shared plumbing: atomic file writes, staged output sets, bounded JSON and TOML reading,
Ray start-up and the repository root."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import tempfile
import tomllib
import zipfile
import zlib
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

ZIP_READ_ERRORS: tuple[type[BaseException], ...] = (
    OSError,
    KeyError,
    EOFError,
    RuntimeError,  # an encrypted member
    NotImplementedError,  # an unknown compression method
    zipfile.BadZipFile,
    zlib.error,  # a corrupt deflate stream
)
"""What opening a malformed zip archive or reading one of its members raises."""


def atomic_write(path: Path, write: Callable[[IO[bytes]], Any], suffix: str = ".tmp") -> None:
    """Write ``path`` via a temporary file in the same folder and an atomic rename, so a crash
    never leaves a half-written file under the final name. A link at ``path`` is replaced (never
    written through); a folder, device or FIFO there is an ``OSError`` (the rename would
    replace a device node)."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        mode = None
    if mode is not None and not (stat.S_ISREG(mode) or stat.S_ISLNK(mode)):
        raise OSError(f"{path} exists and is not a regular file (a folder, device or FIFO)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=suffix)
    try:
        # mkstemp creates 0600; the final file gets the user's umask, as open() would give it,
        # so a cache shared by a group stays readable to the group.
        os.chmod(tmp, 0o666 & ~current_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextmanager
def staged_outputs(folder: Path, names: Sequence[str]) -> Iterator[Path]:
    """Write a set of output files as one unit: the caller writes them into the yielded staging
    folder (inside ``folder``, so every move is a rename); when the block ends without an error,
    each of ``names`` the block wrote replaces the file of that name in ``folder`` and each it
    did not write is removed there (a stale output of an earlier run), ``names[-1]`` last (the
    file that says the set is complete). On an error ``folder`` is left as it was. The staging
    folder is removed either way (and a run killed part-way leaves one that the next run into
    the folder removes); two runs into one folder move their sets one after the other (a lock
    file, ``.staging.lock``, which stays), so the folder holds one run's set whole."""
    import fcntl

    folder.mkdir(parents=True, exist_ok=True)
    _remove_dead_stages(folder)
    stage = Path(tempfile.mkdtemp(prefix=f".staging-{os.getpid()}-", dir=folder))
    try:
        (stage / _STAGE_MARKER).write_text(f"{os.getpid()}\n")
        yield stage
        # Two runs finishing at once into one folder: each moves its whole set under the lock.
        with open(folder / ".staging.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            for name in names:
                if (stage / name).exists():
                    os.replace(stage / name, folder / name)
                elif (folder / name).is_file():
                    (folder / name).unlink()
    finally:
        shutil.rmtree(stage, ignore_errors=True)


_STAGE_MARKER = ".ut3-gym-staging"
"""The file :func:`staged_outputs` writes into each staging folder: only a folder holding it is
ever removed as a stale stage (a user's ``.staging-…`` folder never is)."""


def _remove_dead_stages(folder: Path, pattern: str = ".staging-*-*") -> None:
    """Remove the staging folders that runs killed part-way left in ``folder``: named by
    ``pattern`` with the writer's pid after its last ``-`` but one (``.staging-<pid>-…``, from
    :func:`staged_outputs`) or last (``.<name>.partial-<pid>``, from :func:`staged_folder`),
    marked by the writer, and that process gone. A live run's folder, and any folder without
    the marker, is kept."""
    for stage in folder.glob(pattern):
        staging = pattern.startswith(".staging-")
        pid = stage.name.split("-")[1] if staging else stage.name.rsplit("-", 1)[-1]
        if not (pid.isascii() and pid.isdigit()) or not stage.is_dir() or stage.is_symlink():
            continue
        marker = stage / _STAGE_MARKER
        if marker.is_symlink() or not marker.is_file():  # not one this module made
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(stage, ignore_errors=True)
        except (OSError, OverflowError):  # alive under another user, or no such pid number
            continue


@contextmanager
def staged_folder(out: Path) -> Iterator[Path]:
    """Write a whole folder ``out`` as one unit: the caller fills the yielded sibling
    ``.<name>.partial-<pid>`` (marked, so a run killed part-way leaves one that the next run
    to ``out`` removes); when the block ends without an error it is renamed to ``out``, which
    must be absent or an empty folder. On an error ``out`` is left as it was and the sibling
    removed: no half-written folder ever reads back as a shorter dataset."""
    _remove_dead_stages(out.parent, f".{glob_escape(out.name)}.partial-*")
    stage = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    marker = stage / _STAGE_MARKER
    try:
        marker.write_text(f"{os.getpid()}\n")
        yield stage
        marker.unlink()
        try:
            if out.is_dir() and not out.is_symlink():
                out.rmdir()  # empty (the caller's precheck) unless another run filled it
            stage.rename(out)
        except OSError as err:  # another run wrote ``out`` meanwhile: it is left as it was
            raise FileExistsError(
                f"{out} was written by another run meanwhile ({err.strerror}); it is left as "
                "that run wrote it, and this run's copy is removed"
            ) from err
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def glob_escape(name: str) -> str:
    """``name`` with ``*``, ``?`` and ``[`` taken literally in a :meth:`Path.glob` pattern."""
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


def current_umask() -> int:
    """The process's umask (read from ``/proc`` where it can be, so no thread ever sees a
    changed one; else set and restored)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def die_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """Make this (worker) process exit when ``parent_pid`` is no longer its parent: a pool
    initializer, so workers do not outlive a killed parent (SIGKILL runs no clean-up).

    A daemon thread polls the parent pid every ``poll_s`` seconds; on Linux the kernel is also
    asked to send SIGKILL when the parent exits (``PR_SET_PDEATHSIG``)."""
    import sys
    import threading
    import time

    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


MAX_DATA_FILE = 1 << 20
"""[bytes] Largest TOML or JSON file the package reads as settings (task, entry, manifest)."""


def read_small(path: str | Path, max_bytes: int = MAX_DATA_FILE) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``, checked before reading (a FIFO
    would block, ``/dev/zero`` never ends): a ``ValueError`` naming the file otherwise."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as err:
        raise FileNotFoundError(f"{p} cannot be read: {err.strerror or err}") from err
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{p} is not a regular file")
    if st.st_size > max_bytes:
        raise ValueError(f"{p} is {st.st_size} bytes; at most {max_bytes} are read")
    with open(p, "rb") as f:
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise ValueError(f"{p} holds more than {max_bytes} bytes")
    return data


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file (a regular file of ≤ 1 MiB, UTF-8) as a dict; a malformed one is a
    ``ValueError`` naming the file and, through tomllib's message, the line and column."""
    data = read_small(path)
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not UTF-8 text (byte {err.start})") from err
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: not valid TOML: {err}") from err
    except RecursionError as err:
        raise ValueError(f"{path}: nests too deeply to read") from err
    except ValueError as err:  # Python's own limit on an integer's digits (4300)
        raise ValueError(
            f"{path}: an integer too long to read ({str(err).split(';')[0]})"
        ) from None


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object as a dict; a ``ValueError`` when it names a key twice."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"the key {key!r} appears twice in one object; give it once")
        out[key] = value
    return out


JSON_INT_DIGITS = 30
"""[digits] The longest integer a JSON file of the project may hold (every count, seed and size
it names has ≤ 20; Python refuses more than 4300 with advice about its own settings: a TOML
file's integers stop there, named so)."""


def json_int(text: str) -> int:
    """A JSON integer's text as an int; ``ValueError`` when longer than :data:`JSON_INT_DIGITS`
    (``json.loads(…, parse_int=json_int)``)."""
    if len(text.lstrip("-")) > JSON_INT_DIGITS:
        raise ValueError(
            f"an integer of {len(text.lstrip('-'))} digits; valid: at most {JSON_INT_DIGITS}"
        )
    return int(text)


def read_json(path: str | Path) -> Any:
    """A JSON file (a regular file of ≤ 1 MiB, UTF-8: a manifest or a device profile) as
    Python data; a ``ValueError`` naming the file when it is too large, not UTF-8, not valid
    JSON, nested too deeply to read or names a key twice in one object (JSON would keep the
    last silently) (``FileNotFoundError`` when it is missing)."""
    data = read_small(path)
    try:
        return json.loads(data.decode("utf-8"), object_pairs_hook=_unique_keys, parse_int=json_int)
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not UTF-8 text (byte {err.start})") from err
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON (truncated?): {err}") from err
    except ValueError as err:  # a key twice (_unique_keys), an integer too long (json_int)
        raise ValueError(f"{path}: {err}") from err
    except RecursionError as err:
        raise ValueError(f"{path}: nests too deeply to read") from err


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
