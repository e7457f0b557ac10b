"""What the nineteenth independent probe found, each now a rule (docs/RELIABILITY.md, *Rules
added after the nineteenth probe*)."""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import re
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


def _crafted(
    root: Path, write: Callable[[Path], Any], fix_sha: bool = True, dtype: str = "packed"
) -> Path:
    """``root``/Night/100-20: the shipped manifest (its storage set to ``dtype``) over a cells
    file ``write`` makes, the manifest's sha256 set to the file's (what a crafted file can
    always do)."""
    d = root / "Night"
    d.mkdir(parents=True, exist_ok=True)
    shutil.copy(SHIPPED.with_suffix(".json"), d)
    path = d / SHIPPED.name
    write(path)
    m = json.loads(path.with_suffix(".json").read_text())
    m["dtype"] = dtype
    if fix_sha and path.is_file():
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


# -- the nineteenth probe: SB3 models and train-scheduler --------------------------------------

PPO_ZIP = Path(__file__).resolve().parents[1] / "policies" / "sb3_ppo.zip"


def _zip(
    out: Path,
    data: Callable[[dict[str, Any]], Any] | None = None,
    members: Callable[[dict[str, bytes]], Any] | None = None,
    weights: Callable[[dict[str, Any]], Any] | None = None,
) -> Path:
    """The shipped PPO zip with its ``data`` JSON, its members or its ``policy.pth`` state
    dict edited in place; no manifest beside it (a user's own model)."""
    import io
    import zipfile

    import torch

    with zipfile.ZipFile(PPO_ZIP) as z:
        mem = {n: z.read(n) for n in z.namelist()}
    d = json.loads(mem["data"])
    if data is not None:
        data(d)
    mem["data"] = json.dumps(d).encode()
    if weights is not None:
        sd = torch.load(io.BytesIO(mem["policy.pth"]), weights_only=True)
        weights(sd)
        buf = io.BytesIO()
        torch.save(sd, buf)
        mem["policy.pth"] = buf.getvalue()
    if members is not None:
        members(mem)
    out.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as o:
        for name, blob in mem.items():
            o.writestr(name, blob)
    return out


def _sb3(path: Path, algo: str = "ppo") -> Any:
    from ut3_gym.agents.registry import make_policy

    return make_policy("sb3", path=str(path), algo=algo)


def _deflated(blob: bytes) -> bytes:
    """A torch.save zip rewritten with its records deflated (torch.save stores them)."""
    import io
    import zipfile

    src = zipfile.ZipFile(io.BytesIO(blob))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as o:
        for info in src.infolist():
            o.writestr(info.filename, src.read(info.filename))
    return out.getvalue()


def test_a_compressed_tensor_record_or_an_unknown_member_is_refused_before_loading(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A 132 kB zip whose ``pytorch_variables.pth`` deflated a 4.8 GB record, and a 17.6 MB zip
    of twenty extra ``*.pth`` members, each took the process past 4 GB before a refusal."""
    from ut3_gym.agents.sb3 import members
    from ut3_gym.agents.sb3.refs import MalformedModelError, UnsafeModelError

    def deflate(mem: dict[str, bytes]) -> None:
        mem["pytorch_variables.pth"] = _deflated(mem["pytorch_variables.pth"])

    with pytest.raises(MalformedModelError, match=r"pytorch_variables\.pth holds compressed"):
        _sb3(_zip(tmp_path / "a.zip", members=deflate))
    with pytest.raises(MalformedModelError, match=r"\['extra0\.pth'\] are no members SB3 saves"):
        _sb3(_zip(tmp_path / "b.zip", members=lambda m: m.update({"extra0.pth": b"x"})))
    with pytest.raises(MalformedModelError, match=r"policy\.pth is not in torch\.save's zip"):
        _sb3(_zip(tmp_path / "c.zip", members=lambda m: m.update({"policy.pth": b"\x80\x04N."})))
    monkeypatch.setattr(members, "PTH_TOTAL_MAX_BYTES", 1000)
    with pytest.raises(UnsafeModelError, match=r"\*\.pth members declare \d+ bytes; at most 1000"):
        _sb3(_zip(tmp_path / "d.zip"))


def test_a_model_observing_what_no_env_gives_is_refused_when_its_entry_is_read(
    tmp_path: Path,
) -> None:
    """A model of 1 observation field played 16 episodes, then an ``IndexError``; a 2-D one 11,
    then numpy's matmul error; a 9-field one played the streaming env's 10 fields silently."""
    import torch

    from ut3_gym._internal.schema import SchemaError
    from ut3_gym.leaderboard.entries import load_entry

    def box(n: int) -> Callable[[dict[str, Any]], Any]:
        def edit(d: dict[str, Any]) -> None:
            d["observation_space"].update(
                _shape=f"({n},)",
                low=f"[{' '.join(['-100.'] * n)}]",
                high=f"[{' '.join(['100.'] * n)}]",
            )

        return edit

    def fields(n: int) -> Callable[[dict[str, Any]], Any]:
        def edit(sd: dict[str, Any]) -> None:
            for k, w in list(sd.items()):
                if w.ndim == 2 and w.shape[1] == 8:
                    sd[k] = torch.cat([w, torch.zeros(w.shape[0], 1)], 1) if n == 9 else w[:, :n]

        return edit

    def entry(folder: Path, protocols: list[str]) -> Path:
        (folder / "e.toml").write_text(
            'name = "x"\npolicy = "sb3"\ndescription = "x"\n'
            f"protocols = {json.dumps(protocols)}\n"
            'params = [{ path = "m.zip", algo = "ppo" }]\n'
        )
        return folder / "e.toml"

    one = _zip(tmp_path / "one" / "m.zip", box(1), weights=fields(1))
    with pytest.raises(
        SchemaError,
        match=r"e\.toml: params\[0\]: .*1 observation fields\); protocol 'lambda' observes 8",
    ):
        load_entry(entry(one.parent, ["lambda"]))
    nine = _zip(tmp_path / "nine" / "m.zip", box(9), weights=fields(9))
    with pytest.raises(SchemaError, match=r"protocol 'streaming' observes 10"):
        load_entry(entry(nine.parent, ["streaming"]))
    assert load_entry(entry(nine.parent, ["budget"])).settings  # the budget env's 9 fields
    env = gym.make("UT3StreamRT-Clear-v0", split="test")
    with pytest.raises(ValueError, match=r"UT3StreamRTEnv\) observes 10"):
        _sb3(nine).reset(env)
    flat = _zip(tmp_path / "flat.zip", lambda d: d["observation_space"].update(_shape="(2, 4)"))
    with pytest.raises(
        ValueError, match=r"observes a Box of shape \(2, 4\); .*1-D Boxes of \[8, 9, 10\] fields"
    ):
        _sb3(flat)


def test_non_finite_weights_are_refused(tmp_path: Path) -> None:
    """A network of NaN weights played action 0 everywhere and was ranked (score 0.000)."""
    from ut3_gym.agents.sb3.refs import MalformedModelError

    def nan(sd: dict[str, Any]) -> None:
        for k in sd:
            if k.startswith("action_net"):
                sd[k] = sd[k] * float("nan")

    path = _zip(tmp_path / "m.zip", weights=nan)
    with pytest.raises(MalformedModelError, match=r"weights \['action_net.*NaN or infinite"):
        _sb3(path)
    from ut3_gym.agents.sb3.load import load_sb3

    with pytest.raises(MalformedModelError, match="NaN or infinite"):
        load_sb3(path, "ppo", trusted=True)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ({"low": "[nan nan nan 0. -200. 0. 0. 0.]"}, r"bounds low = .*no NaN, low ≤ high"),
        (
            {"low": "[9. 9. 9. 9. 9. 9. 9. 9.]", "high": "[0. 0. 0. 0. 0. 0. 0. 0.]"},
            "bounds .*low ≤ high",
        ),
        (
            {"_shape": "(0,)", "low": "[]", "high": "[]"},
            r"shape \(0,\); valid: a list of sides ≥ 1",
        ),
    ],
)
def test_a_malformed_space_is_named_not_called_unpickling(
    tmp_path: Path, edit: dict[str, str], message: str
) -> None:
    """NaN or crossed bounds were "needs unpickling … set `trusted = true`" (advice to trust
    the file); a shape (0,) was "AssertionError: AssertionError"."""
    from ut3_gym.agents.sb3.refs import MalformedModelError

    path = _zip(tmp_path / "m.zip", lambda d: d["observation_space"].update(edit))
    with pytest.raises(MalformedModelError, match=rf"m\.zip: observation_space: {message}") as err:
        _sb3(path)
    assert "unpickling" not in str(err.value)


def test_a_zip_of_another_algorithm_is_refused_by_its_settings(tmp_path: Path) -> None:
    """The PPO zip played as ``algo = "a2c"`` (its PPO-only settings unchecked) and would have
    been ranked as A2C."""
    from ut3_gym.agents.sb3.refs import WrongAlgorithmError

    path = _zip(tmp_path / "m.zip")
    with pytest.raises(
        WrongAlgorithmError, match=r"'n_epochs'.*settings of ppo.*set algo to 'ppo'"
    ):
        _sb3(path, "a2c")
    assert _sb3(path, "ppo") is not None


def test_train_scheduler_refuses_what_ppo_asserts_and_writes_names_it_can_read(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``batch_size=1`` and a rollout of 1 were SB3's ``AssertionError`` tracebacks after the
    tabulation; a ``--out`` with a space or a quote gave a rebuild command that did not parse
    and an entry the board refused as TOML; a DQN manifest recorded PPO's settings."""
    import shlex
    import tomllib

    from ut3_gym._internal.schema import SchemaError
    from ut3_gym.agents.sb3.config import (
        SchedulerConfig,
        rebuild_command,
        scheduler_entry,
        used_settings,
    )

    with pytest.raises(SchemaError, match=r"batch_size ≥ 2 .*got 2 and 1"):
        SchedulerConfig(timesteps=2, n_steps=2, n_envs=1, batch_size=1)
    with pytest.raises(SchemaError, match=r"n_steps × n_envs ≥ 2 .*got 1 and"):
        SchedulerConfig(timesteps=1, n_steps=1, n_envs=1)
    argv = ["train-scheduler", "--timesteps", "2", "--set", "n_steps=2", "--set", "n_envs=1"]
    assert main([*argv, "--set", "batch_size=1", "--out", str(tmp_path / "b.zip")]) == 2
    assert "batch_size ≥ 2" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
    cfg = SchedulerConfig(ent_coef=0.02)
    out = tmp_path / "sp ace" / 'q"x.zip'
    words = shlex.split(rebuild_command(cfg, out))
    assert words[words.index("--out") + 1] == str(out)
    entry = tomllib.loads(scheduler_entry(cfg, out))
    assert entry["params"][0]["path"] == out.name
    assert str(out) in shlex.split(entry["description"].split("`")[1])
    dqn = used_settings(SchedulerConfig(algo="dqn", timesteps=2001))
    assert "n_steps" not in dqn and "ent_coef" not in dqn and dqn["batch_size"] == 1024
    assert used_settings(SchedulerConfig())["n_steps"] == 2048


# -- the twentieth probe: tables and SB3 again ---------------------------------------------------


def test_a_header_length_past_the_bound_is_refused_before_it_is_read(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A header-length field of 2 GB made numpy read (and decode) 4 GB before its own 10 000-byte
    check; a padded header past it gave numpy's three-line advice to trust the file."""
    import struct

    def huge(p: Path) -> None:
        with p.open("wb") as f:
            f.write(b"\x93NUMPY\x02\x00" + struct.pack("<I", 2_000_000_000))
            f.truncate(2_000_000_012)  # sparse

    def never(*a: Any, **k: Any) -> Any:
        raise AssertionError("the header was read")

    monkeypatch.setattr(np.lib.format, "read_array_header_2_0", never)
    _crafted(tmp_path / "a", huge, fix_sha=False)
    with pytest.raises(tables.TableError, match=r"a header of 2000000000 bytes \(at most 10000"):
        _reset(tmp_path / "a")
    monkeypatch.undo()

    def padded(p: Path) -> None:
        header = "{'descr': '<f4', 'fortran_order': False, 'shape': (1070, 26), }"
        header += " " * (12_000 - len(header)) + "\n"
        p.write_bytes(b"\x93NUMPY\x02\x00" + struct.pack("<I", len(header)) + header.encode())

    _crafted(tmp_path / "b", padded, dtype="float32")
    with pytest.raises(tables.TableError, match=r"a header of 12001 bytes") as err:
        _reset(tmp_path / "b")
    assert "\n" not in str(err.value) and "allow_pickle" not in str(err.value)


_EDITS: dict[str, Callable[[np.ndarray], Any]] = {
    "a lag inside the stream NaN": lambda c: c.__setitem__((slice(None), slice(10, 18)), np.nan),
    "a fraction above 1": lambda c: c.__setitem__((slice(None), 4), 1e30),
    "a metric NaN where the frame has ground truth": lambda c: c.__setitem__((5, 2), np.nan),
    "a lag past the end scored": lambda c: c.__setitem__((19, 17), 0.5),
}


@pytest.mark.parametrize("name", list(_EDITS))
def test_cells_scored_where_nothing_is_scored_or_out_of_range_are_refused(
    tmp_path: Path, name: str
) -> None:
    """NaN lags inside the stream were scored as "no ground truth" (return −2.2 → −0.7), and
    fractions of 1e30 in float32 storage gave a return of 1.2e31."""
    cells = _cells()
    _crafted(tmp_path / "ok", lambda p: np.save(p, cells), dtype="float32")
    _reset(tmp_path / "ok")  # the shipped cells as float32: sound
    edited = cells.copy()
    _EDITS[name](edited)
    _crafted(tmp_path / "bad", lambda p: np.save(p, edited), dtype="float32")
    with pytest.raises(tables.TableError, match="which no tabulation writes"):
        _reset(tmp_path / "bad")


def test_a_manifest_that_is_no_file_is_named(tmp_path: Path) -> None:
    """A manifest linked to /dev/zero was taken for "no manifest": the folder was passed over
    and the shipped table replayed."""
    path = _crafted(tmp_path, lambda p: shutil.copy(SHIPPED, p))
    path.with_suffix(".json").unlink()
    path.with_suffix(".json").symlink_to("/dev/zero")
    with pytest.raises(tables.TableError, match=r"no readable manifest .*not a regular file"):
        _reset(tmp_path, "table")


def test_rebuild_hints_quote_their_paths(tmp_path: Path) -> None:
    """A tables folder with a space gave a rebuild command that did not paste."""
    import shlex

    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.replay.tabulate import tabulated_ttt
    from ut3_gym.tasks import get_task

    spec = get_task("Night")
    key = tables.table_key(spec, 100, 20, source_model(), tabulated_ttt(spec))
    folder = tmp_path / "my tables" / 'q"x'
    words = shlex.split(key.rebuild_command(folder))
    assert words[words.index("--out") + 1] == str(folder)


def test_pytorch_variables_of_names_sb3_never_saves_are_refused(tmp_path: Path) -> None:
    """``pytorch_variables.pth`` holding ``policy.action_net.weight`` reshaped a weight on load
    (SB3 sets every name onto the model); play failed at the first act with numpy's error."""
    import io

    import torch

    from ut3_gym.agents.sb3.refs import MalformedModelError

    buf = io.BytesIO()
    torch.save({"policy.action_net.weight": torch.zeros(3, 64)}, buf)
    path = _zip(
        tmp_path / "m.zip", members=lambda m: m.__setitem__("pytorch_variables.pth", buf.getvalue())
    )
    with pytest.raises(MalformedModelError, match=r"holds \['policy\.action_net\.weight'\]"):
        _sb3(path)


# -- the twentieth probe: the clock envs and the other commands ----------------------------------


def test_a_users_file_beside_an_existing_output_is_never_replaced(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``ttt-curve --out c.csv`` over a user's ``c.csv`` and ``c.png`` replaced both: an existing
    ``--out`` was taken for the command's own earlier output."""
    from ut3_gym.cli.precheck import _ours
    from ut3_gym.ttt.curves import COLUMNS

    (tmp_path / "c.csv").write_text("mine\n")
    (tmp_path / "c.png").write_text("mine\n")
    argv = ["ttt-curve", "--seeds", "0", "--length", "2", "--ks", "0"]
    assert main([*argv, "--out", str(tmp_path / "c.csv")]) == 2
    assert "also writes" in capsys.readouterr().err
    assert (tmp_path / "c.csv").read_text() == (tmp_path / "c.png").read_text() == "mine\n"
    (tmp_path / "c.csv").write_text(",".join(COLUMNS) + "\n")  # a curve and its plot: a rerun
    assert not _ours("ttt-curve", tmp_path / "c.csv", tmp_path / "c.png")
    from ut3_gym._internal.plotting import pyplot, save_png

    with pytest.raises(FileExistsError, match="no ut3-gym command wrote it"):
        save_png(pyplot().figure(), tmp_path / "c.png")  # the user's: never replaced
    (tmp_path / "c.png").unlink()
    save_png(pyplot().figure(), tmp_path / "c.png")  # a PNG the project wrote
    assert _ours("ttt-curve", tmp_path / "c.csv", tmp_path / "c.png")
    (tmp_path / "m.pt").write_bytes(b"x")
    (tmp_path / "m.json").write_text('{"settings": 1}')
    assert main(["pretrain", "--steps", "1", "--out", str(tmp_path / "m.pt")]) == 2
    assert "also writes" in capsys.readouterr().err
    (tmp_path / "m.json").write_text('{"kind": "ut3-gym source checkpoint"}')
    assert _ours("pretrain", tmp_path / "m.pt", tmp_path / "m.json")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["pretrain", "--streams", "1000", "--steps", "1"],
            r"--streams\) = 1000 with .*n_streams ≤ 960",
        ),
        (["pretrain", "--calibrate-only", "--steps", "5", "--seed", "7"], "--steps, --seed set"),
        (["ttt-curve", "--init", "warm", "--every", "5"], "leave --every out"),
        (["bench", "env", "--task", "Dusty"], "a held-out task has no train split"),
        (["render", "--length", "2", "--frames", "64"], "--frames 64: .* at most 2"),
    ],
)
def test_flags_that_would_be_ignored_or_fail_late_are_refused_first(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    """``pretrain --streams 1000`` rendered for minutes, then failed on a field the user never
    set; ``--calibrate-only`` ignored training flags; ``--every`` was ignored under ``--init
    warm``; ``bench env`` of a held-out task ran two benchmarks, then failed; a sheet of 64
    frames of a 2-frame stream was cut silently."""
    out = ["--out", str(tmp_path / ("o.png" if argv[0] == "render" else "o.csv"))]
    out = [] if argv[0] == "bench" else out
    if argv[0] == "pretrain":
        out = ["--out", str(tmp_path / "o.pt")]
    assert main([*argv, *out]) == 2
    import re

    assert re.search(message, capsys.readouterr().err)
    assert not list(tmp_path.iterdir())


def test_bench_frames_are_bounded_as_a_stream_length() -> None:
    """``bench world --frames 1`` rendered a warm-up, then failed naming ``length``."""
    with pytest.raises(SystemExit):
        main(["bench", "world", "--frames", "1"])


def test_the_low_budget_id_says_what_it_sets_and_a_zero_budget_is_empty() -> None:
    """``UT3StreamBudgetLow`` with ``budget_ms`` blamed a ``budget_frames`` the user never gave;
    ``budget_frames=None`` played the 20 % budget; a budget of 0 observed ``budget_left`` 1.0
    at reset, then 0.0."""
    from ut3_gym._internal.schema import SchemaError

    low = "UT3StreamBudgetLow-Night-v0"
    with pytest.raises(ValueError, match=r"UT3StreamBudgetLow id sets budget_frames=0\.05"):
        gym.make(low, split="train", backend="table", budget_ms=100)
    with pytest.raises(SchemaError, match="budget_frames"):
        gym.make(low, split="train", backend="table", budget_frames=None)
    env = gym.make("UT3StreamBudget-Night-v0", split="train", backend="table", budget_ms=0)
    obs, _ = env.reset(seed=0)
    assert obs[-1] == 0.0
    assert env.step(0)[0][-1] == 0.0


# -- the twenty-first probe: profiles, user networks and the Python API ------------------------


def _scaled_profile(tmp_path: Path, factor: float, name: str = "scaled") -> Path:
    from ut3_gym._internal.paths import PROFILES_DIR

    p = json.loads((PROFILES_DIR / "reference-cpu2.json").read_text())
    p.pop("sha256", None)
    p["name"] = name
    p["ms_step"] = {k: v * factor for k, v in p["ms_step"].items()}
    out = tmp_path / f"{name}.json"
    out.write_text(json.dumps(p))
    return out


def test_a_profile_of_huge_costs_never_exhausts_an_oracle(tmp_path: Path) -> None:
    """Costs ×1e4 (within the bounds) asked the budget oracle for 35 GiB, ×1e5 the async
    oracle for 10 GiB: the budget is refused when the episode starts, and the async oracle's
    job horizon stops at the episode's end (exact: such a job never publishes)."""
    profile = str(_scaled_profile(tmp_path, 1e4))
    env = gym.make("UT3StreamBudget-Night-v0", split="test", backend="table", profile=profile)
    with pytest.raises(ValueError, match=r"exact oracle needs [\d.]+ GiB \(at most 1\)"):
        env.reset(options={"stream_seed": 1})
    profile = str(_scaled_profile(tmp_path, 1e5))
    env = gym.make("UT3StreamAsync-Night-v0", split="test", backend="table", profile=profile)
    env.reset(options={"stream_seed": 1})
    assert not env.unwrapped.optimal_actions().any()  # no job publishes: skip is optimal


def test_calibrate_never_replaces_a_file_that_only_mentions_a_profile(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A JSON string holding "ms_step" counted as a profile and was replaced; ``--out myprof``
    wrote a profile ``profile=`` cannot read; a shipped profile's name could be measured anew."""
    notes = tmp_path / "notes.json"
    notes.write_text('"my notes: ms_step values"')
    assert main(["calibrate", "--out", str(notes)]) == 2
    assert "is no device profile" in capsys.readouterr().err
    assert notes.read_text() == '"my notes: ms_step values"'
    assert main(["calibrate", "--out", str(tmp_path / "myprof")]) == 2
    assert "name it *.json" in capsys.readouterr().err
    assert main(["calibrate", "--name", "reference-cpu2", "--out", str(tmp_path / "p.json")]) == 2
    assert "a shipped profile's name" in capsys.readouterr().err
    assert not (tmp_path / "myprof").exists() and not (tmp_path / "p.json").exists()


def test_a_profile_is_named_for_what_it_is_and_never_takes_a_shipped_name(tmp_path: Path) -> None:
    """A profile of other costs named ``reference-cpu2`` was recorded under the shipped one's
    name; a folder given as profile was "unknown"."""
    from ut3_gym.ttt.cost import load_profile

    clash = _scaled_profile(tmp_path, 2.0, "reference-cpu2")
    with pytest.raises(ValueError, match=r"names itself 'reference-cpu2', a shipped profile"):
        load_profile(clash)
    assert load_profile(_scaled_profile(tmp_path, 1.0, "reference-cpu2")).name == "reference-cpu2"
    (tmp_path / "dir.json").mkdir()
    with pytest.raises(ValueError, match=r"dir\.json is a folder, not a profile file"):
        load_profile(tmp_path / "dir.json")
    with pytest.raises(ValueError, match=r"none\.json is missing"):
        load_profile(tmp_path / "none.json")


def _tiny() -> Any:
    import torch

    from tests.model.test_byo_model import TinyNet

    torch.manual_seed(0)
    return TinyNet()


def _depth_as(transform: Callable[[Any, Any], tuple[Any, Any]]) -> Any:
    """A tiny network whose ``predict_depth`` returns ``DepthOutput(*transform(disp, depth))``."""
    from ut3_gym.model.network import DepthOutput

    class Edited(type(_tiny())):  # type: ignore[misc]
        def predict_depth(self, feats: Any) -> Any:
            out = super().predict_depth(feats)
            return DepthOutput(*transform(out.disp, out.depth))

    return Edited()


def test_a_user_network_is_checked_for_what_inference_and_ttt_need() -> None:
    """A float64 network, a tuple from predict_depth, a mask ratio of 0, patch sides that do
    not divide the image, ``norm_pix = "no"`` and a detached depth all passed ``check_model``
    and failed later (mid-episode, at calibration) with torch's own errors."""
    import dataclasses

    from ut3_gym.model.protocol import check_model

    with pytest.raises(TypeError, match=r"holds torch\.float64 on cpu tensors.*float32"):
        check_model(_tiny().double())
    for field, value, message in [
        ("mask_ratio", 0.0, r"mask_ratio = 0\.0; valid: a number in \(0, 1\)"),
        ("mask_patch", 7, r"mask_patch = 7 does not divide the 64×224 image"),
        ("norm_patch", 0, r"norm_patch = 0; valid"),
        ("norm_pix", "no", r"norm_pix = 'no'; valid: true or false"),
    ]:
        net = _tiny()
        net.config = dataclasses.replace(net.config, **{field: value})
        with pytest.raises(TypeError, match=message):
            check_model(net)

    class Tuple(type(_tiny())):  # type: ignore[misc]
        def predict_depth(self, feats: Any) -> Any:
            out = super().predict_depth(feats)
            return (out.disp, out.depth)

    with pytest.raises(TypeError, match=r"predict_depth must return a DepthOutput"):
        check_model(Tuple())

    with pytest.raises(TypeError, match=r"depth does not depend on its parameters"):
        check_model(_depth_as(lambda disp, depth: (disp.detach(), depth.detach())))


def test_source_from_model_and_make_stream_refuse_odd_arguments() -> None:
    """``height=0`` and ``height="64"`` were torch errors, a dict calibration an
    ``AttributeError``; ``make_stream(use_cache="no")`` used the cache."""
    from ut3_gym.model.checkpoint import source_from_model, source_model

    calibration = source_model().calibration
    for value in (0, "64", 64.0, True):
        with pytest.raises(
            ValueError, match=r"height = .*; valid: (a multiple of 32 in 32 … 1024|int)"
        ):
            source_from_model(_tiny(), calibration, height=value)  # type: ignore[arg-type]
    with pytest.raises(
        TypeError, match=r"calibration = \{'mean': 1\}: input should be an instance of Calibration"
    ):
        source_from_model(_tiny(), {"mean": 1})  # type: ignore[arg-type]
    from ut3_gym.world.stream import make_stream

    with pytest.raises(ValueError, match=r"use_cache = 'no': input should be a valid boolean"):
        make_stream("Night", 0, 3, use_cache="no")  # type: ignore[arg-type]


def test_rollout_names_a_predict_that_is_not_sb3s() -> None:
    """A ``predict`` returning a bare action was ``cannot unpack non-iterable int``."""
    import ut3_gym

    class P:
        def predict(self, obs: Any, deterministic: bool = True) -> int:
            return 3

    env = gym.make("UT3Stream-Night-v0", split="test")
    with pytest.raises(TypeError, match=r"P\.predict returned int; SB3's predict returns"):
        ut3_gym.rollout(env, P(), stream_seed=1)


# -- the twenty-first probe: the board, its entries and a user's tasks -------------------------

TINY = (
    'name = "Tiny"\nshift = "night"\nlength = 3\n[seeds]\ntrain = [1000, 1001]\nval = [7]\n'
    "test = [1, 2]\n[env]\nks = [1, 2]\n"
)


@pytest.fixture
def tiny(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Any:
    """A user's task of k-set (1, 2) and 3-frame streams, known in this process only."""
    import sys

    import ut3_gym

    monkeypatch.setattr(sys.modules["ut3_gym.tasks.catalog"], "_USER_TASKS", {})
    monkeypatch.setenv("UT3_GYM_CACHE", str(tmp_path / "cache"))
    (tmp_path / "tiny.toml").write_text(TINY)
    ids = ut3_gym.register_task_file(tmp_path / "tiny.toml")
    yield "Tiny"
    for env_id in ids:
        gym.registry.pop(env_id, None)


def _entries(folder: Path, **files: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (folder / name).write_text(text)
    return folder


def test_a_users_task_is_checked_before_any_episode(tiny: str, tmp_path: Path) -> None:
    """quantile's default k=16 on a task of ks (1, 2) failed after 4 episodes, naming no entry;
    a task without tables failed after the never entry's episodes without naming the command;
    its test tables were written into the installed package."""
    from ut3_gym.leaderboard.board import check_tables
    from ut3_gym.leaderboard.entries import load_entries
    from ut3_gym.leaderboard.evaluation import check_ks
    from ut3_gym.replay.tables import TableError
    from ut3_gym.tasks import get_task

    folder = _entries(tmp_path / "p", **{"a.toml": 'name = "a"\npolicy = "quantile"\n'})
    with pytest.raises(ValueError, match=r"entry 'a' .*k=16 is not an action of task 'Tiny'"):
        check_ks(load_entries(folder), [tiny])
    with pytest.raises(TableError, match=r"build it with `ut3-gym tabulate --task Tiny --seeds 1"):
        check_tables([tiny], None, None)
    key = tables.TableKey(**{**_key_fields(), "task": tiny, "seed": 1, "length": 3})
    assert "--out" not in key.rebuild_command(tmp_path / "cache" / "tables")  # its default
    assert get_task(tiny).kind == "synthetic"


def _key_fields() -> dict[str, Any]:
    m = json.loads(SHIPPED.with_suffix(".json").read_text())["key"]
    return {**m, "ks": tuple(m["ks"])}


def test_entries_are_refused_for_what_would_fail_or_mislead_later(tmp_path: Path) -> None:
    """A reference entry of fewer protocols ended the board with "the board needs the
    references"; ``{q = 1}`` and ``{q = 1.0}`` (or a default spelled out) were played and ranked
    twice; ``policy = "nope"`` named no file; a plugin subclassing the oracle was called
    ``policy 'oracle'``."""
    from ut3_gym._internal.schema import SchemaError
    from ut3_gym.leaderboard.entries import load_entry

    cases = {
        "never.toml": (
            'name = "never"\npolicy = "never"\nprotocols = ["async"]\n',
            "every protocol",
        ),
        "q.toml": ('name = "q"\npolicy = "quantile"\nparams = [{q = 1}, {q = 1.0}]\n', "repeats"),
        "d.toml": (
            'name = "d"\npolicy = "quantile"\nparams = [{q = 0.9}, {q = 0.9, k = 16}]\n',
            r"params\[1\] repeats params\[0\] once the policy's defaults",
        ),
        "n.toml": ('name = "n"\npolicy = "nope"\n', r"n\.toml: unknown policy 'nope'"),
        "o.toml": ('name = "o"\npolicy = "myoracle:O"\n', r"policy 'myoracle:O' is clairvoyant"),
    }
    (tmp_path / "myoracle.py").write_text(
        "from ut3_gym.agents.baselines import Oracle\nclass O(Oracle):\n    pass\n"
    )
    for name, (text, message) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(SchemaError, match=message):
            load_entry(tmp_path / name)


def test_a_plugin_shadowed_on_the_import_path_is_refused_before_it_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Under ``python -m`` the working directory's ``mypol.py`` was imported and ranked in
    place of the entry's own."""
    import sys

    from ut3_gym._internal.schema import SchemaError
    from ut3_gym.leaderboard.entries import load_entry

    own = tmp_path / "entry"
    plugin = "class P:\n    def act(self, o, i): return 0\n"
    _entries(own, **{"a.toml": 'name = "a"\npolicy = "mypol19:P"\n', "mypol19.py": plugin})
    other = tmp_path / "cwd"
    marker = tmp_path / "RAN"
    _entries(other, **{"mypol19.py": f"open({str(marker)!r}, 'w')\n{plugin}"})
    monkeypatch.syspath_prepend(str(other))
    with pytest.raises(SchemaError, match=r"module mypol19 beside the entry is shadowed by"):
        load_entry(own / "a.toml")
    assert not marker.exists() and "mypol19" not in sys.modules


def test_a_plugins_own_exception_is_one_line_naming_the_entry(tmp_path: Path) -> None:
    """A plugin whose act() raised ended the board with a bare traceback."""
    from ut3_gym.leaderboard.evaluation import Job, _play_job

    (tmp_path / "boom19.py").write_text(
        "class P:\n    def act(self, o, i):\n        import no_such_helper_19\n"
    )
    job = Job("b", "boom19:P", 0, {}, "Clear", 1, 0, str(tmp_path), "lambda", 1.0, None)
    with pytest.raises(
        ValueError,
        match=r"entry 'b' \(setting 0, policy boom19:P\) on Clear "
        r"stream 1: the policy raised ModuleNotFoundError",
    ):
        _play_job(job)


def test_the_board_checks_its_folders_and_names_its_entries(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``fresh/fresh.json`` linked to a user's file was written through; a file at
    ``OUT/traces`` failed after episodes; a board of Clear alone printed Clear's numbers as an
    ``overall`` that "excludes Clear" and linked a timeline it never drew; its provenance named
    no entry file; a streaming-only entry was said to be left out by ``--no-clocks``."""
    board = ["leaderboard", "--tasks", "Clear", "--speeds", "none", "--no-clocks"]
    folder = _entries(tmp_path / "p", **{
        "a.toml": 'name = "a"\npolicy = "quantile"\nparams = [{q = 0.95}]\n',
        "s.toml": 'name = "s"\npolicy = "uniform"\nprotocols = ["streaming"]\n',
    })  # fmt: skip
    victim = tmp_path / "victim"
    victim.write_text("PRECIOUS")
    (folder / "fresh").mkdir()
    (folder / "fresh" / "fresh.json").symlink_to(victim)
    argv = [*board, "--policies", str(folder), "--fresh", "1", "--fresh-length", "2"]
    assert main(argv) == 2
    assert "fresh.json, which no board wrote" in capsys.readouterr().err
    assert victim.read_text() == "PRECIOUS"
    (folder / "fresh" / "fresh.json").unlink()
    (folder / "traces").write_text("mine")
    assert main([*board, "--policies", str(folder)]) == 2
    assert "traces is a file; the board keeps its live traces" in capsys.readouterr().err
    (folder / "traces").unlink()
    with pytest.warns(UserWarning, match=r"left out") as caught:
        assert main([*board, "--policies", str(folder)]) == 0
    assert any("(--speeds none)" in str(w.message) for w in caught)
    text = (folder / "LEADERBOARD.md").read_text()
    assert "excludes `Clear`" not in text and "This board plays no shifted task" in text
    assert "timeline.png" not in text
    assert "- entries: **1 of 3 are not the shipped ones** (a)" in text
    stamp = json.loads((folder / "provenance.json").read_text())["board"]
    assert stamp["not_shipped"] == ["a"] and "s" not in stamp["entries"]
    assert stamp["entry_files"]["a"]["sha256"]


def test_a_recorded_task_has_no_fresh_streams_and_a_file_is_no_recording(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The fresh board drew synthetic seeds for a recorded task and failed after the whole main
    board; a recording root that is a file said "found no folders"."""
    import dataclasses

    from ut3_gym.leaderboard import fresh
    from ut3_gym.tasks import get_task
    from ut3_gym.tasks.spec import RecordedSpec
    from ut3_gym.world.recorded import RecordedDataError, sequences

    recorded = dataclasses.replace(get_task("Night"), kind="folder", shift="recorded")
    monkeypatch.setattr(fresh, "get_task", lambda name: recorded)
    with pytest.raises(ValueError, match=r"task Night is recorded \(folder\): it has no fresh"):
        fresh.fresh_streams(1, 0, ["Night"])
    (tmp_path / "h.py").write_text("x")
    with pytest.raises(RecordedDataError, match=r"h\.py is a file, not a folder"):
        sequences(RecordedSpec(path=str(tmp_path / "h.py"), format="folder"))


def test_a_task_file_names_each_kind_and_family_once(tmp_path: Path) -> None:
    """``mixed_kinds = ["fog", "fog"]`` weighed fog twice, silently."""
    from ut3_gym._internal.schema import SchemaError
    from ut3_gym.tasks.files import parse_task

    text = (Path(__file__).resolve().parents[1] / "envs" / "night.toml").read_text()
    (tmp_path / "m.toml").write_text(
        'name = "M"\nmixed_kinds = ["fog", "fog"]\n' + text.replace('name = "Night"\n', "")
    )
    with pytest.raises(SchemaError, match=r"mixed_kinds.*repeats an item"):
        parse_task(tmp_path / "m.toml")


def test_the_fresh_board_gets_every_flag_and_records_them(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``run_fresh`` was given neither ``--traces`` nor ``--engine``, and ``fresh.json``'s
    command left out ``--out``, ``--traces``, ``--workers`` and ``--engine``."""
    import pandas as pd

    import ut3_gym.leaderboard as lb
    from ut3_gym.leaderboard import fresh

    cols = ["entry", "params", "score", "abs_rel", "ms_per_frame", "ttt_fraction"]
    table = pd.DataFrame([["a", "{}", 0.0, 0.1, 1.0, 0.0]], columns=cols).assign(task="overall")
    seen: dict[str, Any] = {}

    def run_fresh(*args: Any, **kwargs: Any) -> Any:
        seen.update(kwargs)
        Path(args[2]).mkdir(parents=True, exist_ok=True)
        times = {"tabulate": 0, "board": 0, "tau": float("nan")}  # one ranked entry
        return None, pd.DataFrame({"public_score": [0.0]}), times

    monkeypatch.setattr(lb, "run_leaderboard", lambda **kwargs: table)
    monkeypatch.setattr(fresh, "run_fresh", run_fresh)
    out, traces = tmp_path / "my board", tmp_path / "tr"
    argv = ["leaderboard", "--tasks", "Night", "--speeds", "none", "--fresh", "1"]
    assert main([*argv, "--out", str(out), "--traces", str(traces), "--workers", "2"]) == 0
    assert seen["cache_dir"] == str(traces) and seen["engine"] == "local"
    about = json.loads((out / "fresh" / "fresh.json").read_text())  # NaN is no JSON
    assert f"--out '{out}' --traces {traces} --workers 2" in about["command"]
    assert about["kendall_tau"] is None


def test_a_model_plays_only_the_fields_its_manifest_names(tmp_path: Path) -> None:
    """A model trained on the streaming clock (10 fields: λ's, output lag, frames dropped) was
    accepted on the asynchronous clock's 10 fields (adapter busy, adapter left), by count."""
    from ut3_gym._internal.schema import SchemaError
    from ut3_gym.leaderboard.entries import load_entry

    src = PPO_ZIP.parent / "sb3_ppo_streaming.zip"
    for f in (src, src.with_suffix(".json")):
        shutil.copy(f, tmp_path / f.name)
    entry = 'name = "x"\npolicy = "sb3"\nparams = [{ path = "sb3_ppo_streaming.zip" }]\n'
    (tmp_path / "x.toml").write_text(entry + 'protocols = ["async"]\n')
    with pytest.raises(SchemaError, match=r"trained on the streaming protocol .*'async' observes"):
        load_entry(tmp_path / "x.toml")
    (tmp_path / "x.toml").write_text(entry + 'protocols = ["streaming", "miss"]\n')
    assert load_entry(tmp_path / "x.toml").protocols == ("streaming", "miss")


# -- the twenty-second probe: the newest rules, attacked again ---------------------------------


def test_the_streaming_oracle_refuses_a_clock_of_too_many_decision_points(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A profile within its bounds made the streaming oracle of one episode take 91 s and
    3.5 GB: its reachable decision points grow with the profile's costs."""
    from ut3_gym.replay import streaming_oracle

    monkeypatch.setattr(streaming_oracle, "STATES_MAX", 100)  # the shipped settings reach ≈ 3 000
    env = gym.make("UT3StreamRT-Night-v0", split="test", backend="table")
    env.reset(options={"stream_seed": 1})
    with pytest.raises(ValueError, match=r"reaches more than 100 decision points"):
        env.unwrapped.optimal_actions()


def test_a_bytecode_plugin_is_checked_for_shadows_too(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A sourceless ``plug.pyc`` beside the entry was not looked at: a ``plug.py`` earlier on
    the import path ran and was ranked in its place."""
    import py_compile

    from ut3_gym._internal.schema import SchemaError
    from ut3_gym.leaderboard.entries import load_entry

    own = _entries(tmp_path / "own", **{"a.toml": 'name = "a"\npolicy = "plug19:P"\n'})
    (own / "plug19.py").write_text("class P:\n    def act(self, o, i): return 0\n")
    py_compile.compile(str(own / "plug19.py"), str(own / "plug19.pyc"))
    (own / "plug19.py").unlink()
    other = _entries(
        tmp_path / "other", **{"plug19.py": "class P:\n    def act(self, o, i): return 5\n"}
    )
    monkeypatch.syspath_prepend(str(other))
    with pytest.raises(SchemaError, match=r"module plug19 beside the entry is shadowed"):
        load_entry(own / "a.toml")


def test_every_setting_of_an_entry_is_built_when_it_is_read(tmp_path: Path) -> None:
    """Only ``params[0]`` was built: a missing model in ``params[1]`` failed after 15 episodes,
    naming no entry; ``never`` marked ``bound`` was shown as a bound."""
    from ut3_gym._internal.schema import SchemaError
    from ut3_gym.leaderboard.entries import load_entry

    for f in (PPO_ZIP, PPO_ZIP.with_suffix(".json")):
        shutil.copy(f, tmp_path / f.name)
    params = '[{ path = "sb3_ppo.zip" }, { path = "nothere.zip" }]'
    (tmp_path / "m.toml").write_text(f'name = "m"\npolicy = "sb3"\nparams = {params}\n')
    with pytest.raises((SchemaError, OSError), match=r"m\.toml: params\[1\]"):
        load_entry(tmp_path / "m.toml")
    (tmp_path / "never.toml").write_text('name = "never"\npolicy = "never"\nbound = true\n')
    with pytest.raises(SchemaError, match=r"'never' is the normalized score's zero"):
        load_entry(tmp_path / "never.toml")


def test_a_network_of_other_output_dtypes_or_settings_that_are_no_json_is_refused() -> None:
    """float64 outputs passed ``check_model`` and failed mid-episode in the photometric loss; a
    ``to_dict`` of a set was the JSON encoder's own error."""
    from ut3_gym.model.protocol import check_model

    with pytest.raises(TypeError, match=r"the network's depth is torch\.float64; valid"):
        check_model(_depth_as(lambda disp, depth: (disp.double(), depth.double())))
    net = _tiny()
    object.__setattr__(net.config, "to_dict", lambda: {"x": {1, 2}})
    with pytest.raises(TypeError, match=r"config\.to_dict\(\) must return JSON data"):
        check_model(net)


@pytest.mark.parametrize("name", ["reference-cpu2 ", "", "nl\n# x", "REFERENCE-CPU2"])
def test_a_profile_name_is_plain_and_never_a_shipped_one_in_another_spelling(
    tmp_path: Path, name: str
) -> None:
    """A trailing space, an empty name, a newline or another case passed as a name of its own
    (the first and last print as the shipped profile's)."""
    from ut3_gym.ttt.cost import load_profile

    path = _scaled_profile(tmp_path, 2.0, "x")
    p = json.loads(path.read_text())
    p["name"] = name
    path.write_text(json.dumps(p))
    with pytest.raises(ValueError, match=r"name|shipped profile"):
        load_profile(path)


def test_an_id_fixes_its_task() -> None:
    """``gym.make("UT3Stream-Night-v0", task="Foggy")`` played Foggy under Night's id."""
    for prefix in ("UT3Stream", "UT3StreamMO"):
        env = gym.make(f"{prefix}-Night-v0", task="Foggy", split="test")
        with pytest.raises(ValueError, match=rf"{prefix}-Night-v0 fixes task Night; .*Foggy-v0"):
            env.reset(options={"stream_seed": 1})
    gym.make("UT3Stream-Night-v0", task="Night", split="test").reset(options={"stream_seed": 1})


def test_repack_of_a_bare_name_rewrites_the_table_in_place(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``repack(Path("0-3.npy"))`` run in the table's folder wrote ``./<Task>/0-3.npy``."""
    path = _crafted(tmp_path, lambda p: np.save(p, _cells()), dtype="float32")
    monkeypatch.chdir(path.parent)
    out = tables.repack(Path(path.name))
    assert out == path and json.loads(path.with_suffix(".json").read_text())["dtype"] == "packed"
    assert not (path.parent / "Night").exists()


def test_info_names_a_table_that_hides_the_shipped_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A corrupt cache table over a shipped one: info said "the shipped set", no problem."""
    monkeypatch.setenv("UT3_GYM_CACHE", str(tmp_path))
    d = tmp_path / "tables" / "Night"
    d.mkdir(parents=True)
    (d / "1-100.npy").write_text("x")
    (d / "1-100.json").write_text('{"x": 1}')
    assert main(["info"]) == 0
    assert "1-100.json is unreadable or not its stream's (cache folder)" in capsys.readouterr().out


def test_the_folder_env_names_its_own_keywords_and_export_its_read_back(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The Folder env's errors listed ``task`` and not ``path``, or were Python's and pydantic's
    own; ``export`` printed a read-back call without the ``ut3_gym:`` prefix, unquoted."""
    for kwargs, message in [
        ({"path": str(tmp_path), "format": "folder", "seed": 3}, r"unknown keyword \['seed'\]"),
        ({"path": str(tmp_path), "format": "folder", "task": "Night"}, r"keyword \['task'\]"),
        ({"path": str(tmp_path)}, r"needs path= and format=.*'path', 'format'"),
        ({"path": 123, "format": "folder"}, r"path must be a folder's path, got 123"),
    ]:
        with pytest.raises(ValueError, match=message):
            gym.make("UT3Stream-Folder-v0", **kwargs)
    out = tmp_path / "it's"
    assert main(["export", "--length", "2", "--format", "folder", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    call = printed[printed.index("gym.make(") :].strip()
    env = eval(call, {"gym": gym})  # the printed call, pasted
    env.reset(options={"stream_seed": 0})


def test_an_unknown_argument_is_named_by_its_command(capsys: pytest.CaptureFixture[str]) -> None:
    """``ut3-gym info --bogus`` printed ``ut3-gym: error:``, not ``ut3-gym info: error:``."""
    for argv in (["info", "--bogus"], ["info", "extra"]):
        with pytest.raises(SystemExit):
            main(argv)
        assert "ut3-gym info: error: unrecognized arguments" in capsys.readouterr().err


# -- the twenty-third probe: networks that fail on real frames, outputs, sizes -----------------


_NAN_ON_REAL_FRAMES = """
import sys, torch
torch.set_num_threads(1)
from tests.model.test_byo_model import TinyNet
from ut3_gym.model.calibration import calibrate
from ut3_gym.model.checkpoint import source_from_model
from ut3_gym.ttt.engine import DivergedError, TTTEngine
from ut3_gym.ttt.frames import frame_from_stream
from ut3_gym.world.stream import make_stream

class NanReal(TinyNet):  # finite on a constant frame (check_model's), inf on a real one
    def encode(self, x):
        return [self.encoder(x - 0.5) / (x.std() < 1e-6).float()]

torch.manual_seed(0)
clear = make_stream("Clear", 7, length=3)
try:
    calibrate(NanReal(), [(clear.rgb, clear.seed)])
except FloatingPointError as err:
    print("calibrate:", err)
net = NanReal()
source = source_from_model(net, calibrate(TinyNet(), [(clear.rgb, clear.seed)]))
try:
    TTTEngine(source).adapt(frame_from_stream(clear, 1), 2)
except DivergedError as err:
    print("adapt:", err)
"""


def test_a_network_that_gives_inf_on_real_frames_is_an_error_not_a_segfault() -> None:
    """A network finite on ``check_model``'s frames and infinite on real ones crashed the
    process in torch's ``grid_sample`` backward (rc 139, no message); calibration stored NaN
    means."""
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    run = subprocess.run(
        [sys.executable, "-c", _NAN_ON_REAL_FRAMES],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHONPATH": str(root)},
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert "calibrate: calibration stream 7: the network's entropy statistics" in run.stdout
    assert re.search(
        r"adapt: stream 7 frame 1: TTT step 1 of 2: the (reprojection grid|depth in TTT mode) "
        r"is not finite",
        run.stdout,
    )
    assert "before any update: the network itself gives non-finite values" in run.stdout


def test_tabulation_names_the_source_network_not_ttt_for_its_nan() -> None:
    """A NaN-weight source network's table failed blaming TTT ("adaptation diverged; lower
    lr")."""
    import torch

    from tests.model.test_byo_model import TinyNet
    from ut3_gym.model.calibration import calibrate
    from ut3_gym.model.checkpoint import source_from_model
    from ut3_gym.replay.tabulate import compute_table, tabulated_ttt
    from ut3_gym.tasks import get_task
    from ut3_gym.ttt.engine import DivergedError
    from ut3_gym.world.stream import make_stream

    torch.manual_seed(0)
    net = TinyNet()
    clear = make_stream("Clear", 7, length=3)
    source = source_from_model(net, calibrate(net, [(clear.rgb, clear.seed)]))
    with torch.no_grad():
        source.model.depth_head.bias.fill_(float("nan"))
    spec = get_task("Night")
    with pytest.raises(DivergedError, match=r"the source weights \(before any TTT\)"):
        compute_table(spec, 1, 3, source, tabulated_ttt(spec))


def test_an_existing_output_file_that_is_not_the_commands_own_is_never_replaced(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``ttt-curve --out mine.csv`` replaced a user's CSV (only the PNG beside it was
    protected); ``render``, ``eval-source``, ``pretrain`` and ``train-scheduler`` replaced
    theirs too."""
    from ut3_gym.model.evaluate import COLUMNS as EVAL_COLUMNS

    for name in ("mine.csv", "sheet.png", "my.pt", "e.csv", "my.zip"):
        (tmp_path / name).write_text("mine\n")
    for argv in (
        ["ttt-curve", "--out", "mine.csv"],
        ["render", "--out", "sheet.png"],
        ["pretrain", "--steps", "1", "--out", "my.pt"],
        ["eval-source", "--out", "e.csv"],
        ["train-scheduler", "--out", "my.zip"],
    ):
        argv[-1] = str(tmp_path / argv[-1])
        assert main(argv) == 2
        assert "exists and is not an earlier output of" in capsys.readouterr().err
    for name in ("mine.csv", "sheet.png", "my.pt", "e.csv", "my.zip"):
        assert (tmp_path / name).read_text() == "mine\n"
    own = tmp_path / "own.png"  # its own picture: a rerun replaces it
    for _ in range(2):
        assert main(["render", "--length", "2", "--frames", "2", "--out", str(own)]) == 0
    (tmp_path / "e.csv").write_text(",".join(EVAL_COLUMNS) + "\n")
    from ut3_gym.cli.precheck import _own_output

    assert _own_output("eval-source", tmp_path / "e.csv")


@pytest.mark.parametrize(
    "argv",
    [
        ["train-scheduler", "--set", "length=1001"],
        ["bench", "tabulate", "--frames", "1001"],
    ],
)
def test_a_table_longer_than_its_bound_is_refused_before_any_work(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    """``tabulate --length 10000`` and ``train-scheduler --set length=10000`` started a
    tabulation of 350 M rows (the stream bound, 10 000 frames, passed)."""
    assert main(argv) == 2
    assert "1000" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["tabulate", "--task", "Night", "--length", "1001"])
    assert "valid: 2 … 1000 frames" in capsys.readouterr().err


def test_tabulate_and_compute_table_bound_the_table_length() -> None:
    from ut3_gym._internal.schema import SchemaError
    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.replay.tabulate import compute_table, tabulate, tabulated_ttt
    from ut3_gym.tasks import get_task

    with pytest.raises(SchemaError, match=r"tabulate Night: a table of 1001 frames"):
        tabulate("Night", [0], length=1001)
    spec = get_task("Night")
    with pytest.raises(SchemaError, match=r"Night stream 0: a table of 5000 frames"):
        compute_table(spec, 0, 5000, source_model(), tabulated_ttt(spec))


def _five_actions(tmp_path: Path) -> Path:
    """A consistent PPO zip of 5 actions (its action head cut to 5 rows): a user's model."""

    def weights(sd: dict[str, Any]) -> None:
        sd["action_net.weight"] = sd["action_net.weight"][:5].clone()
        sd["action_net.bias"] = sd["action_net.bias"][:5].clone()

    return _zip(tmp_path / "five.zip", lambda d: d["action_space"].update(n="5"), weights=weights)


def test_a_model_of_another_action_count_is_refused_before_any_episode(tmp_path: Path) -> None:
    """A 5-action model's entry was accepted; the board failed at its first episode."""
    from ut3_gym._internal.schema import SchemaError
    from ut3_gym.leaderboard.board import check_actions, run_leaderboard
    from ut3_gym.leaderboard.entries import load_entries

    _five_actions(tmp_path / "p")
    (tmp_path / "p" / "five.toml").write_text(
        'name = "five"\npolicy = "sb3"\nparams = [{ path = "five.zip" }]\n'
    )
    entries = load_entries(tmp_path / "p")  # read: every setting builds
    with pytest.raises(SchemaError, match=r"five\.toml: params\[0\]: .* 5 actions; task Night"):
        check_actions(entries, ["Night"])
    with pytest.raises(SchemaError, match=r"5 actions"):
        run_leaderboard(
            out_dir=tmp_path / "board", policies_dir=tmp_path / "p", task_names=["Night"],
            speeds=(), clocks=False, progress=False,
        )  # fmt: skip
    assert not (tmp_path / "board" / "results.csv").exists()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ({"_shape": "(-8,)"}, r"_shape = '\(-8,\)'; valid: a list of sides like \[8\]"),
        ({"_shape": [-8]}, r"_shape = '\[-8\]'; valid"),
        ({"_shape": [8.0]}, r"_shape = '\[8\.0\]'; valid"),
        (
            {"low": "[-1e39 -100. -100. 0. -200. 0. 0. 0.]"},
            r"overflow or underflow its dtype float32",
        ),
    ],
)
def test_a_space_shape_or_bound_that_does_not_read_as_written_is_refused(
    tmp_path: Path, edit: dict[str, Any], message: str
) -> None:
    """``_shape "(-8,)"`` was read as (8,) (the digits only); a bound of −1e39 became −inf in
    float32."""
    from ut3_gym.agents.sb3.refs import MalformedModelError

    path = _zip(tmp_path / "m.zip", lambda d: d["observation_space"].update(edit))
    with pytest.raises(MalformedModelError, match=message):
        _sb3(path)


def test_a_tilde_user_that_names_no_user_is_reported_and_never_read_as_relative(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``UT3_GYM_CACHE='~nouser/c'``: info showed a normal cache, tables were looked for in the
    relative folder ``~nouser/c/tables``; ``UT3_GYM_ENVS='~nouser/e'`` warned "not a
    folder"."""
    from ut3_gym.replay.tables import search_dirs
    from ut3_gym.tasks import catalog

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("UT3_GYM_CACHE", "~nouser19/c")
    assert all(not str(d).startswith("~") for d in search_dirs())
    assert main(["info"]) == 0
    assert "~nouser19 names no user's home folder here" in capsys.readouterr().out
    monkeypatch.setenv("UT3_GYM_ENVS", "~nouser19/e")
    monkeypatch.setattr(catalog, "_WARNED", set(), raising=False)
    with pytest.warns(UserWarning, match=r"~nouser19 names no user's home folder here; skipped"):
        catalog._all_tasks()


def test_the_clock_refusal_says_its_times_are_rounded_to_ticks() -> None:
    """ "one inference pass (3.0 ms) does not fit in a frame interval (2.0 ms)" quoted the
    tick-rounded times as if measured."""
    with pytest.raises(ValueError, match=r"rounded to whole ticks"):
        gym.make("UT3StreamRT-Night-v0", speed=0.01, fps=1000.0, backend="table").reset()


# -- the twenty-fourth probe: user networks, calibrations, entries, SB3 fields ------------------


def _calibration(**edit: Any) -> Any:
    from ut3_gym.model.calibration import Calibration

    fields = {
        "mean": np.array([1.0, 0.5, 2.0]),
        "std": np.array([0.1, 0.1, 0.1]),
        "sorted_mean": np.linspace(0.5, 1.5, 40),
    }
    return Calibration(**{**fields, **edit})


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ({"mean": np.array([np.nan, 0.0, 0.0])}, r"Calibration\.mean = .* is not finite"),
        ({"sorted_mean": np.array([])}, r"sorted_mean has shape \(0,\); valid: a 1-D array"),
        ({"mean": np.zeros(5)}, r"mean has shape \(5,\); valid: shape \(3,\)"),
        ({"std": [0.1, 0.1, 0.1]}, r"std is list ; valid: a numpy array of real numbers"),
        ({"std": np.array([-1.0, 0.1, 0.1])}, r"std = .*; valid: ≥ 0"),
        ({"sorted_mean": np.array([2.0, 1.0])}, r"sorted_mean is not sorted"),
    ],
)
def test_a_calibration_is_checked_when_it_is_made(edit: dict[str, Any], message: str) -> None:
    """A NaN mean played NaN observations; an empty ``sorted_mean`` was a ZeroDivisionError in
    the env's step, wrong shapes an unpacking error, lists an AttributeError."""
    with pytest.raises((TypeError, ValueError), match=message):
        _calibration(**edit)


def test_a_wrapped_network_is_a_copy_and_is_played_at_its_checked_size() -> None:
    """Changing the network after wrapping it left tables keyed to weights it no longer had
    (the table backend replayed the old ones, live the new); a source checked at 32×32 on a
    64×224 task was torch's mask-shape IndexError."""
    import torch

    from tests.model.test_byo_model import TinyNet
    from ut3_gym.model.checkpoint import source_from_model, weights_digest

    torch.manual_seed(0)
    net = TinyNet()
    source = source_from_model(net, _calibration())
    with torch.no_grad():
        net.depth_head.bias.fill_(-8.0)
    assert source.model is not net
    assert weights_digest(source.model) == source.weights_sha256
    small = source_from_model(TinyNet(), _calibration(), height=32, width=64)
    with pytest.raises(ValueError, match=r"checked at (64×32|32×64) px; task Foggy's frames are"):
        gym.make("UT3Stream-Foggy-v0", length=3, backend="live", source=small)
    assert source_from_model(TinyNet(), _calibration(), height=np.int64(64)).size == (64, 224)
    with pytest.raises(ValueError, match=r"height = 48; valid: a multiple of 32"):
        source_from_model(TinyNet(), _calibration(), height=48)


def test_check_model_refuses_what_the_first_frame_or_the_digest_would_fail_on() -> None:
    """A mask ratio of 1e-6 passed and failed on the first frame (torch's empty quantile); a
    ``to_dict`` of an int key failed in the weights digest; a complex64 parameter passed as
    float32; a negative depth was scored."""
    import dataclasses

    import torch
    from torch import nn

    from tests.model.test_byo_model import TinyNet
    from ut3_gym.model.protocol import check_model

    net = TinyNet()
    net.config = dataclasses.replace(net.config, mask_ratio=1e-6)
    with pytest.raises(TypeError, match=r"masks 0 of the 224 patches .* need ≥ 2 masked pixels"):
        check_model(net)

    class IntKey(TinyNet):
        def __init__(self) -> None:
            super().__init__()
            base = self.config

            class Cfg:
                def __getattr__(self, name: str) -> Any:
                    return getattr(base, name)

                def to_dict(self) -> dict[Any, Any]:
                    return {**base.to_dict(), 1: 2}

            self.config = Cfg()

    with pytest.raises(TypeError, match=r"to_dict\(\) must return JSON data"):
        check_model(IntKey())
    cnet = TinyNet()
    cnet.extra = nn.Parameter(torch.zeros(2, dtype=torch.complex64))
    with pytest.raises(TypeError, match=r"holds torch\.complex64 on cpu tensors"):
        check_model(cnet)

    with pytest.raises(TypeError, match=r"depth on a gray image is not > 0"):
        check_model(_depth_as(lambda disp, depth: (disp, -depth)))


def test_entry_params_are_plain_json_values(tmp_path: Path) -> None:
    """A TOML date in ``params`` played every episode, then a JSON TypeError and no board;
    NaN and inf were written into results.csv's params as no JSON."""
    from ut3_gym._internal.schema import SchemaError
    from ut3_gym.leaderboard.entries import load_entry

    for value, shown in (
        ("1979-05-27T07:32:00Z", "when = datetime"),
        ("nan", "when = nan"),
        ("[1, inf]", "when = inf"),
    ):
        (tmp_path / "a.toml").write_text(
            f'name = "a"\npolicy = "random"\nparams = [{{ when = {value} }}]\n'
        )
        with pytest.raises(SchemaError, match=rf"a\.toml: params\[0\] holds {shown}"):
            load_entry(tmp_path / "a.toml")


def test_a_task_file_of_frames_the_network_cannot_run_is_refused(tmp_path: Path) -> None:
    """``height = 24`` was accepted; tabulate then failed naming no file ("not a multiple of the
    encoder stride 32") and the board's hint named that failing command."""
    from ut3_gym._internal.schema import SchemaError
    from ut3_gym.tasks.files import parse_task

    text = (Path(__file__).resolve().parents[1] / "envs" / "foggy.toml").read_text()
    (tmp_path / "t.toml").write_text(text.replace("height = 64", "height = 24", 1))
    with pytest.raises(SchemaError, match=r"t\.toml: field 'height': .*multiple of 32"):
        parse_task(tmp_path / "t.toml")


def test_intrinsics_are_refused_for_what_is_wrong_with_them(tmp_path: Path) -> None:
    """A focal length of 1e12 px was "not an invertible pinhole matrix (its last row must be
    0 0 1)" of a matrix whose last row was 0 0 1; 1e-6 px was played."""
    from ut3_gym.world.recorded import RecordedDataError

    out = tmp_path / "ex"
    assert main(["export", "--length", "2", "--format", "folder", "--out", str(out)]) == 0
    K = next(out.rglob("K.txt"))
    for fx, message in (("1e12", r"fx = 1e\+12, fy = 1e\+12 px; valid: 0\.01 … 1000 ×"),
                        ("1e-6", r"fx = 1e-06, fy = 1e-06 px; valid")):  # fmt: skip
        K.write_text(f"{fx} 0 112\n0 {fx} 32\n0 0 1\n")
        env = gym.make("ut3_gym:UT3Stream-Folder-v0", path=str(out), format="folder")
        with pytest.raises(RecordedDataError, match=message):
            env.reset(options={"stream_seed": 0})


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(gamma="0.97"), r"gamma = '0\.97'; valid: a JSON number in 0 … 1"),
        (lambda d: d.update(gamma=float("nan")), r"gamma = nan; valid"),
        (lambda d: d.update(seed="0"), r"seed = '0'; valid: a JSON integer"),
        (lambda d: d["action_space"].update(n="007"), r"n = '007'; valid: an integer in 1 … 1024"),
        (
            lambda d: d["observation_space"].update(low="[0x1 -100. -100. 0. -200. 0. 0. 0.]"),
            r"valid: 8 numbers as numpy prints them",
        ),
        (
            lambda d: d["observation_space"].update(low="[-Infinity -1. -1. 0. -2. 0. 0. 0.]"),
            r"valid: 8 numbers as numpy prints them",
        ),
    ],
)
def test_the_readable_fields_of_a_zip_are_read_strictly(
    tmp_path: Path, edit: Callable[[dict[str, Any]], Any], message: str
) -> None:
    """``gamma = "0.97"``, NaN, ``seed = "0"`` and ``n = "007"`` were accepted; ``0x1`` or
    ``-Infinity`` in a bound was "needs unpickling … trusted = true"."""
    from ut3_gym.agents.sb3.refs import MalformedModelError

    with pytest.raises(MalformedModelError, match=message):
        _sb3(_zip(tmp_path / "m.zip", edit))


def test_a_leading_dot_bound_reads_as_written(tmp_path: Path) -> None:
    """``[-.5 …`` was read as 5.0 (sign and dot dropped)."""
    low = "[-.5 -100. -100. 0. -200. 0. 0. 0.]"
    policy = _sb3(_zip(tmp_path / "m.zip", lambda d: d["observation_space"].update(low=low)))
    assert float(policy._model.observation_space.low[0]) == -0.5


def test_tables_and_write_table_take_a_path_or_its_string(tmp_path: Path) -> None:
    """``write_table("dir", …)`` was a TypeError; ``tables=Path(d)`` was refused."""
    from ut3_gym.replay.tabulate import tabulated_ttt

    spec = gym.make("UT3Stream-Night-v0").unwrapped.spec_task
    table = tables.load_table(SHIPPED)
    out = tables.write_table(str(tmp_path), table.key, table.data, {})
    assert out.is_file()
    env = gym.make("UT3Stream-Night-v0", split="test", backend="table", tables=tmp_path)
    assert env.unwrapped.tables_dir == str(tmp_path)
    assert tabulated_ttt(spec) is not None


def test_a_users_png_beside_the_commands_own_csv_is_never_replaced(tmp_path: Path) -> None:
    """``ttt-curve`` replaced a user's matplotlib PNG beside its own CSV (any PNG counted as
    its own)."""
    from ut3_gym._internal.plotting import is_own_picture, pyplot
    from ut3_gym.cli.precheck import _ours
    from ut3_gym.ttt.curves import COLUMNS

    (tmp_path / "c.csv").write_text(",".join(COLUMNS) + "\n")
    fig = pyplot().figure()
    fig.savefig(tmp_path / "c.png")
    assert not is_own_picture(tmp_path / "c.png")
    assert not _ours("ttt-curve", tmp_path / "c.csv", tmp_path / "c.png")


def test_an_unknown_nested_field_names_the_fields_of_its_own_table(tmp_path: Path) -> None:
    """An unknown ``key.evil`` listed the manifest's top-level fields as the valid ones."""
    for f in (SHIPPED, SHIPPED.with_suffix(".json")):
        (tmp_path / "Night").mkdir(exist_ok=True)
        shutil.copy(f, tmp_path / "Night" / f.name)
    m = tmp_path / "Night" / "100-20.json"
    manifest = json.loads(m.read_text())
    manifest["key"]["evil"] = 1
    m.write_text(json.dumps(manifest))
    with pytest.raises(tables.TableError, match=r"unknown field 'key\.evil'; valid fields: .*'ks'"):
        tables.load_table(tmp_path / "Night" / "100-20.npy")


def test_every_file_output_is_named_by_its_suffix_and_a_dangling_link_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``eval-source --out ev.png`` wrote a CSV named ev.png; a dangling link at ``--out`` was
    said to exist."""
    assert main(["eval-source", "--out", str(tmp_path / "ev.png")]) == 2
    assert "eval-source writes a .csv file; name it *.csv" in capsys.readouterr().err
    (tmp_path / "d.png").symlink_to(tmp_path / "nowhere.png")
    assert main(["render", "--out", str(tmp_path / "d.png")]) == 2
    assert "d.png is a link that leads to nothing (dangling, or a loop) and is not" in (
        capsys.readouterr().err
    )


# -- the twenty-fifth probe: the Python API below the envs ----------------------------------


def test_a_plugin_that_exits_is_an_error_naming_its_entry(tmp_path: Path) -> None:
    """A plugin calling ``sys.exit(0)`` ended the board with rc 0, no message and no board."""
    from ut3_gym.leaderboard.board import run_leaderboard

    folder = _entries(
        tmp_path / "p",
        **{
            "quit25.py": "import sys\nclass P:\n    def act(self, o, i):\n        sys.exit(0)\n",
            "q.toml": 'name = "q"\npolicy = "quit25:P"\nprotocols = ["lambda"]\n',
        },
    )
    with pytest.raises(ValueError, match=r"entry 'q' .* the policy raised SystemExit"):
        run_leaderboard(
            out_dir=tmp_path / "b", policies_dir=folder, task_names=["Clear"], speeds=(),
            clocks=False, progress=False,
        )  # fmt: skip


def test_a_calibration_keeps_its_own_read_only_copy() -> None:
    """A change to the arrays after wrapping reached play under the same sha256; an unsorted
    uint8 ``sorted_mean`` passed (its diff wrapped)."""
    mean = np.array([1.0, 0.5, 2.0])
    cal = _calibration(mean=mean)
    mean[0] = np.nan
    assert cal.mean[0] == 1.0 and not cal.mean.flags.writeable
    with pytest.raises(ValueError, match=r"sorted_mean is not sorted"):
        _calibration(sorted_mean=np.array([3, 1], np.uint8))


def test_the_api_below_the_envs_checks_its_arguments() -> None:
    """``check_model(m, 0, 0)`` was a ZeroDivisionError and (100000, 100000) a 240 GB
    allocation; ``TTTEngine(None)`` an AttributeError; ``adapt(f, 1.5)`` a KeyError and
    ``adapt(f, True)`` one step; ``frame_from_stream(s, -1)`` frame −1; ``compute_table`` of
    ``length=3.0``, ``batch=0`` or ``keyframes=[99]`` Python's errors, and of a source checked
    at another size torch's mask IndexError after rendering."""
    import torch

    from tests.model.test_byo_model import TinyNet
    from ut3_gym._internal.schema import SchemaError
    from ut3_gym.model.checkpoint import source_from_model, source_model
    from ut3_gym.model.protocol import check_model
    from ut3_gym.replay.tabulate import compute_table, tabulated_ttt
    from ut3_gym.tasks import get_task
    from ut3_gym.ttt.engine import TTTEngine
    from ut3_gym.ttt.frames import frame_from_stream
    from ut3_gym.world.stream import make_stream

    for size in ((0, 0), (-64, 224), (64.0, 224), (True, 224), (100000, 100000)):
        with pytest.raises(SchemaError, match=r"check_model: (height|width) = "):
            check_model(TinyNet(), *size)
    with pytest.raises(TypeError, match=r"TTTEngine: source is a NoneType; valid: a SourceModel"):
        TTTEngine(None)  # type: ignore[arg-type]
    stream = make_stream("Night", 0, 3)
    engine = TTTEngine(source_model())
    for k in (1.5, True):
        with pytest.raises(SchemaError, match=r"adapt: k = .*; valid: int"):
            engine.adapt(frame_from_stream(stream, 1), k)  # type: ignore[arg-type]
    for t in (-1, 3, 1.0):
        with pytest.raises(ValueError, match=r"t = .*; valid: (a frame index in 0 … 2|int)"):
            frame_from_stream(stream, t)  # type: ignore[arg-type]
    spec = get_task("Night")
    ttt = tabulated_ttt(spec)
    with pytest.raises(SchemaError, match=r"length = 3\.0: input should be a valid integer"):
        compute_table(spec, 0, 3.0, source_model(), ttt)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"batch = 0; valid"):
        compute_table(spec, 0, 3, source_model(), ttt, batch=0)
    with pytest.raises(ValueError, match=r"keyframes \[99\]; valid: frames 0 … 2"):
        compute_table(spec, 0, 3, source_model(), ttt, keyframes=[99])
    torch.manual_seed(0)
    small = source_from_model(TinyNet(), _calibration(), height=32, width=64)
    with pytest.raises(ValueError, match=r"checked at 32×64 px; task Night's frames are 64×224"):
        compute_table(spec, 0, 3, small, ttt)
    with pytest.raises(ValueError, match=r"checked at 32×64 px; stream 0's frames are 64×224"):
        TTTEngine(small).adapt(frame_from_stream(stream, 1), 1)


def test_a_network_that_fails_only_in_ttts_mode_is_one_line() -> None:
    """A ``reconstruct`` that drops a column in train mode passed ``check_model`` (eval mode)
    and failed in TTT with torch's size-mismatch error."""
    import torch

    from tests.model.test_byo_model import TinyNet
    from ut3_gym.model.checkpoint import source_from_model
    from ut3_gym.model.network import Reconstruction
    from ut3_gym.ttt.engine import TTTEngine
    from ut3_gym.ttt.frames import frame_from_stream
    from ut3_gym.world.stream import make_stream

    class TrainOnly(TinyNet):
        def reconstruct(self, feats: list[Any]) -> Reconstruction:
            rec = super().reconstruct(feats)
            if self.encoder[1].training:
                return Reconstruction(mu=rec.mu[..., :-1], sigma=rec.sigma[..., :-1])
            return rec

    torch.manual_seed(0)
    source = source_from_model(TrainOnly(), _calibration())
    with pytest.raises(ValueError, match=r"TTT step 1 of 1: the network's forward pass in TTT"):
        TTTEngine(source).adapt(frame_from_stream(make_stream("Night", 0, 3), 1), 1)


def test_write_table_refuses_extra_fields_of_its_own_or_no_json(tmp_path: Path) -> None:
    """``extra={"dtype": "packed"}`` wrote a manifest contradicting its file; NaN was written
    as no JSON; an object was a TypeError after the ``.npy`` was written."""
    table = tables.load_table(SHIPPED)
    for extra, message in (
        ({"dtype": "packed"}, r"extra sets \['dtype'\]"),
        ({"note": float("nan")}, r"extra is no JSON data"),
        ({"note": object()}, r"extra is no JSON data"),
    ):
        with pytest.raises(ValueError, match=message):
            tables.write_table(tmp_path, table.key, table.data, extra)
    assert not list(tmp_path.rglob("*.npy"))


def test_a_folder_recording_is_read_strictly(tmp_path: Path) -> None:
    """``0.png`` beside ``000000.png`` played frame 0 twice; skew and a lower entry in ``K.txt``
    were accepted (and not scaled); ``1_29.9`` read as 129.9."""
    from ut3_gym.world.recorded import RecordedDataError

    out = tmp_path / "ex"
    assert main(["export", "--length", "3", "--format", "folder", "--out", str(out)]) == 0
    K = next(out.rglob("K.txt"))
    text = K.read_text()

    def play() -> None:
        env = gym.make("ut3_gym:UT3Stream-Folder-v0", path=str(out), format="folder")
        env.reset(options={"stream_seed": 0})

    rows = [r.split() for r in text.splitlines()]
    for (i, j), value, message in (
        ((0, 1), "1e5", r"skew terms K\[0,1\] = 100000"),
        ((1, 0), "60", r"skew terms .*K\[1,0\] = 60"),
        ((0, 0), "1_29.9", r"'1_29\.9' is no decimal number"),
    ):
        edited = [list(r) for r in rows]
        edited[i][j] = value
        K.write_text("\n".join(" ".join(r) for r in edited) + "\n")
        with pytest.raises(RecordedDataError, match=message):
            play()
    K.write_text(text)
    rgb = next(out.rglob("rgb"))
    first = sorted(rgb.iterdir())[0]
    shutil.copy(first, rgb / "0.png")
    with pytest.raises(RecordedDataError, match=r"duplicate frame 0"):
        play()


def test_pretrain_and_calibrate_keep_to_their_own_files(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``calibrate --out`` replaced the shipped reference profile; ``pretrain`` removed a
    user's ``<out>.work/state.pt``, and rendered 160 streams of 1001 frames (≈ 32 GB) before
    any bound."""
    from ut3_gym._internal.paths import PROFILES_DIR

    shipped = PROFILES_DIR / "reference-cpu2.json"
    before = shipped.read_bytes()
    assert main(["calibrate", "--name", "mine25", "--out", str(shipped)]) == 2
    assert "is in the shipped profiles folder" in capsys.readouterr().err
    assert shipped.read_bytes() == before
    monkeypatch.chdir(tmp_path)
    (tmp_path / "v.work").mkdir()
    (tmp_path / "v.work" / "state.pt").write_text("my notes\n")
    assert main(["pretrain", "--steps", "1", "--out", "v.pt"]) == 2
    assert "is no folder pretrain made" in capsys.readouterr().err
    assert (tmp_path / "v.work" / "state.pt").read_text() == "my notes\n"
    assert main(["pretrain", "--steps", "1", "--stream-length", "1001", "--out", "q.pt"]) == 2
    assert "pretrain's training frames: 160160 frames" in capsys.readouterr().err


def test_a_table_env_longer_than_any_table_and_an_unknown_objective_are_refused_first(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``backend="table", length=1001`` named a tabulate command that is itself refused;
    ``ttt-curve --objectives mae,bogus`` adapted a stream before refusing ``bogus``."""
    from ut3_gym._internal.schema import SchemaError

    with pytest.raises(SchemaError, match=r"backend='table', length=1001: a table of 1001"):
        gym.make("UT3Stream-Night-v0", length=1001, backend="table")
    argv = ["ttt-curve", "--length", "2", "--seeds", "0", "--ks", "0,1"]
    assert main([*argv, "--objectives", "mae,bogus", "--out", str(tmp_path / "t.csv")]) == 2
    assert "bogus" in capsys.readouterr().err and not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(seed=-1), r"seed = -1; valid: a JSON integer in 0 … 4294967295"),
        (lambda d: d.update(verbose=99), r"verbose = 99; valid: a JSON integer in 0 … 2"),
        (lambda d: d.update(num_timesteps=-1), r"num_timesteps = -1; valid: a JSON integer in 0"),
        (lambda d: d.update(clip_range="0.2"), r"clip_range = '0.2'; valid: a serialized schedule"),
        (
            lambda d: d["observation_space"].update(low="[1e-50 -1. -1. 0. -2. 0. 0. 0.]"),
            r"overflow or underflow its dtype float32",
        ),
    ],
)
def test_a_zip_seed_and_a_bound_that_underflows_are_refused(
    tmp_path: Path, edit: Callable[[dict[str, Any]], Any], message: str
) -> None:
    """``seed = -1`` failed inside SB3; a bound of 1e-50 became 0 in float32."""
    from ut3_gym.agents.sb3.refs import MalformedModelError

    with pytest.raises(MalformedModelError, match=message):
        _sb3(_zip(tmp_path / "m.zip", edit))


def test_a_reversed_seed_range_and_foreign_weights_are_named(tmp_path: Path) -> None:
    """A seed range ``"1100:100"`` "held −1000 seeds"; ``adapt(init=)`` of a state dict with a
    missing key was torch's multi-line ``load_state_dict`` error."""
    from ut3_gym._internal.schema import SchemaError
    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.tasks.files import parse_task
    from ut3_gym.ttt.engine import TTTEngine
    from ut3_gym.ttt.frames import frame_from_stream
    from ut3_gym.world.stream import make_stream

    text = (Path(__file__).resolve().parents[1] / "envs" / "foggy.toml").read_text()
    (tmp_path / "r.toml").write_text(text.replace('train = "100:1100"', 'train = "1100:100"'))
    with pytest.raises(SchemaError, match=r"seed range '1100:100' is empty or reversed"):
        parse_task(tmp_path / "r.toml")
    engine = TTTEngine(source_model())
    state = engine.state()
    state.pop(next(iter(state)))
    with pytest.raises(ValueError, match=r"weights are not this network's: missing \['"):
        engine.adapt(frame_from_stream(make_stream("Night", 0, 2), 1), 1, init=state)


# -- the twenty-sixth probe: the Python API below the envs, again ---------------------------


def test_a_refused_write_never_replaces_a_sound_table(tmp_path: Path) -> None:
    """``write_table(d, key, other, [])`` replaced the sound ``.npy`` and then failed on the
    list; wrong rows, float64 and NaN cells were written for ``load_table`` to refuse."""
    table = tables.load_table(SHIPPED)
    cells = np.array(table.data)
    path = tables.write_table(tmp_path, table.key, cells, {})
    before = path.read_bytes()
    bad_nan = cells.copy()
    bad_nan[0, -1] = 0.0 if np.isnan(bad_nan[0, -1]) else np.nan
    for args, message in (
        ((cells + 1, []), r"extra = \[\]: input should be a valid dictionary"),
        ((cells[:-1], {}), r"cells of shape"),
        ((cells.astype(np.float64), {}), r"cells of dtype float64"),
        ((bad_nan, {}), r"NaN|numbers of frames"),
    ):
        with pytest.raises((TypeError, ValueError), match=message):
            tables.write_table(tmp_path, table.key, *args)
    assert path.read_bytes() == before
    tables.load_table(path, table.key)


def test_float_frames_a_negative_cost_and_an_empty_task_list_are_refused(tmp_path: Path) -> None:
    """Float RGB in [0, 1] was divided by 255 again (near-black frames, finite statistics);
    ``cost_ms(1, -5, …)`` was −62.8 ms; ``run_leaderboard(task_names=[])`` ran the full
    board; a NaN intrinsics matrix was blamed on the network."""
    from ut3_gym.leaderboard.board import run_leaderboard
    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.ttt.cost import load_profile
    from ut3_gym.ttt.engine import TTTEngine
    from ut3_gym.ttt.frames import frame_from_stream
    from ut3_gym.world.stream import make_stream

    stream = make_stream("Night", 0, 2)
    engine = TTTEngine(source_model())
    with pytest.raises(ValueError, match=r"frames are ndarray float32 .*valid: uint8"):
        engine.infer(stream.rgb.astype(np.float32) / 255, 0, [0, 1])
    with pytest.raises(ValueError, match=r"cost_ms: k = -5; valid: a whole count ≥ 0"):
        load_profile("reference-cpu2").cost_ms(1, -5, "mae")
    with pytest.raises(ValueError, match=r"task_names = \[\]; valid: a non-empty list"):
        run_leaderboard(out_dir=tmp_path, task_names=[], progress=False)
    frame = frame_from_stream(stream, 1)._replace(K=np.full((3, 3), np.nan, np.float32))
    with pytest.raises(ValueError, match=r"frame 1: the intrinsics K is not a finite 3 × 3 matrix"):
        engine.adapt(frame, 1)


def test_an_env_pickles_after_reset_and_says_when_its_tables_do_not_replay(
    tmp_path: Path,
) -> None:
    """``pickle.dumps(env)`` failed after ``reset()`` (a lambda in the table backend); an env
    given ``tables=`` whose stream had no table there stepped live silently (the GUIDE's own
    snippet did); a missing checkpoint was accepted at ``gym.make``."""
    import pickle

    env = gym.make("UT3Stream-Night-v0", split="test", backend="table")
    env.reset(options={"stream_seed": 1})
    env.step(1)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.unwrapped.length == env.unwrapped.length
    mine = gym.make("UT3Stream-Night-v0", split="test", tables=str(tmp_path), backend="auto")
    with pytest.warns(UserWarning, match=r"stream 999 of 100 frames \(test split\) steps live"):
        mine.reset(options={"stream_seed": 999})  # no table anywhere
    with pytest.raises(FileNotFoundError, match=r"checkpoint='.*nope\.pt' is missing"):
        gym.make("UT3Stream-Night-v0", checkpoint=str(tmp_path / "nope.pt"))


def test_more_api_arguments_are_checked_where_they_enter(tmp_path: Path) -> None:
    """``ttt_curve(objectives=[])`` meant every objective and ``every=0`` was a slice error;
    ``calibrate(net, [])`` numpy's concatenate error and ``stream_stats(batch=0)`` a range
    error; ``tau(True)`` was q = 1; ``load_table`` of a string path an AttributeError;
    ``run_leaderboard(workers=0)`` was accepted."""
    from tests.model.test_byo_model import TinyNet
    from ut3_gym.leaderboard.board import run_leaderboard
    from ut3_gym.model.calibration import calibrate, stream_stats
    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.ttt.curves import ttt_curve
    from ut3_gym.world.stream import make_stream

    with pytest.raises(ValueError, match=r"objectives = \[\]; valid: a non-empty list"):
        ttt_curve(source_model(), "Night", seeds=[0], objectives=[], length=2)
    with pytest.raises(ValueError, match=r"every = 0; valid: an integer ≥ 1"):
        ttt_curve(source_model(), "Night", seeds=[0], length=2, every=0)
    with pytest.raises(ValueError, match=r"calibrate: streams must be a non-empty list"):
        calibrate(TinyNet(), [])
    rgb = make_stream("Clear", 7, length=2).rgb
    with pytest.raises(ValueError, match=r"stream_stats: batch = 0"):
        stream_stats(TinyNet(), rgb, 7, batch=0)
    with pytest.raises(ValueError, match=r"tau: q = True: input should be a valid number"):
        _calibration().tau(True)  # type: ignore[arg-type]
    assert tables.load_table(str(SHIPPED)).key.seed == 100
    with pytest.raises(ValueError, match=r"workers = 0; valid: an integer ≥ 1"):
        run_leaderboard(out_dir=tmp_path, workers=0, progress=False)
