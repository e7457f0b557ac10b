"""The world: determinism, contracts, analytic depth, physical shifts, cache, bad input."""

from __future__ import annotations

import hashlib
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ut3_gym import make_stream
from ut3_gym.tasks import get_task, parse_task
from ut3_gym.world import shifts
from ut3_gym.world.render import Renderer, intrinsics
from ut3_gym.world.scene import BUILDING, CAMERA_HEIGHT, Scene
from ut3_gym.world.stream import _cache_path

TASKS = ("Clear", "Night", "Foggy", "Rainy", "Mixed")


def _digest(task: str, seed: int, length: int) -> str:
    s = make_stream(task, seed, length, use_cache=False)
    h = hashlib.sha256()
    for a in (s.rgb, s.depth, s.valid, s.poses, s.K, s.intensity):
        h.update(a.tobytes())
    h.update(",".join(s.kind).encode())
    return h.hexdigest()


def _one_box_scene(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> Scene:
    return Scene(
        lo=np.array([lo], np.float32),
        hi=np.array([hi], np.float32),
        material=np.array([BUILDING]),
        color=np.full((1, 3), 0.5, np.float32),
        param=np.array([[3.0, 3.0, 0.5, 1.0]], np.float32),
        lamps=np.zeros((0, 3), np.float32),
        districts=np.array([[-1e9, 0.0]]),
        verge_colors=np.full((3, 3), 0.4, np.float32),
    )


def test_deterministic_across_processes() -> None:
    code = (
        "from tests.world.test_world import _digest; "
        "print(_digest('Night', 3, 6)); print(_digest('Rainy', 4, 6))"
    )
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root
    ).stdout.split()
    assert out == [_digest("Night", 3, 6), _digest("Rainy", 4, 6)]


@pytest.mark.parametrize("task", TASKS)
def test_shapes_and_dtypes(task: str) -> None:
    s = make_stream(task, 1, length=5, use_cache=False)
    spec = get_task(task)
    T, H, W = 5, spec.height, spec.width
    assert s.rgb.shape == (T, H, W, 3) and s.rgb.dtype == np.uint8
    assert s.depth.shape == (T, H, W) and s.depth.dtype == np.float32
    assert s.valid.shape == (T, H, W) and s.valid.dtype == np.bool_
    assert s.poses.shape == (T, 4, 4) and s.poses.dtype == np.float32
    assert s.K.shape == (3, 3) and s.K.dtype == np.float32
    assert s.intensity.shape == (T,) and s.intensity.dtype == np.float32
    assert len(s.kind) == T
    assert np.all((s.intensity >= 0) & (s.intensity <= 1))
    assert np.all(s.depth[s.valid] <= 80.0) and np.all(s.depth[s.valid] > 1e-3)
    np.testing.assert_allclose(s.poses[:, 1, 3], -CAMERA_HEIGHT)  # 1.65 m above the road


def test_intrinsics_are_kitti_like() -> None:
    K = intrinsics(64, 224)
    np.testing.assert_allclose(K[:2], [[0.58 * 224, 0, 112], [0, 1.92 * 64, 32]])


def test_camera_moves_half_to_two_metres_per_frame() -> None:
    s = make_stream("Clear", 2, length=30, use_cache=False)
    step = np.linalg.norm(np.diff(s.poses[:, :3, 3], axis=0), axis=1)
    assert np.all(step >= 0.5 - 1e-4) and np.all(step <= 2.0 + 0.05)


def test_flat_road_depth_is_analytic() -> None:
    r = Renderer(64, 224)
    scene = _one_box_scene((0.0, 0.0, -1e5), (0.1, 0.1, -1e5 + 0.1))  # culled: only ground
    out = r.cast(scene, cam_x=0.0, cam_z=0.0, yaw=0.0)
    fy, cy = r.K[1, 1], r.K[1, 2]
    for v in range(33, 64):
        np.testing.assert_allclose(out.depth[v], fy * CAMERA_HEIGHT / (v - cy), rtol=1e-5)
    assert np.all(np.isinf(out.depth[:33]))  # above and on the horizon: sky


def test_wall_at_known_distance() -> None:
    r = Renderer(64, 224)
    scene = _one_box_scene((-200.0, 0.0, 20.0), (200.0, 60.0, 30.0))
    out = r.cast(scene, cam_x=0.0, cam_z=0.0, yaw=0.0)
    fy, cy = r.K[1, 1], r.K[1, 2]
    ground = fy * CAMERA_HEIGHT / (np.arange(64) - cy + 1e-9)
    rows = np.nonzero((np.arange(64) <= cy) | (ground > 20.0))[0]
    np.testing.assert_allclose(out.depth[rows], 20.0, rtol=1e-5)
    # Yawed camera: z-depth of a fronto-parallel wall varies across columns as expected.
    yaw = 0.1
    out = r.cast(scene, cam_x=0.0, cam_z=0.0, yaw=yaw)
    a = (np.arange(224) - r.K[0, 2]) / r.K[0, 0]
    expected = 20.0 / (-a * np.sin(yaw) + np.cos(yaw))
    np.testing.assert_allclose(out.depth[10], expected, rtol=1e-4)


def test_fog_contrast_falls_with_distance_and_intensity() -> None:
    rgb = np.zeros((1, 2, 3), np.float32)
    rgb[0, 1] = 1.0  # a black and a white pixel at the same distance

    def contrast(dist: float, s: float) -> float:
        out = shifts.fog(rgb, np.full((1, 2), dist, np.float32), s)
        return float(out[0, 1, 0] - out[0, 0, 0])

    assert contrast(5.0, 0.0) == pytest.approx(1.0)
    assert contrast(10.0, 0.5) > contrast(40.0, 0.5) > contrast(80.0, 0.5)
    assert contrast(20.0, 0.2) > contrast(20.0, 0.6) > contrast(20.0, 1.0)
    # Koschmieder: contrast = exp(−β·ℓ)
    assert contrast(30.0, 1.0) == pytest.approx(np.exp(-shifts.FOG_BETA_MAX * 30.0), rel=1e-5)


def test_night_brightness_falls_with_intensity() -> None:
    s = make_stream("Night", 4, length=100)
    day = make_stream("Clear", 4, length=100)
    ratio = s.rgb.mean(axis=(1, 2, 3)) / day.rgb.mean(axis=(1, 2, 3))
    lo, hi = s.intensity < 0.05, s.intensity > 0.5
    assert lo.any() and hi.any()
    assert ratio[hi].mean() < 0.5 * ratio[lo].mean()
    order = np.argsort(s.intensity)
    assert np.corrcoef(s.intensity[order], ratio[order])[0, 1] < -0.8


@pytest.mark.parametrize("task", ("Night", "Foggy", "Rainy", "Mixed"))
def test_shifted_task_is_its_clear_twin_where_unshifted(task: str) -> None:
    shifted, clear = make_stream(task, 5, length=60), make_stream("Clear", 5, length=60)
    np.testing.assert_array_equal(shifted.depth, clear.depth)  # same scene and path
    calm = shifted.intensity == 0
    np.testing.assert_array_equal(shifted.rgb[calm], clear.rgb[calm])
    assert (shifted.intensity > 0.5).any()
    assert not np.array_equal(shifted.rgb[~calm], clear.rgb[~calm])


def test_clear_never_shifts() -> None:
    for seed in (0, 7, 123):
        s = make_stream("Clear", seed, length=20, use_cache=False)
        assert np.all(s.intensity == 0) and set(s.kind) == {"clear"}


def test_mixed_visits_several_kinds_smoothly() -> None:
    s = make_stream("Mixed", 2)
    assert len({k for k in s.kind if k != "clear"}) == 3
    for t in range(1, len(s)):
        if s.kind[t] != s.kind[t - 1] and "clear" not in (s.kind[t], s.kind[t - 1]):
            pytest.fail("kind changed without passing through clear")
    assert np.abs(np.diff(s.intensity)).max() < 0.35


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"task": "Nite", "seed": 0}, "valid: ['Clear'"),
        ({"task": "Night", "seed": -1}, "seed must be an integer in 0 …"),
        (
            {"task": "Night", "seed": 1.5},
            "make_stream: seed = 1.5: input should be",
        ),
        ({"task": "Night", "seed": 0, "length": 0}, "length must be an integer in 2 … 10000"),
        ({"task": "Night", "seed": 1, "length": 10_001}, "length must be an integer in 2 …"),
    ],
)
def test_bad_input_raises_value_error(kwargs: dict, needle: str) -> None:
    with pytest.raises(ValueError, match=needle.replace("[", r"\[")):
        make_stream(**kwargs)


def test_unlisted_seed_is_a_valid_stream() -> None:
    assert len(make_stream("Foggy", 987654, length=2, use_cache=False)) == 2


def test_cache_detects_corruption(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("UT3_GYM_CACHE", str(tmp_path))
    first = make_stream("Rainy", 6, length=4)
    path = _cache_path(get_task("Rainy"), 6, 4)
    assert path.is_file() and path.parent.parent == tmp_path
    # Truncate, then flip bytes: both are detected and the stream regenerated.
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    again = make_stream("Rainy", 6, length=4)
    np.testing.assert_array_equal(again.rgb, first.rgb)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    again = make_stream("Rainy", 6, length=4)
    np.testing.assert_array_equal(again.rgb, first.rgb)
    assert not list(tmp_path.rglob("*.tmp"))


def test_task_spec_is_data(tmp_path: Path) -> None:
    text = (Path(__file__).resolve().parents[2] / "envs" / "foggy.toml").read_text()
    path = tmp_path / "dense_fog.toml"
    dense = text.replace('name = "Foggy"', 'name = "DenseFog"').replace("0.6, 1.0", "1.0, 1.0")
    path.write_text(dense.replace('"ramp", "plateau", "fluctuate", "onset"', '"onset"'))
    spec = parse_task(path)
    assert spec.name == "DenseFog" and spec.schedule.level == (1.0, 1.0)
    s = make_stream(spec, 1, length=50, use_cache=False)
    assert s.intensity.max() == pytest.approx(1.0)
    path.write_text(text + "\nbogus = 1\n")
    with pytest.raises(ValueError, match="unknown field 'bogus'"):
        parse_task(path)
    path.write_text(re.sub(r"(?m)^val = .*$", "val = [1, 8]", text))  # 1 is a test seed
    with pytest.raises(ValueError, match="disjoint"):
        parse_task(path)


def _sepia(rgb: np.ndarray, frame: shifts.ShiftFrame, s: float, rng: np.random.Generator):
    """A toy shift: towards sepia with s, darker where the frame's render says road is far."""
    tone = rgb @ np.array([[0.39, 0.35, 0.27], [0.77, 0.69, 0.53], [0.19, 0.17, 0.13]], np.float32)
    far = np.clip(np.minimum(frame.render.ray, 1e4) / 80.0, 0.0, 1.0)[..., None]
    return ((1 - s) * rgb + s * np.clip(tone * (1 - 0.3 * far), 0, 1)).astype(np.float32)


def test_a_shift_registered_from_a_test_module_renders(tmp_path: Path) -> None:
    """Adding a shift = one registered function + one task file naming it."""
    shifts.register_shift(shifts.Shift("sepia", _sepia))
    try:
        text = (Path(__file__).resolve().parents[2] / "envs" / "foggy.toml").read_text()
        path = tmp_path / "sepia.toml"
        path.write_text(text.replace('name = "Foggy"', 'name = "Sepia"').replace("fog", "sepia"))
        spec = parse_task(path)
        assert spec.shift == "sepia"
        s = make_stream(spec, 1, length=30, use_cache=False)
        clear = make_stream("Clear", 1, length=30)
        assert set(s.kind) <= {"clear", "sepia"} and "sepia" in s.kind
        unshifted = s.intensity == 0
        np.testing.assert_array_equal(s.rgb[unshifted], clear.rgb[unshifted])
        assert not np.array_equal(s.rgb[~unshifted], clear.rgb[~unshifted])
        np.testing.assert_array_equal(s.depth, clear.depth)
        mixed = 'shift = "mixed"\nmixed_kinds = ["sepia", "night"]'
        path.write_text(path.read_text().replace('shift = "sepia"', mixed))
        m = make_stream(parse_task(path), 2, length=30, use_cache=False)
        assert set(m.kind) <= {"clear", "sepia", "night"} and "sepia" in m.kind
    finally:
        del shifts.SHIFTS["sepia"]
    path.write_text(text.replace('shift = "fog"', 'shift = "sepia"'))
    with pytest.raises(ValueError, match=r"shift must be one of .*'fog'.*got 'sepia'"):
        parse_task(path)


_USER_SHIFT = """
import numpy as np
from ut3_gym.world import shifts

def tint(rgb, frame, s, rng):
    return np.clip(rgb * (1 - {amount} * s), 0, 1).astype(np.float32)

shifts.register_shift(shifts.Shift("tint", tint))
"""
_DIGEST = """
import sys; sys.path.insert(0, sys.argv[1])
import usershift, ut3_gym
from pathlib import Path
from ut3_gym.tasks import parse_task
spec = parse_task(Path(sys.argv[2]))
print(spec.stream_digest())
"""


def test_a_user_shift_whose_code_changes_gets_new_cache_keys(tmp_path: Path) -> None:
    """The stale-cache trap: the stream, table and trace keys hashed only the package's world
    files, so a user's shift whose code changed replayed what its old code had cached."""
    import subprocess
    import sys

    text = (Path(__file__).resolve().parents[2] / "envs" / "foggy.toml").read_text()
    task = tmp_path / "tint.toml"
    task.write_text(text.replace('name = "Foggy"', 'name = "Tint"').replace('"fog"', '"tint"'))

    def digest(amount: float) -> str:
        (tmp_path / "usershift.py").write_text(_USER_SHIFT.format(amount=amount))
        run = subprocess.run(
            [sys.executable, "-c", _DIGEST, str(tmp_path), str(task)],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert run.returncode == 0, run.stderr
        return run.stdout.strip().splitlines()[-1]

    first, again, changed = digest(0.5), digest(0.5), digest(0.7)
    assert first == again != changed  # the digest keys the stream cache, tables and traces


@pytest.mark.parametrize("task", ["Clear", "Night", "Mixed"])
def test_lazy_stream_draws_the_rendered_conditions(task: str) -> None:
    from ut3_gym.world.lazy import LazyStream

    lazy = LazyStream(get_task(task), 5, 12)
    assert lazy._full is None  # nothing rendered yet
    full = make_stream(task, 5, length=12)
    np.testing.assert_array_equal(lazy.intensity, full.intensity)
    assert lazy.kind == full.kind and len(lazy) == len(full) and lazy.stream_id == full.stream_id
    np.testing.assert_array_equal(lazy.rgb, full.rgb)  # pixels on first use
