"""SB3 models load without running code from the file; any algorithm by name; VecNormalize
statistics are applied or the model is refused; ``rollout`` plays SB3's ``predict``."""

from __future__ import annotations

import base64
import json
import pickle
import shutil
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

import ut3_gym
from ut3_gym.agents.registry import make_policy
from ut3_gym.agents.sb3.load import UnsafeModelError, algorithms, load_sb3
from ut3_gym.envs.common import OBS_NAMES
from ut3_gym.envs.lam import UT3StreamEnv
from ut3_gym.leaderboard import load_entries
from ut3_gym.tasks import POLICIES_DIR


class FakeEnv(gym.Env):
    """The spaces of a UT3 env, no network (models are built and saved in milliseconds)."""

    def __init__(self, continuous: bool = False) -> None:
        env = UT3StreamEnv(task="Night", backend="live")
        self.observation_space = env.observation_space
        self.action_space = (
            spaces.Box(-1.0, 1.0, (1,), np.float32) if continuous else env.action_space
        )

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        return self.observation_space.sample(), 0.0, False, False, {}


def _save(algo: str, path: Path, continuous: bool = False) -> Path:
    cls = algorithms()[algo]
    kwargs: dict[str, Any] = {"n_steps": 8} if algo in ("ppo", "a2c") else {}
    if algo == "ppo":
        kwargs["batch_size"] = 8
    if algo in ("sac", "td3", "ddpg", "dqn"):
        kwargs["buffer_size"] = 100
    cls("MlpPolicy", FakeEnv(continuous), seed=0, device="cpu", **kwargs).save(str(path))
    return path


class _Exec:
    """Unpickling this runs ``code``: what a crafted model file would do."""

    def __init__(self, code: str) -> None:
        self.code = code

    def __reduce__(self) -> tuple:
        return (exec, (self.code,))


def _craft(src: Path, dst: Path, key: str, marker: Path) -> Path:
    """``src`` with data[key] replaced by a serialized entry that creates ``marker``."""
    payload = base64.b64encode(pickle.dumps(_Exec(f"open({str(marker)!r}, 'w').close()")))
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            blob = zin.read(name)
            if name == "data":
                data = json.loads(blob)
                data[key] = {
                    ":type:": "<class 'builtins.object'>",
                    ":serialized:": payload.decode(),
                }
                blob = json.dumps(data).encode()
            zout.writestr(name, blob)
    return dst


@pytest.fixture(scope="module")
def ppo_zip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _save("ppo", tmp_path_factory.mktemp("ppo") / "model.zip")


@pytest.mark.parametrize("key", ["evil", "policy_kwargs"])
def test_crafted_zip_is_refused_and_runs_nothing(ppo_zip: Path, tmp_path: Path, key: str) -> None:
    marker = tmp_path / "pwned"
    bad = _craft(ppo_zip, tmp_path / "bad.zip", key, marker)
    with pytest.raises(UnsafeModelError, match=rf"unpickling.*{key}.*trusted = true"):
        make_policy("sb3", path=str(bad))
    assert not marker.exists()
    (tmp_path / "entry.toml").write_text(
        'name = "bad"\npolicy = "sb3"\nparams = [{ path = "bad.zip" }]\n'
    )
    with pytest.raises(UnsafeModelError):
        load_entries(tmp_path)
    assert not marker.exists()


def test_trusted_entry_unpickles(ppo_zip: Path, tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    _craft(ppo_zip, tmp_path / "m.zip", "evil", marker)
    (tmp_path / "entry.toml").write_text(
        'name = "m"\npolicy = "sb3"\ntrusted = true\nparams = [{ path = "m.zip" }]\n'
    )
    (entry,) = load_entries(tmp_path)
    assert entry.settings[0]["trusted"] is True and marker.exists()


def test_payload_in_a_replaced_entry_never_runs(ppo_zip: Path, tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    bad = _craft(ppo_zip, tmp_path / "bad.zip", "lr_schedule", marker)
    make_policy("sb3", path=str(bad))
    assert not marker.exists()


def test_no_entry_is_unpickled(monkeypatch: pytest.MonkeyPatch, ppo_zip: Path) -> None:
    import stable_baselines3.common.save_util as save_util

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("cloudpickle.loads was called")

    monkeypatch.setattr(save_util.cloudpickle, "loads", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    for path in (ppo_zip, POLICIES_DIR / "sb3_ppo.zip"):
        policy = make_policy("sb3", path=str(path))
        assert policy._model.action_space == spaces.Discrete(7)


def test_shipped_zip_matches_its_manifest(tmp_path: Path) -> None:
    from ut3_gym._internal.files import sha256_file

    src = POLICIES_DIR / "sb3_ppo.zip"
    manifest = json.loads(src.with_suffix(".json").read_text())
    assert sha256_file(src) == manifest["sha256"]
    safe = load_sb3(src, "ppo").policy.state_dict()
    trusted = load_sb3(src, "ppo", trusted=True).policy.state_dict()
    assert all(torch.equal(safe[k], trusted[k]) for k in trusted)
    copy = tmp_path / "sb3_ppo.zip"
    shutil.copy(src, copy)
    shutil.copy(src.with_suffix(".json"), copy.with_suffix(".json"))
    with open(copy, "r+b") as f:
        f.seek(-10, 2)
        f.write(b"\0" * 10)
    with pytest.raises(UnsafeModelError, match=r"sb3_ppo\.zip.*sha256.*train-scheduler"):
        make_policy("sb3", path=str(copy))


@pytest.mark.parametrize("algo", ["a2c", "dqn", "ppo"])
def test_any_discrete_algorithm_by_name(tmp_path: Path, algo: str) -> None:
    path = _save(algo, tmp_path / f"{algo}.zip")
    policy = make_policy("sb3", path=str(path), algo=algo.upper())
    env = gym.make("UT3Stream-Clear-v0", length=3, backend="live")
    policy.reset(env, 0)
    obs = np.zeros(8, np.float32)
    obs[7] = 1.0  # adapted: SB3's own deterministic action
    assert policy.act(obs, {}) == int(policy._model.predict(obs, deterministic=True)[0])


def test_bad_algorithms_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"unknown SB3 algorithm 'nope'; valid: .*'a2c'"):
        make_policy("sb3", path="sb3_ppo.zip", algo="nope")
    sac = _save("sac", tmp_path / "sac.zip", continuous=True)
    with pytest.raises(ValueError, match="Discrete"):
        make_policy("sb3", path=str(sac), algo="sac")


def test_rollout_plays_an_sb3_model(ppo_zip: Path) -> None:
    model = algorithms()["ppo"].load(str(ppo_zip), device="cpu")
    env = gym.make("UT3Stream-Clear-v0", length=3, backend="live")
    trace = ut3_gym.rollout(env, model, stream_seed=0)
    obs = trace[list(OBS_NAMES)].to_numpy(np.float32)
    expected = [int(model.predict(o, deterministic=True)[0]) for o in obs]
    assert list(trace["action"]) == expected
    with pytest.raises(TypeError, match=r"with act\(\)\) \| Predictor .*predict\(\)"):
        ut3_gym.rollout(env, object(), stream_seed=0)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def normalized(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Any]:
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    d = tmp_path_factory.mktemp("vecnorm")
    venv = VecNormalize(DummyVecEnv([FakeEnv]))
    model = algorithms()["ppo"]("MlpPolicy", venv, n_steps=16, batch_size=16, seed=0, device="cpu")
    model.learn(16)
    (d / "model").mkdir()
    model.save(str(d / "model" / "m.zip"))
    venv.save(str(d / "stats.pkl"))
    return d / "model" / "m.zip", d / "stats.pkl", venv


def test_vecnormalize_model_without_statistics_is_refused(normalized: tuple) -> None:
    path, _, _ = normalized
    with pytest.raises(ValueError, match=r"VecNormalize.*vecnormalize=PATH"):
        make_policy("sb3", path=str(path))


def test_vecnormalize_statistics_are_applied(normalized: tuple, tmp_path: Path) -> None:
    path, stats, venv = normalized
    policy = make_policy("sb3", path=str(path), vecnormalize=str(stats))
    policy.reset(gym.make("UT3Stream-Clear-v0", length=3, backend="live"), 0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs = rng.normal(size=8).astype(np.float32)
        obs[7] = 1.0
        x = venv.normalize_obs(obs[None])[0]
        assert policy.act(obs, {}) == int(policy._model.predict(x, deterministic=True)[0])
    # In an entry, vecnormalize is a file next to it, like path.
    shutil.copy(path, tmp_path / "m.zip")
    shutil.copy(stats, tmp_path / "stats.pkl")
    (tmp_path / "e.toml").write_text(
        'name = "n"\npolicy = "sb3"\nparams = [{ path = "m.zip", vecnormalize = "stats.pkl" }]\n'
    )
    (entry,) = load_entries(tmp_path)
    assert entry.settings[0]["vecnormalize"] == str((tmp_path / "stats.pkl").resolve())


def test_sibling_statistics_mark_a_normalized_model(ppo_zip: Path, tmp_path: Path) -> None:
    shutil.copy(ppo_zip, tmp_path / "m.zip")
    (tmp_path / "vecnormalize.pkl").write_bytes(b"")
    with pytest.raises(ValueError, match=r"vecnormalize\.pkl lies next to it"):
        make_policy("sb3", path=str(tmp_path / "m.zip"))


def test_crafted_statistics_file_runs_nothing(normalized: tuple, tmp_path: Path) -> None:
    path, _, _ = normalized
    marker = tmp_path / "pwned"
    bad = tmp_path / "stats.pkl"
    bad.write_bytes(pickle.dumps(_Exec(f"open({str(marker)!r}, 'w').close()")))
    with pytest.raises(UnsafeModelError, match=r"builtins\.exec"):
        make_policy("sb3", path=str(path), vecnormalize=str(bad))
    assert not marker.exists()


def _global_ref(module: str, name: str) -> dict[str, str]:
    """A serialized entry whose pickle references ``module``.``name`` (protocol 4)."""
    blob = b"\x80\x04"
    for part in (module, name):
        blob += b"\x8c" + bytes([len(part)]) + part.encode()
    blob += b"\x93."  # STACK_GLOBAL, STOP
    return {":serialized:": base64.b64encode(blob).decode()}


@pytest.mark.parametrize(
    ("module", "name"),
    [
        ("stable_baselines3.common.torch_layers", "th.multiprocessing.Process"),
        ("torch.nn.modules.module", "Module.register_forward_hook"),
        ("torch.nn.modules.activation", "warnings"),
        ("os", "system"),
        ("stable_baselines3.common.torch_layers", "FlattenExtractor"),
    ],
)
def test_class_references_are_allow_listed(module: str, name: str) -> None:
    from ut3_gym.agents.sb3.refs import _class_refs

    entry = _global_ref(module, name)
    if name == "FlattenExtractor":
        from stable_baselines3.common.torch_layers import FlattenExtractor

        assert _class_refs(entry) is FlattenExtractor
    else:
        with pytest.raises(UnsafeModelError, match="references"):
            _class_refs(entry)


def _blob(raw: bytes) -> dict[str, str]:
    return {":serialized:": base64.b64encode(raw).decode()}


def test_a_class_the_file_names_is_never_called(monkeypatch: pytest.MonkeyPatch) -> None:
    """Reliability row 9: a pickle that *calls* an allowed class (``Linear(2, 2)`` here; a
    crafted file asks for ``Linear(100000, 100000)``, 40 GB) is refused before any call."""
    from ut3_gym.agents.sb3.refs import _class_refs

    calls: list[tuple] = []
    monkeypatch.setattr(torch.nn.Linear, "__init__", lambda self, *a, **k: calls.append(a))
    reduce_linear = b"ctorch.nn.modules.linear\nLinear\n(I2\nI2\ntR."  # Linear(2, 2)
    with pytest.raises(UnsafeModelError, match="calls a class"):
        _class_refs(_blob(reduce_linear))
    assert calls == []


@pytest.mark.parametrize(
    "kwargs, ok",
    [
        ({"net_arch": [64, 64], "activation_fn": torch.nn.Tanh}, True),
        ({"net_arch": {"pi": [32], "vf": [32]}, "ortho_init": False}, True),
        ({"net_arch": [100000]}, False),  # a 10¹⁰-weight layer
        ({"net_arch": [64] * 50}, False),
        ({"net_arch": [64.5]}, False),
        ({"ortho_init": "false"}, False),
        ({"features_extractor_kwargs": {"features_dim": 10**9}}, False),
        ({"unknown_knob": 1}, False),
    ],
)
def test_policy_kwargs_are_schema_checked(ppo_zip: Path, kwargs: dict, ok: bool) -> None:
    from ut3_gym.agents.sb3.refs import _policy_kwargs

    item = _blob(pickle.dumps(kwargs, protocol=4))
    if ok:
        assert _policy_kwargs(item) == kwargs
    else:
        with pytest.raises(UnsafeModelError, match="policy_kwargs"):
            _policy_kwargs(item)


class _CallsWithArguments:
    """Pickles as a call of an allowed class with arguments: a 10**9-long RunningMeanStd."""

    def __reduce__(self) -> tuple:
        from stable_baselines3.common.running_mean_std import RunningMeanStd

        return (RunningMeanStd, (1e-4, (10**9,)))


class _HugeArray:
    """Pickles as numpy's array builder asked for 10**10 elements."""

    def __reduce__(self) -> tuple:
        from numpy._core.multiarray import _reconstruct

        return (_reconstruct, (np.ndarray, (10**10,), b"b"))


@pytest.mark.parametrize("payload", [_CallsWithArguments(), _HugeArray()])
def test_statistics_file_calls_no_allowed_class(
    payload: object, normalized: tuple, tmp_path: Path
) -> None:
    path, _, _ = normalized
    bad = tmp_path / "stats.pkl"
    bad.write_bytes(pickle.dumps({"norm_obs": True, "obs_rms": payload}))
    with pytest.raises(UnsafeModelError, match=r"with arguments|builds an array"):
        make_policy("sb3", path=str(path), vecnormalize=str(bad))


@pytest.mark.parametrize(
    ("mean", "var", "needle"),
    [
        (np.zeros(5), np.ones(5), r"shape \(5,\), the model's observations \(8,\)"),
        (np.zeros(8), np.full(8, np.nan), "not finite"),
        (np.zeros(8), -np.ones(8), "negative"),
    ],
)
def test_statistics_must_fit_the_model(
    mean: np.ndarray, var: np.ndarray, needle: str, normalized: tuple, tmp_path: Path
) -> None:
    path, _, venv = normalized
    venv.obs_rms.mean, venv.obs_rms.var = mean, var
    try:
        venv.save(str(tmp_path / "stats.pkl"))
    finally:
        venv.obs_rms.mean, venv.obs_rms.var = np.zeros(8), np.ones(8)
    with pytest.raises(ValueError, match=needle):
        make_policy("sb3", path=str(path), vecnormalize=str(tmp_path / "stats.pkl"))


def test_oversized_statistics_file_is_refused_unread(normalized: tuple, tmp_path: Path) -> None:
    path, _, _ = normalized
    big = tmp_path / "stats.pkl"
    with big.open("wb") as f:
        f.truncate(2 << 20)
    with pytest.raises(ValueError, match=r"statistics files are ≤ 1048576 bytes"):
        make_policy("sb3", path=str(path), vecnormalize=str(big))


def test_statistics_calls_and_expansions_are_bounded(normalized: tuple, tmp_path: Path) -> None:
    """The third probe: ``ndarray((10**9,))`` called through the allowed name (7.45 GiB), and a
    few-kB list of shared references that expands to 60⁵ values when converted."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    from ut3_gym.agents.sb3.stats import load_vecnormalize

    call = (
        b"\x80\x04\x8c\x05numpy\x94\x8c\x07ndarray\x94\x93\x94J\x00\xca\x9a;\x85\x94\x85\x94R\x94."
    )
    (tmp_path / "a.pkl").write_bytes(call)
    with pytest.raises(UnsafeModelError, match=r"calls numpy\.ndarray"):
        load_vecnormalize(tmp_path / "a.pkl")
    nested: list = [0.0]
    for _ in range(5):
        nested = [nested] * 60
    rms = RunningMeanStd(shape=(8,))
    rms.mean = nested  # type: ignore[assignment]
    (tmp_path / "b.pkl").write_bytes(pickle.dumps({"norm_obs": True, "obs_rms": rms}))
    with pytest.raises(ValueError, match="not arrays"):
        load_vecnormalize(tmp_path / "b.pkl")
    (tmp_path / "c.pkl").write_bytes(pickle.dumps([1, 2, 3]))
    with pytest.raises(ValueError, match="no VecNormalize state"):
        load_vecnormalize(tmp_path / "c.pkl")


def test_zip_fields_are_bounded_in_total(ppo_zip: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Shared references in ``policy_kwargs`` (≈ 4·10⁹ leaves), a ``U300000000`` dtype, a 1.5 GB
    ``.pth`` member and a 153 GiB rollout buffer all passed per-item bounds."""
    from ut3_gym.agents.sb3 import load, members
    from ut3_gym.agents.sb3.plain import check_plain
    from ut3_gym.agents.sb3.refs import _class_refs

    layers: list = [64]
    for _ in range(6):
        layers = [layers] * 40
    with pytest.raises(UnsafeModelError, match="more than 10000 values"):
        _class_refs(_blob(pickle.dumps({"net_arch": layers})))
    box = {":type:": "<class 'gymnasium.spaces.box.Box'>", "_shape": "(8,)", "dtype": "U300000000"}
    with pytest.raises(UnsafeModelError, match="dtype 'U300000000'"):
        load._space("observation_space", {**box, "low": "0", "high": "1"})
    with pytest.raises(UnsafeModelError, match="values in all"):
        check_plain(
            ppo_zip,
            {"n_steps": 10**6, "n_envs": 10, "observation_space": {"_shape": "(4096,)"}},
            load.algorithm("ppo"),
        )
    monkeypatch.setitem(members.MEMBER_MAX_BYTES, ".pth", 10)
    with pytest.raises(UnsafeModelError, match=r"\.pth declares \d+ bytes; at most 10"):
        load_sb3(ppo_zip, "ppo")
