"""The TTT engine: determinism, exact prefixes, no ground truth, objectives' trainable sets."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from ut3_gym import make_stream
from ut3_gym.model.checkpoint import load_checkpoint
from ut3_gym.ttt.engine import TTTConfig, TTTEngine
from ut3_gym.ttt.frames import frame_from_stream


@pytest.fixture(scope="module")
def source():
    return load_checkpoint()


@pytest.fixture(scope="module")
def stream():
    return make_stream("Foggy", 3, length=40)


def _equal(a: dict, b: dict) -> bool:
    return all(torch.equal(a[k], b[k]) for k in a)


def _frame(stream) -> int:
    return int(np.argmax(stream.intensity))


@pytest.mark.parametrize("objective", ["photo+mae", "mae", "photo"])
def test_adapted_weights_are_bitwise_deterministic(source, stream, objective: str) -> None:
    t = _frame(stream)
    a = TTTEngine(source, TTTConfig(objective=objective)).adapt(frame_from_stream(stream, t), 3)
    b = TTTEngine(source, TTTConfig(objective=objective)).adapt(frame_from_stream(stream, t), 3)
    assert _equal(a.state, b.state)
    assert not _equal(a.state, TTTEngine(source).source_state)  # it did adapt


def test_ground_truth_never_enters(source, stream) -> None:
    noisy = dataclasses.replace(
        stream,
        depth=np.random.default_rng(0).uniform(0.1, 80, stream.depth.shape).astype(np.float32),
        valid=np.ones_like(stream.valid),
    )
    t = _frame(stream)
    a = TTTEngine(source).adapt(frame_from_stream(stream, t), 2)
    b = TTTEngine(source).adapt(frame_from_stream(noisy, t), 2)
    assert _equal(a.state, b.state)


def test_shorter_runs_are_exact_prefixes(source, stream) -> None:
    t = _frame(stream)
    engine = TTTEngine(source)
    many = engine.adapt_many(frame_from_stream(stream, t), (1, 3))
    assert _equal(many[1].state, TTTEngine(source).adapt(frame_from_stream(stream, t), 1).state)
    assert _equal(many[3].state, TTTEngine(source).adapt(frame_from_stream(stream, t), 3).state)


def test_masks_depend_on_frame_and_step(source, stream) -> None:
    a = TTTEngine(source, TTTConfig(objective="mae")).adapt(frame_from_stream(stream, 5), 1)
    shifted = frame_from_stream(stream, 5)._replace(frame=6)
    b = TTTEngine(source, TTTConfig(objective="mae")).adapt(shifted, 1)
    assert not _equal(a.state, b.state)


def test_first_frame_falls_back_to_mae(source, stream) -> None:
    res = TTTEngine(source, TTTConfig(objective="photo")).adapt(frame_from_stream(stream, 0), 1)
    assert res.fell_back
    ref = TTTEngine(source, TTTConfig(objective="mae")).adapt(frame_from_stream(stream, 0), 1)
    assert _equal(res.state, ref.state)
    assert not TTTEngine(source).adapt(frame_from_stream(stream, 1), 1).fell_back


@pytest.mark.parametrize(("objective", "frozen"), [("mae", "depth_head."), ("photo", "ss_head.")])
def test_objective_trains_only_its_modules(source, stream, objective: str, frozen: str) -> None:
    engine = TTTEngine(source, TTTConfig(objective=objective, bn_momentum=None))
    res = engine.adapt(frame_from_stream(stream, _frame(stream)), 2)
    src = engine.source_state
    for name, value in res.state.items():
        if name.startswith(frozen):
            assert torch.equal(value, src[name]), name
    assert any(not torch.equal(res.state[n], src[n]) for n in src if n.startswith("encoder."))


def test_source_weights_are_untouched(source, stream) -> None:
    before = {k: v.clone() for k, v in source.model.state_dict().items()}
    TTTEngine(source).adapt(frame_from_stream(stream, 4), 2)
    assert _equal(before, source.model.state_dict())


def test_entropy_statistics_and_calibration(source, stream) -> None:
    engine = TTTEngine(source)
    inf = engine.infer(stream.rgb[:4], stream.seed, [0, 1, 2, 3])
    assert inf.stats.shape == (4, 3) and inf.depth.shape == (4, 64, 224)
    mean, std, p90 = inf.stats.double().numpy().T
    assert np.all(std > 0) and np.all(p90 > mean - 1e-6)
    cal = source.calibration
    q = cal.quantile_of(cal.sorted_mean)
    assert np.all(np.diff(q) >= 0) and q[-1] == 1.0
    assert cal.tau(0.0) == cal.sorted_mean[0] and cal.tau(1.0) == cal.sorted_mean[-1]
    with pytest.raises(ValueError):
        cal.tau(1.5)


def test_bad_config_raises() -> None:
    with pytest.raises(ValueError, match="valid"):
        TTTConfig(objective="dino")


def test_precomputed_photometric_terms_leave_the_weights_bitwise_equal(source, stream) -> None:
    """The per-frame precomputation is an optimisation only (the tables predate it)."""
    frame = frame_from_stream(stream, _frame(stream))
    fast = TTTEngine(source).adapt(frame, 3)
    slow_engine = TTTEngine(source)
    slow_engine.precompute = False
    slow = slow_engine.adapt(frame, 3)
    assert _equal(fast.state, slow.state)
    assert fast.losses == slow.losses


def test_ttt_benchmark_reports_every_figure() -> None:
    from ut3_gym.cli.bench import bench_ttt

    ms = bench_ttt(repeats=1, threads=1)
    expected = {"inference", "mae", "photo", "photo+mae"}
    assert expected | {"photo (per-step terms)", "photo+mae (per-step terms)"} == set(ms)
    assert all(v > 0 for v in ms.values())  # no timing asserted: only that each was measured


def test_a_toy_objective_registered_from_a_test_module_adapts(source, stream) -> None:
    """An objective is a record: a new one (here L_uSS training the S head alone) adapts with
    no change to the engine, and a profile calibrated before it still loads."""
    import json

    from ut3_gym._internal.paths import PROFILES_DIR
    from ut3_gym.ttt.cost import DeviceProfile, load_profile
    from ut3_gym.ttt.objectives import OBJECTIVES, Objective, register_objective

    register_objective(Objective("uss-head", ("uss",), ("ss_head",), needs_pair=False))
    try:
        engine = TTTEngine(source, TTTConfig(objective="uss-head", bn_momentum=None))
        out = engine.adapt(frame_from_stream(stream, _frame(stream)), 2)
        changed = {k for k in out.state if not torch.equal(out.state[k], engine.source_state[k])}
        assert changed and all(k.startswith("ss_head.") for k in changed)
        assert not out.fell_back and len(out.losses) == 2
        shipped = load_profile("reference-cpu2")  # calibrated before "uss-head" existed
        assert (
            shipped.ms_step
            == json.loads((PROFILES_DIR / "reference-cpu2.json").read_text())["ms_step"]
        )
        assert shipped.cost_ms(1, 2, "photo") == pytest.approx(
            shipped.ms_inference + 2 * shipped.ms_step["photo"]
        )
        with pytest.raises(ValueError, match=r"no cost for objective 'uss-head' \(it lists"):
            shipped.cost_ms(1, 2, "uss-head")
        mine = DeviceProfile("mine", 1.0, {**shipped.ms_step, "uss-head": 2.0}, 2, (64, 224))
        assert mine.step_cost_ms("uss-head", 5, True, 3) == pytest.approx(2.0 + 3 * 2.0)
    finally:
        del OBJECTIVES["uss-head"]
    with pytest.raises(ValueError, match=r"unknown objective 'uss-head'; valid: \('photo\+mae'"):
        TTTConfig(objective="uss-head")


def test_a_profile_lacking_an_objective_loads_and_refuses_only_that_one(tmp_path) -> None:
    import json

    import gymnasium as gym

    from ut3_gym._internal.paths import PROFILES_DIR
    from ut3_gym.ttt.cost import load_profile

    d = json.loads((PROFILES_DIR / "reference-cpu2.json").read_text())
    del d["ms_step"]["photo"]
    d["name"] = "old"  # its own name: a shipped name is for the shipped costs
    path = tmp_path / "old.json"
    path.write_text(json.dumps(d))
    old = load_profile(path)
    assert old.cost_ms(1, 4, "mae") == pytest.approx(d["ms_inference"] + 4 * d["ms_step"]["mae"])
    with pytest.raises(ValueError, match="no cost for objective 'photo'"):
        gym.make("UT3Stream-Night-v0", profile=str(path), objective="photo", length=3)
    gym.make("UT3Stream-Night-v0", profile=str(path), objective="mae", length=3)
