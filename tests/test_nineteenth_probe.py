"""What the nineteenth independent probe found, each now a rule (docs/RELIABILITY.md, *Rules
added after the nineteenth probe*)."""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from ut3_gym.cli.app import main
from ut3_gym.replay import storage, tables

SHIPPED = tables.SHIPPED_TABLES / "Night" / "100-20.npy"


def _cells() -> np.ndarray:
    return np.asarray(tables.load_table(SHIPPED).data)


def _crafted(root: Path, write: Callable[[Path], Any], fix_sha: bool = True) -> Path:
    """``root``/Night/100-20: the shipped manifest over a cells file ``write`` makes, the
    manifest's sha256 set to the file's (what a crafted file can always do)."""
    d = root / "Night"
    d.mkdir(parents=True, exist_ok=True)
    shutil.copy(SHIPPED.with_suffix(".json"), d)
    path = d / SHIPPED.name
    write(path)
    if fix_sha and path.is_file():
        m = json.loads(path.with_suffix(".json").read_text())
        m["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
        path.with_suffix(".json").write_text(json.dumps(m))
    tables._OPENED.clear()
    return path


def _reset(root: Path, backend: str = "auto") -> Any:
    env = gym.make("UT3Stream-Night-v0", tables=str(root), backend=backend)
    return env.reset(options={"stream_seed": 100})


# -- the nineteenth probe: tables and paths -----------------------------------------------------

_WRITES: dict[str, Callable[[Path], Any]] = {
    "complex": lambda p: np.save(p, _cells().astype(np.complex64)),
    "npz": lambda p: np.savez(p.open("wb"), _cells()),
    "empty": lambda p: p.write_bytes(b""),
    "object": lambda p: np.save(p, _cells().astype(object), allow_pickle=True),
    "bad header": lambda p: p.write_bytes(b"\x93NUMPY\x01\x00garbage"),
    "pickle": lambda p: p.write_bytes(pickle.dumps(_cells())),
    "bool": lambda p: np.save(p, _cells().astype(bool)),
    "int8": lambda p: np.save(p, np.nan_to_num(_cells()).astype(np.int8)),
    "float64": lambda p: np.save(p, _cells().astype(np.float64)),
    "float16": lambda p: np.save(p, _cells().astype(np.float16)),
    "big-endian": lambda p: np.save(p, _cells().astype(">f4")),
    "fortran": lambda p: np.save(p, np.asfortranarray(_cells())),
    "float32 under a packed manifest": lambda p: np.save(p, _cells()),
}


@pytest.mark.parametrize("name", list(_WRITES))
def test_a_table_file_of_another_storage_is_one_line_naming_it(tmp_path: Path, name: str) -> None:
    """Cells of another dtype, shape or container, with a manifest whose sha256 matches, gave
    numpy's or Python's own exceptions (``EOFError``, ``AttributeError``, a pickle hint), or
    were replayed (bool abs_rel is 1.0): the manifest's storage is the only one read."""
    path = _crafted(tmp_path, _WRITES[name])
    for backend in ("auto", "table"):
        with pytest.raises(tables.TableError, match=r"100-20\.npy .*ut3-gym tabulate") as err:
            _reset(tmp_path, backend)
        assert str(path) in str(err.value)


def test_the_size_is_checked_before_the_file_is_hashed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An 8 GB file under a table's manifest was hashed whole (16 s; minutes for more) before
    it was called truncated: its size follows from its header and the key's row count."""
    path = _crafted(tmp_path, lambda p: p.write_bytes(SHIPPED.read_bytes() + b"\0"))

    def never(path: Path) -> str:
        raise AssertionError("hashed before its size was checked")

    monkeypatch.setattr(storage, "sha256_file", never)
    with pytest.raises(tables.TableError, match=r"truncated or corrupted \(\d+ bytes, where"):
        _reset(tmp_path)
    with path.open("r+b") as f:  # a sparse tail of 1 GB: refused as fast
        f.truncate(1 << 30)
    with pytest.raises(tables.TableError, match=r"truncated or corrupted \(1073741824 bytes"):
        _reset(tmp_path)


@pytest.mark.parametrize("kind", ["missing", "a folder", "a device"])
def test_a_table_file_that_is_not_one_is_named_for_what_it_is(tmp_path: Path, kind: str) -> None:
    """A missing cells file, a folder or a link to /dev/null was "truncated or corrupted
    (sha256 missing…)"."""
    make = {
        "missing": lambda p: None,
        "a folder": lambda p: p.mkdir(),
        "a device": lambda p: p.symlink_to(os.devnull),
    }[kind]
    _crafted(tmp_path, make, fix_sha=False)
    with pytest.raises(tables.TableError, match=rf"100-20\.npy is {kind}"):
        _reset(tmp_path)


def test_a_broken_table_of_a_users_folder_is_not_told_to_rebuild_the_shipped_one(
    tmp_path: Path,
) -> None:
    """A corrupted table in ``tables=DIR`` (train split, ``auto``) got the right hint, then
    advice to rebuild the shipped folder, whose valid table tabulate would skip."""
    data = bytearray(SHIPPED.read_bytes())
    data[-1] ^= 1
    _crafted(tmp_path, lambda p: p.write_bytes(bytes(data)), fix_sha=False)
    with pytest.raises(tables.TableError) as err:
        _reset(tmp_path)
    assert f"--out {tmp_path}" in str(err.value)
    assert "ship with the package" not in str(err.value)


def test_tabulate_refuses_a_task_folder_that_is_a_file_before_any_work(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--out O`` where ``O/Night`` is a user's file computed the whole table, then failed
    with ``Not a directory``."""
    from ut3_gym.replay import tabulate as tab

    monkeypatch.setattr(tab, "run_jobs", lambda *a, **k: pytest.fail("work started"))
    (tmp_path / "Night").write_text("user")
    with pytest.raises(NotADirectoryError, match=r"Night is a file; tabulate writes Night"):
        tab.tabulate("Night", [100], 2, tmp_path, progress=False)
    assert (tmp_path / "Night").read_text() == "user"
    file = tmp_path / "f"
    file.write_text("user")
    with pytest.raises(NotADirectoryError, match=r"f is a file"):
        tab.tabulate("Night", [100], 2, file, progress=False)


def test_tabulate_never_replaces_another_configurations_table(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A table of another checkpoint was counted stale and recomputed over, without notice
    (also in the cache: ``tabulate --split val --checkpoint mine.pt`` replaced the default
    network's val tables)."""
    from ut3_gym.replay import tabulate as tab

    monkeypatch.setattr(tab, "run_jobs", lambda *a, **k: pytest.fail("work started"))
    path = _crafted(tmp_path, lambda p: shutil.copy(SHIPPED, p))
    m = json.loads(path.with_suffix(".json").read_text())
    m["key"]["weights_sha256"] = "0" * 64
    path.with_suffix(".json").write_text(json.dumps(m))
    before = path.with_suffix(".json").read_bytes()
    with pytest.raises(FileExistsError, match=r"another network's weights.*another --out"):
        tab.tabulate("Night", [100], 20, tmp_path, progress=False)
    assert path.with_suffix(".json").read_bytes() == before


def test_a_checkpoint_or_trace_folder_is_named_for_what_it_is(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--checkpoint /dev/null`` "does not exist"; a FIFO as ``--traces`` "is a file"."""
    argv = ["tabulate", "--task", "Night", "--split", "train", "--seeds", "100", "--length", "2"]
    assert main([*argv, "--checkpoint", os.devnull, "--out", str(tmp_path / "o")]) == 2
    assert f"--checkpoint {os.devnull} is a device" in capsys.readouterr().err
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    assert main(["eval-source", "--checkpoint", str(fifo)]) == 2
    assert "is a FIFO, not a checkpoint file" in capsys.readouterr().err
    argv = ["leaderboard", "--tasks", "Night", "--speeds", "none", "--traces", str(fifo)]
    assert main([*argv, "--out", str(tmp_path / "b")]) == 2
    assert f"--traces {fifo} is a FIFO; the trace cache is a folder" in capsys.readouterr().err


def test_a_tilde_in_the_environment_is_the_home_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``UT3_GYM_CACHE='~/c'`` (quoted, so the shell left it) made a folder named ``~`` in
    each working directory; ``$UT3_GYM_TABLES`` and ``$UT3_GYM_ENVS`` were read the same."""
    from ut3_gym._internal.paths import cache_dir
    from ut3_gym.tasks import catalog

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("UT3_GYM_CACHE", "~/c")
    monkeypatch.setenv("UT3_GYM_TABLES", "~/t")
    monkeypatch.setenv("UT3_GYM_ENVS", "~/e")
    assert cache_dir() == tmp_path / "c"
    assert tables.search_dirs()[:2] == [tmp_path / "t", tmp_path / "c" / "tables"]
    assert catalog._extra_dirs() == [str(tmp_path / "e")]
    monkeypatch.setenv("UT3_GYM_CACHE", "~nosuchuser19/c")
    with pytest.raises(ValueError, match=r"\$UT3_GYM_CACHE.*names no user"):
        cache_dir()
    assert str(cache_dir(check=False)) == "~nosuchuser19/c"  # read-only lookups never raise
