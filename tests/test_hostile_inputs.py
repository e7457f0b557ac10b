"""Hostile and broken inputs: bad values are refused before the work, nothing corrupt is used
silently, caches heal, files get the user's umask, pool workers die with their parent."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

import ut3_gym
from ut3_gym._internal.files import atomic_write
from ut3_gym._internal.paths import PROFILES_DIR
from ut3_gym.cli.app import _own_error, build_parser, main
from ut3_gym.envs.lam import UT3StreamEnv
from ut3_gym.model.checkpoint import SOURCE_CHECKPOINT, CheckpointError, load_checkpoint
from ut3_gym.model.pretrain import PretrainConfig, _resume_state
from ut3_gym.replay import tables
from ut3_gym.replay.table_backend import TableBackend
from ut3_gym.tasks import ENVS_DIR, SeedSplits, TaskSpec, parse_task, tasks
from ut3_gym.ttt.cost import load_profile
from ut3_gym.world.recorded import RecordedDataError

ROOT = Path(__file__).resolve().parent.parent
CLEAR = (ENVS_DIR / "clear.toml").read_text()


def _env_with_pythonpath() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    return env


# -- 14.2 task names ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["../../x", "x/Night", "My Drive", "", "1st", "a-b", "Night.v2"])
def test_task_names_are_identifiers(name: str, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not an identifier"):
        TaskSpec(name=name, shift="none", seeds=SeedSplits((1,), (2,), (3,)))
    path = tmp_path / "t.toml"
    path.write_text(CLEAR.replace('name = "Clear"', f"name = {json.dumps(name)}"))
    with pytest.raises(ValueError, match=r"t\.toml: task name"):
        parse_task(path)


def test_bad_files_in_envs_folders_are_skipped_with_a_warning(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "My Drive.toml").write_text(CLEAR.replace('name = "Clear"\n', ""))
    (tmp_path / "evil.toml").write_text(CLEAR.replace('"Clear"', '"../../x"'))
    (tmp_path / "broken.toml").write_text("name = \n")
    (tmp_path / "good.toml").write_text(CLEAR.replace('"Clear"', '"Clear2"'))
    monkeypatch.setenv("UT3_GYM_ENVS", str(tmp_path))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        known = tasks()
    messages = " ".join(str(w.message) for w in caught)
    assert "Clear2" in known and not any("/" in n or " " in n for n in known)
    assert "My Drive.toml" in messages and "evil.toml" in messages
    assert "broken.toml" in messages and "line 1" in messages
    # `import ut3_gym` registers the env ids of every task: it must survive the folder.
    out = subprocess.run(
        [
            sys.executable,
            "-c",
            "import ut3_gym, gymnasium as g; print(g.spec('UT3Stream-Clear2-v0').id)",
        ],
        env={**_env_with_pythonpath(), "UT3_GYM_ENVS": str(tmp_path)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert "UT3Stream-Clear2-v0" in out.stdout
    assert not (tmp_path.parent.parent / "x").exists()


# -- 14.3 a corrupt table is an error under every backend --------------------------------------
@pytest.mark.parametrize("backend", ["auto", "table"])
def test_corrupt_table_is_an_error_under_every_backend(backend: str, tmp_path: Path) -> None:
    src = tables.SHIPPED_TABLES / "Night" / "1-100.npy"
    (tmp_path / "Night").mkdir()
    data = bytearray(src.read_bytes())
    data[-5] ^= 0xFF
    (tmp_path / "Night" / src.name).write_bytes(bytes(data))
    shutil.copy(src.with_suffix(".json"), tmp_path / "Night" / src.with_suffix(".json").name)
    env = gym.make("UT3Stream-Night-v0", split="test", backend=backend, tables=str(tmp_path))
    with pytest.raises(tables.TableError, match=r"1-100\.npy.*sha256 .*≠.*ut3-gym tabulate"):
        env.reset(options={"stream_seed": 1})
    if backend == "auto":  # where no table exists, auto plays live
        short = gym.make("UT3Stream-Night-v0", length=3, tables=str(tmp_path)).unwrapped
        short.reset(options={"stream_seed": 1})
        assert not isinstance(short._backend, TableBackend)


# -- 14.4 a truncated pretraining state heals ---------------------------------------------------
@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 truncated", None])
def test_truncated_pretraining_state_is_rebuilt(content: bytes | None, tmp_path: Path) -> None:
    cfg = PretrainConfig()
    state = tmp_path / "state.pt"
    if content is None:  # a readable file that lacks the optimizer state
        torch.save({"cfg": json.dumps(cfg.__dict__, sort_keys=True), "step": 3}, state)
    else:
        state.write_bytes(content)
    with pytest.warns(UserWarning, match=r"state\.pt is unreadable.*starting over"):
        assert _resume_state(state, cfg) is None
    assert not state.exists()
    assert _resume_state(state, cfg) is None  # and the next run starts cleanly


# -- 14.5 profiles and checkpoint manifests ----------------------------------------------------
SHIPPED_PROFILE = json.loads((PROFILES_DIR / "reference-cpu2.json").read_text())


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"ms_inference": 0}, "field 'ms_inference'"),
        ({"ms_inference": -1.0}, "field 'ms_inference'"),
        ({"ms_inference": math.nan}, "field 'ms_inference'"),
        ({"ms_inference": math.inf}, "field 'ms_inference'"),
        ({"ms_inference": True}, "field 'ms_inference'"),
        ({"ms_inference": "9"}, "field 'ms_inference'"),
        ({"ms_step": {"mae": 1.0, "photo": 1.0, "photo+mae": 0.0}}, r"field 'ms_step\.photo\+mae'"),
        ({"ms_step": {}}, "field 'ms_step'"),  # one objective is enough (registry)
        ({"ms_step": None}, "field 'ms_step'"),
        ({"ms_inference": None}, "field 'ms_inference'"),
        ({"resolution": [64.0, 224]}, "field 'resolution.0'"),
        ({"threads": "2"}, "field 'threads'"),
        ({"overclocked": True}, "unknown field 'overclocked'"),
        ({"sha256": "0" * 64}, "recorded sha256"),
    ],
)
def test_bad_profiles_are_refused(change: dict, needle: str, tmp_path: Path) -> None:
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({**SHIPPED_PROFILE, **change}))
    with pytest.raises(ValueError, match=needle) as err:
        load_profile(str(path))
    assert "mine.json" in str(err.value) and "\n" not in str(err.value)
    missing = tmp_path / "missing.json"
    missing.write_text(json.dumps({k: v for k, v in SHIPPED_PROFILE.items() if k != "ms_step"}))
    with pytest.raises(ValueError, match=r"missing\.json: field 'ms_step' is required"):
        load_profile(str(missing))


def test_a_profile_of_another_resolution_is_refused(tmp_path: Path) -> None:
    """Row 11: a profile measured at another resolution was used anyway."""
    path = tmp_path / "wide.json"
    path.write_text(json.dumps({**SHIPPED_PROFILE, "resolution": [128, 448], "name": "wide"}))
    with pytest.raises(ValueError, match="measured at 128×448 px"):
        gym.make("UT3Stream-Night-v0", profile=str(path))
    gym.make("UT3Stream-Night-v0", profile=str(path), cost="measured")  # no profile cost used


def test_truncated_profile_names_its_file_and_digest_checks(tmp_path: Path) -> None:
    text = (PROFILES_DIR / "reference-cpu2.json").read_text()
    path = tmp_path / "cut.json"
    path.write_text(text[: len(text) // 2])
    with pytest.raises(ValueError, match=r"cut\.json: not valid JSON.*calibrate"):
        load_profile(str(path))
    profile = load_profile("reference-cpu2")
    good = tmp_path / "good.json"
    good.write_text(json.dumps({**json.loads(profile.to_json()), "sha256": profile.digest()}))
    assert load_profile(str(good)).digest() == profile.digest()


def test_checkpoint_without_a_checked_manifest_is_refused(tmp_path: Path) -> None:
    ckpt = tmp_path / "source.pt"
    shutil.copy(SOURCE_CHECKPOINT, ckpt)
    with pytest.raises(CheckpointError, match=r"source\.pt has no manifest.*ut3-gym pretrain"):
        load_checkpoint(ckpt)
    manifest = json.loads(SOURCE_CHECKPOINT.with_suffix(".json").read_text())
    del manifest["sha256"]
    ckpt.with_suffix(".json").write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError, match=r"records no sha256"):
        load_checkpoint(ckpt)
    shutil.copy(SOURCE_CHECKPOINT.with_suffix(".json"), ckpt.with_suffix(".json"))
    assert load_checkpoint(ckpt).sha256 == load_checkpoint().sha256


# -- 14.6 env values -----------------------------------------------------------------------------
@pytest.mark.parametrize("lam", [-1.0, math.nan, math.inf, -math.inf, True, 1e308, "1e-4"])
def test_bad_lam_is_refused(lam: float) -> None:
    with pytest.raises(ValueError, match="field 'lam'"):
        UT3StreamEnv(task="Night", lam=lam)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"length": 2.9}, "length"),
        ({"length": 10**9}, "length"),  # row 5: refused at once, not rendered until OOM
        ({"threads": 100_000}, "threads"),
        ({"render_ttt": "no"}, "render_ttt"),  # row 11: "no" was True
        ({"ttt_config": {"lr": 1.0}}, "ttt_config"),  # row 10: a dict, not a TTTConfig
        ({"split": "tests"}, "split"),
        ({"backend": "gpu"}, "backend"),
        ({"cost": "free"}, "cost"),
        ({"ttt_init": "hot"}, "ttt_init"),
        ({"render_mode": "ansi"}, "render_mode"),
    ],
)
def test_env_kwargs_pass_one_schema(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=f"field '{field}'") as err:
        gym.make("UT3Stream-Night-v0", **kwargs)
    assert "\n" not in str(err.value)


@pytest.fixture(scope="module")
def short_env() -> Any:
    return gym.make("UT3Stream-Clear-v0", length=3, backend="live").unwrapped


@pytest.mark.parametrize(
    "action", [True, False, np.array([3]), math.nan, 3.0, "1", None, np.float32(2), np.bool_(1)]
)
def test_bad_actions_are_refused(short_env: Any, action: Any) -> None:
    short_env.reset(options={"stream_seed": 0})
    with pytest.raises(ValueError, match=r"action must be an integer in \[0, 6\]"):
        short_env.step(action)


@pytest.mark.parametrize("action", [np.int64(3), np.array(3), np.uint8(0), 6])
def test_integer_actions_are_accepted(short_env: Any, action: Any) -> None:
    short_env.reset(options={"stream_seed": 0})
    assert short_env.step(action)[4]["frame"] == 0


@pytest.mark.parametrize("options", [3, "stream_seed", [("stream_seed", 1)]])
def test_reset_options_must_be_a_mapping(short_env: Any, options: Any) -> None:
    with pytest.raises(TypeError, match="options must be a mapping"):
        short_env.reset(options=options)


@pytest.mark.parametrize("seed", [True, -1, 1.0, "1", np.float64(2), 2**40])
def test_bad_stream_seeds_are_refused(short_env: Any, seed: Any) -> None:
    with pytest.raises(ValueError, match="field 'stream_seed'"):
        short_env.reset(options={"stream_seed": seed})


def test_unknown_reset_options_name_the_valid_ones(short_env: Any) -> None:
    with pytest.raises(ValueError, match=r"unknown field 'seed'.*valid fields: \['stream_seed'\]"):
        short_env.reset(options={"seed": 1})


# -- 14.7 CLI arguments --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "argv",
    [
        ["render", "--length", "0"],
        ["render", "--length", "1"],
        ["tabulate", "--task", "Night", "--length", "1"],
        ["pretrain", "--steps", "0"],
        ["pretrain", "--steps", "-5"],
        ["pretrain", "--batch", "0"],
        ["pretrain", "--streams", "0"],
        ["pretrain", "--stream-length", "1"],
        ["ttt-curve", "--every", "0"],
        ["render", "--frames", "-3"],
        ["bench", "world", "--frames", "0"],
        ["calibrate", "--threads", "-1"],
        ["tabulate", "--task", "Night", "--threads", "0"],
        ["tabulate", "--task", "Night", "--workers", "0"],
        ["leaderboard", "--workers", "0"],
        ["tabulate", "--task", "Night", "--seeds", "1,,2"],
        ["tabulate", "--task", "Night", "--seeds", "1,-2"],
        ["eval-source", "--seeds", ","],
        ["render", "--seed", "-1"],
        ["train-scheduler", "--timesteps", "0"],
    ],
)
def test_bad_cli_arguments_are_refused_up_front(argv: list[str], capsys: Any) -> None:
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(argv)
    assert exc.value.code == 2
    assert "argument" in capsys.readouterr().err


def test_unwritable_out_fails_at_once(tmp_path: Path, capsys: Any) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    t0 = time.perf_counter()
    rc = main(["tabulate", "--task", "Night", "--seeds", "1", "--out", str(blocker / "tables")])
    err = capsys.readouterr().err
    assert rc == 2 and "a-file is a file, not a folder" in err and len(err.splitlines()) == 1
    assert time.perf_counter() - t0 < 60  # refused before any tabulation (minutes)


@pytest.mark.parametrize("kind", ["missing", "empty", "bad-toml"])
def test_policies_folder_is_checked(kind: str, tmp_path: Path, capsys: Any) -> None:
    folder = tmp_path / "entries"
    if kind != "missing":
        folder.mkdir()
    if kind == "bad-toml":
        (folder / "mine.toml").write_text('name = "x"\npolicy = \n')
    rc = main(["leaderboard", "--policies", str(folder), "--out", str(tmp_path / "board")])
    err = capsys.readouterr().err
    needle = {"missing": "does not exist", "empty": "holds no entry", "bad-toml": "line 2"}[kind]
    assert rc == 2 and needle in err and len(err.splitlines()) == 1
    if kind == "bad-toml":
        assert "mine.toml" in err


@pytest.mark.parametrize(
    "err",
    [
        tables.TableError("t"),
        CheckpointError("c"),
        RecordedDataError("r"),
        FileNotFoundError("f"),
        PermissionError("p"),
        ValueError("v"),
    ],
)
def test_own_errors_are_one_line(err: BaseException) -> None:
    assert _own_error(err)


def test_cli_error_is_one_line_without_traceback(tmp_path: Path) -> None:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "ut3_gym.cli",
            "eval-source",
            "--checkpoint",
            str(tmp_path / "x.pt"),
        ],
        env=_env_with_pythonpath(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert "x.pt does not exist" in out.stderr


# -- 14.8 the runner's pool workers exit when their parent dies -----------------------------------
PARENT = """
import os, time
from ut3_gym._internal.runner import run_jobs

if __name__ == "__main__":
    jobs = run_jobs(os.getpid, [()] * 4, workers=2)  # the one runner: tabulation, the board
    pids = {next(jobs)[1] for _ in range(4)}
    print(" ".join(map(str, pids)), flush=True)
    time.sleep(600)  # the pool stays open while the generator waits
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie waiting for its (gone) parent to reap it counts as exited
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return True


BESIDE = """
import os, time
from ut3_gym._internal.runner import Beside

def pid_then_sleep():
    print(os.getpid(), flush=True)
    time.sleep(600)

if __name__ == "__main__":
    Beside(pid_then_sleep)  # the board's clocks run so, beside the λ and streaming boards
    time.sleep(600)
"""


@pytest.mark.parametrize("runner", ["run_jobs", "Beside"])
def test_workers_exit_when_their_parent_is_killed(runner: str, tmp_path: Path) -> None:
    script = tmp_path / "parent.py"
    script.write_text(PARENT if runner == "run_jobs" else BESIDE)
    proc = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=_env_with_pythonpath()
    )
    try:
        assert proc.stdout is not None
        workers = [int(p) for p in proc.stdout.readline().split()]
        assert workers and all(_alive(p) for p in workers)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 30
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in workers)
    finally:
        proc.kill()


# -- 14.9 files get the user's umask ---------------------------------------------------------------
@pytest.mark.parametrize(("umask", "mode"), [(0o002, 0o664), (0o022, 0o644), (0o077, 0o600)])
def test_written_files_follow_the_umask(umask: int, mode: int, tmp_path: Path) -> None:
    old = os.umask(umask)
    try:
        path = tmp_path / "sub" / "f.bin"
        atomic_write(path, lambda f: f.write(b"x"))
        shipped = tables.load_table(tables.SHIPPED_TABLES / "Night" / "1-100.npy")
        table = tables.write_table(tmp_path, shipped.key, np.array(shipped.data), {})
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == mode
    assert table.stat().st_mode & 0o777 == mode
    assert table.with_suffix(".json").stat().st_mode & 0o777 == mode


# -- concurrency and determinism ----------------------------------------------------------------
def test_concurrent_writers_never_leave_a_mixed_file(tmp_path: Path) -> None:
    from concurrent.futures import ThreadPoolExecutor

    path = tmp_path / "shared.bin"

    def write_many(tag: int) -> None:
        for _ in range(30):
            atomic_write(path, lambda f: [f.write(bytes([tag]) * 4096) for _ in range(16)])

    with ThreadPoolExecutor(4) as pool:
        list(pool.map(write_many, [1, 2, 3, 4]))
    data = path.read_bytes()
    assert len(data) == 65536 and len(set(data)) == 1
    assert not [p for p in tmp_path.iterdir() if p.name != "shared.bin"]  # no temp file left


EPISODE = """
import sys, gymnasium as gym, ut3_gym
class Cycle:
    def __init__(self): self.t = 0
    def act(self, obs, info):
        self.t += 1
        return [0, 3, 0, 6, 5][self.t % 5]
env = gym.make("UT3Stream-Night-v0", split="test", backend="table")
trace = ut3_gym.rollout(env, Cycle(), stream_seed=1).drop(columns="wall_ms")
sys.stdout.write(trace.to_csv(index=False))
"""


def test_episodes_are_bit_identical_across_processes() -> None:
    other = subprocess.run(
        [sys.executable, "-c", EPISODE],
        env=_env_with_pythonpath(),
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    here: dict[str, Any] = {}
    exec(EPISODE.replace("sys.stdout.write(", "result = ("), here)
    assert here["result"] == other and len(other.splitlines()) == 101


# -- row 4: a diverging adaptation is an error, never a reward ---------------------------------


@pytest.mark.parametrize(
    "change, needle",
    [
        ({"lr": 1e30}, "'lr'"),
        ({"lr": math.inf}, "'lr'"),
        ({"lr": math.nan}, "'lr'"),
        ({"lr": 0.0}, "'lr'"),
        ({"bn_momentum": math.nan}, "'bn_momentum'"),
        ({"bn_momentum": 5.0}, "'bn_momentum'"),
        ({"lambda_uss": -1.0}, "'lambda_uss'"),
        ({"lr": "1e-5"}, "'lr'"),
        ({"lr": True}, "'lr'"),
    ],
)
def test_ttt_settings_are_validated(change: dict, needle: str) -> None:
    from ut3_gym.ttt.engine import TTTConfig

    with pytest.raises(ValueError, match=needle) as err:
        TTTConfig(**change)
    assert "\n" not in str(err.value)


def test_a_non_finite_prediction_is_an_error_not_a_skipped_frame() -> None:
    """A NaN depth used to score as "no ground truth": the cost-only reward, i.e. a diverging
    adaptation earned reward. Now the env raises, naming the divergence."""
    import copy

    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.ttt.engine import DivergedError

    torch.set_num_threads(1)
    broken = copy.deepcopy(source_model())
    with torch.no_grad():
        for p in broken.model.parameters():
            p.fill_(math.nan)
    env = gym.make("UT3Stream-Clear-v0", length=3, backend="live", source=broken).unwrapped
    with pytest.raises(DivergedError, match="not finite"):  # the first observation infers
        env.reset(options={"stream_seed": 0})
        env.step(0)


# -- rows 5, 7, 12: command lines refused before any work, in one true line --------------------


@pytest.mark.parametrize(
    "argv",
    [
        ["render", "--length", "1000000000"],  # row 5: 23.8 GB, OOM-killed after 97 s
        ["ttt-curve", "--ks", "1000000"],
        ["tabulate", "--task", "Night", "--threads", "100000"],
        ["tabulate", "--task", "Night", "--seeds", "1,99999999999"],
        ["leaderboard", "--speeds", "1e-9"],  # row 7: was refused only after the λ board
        ["leaderboard", "--speeds", "nan"],
        ["leaderboard", "--fresh", "100000"],
        ["ttt-curve", "--lr", "inf"],
        ["ttt-curve", "--bn-momentum", "nan"],
        ["render", "--frames", "1000"],
    ],
)
def test_sizes_are_bounded_at_the_parser(argv: list[str], capsys: Any) -> None:
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(argv)
    assert exc.value.code == 2
    assert "argument" in capsys.readouterr().err


def _forbid(monkeypatch: pytest.MonkeyPatch, target: str) -> None:
    """Make ``target`` (``module:function``) fail the test if the command reaches it."""
    import importlib

    module, _, name = target.partition(":")

    def reached(*args: Any, **kwargs: Any) -> None:
        raise AssertionError(f"{target} ran: the command was not refused before its work")

    monkeypatch.setattr(importlib.import_module(module), name, reached)


TRAIN = "ut3_gym.agents.sb3.train:train_scheduler"


@pytest.mark.parametrize(
    "argv, work, needle",
    [
        (["pretrain", "--out", "{dir}"], "ut3_gym.model.pretrain:pretrain", "is a folder"),
        (["calibrate", "--name", "/proc/nope"], "ut3_gym.ttt.cost:measure_profile", "plain name"),
        (
            ["calibrate", "--name", "x", "--out", "{dir}"],
            "ut3_gym.ttt.cost:measure_profile",
            "folder",
        ),
        (["train-scheduler", "--set", "n_envs=0"], TRAIN, "n_envs"),
        (["train-scheduler", "--set", "timesteps=-5"], TRAIN, "timesteps"),
        (["train-scheduler", "--set", "gamma=nan"], TRAIN, "gamma"),
        (["train-scheduler", "--set", "nope=1"], TRAIN, "KEY one of"),
        (["render", "--out", ""], "ut3_gym.world:make_stream", "--out is empty"),
        (["render", "--out", "{dir}"], "ut3_gym.world:make_stream", "is a folder"),
        (["eval-source", "--checkpoint", "{dir}"], "ut3_gym.model.evaluate:eval_source", "folder"),
        (["eval-source", "--tasks", "Nigth"], "ut3_gym.model.evaluate:eval_source", "valid"),
        (["tabulate", "--seeds", "1"], "ut3_gym.replay.tabulate:tabulate", "needs --task"),
        (["ttt-curve", "--bn-momentum", "5"], "ut3_gym.ttt.curves:ttt_curve", "bn_momentum"),
        (["ttt-curve", "--lr", "100"], "ut3_gym.ttt.curves:ttt_curve", "'lr'"),
        (["export", "--format", "folder", "--out", "{file}"], "ut3_gym.world:make_stream", "file"),
    ],
)
def test_commands_are_refused_before_their_work(
    argv: list[str], work: str, needle: str, tmp_path: Path, capsys: Any, monkeypatch: Any
) -> None:
    _forbid(monkeypatch, work)
    (tmp_path / "f").write_text("")
    argv = [a.format(dir=tmp_path, file=tmp_path / "f") for a in argv]
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert needle in err and "error:" in err and len(err.strip().splitlines()) == 1, err


def test_an_entry_with_no_seeds_is_refused_before_the_board(
    tmp_path: Path, capsys: Any, monkeypatch: Any
) -> None:
    """Row 8: the board ran, wrote its files, then an IndexError and no LEADERBOARD.md."""
    _forbid(monkeypatch, "ut3_gym.leaderboard.board:evaluate")
    (tmp_path / "e.toml").write_text('name = "e"\npolicy = "never"\nseeds = []\n')
    rc = main(["leaderboard", "--policies", str(tmp_path), "--tasks", "Clear", "--speeds", "none"])
    err = capsys.readouterr().err
    assert rc == 2 and "seeds" in err and "e.toml" in err


def test_a_k_outside_the_k_set_is_refused_before_any_episode(
    tmp_path: Path, capsys: Any, monkeypatch: Any
) -> None:
    """A setting with k = 3 (not an action: the k-set is 1, 2, 4, 8, 16) failed at its first
    episode; it is refused before any, naming the entry, the setting and the valid k."""
    _forbid(monkeypatch, "ut3_gym.leaderboard.evaluation:jobs_for")
    (tmp_path / "e.toml").write_text(
        'name = "e"\npolicy = "always"\nparams = [{ k = 4 }, { k = 3 }]\n'
    )
    argv = ["leaderboard", "--policies", str(tmp_path), "--tasks", "Clear", "--speeds", "none"]
    rc = main([*argv, "--out", str(tmp_path / "board")])
    err = capsys.readouterr().err
    assert rc == 2 and "e.toml" in err and "setting 1 (k=3)" in err, err
    assert "valid k: 1, 2, 4, 8, 16" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "board" / "LEADERBOARD.md").exists()


def test_a_full_device_is_reported_not_printed_as_written(capsys: Any) -> None:
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full here")
    rc = main(["render", "--task", "Clear", "--length", "2", "--frames", "1", "--out", "/dev/full"])
    captured = capsys.readouterr()
    assert rc == 2 and "error:" in captured.err and "wrote" not in captured.out


def test_a_sheet_path_without_png_is_refused(tmp_path: Path, capsys: Any) -> None:
    rc = main(
        [
            "render",
            "--task",
            "Clear",
            "--length",
            "2",
            "--frames",
            "1",
            "--out",
            str(tmp_path / "s"),
        ]
    )
    # Every file a command writes is named by its own suffix (the twenty-fourth probe: a sheet
    # named "s" had been a PNG without one, and eval-source's CSV could be named *.png).
    assert rc == 2 and "render writes a .png file; name it *.png" in capsys.readouterr().err
    assert not (tmp_path / "s").exists() and not (tmp_path / "s.png").exists()


def test_a_huge_train_range_in_a_task_file_is_refused(tmp_path: Path) -> None:
    """Row 5: ``train = "0:30000000"`` made every ``import ut3_gym`` take 13 s and 2.8 GB."""
    path = tmp_path / "big.toml"
    path.write_text(
        CLEAR.replace('name = "Clear"', 'name = "Big"').replace('"100:1100"', '"0:30000000"')
    )
    with pytest.raises(ValueError, match="at most"):
        parse_task(path)


@pytest.mark.parametrize("case", ["redefines", "twice", "missing"])
def test_a_bad_envs_folder_warns_and_never_breaks_the_cli(case: str, tmp_path: Path) -> None:
    """Row 6: ``import ut3_gym`` raised and ``ut3-gym --help`` exited 1 with a traceback."""
    folder = tmp_path / "envs"
    if case != "missing":
        folder.mkdir()
    if case == "redefines":
        (folder / "night.toml").write_text(
            (ENVS_DIR / "night.toml").read_text().replace("lam = 1e-4", "lam = 2e-4")
        )
    if case == "twice":
        for name in ("a.toml", "b.toml"):
            (folder / name).write_text(CLEAR.replace('name = "Clear"', 'name = "Twin"'))
    out = subprocess.run(
        [sys.executable, "-m", "ut3_gym.cli", "--help"],
        env={**_env_with_pythonpath(), "UT3_GYM_ENVS": str(folder)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr and out.stderr.count("Warning") == 1, out.stderr
    assert {"redefines": "redefines", "twice": "b.toml", "missing": "not a folder"}[
        case
    ] in out.stderr


def test_a_swapped_manifest_names_the_table_this_file_should_hold(tmp_path: Path) -> None:
    """Row 12: the rebuild hint named the seed of the manifest swapped in."""
    src = tables.SHIPPED_TABLES / "Night"
    (tmp_path / "Night").mkdir()
    shutil.copy(src / "1-100.npy", tmp_path / "Night" / "1-100.npy")
    shutil.copy(src / "2-100.json", tmp_path / "Night" / "1-100.json")
    env = gym.make("UT3Stream-Night-v0", split="test", tables=str(tmp_path)).unwrapped
    with pytest.raises(tables.TableError, match="--seeds 1 ") as err:
        env.reset(options={"stream_seed": 1})
    assert "seed 2 ≠ 1" in str(err.value)


def test_a_streaming_scheduler_on_a_lambda_env_names_its_protocol() -> None:
    from ut3_gym.agents.registry import make_policy
    from ut3_gym.tasks import POLICIES_DIR

    policy = make_policy("sb3", path=str(POLICIES_DIR / "sb3_ppo_streaming.zip"))
    env = gym.make("UT3Stream-Night-v0", split="test")
    with pytest.raises(ValueError, match="streaming protocol"):
        policy.reset(env)


def test_a_missing_model_names_every_place_looked() -> None:
    from ut3_gym.agents.registry import make_policy
    from ut3_gym.tasks import POLICIES_DIR

    with pytest.raises(FileNotFoundError, match="relative to the working directory") as err:
        make_policy("sb3", path="mine/none.zip")
    assert str(POLICIES_DIR / "mine" / "none.zip") in str(err.value)


# -- the second probe's cases ------------------------------------------------------------------


@pytest.mark.parametrize(
    "policy", ["shutil:rmtree", "os:system", "subprocess:Popen", "builtins:open"]
)
def test_an_entry_names_only_policy_classes(policy: str, tmp_path: Path) -> None:
    """A data file must not name any callable and have the board call it with its params."""
    from ut3_gym.leaderboard.entries import load_entry

    victim = tmp_path / "victim"
    victim.mkdir()
    (tmp_path / "e.toml").write_text(
        f'name = "a"\npolicy = "{policy}"\nparams = [{{ path = "{victim}" }}]\n'
    )
    with pytest.raises(ValueError, match="not a policy class"):
        load_entry(tmp_path / "e.toml")
    assert victim.is_dir()


def test_trust_is_said_at_the_top_of_an_entry_only(tmp_path: Path) -> None:
    from ut3_gym.leaderboard.entries import load_entry

    (tmp_path / "e.toml").write_text(
        'name = "a"\npolicy = "sb3"\nparams = [{ path = "x.zip", trusted = true }]\n'
    )
    with pytest.raises(ValueError, match="top-level `trusted = true`"):
        load_entry(tmp_path / "e.toml")


@pytest.mark.parametrize(
    "change, needle",
    [
        ({"policy_kwargs": {"net_arch": [20000, 20000]}}, "net_arch"),  # plain JSON, no pickle
        ({"policy_kwargs": {"net_arch": [-5]}}, "net_arch"),
        ({"n_steps": 10**13}, "n_steps"),
        ({"n_steps": 100_000, "n_envs": 256}, "n_steps × n_envs"),
    ],
)
def test_plain_fields_of_an_sb3_zip_are_bounded(change: dict, needle: str, tmp_path: Path) -> None:
    import zipfile

    from ut3_gym.agents.registry import make_policy
    from ut3_gym.agents.sb3.load import UnsafeModelError
    from ut3_gym.tasks import POLICIES_DIR

    out = tmp_path / "m.zip"
    with zipfile.ZipFile(POLICIES_DIR / "sb3_ppo.zip") as src, zipfile.ZipFile(out, "w") as dst:
        for name in src.namelist():
            blob = src.read(name)
            if name == "data":
                blob = json.dumps({**json.loads(blob), **change}).encode()
            dst.writestr(name, blob)
    with pytest.raises(UnsafeModelError, match=needle):
        make_policy("sb3", path=str(out))


@pytest.mark.parametrize("value", [math.nan, math.inf, -5.0])
def test_a_crafted_table_with_a_matching_checksum_is_refused(value: float, tmp_path: Path) -> None:
    """A manifest whose sha256 matches crafted cells put NaN, −inf or +4.99 into rewards."""
    from ut3_gym._internal.files import sha256_file

    src = tables.SHIPPED_TABLES / "Night"
    (tmp_path / "Night").mkdir()
    cells = np.load(src / "1-100.npy")
    cells["exact"][5, 0] = value  # abs_rel of the source weights on frame 5
    np.save(tmp_path / "Night" / "1-100.npy", cells)
    manifest = json.loads((src / "1-100.json").read_text())
    manifest["sha256"] = sha256_file(tmp_path / "Night" / "1-100.npy")
    (tmp_path / "Night" / "1-100.json").write_text(json.dumps(manifest))
    env = gym.make("UT3Stream-Night-v0", split="test", tables=str(tmp_path))
    with pytest.raises(tables.TableError, match=r"no tabulation writes|without abs_rel"):
        env.reset(options={"stream_seed": 1})


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["pretrain", "--out", "{tmp}/ck.json"], "name it *.pt"),  # the manifest overwrote it
        (["ttt-curve", "--out", "{tmp}/data.png"], "name it *.csv"),  # the PNG overwrote the CSV
        (["train-scheduler", "--out", "{tmp}/m.json"], "name it *.zip"),
        (["export", "--format", "folder", "--out", "{tmp}/full"], "not empty"),
        (["leaderboard", "--workers", "256"], "--workers 256"),
        (["train-scheduler", "--set", "n_epochs=inf"], "n_epochs"),
        (["train-scheduler", "--set", "n_envs=1e400"], "n_envs"),
    ],
)
def test_outputs_and_sizes_that_would_lose_or_exhaust(
    argv: list[str], needle: str, tmp_path: Path, capsys: Any
) -> None:
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "poses.txt").write_text("mine")
    rc = main([a.format(tmp=tmp_path) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert (tmp_path / "full" / "poses.txt").read_text() == "mine"


def test_a_diverging_ttt_curve_is_one_line(capsys: Any, monkeypatch: Any) -> None:
    from ut3_gym.ttt.engine import DivergedError

    def diverge(*args: Any, **kwargs: Any) -> None:
        raise DivergedError("stream 1 frame 0: TTT step 3 of 4 has loss nan")

    monkeypatch.setattr("ut3_gym.ttt.curves.ttt_curve", diverge)
    rc = main(["ttt-curve", "--task", "Rainy", "--lr", "10"])
    err = capsys.readouterr().err
    assert (rc == 2 and "diverged" not in err.lower()) or "loss nan" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("kind", ["fifo", "devzero", "deep"])
def test_odd_files_in_an_envs_folder_are_skipped(kind: str, tmp_path: Path) -> None:
    folder = tmp_path / "envs"
    folder.mkdir()
    if kind == "fifo":
        os.mkfifo(folder / "a.toml")
    elif kind == "devzero":
        (folder / "a.toml").symlink_to("/dev/zero")
    else:
        (folder / "a.toml").write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    out = subprocess.run(
        [sys.executable, "-m", "ut3_gym.cli", "--help"],
        env={**_env_with_pythonpath(), "UT3_GYM_ENVS": str(folder)},
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0 and "a.toml skipped" in out.stderr, out.stderr


def test_recorded_depth_of_no_valid_value_is_refused(tmp_path: Path) -> None:
    """A mis-scaled dataset scored every frame as "no ground truth" and beat the right one."""
    from ut3_gym.tasks import folder_task
    from ut3_gym.world import make_stream
    from ut3_gym.world.recorded import write_folder

    write_folder(make_stream("Clear", 0, length=3), tmp_path)
    for p in (tmp_path / "depth").iterdir():
        if p.suffix == ".npy":
            np.save(p, np.full_like(np.load(p), 1e308, dtype=np.float64))
    spec = folder_task(tmp_path, "folder", name="Scaled", length=3)
    with pytest.raises(RecordedDataError, match="depth_scale"):
        make_stream(spec, 0, 3, use_cache=False)


# -- the third probe: totals, not only items ---------------------------------------------------
def test_settings_files_are_regular_and_small(tmp_path: Path) -> None:
    """A FIFO entry file blocked the board forever and /dev/zero exhausted memory: every TOML
    file is read only when it is a regular file of ≤ 1 MiB."""
    from ut3_gym._internal.files import read_toml

    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match="is not a regular file"):
        read_toml(fifo)
    if Path("/dev/zero").exists():
        with pytest.raises(ValueError, match="is not a regular file"):
            read_toml("/dev/zero")
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (2 << 20))
    with pytest.raises(ValueError, match="at most 1048576"):
        read_toml(big)
    (tmp_path / "bad.toml").write_bytes(b'name = "\xff"\n')
    with pytest.raises(ValueError, match=r"bad\.toml: not UTF-8"):
        read_toml(tmp_path / "bad.toml")
    (tmp_path / "deep.toml").write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ValueError, match=r"deep\.toml"):
        read_toml(tmp_path / "deep.toml")


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('name = "never"\npolicy = "always"\nparams = [{ k = 1 }]\n', "must play policy 'never'"),
        ('name = "o2"\npolicy = "oracle"\n', "bound = true"),
        ('name = "s"\npolicy = "never"\nseeds = [1, 1]\n', "repeats a seed"),
        ('name = "q"\npolicy = "quantile"\nparams = [{ reset_below = nan }]\n', "finite"),
        ('name = "d"\npolicy = "never"\ndescription = "' + "x" * 3000 + '"\n', "description"),
        ('name = "r"\npolicy = "..mod:Cls"\n', "absolute module"),
        ('name = "m"\npolicy = "always"\nparams = [' + "{ k = 1 }, " * 1001 + "]\n", "params"),
    ],
)
def test_entries_that_would_corrupt_or_stall_the_board_are_refused(
    text: str, needle: str, tmp_path: Path
) -> None:
    """The probe: a user entry named `never` replaced the board's zero, an unbounded oracle was
    ranked, repeated seeds weighted one episode thrice, a NaN threshold never fired, 20 000
    settings queued 160 000 episodes."""
    from ut3_gym.leaderboard import load_entry

    (tmp_path / "e.toml").write_text(text)
    with pytest.raises(ValueError, match=needle):
        load_entry(tmp_path / "e.toml")


def test_a_policy_returning_no_integer_is_refused_not_coerced() -> None:
    """``int(act(...))`` turned "3" into 3, True into 1 and 5.9 into 5."""

    class Bad:
        def __init__(self, value: Any) -> None:
            self.value = value

        def act(self, obs: Any, info: Any) -> Any:
            return self.value

    env = gym.make("UT3Stream-Clear-v0")
    for value in ("3", True, 5.9, None):
        with pytest.raises(ValueError, match="action must be an integer"):
            ut3_gym.rollout(env, Bad(value), stream_seed=100)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"tables": "/nonexistent-folder"}, "not a folder"),
        ({"objective": ""}, "objective"),
        ({"profile": ""}, "profile"),
    ],
)
def test_env_settings_that_silently_fell_back_are_refused(kwargs: dict, needle: str) -> None:
    with pytest.raises((ValueError, OSError), match=needle):
        gym.make("UT3Stream-Clear-v0", **kwargs)


def test_a_bool_is_no_reset_seed_and_folder_is_a_reserved_task_name(tmp_path: Path) -> None:
    env = gym.make("UT3Stream-Clear-v0")
    with pytest.raises(ValueError, match=r"seed must be an integer in 0 …"):
        env.reset(seed=True)
    env.reset(seed=np.int64(3))  # numpy integers are integers
    (tmp_path / "f.toml").write_text('name = "Folder"\nshift = "fog"\n')
    with pytest.raises(ValueError, match="taken by a built-in id"):
        ut3_gym.register_task_file(tmp_path / "f.toml")


# -- the fourth probe ------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "sibling"),
    [
        (["pretrain", "--out", "{d}/m.pt", "--steps", "1"], "m.json"),
        (["ttt-curve", "--task", "Clear", "--out", "{d}/c.csv"], "c.png"),
        (["train-scheduler", "--timesteps", "8192", "--out", "{d}/s.zip"], "s.toml"),
    ],
)
def test_a_users_file_beside_a_new_output_is_never_replaced(
    argv: list[str], sibling: str, tmp_path: Path, capsys: Any
) -> None:
    """pretrain, ttt-curve and train-scheduler replaced a user's m.json, c.png or s.toml."""
    (tmp_path / sibling).write_text("USER")
    rc = main([a.replace("{d}", str(tmp_path)) for a in argv])
    assert rc == 2 and "is not this command's earlier output" in capsys.readouterr().err
    assert (tmp_path / sibling).read_text() == "USER"


def test_training_settings_that_need_gigabytes_are_refused_before_work(capsys: Any) -> None:
    rc = main(["train-scheduler", "--set", "n_steps=1000000", "--set", "n_envs=256"])
    assert rc == 2 and "n_steps × n_envs = 256000000 transitions" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("module", "source", "needle"),
    [
        ("unittest.__main__", None, "a __main__ module is a program"),
        ("badsyn", "def f(:\n", "importing badsyn failed (SyntaxError"),
        ("badimp", "from os import nothing_here\n", "importing badimp failed (ImportError"),
        ("exits", "raise SystemExit(2)\n", "importing exits failed (SystemExit"),
    ],
)
def test_a_plugin_that_cannot_import_is_one_entry_error(
    module: str, source: str | None, needle: str, tmp_path: Path
) -> None:
    from ut3_gym.leaderboard import load_entry

    if source is not None:
        (tmp_path / f"{module}.py").write_text(source)
    (tmp_path / "e.toml").write_text(f'name = "x"\npolicy = "{module}:P"\n')
    with pytest.raises(ValueError, match=re.escape(needle)):
        load_entry(tmp_path / "e.toml")


def test_protocol_records_are_checked_when_registered() -> None:
    import dataclasses

    from ut3_gym.envs.protocols import PROTOCOLS, register_protocol

    lam = PROTOCOLS["lambda"]
    for change, needle in [
        ({"name": ""}, "name ''"),
        ({"name": "x", "id_prefix": "a/b"}, "id_prefix 'a/b'"),
        ({"name": "x"}, "taken by protocol 'lambda'"),
        ({"name": "x", "id_prefix": "X", "entry_point": "os system"}, "entry_point"),
    ]:
        with pytest.raises(ValueError, match=re.escape(needle)):
            register_protocol(dataclasses.replace(lam, **change))
    with pytest.raises(ValueError, match="Protocol record"):
        register_protocol({"name": "x"})  # type: ignore[arg-type]
    assert "x" not in PROTOCOLS


def test_more_fourth_probe_inputs_are_refused(tmp_path: Path, capsys: Any) -> None:
    from ut3_gym.leaderboard import load_entry

    argv = ["leaderboard", "--tasks", ",", "--speeds", "none", "--out", str(tmp_path / "o")]
    with pytest.raises(SystemExit):
        main(argv)  # an empty task list is no "every task"
    assert "names nothing" in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"integer in 0 … 9223372036854775807"):
        gym.make("UT3Stream-Clear-v0").reset(seed=2**64)
    (tmp_path / "e.toml").write_text(
        'name = "u"\npolicy = "random"\nparams = [{ p = 0.5, k = 16 }, { p = 0.5, k = 16 }]\n'
    )
    with pytest.raises(ValueError, match="repeats a setting"):
        load_entry(tmp_path / "e.toml")
    (tmp_path / "t.toml").write_text('name = "Dup"\nshift = "fog"\n[seeds]\nval = [7, 7, 8]\n')
    with pytest.raises(ValueError, match="seed 7 is given twice"):
        ut3_gym.register_task_file(tmp_path / "t.toml")


def test_a_task_files_profile_is_checked_when_the_file_is_read(tmp_path: Path) -> None:
    """A task file naming `profile = "/etc/passwd"` was accepted and refused only at make."""
    shipped = (ROOT / "envs" / "foggy.toml").read_text().replace('"Foggy"', '"Prof"')
    assert 'profile = "reference-cpu2"' in shipped
    for ref in ("/etc/passwd", "nope", str(tmp_path / "missing.json")):
        text = shipped.replace('profile = "reference-cpu2"', f'profile = "{ref}"')
        (tmp_path / "p.toml").write_text(text)
        with pytest.raises(ValueError, match=r"neither a shipped profile|a path without"):
            ut3_gym.register_task_file(tmp_path / "p.toml")


# Fifth round: what the fourth probe left open.


@pytest.mark.parametrize("env_id", ["UT3Stream-Night-v0", "UT3StreamRT-Night-v0"])
def test_numpy_integers_are_integers_for_constructor_keywords(env_id: str) -> None:
    env = gym.make(env_id, length=np.int64(3), threads=np.int32(1))
    assert type(env.unwrapped.length) is int and type(env.unwrapped.threads) is int
    with pytest.raises(ValueError, match="length"):
        gym.make(env_id, length=np.bool_(True))  # a bool is no length, numpy's or Python's


@pytest.mark.parametrize("env_id", ["UT3Stream-Night-v0", "UT3StreamRT-Night-v0"])
def test_a_step_after_the_episode_ended_is_gymnasiums_reset_needed(env_id: str) -> None:
    env = gym.make(env_id, length=2, disable_env_checker=True).unwrapped
    with pytest.raises(gym.error.ResetNeeded, match="before step"):
        env.step(0)
    env.reset(seed=0)
    env.step(0)
    env.step(0)
    with pytest.raises(gym.error.ResetNeeded, match="its 2 frames were played"):
        env.step(0)
    with pytest.raises(RuntimeError):  # still a RuntimeError, as before
        env.step(0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"betas": [0.9, "a"]}, "optimizer_kwargs.betas"),
        ({"eps": math.nan}, "optimizer_kwargs.eps"),
    ],
)
def test_sb3_optimizer_kwargs_errors_name_the_field(kwargs: dict, field: str) -> None:
    from ut3_gym.agents.sb3.refs import UnsafeModelError, _policy_kwargs

    with pytest.raises(UnsafeModelError, match=re.escape(f"field '{field}': Value error, must")):
        _policy_kwargs({"optimizer_kwargs": kwargs})
    assert _policy_kwargs({"optimizer_kwargs": {"betas": (0.9, 0.99), "eps": 1e-5}})
