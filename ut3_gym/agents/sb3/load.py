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

A ``VecNormalize`` statistics file is a pickle too: :mod:`ut3_gym.agents.sb3.stats` reads it
without calling anything it names.
"""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.files import ZIP_READ_ERRORS, json_int, sha256_file
from ut3_gym._internal.manifest import manifest_path, read_manifest, rebuild_hint
from ut3_gym._internal.paths import path_kind
from ut3_gym._internal.schema import FileManifest, SchemaError, validate
from ut3_gym.agents.sb3.members import check_members, member
from ut3_gym.agents.sb3.plain import SCHEDULES, check_algorithm, check_plain, space_shape
from ut3_gym.agents.sb3.refs import (
    MalformedModelError,
    UnsafeModelError,
    WrongAlgorithmError,
    _class_refs,
    _policy_kwargs,
)

_DROPPED = frozenset({"_last_obs", "_last_episode_starts", "_last_original_obs",
                      "ep_info_buffer", "ep_success_buffer", "rollout_buffer_class",
                      "replay_buffer_class", "action_noise", "_episode_storage"})  # fmt: skip
"""Serialized entries that only training uses: replaced by ``None`` (SB3 rebuilds defaults)."""
_KWARGS = frozenset({"rollout_buffer_kwargs", "replay_buffer_kwargs"})
"""Serialized keyword tables read as plain data and class names (:func:`_class_refs`); any
other serialized field not named here is refused."""


_NUMBER = r"[-+]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|inf|nan)"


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
    mpath = manifest_path(path)
    if not mpath.is_file():
        return
    manifest = read_manifest(path, UnsafeModelError, "rebuild it with `ut3-gym train-scheduler`")
    try:
        m = validate(FileManifest, manifest, f"manifest {mpath} of model {path}")
    except SchemaError as err:
        raise UnsafeModelError(str(err)) from None
    expected = m.sha256
    digest = sha256_file(path)
    if digest != expected:
        rebuild = rebuild_hint(m.rebuild, "ut3-gym train-scheduler")
        raise UnsafeModelError(
            f"model {path} does not match its manifest {mpath.name}: sha256 {digest[:12]}… ≠ "
            f"{str(expected)[:12]}… (corrupted or replaced); rebuild it with `{rebuild}`"
        )


_BOX_DTYPES = ("float32", "float64")
"""Observation dtypes a model's Box may declare (ut3-gym's observations are float32)."""


def _space(key: str, fields: dict[str, Any]) -> Any:
    """A Box or Discrete space from the readable fields SB3 stores next to its pickle."""
    from gymnasium import spaces

    kind = str(fields.get(":type:", ""))
    if kind.endswith("discrete.Discrete'>"):
        text = str(fields.get("n"))  # SB3 stores the readable fields as their str()
        n = int(text) if re.fullmatch(r"[1-9]\d{0,5}", text) else -1
        if not 1 <= n <= 1024:
            raise MalformedModelError(f"{key}: n = {text!r}; valid: an integer in 1 … 1024")
        if str(fields.get("start", 0)) != "0":
            raise MalformedModelError(f"{key}: start = {fields.get('start')!r}; valid: 0")
        return spaces.Discrete(n)
    if kind.endswith("box.Box'>"):
        shape = space_shape(fields.get("_shape"))
        if not shape or min(shape) < 1 or int(np.prod(shape)) > 4096:
            raise MalformedModelError(
                f"{key}: shape {str(fields.get('_shape'))[:40]}; valid: a list of sides ≥ 1 "
                "like [8], at most 4096 values"
            )
        if str(fields.get("dtype")) not in _BOX_DTYPES:
            raise MalformedModelError(f"{key}: dtype {fields.get('dtype')!r}; valid: {_BOX_DTYPES}")
        dtype = np.dtype(str(fields["dtype"]))

        def values(text: str) -> np.ndarray:
            found = re.findall(_NUMBER, str(text))
            wide = np.array([float(v) for v in found], dtype=np.float64)
            if "..." in str(text):  # numpy's summary of a large array: only the pickle has all
                raise UnsafeModelError(f"{key}: cannot read its bounds without unpickling")
            rest = re.sub(_NUMBER, "", str(text)).strip("[] \n")
            if wide.size != int(np.prod(shape)) or rest.replace("[", "").replace("]", "").strip():
                raise MalformedModelError(
                    f"{key}: bounds {str(text)[:60]!r}; valid: {int(np.prod(shape))} numbers as "
                    "numpy prints them (digits, '.', 'e', 'inf')"
                )
            with np.errstate(over="ignore"):
                arr = wide.astype(dtype)
            lost = (wide != 0) & (arr == 0)  # 1e-50 in float32: an underflow to 0
            if (np.isfinite(wide) & ~np.isfinite(arr)).any() or lost.any():
                raise MalformedModelError(
                    f"{key}: bounds {str(text)[:60]!r} overflow or underflow its dtype {dtype}; "
                    f"valid: {dtype} values or ±inf"
                )
            return arr.reshape(shape)

        low, high = values(fields["low"]), values(fields["high"])
        if np.isnan(low).any() or np.isnan(high).any() or (low > high).any():
            raise MalformedModelError(
                f"{key}: bounds low = {fields['low']!r}, high = {fields['high']!r}; valid: "
                "no NaN, low ≤ high"
            )
        return spaces.Box(low, high, dtype=dtype)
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
    owners = sorted(
        algo
        for algo, other in algorithms().items()
        if any(
            name and c.__name__ == name.group(1) and c.__module__ == module
            for c in getattr(other, "policy_aliases", {}).values()
        )
    )
    if owners:  # a safe zip of another algorithm: say so, not "needs unpickling"
        raise WrongAlgorithmError(
            f"its policy {name.group(1) if name else '?'} is a policy of {owners}, not of "
            f"{cls.__name__}: set algo to {' or '.join(repr(o) for o in owners)}"
        )
    raise UnsafeModelError(
        f"policy_class: {name.group(1) if name else 'a custom class'} from {module} is not one "
        f"of {cls.__name__}'s policies {aliases}; it is rebuilt only by unpickling"
    )


def _zip_data(path: Path) -> dict[str, Any]:
    """The zip's ``data`` JSON object."""
    with zipfile.ZipFile(path) as archive:
        try:
            data = json.loads(member(archive, "data", path).decode(), parse_int=json_int)
        except RecursionError as err:
            raise ValueError(f"{path}: its data nests too deeply to read") from err
        except ValueError as err:  # not JSON, or an integer of too many digits (json_int)
            raise ValueError(f"{path}: its data: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: its data is a {type(data).__name__}, not a JSON object")
    return data


def safe_custom_objects(path: Path, cls: type) -> tuple[dict[str, Any], list[str]]:
    """``custom_objects`` that replace every serialized entry of ``path``'s data, and the names
    of the entries that cannot be replaced (empty: the zip loads without unpickling)."""
    data = _zip_data(path)
    check_plain(path, data, cls)
    check_algorithm(path, data, cls, algorithms())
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
            elif key in SCHEDULES:  # a constant: inference calls only lr_schedule(1)
                custom[key] = _schedule(item)
            elif key in ("observation_space", "action_space"):
                custom[key] = _space(key, item)
            elif key == "policy_class":
                custom[key] = _policy_class(cls, item)
            elif key == "policy_kwargs":
                custom[key] = _policy_kwargs(item)
            elif key in _KWARGS:  # data and references to torch / SB3 classes only
                custom[key] = _class_refs(item)
            else:  # a field this module does not know: never rebuilt into an object
                refused.append(key)
        except (WrongAlgorithmError, MalformedModelError) as err:
            raise type(err)(f"model {path}: {err}") from None
        except (UnsafeModelError, KeyError, ValueError, TypeError):
            refused.append(key)
    return custom, refused


def trained_under_vecnormalize(path: Path, algo: str = "ppo") -> str:
    """Why ``path`` looks trained under ``VecNormalize`` ('' when it does not): an on-policy
    algorithm keeps the last unnormalized observation (``_last_original_obs``) only for a
    normalized env (an off-policy one, such as DQN, always keeps it), and ``VecNormalize.save``
    files conventionally sit next to the model."""
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    on_policy = not issubclass(algorithm(algo), OffPolicyAlgorithm)
    data = _zip_data(path)
    if on_policy and data.get("_last_original_obs") is not None:
        return f"{path.name} records normalized training (_last_original_obs is set)"
    siblings = sorted(
        p.name
        for p in path.parent.glob("*.pkl")
        if re.search(r"vec_?normali[sz]e", p.name, re.IGNORECASE)
    )
    if siblings:
        return f"{siblings[0]} lies next to it"
    return ""


_NOT_A_ZIP: tuple[type[BaseException], ...] = (
    *ZIP_READ_ERRORS,
    json.JSONDecodeError,
    UnicodeDecodeError,
)
"""What reading a file that is no (readable) SB3 zip raises."""


@checked
def load_sb3(path: str | Path, algo: str, trusted: bool = False) -> Any:
    """Load the SB3 ``algo`` model at ``path`` on the CPU without unpickling its data.

    Raises:
        UnsafeModelError: the zip fails its manifest, or needs unpickling and is not
            ``trusted``; the message names the entries.
        ValueError: an unknown algorithm or a file that is no SB3 zip.
    """
    path = Path(path)
    cls: Any = algorithm(algo)
    kind = path_kind(path)
    if kind != "a file":  # /dev/zero would be read until memory runs out
        raise ValueError(f"SB3 model {path} is {kind}; valid: a Stable-Baselines3 zip file")
    check_manifest(path)
    if trusted:
        return _finite(cls.load(str(path), device="cpu"), path)
    try:
        custom, refused = safe_custom_objects(path, cls)
        check_members(path)
    except _NOT_A_ZIP as err:
        raise ValueError(f"{path} is not a Stable-Baselines3 zip ({err})") from err
    except (TypeError, AttributeError, OverflowError, RecursionError, MemoryError) as err:
        raise ValueError(f"{path} is malformed ({type(err).__name__}: {err})") from err
    if refused:
        raise UnsafeModelError(
            f"model {path} needs unpickling to load {sorted(refused)} — code from the file "
            "would run; if you trust the file, set `trusted = true` in its entry "
            "(make_policy('sb3', ..., trusted=True))"
        )
    try:
        model = cls.load(str(path), device="cpu", custom_objects=custom)
    except (
        RuntimeError,
        TypeError,
        AttributeError,
        AssertionError,
        ArithmeticError,
        ValueError,
        KeyError,
        MemoryError,
    ) as err:
        # Weights that do not fit the network its data describes, a malformed field, or an
        # extractor for another observation kind: SB3's own message, on one line.
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(
            f"SB3 model {path} cannot be loaded ({type(err).__name__}: {first})"
        ) from err
    return _finite(model, path)


def _finite(model: Any, path: Path) -> Any:
    """``model``, refused when a weight of its policy is NaN or infinite (such a network
    acts on NaN logits: it would play one action everywhere and be ranked)."""
    import torch

    bad = [
        name
        for name, t in model.policy.state_dict().items()
        if t.is_floating_point() and not bool(torch.isfinite(t).all())
    ]
    if bad:
        raise MalformedModelError(
            f"model {path}: its weights {bad[:3]} hold NaN or infinite values; a trained "
            "network holds none"
        )
    return model
