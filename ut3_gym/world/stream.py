"""Streams: a camera driving through a procedural street under a drifting domain shift.

:func:`make_stream` is the public entry point. A stream is a pure function of (task spec, seed,
length): the scene and the camera path depend on the seed alone, so ``Clear`` seed s is the
unshifted twin of ``Night`` seed s; the intensity curve and the shift's noise depend on the task
too. Results are cached on disk (``UT3_GYM_CACHE``, default ``~/.cache/ut3_gym``) with atomic
writes and a checksum; a damaged cache file is regenerated, never used.
"""

from __future__ import annotations

import hashlib
import zlib
from collections import OrderedDict
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.files import atomic_write
from ut3_gym._internal.paths import cache_dir
from ut3_gym._internal.schema import BOUNDS, check_stream_pixels, whole
from ut3_gym.tasks import TaskSpec, get_task
from ut3_gym.world import schedules, shifts, weather  # noqa: F401  weather: its shifts register
from ut3_gym.world.render import MAX_DEPTH, Renderer
from ut3_gym.world.scene import CAMERA_HEIGHT, LANE_CENTER, make_scene

FPS = 10
"""[Hz] Frame rate of every stream."""
KINDS = ("clear", *shifts.SHIFTS)
"""Per-frame kind names: ``clear`` and the shifts registered when the world is imported."""


@dataclass(frozen=True)
class Stream:
    """A rendered stream of T frames at H × W pixels.

    Attributes:
        rgb: [T, H, W, 3] uint8 camera frames.
        depth: [T, H, W] float32 z-depth [m]; 0 where the ray hits nothing (sky).
        valid: [T, H, W] bool, ground truth usable: hit something at 1e-3 < z ≤ 80 m.
        poses: [T, 4, 4] float32 camera-to-world (OpenCV camera axes: x right, y down, z ahead;
            world: x right of the road, y down, z along the road, ground at y = 0).
        K: [3, 3] float32 intrinsics in pixels.
        intensity: [T] float32 shift intensity s(t) ∈ [0, 1].
        kind: per-frame kind name (``clear`` where s = 0, else ``fog``/``night``/``rain``).
        task: task name.
        seed: stream seed.
    """

    rgb: np.ndarray
    depth: np.ndarray
    valid: np.ndarray
    poses: np.ndarray
    K: np.ndarray
    intensity: np.ndarray
    kind: tuple[str, ...]
    task: str
    seed: int

    def __len__(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def stream_id(self) -> str:
        """``<task>-<seed>-<length>``: names the stream in traces and tables."""
        return f"{self.task}-{self.seed}-{len(self)}"


_RENDERING_MODULES = ("render.py", "scene.py", "schedules.py", "shifts.py", "stream.py")
"""The world's source files that determine a rendered stream's pixels (with ``weather/``)."""


def _code_version() -> str:
    """Hash of the rendering source: a change to the renderer invalidates cached streams."""
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for path in [*(here / n for n in _RENDERING_MODULES), *sorted(here.glob("weather/*.py"))]:
        h.update(path.read_bytes())
    return h.hexdigest()[:12]


WORLD_VERSION = _code_version()


def _task_code(name: str) -> int:
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


@cache
def _renderer(height: int, width: int) -> Renderer:
    return Renderer(height, width)


def camera_path(rng: np.random.Generator, length: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera positions along the road: ``x`` [m], ``z`` [m], ``yaw`` [rad], each [length].

    Speed 0.5–2 m per frame (5–20 m/s at 10 fps) with slow variation; the car wanders a little
    inside its lane and yaws with its lateral motion plus a small heading wobble.
    """
    t = np.arange(length, dtype=np.float64)
    base = rng.uniform(0.7, 1.7)
    speed = base * (1.0 + 0.25 * np.sin(2 * np.pi * (t / rng.uniform(60, 160) + rng.uniform())))
    speed = np.clip(speed, 0.5, 2.0)
    z = np.concatenate([[0.0], np.cumsum(speed[:-1])]) + rng.uniform(0.0, 50.0)
    amp, period, phase = rng.uniform(0.1, 0.45), rng.uniform(25.0, 70.0), rng.uniform(0, 2 * np.pi)
    x = LANE_CENTER + amp * np.sin(2 * np.pi * z / period + phase)
    dxdz = amp * 2 * np.pi / period * np.cos(2 * np.pi * z / period + phase)
    wobble = rng.uniform(0.0, 0.03) * np.sin(
        2 * np.pi * t / rng.uniform(20, 50) + rng.uniform(0, 6)
    )
    yaw = np.arctan(dxdz) + wobble
    return x, z, yaw


def _pose(x: float, z: float, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4, dtype=np.float64)
    T[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    T[:3, 3] = [x, -CAMERA_HEIGHT, z]
    return T


def _draw_conditions(
    spec: TaskSpec, sched_rng: np.random.Generator, length: int
) -> tuple[np.ndarray, list[str]]:
    """The shift intensity [length] and per-frame kind names, the schedule's first draws."""
    if spec.shift == shifts.NO_SHIFT:
        return np.zeros(length, dtype=np.float32), ["clear"] * length
    if spec.shift == shifts.MIXED:
        intensity, kind = schedules.draw_mixed(
            sched_rng, spec.mixed_kinds, length, spec.schedule.level
        )
        return intensity, list(kind)
    family = spec.schedule.families[int(sched_rng.integers(len(spec.schedule.families)))]
    intensity = schedules.draw_intensity(sched_rng, family, length, spec.schedule.level)
    name = shifts.get_shift(spec.shift).name
    return intensity, [name if s > 0 else "clear" for s in intensity]


def _stream_args(
    spec: TaskSpec, seed: int, length: int | None, pixels: bool = True
) -> tuple[int, int]:
    """``(seed, length)`` as ints when in :data:`BOUNDS` (``length`` None: the task's), and
    (``pixels``) the stream's frames within ``stream_pixels``; ``ValueError`` otherwise."""
    seed_hi, (lo, hi) = int(BOUNDS["seed"].hi), (int(BOUNDS["length"].lo), int(BOUNDS["length"].hi))

    if not (whole(seed) and 0 <= seed <= seed_hi):
        raise ValueError(f"seed must be an integer in 0 … {seed_hi}, got {seed!r}")
    length = spec.length if length is None else length
    if not (whole(length) and lo <= length <= hi):
        raise ValueError(f"length must be an integer in {lo} … {hi} frames, got {length!r}")
    if pixels:
        check_stream_pixels(length, spec.height, spec.width, f"stream {spec.name}-{seed}")
    return int(seed), int(length)


@checked
def render_stream(spec: TaskSpec, seed: int, length: int) -> Stream:
    """Render a stream without the cache (see :func:`make_stream`): ``seed`` and ``length``
    within their :data:`BOUNDS`, as there."""
    seed, length = _stream_args(spec, seed, length)
    H, W = spec.height, spec.width
    path_rng = np.random.default_rng([seed, 1])
    xs, zs, yaws = camera_path(path_rng, length)
    scene = make_scene(np.random.default_rng([seed, 0]), float(zs[0]), float(zs[-1]))
    code = _task_code(spec.name)
    sched_rng = np.random.default_rng([seed, 2, code])
    intensity, kind = _draw_conditions(spec, sched_rng, length)
    airlight = float(sched_rng.uniform(0.72, 0.88))
    rain_state = shifts.draw_rain_state(sched_rng, H, W)
    renderer = _renderer(H, W)
    rgb = np.empty((length, H, W, 3), dtype=np.uint8)
    depth = np.empty((length, H, W), dtype=np.float32)
    poses = np.empty((length, 4, 4), dtype=np.float32)
    for t in range(length):
        r = renderer.cast(scene, float(xs[t]), float(zs[t]), float(yaws[t]))
        img = r.day(renderer.sky)
        s = float(intensity[t])
        frame_rng = np.random.default_rng([seed, 3, code, t])
        if kind[t] != "clear":
            where = shifts.ShiftFrame(
                render=r,
                scene=scene,
                camera=np.array([xs[t], CAMERA_HEIGHT, zs[t]], np.float32),
                yaw=float(yaws[t]),
                a=renderer.a,
                b=renderer.b,
                frame=t,
                airlight=airlight,
                rain=rain_state,
            )
            shifted = shifts.get_shift(kind[t]).apply(img, where, s, frame_rng)
            if not (isinstance(shifted, np.ndarray) and shifted.shape == img.shape):
                raise ValueError(
                    f"shift {kind[t]!r}: apply returned {type(shifted).__name__} "
                    f"{getattr(shifted, 'shape', '')}; valid: an RGB array of shape {img.shape}"
                )
            if shifted.dtype.kind != "f" or not np.isfinite(shifted).all():
                raise ValueError(f"shift {kind[t]!r}: apply returned non-finite or non-float RGB")
            img = shifted
        rgb[t] = np.round(np.clip(img, 0.0, 1.0) * 255.0).astype(np.uint8)
        depth[t] = np.where(np.isfinite(r.depth), r.depth, 0.0)
        poses[t] = _pose(float(xs[t]), float(zs[t]), float(yaws[t]))
    valid = (depth > 1e-3) & (depth <= MAX_DEPTH)
    return Stream(
        rgb=rgb,
        depth=depth,
        valid=valid,
        poses=poses,
        K=renderer.K.copy(),
        intensity=intensity.astype(np.float32),
        kind=tuple(kind),
        task=spec.name,
        seed=seed,
    )


_ARRAYS = ("rgb", "depth", "valid", "poses", "K", "intensity")
_MEMO: OrderedDict[str, Stream] = OrderedDict()
"""Streams already loaded in this process (episodes replay streams; loading and hashing a
cached stream costs milliseconds, a table-backend step microseconds)."""
_MEMO_BYTES = 1 << 30
"""The memo's budget [bytes], least recently used first out: the 250 train streams of 20
frames (≈ 2.2 MB each) fit, so an SB3 run over them stops re-reading and re-hashing a stream
at every reset (a count of 32 streams made the scheduler's training ≈ 3× slower)."""


def _nbytes(stream: Stream) -> int:
    return sum(getattr(stream, name).nbytes for name in _ARRAYS)


def _remember(key: str, stream: Stream) -> None:
    """Memoize ``stream``, dropping the least recently used past :data:`_MEMO_BYTES`."""
    _MEMO[key] = stream
    total = sum(_nbytes(s) for s in _MEMO.values())
    while len(_MEMO) > 1 and total > _MEMO_BYTES:
        _, old = _MEMO.popitem(last=False)
        total -= _nbytes(old)


def _checksum(arrays: dict[str, np.ndarray], kind: tuple[str, ...]) -> str:
    h = hashlib.sha256()
    for name in _ARRAYS:
        h.update(name.encode())
        h.update(np.ascontiguousarray(arrays[name]).tobytes())
    h.update("\n".join(kind).encode())
    return h.hexdigest()


def _cache_path(spec: TaskSpec, seed: int, length: int) -> Path:
    return (
        cache_dir()
        / "streams"
        / f"{spec.name}-{spec.stream_digest()}-{WORLD_VERSION}-{seed}-{length}.npz"
    )


def _save(path: Path, stream: Stream) -> None:
    arrays = {name: getattr(stream, name) for name in _ARRAYS}
    digest = np.array(_checksum(arrays, stream.kind))
    atomic_write(path, lambda f: np.savez(f, **arrays, kind=np.array(stream.kind), sha256=digest))


def _load(path: Path, spec: TaskSpec, seed: int) -> Stream | None:
    """The cached stream at ``path``, or ``None`` when it is missing, truncated or corrupted."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {name: z[name] for name in _ARRAYS}
            kind = tuple(str(k) for k in z["kind"])
            digest = str(z["sha256"])
    except FileNotFoundError:
        return None
    except Exception:
        return None
    if _checksum(arrays, kind) != digest:
        return None
    return Stream(**arrays, kind=kind, task=spec.name, seed=seed)


def read_recorded(spec: TaskSpec, seed: int, length: int) -> Stream:
    """Stream ``seed`` of a ``folder`` task: its ``seed``-th sequence, first ``length`` frames,
    fitted to the task's resolution (see :mod:`ut3_gym.world.recorded`)."""
    from ut3_gym.world import recorded

    if spec.folder is None:
        raise ValueError(f"task {spec.name!r} is not a folder task")
    names = recorded.sequences(spec.folder)
    if seed >= len(names):
        raise ValueError(
            f"stream seed {seed} is out of range: {spec.folder.path} holds {len(names)} "
            f"{spec.folder.format} sequences (seeds 0..{len(names) - 1})"
        )
    raw = recorded.read_sequence(spec.folder, names[seed], spec.height, spec.width, length)
    if len(raw.rgb) < length:
        raise recorded.RecordedDataError(
            f"sequence {names[seed]} under {spec.folder.path} has {len(raw.rgb)} frames, fewer "
            f"than the episode length {length}"
            + (f"; give a length of {len(raw.rgb)} or less" if len(raw.rgb) >= 2 else "")
        )
    rgb, depth, valid, K = recorded.fit(raw, spec.height, spec.width)
    return Stream(
        rgb=rgb,
        depth=depth,
        valid=valid,
        poses=recorded.relative_poses(raw.poses),
        K=K,
        intensity=raw.intensity,
        kind=tuple(raw.kind),
        task=spec.name,
        seed=seed,
    )


def _recorded(spec: TaskSpec, seed: int, length: int, use_cache: bool) -> Stream:
    if not use_cache:
        return read_recorded(spec, seed, length)
    key = f"recorded:{spec.name}-{spec.stream_digest()}-{seed}-{length}"
    stream = _MEMO.get(key)
    if stream is not None:
        _MEMO.move_to_end(key)
    else:
        stream = read_recorded(spec, seed, length)
        for name in _ARRAYS:
            getattr(stream, name).setflags(write=False)
        _remember(key, stream)
    return stream


@checked
def make_stream(
    task: str | TaskSpec, seed: int, length: int | None = None, *, use_cache: bool = True
) -> Stream:
    """The stream ``(task, seed)``: same arguments, byte-identical arrays in any process.

    Args:
        task: a task name (see ``envs/``) or a :class:`~ut3_gym.tasks.TaskSpec`.
        seed: an integer in 0 … 2³¹ − 1.
        length: [frames] defaults to the task's length (100).
        use_cache: read and write the on-disk cache.

    Raises:
        ValueError: on an unknown task, or a seed or length outside its bound (``BOUNDS``).

    >>> s = make_stream("Clear", 0, length=2)
    >>> s.rgb.shape, s.depth.dtype, s.kind
    ((2, 64, 224, 3), dtype('float32'), ('clear', 'clear'))
    """
    spec = get_task(task)
    if spec.kind == "folder":
        seed, length = _stream_args(spec, seed, length, pixels=False)
        return _recorded(spec, seed, length, use_cache)
    seed, length = _stream_args(spec, seed, length)
    if not use_cache:
        return render_stream(spec, seed, length)
    path = _cache_path(spec, seed, length)
    memo_key = str(path)
    stream = _MEMO.get(memo_key)
    if stream is not None:
        _MEMO.move_to_end(memo_key)
        return stream
    stream = _load(path, spec, seed)
    if stream is None:
        stream = render_stream(spec, seed, length)
        _save(path, stream)
    for name in _ARRAYS:  # shared between callers: read-only
        getattr(stream, name).setflags(write=False)
    _remember(memo_key, stream)
    return stream
