"""What the eleventh probe left open and the twelfth independent probe found, each now a rule
(docs/RELIABILITY.md, *Rules added after the twelfth probe*)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest

from ut3_gym._internal.schema import SchemaError
from ut3_gym.cli.app import main
from ut3_gym.world.recorded.common import RecordedDataError


@pytest.fixture(scope="module")
def shift(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("shift") / "s"
    argv = ["export", "--task", "Night", "--length", "4", "--format", "shift"]
    assert main([*argv, "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("value", [["heavy fog"], 3, {"a": "fog"}, True])
def test_a_shift_attribute_that_is_no_string_is_refused(
    shift: Path, tmp_path: Path, value: Any
) -> None:
    """``weather_coarse: ["heavy fog"]`` was read as ``str(["heavy fog"])``: a fog label."""
    data = tmp_path / "s"
    shutil.copytree(shift, data)
    path = data / "det_2d.json"
    labels = json.loads(path.read_text())
    labels["frames"][1]["attributes"]["weather_coarse"] = value
    path.write_text(json.dumps(labels))
    env = gym.make("UT3Stream-Folder-v0", path=str(data), format="shift", length=4)
    with pytest.raises(RecordedDataError, match=r"attribute weather_coarse is a .*not a string"):
        env.reset(seed=0)


def test_a_depth_scale_its_layout_never_reads_is_refused(shift: Path, tmp_path: Path) -> None:
    """``depth_scale`` on a ``shift`` (or ``kitti``) task was accepted and ignored."""
    with pytest.raises(SchemaError, match=r"reads no depth_scale .* only folder takes one"):
        gym.make("UT3Stream-Folder-v0", path=str(shift), format="shift", depth_scale=0.01)
    task = tmp_path / "t.toml"
    task.write_text(
        f'kind = "folder"\n[folder]\npath = "{shift}"\nformat = "shift"\ndepth_scale = 0.01\n'
    )
    from ut3_gym.tasks.files import parse_task

    with pytest.raises(ValueError, match=r"t\.toml: .*reads no depth_scale"):
        parse_task(task)
    task.write_text(f'kind = "folder"\n[folder]\npath = "{shift}"\nformat = "shift"\n')
    assert parse_task(task).folder is not None  # the layout's own unit when none is given


@pytest.mark.parametrize("kind", ["loop", "file", "dangling"])
def test_a_cache_variable_that_is_no_folder_is_named(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    """A link-loop ``$UT3_GYM_CACHE`` made ``render`` name the stream file under it."""
    cache = tmp_path / "cache"
    if kind == "loop":
        cache.symlink_to(cache)
    elif kind == "file":
        cache.write_text("x\n")
    else:
        cache.symlink_to(tmp_path / "nowhere")
    monkeypatch.setenv("UT3_GYM_CACHE", str(cache))
    out = tmp_path / "r.png"
    assert main(["render", "--task", "Night", "--length", "3", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"$UT3_GYM_CACHE = {cache} is" in err and "streams" not in err
    assert not out.exists()
    assert main(["info"]) == 0  # info reports it, never fails on it
    assert "point UT3_GYM_CACHE at a folder" in capsys.readouterr().out


def test_a_killed_exports_partial_folder_is_removed(tmp_path: Path) -> None:
    """A killed ``export`` left ``.<out>.partial-<pid>`` for good; the next export to the same
    name removes it (marked, its pid gone), never a user's folder of that name."""
    dead = tmp_path / ".data.partial-999999999"  # past any pid_max: no such process
    users = tmp_path / ".data.partial-999999998"  # no marker: a user's
    for d in (dead, users):
        d.mkdir()
        (d / "x.png").write_bytes(b"x")
    (dead / ".ut3-gym-staging").write_text("999999999\n")
    argv = ["export", "--task", "Night", "--length", "3", "--format", "folder"]
    assert main([*argv, "--out", str(tmp_path / "data")]) == 0
    assert not dead.exists() and (users / "x.png").exists()
    assert not list((tmp_path / "data").rglob(".ut3-gym-staging"))  # the result is unmarked
    assert sorted(p.name for p in tmp_path.iterdir()) == [".data.partial-999999998", "data"]
    assert str(os.getpid()) not in " ".join(p.name for p in tmp_path.iterdir())


# -- the twelfth probe ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def layouts(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A 4-frame Night recording in each layout, as ``export`` writes it."""
    root = tmp_path_factory.mktemp("layouts")
    for fmt in ("folder", "kitti", "shift"):
        argv = ["export", "--task", "Night", "--length", "4", "--format", fmt]
        assert main([*argv, "--out", str(root / fmt)]) == 0
    return {fmt: root / fmt for fmt in ("folder", "kitti", "shift")}


def _copy_of(layouts: dict[str, Path], fmt: str, tmp_path: Path) -> Path:
    data = tmp_path / fmt
    shutil.copytree(layouts[fmt], data, symlinks=True)
    return data


def _make(data: Path, fmt: str) -> Any:
    env = gym.make("UT3Stream-Folder-v0", path=str(data), format=fmt, length=3)
    env.reset(seed=0)
    return env


def _set_calib(data: Path, name: str, key: str, value: str) -> None:
    path = data / "2011_09_26" / name
    lines = [ln for ln in path.read_text().splitlines() if not ln.startswith(f"{key}:")]
    path.write_text("\n".join([*lines, f"{key}: {value}"]) + "\n")


@pytest.mark.parametrize(
    ("name", "key", "value", "needle"),
    [
        ("calib_cam_to_cam.txt", "S_rect_02", "0 0", "S_rect_02 = .*whole numbers of pixels"),
        ("calib_cam_to_cam.txt", "S_rect_02", "inf inf", "S_rect_02 holds .*finite"),
        ("calib_cam_to_cam.txt", "S_rect_02", "nan nan", "S_rect_02 holds .*finite"),
        ("calib_cam_to_cam.txt", "R_rect_00", " ".join(["0"] * 9), "R_rect_00 = .*not a rotation"),
        ("calib_cam_to_cam.txt", "R_rect_00", " ".join(["nan"] * 9), "R_rect_00 holds .*finite"),
        ("calib_velo_to_cam.txt", "R", " ".join(["0"] * 9), r"velo_to_cam\.txt: R = .*rotation"),
        ("calib_velo_to_cam.txt", "T", "inf 0 0", r"velo_to_cam\.txt: T holds .*finite"),
        ("calib_imu_to_velo.txt", "R", " ".join(["1e300"] * 9), "R holds .*finite"),
    ],
)
def test_kitti_calibration_is_checked_key_by_key(
    layouts: dict[str, Path], tmp_path: Path, name: str, key: str, value: str, needle: str
) -> None:
    """Zero or infinite sides were a ZeroDivisionError or OverflowError traceback, a singular
    rotation a bare "Singular matrix", a NaN rotation every pose silently unknown."""
    data = _copy_of(layouts, "kitti", tmp_path)
    _set_calib(data, name, key, value)
    with pytest.raises(RecordedDataError, match=needle):
        _make(data, "kitti")


def test_a_npy_header_that_stops_mid_tuple_is_named(
    layouts: dict[str, Path], tmp_path: Path
) -> None:
    """numpy's header parser raised tokenize.TokenError, which escaped as a traceback."""
    data = _copy_of(layouts, "folder", tmp_path)
    header = b"{'descr': '<f8', 'fortran_order': False, 'shape': (64, 224"
    header += b" " * ((64 - (12 + len(header) + 1) % 64) % 64) + b"\n"
    npy = next((data / "depth").glob("*.npy"))
    npy.write_bytes(b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header)
    with pytest.raises(RecordedDataError, match=f"cannot read {npy}"):
        _make(data, "folder")


@pytest.mark.parametrize("kind", ["fifo", "zero"])
def test_an_archive_that_is_no_regular_file_is_refused(
    layouts: dict[str, Path], tmp_path: Path, kind: str
) -> None:
    """A FIFO named img.zip blocked forever; a link to /dev/zero read until memory ran out."""
    data = _copy_of(layouts, "shift", tmp_path)
    (data / "img.zip").unlink()
    if kind == "fifo":
        os.mkfifo(data / "img.zip")
    else:
        (data / "img.zip").symlink_to("/dev/zero")
    with pytest.raises(RecordedDataError, match=r"img\.zip is not a regular file"):
        gym.make("UT3Stream-Folder-v0", path=str(data), format="shift", length=3)


def test_a_shift_depth_that_is_a_jpeg_is_refused(layouts: dict[str, Path], tmp_path: Path) -> None:
    """JPEG bytes decoded to a 24-bit code and scored (Abs Rel 90 where the data gives 0.5)."""
    import zipfile

    import cv2
    import numpy as np

    data = _copy_of(layouts, "shift", tmp_path)
    with zipfile.ZipFile(data / "depth.zip") as z:
        members = {n: z.read(n) for n in z.namelist()}
    name = sorted(n for n in members if n.endswith("_depth_front.png"))[1]
    png = cv2.imdecode(np.frombuffer(members[name], np.uint8), cv2.IMREAD_UNCHANGED)
    members[name] = cv2.imencode(".jpg", png)[1].tobytes()
    with zipfile.ZipFile(data / "depth.zip", "w") as z:
        for n, blob in members.items():
            z.writestr(n, blob)
    with pytest.raises(RecordedDataError, match="is a JPEG; depth must be a lossless PNG"):
        _make(data, "shift")


@pytest.mark.parametrize("fmt", ["folder", "shift", "kitti"])
def test_poses_past_float32_range_are_refused(
    layouts: dict[str, Path], tmp_path: Path, fmt: str
) -> None:
    """Poses finite in float64 became ±inf once made relative and stored as float32; the
    photometric objective then fell back to mae silently."""
    data = _copy_of(layouts, fmt, tmp_path)
    if fmt == "folder":
        poses = data / "poses.txt"
        lines = poses.read_text().splitlines()
        lines[0] = "1 0 0 1e300 0 1 0 0 0 0 1 0"
        poses.write_text("\n".join(lines) + "\n")
    elif fmt == "shift":

        def edit(labels: dict[str, Any]) -> None:
            labels["frames"][0]["extrinsics"]["location"] = [-3e38, 0, 0]
            labels["frames"][1]["extrinsics"]["location"] = [3e38, 0, 0]

        path = data / "det_2d.json"
        labels = json.loads(path.read_text())
        edit(labels)
        path.write_text(json.dumps(labels))
    else:
        packet = sorted(data.rglob("oxts/data/*.txt"))[0]
        values = packet.read_text().split()
        values[2] = "1e308"  # the altitude
        packet.write_text(" ".join(values) + "\n")
    with pytest.raises(RecordedDataError, match="not finite within float32 range"):
        _make(data, fmt)


def test_an_unknown_pose_may_be_twelve_nans(layouts: dict[str, Path], tmp_path: Path) -> None:
    """Twelve ``nan`` could never be an unknown pose (its last row was set to 0 0 0 1)."""
    data = _copy_of(layouts, "folder", tmp_path)
    poses = data / "poses.txt"
    n = len(poses.read_text().splitlines())
    poses.write_text("\n".join([" ".join(["nan"] * 12)] * n) + "\n")
    env = _make(data, "folder")
    import numpy as np

    assert np.isnan(env.unwrapped._stream.poses).all()


@pytest.mark.parametrize("path", ["~nosuchuser12/x", "loop"])
def test_a_task_path_that_cannot_be_resolved_is_skipped_or_named(tmp_path: Path, path: str) -> None:
    """``~nosuchuser`` or a link loop in a task file's path broke ``import ut3_gym`` and
    ``--help`` (a RuntimeError), and ``gym.make`` by path."""
    from ut3_gym.tasks.catalog import _load_tasks

    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    where = str(tmp_path / "loop") if path == "loop" else path
    folder = tmp_path / "envs"
    folder.mkdir()
    (folder / "t.toml").write_text(
        f'name = "T17"\nkind = "folder"\n[folder]\npath = "{where}"\nformat = "folder"\n'
    )
    with pytest.warns(UserWarning, match=r"t\.toml skipped"):
        assert _load_tasks(str(folder), lenient=True) == {}
    with pytest.raises(ValueError, match=r"names no user|link loop"):
        gym.make("UT3Stream-Folder-v0", path=where, format="folder")


def test_an_out_under_an_unknown_user_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["render", "--task", "Night", "--length", "3", "--out", "~nosuchuser12/x.png"]
    assert main(argv) == 2
    assert "~nosuchuser12 names no user's home folder" in capsys.readouterr().err


def test_the_sequence_bound_counts_depth_too(
    layouts: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The 4 GiB bound counted RGB only (3 B/px) while depth was held as float64 (8 B/px):
    12 frames of 8192² took 5.6 GB before failing. Depth is float32 and counted."""
    import numpy as np

    from ut3_gym.world import recorded

    data = _copy_of(layouts, "folder", tmp_path)
    from ut3_gym.tasks.spec import RecordedSpec

    source = RecordedSpec(str(data), "folder")
    raw = recorded.read_sequence(source, ".", 64, 224, 3)
    assert all(d is not None and d.dtype == np.float32 for d in raw.depth)
    monkeypatch.setattr(recorded.files, "MAX_SEQUENCE_BYTES", 2 * 64 * 224 * 3 + 64 * 224 * 4)
    with pytest.raises(RecordedDataError, match="frames and depth"):  # RGB alone would fit
        recorded.read_sequence(source, ".", 64, 224, 2)


def test_a_device_out_for_a_folder_is_called_a_device(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["export", "--task", "Night", "--length", "3", "--format", "folder"]
    assert main([*argv, "--out", "/dev/full"]) == 2
    assert "/dev/full is a device; export writes a folder" in capsys.readouterr().err


@pytest.mark.parametrize("seeds", ["[0]", "0", '"0:1"'])
def test_seeds_that_are_no_table_are_named(
    layouts: dict[str, Path], tmp_path: Path, seeds: str
) -> None:
    from ut3_gym.tasks.files import parse_task

    path = tmp_path / "t1.toml"
    path.write_text(
        f'name = "T1"\nkind = "folder"\nseeds = {seeds}\n[folder]\npath = "{layouts["folder"]}"\n'
        'format = "folder"\n'
    )
    with pytest.raises(ValueError, match=r"t1\.toml \[seeds\] must be a table with keys"):
        parse_task(path)


def test_tabulate_reads_every_recorded_stream_before_any_work(
    layouts: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Stream 0 was tabulated (minutes at real sizes) before stream 1's bad depth was read."""
    import sys

    from ut3_gym.replay.tabulate import tabulate
    from ut3_gym.tasks import add_task
    from ut3_gym.tasks.files import parse_task

    monkeypatch.setattr(sys.modules["ut3_gym.tasks.catalog"], "_USER_TASKS", {})
    two = tmp_path / "two"
    for seq in ("a", "b"):
        shutil.copytree(layouts["folder"], two / seq)
    next((two / "b" / "depth").glob("*.npy")).write_text("garbage\n")
    (tmp_path / "two.toml").write_text(
        f'name = "TwelfthTwo"\nkind = "folder"\nlength = 3\n[folder]\npath = "{two}"\n'
        'format = "folder"\n'
    )
    add_task(parse_task(tmp_path / "two.toml"))
    out = tmp_path / "tables"
    with pytest.raises(RecordedDataError, match=r"b/depth/.*\.npy"):
        tabulate("TwelfthTwo", [0, 1], out_dir=out, progress=False, workers=1)
    assert not out.exists() or not any(out.iterdir())


def test_minor_rules_of_the_twelfth_probe(layouts: dict[str, Path], tmp_path: Path) -> None:
    """A SHIFT frame numbered in Arabic-Indic digits is no frame; a folder task's description
    has the synthetic tasks' cap."""
    data = _copy_of(layouts, "shift", tmp_path)
    import zipfile

    with zipfile.ZipFile(data / "img.zip", "a") as z:
        first = sorted(z.namelist())[0]
        z.writestr("0000-seq/" + "٠" * 7 + "٩_img_front.jpg", z.read(first))
    env = _make(data, "shift")
    assert len(env.unwrapped._stream) == 3
    from ut3_gym.tasks.files import folder_task

    with pytest.raises(SchemaError, match="description"):
        folder_task(layouts["folder"], "folder", description="x" * 2001)


# -- the thirteenth probe ------------------------------------------------------------------------


def _zip_with_data(src: Path, out: Path, edit: Any) -> Path:
    import zipfile

    with zipfile.ZipFile(src) as z:
        members = {n: z.read(n) for n in z.namelist()}
    data = json.loads(members["data"])
    edit(data)
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(out, "w") as z:
        for name, blob in members.items():
            z.writestr(name, blob)
    return out


def test_an_sb3_zip_naming_an_env_imports_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A plain ``env = "evil:Evil-v0"`` in a zip's data reached SB3's ``gym.make``, which
    imported ``evil`` (an untrusted entry ran code); now every field SB3 never saves is refused."""
    from ut3_gym.agents.sb3.load import UnsafeModelError, load_sb3
    from ut3_gym.tasks import POLICIES_DIR

    marker = tmp_path / "PWNED"
    (tmp_path / "evil12.py").write_text(f"open({str(marker)!r}, 'w').write('x')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    for key, value in (("env", "evil12:Evil-v0"), ("device", "cuda"), ("policy", "x")):
        model = _zip_with_data(
            POLICIES_DIR / "sb3_ppo.zip",
            tmp_path / f"{key}.zip",
            lambda d, field={key: value}: d.update(field),
        )
        with pytest.raises(UnsafeModelError, match=f"holds {key} = .*SB3 never saves"):
            load_sb3(model, "ppo")
        assert not marker.exists()


def test_set_overrides_are_checked_together() -> None:
    """``--set n_steps=1000000 --set n_envs=1`` was refused against the default n_envs = 4
    (and accepted in the other order)."""
    from ut3_gym.cli.app import build_parser
    from ut3_gym.cli.commands import scheduler_config

    for order in (["n_steps=1000000", "n_envs=1"], ["n_envs=1", "n_steps=1000000"]):
        argv = ["train-scheduler", *(a for item in order for a in ("--set", item))]
        cfg = scheduler_config(build_parser().parse_args(argv))
        assert (cfg.n_steps, cfg.n_envs) == (1_000_000, 1)
    argv = ["train-scheduler", "--set", "n_steps=1000000", "--set", "n_envs=2"]
    with pytest.raises(ValueError, match=r"n_steps=1000000 --set n_envs=2: .*2000000 transitions"):
        scheduler_config(build_parser().parse_args(argv))


@pytest.mark.parametrize("name", ["nothere.zip", "sb3_ppo.zip"])
def test_a_relative_model_path_resolves_beside_its_entry_only(tmp_path: Path, name: str) -> None:
    """A missing model's error named neither the entry nor the setting, and a relative path
    missing beside the entry fell back to a shipped model of that name (played as the user's)."""
    from ut3_gym.leaderboard.entries import load_entry

    (tmp_path / "mine.toml").write_text(
        f'name = "mine"\npolicy = "sb3"\nparams = [{{ path = "{name}", algo = "ppo" }}]\n'
    )
    with pytest.raises(FileNotFoundError, match=rf"mine\.toml: params\[0\]: .*{tmp_path / name}"):
        load_entry(tmp_path / "mine.toml")


def test_a_profile_cost_for_no_objective_is_refused(tmp_path: Path) -> None:
    from ut3_gym._internal.paths import PROFILES_DIR
    from ut3_gym.ttt.cost import load_profile

    profile = json.loads((PROFILES_DIR / "reference-cpu2.json").read_text())
    profile["ms_step"]["photometric_typo"] = 1.0
    profile.pop("sha256", None)
    (tmp_path / "p.json").write_text(json.dumps(profile))
    with pytest.raises(SchemaError, match=r"ms_step names no objective \['photometric_typo'\]"):
        load_profile(tmp_path / "p.json")


def test_a_folder_filled_meanwhile_is_left_to_the_run_that_filled_it(tmp_path: Path) -> None:
    """Two exports into one --out: the loser printed a bare 'Directory not empty'."""
    from ut3_gym._internal.files import staged_folder

    out = tmp_path / "data"
    with (
        pytest.raises(FileExistsError, match="written by another run meanwhile"),
        staged_folder(out) as stage,
    ):
        (stage / "mine.txt").write_text("mine\n")
        out.mkdir()
        (out / "theirs.txt").write_text("theirs\n")
    assert [p.name for p in out.iterdir()] == ["theirs.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["data"]


# -- the fourteenth probe ------------------------------------------------------------------------


def _global_blob(module: str, name: str) -> dict[str, str]:
    """A serialized field whose pickle only *names* ``module.name`` (a GLOBAL, no call)."""
    import base64

    mod, attr = module.encode(), name.encode()
    blob = b"\x80\x04\x8c" + bytes([len(mod)]) + mod + b"\x8c" + bytes([len(attr)]) + attr
    blob += b"\x93."
    return {":type:": "<class 'abc.ABCMeta'>", ":serialized:": base64.b64encode(blob).decode()}


@pytest.mark.parametrize(
    ("key", "value", "needle"),
    [
        # SB3 copies every field onto the model: BatchNorm1d(seed) was called with 2·10⁸.
        ("set_random_seed", ("torch.nn.modules.batchnorm", "BatchNorm1d"), "attributes of PPO"),
        # Identity in place of set_parameters: the weights were never loaded, silently.
        ("set_parameters", ("torch.nn.modules.linear", "Identity"), "attributes of PPO"),
        ("predict", None, "attributes of PPO"),  # a plain value shadowing a method
        ("my_field", ("torch.nn.modules.linear", "Identity"), r"needs unpickling .*my_field"),
    ],
)
def test_an_sb3_zip_field_never_shadows_what_sb3_calls(
    tmp_path: Path, key: str, value: Any, needle: str
) -> None:
    from ut3_gym.agents.sb3.load import UnsafeModelError, load_sb3
    from ut3_gym.tasks import POLICIES_DIR

    field = {key: _global_blob(*value) if value else 5}
    model = _zip_with_data(
        POLICIES_DIR / "sb3_ppo.zip", tmp_path / "m.zip", lambda d: d.update(field)
    )
    with pytest.raises(UnsafeModelError, match=needle):
        load_sb3(model, "ppo")


# -- the fifteenth probe -------------------------------------------------------------------------


def test_sb3s_own_vec_env_seeds_are_accepted() -> None:
    """SB3's ``VecEnv.seed(None)`` draws up to 2³² − 1 (and adds each env's index); the
    README's make_vec_env snippet failed about half the time on the 31-bit bound."""
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env("ut3_gym:UT3Stream-Foggy-v0", n_envs=2)
    venv.seed(2**32 - 1)
    obs = venv.reset()
    assert obs.shape[0] == 2
    with pytest.raises(ValueError, match="seed must be an integer"):
        gym.make("UT3Stream-Foggy-v0").reset(seed=-1)


def test_an_objective_without_tables_steps_live_or_says_so() -> None:
    """``objective='mae'`` on a test stream was a 'stale table' error whose rebuild hint
    could not help (tables hold the task's own objective)."""
    from ut3_gym.replay.tables import TableError

    env = gym.make("UT3Stream-Night-v0", split="test", objective="mae", length=3)
    env.reset(options={"stream_seed": 1})
    assert env.unwrapped.replay_table is None  # auto: live, as for warm init
    env = gym.make("UT3Stream-Night-v0", split="test", objective="mae", backend="table")
    with pytest.raises(TableError, match=r"tables hold the task's own TTT settings .*'live'"):
        env.reset(options={"stream_seed": 1})


def test_scheduler_settings_that_train_differently_are_refused() -> None:
    """``--timesteps 64`` trained PPO's whole 8 192-step rollout (2 min) and recorded 64."""
    from ut3_gym.cli.app import build_parser
    from ut3_gym.cli.commands import scheduler_config

    with pytest.raises(ValueError, match=r"--timesteps 64: .*less than one PPO rollout"):
        scheduler_config(build_parser().parse_args(["train-scheduler", "--timesteps", "64"]))
    argv = ["train-scheduler", "--timesteps", "64", "--set", "n_steps=16", "--set", "n_envs=4"]
    with pytest.raises(ValueError, match=r"batch_size = 1024 is larger than one rollout"):
        scheduler_config(build_parser().parse_args(argv))  # SB3 would train on 64 and say 1024
    argv += ["--set", "batch_size=64"]
    assert scheduler_config(build_parser().parse_args(argv)).timesteps == 64
    argv = ["train-scheduler", "--algo", "dqn", "--timesteps", "4096"]
    assert scheduler_config(build_parser().parse_args(argv)).algo == "dqn"


def test_a_rebuild_hint_names_the_models_own_out(tmp_path: Path) -> None:
    """Followed as given, a user's model's hint would have rewritten the shipped one."""
    from ut3_gym.agents.sb3.config import SchedulerConfig, default_out, rebuild_command

    cfg = SchedulerConfig(timesteps=8192)
    assert rebuild_command(cfg, tmp_path / "m.zip").endswith(f"--out {tmp_path / 'm.zip'}")
    assert "--out" not in rebuild_command(cfg, default_out(cfg))


def test_an_off_policy_zip_is_not_taken_for_vecnormalize(tmp_path: Path) -> None:
    """DQN always keeps ``_last_original_obs``: a DQN model from train-scheduler was refused as
    trained under VecNormalize."""
    from ut3_gym.agents.sb3.load import trained_under_vecnormalize
    from ut3_gym.tasks import POLICIES_DIR

    model = _zip_with_data(
        POLICIES_DIR / "sb3_ppo.zip",
        tmp_path / "m.zip",
        lambda d: d.update({"_last_original_obs": [[0.0]]}),
    )
    assert trained_under_vecnormalize(model, "dqn") == ""
    assert "normalized training" in trained_under_vecnormalize(model, "ppo")


def test_an_sb3_zip_with_no_envs_is_refused(tmp_path: Path) -> None:
    """A DQN zip with n_envs = 0 was a ZeroDivisionError traceback in SB3's replay buffer."""
    from ut3_gym.agents.sb3.load import UnsafeModelError, load_sb3
    from ut3_gym.tasks import POLICIES_DIR

    model = _zip_with_data(
        POLICIES_DIR / "sb3_ppo.zip", tmp_path / "m.zip", lambda d: d.update({"n_envs": 0})
    )
    with pytest.raises(UnsafeModelError, match=r"n_envs = 0; valid: an integer in 1 … 256"):
        load_sb3(model, "ppo")


def test_bench_frames_only_where_they_count(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "env", "--task", "Night", "--frames", "4"]) == 2
    assert "bench env runs a fixed workload" in capsys.readouterr().err


def test_a_folder_task_takes_the_benchmarks_lambda(layouts: dict[str, Path]) -> None:
    """The README gives every id's λ as 1e-4 /ms; a folder task (or a task file without [env]
    lam) defaulted to 1e-3."""
    env = gym.make("UT3Stream-Folder-v0", path=str(layouts["kitti"]), format="kitti")
    assert env.unwrapped.lam == 1e-4


# -- the sixteenth probe -------------------------------------------------------------------------


def test_an_integer_weight_is_the_default_ttt_config() -> None:
    """``TTTConfig(lambda_photo=1)`` equals the default but hashed apart from it (1 ≠ 1.0 in
    JSON): the shipped table was called stale, with a rebuild hint that changed nothing."""
    from ut3_gym.ttt.engine import TTTConfig

    assert TTTConfig(lambda_photo=1, lr=1).digest() == TTTConfig(lr=1.0).digest()
    env = gym.make("UT3Stream-Night-v0", ttt_config=TTTConfig(lambda_photo=1))
    env.reset(seed=0)
    assert env.unwrapped.replay_table is not None


def test_another_networks_table_is_named_so_and_never_replayed(tmp_path: Path) -> None:
    """A checkpoint of other weights met the shipped table and was told it was stale (its
    hint would rebuild it for the shipped network); ``auto`` now steps live."""
    import copy

    import torch

    from ut3_gym.model.checkpoint import source_from_model, source_model
    from ut3_gym.replay.tables import ForeignTableError

    shipped = source_model()
    model = copy.deepcopy(shipped.model)
    with torch.no_grad():
        next(model.parameters()).add_(1e-3)
    mine = source_from_model(model, shipped.calibration)
    env = gym.make("UT3Stream-Night-v0", split="test", source=mine, length=3)
    env.reset(options={"stream_seed": 1})
    assert env.unwrapped.replay_table is None  # live
    env = gym.make("UT3Stream-Night-v0", source=mine)  # the train split: covered, but not mine
    env.reset(seed=0)
    assert env.unwrapped.replay_table is None
    env = gym.make("UT3Stream-Night-v0", split="test", source=mine, backend="table")
    with pytest.raises(ForeignTableError, match=r"holds another network's weights.*--checkpoint"):
        env.reset(options={"stream_seed": 1})


def test_the_fresh_board_honours_no_clocks(tmp_path: Path) -> None:
    """``--fresh`` played every clock despite ``--no-clocks``, and its fresh.json dropped
    ``--speeds`` and ``--no-clocks`` from the command it recorded."""
    argv = ["leaderboard", "--tasks", "Night", "--speeds", "none", "--no-clocks"]
    argv += ["--fresh", "1", "--fresh-length", "4", "--out", str(tmp_path)]
    assert main(argv) == 0
    fresh = tmp_path / "fresh"
    assert not (fresh / "clocks.csv").exists()
    assert "Asynchronous" not in (fresh / "LEADERBOARD.md").read_text()
    command = json.loads((fresh / "fresh.json").read_text())["command"]
    assert command.endswith(f"--tasks Night --speeds none --no-clocks --out {tmp_path}")
    assert "python leaderboard/run.py` (the same" not in (tmp_path / "LEADERBOARD.md").read_text()


# -- the seventeenth probe -----------------------------------------------------------------------


def test_numpy_ttt_settings_are_plain_floats() -> None:
    """``TTTConfig(lambda_photo=np.int64(1))`` was accepted, then ``reset()`` died in the
    digest (``int64 is not JSON serializable``)."""
    import numpy as np

    from ut3_gym.ttt.engine import TTTConfig

    assert TTTConfig(lambda_photo=np.int64(1)).digest() == TTTConfig().digest()
    assert isinstance(TTTConfig(lr=np.float32(1e-5)).lr, float)
    env = gym.make("UT3Stream-Night-v0", ttt_config=TTTConfig(bn_momentum=np.float64(0.3)))
    env.reset(seed=0)
    assert env.unwrapped.replay_table is not None


@pytest.mark.parametrize(
    ("line", "needle"),
    [
        ("P_rect_02: 200 0 112 0 0 200 32 0 0 0 1 0", "gives P_rect_02 twice"),
        ("S_rect_02: 0 0x10", "S_rect_02 = '0 0x10' is not 2 numbers"),
    ],
)
def test_a_kitti_key_given_twice_or_unreadable_is_refused(
    layouts: dict[str, Path], tmp_path: Path, line: str, needle: str
) -> None:
    """A second P_rect_02 won silently; an S_rect_02 with a non-number was dropped unread."""
    data = _copy_of(layouts, "kitti", tmp_path)
    calib = data / "2011_09_26" / "calib_cam_to_cam.txt"
    key = line.split(":")[0]
    lines = calib.read_text().splitlines()
    if key == "S_rect_02":
        lines = [ln for ln in lines if not ln.startswith("S_rect_02")]
    calib.write_text("\n".join([*lines, line]) + "\n")
    with pytest.raises(RecordedDataError, match=needle):
        _make(data, "kitti")


def test_dqn_settings_it_would_ignore_are_refused() -> None:
    """``--algo dqn`` recorded PPO-only settings it never used, and 10 timesteps (below DQN's
    2 000-step warm-up) saved an untrained network as the trained scheduler."""
    from ut3_gym.cli.app import build_parser
    from ut3_gym.cli.commands import scheduler_config

    for argv, needle in (
        (["--timesteps", "4096", "--set", "n_epochs=7"], "n_epochs set PPO only"),
        (["--timesteps", "10"], "DQN learns only after 2000 steps"),
    ):
        args = build_parser().parse_args(["train-scheduler", "--algo", "dqn", *argv])
        with pytest.raises(ValueError, match=needle):
            scheduler_config(args)


def test_paths_with_a_tilde_are_expanded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``checkpoint='~/source.pt'`` was taken literally ("does not exist; rebuild it with
    pretrain --out ~/source.pt", onto the user's file); ``--traces`` errors said ``--out``."""
    from ut3_gym._internal.paths import ASSETS
    from ut3_gym.model.checkpoint import load_checkpoint

    for name in ("source.pt", "source.json"):
        shutil.copy(ASSETS / name, tmp_path / name)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert load_checkpoint("~/source.pt").path == tmp_path / "source.pt"
    (tmp_path / "loop.pt").symlink_to(tmp_path / "loop.pt")
    from ut3_gym.model.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="a link that leads to no file"):
        load_checkpoint(tmp_path / "loop.pt")
    argv = ["leaderboard", "--traces", "~nosuchuser12/t", "--tasks", "Night", "--speeds", "none"]
    assert main(argv) == 2
    assert "--traces ~nosuchuser12/t: ~nosuchuser12 names no user" in capsys.readouterr().err


def test_foreign_ttt_tables_give_no_checkpoint_advice(tmp_path: Path) -> None:
    from ut3_gym._internal.paths import SHIPPED_TABLES
    from ut3_gym.replay.tables import ForeignTableError

    (tmp_path / "Night").mkdir()
    manifest = json.loads((SHIPPED_TABLES / "Night" / "1-100.json").read_text())
    manifest["key"]["ttt_digest"] = "0" * 16
    (tmp_path / "Night" / "1-100.json").write_text(json.dumps(manifest))
    shutil.copy(SHIPPED_TABLES / "Night" / "1-100.npy", tmp_path / "Night" / "1-100.npy")
    env = gym.make("UT3Stream-Night-v0", split="test", tables=str(tmp_path), backend="table")
    env.reset(options={"stream_seed": 1})  # the shipped table, found after the foreign one
    assert env.unwrapped.replay_table.path.parent.parent == SHIPPED_TABLES
    from ut3_gym.replay.tables import find_table, load_table

    key = env.unwrapped.table_key(1)
    with pytest.raises(ForeignTableError, match=r"other TTT settings .*own TTT settings only"):
        load_table(tmp_path / key.filename(), key)  # no --checkpoint advice: same network
    assert find_table(key, str(tmp_path)) is not None  # the shipped one, searched after


@pytest.mark.parametrize(("field", "value"), [("use_sde", "false"), ("env", None)])
def test_sb3_plain_fields_are_shown_as_they_are(tmp_path: Path, field: str, value: Any) -> None:
    from ut3_gym.agents.sb3.load import UnsafeModelError, load_sb3
    from ut3_gym.tasks import POLICIES_DIR

    model = _zip_with_data(
        POLICIES_DIR / "sb3_ppo.zip", tmp_path / "m.zip", lambda d: d.update({field: value})
    )
    needle = "use_sde = 'false'; valid: a JSON boolean" if value else "env = None"
    with pytest.raises(UnsafeModelError, match=needle):
        load_sb3(model, "ppo")


# -- the eighteenth probe ------------------------------------------------------------------------


def test_ttt_settings_as_0d_arrays_or_negative_zero_are_the_plain_values() -> None:
    """A 0-d array was accepted and died in the digest; −0.0 equalled 0.0 but hashed apart."""
    import numpy as np

    from ut3_gym.ttt.engine import TTTConfig

    assert TTTConfig(lr=np.array(1e-5)).digest() == TTTConfig().digest()
    assert TTTConfig(bn_momentum=-0.0).digest() == TTTConfig(bn_momentum=0.0).digest()
    with pytest.raises(SchemaError, match="lr"):
        TTTConfig(lr=np.array([1e-5]))


def test_two_objectives_are_refused_and_a_default_never_overrides_the_task(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``objective='photo'`` with ``TTTConfig(objective='mae')`` dropped ``mae`` silently, and a
    ``TTTConfig(lr=…)`` switched a ``mae`` task to the default objective."""
    import sys

    from ut3_gym.tasks import add_task
    from ut3_gym.tasks.files import parse_task
    from ut3_gym.ttt.engine import TTTConfig

    with pytest.raises(ValueError, match=r"objective='photo' and ttt_config.objective='mae'"):
        gym.make("UT3Stream-Night-v0", objective="photo", ttt_config=TTTConfig(objective="mae"))
    monkeypatch.setattr(sys.modules["ut3_gym.tasks.catalog"], "_USER_TASKS", {})
    (tmp_path / "m.toml").write_text(
        'name = "TwelfthMae"\nshift = "night"\nlength = 8\n[seeds]\ntrain = [1, 2]\n'
        'val = [3]\ntest = [4]\n[env]\nobjective = "mae"\n'
    )
    spec = add_task(parse_task(tmp_path / "m.toml"))
    from ut3_gym.envs.lam import UT3StreamEnv

    env = UT3StreamEnv(task=spec, ttt_config=TTTConfig(lr=2e-5))
    assert env.ttt_config.objective == "mae"


def test_a_clock_envs_unknown_keyword_lists_its_own_keywords() -> None:
    with pytest.raises(TypeError, match=r"\['sped'\]; valid: \[.*'speed'"):
        gym.make("UT3StreamRT-Night-v0", split="test", sped=4.0)
    with pytest.raises(TypeError, match=r"valid: \[.*'share'"):
        gym.make("UT3StreamAsync-Night-v0", split="test", budget=1)


def test_a_users_task_steps_live_rather_than_promise_shipped_tables(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A task registered in-process was told its train tables ship, with a tabulate command
    that could not see it."""
    import sys

    import ut3_gym

    monkeypatch.setattr(sys.modules["ut3_gym.tasks.catalog"], "_USER_TASKS", {})
    for v in ("", "Measured", "RT", "MO", "Async", "Miss", "Budget", "BudgetLow"):
        monkeypatch.delitem(gym.registry, f"UT3Stream{v}-TwelfthLam-v0", raising=False)
    (tmp_path / "t.toml").write_text(
        'name = "TwelfthLam"\nshift = "night"\nlength = 8\n[seeds]\ntrain = [1, 2]\nval = [3]\n'
        "test = [4]\n[env]\nlam = 0\n"
    )
    ut3_gym.register_task_file(tmp_path / "t.toml")
    env = gym.make("UT3Stream-TwelfthLam-v0", length=3)
    env.reset(seed=0)
    assert env.unwrapped.replay_table is None
    with pytest.raises(ValueError, match=r"t\.toml: task 'TwelfthLam' is already defined"):
        (tmp_path / "t.toml").write_text((tmp_path / "t.toml").read_text().replace("0\n", "1\n"))
        ut3_gym.register_task_file(tmp_path / "t.toml")


def test_stream_and_table_keys_take_no_coerced_numbers() -> None:
    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.replay.tables import table_key
    from ut3_gym.tasks import get_task
    from ut3_gym.ttt.engine import TTTConfig
    from ut3_gym.world import make_stream

    with pytest.raises(ValueError, match=r"length must be an integer in 2 … 10000"):
        make_stream("Night", 1, 10_001)
    for seed, length in ((1.9, 3), (True, 3), ("1", 3), (-1, 3), (1, 3.9)):
        with pytest.raises(
            ValueError,
            match=r"TableKey: (seed|length) = .*; valid: |valid: int",
        ):
            table_key(get_task("Night"), seed, length, source_model(), TTTConfig())


def test_a_depth_scale_no_png_uses_is_refused(layouts: dict[str, Path]) -> None:
    """A folder of .npy depth played the same under every depth_scale."""
    env = gym.make(
        "UT3Stream-Folder-v0", path=str(layouts["folder"]), format="folder", depth_scale=1.0
    )
    with pytest.raises(RecordedDataError, match="holds no 16-bit PNG depth it would scale"):
        env.reset(seed=0)


def test_register_task_file_expands_a_tilde(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import sys

    import ut3_gym

    monkeypatch.setattr(sys.modules["ut3_gym.tasks.catalog"], "_USER_TASKS", {})
    for v in ("", "Measured", "RT", "MO", "Async", "Miss", "Budget", "BudgetLow"):
        monkeypatch.delitem(gym.registry, f"UT3Stream{v}-TwelfthHome-v0", raising=False)
    (tmp_path / "h.toml").write_text(
        'name = "TwelfthHome"\nshift = "fog"\n[seeds]\ntrain = [1]\nval = [2]\ntest = [3]\n'
    )
    monkeypatch.setenv("HOME", str(tmp_path))
    assert "UT3Stream-TwelfthHome-v0" in ut3_gym.register_task_file("~/h.toml")
