"""Recorded-data readers (:mod:`ut3_gym.world.recorded`): fixtures in the SHIFT, KITTI and
plain-folder layouts are written from rendered streams and read back."""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np
import pytest

import ut3_gym
from ut3_gym.tasks import folder_task, get_task
from ut3_gym.ttt.engine import TTTEngine
from ut3_gym.ttt.frames import frame_from_stream
from ut3_gym.world import recorded
from ut3_gym.world.recorded import (
    KITTI_DEPTH_SCALE,
    SHIFT_DEPTH_SCALE,
    RawSequence,
    RecordedDataError,
    fit,
    shift_condition,
    write_folder,
    write_kitti,
    write_shift,
)
from ut3_gym.world.render import Renderer
from ut3_gym.world.stream import make_stream, render_stream

LENGTH = 4


@pytest.fixture(scope="module")
def stream():
    """A rendered Night stream (its kinds and intensities exercise SHIFT's attributes)."""
    return make_stream("Night", 3, length=LENGTH)


def _relative_motion(poses: np.ndarray) -> np.ndarray:
    p = poses.astype(np.float64)
    return np.stack([np.linalg.inv(p[t - 1]) @ p[t] for t in range(1, len(p))])


def _read(root: Path, fmt: str, length: int = LENGTH, **kw) -> ut3_gym.Stream:
    spec = folder_task(root, fmt, name=f"Fixture{fmt}", length=length, **kw)
    return make_stream(spec, 0, length, use_cache=False)


def _gt(stream) -> np.ndarray:
    return np.where(stream.valid, stream.depth, 0.0)


# Depth errors: half the format's quantum, plus float32 rounding of depths up to 80 m.
F32 = 80.0 * 2.0**-23


@pytest.mark.parametrize("zipped", [True, False])
def test_shift_round_trip(stream, tmp_path: Path, zipped: bool) -> None:
    write_shift(stream, tmp_path, zipped=zipped)
    assert (tmp_path / "img.zip").is_file() == zipped
    out = _read(tmp_path, "shift")
    assert out.rgb.shape == stream.rgb.shape and out.rgb.dtype == np.uint8
    np.testing.assert_array_equal(out.valid, stream.valid)
    err = np.abs(out.depth - _gt(stream))[stream.valid].max()
    assert err <= SHIFT_DEPTH_SCALE / 2 + F32
    # JPEG is lossy: the reader must return exactly what decoding the written file gives.
    for t in range(LENGTH):
        _, jpg = cv2.imencode(".jpg", stream.rgb[t][..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
        np.testing.assert_array_equal(out.rgb[t], cv2.imdecode(jpg, cv2.IMREAD_COLOR)[..., ::-1])
    np.testing.assert_allclose(out.K, stream.K, atol=1e-5)
    np.testing.assert_allclose(
        _relative_motion(out.poses), _relative_motion(stream.poses), atol=1e-5
    )
    # Kinds survive; intensities are quantized to SHIFT's attribute levels.
    assert [k == "clear" for k in out.kind] == [k == "clear" for k in stream.kind]
    assert {k for k in out.kind} <= {"clear", "night"}


def test_kitti_round_trip_with_sparse_ground_truth(stream, tmp_path: Path) -> None:
    drive = write_kitti(stream, tmp_path, depth_every=2)
    out = _read(tmp_path, "kitti")
    # The root may be the dataset, a date folder or one drive.
    for root in (drive.parent, drive):
        np.testing.assert_array_equal(_read(root, "kitti").depth, out.depth)
    np.testing.assert_array_equal(out.rgb, stream.rgb)  # PNG: lossless
    sparse = np.zeros(stream.valid.shape, bool)
    sparse[:, ::2, ::2] = True
    np.testing.assert_array_equal(out.valid, stream.valid & sparse)
    err = np.abs(out.depth - _gt(stream))[out.valid].max()
    assert err <= KITTI_DEPTH_SCALE / 2 + F32
    np.testing.assert_allclose(out.K, stream.K, atol=1e-4)
    # Ego-motion recovered from OXTS packets through the IMU → LiDAR → camera chain.
    np.testing.assert_allclose(
        _relative_motion(out.poses), _relative_motion(stream.poses), atol=1e-5
    )
    assert set(out.kind) == {"unknown"} and np.isnan(out.intensity).all()


@pytest.mark.parametrize("depth_format", ["npy", "png"])
def test_folder_round_trip(stream, tmp_path: Path, depth_format: str) -> None:
    scale = 1.0 / 500.0
    write_folder(stream, tmp_path, depth_format=depth_format, depth_scale=scale)
    # .npy depth is in metres: a depth_scale is given only for the PNGs it scales
    out = _read(tmp_path, "folder", **({"depth_scale": scale} if depth_format == "png" else {}))
    np.testing.assert_array_equal(out.rgb, stream.rgb)
    np.testing.assert_array_equal(out.valid, stream.valid)
    err = np.abs(out.depth - _gt(stream))[stream.valid].max()
    assert err <= (0.0 if depth_format == "npy" else scale / 2 + F32)
    np.testing.assert_allclose(out.K, stream.K, atol=1e-5)
    np.testing.assert_allclose(
        _relative_motion(out.poses), _relative_motion(stream.poses), atol=1e-5
    )


def test_higher_resolution_recordings_are_fitted_to_the_model(tmp_path: Path) -> None:
    """A 2× recording comes back at the task's resolution with K scaled to match."""
    spec = dataclasses.replace(get_task("Clear"), height=128, width=448)
    big = render_stream(spec, 5, 2)
    write_folder(big, tmp_path)
    out = _read(tmp_path, "folder", length=2)
    assert out.rgb.shape == (2, 64, 224, 3)
    # Pixel centres stay aligned: u' = (u + 0.5)/2 − 0.5, so fx halves and cx = (224 + 0.5)/2 − 0.5.
    K = Renderer(128, 448).K.astype(np.float64)
    expected = np.array([[K[0, 0] / 2, 0, (K[0, 2] + 0.5) / 2 - 0.5],
                         [0, K[1, 1] / 2, (K[1, 2] + 0.5) / 2 - 0.5], [0, 0, 1]])  # fmt: skip
    np.testing.assert_allclose(out.K, expected, rtol=1e-6)
    # Dense depth: the recorded pixel nearest to each output pixel's centre.
    np.testing.assert_array_equal(out.depth, _gt(big)[:, 1::2, 1::2])


def test_fit_crops_to_the_target_aspect_and_moves_the_principal_point() -> None:
    rgb = np.zeros((100, 200, 3), np.uint8)
    K = np.array([[150.0, 0.0, 100.0], [0.0, 150.0, 50.0], [0.0, 0.0, 1.0]])
    raw = RawSequence([rgb], [None], K, np.full((1, 4, 4), np.nan), ["unknown"],
                      np.array([np.nan], np.float32), sparse=False)  # fmt: skip
    out_rgb, depth, valid, K2 = fit(raw, 64, 224)
    # 200 / 3.5 = 57 rows kept (21 cropped above), then × 224/200 and × 64/57, centre-aligned.
    sx, sy = 224 / 200, 64 / 57
    np.testing.assert_allclose(K2, [[150 * sx, 0, 100.5 * sx - 0.5],
                                    [0, 150 * sy, (50 - 21 + 0.5) * sy - 0.5], [0, 0, 1]],
                               rtol=1e-6)  # fmt: skip
    assert out_rgb.shape == (1, 64, 224, 3) and not valid.any() and not depth.any()


def test_shift_conditions() -> None:
    assert shift_condition(None)[0] == "unknown"
    assert shift_condition({"weather_coarse": "heavy fog"}) == ("fog", 1.0)
    assert shift_condition({"weather_fine": "small rain", "timeofday_coarse": "night"}) == (
        "rain",
        pytest.approx(1 / 3),
    )
    assert shift_condition({"weather_coarse": "clear", "timeofday_coarse": "night"}) == (
        "night",
        1.0,
    )
    assert shift_condition({"weather_coarse": "overcast", "timeofday_coarse": "daytime"}) == (
        "clear",
        0.0,
    )


# -- bad input --------------------------------------------------------------------------------


def test_missing_frame_names_the_file(stream, tmp_path: Path) -> None:
    drive = write_kitti(stream, tmp_path)
    (drive / "image_02" / "data" / "0000000002.png").unlink()
    with pytest.raises(RecordedDataError, match=r"missing frame .*0000000002\.png"):
        _read(tmp_path, "kitti", length=3)


def test_mismatched_size_names_the_file(stream, tmp_path: Path) -> None:
    write_folder(stream, tmp_path)
    recorded.geometry.write_png(tmp_path / "rgb" / "000002.png", np.zeros((10, 20, 3), np.uint8))
    with pytest.raises(RecordedDataError, match=r"000002\.png is 20×10 px"):
        _read(tmp_path, "folder")
    write_folder(stream, tmp_path / "b")  # a writer never replaces a file: a new folder
    np.save(tmp_path / "b" / "depth" / "000001.npy", np.zeros((3, 3), np.float32))
    with pytest.raises(RecordedDataError, match=r"000001\.npy is 3×3 px"):
        _read(tmp_path / "b", "folder")


def test_unreadable_archive_and_image_name_the_file(stream, tmp_path: Path) -> None:
    write_shift(stream, tmp_path)
    (tmp_path / "depth.zip").write_bytes(b"not a zip archive")
    with pytest.raises(RecordedDataError, match=r"cannot open archive .*depth\.zip"):
        _read(tmp_path, "shift")
    for name in ("img.zip", "depth.zip", "det_2d.json"):  # a writer never replaces a file
        (tmp_path / name).unlink()
    write_shift(stream, tmp_path)
    with zipfile.ZipFile(tmp_path / "img.zip") as z:
        members = {n: z.read(n) for n in z.namelist()}
    members["0000-seq/00000010_img_front.jpg"] = b"garbage"
    with zipfile.ZipFile(tmp_path / "img.zip", "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    with pytest.raises(RecordedDataError, match=r"img\.zip:0000-seq/00000010_img_front\.jpg"):
        _read(tmp_path, "shift")
    with pytest.raises(RecordedDataError, match="does not exist"):
        folder_task(tmp_path / "nothing", "kitti")
    with pytest.raises(ValueError, match="unknown recorded format"):
        folder_task(tmp_path, "nuscenes")


def test_frame_without_depth_is_invalid_not_fatal(stream, tmp_path: Path) -> None:
    write_folder(stream, tmp_path)
    (tmp_path / "depth" / "000001.npy").unlink()
    out = _read(tmp_path, "folder")
    assert not out.valid[1].any() and out.valid[0].any()
    env = gym.make(
        "UT3Stream-Folder-v0", path=str(tmp_path), format="folder", length=LENGTH, backend="live"
    )
    env.reset(seed=0)
    env.step(0)
    _, reward, _, _, info = env.step(0)  # frame 1: no ground truth
    assert np.isnan(info["abs_rel"])
    assert reward == pytest.approx(-env.unwrapped.lam * info["cost_ms"])


def test_without_poses_photo_falls_back_to_mae(stream, tmp_path: Path) -> None:
    write_folder(stream, tmp_path)
    (tmp_path / "poses.txt").unlink()
    out = _read(tmp_path, "folder")
    assert np.isnan(out.poses).all()
    frame = frame_from_stream(out, 1)
    assert frame.prev_rgb is None
    from ut3_gym.model.checkpoint import source_model

    assert TTTEngine(source_model()).adapt(frame, 1).fell_back


# -- tasks and env ids -------------------------------------------------------------------------


def test_folder_task_from_toml_registers_an_env(
    stream, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import sys

    # Keep the task out of other tests.
    monkeypatch.setattr(sys.modules["ut3_gym.tasks.catalog"], "_USER_TASKS", {})
    for measured in ("", "Measured"):
        monkeypatch.delitem(gym.registry, f"UT3Stream{measured}-MyDrive-v0", raising=False)
    write_shift(stream, tmp_path / "data" / "a-seq", sequence="a-seq")
    write_shift(stream, tmp_path / "data" / "b-seq", sequence="b-seq")
    # One root holding two sequences: unpack both into one img/ and depth/ folder.
    root = tmp_path / "shift"
    frames = []
    for seq in ("a-seq", "b-seq"):
        for group in ("img", "depth"):
            with zipfile.ZipFile(tmp_path / "data" / seq / f"{group}.zip") as z:
                z.extractall(root / group)
        frames += json.loads((tmp_path / "data" / seq / "det_2d.json").read_text())["frames"]
    (root / "det_2d.json").write_text(json.dumps({"frames": frames}))
    toml = tmp_path / "mydrive.toml"
    toml.write_text(
        'name = "MyDrive"\nkind = "folder"\nlength = 4\n'
        '[folder]\npath = "shift"\nformat = "shift"\n[env]\nlam = 2e-4\n'
    )
    ids = ut3_gym.register_task_file(toml)
    assert ids[0] == "UT3Stream-MyDrive-v0"
    spec = get_task("MyDrive")
    assert spec.kind == "folder" and spec.seeds.test == (0, 1) and spec.env.lam == 2e-4
    env = gym.make("UT3Stream-MyDrive-v0", backend="live")  # a folder task's split: test
    _, info = env.reset(seed=0, options={"stream_seed": 1})
    assert info["stream_seed"] == 1
    _, _, _, _, info = env.step(1)
    assert info["kind"] == "clear" and np.isfinite(info["abs_rel"])
    with pytest.raises(ValueError, match="out of range"):
        env.reset(options={"stream_seed": 2})
    with pytest.raises(ValueError, match="already defined differently"):
        toml.write_text(toml.read_text().replace("2e-4", "3e-4"))
        ut3_gym.register_task_file(toml)


def test_episode_length_defaults_to_the_shortest_sequence(stream, tmp_path: Path) -> None:
    write_folder(stream, tmp_path)
    spec = folder_task(tmp_path, "folder", name="Short")
    assert spec.length == LENGTH and len(make_stream(spec, 0)) == LENGTH
    short = rf"\. under .* has {LENGTH} frames; episodes need 9"
    with pytest.raises(RecordedDataError, match=short):
        folder_task(tmp_path, "folder", length=9)  # checked when the task is built
    with pytest.raises(
        RecordedDataError, match=rf"has {LENGTH} frames.*a length of {LENGTH} or less"
    ):
        make_stream(spec, 0, length=9)


def test_folder_env_passes_the_gymnasium_checker(stream, tmp_path: Path) -> None:
    from gymnasium.utils.env_checker import check_env

    write_folder(stream, tmp_path)
    env = gym.make(
        "UT3Stream-Folder-v0", path=str(tmp_path), format="folder", length=3, backend="live"
    )
    check_env(env.unwrapped, skip_render_check=True)


def test_envs_folder_task_is_tabulated_and_replayed(
    stream, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A folder task in a ``$UT3_GYM_ENVS`` folder: tabulated like a synthetic task, and its
    table replays what the live backend computes."""
    from ut3_gym.replay.tabulate import tabulate

    write_kitti(stream, tmp_path / "kitti")
    envs = tmp_path / "envs"
    envs.mkdir()
    (envs / "drive.toml").write_text(
        'name = "EnvsDrive"\nkind = "folder"\nlength = 3\n'
        f'[folder]\npath = "{tmp_path / "kitti"}"\nformat = "kitti"\n'
    )
    monkeypatch.setenv("UT3_GYM_ENVS", str(envs))
    assert get_task("EnvsDrive").folder.format == "kitti"
    tabulate("EnvsDrive", [0], out_dir=tmp_path / "tables", workers=1, progress=False)
    ut3_gym.register_envs()
    rows = {}
    for backend in ("live", "table"):
        env = gym.make(
            "UT3Stream-EnvsDrive-v0", split="test", backend=backend, tables=str(tmp_path / "tables")
        )
        obs, _ = env.reset(options={"stream_seed": 0})
        out = [obs]
        for action in (2, 0):
            obs, reward, *_ = env.step(action)
            out.append(np.append(obs, reward))
        rows[backend] = out
    for live, table in zip(rows["live"], rows["table"], strict=True):
        np.testing.assert_allclose(live, table, rtol=1e-5, atol=1e-5)
    for measured in ("", "Measured"):
        gym.registry.pop(f"UT3Stream{measured}-EnvsDrive-v0", None)


def test_export_command_writes_a_readable_layout(tmp_path: Path, capsys) -> None:
    from ut3_gym.cli.app import main

    assert main(["export", "--task", "Rainy", "--seed", "2", "--length", "3",
                 "--format", "kitti", "--out", str(tmp_path)]) == 0  # fmt: skip
    assert "UT3Stream-Folder-v0" in capsys.readouterr().out
    out = _read(tmp_path, "kitti", length=3)
    src = make_stream("Rainy", 2, length=3)
    np.testing.assert_array_equal(out.rgb, src.rgb)


def test_shift_extrinsics_are_camera_to_world_in_degrees() -> None:
    """As SHIFT's labels give them: the camera's position (z = its height) and orientation [°]."""
    pose = recorded.shift.shift_pose([32.5, -67.7, 1.54], [0.0, 0.0, 180.0])
    np.testing.assert_allclose(pose[:3, 3], [32.5, 67.7, 1.54])  # CARLA's y flipped
    np.testing.assert_allclose(pose[:3, 2], [-1.0, 0.0, 0.0], atol=1e-12)  # looks along −x
    np.testing.assert_allclose(-pose[:3, 1], [0.0, 0.0, 1.0], atol=1e-12)  # camera up = world up
    assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)


def test_unreachable_data_of_an_envs_task_warns_and_is_skipped(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "gone.toml").write_text(
        f'name = "Gone"\nkind = "folder"\n[folder]\npath = "{tmp_path / "nowhere"}"\n'
        'format = "kitti"\n'
    )
    monkeypatch.setenv("UT3_GYM_ENVS", str(tmp_path))
    with pytest.warns(UserWarning, match=r"gone\.toml skipped: .*does not exist"):
        names = set(ut3_gym.tasks())
    assert "Gone" not in names and "Night" in names


def test_kitti_ground_truth_from_the_depth_benchmark_layout(stream, tmp_path: Path) -> None:
    """data_depth_annotated unpacked next to the raw dates: train/<drive>/proj_depth/…"""
    import shutil

    drive = write_kitti(stream, tmp_path)
    gt = drive / "proj_depth"
    moved = tmp_path / "train" / drive.name / "proj_depth"
    moved.parent.mkdir(parents=True)
    shutil.move(str(gt), str(moved))
    spec = folder_task(tmp_path, "kitti", length=LENGTH)
    assert ut3_gym.world.recorded.sequences(spec.folder) == [drive.relative_to(tmp_path).as_posix()]
    out = make_stream(spec, 0, LENGTH, use_cache=False)
    np.testing.assert_array_equal(out.valid, stream.valid)
    shutil.rmtree(moved.parent)
    with pytest.warns(UserWarning, match=rf"no ground truth for .*: {LENGTH} frames kept"):
        out = make_stream(folder_task(tmp_path, "kitti", length=LENGTH), 0, LENGTH, use_cache=False)
    assert not out.valid.any()


# -- real-data pitfalls (issue 13, items 12-15) -------------------------------------------------


def _resource_forks(folder: Path) -> None:
    """What macOS leaves on an exFAT drive: a ``._<name>`` companion per file, and more."""
    for p in sorted(folder.glob("*.png")):
        (folder / f"._{p.name}").write_bytes(b"\x00\x05\x16\x07 not an image")
    (folder / ".DS_Store").write_bytes(b"junk")


@pytest.mark.parametrize("fmt", ["kitti", "folder"])
def test_hidden_and_resource_fork_files_are_not_frames(stream, tmp_path: Path, fmt: str) -> None:
    if fmt == "kitti":
        frames = write_kitti(stream, tmp_path) / "image_02" / "data"
        (tmp_path / "._2011_09_26").write_bytes(b"junk")
    else:
        write_folder(stream, tmp_path / "seq")
        frames = tmp_path / "seq" / "rgb"
        (tmp_path / ".hidden" / "rgb").mkdir(parents=True)
    _resource_forks(frames)
    spec = folder_task(tmp_path, fmt)
    assert spec.length == LENGTH  # the default length counts frames the reader reads
    assert recorded.sequences(spec.folder) == recorded.sequences(spec.folder)[:1]
    env = gym.make(
        "UT3Stream-Folder-v0", path=str(tmp_path), format=fmt, backend="live", length=LENGTH
    )
    env.reset(seed=0)
    assert env.step(0)[4]["frame"] == 0
    assert recorded.visible("a/b.png") and not recorded.visible("a/._b.png")
    assert not recorded.visible("__MACOSX/seq/x.jpg") and not recorded.visible(".git/x")


def _set_calib_size(drive: Path, w: int, h: int) -> None:
    cc = drive.parent / "calib_cam_to_cam.txt"
    lines = [ln for ln in cc.read_text().splitlines() if not ln.startswith("S_rect_02")]
    cc.write_text("\n".join([*lines, f"S_rect_02: {w}.0 {h}.0"]) + "\n")


def test_kitti_frame_size_is_checked_against_the_calibration(stream, tmp_path: Path) -> None:
    drive = write_kitti(stream, tmp_path)
    spec = folder_task(tmp_path, "kitti")
    h, w = stream.rgb.shape[1:3]
    K = recorded.read_sequence(spec.folder, recorded.sequences(spec.folder)[0], h, w).K
    np.testing.assert_allclose(K, stream.K, atol=1e-4)  # S_rect_02 is the frames' size
    _set_calib_size(drive, 2 * w, 2 * h)  # the frames: a copy resized by ½
    with pytest.warns(UserWarning, match=rf"is {w}×{h} px, the calibration's S_rect_02 {2 * w}"):
        half = recorded.read_sequence(spec.folder, recorded.sequences(spec.folder)[0], h, w).K
    # K was calibrated at 2w × 2h: f scales by ½, c by ½ about pixel centres.
    np.testing.assert_allclose(half[0, 0], 0.5 * stream.K[0, 0], rtol=1e-5)
    np.testing.assert_allclose(half[0, 2], (stream.K[0, 2] + 0.5) * 0.5 - 0.5, rtol=1e-5)
    _set_calib_size(drive, 3 * w, h)  # not a uniform resize: refused, naming both sizes
    with pytest.raises(RecordedDataError, match=rf"is {w}×{h} px, but .* {3 * w}×{h} px"):
        recorded.read_sequence(spec.folder, recorded.sequences(spec.folder)[0], h, w)


def test_raw_kitti_without_annotated_depth_keeps_frames_invalid(stream, tmp_path: Path) -> None:
    import shutil

    drive = write_kitti(stream, tmp_path)
    shutil.rmtree(drive / "proj_depth")
    with pytest.warns(UserWarning, match="3 frames kept without depth"):
        env = gym.make(
            "UT3Stream-Folder-v0", path=str(tmp_path), format="kitti", backend="live", length=3
        )
        env.reset(seed=0)
    _, reward, _, _, info = env.step(0)
    assert np.isnan(info["abs_rel"])
    assert reward == pytest.approx(-env.unwrapped.lam * info["cost_ms"])


def test_kitti_ground_truth_beside_the_raw_root(stream, tmp_path: Path) -> None:
    """raw/ and the annotated depth (its own train/, val/) side by side in one folder."""
    import shutil

    drive = write_kitti(stream, tmp_path / "raw")
    moved = tmp_path / "kitti_depth" / "val" / drive.name / "proj_depth"
    moved.parent.mkdir(parents=True)
    shutil.move(str(drive / "proj_depth"), str(moved))
    out = _read(tmp_path / "raw", "kitti")
    np.testing.assert_array_equal(out.valid, stream.valid)


def test_one_frame_sequence_says_no_length_helps(stream, tmp_path: Path) -> None:
    write_folder(stream, tmp_path)
    for p in sorted((tmp_path / "rgb").glob("*.png"))[1:]:
        p.unlink()
    with pytest.raises(RecordedDataError, match=r"1 frame.*at least 2, so no length helps") as e:
        folder_task(tmp_path, "folder")
    assert "shorter length" not in str(e.value)


def test_misleading_shift_roots_name_what_was_found(stream, tmp_path: Path) -> None:
    hdf5 = tmp_path / "hdf5"
    hdf5.mkdir()
    (hdf5 / "img.hdf5").write_bytes(b"\x89HDF")
    with pytest.raises(RecordedDataError, match=r"found 1 HDF5 file.*img\.hdf5.*zip download"):
        folder_task(hdf5, "shift")
    write_shift(stream, tmp_path / "val" / "front")
    with pytest.raises(RecordedDataError, match=r"img\.zip one level down in front/.*set path"):
        folder_task(tmp_path / "val", "shift")
    (tmp_path / "val" / "front" / "img.zip").unlink()
    with pytest.raises(RecordedDataError, match=r"depth\.zip but no img\.zip"):
        folder_task(tmp_path / "val" / "front", "shift")


def test_a_format_registered_from_a_test_module_is_read_and_exported(
    stream, tmp_path: Path, capsys
) -> None:
    """A new layout is one module: a :class:`Format` record registered in ``FORMATS`` (here a
    toy one, one ``.npz`` per sequence) serves task specs, streams and ``ut3-gym export``."""
    from ut3_gym.cli.app import main
    from ut3_gym.world.recorded import FORMATS, Format, register_format

    def names(root: Path) -> list[str]:
        return sorted(p.stem for p in root.glob("*.npz") if recorded.visible(p.name))

    def count(root: Path, seq: str) -> int:
        return len(np.load(root / f"{seq}.npz")["rgb"])

    def read(root: Path, seq: str, length, source, height: int, width: int) -> RawSequence:
        z = np.load(root / f"{seq}.npz")
        n = len(z["rgb"]) if length is None else length
        return RawSequence(
            list(z["rgb"][:n]), list(z["depth"][:n]), z["K"], z["poses"][:n],
            ["unknown"] * n, np.full(n, np.nan, np.float32), sparse=False,
        )  # fmt: skip

    def write(s, root) -> Path:
        Path(root).mkdir(parents=True, exist_ok=True)
        gt = np.where(s.valid, s.depth, 0.0)
        np.savez(Path(root) / "seq.npz", rgb=s.rgb, depth=gt, K=s.K, poses=s.poses)
        return Path(root)

    register_format(Format("npz", names, count, read, write))
    try:
        assert main(["export", "--task", "Night", "--seed", "3", "--length", str(LENGTH),
                     "--format", "npz", "--out", str(tmp_path)]) == 0  # fmt: skip
        assert "npz layout" in capsys.readouterr().out
        out = _read(tmp_path, "npz")
        np.testing.assert_array_equal(out.rgb, stream.rgb)
        np.testing.assert_array_equal(out.valid, stream.valid)
    finally:
        del FORMATS["npz"]
    with pytest.raises(ValueError, match=r"unknown recorded format 'npz'; valid: \(.*'kitti'.*\)"):
        folder_task(tmp_path, "npz")


@pytest.mark.parametrize(
    "K, needle",
    [
        ("nan 0 1\n0 nan 1\n0 0 1", "not a finite"),
        ("inf 0 100\n0 inf 30\n0 0 1", "not a finite"),
        ("1e39 0 100\n0 1e39 30\n0 0 1", "not a finite"),  # float64 holds it; float32 is inf
        ("0 0 0\n0 0 0\n0 0 0", "focal lengths"),
        ("-50 0 100\n0 50 30\n0 0 1", "focal lengths"),
        ("50 0 5000\n0 50 30\n0 0 1", "principal point"),
        ("50 0 100\n0 50 30\n1 0 1", "last row"),
    ],
)
def test_bad_intrinsics_are_refused_when_read(stream, tmp_path: Path, K: str, needle: str) -> None:
    """Reliability row 3: intrinsics that would segfault TTT's backward or make a solver fail
    mid-episode are refused when the data is read, naming the sequence and the fault."""
    write_folder(stream, tmp_path)
    (tmp_path / "K.txt").write_text(K + "\n")
    with pytest.raises(RecordedDataError, match=needle):
        _read(tmp_path, "folder", length=3)


@pytest.mark.parametrize("pose", ["nan", "rotation", "row"])
def test_bad_poses_are_refused_when_read(stream, tmp_path: Path, pose: str) -> None:
    write_folder(stream, tmp_path)
    lines = (tmp_path / "poses.txt").read_text().splitlines()
    values = [float(v) for v in lines[1].split()]
    if pose == "nan":
        values[3] = float("nan")
    elif pose == "rotation":
        values[0] = 5.0
    lines[1] = " ".join(repr(v) for v in values)
    if pose == "row":
        lines[1] = " ".join(["1"] * 16)
    (tmp_path / "poses.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordedDataError, match="pose of frame 1"):
        _read(tmp_path, "folder", length=3)


@pytest.mark.parametrize("shape", [(1, 1), (1, 100), (4, 224)])
def test_tiny_frames_are_refused_with_the_bound(tmp_path: Path, shape: tuple[int, int]) -> None:
    """Reliability row 10: 1×1 or 1×100 px frames were a ZeroDivisionError in fitting."""
    (tmp_path / "rgb").mkdir()
    for i in range(3):
        recorded.geometry.write_png(
            tmp_path / "rgb" / f"{i:06d}.png", np.zeros((*shape, 3), np.uint8)
        )
    with pytest.raises(RecordedDataError, match="each side must lie in 8"):
        _read(tmp_path, "folder", length=3)


@pytest.mark.parametrize(
    "kwargs, field",
    [({"depth_scale": "0.5"}, "depth_scale"), ({"depth_scale": True}, "depth_scale"),
     ({"length": 2.9}, "length"), ({"height": 60000}, "height")],
)  # fmt: skip
def test_folder_task_arguments_pass_the_schema(
    stream, tmp_path: Path, kwargs: dict, field: str
) -> None:
    """Folder tasks were parsed with int()/float(): 2.9 frames became 2, "0.5" a scale, and a
    60000 px height a 20 GiB allocation at reset."""
    write_folder(stream, tmp_path)
    with pytest.raises(ValueError, match=f"field '{field}'"):
        folder_task(tmp_path, "folder", **kwargs)


def test_huge_image_is_refused_from_its_header(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A small PNG declaring 20000 × 20000 px was decoded (gigabytes) before its size was
    checked: the header is read first, and the decoder never runs."""
    import struct

    (tmp_path / "rgb").mkdir()
    for i in range(3):
        recorded.geometry.write_png(
            tmp_path / "rgb" / f"{i:06d}.png", np.zeros((64, 224, 3), np.uint8)
        )
    p = tmp_path / "rgb" / "000001.png"
    data = bytearray(p.read_bytes())
    data[16:24] = struct.pack(">II", 20000, 20000)
    p.write_bytes(bytes(data))
    decoded: list[int] = []
    real = cv2.imdecode

    def spy(buf: np.ndarray, flags: int) -> np.ndarray:
        decoded.append(len(buf))
        return real(buf, flags)

    monkeypatch.setattr(cv2, "imdecode", spy)
    with pytest.raises(RecordedDataError, match=r"000001\.png is 20000×20000 px; each side"):
        _read(tmp_path, "folder", length=3)
    assert len(decoded) == 1  # frame 0 only
    (tmp_path / "rgb" / "000001.png").write_bytes(b"BM not a png")
    with pytest.raises(RecordedDataError, match=r"000001\.png is not a PNG or JPEG image"):
        _read(tmp_path, "folder", length=3)


def test_oversized_files_are_refused_before_reading(
    stream, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A zip member's declared size (and a plain file's) is checked before it is read."""
    write_shift(stream, tmp_path, zipped=True)
    monkeypatch.setattr(recorded.files, "MAX_FILE_BYTES", 100)
    too_big = r"(img\.zip:.*|det_2d\.json) is \d+ bytes; a recorded file may hold"
    with pytest.raises(RecordedDataError, match=too_big):
        _read(tmp_path, "shift")
    folder = tmp_path / "f"
    write_folder(stream, folder)
    with pytest.raises(RecordedDataError, match=r"\.png is \d+ bytes; a recorded file may hold"):
        _read(folder, "folder")


def test_listing_is_bounded_and_skips_special_files(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A folder task on a huge root (``/usr``) was listed with a stat per file on every import
    (11 s there); the listing is one scandir walk, regular files only, refused past its bound."""
    import os

    from ut3_gym.world.recorded.files import Files

    (tmp_path / "a" / ".hidden").mkdir(parents=True)
    for name in ("a/1.jpg", "a/2.jpg", "a/.hidden/3.jpg", "b.txt"):
        (tmp_path / name).write_text("x")
    os.mkfifo(tmp_path / "a" / "pipe.jpg")
    assert Files(tmp_path).names() == ["a/1.jpg", "a/2.jpg", "b.txt"]
    monkeypatch.setattr(recorded.files, "MAX_LISTED", 2)
    (tmp_path / "c.txt").write_text("x")  # a new folder state: listed again
    with pytest.raises(RecordedDataError, match=r"holds more than 2 files; point the task's"):
        Files(tmp_path)


def test_depth_text_and_sequences_are_bounded_before_reading(
    stream, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The third probe: a 230-byte ``.npy`` declaring 10⁵ × 10⁵ float64 (74.5 GiB), a 2 GB
    ``poses.txt`` read whole, a K.txt that is a folder, and twelve 8192² frames (2.8 GB)."""
    write_folder(stream, tmp_path)
    npy = tmp_path / "depth" / "000001.npy"
    good = npy.read_bytes()
    with npy.open("wb") as f:
        np.lib.format.write_array_header_1_0(
            f, {"descr": "<f8", "fortran_order": False, "shape": (100000, 100000)}
        )
    with pytest.raises(RecordedDataError, match=r"000001\.npy is 100000×100000 px"):
        _read(tmp_path, "folder")
    npy.write_bytes(good)
    monkeypatch.setattr(recorded.files, "MAX_FILE_BYTES", 100_000)  # > a frame's files
    (tmp_path / "poses.txt").write_text("1 " * 60_000)
    with pytest.raises(RecordedDataError, match=r"poses\.txt is \d+ bytes"):
        _read(tmp_path, "folder")
    monkeypatch.undo()
    (tmp_path / "poses.txt").unlink()
    (tmp_path / "K.txt").unlink(missing_ok=True)
    (tmp_path / "K.txt").mkdir()
    with pytest.raises(RecordedDataError, match=r"K\.txt is not a regular file"):
        _read(tmp_path, "folder")
    (tmp_path / "K.txt").rmdir()
    monkeypatch.setattr(recorded.files, "MAX_SEQUENCE_BYTES", 3 * 64 * 224 * 3)
    with pytest.raises(RecordedDataError, match=r"exceed \d+ bytes of decoded frames"):
        _read(tmp_path, "folder")


@pytest.mark.parametrize(
    ("labels", "needle"),
    [
        ('{"frames": [1, 2]}', r"frames\[0\] is not a frame object"),
        ('{"frames": [{"name": "x", "attributes": [1]}]}', r"frames\[0\] is not a frame object"),
        ("[" * 200_000 + "]" * 200_000, "cannot read label file"),
    ],
)
def test_malformed_shift_labels_are_one_error(
    stream, tmp_path: Path, labels: str, needle: str
) -> None:
    """The fourth probe: label files skipped the size cap, and a list for a frame or its
    attributes was an AttributeError traceback, deep nesting a RecursionError."""
    write_shift(stream, tmp_path)
    (tmp_path / "det_2d.json").write_text(labels)
    with pytest.raises(RecordedDataError, match=needle):
        _read(tmp_path, "shift")


def test_folder_frames_named_by_integers_play_in_number_order(tmp_path: Path) -> None:
    """Unpadded and negative frame numbers play in number order; other stems by name."""
    from ut3_gym.world.recorded import folder

    rgb = tmp_path / "numbers" / "rgb"
    rgb.mkdir(parents=True)
    for stem in ("10", "9", "-1", "0", "-2"):
        (rgb / f"{stem}.png").write_bytes(b"")
    assert [p.stem for p in folder._frames(rgb.parent)] == ["-2", "-1", "0", "9", "10"]
    (rgb / "a.png").write_bytes(b"")  # one stem not a number: every frame by name
    assert [p.stem for p in folder._frames(rgb.parent)] == ["-1", "-2", "0", "10", "9", "a"]
