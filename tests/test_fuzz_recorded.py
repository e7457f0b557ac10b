"""Property-based fuzzing of the recorded-data readers (Hypothesis): a valid dataset of each
layout, written by its own writer, then broken by a drawn list of edits (frames re-encoded in
other modes or sizes, truncated or replaced bytes; depth of other dtypes, shapes and values;
poses, intrinsics and labels of drawn tokens; stray entries).

The property: a documented error (``RecordedDataError``, ``ValueError``, ``OSError``) while the
task or the stream is made, or a stream whose arrays are what :class:`~ut3_gym.world.Stream`
promises (finite frames, finite ground truth where valid, finite intrinsics, poses finite or
wholly unknown). Budgets as in ``tests/test_fuzz.py``: :data:`FAST` examples per layout by
default, ten times more with ``-m slow``, which also plays each accepted recording live (TTT
and a reset on its frames: every reward and observation finite).
"""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from ut3_gym.tasks.files import folder_task
from ut3_gym.world import make_stream
from ut3_gym.world.recorded import get_format
from ut3_gym.world.stream import Stream

FAST, SLOW = 100, 1000
"""Examples per layout: the default suite, and ``-m slow``."""
DOCUMENTED = (ValueError, OSError)
"""What a bad recording may raise (``RecordedDataError`` and ``SchemaError`` are ValueErrors)."""
LENGTH = 3
"""Frames of each fixture sequence."""

torch.set_num_threads(1)


def _budget(n: int) -> Any:
    return settings(
        max_examples=n,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
        derandomize=True,
        database=None,
    )


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One valid dataset per layout, written by the layout's own writer from a Night stream."""
    stream = make_stream("Night", 0, LENGTH)
    root = tmp_path_factory.mktemp("recorded")
    for name in ("folder", "shift", "kitti"):
        get_format(name).write(stream, root / name)
    return {name: root / name for name in ("folder", "shift", "kitti")}


# -- what an edit may put into a file --------------------------------------------------------

tokens = st.one_of(
    st.sampled_from(["0", "1", "-1", "nan", "inf", "-inf", "1e39", "1e-320", "0x10", "1_0", ""]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
    st.text(alphabet="0123456789.-e +,\t", max_size=6),
)
text_lines = st.lists(st.lists(tokens, max_size=17).map(" ".join), max_size=5).map("\n".join)
json_values = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(10**20), 10**20),
        st.floats(allow_nan=False, allow_infinity=False),
        st.text(max_size=10),
    ),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=3)
    ),
    max_leaves=8,
)


@st.composite
def images(draw: st.DrawFn) -> bytes:
    """PNG or JPEG bytes of a drawn size, mode and depth, or bytes that are no image."""
    kind = draw(st.sampled_from(["png", "jpg", "gray", "rgba", "png16", "garbage", "empty"]))
    if kind == "garbage":
        return draw(st.binary(max_size=64))
    if kind == "empty":
        return b""
    h = draw(st.sampled_from([1, 2, 7, 8, 9, 64, 65]))
    w = draw(st.sampled_from([1, 8, 100, 224, 225]))
    channels = {"gray": 1, "rgba": 4}.get(kind, 3)
    dtype = np.uint16 if kind == "png16" else np.uint8
    img = np.full((h, w, channels), draw(st.integers(0, 255)), dtype)
    ok, buf = cv2.imencode(".jpg" if kind == "jpg" else ".png", img)
    assert ok
    data = buf.tobytes()
    if draw(st.booleans()) and draw(st.booleans()):  # truncated part-way
        data = data[: draw(st.integers(0, len(data)))]
    return data


@st.composite
def depth_arrays(draw: st.DrawFn) -> np.ndarray:
    """A ``.npy`` depth of a drawn dtype, shape and values (finite or not)."""
    dtype = draw(st.sampled_from(["<f8", "<f4", "<f2", ">f4", "<i2", "<u2", "|b1", "<c8", "<i8"]))
    shape = draw(
        st.sampled_from([(64, 224), (224, 64), (64, 224, 1), (), (0, 224), (64,), (2, 64, 224)])
    )
    value = draw(st.sampled_from([5.0, 0.0, -1.0, float("nan"), float("inf"), 1e30, 1e-5, 1e3]))
    arr = np.full(shape, value)
    with np.errstate(invalid="ignore", over="ignore"):
        out = arr.astype(np.dtype(dtype))
    return np.asfortranarray(out) if draw(st.booleans()) else out


def _frame_names(seq: Path) -> list[Path]:
    return sorted((seq / "rgb").glob("*.png"))


# -- the folder layout -------------------------------------------------------------------------


@st.composite
def folder_edits(draw: st.DrawFn) -> list[tuple[str, int, Any]]:
    edit = st.one_of(
        st.tuples(st.just("rgb"), st.integers(0, LENGTH - 1), images()),
        st.tuples(st.just("npy"), st.integers(0, LENGTH - 1), depth_arrays()),
        st.tuples(st.just("npy-object"), st.integers(0, LENGTH - 1), st.just(None)),
        st.tuples(st.just("depth-png"), st.integers(0, LENGTH - 1), images()),
        st.tuples(st.just("poses"), st.just(0), text_lines),
        st.tuples(st.just("K"), st.just(0), text_lines),
        st.tuples(st.just("stray"), st.integers(0, 3), st.just(None)),
        st.tuples(st.just("remove"), st.integers(0, LENGTH - 1), st.sampled_from(["rgb", "npy"])),
    )
    return draw(st.lists(edit, min_size=1, max_size=3))


def _apply_folder(seq: Path, edits: list[tuple[str, int, Any]]) -> None:
    for what, i, value in edits:
        frames = _frame_names(seq)
        if not frames:
            return
        frame = frames[min(i, len(frames) - 1)]
        npy = seq / "depth" / f"{frame.stem}.npy"
        if what == "rgb":
            frame.write_bytes(value)
        elif what == "npy":
            np.save(npy, value)
        elif what == "npy-object":  # a pickle: never loaded
            np.save(npy, np.array([{"a": 1}], dtype=object), allow_pickle=True)
        elif what == "depth-png":
            npy.unlink(missing_ok=True)
            (seq / "depth" / f"{frame.stem}.png").write_bytes(value)
        elif what == "poses":
            (seq / "poses.txt").write_text(value)
        elif what == "K":
            (seq / "K.txt").write_text(value)
        elif what == "stray":
            stray = seq / "rgb" / ("zz.png" if i < 3 else ".hidden.png")
            if stray.is_symlink() or stray.exists():
                continue
            if i == 0:
                stray.mkdir()  # a folder named like a frame
            elif i == 1:
                stray.symlink_to(seq / "nowhere")  # a dangling link named like a frame
            else:  # a copy of a frame under another name, or a hidden file
                stray.write_bytes(frame.read_bytes() if i == 2 else b"x")
        elif what == "remove":
            (frame if value == "rgb" else npy).unlink(missing_ok=True)


def _apply_folder_root(data: Path, edits: list[tuple[str, int, Any]]) -> None:
    seqs = [p for p in data.iterdir() if (p / "rgb").is_dir()] or [data]
    _apply_folder(seqs[0], edits)


def _check(stream: Stream) -> None:
    """What a :class:`Stream` promises its consumer."""
    t, h, w = stream.depth.shape
    assert stream.rgb.shape == (t, h, w, 3) and stream.rgb.dtype == np.uint8
    assert stream.valid.dtype == np.bool_ and stream.valid.shape == (t, h, w)
    assert np.isfinite(stream.depth[stream.valid]).all()
    assert ((stream.depth[stream.valid] > 1e-3) & (stream.depth[stream.valid] <= 80)).all()
    assert np.isfinite(stream.K).all() and stream.K[0, 0] > 0 and stream.K[1, 1] > 0
    for pose in stream.poses:
        assert np.isfinite(pose).all() or np.isnan(pose).all()
    assert len(stream.kind) == t == len(stream.intensity)


def _play(data: Path, layout: str, length: int) -> None:
    """A live episode on an accepted recording: TTT and a reset on its frames, every reward and
    observation finite (the path where non-finite intrinsics once segfaulted)."""
    import gymnasium as gym

    env = gym.make(
        "UT3Stream-Folder-v0", path=str(data), format=layout, length=length, backend="live"
    )
    obs, _ = env.reset(seed=0)
    assert np.isfinite(obs).all()
    for action in (1, 6, 0):
        obs, reward, terminated, truncated, _ = env.step(action)
        assert np.isfinite(obs).all() and np.isfinite(reward)
        if terminated or truncated:
            break


def _property(
    fixtures: dict[str, Path], tmp_path: Path, layout: str, edits: Any, live: bool = False
) -> None:
    """A copy of ``layout``'s fixture, ``edits`` applied, read: a documented error or a
    stream that keeps :class:`Stream`'s promises (and, ``live``, a finite live episode)."""
    data = tmp_path / layout
    shutil.rmtree(data, ignore_errors=True)
    shutil.copytree(fixtures[layout], data)
    {"folder": _apply_folder_root, "shift": _apply_shift, "kitti": _apply_kitti}[layout](
        data, edits
    )
    try:
        spec = folder_task(data, layout, name="Fuzz")
        stream = make_stream(spec, 0, spec.length, use_cache=False)
    except DOCUMENTED:
        return
    _check(stream)
    if live:
        _play(data, layout, spec.length)


@_budget(FAST)
@given(edits=folder_edits())
def test_folder_reader(fixtures: dict[str, Path], tmp_path: Path, edits: Any) -> None:
    _property(fixtures, tmp_path, "folder", edits)


@pytest.mark.slow
@_budget(SLOW)
@given(edits=folder_edits())
def test_folder_reader_slow(fixtures: dict[str, Path], tmp_path: Path, edits: Any) -> None:
    _property(fixtures, tmp_path, "folder", edits, live=True)


# -- the shift layout: labels and archives ---------------------------------------------------


@st.composite
def shift_edits(draw: st.DrawFn) -> list[tuple[str, Any, Any]]:
    fields = st.sampled_from(
        [
            ("attributes", "weather_coarse"),
            ("attributes", "timeofday_fine"),
            ("extrinsics", "location"),
            ("extrinsics", "rotation"),
            ("intrinsics", "focal"),
            ("intrinsics", "center"),
            ("", "name"),
            ("", "videoName"),
            ("", "attributes"),
            ("", "extrinsics"),
        ]
    )
    edit = st.one_of(
        st.tuples(st.just("label"), st.tuples(st.integers(0, LENGTH - 1), fields), json_values),
        st.tuples(st.just("member"), st.sampled_from(["img", "depth"]), images()),
        st.tuples(
            st.just("member-name"),
            st.sampled_from(["../x.jpg", "/abs.jpg", "a\\b.jpg"]),
            st.just(None),
        ),
        st.tuples(st.just("labels-file"), st.just(0), json_values),
    )
    return draw(st.lists(edit, min_size=1, max_size=3))


def _apply_shift(data: Path, edits: list[tuple[str, Any, Any]]) -> None:
    labels_path = data / "det_2d.json"
    for what, where, value in edits:
        if what == "label":
            labels = json.loads(labels_path.read_text())
            frames = labels.get("frames") if isinstance(labels, dict) else None
            if not isinstance(frames, list) or not frames:
                continue
            i, (group, key) = where
            frame = frames[min(i, len(frames) - 1)]
            if not isinstance(frame, dict):
                continue
            target = frame.setdefault(group, {}) if group else frame
            if isinstance(target, dict):
                target[key] = value
            labels_path.write_text(json.dumps(labels))
        elif what == "labels-file":
            labels_path.write_text(json.dumps(value))
        else:
            archive = data / f"{'img' if what == 'member-name' else where}.zip"
            with zipfile.ZipFile(archive) as z:
                members = {n: z.read(n) for n in z.namelist()}
            first = sorted(n for n in members if not n.endswith("/"))[0]
            if what == "member":
                members[first] = value
            else:
                members[where] = members[first]
            with zipfile.ZipFile(archive, "w") as z:
                for name, blob in members.items():
                    z.writestr(name, blob)


@_budget(FAST)
@given(edits=shift_edits())
def test_shift_reader(fixtures: dict[str, Path], tmp_path: Path, edits: Any) -> None:
    _property(fixtures, tmp_path, "shift", edits)


@pytest.mark.slow
@_budget(SLOW)
@given(edits=shift_edits())
def test_shift_reader_slow(fixtures: dict[str, Path], tmp_path: Path, edits: Any) -> None:
    _property(fixtures, tmp_path, "shift", edits, live=True)


# -- the kitti layout: calibration, OXTS packets, frames and depth ----------------------------


@st.composite
def kitti_edits(draw: st.DrawFn) -> list[tuple[str, Any, Any]]:
    keys = st.sampled_from(["P_rect_02", "R_rect_00", "S_rect_02", "calib_time", "P_rect_03"])
    edit = st.one_of(
        st.tuples(st.just("calib"), keys, st.lists(tokens, max_size=14).map(" ".join)),
        st.tuples(st.just("calib-file"), st.just(0), text_lines),
        st.tuples(st.just("oxts"), st.integers(0, LENGTH - 1), text_lines),
        st.tuples(st.just("oxts-value"), st.integers(0, 29), tokens),
        st.tuples(st.just("image"), st.integers(0, LENGTH - 1), images()),
        st.tuples(st.just("depth"), st.integers(0, LENGTH - 1), images()),
    )
    return draw(st.lists(edit, min_size=1, max_size=3))


def _apply_kitti(data: Path, edits: list[tuple[str, Any, Any]]) -> None:
    calib = next(data.rglob("calib_cam_to_cam.txt"))
    drive = next(data.rglob("*_sync"))
    for what, where, value in edits:
        if what == "calib":
            lines = [ln for ln in calib.read_text().splitlines() if not ln.startswith(where)]
            calib.write_text("\n".join([*lines, f"{where}: {value}"]) + "\n")
        elif what == "calib-file":
            calib.write_text(value)
        elif what in ("oxts", "oxts-value"):
            packets = sorted((drive / "oxts" / "data").glob("*.txt"))
            packet = packets[0 if what == "oxts-value" else min(where, len(packets) - 1)]
            if what == "oxts":
                packet.write_text(value)
            else:
                numbers = packet.read_text().split() or ["0"]
                numbers[min(where, len(numbers) - 1)] = value or "x"
                packet.write_text(" ".join(numbers) + "\n")
        else:
            folder = "image_02/data" if what == "image" else "proj_depth/groundtruth/image_02"
            frames = sorted((drive / folder).glob("*.png"))
            frames[min(where, len(frames) - 1)].write_bytes(value)


@_budget(FAST)
@given(edits=kitti_edits())
@example(edits=[("calib", "S_rect_02", "0 0")])  # found by -m slow: a ZeroDivisionError
@example(edits=[("calib", "S_rect_02", "inf inf")])  # round(inf): an OverflowError
@example(edits=[("calib", "S_rect_02", "224.5 64")])
@example(edits=[("oxts", 0, "0 0 1e39 0 0 0")])  # found by -m slow: an infinite float32 pose
def test_kitti_reader(fixtures: dict[str, Path], tmp_path: Path, edits: Any) -> None:
    _property(fixtures, tmp_path, "kitti", edits)


@pytest.mark.slow
@_budget(SLOW)
@given(edits=kitti_edits())
def test_kitti_reader_slow(fixtures: dict[str, Path], tmp_path: Path, edits: Any) -> None:
    _property(fixtures, tmp_path, "kitti", edits, live=True)
