"""Loading Stable-Baselines3 models without running code from the file.

An SB3 ``.zip`` holds the weights (``*.pth``, checked here with ``torch.load(weights_only=True)``
before SB3 reads them) and a JSON ``data`` file whose non-JSON values are ``:serialized:``
cloudpickle blobs: unpickling them runs whatever the file's author put there. :func:`load_sb3`
never unpickles them: every serialized entry is replaced through SB3's ``custom_objects`` by an
object built here from the entry's readable fields (spaces from their shape and bounds, the
policy class from its name, schedules by constants — they only matter for training), dropped
(buffers of the last rollout), or — ``policy_kwargs`` and the like — read by an unpickler that
admits only plain data and the *names* of torch layer and optimizer classes and SB3's network
parts (nothing can be imported, called or built; ``policy_kwargs`` is then checked against a
bounded schema, :class:`PolicyKwargs`). A zip with a serialized entry this cannot
rebuild is refused unless the caller trusts it (``trusted=True``: the leaderboard entry says
``trusted = true``), in which case SB3 loads it as usual — that is code the caller runs.

A ``VecNormalize`` statistics file is a pickle too; :func:`load_vecnormalize` unpickles it with
an allow-list of the classes such a file holds (numpy arrays, SB3's ``RunningMeanStd``,
Gymnasium spaces), refusing anything else.
"""

from __future__ import annotations

import base64
import io
import json
import pickle
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator

from ut3_gym._internal.schema import FileManifest, SchemaError, format_error, validate
from ut3_gym.io import sha256_file


class UnsafeModelError(ValueError):
    """A model file needs unpickling (code from the file would run), or fails its manifest."""


_DROPPED = frozenset(
    {
        "_last_obs",
        "_last_episode_starts",
        "_last_original_obs",
        "ep_info_buffer",
        "ep_success_buffer",
        "rollout_buffer_class",
        "replay_buffer_class",
        "action_noise",
        "_episode_storage",
    }
)
"""Serialized entries that only training uses: replaced by ``None`` (SB3 rebuilds defaults)."""

_SCHEDULES = frozenset(
    {"lr_schedule", "clip_range", "clip_range_vf", "exploration_schedule", "learning_rate"}
)
"""Serialized entries that are schedules: replaced by a constant (inference never calls them
except ``lr_schedule(1)`` when the optimizer is built)."""

_NUMBER = r"[-+]?(?:\d+\.?\d*(?:[eE][-+]?\d+)?|inf|nan)"


def algorithms() -> dict[str, type]:
    """Every SB3 algorithm class by lower-case name (``a2c``, ``dqn``, ``ppo``, ``sac`` …),
    looked up in ``stable_baselines3`` (and ``sb3_contrib`` where installed)."""
    import importlib

    from stable_baselines3.common.base_class import BaseAlgorithm

    out: dict[str, type] = {}
    for module_name in ("stable_baselines3", "sb3_contrib"):
        try:
            module = importlib.import_module(module_name)
        except ImportError:
            continue
        for attr in dir(module):
            obj = getattr(module, attr)
            if (
                isinstance(obj, type)
                and issubclass(obj, BaseAlgorithm)
                and obj is not BaseAlgorithm
            ):
                out.setdefault(attr.lower(), obj)
    out.pop("basealgorithm", None)
    return out


def algorithm(name: str) -> type:
    """The SB3 algorithm class named ``name`` (case-insensitive).

    Raises:
        ValueError: naming the valid algorithms.
    """
    algos = algorithms()
    cls = algos.get(str(name).lower())
    if cls is None:
        raise ValueError(f"unknown SB3 algorithm {name!r}; valid: {sorted(algos)}")
    return cls


def check_manifest(path: Path) -> None:
    """Verify ``path`` against the sha256 of its manifest ``<stem>.json`` where one exists
    (``ut3-gym train-scheduler`` writes it).

    Raises:
        UnsafeModelError: naming the file, both digests and the rebuild command.
    """
    mpath = path.with_suffix(".json")
    if not mpath.is_file():
        return
    try:
        manifest = json.loads(mpath.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise UnsafeModelError(f"manifest {mpath} of model {path} is unreadable ({err})") from err
    try:
        m = validate(FileManifest, manifest, f"manifest {mpath} of model {path}")
    except SchemaError as err:
        raise UnsafeModelError(str(err)) from None
    expected = m.sha256
    digest = sha256_file(path)
    if digest != expected:
        rebuild = m.rebuild or "ut3-gym train-scheduler"
        raise UnsafeModelError(
            f"model {path} does not match its manifest {mpath.name}: sha256 {digest[:12]}… ≠ "
            f"{str(expected)[:12]}… (corrupted or replaced); rebuild it with `{rebuild}`"
        )


def _space(key: str, fields: dict[str, Any]) -> Any:
    """A Box or Discrete space from the readable fields SB3 stores next to its pickle."""
    from gymnasium import spaces

    kind = str(fields.get(":type:", ""))
    if kind.endswith("discrete.Discrete'>"):
        text = str(fields.get("n"))  # SB3 stores the readable fields as their str()
        n = int(text) if re.fullmatch(r"\d{1,6}", text) else -1
        if not 1 <= n <= 1024:
            raise UnsafeModelError(f"{key}: n = {text!r}; valid: an integer in 1 … 1024")
        return spaces.Discrete(n, start=int(fields.get("start", 0)))
    if kind.endswith("box.Box'>"):
        shape = tuple(int(v) for v in re.findall(r"\d+", str(fields["_shape"])))
        if not shape or int(np.prod(shape)) > 4096:
            raise UnsafeModelError(f"{key}: shape {shape}; valid: at most 4096 values")
        dtype = np.dtype(str(fields["dtype"]))

        def values(text: str) -> np.ndarray:
            found = re.findall(_NUMBER, str(text))
            arr = np.array([float(v) for v in found], dtype=dtype)
            if arr.size != int(np.prod(shape)):
                raise UnsafeModelError(f"{key}: cannot read its bounds without unpickling")
            return arr.reshape(shape)

        return spaces.Box(values(fields["low"]), values(fields["high"]), dtype=dtype)
    raise UnsafeModelError(f"{key}: a {kind or 'space'} is rebuilt only by unpickling")


def _schedule(fields: dict[str, Any]) -> Any:
    """A constant schedule of the value a ``ConstantSchedule`` / ``FloatSchedule`` reads."""
    from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule

    text = " ".join(str(v) for k, v in fields.items() if k != ":serialized:")
    found = re.search(r"val=(" + _NUMBER + ")", text) or re.search(r"start=(" + _NUMBER + ")", text)
    return FloatSchedule(ConstantSchedule(float(found.group(1)) if found else 0.0))


def _policy_class(cls: type, fields: dict[str, Any]) -> type:
    """The policy class among ``cls.policy_aliases`` whose name and module the entry records."""
    name = re.search(r"<function (\w+)\.__init__", str(fields.get("__init__", "")))
    module = fields.get("__module__")
    for candidate in getattr(cls, "policy_aliases", {}).values():
        if name and candidate.__name__ == name.group(1) and candidate.__module__ == module:
            return candidate
    aliases = sorted(getattr(cls, "policy_aliases", {}))
    raise UnsafeModelError(
        f"policy_class: {name.group(1) if name else 'a custom class'} from {module} is not one "
        f"of {cls.__name__}'s policies {aliases}; it is rebuilt only by unpickling"
    )


@dataclass(frozen=True)
class _ClassRef:
    """A class named by a pickle, held as a name: not callable, so a pickle that would *call*
    a class (``torch.nn.Linear(100000, 100000)``: a 40 GB allocation) fails to load."""

    module: str
    name: str

    def resolve(self) -> type:
        """The named class, if it is a torch layer or optimizer or one of SB3's network parts
        defined in that module (no dotted names: they walk attributes to anything)."""
        import importlib

        import torch

        allowed = "." not in self.name and (
            self.module.startswith(("torch.nn.modules.", "torch.optim."))
            or self.module == "stable_baselines3.common.torch_layers"
        )
        obj = getattr(importlib.import_module(self.module), self.name, None) if allowed else None
        if not (
            isinstance(obj, type)
            and obj.__module__ == self.module
            and issubclass(obj, torch.nn.Module | torch.optim.Optimizer)
        ):
            raise UnsafeModelError(f"it references {self.module}.{self.name}")
        return obj


class _ClassRefUnpickler(pickle.Unpickler):
    """Unpickles plain data (the pickle opcodes for numbers, strings, lists, tuples and dicts)
    and class *names* (:class:`_ClassRef`); nothing can be imported, called or built."""

    def find_class(self, module: str, name: str) -> Any:
        ref = _ClassRef(module, name)
        ref.resolve()  # refuse a disallowed reference at once, naming it
        return ref


_PLAIN = (str, int, float, bool, type(None), bytes)


def _resolved(value: Any, depth: int = 0) -> Any:
    """``value`` with every :class:`_ClassRef` replaced by its class; anything that is neither
    plain data nor a reference is refused."""
    if depth > 16:
        raise UnsafeModelError("it nests deeper than 16 levels")
    if isinstance(value, _ClassRef):
        return value.resolve()
    if isinstance(value, _PLAIN):
        return value
    if isinstance(value, list | tuple):
        return type(value)(_resolved(v, depth + 1) for v in value)
    if isinstance(value, dict):
        return {_resolved(k, depth + 1): _resolved(v, depth + 1) for k, v in value.items()}
    raise UnsafeModelError(f"it holds a {type(value).__name__}, not plain data")


def _class_refs(item: dict[str, Any]) -> Any:
    """The value of a serialized entry that holds only data and allowed class references."""
    blob = base64.b64decode(str(item[":serialized:"]).encode())
    try:
        raw = _ClassRefUnpickler(io.BytesIO(blob)).load()
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, IndexError) as err:
        raise UnsafeModelError(str(err)) from err
    except TypeError as err:  # a REDUCE/NEWOBJ on a class name: the pickle calls a class
        raise UnsafeModelError(f"it calls a class it names ({err})") from err
    return _resolved(raw)


_WIDTH = Annotated[int, Field(ge=1, le=2048, strict=True)]
_LAYERS = Annotated[list[_WIDTH], Field(max_length=8)]
_KWARG = int | float | bool | str | None | tuple[float, ...] | list[float]


class PolicyKwargs(BaseModel):
    """What an SB3 zip's ``policy_kwargs`` may hold without ``trusted``: plain, bounded data
    (layer widths ≤ 2048, ≤ 8 layers) and allow-listed classes, which SB3 instantiates with
    its own arguments. A file can name a class but never call one."""

    model_config = ConfigDict(strict=True, extra="forbid", arbitrary_types_allowed=True)

    net_arch: _LAYERS | dict[str, _LAYERS] | list[dict[str, _LAYERS]] | None = None
    activation_fn: type | None = None
    ortho_init: bool | None = None
    log_std_init: float | None = None
    full_std: bool | None = None
    use_sde: bool | None = None
    clip_mean: Annotated[float, Field(ge=0.0, le=100.0)] | None = None
    use_expln: bool | None = None
    squash_output: bool | None = None
    share_features_extractor: bool | None = None
    normalize_images: bool | None = None
    n_critics: Annotated[int, Field(ge=1, le=16)] | None = None
    n_quantiles: Annotated[int, Field(ge=1, le=1024)] | None = None
    features_extractor_class: type | None = None
    features_extractor_kwargs: dict[str, Annotated[int, Field(ge=0, le=4096)] | bool] | None = None
    optimizer_class: type | None = None
    optimizer_kwargs: dict[str, _KWARG] | None = None

    @field_validator("activation_fn", "features_extractor_class", "optimizer_class")
    @classmethod
    def _role(cls, value: type | None, info: ValidationInfo) -> type | None:
        """Each class slot takes only classes of its role (SB3 instantiates them)."""
        if value is None:
            return value
        import torch
        from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

        ok = {
            "activation_fn": lambda c: c.__module__ == "torch.nn.modules.activation",
            "features_extractor_class": lambda c: (
                issubclass(c, BaseFeaturesExtractor) and c is not BaseFeaturesExtractor
            ),
            "optimizer_class": lambda c: (
                issubclass(c, torch.optim.Optimizer) and c is not torch.optim.Optimizer
            ),
        }[str(info.field_name)]
        if not ok(value):
            raise ValueError(f"{value.__module__}.{value.__name__} is not a {info.field_name}")
        return value


def _policy_kwargs(item: Any) -> dict[str, Any]:
    """``policy_kwargs`` checked against :class:`PolicyKwargs`: a serialized entry (read by
    :class:`_ClassRefUnpickler`) or plain JSON (held in the zip's data as it is)."""
    value = _class_refs(item) if isinstance(item, dict) and ":serialized:" in item else item
    if not isinstance(value, dict):
        raise UnsafeModelError("policy_kwargs is not a dict")
    try:
        PolicyKwargs.model_validate(value)
    except ValidationError as err:
        raise UnsafeModelError(format_error(err, "policy_kwargs")) from None
    return value


_SIZES = {"n_steps": 10**6, "n_envs": 256, "batch_size": 10**6, "buffer_size": 10**7,
          "n_epochs": 1000, "learning_starts": 10**8, "gradient_steps": 10**4}  # fmt: skip
"""Plain integers of an SB3 zip's data that size what loading allocates (rollout and replay
buffers), with their bounds."""
_ROLLOUT_MAX = 10**7
"""[transitions] n_steps × n_envs: the rollout buffer PPO and A2C allocate on load."""


def _check_plain(path: Path, data: dict[str, Any]) -> None:
    """Bound the plain (non-serialized) fields of a zip's data that SB3 uses as they are."""
    for key, hi in _SIZES.items():
        v = data.get(key)
        if v is not None and not (type(v) is int and 0 <= v <= hi):
            raise UnsafeModelError(f"model {path}: {key} = {v!r}; valid: an integer in 0 … {hi}")
    rollout = int(data.get("n_steps") or 0) * int(data.get("n_envs") or 1)
    if rollout > _ROLLOUT_MAX:
        raise UnsafeModelError(
            f"model {path}: n_steps × n_envs = {rollout} transitions; at most {_ROLLOUT_MAX}"
        )


def safe_custom_objects(path: Path, cls: type) -> tuple[dict[str, Any], list[str]]:
    """``custom_objects`` that replace every serialized entry of ``path``'s data, and the names
    of the entries that cannot be replaced (empty: the zip loads without unpickling)."""
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data").decode())
    _check_plain(path, data)
    custom: dict[str, Any] = {}
    refused: list[str] = []
    if isinstance(data.get("policy_kwargs"), dict) and ":serialized:" not in data["policy_kwargs"]:
        try:
            custom["policy_kwargs"] = _policy_kwargs(data["policy_kwargs"])  # plain JSON
        except UnsafeModelError as err:
            raise UnsafeModelError(f"model {path}: {err}") from None
    for key, item in data.items():
        if not (isinstance(item, dict) and ":serialized:" in item):
            continue
        try:
            if key in _DROPPED:
                custom[key] = None
            elif key == "train_freq":  # off-policy training only; SB3 wants an int here
                custom[key] = 1
            elif key in _SCHEDULES:
                custom[key] = _schedule(item)
            elif key in ("observation_space", "action_space"):
                custom[key] = _space(key, item)
            elif key == "policy_class":
                custom[key] = _policy_class(cls, item)
            elif key == "policy_kwargs":
                custom[key] = _policy_kwargs(item)
            else:  # e.g. policy_kwargs: data and references to torch / SB3 classes only
                custom[key] = _class_refs(item)
        except (UnsafeModelError, KeyError, ValueError, TypeError):
            refused.append(key)
    return custom, refused


def trained_under_vecnormalize(path: Path) -> str:
    """Why ``path`` looks trained under ``VecNormalize`` ('' when it does not): SB3 keeps the
    last unnormalized observation (``_last_original_obs``) only for a normalized env, and
    ``VecNormalize.save`` files conventionally sit next to the model."""
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data").decode())
    if data.get("_last_original_obs") is not None:
        return f"{path.name} records normalized training (_last_original_obs is set)"
    siblings = sorted(
        p.name
        for p in path.parent.glob("*.pkl")
        if re.search(r"vec_?normali[sz]e", p.name, re.IGNORECASE)
    )
    if siblings:
        return f"{siblings[0]} lies next to it"
    return ""


def _check_tensors(path: Path) -> None:
    """Every ``*.pth`` of the zip loads with ``torch.load(weights_only=True)`` (whatever the
    installed SB3 does): tensors and plain containers only."""
    import torch

    with zipfile.ZipFile(path) as archive:
        for name in archive.namelist():
            if name.endswith(".pth"):
                with archive.open(name) as f:
                    try:
                        torch.load(io.BytesIO(f.read()), map_location="cpu", weights_only=True)
                    except pickle.UnpicklingError as err:
                        first = str(err).strip().splitlines()[0]
                        raise UnsafeModelError(
                            f"model {path}: {name} holds more than tensors ({first}); if you "
                            "trust the file, set `trusted = true` in its entry"
                        ) from err


def load_sb3(path: str | Path, algo: str, trusted: bool = False) -> Any:
    """Load the SB3 ``algo`` model at ``path`` on the CPU without unpickling its data.

    Raises:
        UnsafeModelError: the zip fails its manifest, or needs unpickling and is not
            ``trusted``; the message names the entries.
        ValueError: an unknown algorithm or a file that is no SB3 zip.
    """
    path = Path(path)
    cls: Any = algorithm(algo)
    check_manifest(path)
    if trusted:
        return cls.load(str(path), device="cpu")
    try:
        custom, refused = safe_custom_objects(path, cls)
        _check_tensors(path)
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path} is not a Stable-Baselines3 zip ({err})") from err
    if refused:
        raise UnsafeModelError(
            f"model {path} needs unpickling to load {sorted(refused)} — code from the file "
            "would run; if you trust the file, set `trusted = true` in its entry "
            "(make_policy('sb3', ..., trusted=True))"
        )
    return cls.load(str(path), device="cpu", custom_objects=custom)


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


def _safe_reconstruct(cls: Any, shape: Any, dtype: Any) -> np.ndarray:
    n = int(np.prod(shape)) if isinstance(shape, tuple) else -1
    if cls is not np.ndarray or not 0 <= n <= _STATS_MAX_ELEMENTS:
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
    ("numpy", "ndarray"): np.ndarray,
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
        z = (np.asarray(obs, np.float64) - self.mean) / np.sqrt(self.var + self.epsilon)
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
    except (pickle.UnpicklingError, EOFError, AttributeError, ValueError, TypeError) as err:
        raise ValueError(f"VecNormalize file {path} cannot be read ({err})") from err
    state = obj if isinstance(obj, dict) else getattr(obj, "__dict__", {})
    if not isinstance(state, dict) or state.get("norm_obs", False) is not True:
        return None
    rms = state.get("obs_rms")
    if isinstance(rms, dict):
        raise ValueError(f"VecNormalize file {path} normalizes a dict observation space")
    try:
        mean = np.asarray(getattr(rms, "mean", None), np.float64)
        var = np.asarray(getattr(rms, "var", None), np.float64)
        epsilon = float(state.get("epsilon", 1e-8))
        clip_obs = float(state.get("clip_obs", 10.0))
    except (TypeError, ValueError) as err:
        raise ValueError(f"VecNormalize file {path} holds malformed statistics ({err})") from err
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
        f"epsilon {epsilon!r} is not a small positive number" if not 0 < epsilon < 1 else "",
        f"clip_obs {clip_obs!r} is not positive and finite"
        if not 0 < clip_obs < float("inf")
        else "",
    ]
    problems = [p for p in problems if p]
    if problems:
        raise ValueError(f"VecNormalize file {path} is refused: {'; '.join(problems)}")
    return ObsNormalizer(mean=mean, var=var, epsilon=epsilon, clip_obs=clip_obs)
