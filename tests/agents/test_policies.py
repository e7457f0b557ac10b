"""Policies: construction, parameter validation, behaviour on a live env; entries load."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import ut3_gym
from ut3_gym.agents.registry import POLICIES, make_policy
from ut3_gym.leaderboard import load_entries, stratified_bootstrap_ci


@pytest.fixture(scope="module")
def env():
    return gym.make("UT3Stream-Night-v0", length=12, backend="live")


def _actions(env, policy, stream: int = 1) -> list[int]:
    return list(ut3_gym.rollout(env, policy, stream)["action"])


def test_never_always_shallow(env) -> None:
    assert set(_actions(env, make_policy("never"))) == {0}
    assert set(_actions(env, make_policy("always", k=4))) == {3}
    assert set(_actions(env, make_policy("shallow"))) == {1}


def test_uniform_keyframes_every_n(env) -> None:
    acts = _actions(env, make_policy("uniform", n=5, k=2))
    assert [t for t, a in enumerate(acts) if a] == [0, 5, 10] and set(acts) == {0, 2}
    with pytest.raises(ValueError, match="ttt_init"):
        _actions(env, make_policy("uniform", n=5, k=2, init="warm"))


def test_random_is_seeded_and_respects_p(env) -> None:
    a = _actions(env, make_policy("random", p=0.5, k=1))
    b = _actions(env, make_policy("random", p=0.5, k=1))
    assert a == b and 0 < sum(a) < len(a)
    assert set(_actions(env, make_policy("random", p=0.0, k=1))) == {0}


def test_quantile_rule_thresholds_the_entropy(env) -> None:
    trace = ut3_gym.rollout(env, make_policy("quantile", q=0.9, k=1), 1)
    cal = env.unwrapped.source.calibration
    tau_z = (cal.tau(0.9) - cal.mean[0]) / cal.scale[0]
    np.testing.assert_array_equal(trace["action"] > 0, trace["entropy_mean_z"] > tau_z)
    assert set(_actions(env, make_policy("quantile", q=1.0, k=1))) <= {0, 1}


def test_quantile_revert_resets_an_adaptation_that_raised_the_entropy(env) -> None:
    q = 0.5
    tr = ut3_gym.rollout(env, make_policy("quantile", q=q, k=1, revert_above=0.0), 1)
    reset = int(env.action_space.n) - 1
    z, act = tr["entropy_mean_z"].to_numpy(), tr["action"].to_numpy()
    cal = env.unwrapped.source.calibration
    tau_z = (cal.tau(q) - cal.mean[0]) / cal.scale[0]
    for t in range(1, len(tr)):
        after_keyframe = act[t - 1] == 1 and tr["adapted"].iloc[t] > 0.5
        rose = after_keyframe and z[t] - z[t - 1] > 0.0
        expected = reset if rose else (1 if z[t] > tau_z else 0)
        assert act[t] == expected, (t, act[t], expected)
    # A threshold no rise passes is the plain rule; one every rise passes reverts every keyframe.
    plain = _actions(env, make_policy("quantile", q=q, k=1))
    assert _actions(env, make_policy("quantile", q=q, k=1, revert_above=1e6)) == plain
    always = _actions(env, make_policy("quantile", q=0.0, k=1, revert_above=-1e6))
    assert always[:4] == [1, reset, 1, reset]


def _obs(z: float, since: int, adapted: bool) -> np.ndarray:
    from ut3_gym.envs.common import OBS_NAMES, SINCE_CAP

    o = np.zeros(len(OBS_NAMES), np.float32)
    o[OBS_NAMES.index("entropy_mean_z")] = z
    o[OBS_NAMES.index("frames_since_keyframe")] = min(since, SINCE_CAP) / SINCE_CAP
    o[OBS_NAMES.index("adapted")] = float(adapted)
    return o


def test_quantile_rule_on_crafted_observations(env) -> None:
    p = make_policy("quantile", q=0.9, k=4, reset_below=-3.0, revert_above=0.0, refresh=3)
    p.reset(env, 0)
    hi, lo = p._tau_z + 1.0, p._tau_z - 1.0
    ttt, reset = 3, int(env.action_space.n) - 1
    assert p.act(_obs(lo, 100, False), {}) == 0  # below τ under the source: skip
    assert p.act(_obs(hi, 100, False), {}) == ttt  # above τ: keyframe
    assert p.act(_obs(hi + 0.5, 0, True), {}) == reset  # adaptation raised the entropy: revert
    assert p.act(_obs(hi, 100, False), {}) == ttt
    assert p.act(_obs(hi - 0.5, 0, True), {}) == ttt  # lowered it, still above τ: keyframe
    assert p.act(_obs(lo, 0, True), {}) == 0  # held
    assert p.act(_obs(lo, 2, True), {}) == 0
    assert p.act(_obs(lo, 3, True), {}) == ttt  # refresh: 3 frames after the keyframe
    assert p.act(_obs(lo, 0, True), {}) == 0  # a refresh is not judged by revert_above
    assert p.act(_obs(-3.5, 1, True), {}) == reset  # entropy fell 3 σ below the source mean
    with pytest.raises(ValueError, match="refresh"):
        make_policy("quantile", refresh=0)


@pytest.mark.parametrize(
    ("name", "params"),
    [("quantile", {"q": 2}), ("random", {"p": -1}), ("always", {"x": 1}), ("gibberish", {})],
)
def test_bad_parameters_raise(name: str, params: dict) -> None:
    with pytest.raises(ValueError, match=name if name == "gibberish" else None):
        make_policy(name, **params)


def test_k_outside_the_k_set_raises(env) -> None:
    with pytest.raises(ValueError, match="k-set"):
        _actions(env, make_policy("always", k=3))


def test_plugin_policy_by_module_path() -> None:
    p = make_policy("ut3_gym.agents.baselines:Never")
    assert p.act(np.zeros(8, np.float32), {"frame": 0}) == 0
    assert {"never", "always", "random", "uniform", "shallow", "quantile", "oracle", "sb3"} <= set(
        POLICIES
    )


def test_shipped_entries_load() -> None:
    entries = load_entries()
    names = {e.name for e in entries}
    assert {"never", "oracle", "always", "ut3-quantile", "uniform", "random"} <= names
    assert all(e.bound == (e.name == "oracle") for e in entries)


def test_stratified_bootstrap_ci_covers_the_mean() -> None:
    rng = np.random.default_rng(0)
    values = np.concatenate([rng.normal(0, 1, 50), rng.normal(10, 1, 50)])
    strata = np.repeat(["a", "b"], 50)
    point, lo, hi = stratified_bootstrap_ci(values, strata, n_boot=500)
    assert lo < point < hi and point == pytest.approx(values.mean())
    assert stratified_bootstrap_ci(values, strata, n_boot=500) == (point, lo, hi)  # seeded
