"""Property-based fuzzing of every input surface (Hypothesis): env keyword arguments, reset
options and actions of the λ, streaming and MO envs; entry, task and profile files; CLI argument
lists through the CLI's validation path.

The property, everywhere: a documented error (``ValueError``, ``TypeError``, ``OSError`` or
argparse's exit 2) before any work, or a run whose every reward and observation is finite.

Budgets: :data:`FAST` examples per surface by default (CI, ≈ 60 s in all); the ``slow`` copies
run :data:`SLOW`. Inputs Hypothesis once found to break a rule stay as explicit ``@example``
cases.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import ut3_gym
from ut3_gym._internal.paths import PROFILES_DIR
from ut3_gym._internal.schema import SchemaError
from ut3_gym.cli.app import build_parser, precheck
from ut3_gym.leaderboard.entries import load_entry
from ut3_gym.model.checkpoint import CheckpointError
from ut3_gym.replay.tables import TableError
from ut3_gym.tasks import ENVS_DIR, parse_task
from ut3_gym.ttt.cost import load_profile

FAST, SLOW = 200, 2000
"""Examples per surface: the default suite, and ``-m slow``."""
DOCUMENTED = (ValueError, TypeError, OSError, TableError, CheckpointError)
"""The errors a bad input may raise (SchemaError and RecordedDataError are ValueErrors)."""
TEST_SEED = 1
"""A test stream with a shipped table: a valid env replays it in microseconds a step."""

torch.set_num_threads(1)


def _budget(n: int) -> Any:
    return settings(
        max_examples=n,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
        derandomize=True,  # the same examples on every run: a CI failure reproduces
        database=None,
    )


# -- values a user (or a typo) can pass ----------------------------------------------------------

junk = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**40), max_value=2**40),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.integers(-3, 3), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**12), 10**12),
    st.sampled_from([0, 1, -1, 1e-9, 1e308, 2.9, True, "1"]),
)


def env_kwargs() -> st.SearchStrategy[dict[str, Any]]:
    """Keyword arguments of the λ env: plausible and adversarial values for each field."""
    fields: dict[str, st.SearchStrategy[Any]] = {
        "lam": st.one_of(numbers, st.sampled_from([1e-4, 0.0, 1e-3])),
        "length": st.one_of(st.sampled_from([100, 2, 3, 10**9, 2.9, -1, 0, True]), junk),
        "threads": st.one_of(st.sampled_from([1, 2, 0, 10**6, 1.5]), junk),
        "render_ttt": st.one_of(st.booleans(), junk),
        "split": st.sampled_from(["test", "train", "val", "dev", "", "TEST"]),
        "ttt_init": st.sampled_from([None, "scratch", "warm", "hot"]),
        "objective": st.sampled_from([None, "mae", "photo", "photo+mae", "dino"]),
        "ttt_config": st.one_of(st.none(), junk),
        "render_mode": st.sampled_from([None, "rgb_array", "human", "ansi"]),
        "cost": st.sampled_from(["profile", "measured", "free"]),
        "profile": st.sampled_from([None, "reference-cpu2", "toaster"]),
        "checkpoint": st.sampled_from([None, "", "nope.pt"]),
    }
    return st.fixed_dictionaries({}, optional=fields)


CLOCK_FIELDS: dict[str, st.SearchStrategy[Any]] = {
    "share": st.one_of(numbers, st.sampled_from([0.05, 0.5, 1.0, 0.04])),
    "budget_ms": st.one_of(numbers, st.sampled_from([0.0, 25.0, 1e9, 1e10])),
    "budget_frames": st.one_of(numbers, st.sampled_from([0.0, 0.05, 1.0, 1.5])),
    "speed": st.one_of(numbers, st.sampled_from([0.01, 1.0, 4.0, 1e3])),
    "fps": st.one_of(numbers, st.sampled_from([0.1, 10.0, 1e3])),
    "length": st.one_of(st.sampled_from([100, 2, 10**9, 2.9]), junk),
    "split": st.sampled_from(["test", "train", "val", "dev"]),
}
"""Keyword arguments of the other clocks' envs (each env takes some of them)."""


def clock_kwargs(own: tuple[str, ...]) -> st.SearchStrategy[dict[str, Any]]:
    """Keyword arguments of one clock's env: its own fields, ``length`` and ``split``, and now
    and then a field it does not take (a documented ``TypeError``)."""
    fields = {k: CLOCK_FIELDS[k] for k in (*own, "length", "split")}
    foreign = st.sampled_from(sorted(set(CLOCK_FIELDS) - set(fields)))
    return st.tuples(
        st.fixed_dictionaries({}, optional=fields),
        st.one_of(st.none(), st.tuples(foreign, numbers)),
    ).map(lambda t: {**t[0], **(dict([t[1]]) if t[1] else {})})


def _finite_episode(env: gym.Env, actions: list[Any], seed: int = TEST_SEED) -> None:
    """Reset on the shipped test stream ``seed`` and step ``actions``; every observation and
    reward must be finite (a bad action is a documented error)."""
    obs, _ = env.reset(options={"stream_seed": seed})
    assert np.isfinite(obs).all()
    for a in actions:
        try:
            obs, reward, terminated, truncated, _ = env.step(a)
        except DOCUMENTED:
            continue
        assert np.isfinite(obs).all() and np.isfinite(np.asarray(reward, np.float64)).all()
        if terminated or truncated:
            break


actions = st.lists(
    st.one_of(st.integers(-2, 9), st.sampled_from([np.int64(3), 2.0, "1", None, True])),
    min_size=1,
    max_size=12,
)


def _env_property(
    env_id: str, seed: int = TEST_SEED
) -> Callable[[dict[str, Any], list[Any]], None]:
    def check(kwargs: dict[str, Any], acts: list[Any]) -> None:
        # Live network work is not what this fuzzes: the table backend, or a documented error.
        kwargs = {"split": "test", **kwargs, "backend": "table"}
        try:
            env = gym.make(env_id, **kwargs)
        except DOCUMENTED:
            return
        except gym.error.Error:  # Gymnasium's own refusal of a render mode: documented there
            return
        try:
            _finite_episode(env, acts, seed)
        except DOCUMENTED:
            return  # e.g. no table for that length or split: a TableError naming the command

    return check


ENV_IDS = ("UT3Stream-Night-v0", "UT3StreamRT-Foggy-v0", "UT3StreamMO-Rainy-v0")


@pytest.mark.parametrize("env_id", ENV_IDS)
@_budget(FAST // 2)
@given(kwargs=env_kwargs(), acts=actions)
@example(kwargs={"lam": 1e308}, acts=[5])  # reward −inf before the schema's bound
@example(kwargs={"render_ttt": "no"}, acts=[0])
@example(kwargs={"ttt_config": {"lr": 1.0}}, acts=[0])
@example(kwargs={"length": 10**9}, acts=[0])
def test_env_kwargs_and_actions(env_id: str, kwargs: dict[str, Any], acts: list[Any]) -> None:
    _env_property(env_id)(kwargs, acts)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENV_IDS)
@_budget(SLOW // 2)
@given(kwargs=env_kwargs(), acts=actions)
def test_env_kwargs_and_actions_slow(env_id: str, kwargs: dict[str, Any], acts: list[Any]) -> None:
    _env_property(env_id)(kwargs, acts)


CLOCK_IDS: dict[str, tuple[tuple[str, ...], int]] = {
    "UT3StreamAsync-Night-v0": (("share", "fps", "speed"), TEST_SEED),
    "UT3StreamMiss-Foggy-v0": (("speed", "fps"), TEST_SEED),
    "UT3StreamBudget-Rainy-v0": (("budget_ms", "budget_frames"), TEST_SEED),
    "UT3StreamBudgetLow-Glare-v0": (("budget_ms", "budget_frames"), 2),  # held out
}
"""Each clock's env, the keywords of its own, and a test stream with a shipped table."""


def _clock_property(env_id: str, data: st.DataObject, acts: list[Any]) -> None:
    own, seed = CLOCK_IDS[env_id]
    _env_property(env_id, seed)(data.draw(clock_kwargs(own)), acts)


@pytest.mark.parametrize("env_id", CLOCK_IDS)
@_budget(FAST // 4)
@given(data=st.data(), acts=actions)
def test_clock_kwargs_and_actions(env_id: str, data: st.DataObject, acts: list[Any]) -> None:
    _clock_property(env_id, data, acts)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", CLOCK_IDS)
@_budget(SLOW // 4)
@given(data=st.data(), acts=actions)
def test_clock_kwargs_and_actions_slow(env_id: str, data: st.DataObject, acts: list[Any]) -> None:
    _clock_property(env_id, data, acts)


# A valid seed other than the tabulated one would render a stream (≈ 0.1 s a frame) before the
# table backend refuses it: seeds are the tabulated one or out of range.
seed_junk = junk.filter(lambda v: not (type(v) is int and 0 <= v < 2**31 and v != TEST_SEED))
reset_options = st.one_of(
    seed_junk,
    st.dictionaries(
        st.sampled_from(["stream_seed", "seed", "", "Stream_seed"]),
        st.one_of(seed_junk, st.sampled_from([TEST_SEED, np.int64(TEST_SEED), 2**31, -1])),
        max_size=2,
    ),
)


_RESET_ENV: list[gym.Env] = []


def _reset_property(options: Any) -> None:
    if not _RESET_ENV:  # one env for every example: reset is what is fuzzed
        env = gym.make("UT3Stream-Night-v0", split="test", backend="table")
        # Without a stream_seed the env draws from its split: one tabulated seed keeps every
        # draw a replay (another test seed would be rendered first, seconds each).
        env.unwrapped.seeds = (TEST_SEED,)
        _RESET_ENV.append(env)
    env = _RESET_ENV[0]
    try:
        obs, _ = env.reset(options=options)
    except DOCUMENTED:
        return
    assert np.isfinite(obs).all()


@_budget(FAST)
@given(options=reset_options)
@example(options={"stream_seed": True})
@example(options={"stream_seed": 2**40})
def test_reset_options(options: Any) -> None:
    _reset_property(options)


@pytest.mark.slow
@_budget(SLOW)
@given(options=reset_options)
def test_reset_options_slow(options: Any) -> None:
    _reset_property(options)


# -- files ---------------------------------------------------------------------------------------


def _toml_value(v: Any) -> str:
    """A TOML literal of a generated value (strings, numbers, booleans, arrays, inline tables)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v if x is not None) + "]"
    if isinstance(v, dict):
        items = (f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items() if x is not None)
        return "{ " + ", ".join(items) + " }"
    return '""'


def _toml(d: dict[str, Any]) -> str:
    return "".join(f"{json.dumps(k)} = {_toml_value(v)}\n" for k, v in d.items() if v is not None)


toml_junk = st.one_of(
    st.booleans(),
    st.integers(-(2**40), 2**40),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6),
    st.lists(st.one_of(st.integers(-2, 5), st.text(max_size=2)), max_size=3),
)
entries = st.fixed_dictionaries(
    {
        "name": st.one_of(st.sampled_from(["mine", "a b", "../x", ""]), st.text(max_size=6)),
        "policy": st.sampled_from(["never", "uniform", "random", "quantile", "sb3", "x:Y", "nope"]),
    },
    optional={
        "params": st.one_of(
            toml_junk,
            st.lists(
                st.dictionaries(
                    st.sampled_from(["k", "n", "p", "q", "init", "path", "trusted", "zz"]),
                    st.one_of(toml_junk, st.sampled_from([16, 5, 0.5, "warm", "false"])),
                    max_size=3,
                ),
                max_size=3,
            ),
        ),
        "seeds": st.one_of(toml_junk, st.lists(st.integers(-5, 2**33), max_size=3)),
        "bound": toml_junk,
        "trusted": toml_junk,
        "headline": toml_junk,
        "protocols": st.one_of(toml_junk, st.lists(st.sampled_from(["lambda", "streaming", "x"]))),
    },
)


def _entry_property(d: dict[str, Any], folder: Path) -> None:
    path = folder / "entry.toml"
    path.write_text(_toml(d))
    try:
        entry = load_entry(path)
    except DOCUMENTED:
        return
    assert entry.seeds and all(isinstance(s, int) and s >= 0 for s in entry.seeds)
    assert all(isinstance(s, dict) for s in entry.settings)
    assert isinstance(entry.bound, bool)


@_budget(FAST)
@given(d=entries)
@example(d={"name": "x", "policy": "never", "seeds": []})
@example(d={"name": "x", "policy": "never", "bound": "false"})
@example(d={"name": "x", "policy": "sb3", "trusted": "false"})
def test_entry_files(d: dict[str, Any], tmp_path: Path) -> None:
    _entry_property(d, tmp_path)


@pytest.mark.slow
@_budget(SLOW)
@given(d=entries)
def test_entry_files_slow(d: dict[str, Any], tmp_path: Path) -> None:
    _entry_property(d, tmp_path)


CLEAR = (ENVS_DIR / "clear.toml").read_text()
task_lines = st.fixed_dictionaries(
    {},
    optional={
        "length": toml_junk,
        "height": toml_junk,
        "width": toml_junk,
        "shift": st.one_of(st.sampled_from(["none", "fog", "night", "lava"]), st.text(max_size=4)),
        "mixed_kinds": toml_junk,
    },
)
seed_values = st.one_of(
    toml_junk,
    st.sampled_from(['"0:30000000"', '"5:1"', '"a:b"', "[1, 2]", '"100:1100"']),
)


def _task_property(top: dict[str, Any], train: Any, folder: Path) -> None:
    # The shipped Clear file with its top-level fields and train seeds replaced.
    body = CLEAR.replace(
        'train = "100:1100"', f"train = {train if isinstance(train, str) else _toml_value(train)}"
    )
    lines = [ln for ln in body.splitlines() if ln.split("=")[0].strip() not in top]
    text = _toml(top) + "\n".join(lines) + "\n"
    path = folder / "t.toml"
    path.write_text(text)
    try:
        spec = parse_task(path)
    except DOCUMENTED:
        return
    assert 2 <= spec.length <= 10_000 and 16 <= spec.height <= 1024 and 16 <= spec.width <= 1024
    assert len(spec.seeds.train) <= 100_000


@_budget(FAST)
@given(top=task_lines, train=seed_values)
@example(top={}, train='"0:30000000"')
@example(top={"length": 2.9}, train='"100:1100"')
def test_task_files(top: dict[str, Any], train: Any, tmp_path: Path) -> None:
    _task_property(top, train, tmp_path)


@pytest.mark.slow
@_budget(SLOW)
@given(top=task_lines, train=seed_values)
def test_task_files_slow(top: dict[str, Any], train: Any, tmp_path: Path) -> None:
    _task_property(top, train, tmp_path)


SHIPPED_PROFILE = json.loads((PROFILES_DIR / "reference-cpu2.json").read_text())
json_junk = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**40), 2**40),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=4),
    st.lists(st.integers(-1, 300), max_size=3),
    st.dictionaries(st.sampled_from(["mae", "photo", "photo+mae", "x"]), numbers, max_size=3),
)
profile_changes = st.dictionaries(
    st.sampled_from(["ms_inference", "ms_step", "threads", "resolution", "name", "device", "zz"]),
    json_junk,
    max_size=3,
)


def _profile_property(change: dict[str, Any], folder: Path) -> None:
    path = folder / "p.json"
    path.write_text(json.dumps({**SHIPPED_PROFILE, **change}))
    try:
        p = load_profile(str(path))
    except DOCUMENTED:
        return
    assert math.isfinite(p.ms_inference) and p.ms_inference > 0
    assert all(math.isfinite(v) and v > 0 for v in p.ms_step.values())


@_budget(FAST)
@given(change=profile_changes)
@example(change={"ms_inference": True})
@example(change={"resolution": [64.0, 224]})
def test_profile_files(change: dict[str, Any], tmp_path: Path) -> None:
    _profile_property(change, tmp_path)


@pytest.mark.slow
@_budget(SLOW)
@given(change=profile_changes)
def test_profile_files_slow(change: dict[str, Any], tmp_path: Path) -> None:
    _profile_property(change, tmp_path)


# -- the command line ----------------------------------------------------------------------------

COMMANDS = ["render", "tabulate", "leaderboard", "ttt-curve", "train-scheduler", "calibrate"]
FLAGS = {
    "render": ["--length", "--seed", "--frames", "--task", "--out"],
    "tabulate": ["--task", "--seeds", "--length", "--workers", "--threads", "--split", "--out"],
    "leaderboard": ["--tasks", "--speeds", "--workers", "--fresh", "--draw", "--out"],
    "ttt-curve": ["--ks", "--lr", "--bn-momentum", "--every", "--seeds", "--out"],
    "train-scheduler": ["--timesteps", "--seed", "--set", "--protocol", "--out"],
    "calibrate": ["--name", "--threads", "--out"],
}
arg_values = st.one_of(
    st.sampled_from(
        ["1", "0", "-1", "1e-9", "nan", "inf", "1,2", "1,,2", "", "Night", "Nigth", "none",
         "n_envs=0", "gamma=nan", "timesteps=-5", "n_epochs=2", "/proc/nope", "/dev/full",
         "99999999999", "1000000000", "train", "x=1"]
    ),
    st.text(alphabet="0123456789,.-e", max_size=6),
)  # fmt: skip


@st.composite
def argv(draw: Any) -> list[str]:
    cmd = draw(st.sampled_from(COMMANDS))
    out = [cmd]
    for flag in draw(st.lists(st.sampled_from(FLAGS[cmd]), max_size=4)):
        out += [flag, draw(arg_values)]
    return out


def _cli_property(args_list: list[str], folder: Path) -> None:
    # Outputs land in a scratch folder (what the fuzz writes must not litter the tree).
    args_list = [
        str(folder / a.lstrip("/")) if prev == "--out" and a else a
        for prev, a in zip(["", *args_list[:-1]], args_list, strict=True)
    ]
    try:
        args = build_parser().parse_args(args_list)
    except SystemExit as exc:
        assert exc.code == 2  # argparse's documented refusal, one usage line
        return
    try:
        precheck(args)
    except DOCUMENTED:
        return


@_budget(FAST)
@given(args=argv())
@example(args=["leaderboard", "--speeds", "1e-9"])
@example(args=["train-scheduler", "--set", "n_envs=0"])
@example(args=["calibrate", "--name", "/proc/nope"])
def test_cli_validation_path(args: list[str], tmp_path: Path, capsys: Any) -> None:
    _cli_property(args, tmp_path)


@pytest.mark.slow
@_budget(SLOW)
@given(args=argv())
def test_cli_validation_path_slow(args: list[str], tmp_path: Path, capsys: Any) -> None:
    _cli_property(args, tmp_path)


def test_the_documented_errors_cover_the_schema_layer() -> None:
    assert issubclass(SchemaError, ValueError) and ut3_gym.__version__
