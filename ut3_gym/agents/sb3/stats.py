"""Reading a ``VecNormalize.save`` statistics file without running code from it: the pickle
is read into plain data and stand-ins (:class:`_StatsUnpickler`); nothing the file names is
called, arrays are bounded, and the statistics are checked against the model
(:func:`load_vecnormalize`)."""

from __future__ import annotations

import io
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ut3_gym.agents.sb3.refs import UnsafeModelError


class _Record:
    """Stands in for a class a ``VecNormalize.save`` file names (``VecNormalize``,
    ``RunningMeanStd``, a Gymnasium space): an empty object that the pickle's BUILD fills with
    plain state. None of the named class's code runs; calling it with arguments is refused (a
    crafted file could otherwise allocate ``RunningMeanStd(shape=(10**10,))``)."""

    def __new__(cls, *args: Any, **kwargs: Any) -> _Record:
        if args or kwargs:
            raise UnsafeModelError(f"it calls {cls.__name__} with arguments")
        return super().__new__(cls)

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2:  # (dict, slots)
            state = {**(state[0] or {}), **(state[1] or {})}
        if not isinstance(state, dict):
            raise UnsafeModelError(f"it sets a {type(state).__name__} as an object's state")
        self.__dict__.update(state)


_STATS_MAX_BYTES = 1 << 20
"""[bytes] Largest ``VecNormalize.save`` file read (one for an 8-number observation is ≈ 1 KB)."""
_STATS_MAX_ELEMENTS = 4096
"""Largest array a statistics file may hold (the largest observation space accepted)."""
_DTYPE_KINDS = frozenset("biuf")
"""Array element kinds a statistics file may hold: bool, signed and unsigned integers, floats."""


def _safe_dtype(obj: Any, align: Any = False, copy: Any = False) -> np.dtype:
    if isinstance(obj, bytes):
        obj = obj.decode("ascii", "replace")
    dt = np.dtype(obj) if isinstance(obj, str) and 0 < len(obj) <= 4 else None
    if dt is None or dt.kind not in _DTYPE_KINDS:
        raise UnsafeModelError(f"it builds the dtype {obj!r}, which is not allowed")
    return dt


class _NdarrayName:
    """``numpy.ndarray`` as a pickle names it: an argument of ``_reconstruct`` only; calling it
    (``ndarray((10**9,))``) is refused."""

    def __new__(cls, *args: Any, **kwargs: Any) -> Any:
        raise UnsafeModelError("it calls numpy.ndarray directly")


def _safe_reconstruct(cls: Any, shape: Any, dtype: Any) -> np.ndarray:
    ok = isinstance(shape, tuple) and all(isinstance(d, int) and d >= 0 for d in shape)
    n = int(np.prod(shape)) if ok and len(shape) <= 8 else -1
    if cls is not _NdarrayName or not 0 <= n <= _STATS_MAX_ELEMENTS:
        raise UnsafeModelError(f"it builds an array {cls!r} of shape {shape!r}")
    return np.ndarray.__new__(np.ndarray, shape, _safe_dtype(getattr(dtype, "str", dtype)))


def _safe_scalar(dtype: Any, data: Any = None) -> Any:
    if not isinstance(dtype, np.dtype) or dtype.kind not in _DTYPE_KINDS:
        raise UnsafeModelError(f"it builds a scalar of dtype {dtype!r}")
    if not isinstance(data, bytes) or len(data) != dtype.itemsize:
        raise UnsafeModelError("it builds a scalar from malformed data")
    return np.frombuffer(data, dtype)[0]


_RECORDS = {
    ("stable_baselines3.common.running_mean_std", "RunningMeanStd"),
    ("stable_baselines3.common.vec_env.vec_normalize", "VecNormalize"),
    ("gymnasium.spaces.box", "Box"),
    ("gymnasium.spaces.discrete", "Discrete"),
}
_STAND_INS: dict[tuple[str, str], Any] = {
    **{key: type(key[1], (_Record,), {}) for key in _RECORDS},
    ("numpy", "ndarray"): _NdarrayName,
    ("numpy", "dtype"): _safe_dtype,
    ("numpy.core.multiarray", "_reconstruct"): _safe_reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _safe_reconstruct,
    ("numpy.core.multiarray", "scalar"): _safe_scalar,
    ("numpy._core.multiarray", "scalar"): _safe_scalar,
    ("collections", "OrderedDict"): dict,
}
"""What each name a ``VecNormalize.save`` file may reference resolves to: stand-ins that run
none of the named code, or numpy's builders wrapped with bounds. A space's random generator
resolves to a :class:`_Discarded` record (the statistics never need it)."""


class _StatsUnpickler(pickle.Unpickler):
    """Unpickles a ``VecNormalize.save`` file into plain data and :class:`_Record` stand-ins:
    no class the file names is called."""

    def find_class(self, module: str, name: str) -> Any:
        hit = _STAND_INS.get((module, name))
        if hit is not None:
            return hit
        if module.startswith("numpy.random.") or module == "numpy.random":
            return _random_stand_in
        raise UnsafeModelError(f"it references {module}.{name}, which is not allowed")


class _Discarded(_Record):
    """A random generator's stand-in: its state (plain data, already read) is dropped."""

    def __setstate__(self, state: Any) -> None:
        pass


def _random_stand_in(*args: Any) -> _Record:
    """A space's pickled random generator: its constructor's arguments are names and seeds,
    and the statistics never use it, so it becomes an empty record."""
    plain = (str, int, type(None), _Record)
    if not all(isinstance(a, plain) or a is _random_stand_in for a in args):
        raise UnsafeModelError("it builds a random generator from unexpected data")
    return _Discarded()


@dataclass(frozen=True)
class ObsNormalizer:
    """``VecNormalize``'s observation normalization: clip((obs − mean)/√(var + ε), ±clip)."""

    mean: np.ndarray
    """Running mean of the observations, shape (n_obs,)."""
    var: np.ndarray
    """Running variance, shape (n_obs,)."""
    epsilon: float
    clip_obs: float

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """``obs`` (n_obs,) normalized; a ``ValueError`` for another shape (a broadcast had
        normalized a wrong-length observation against the wrong statistics)."""
        x = np.asarray(obs, np.float64)
        if x.shape != self.mean.shape:
            raise ValueError(
                f"ObsNormalizer: an observation of shape {x.shape}; valid: {self.mean.shape}, "
                "the statistics' shape"
            )
        z = (x - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)


def load_vecnormalize(
    path: str | Path, trusted: bool = False, n_obs: int | None = None
) -> ObsNormalizer | None:
    """The observation statistics of a ``VecNormalize.save`` file (``None`` when it does not
    normalize observations). Unless ``trusted``, the pickle is read into plain data and
    stand-ins (:class:`_StatsUnpickler`): nothing the file names is called.

    Args:
        path: the statistics file (≤ 1 MiB).
        trusted: unpickle with :mod:`pickle` (the file's code runs).
        n_obs: the model's observation length; the statistics must have this shape.

    Raises:
        UnsafeModelError: the file references or calls anything beyond plain data.
        ValueError: a malformed file, or statistics that are not finite, of the wrong shape or
            negative variance.
        FileNotFoundError: naming the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"VecNormalize statistics {path} do not exist")
    size = path.stat().st_size
    if size > _STATS_MAX_BYTES and not trusted:
        raise ValueError(
            f"VecNormalize file {path} is {size} bytes; statistics files are ≤ "
            f"{_STATS_MAX_BYTES} bytes"
        )
    raw = path.read_bytes()
    try:
        obj = pickle.loads(raw) if trusted else _StatsUnpickler(io.BytesIO(raw)).load()
    except UnsafeModelError as err:
        raise UnsafeModelError(
            f"VecNormalize file {path} is refused: {err}; if you trust the file, set "
            "`trusted = true` in its entry"
        ) from err
    except (
        pickle.UnpicklingError,
        EOFError,
        AttributeError,
        ValueError,
        TypeError,
        MemoryError,
        OverflowError,
        RecursionError,
    ) as err:
        raise ValueError(f"VecNormalize file {path} cannot be read ({err})") from err
    state = obj if isinstance(obj, dict) else getattr(obj, "__dict__", None)
    if not isinstance(state, dict) or "norm_obs" not in state:
        raise ValueError(f"VecNormalize file {path} holds no VecNormalize state")
    if not isinstance(state["norm_obs"], bool):
        raise ValueError(f"VecNormalize file {path}: norm_obs is {state['norm_obs']!r}, no bool")
    if not state["norm_obs"]:
        return None
    rms = state.get("obs_rms")
    if isinstance(rms, dict):
        raise ValueError(f"VecNormalize file {path} normalizes a dict observation space")
    raw_mean, raw_var = getattr(rms, "mean", None), getattr(rms, "var", None)
    epsilon, clip_obs = state.get("epsilon", 1e-8), state.get("clip_obs", 10.0)
    # Arrays as VecNormalize.save writes them (bounded by _safe_reconstruct), never lists: a
    # list of shared references expands without bound when converted.
    if not (isinstance(raw_mean, np.ndarray) and isinstance(raw_var, np.ndarray)):
        raise ValueError(f"VecNormalize file {path}: the running mean and variance are not arrays")
    if not all(isinstance(v, float) and not isinstance(v, bool) for v in (epsilon, clip_obs)):
        raise ValueError(f"VecNormalize file {path}: epsilon and clip_obs must be floats")
    mean, var = raw_mean.astype(np.float64), raw_var.astype(np.float64)
    want = (n_obs,) if n_obs is not None else mean.shape
    problems = [
        f"mean has shape {mean.shape}, the model's observations {want}"
        if mean.ndim != 1 or mean.shape != want
        else "",
        f"var has shape {var.shape}, not {mean.shape}" if var.shape != mean.shape else "",
        "its statistics are not finite"
        if not (np.isfinite(mean).all() and np.isfinite(var).all())
        else "",
        "its variance is negative" if (var < 0).any() else "",
        f"epsilon {epsilon!r} is not in 1e-20 … 1" if not 1e-20 <= epsilon < 1 else "",
        f"clip_obs {clip_obs!r} is not in (0, 1e6] (the model sees float32 observations)"
        if not 0 < clip_obs <= 1e6
        else "",
    ]
    problems = [p for p in problems if p]
    if problems:
        raise ValueError(f"VecNormalize file {path} is refused: {'; '.join(problems)}")
    return ObsNormalizer(mean=mean, var=var, epsilon=epsilon, clip_obs=clip_obs)
