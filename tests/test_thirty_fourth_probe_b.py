"""Regression tests of the thirty-fourth probe's defects, group B (metrics' prepared targets,
TTT curves, the SB3 stream observation, the env's frame, the module CLIs of the episode GIF and
the curves, the latency benchmark and helpers below the world and the model): each had been a
raw Python/numpy error or a silently wrong number."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


GT = np.array([[[1.0, 2.0], [4.0, 8.0]]] * 3)
VALID = np.ones(GT.shape, bool)


@pytest.mark.parametrize("bounds", [(0.0, 80.0), (10, 1), (math.nan, 80.0), ("1", 80.0)])
def test_frame_and_lagged_errors_check_their_depth_bounds(bounds: tuple) -> None:
    """``frame_errors`` and ``lagged_errors`` had not checked the depth bounds that
    ``compute_errors`` refuses: ``min_depth=0`` with a prediction of 0 gave rmse_log = inf,
    ``min_depth=10, max_depth=1`` abs_rel 0.4167 (true 0.25), ``min_depth=nan`` the untrue
    "pred is NaN on evaluated pixels"."""
    from ut3_gym.metrics import frame_errors, frame_targets, lag_targets, lagged_errors

    pred = np.zeros((3, 2, 2))
    message = r"min_depth = .*, max_depth = .*; valid: 0 < min_depth < max_depth \[m\]"
    with pytest.raises(ValueError, match=rf"^frame_errors: {message}"):
        frame_errors(frame_targets(GT, VALID), pred, 0, *bounds)
    with pytest.raises(ValueError, match=rf"^lagged_errors: {message}"):
        lagged_errors(lag_targets(GT, VALID), pred, 0, 1, *bounds)
    for fn in (frame_targets, lag_targets):
        with pytest.raises(ValueError, match=rf"^{fn.__name__}: {message}"):
            fn(GT, VALID, *bounds)
    # the default bounds score as before: abs_rel of a constant prediction 2 m
    row = frame_errors(frame_targets(GT, VALID), np.full((3, 2, 2), 2.0), 0)[0]
    assert row[0] == pytest.approx(np.mean(np.abs(GT[0] - 2.0) / GT[0]))


def test_prepared_targets_take_none_for_all_pixels_and_refuse_wrong_masks() -> None:
    """``lag_targets(gt, None).n`` had been ``[0, 0, 0]`` (every frame "no ground truth")
    while ``frame_targets(gt, None)`` meant all pixels; both had broadcast a mask of another
    shape (``[True, False]``: n ``[2, 2, 0]``) and read a float mask as bool."""
    from ut3_gym.metrics import frame_targets, lag_targets

    for fn in (frame_targets, lag_targets):
        assert fn(GT, None).n.tolist() == fn(GT, VALID).n.tolist() == [4.0, 4.0, 4.0]
        with pytest.raises(ValueError, match=rf"^{fn.__name__}: gt and valid must have one"):
            fn(GT, np.array([True, False]))
        with pytest.raises(ValueError, match=rf"^{fn.__name__}: valid is float64; valid: a bool"):
            fn(GT, np.full(GT.shape, 0.5))
        with pytest.raises(ValueError, match=rf"^{fn.__name__}: gt is float64 of shape \[2, 2\]"):
            fn(GT[0], None)
    a, b = lag_targets(GT, None), lag_targets(GT, VALID)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_errors_name_targets_of_the_wrong_kind() -> None:
    """``lagged_errors(frame_targets(…), …)`` had been a raw ``AttributeError: 'FrameTargets'
    object has no attribute 'lo'``, ``frame_errors((gt,), …)`` ``'tuple' … 'gt'``."""
    from ut3_gym.metrics import frame_errors, frame_targets, lag_targets, lagged_errors

    pred = np.ones((1, 2, 2))
    with pytest.raises(ValueError, match=r"^lagged_errors: targets is a FrameTargets; valid: "
                       r"the LagTargets of lag_targets\(gt, valid\)"):  # fmt: skip
        lagged_errors(frame_targets(GT, VALID), pred, 0, 1)
    with pytest.raises(ValueError, match=r"^frame_errors: targets is a tuple; valid: the "
                       r"FrameTargets of frame_targets\(gt, valid\)"):  # fmt: skip
        frame_errors((GT,), pred, 0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^frame_errors: targets is a LagTargets"):
        frame_errors(lag_targets(GT, VALID), pred, 0)  # type: ignore[arg-type]


def _curve(tmp_path: Path, edit: dict[str, object] | None = None, twice: bool = False) -> Path:
    from ut3_gym.ttt.curves import COLUMNS

    rows = [
        ["Night", "mae", "scratch", k, 0.2 - 0.01 * i, 0.3, 0.7, 1.0, 0.9, 5.0 * (k > 0), 4]
        for i, k in enumerate([0, 1, 2])
    ]
    table = pd.DataFrame(rows, columns=list(COLUMNS)).astype(object)
    if twice:
        table = pd.concat([table, table.iloc[[1]]], ignore_index=True)
    for column, value in (edit or {}).items():
        table.loc[0, column] = value
    path = tmp_path / "curve.csv"
    table.to_csv(path, index=False)
    return path


@pytest.mark.parametrize(
    "column, value, message",
    [
        ("rmse_log", math.inf, r"rmse_log = inf; valid: finite values in 0 … ∞"),
        ("frames", math.inf, r"frames = inf; valid: whole counts in 1 … ∞"),
        ("ms_per_step", math.inf, r"ms_per_step = inf; valid: finite values"),
        ("entropy_after", -math.inf, r"entropy_after = -inf; valid: finite values \[nats\]"),
        ("k", "True", r"k = 'True'; valid: whole counts in 0 … 1024"),
        ("abs_rel", "x", r"abs_rel = 'x'; valid: finite values"),
    ],
)
def test_replot_refuses_infinite_values_and_shows_them_as_read(
    tmp_path: Path, column: str, value: object, message: str
) -> None:
    """``replot`` had drawn a curve with ``rmse_log = inf`` (``frames``, ``ms_per_step`` too:
    the ranges' upper bound ∞ passed ``x <= inf``) against its docstring's "finite numbers",
    and reported a ``k`` of ``"True"`` as "k = nan"."""
    from ut3_gym.ttt.curves import replot

    path = _curve(tmp_path, {column: value})
    with pytest.raises(ValueError, match=rf"curve.csv: its k are not .* ranges: {message}"):
        replot(path)
    assert not path.with_suffix(".png").exists()


def test_replot_refuses_a_repeated_curve_point_and_draws_a_good_curve(tmp_path: Path) -> None:
    """A curve CSV that gave one (objective, k) twice had been drawn (a zigzag through both
    values)."""
    from ut3_gym.ttt.curves import curve_figure, replot

    path = _curve(tmp_path, twice=True)
    with pytest.raises(ValueError, match=r"curve.csv: \(task, objective, init, k\) = \(Night, "
                       r"mae, scratch, 1\) is given twice; valid: one row each"):  # fmt: skip
        replot(path)
    table = pd.read_csv(path)
    with pytest.raises(ValueError, match=r"curve_figure: \(task, objective, init, k\)"):
        curve_figure(table)
    other = table.iloc[[3]].assign(task="Foggy")  # another task's k = 1: its own curve
    curve_figure(pd.concat([table.iloc[:3], other], ignore_index=True))
    assert replot(_curve(tmp_path)).exists()


def test_stream_observation_bounds_its_values_and_keeps_a_finite_mean() -> None:
    """``sr(np.array([1e308, 0, 0, 0.]))`` twice had returned ``[-inf, 0, 0, 0]``: the running
    sum overflowed after the finite-input check; a refused observation leaves the mean as it
    was."""
    from ut3_gym.agents.sb3.observe import OBS_MAX, observer

    for name in ("stream", "raw"):
        with pytest.raises(ValueError, match=r"the observation is float64 \[4\] .*within "):
            observer(name)(np.array([1e308, 0.0, 0.0, 0.0]))
    sr = observer("stream")
    for _ in range(3):
        assert sr(np.array([-OBS_MAX, 0.0, 0.0, 0.0]))[0] == 0.0
    with pytest.raises(ValueError, match=r"differs from the episode's running mean by more"):
        sr(np.array([OBS_MAX, 0.0, 0.0, 0.0]))  # OBS_MAX − (−OBS_MAX / 2): inf in float32
    out = sr(np.array([-OBS_MAX, 1.0, 0.0, 0.0]))  # the mean of four frames, not five
    assert np.isfinite(out).all() and out.tolist()[:2] == [0.0, 0.75]
    fresh = observer("stream")
    seq = [np.array([z, 2 * z, 0.5, 0.1, 7.0]) for z in (0.3, -1.2, 2.5)]
    got = [fresh(o) for o in seq][-1]
    heads = np.array([o[:4] for o in seq])
    assert np.array_equal(got[:4], (heads[-1] - heads.sum(0) / 3).astype(np.float32))


def test_env_frame_takes_real_history_numbers_and_a_str_weights() -> None:
    """``env_frame`` had accepted a complex entropy and ``True`` as an intensity in the
    history (``np.complex128`` is an ``np.number``, ``True`` an ``int``) and ``weights=123``."""
    from ut3_gym.viz.frame import env_frame
    from ut3_gym.world.stream import make_stream

    s = make_stream("Night", 1, 3)
    d = np.full(s.depth.shape[1:], 5.0)
    sg = np.full(s.depth.shape[1:], 0.1)
    for history in (
        [(0.5, np.complex128(1 + 1j), True), (0.5, 1.0, False)],
        [(True, 1.0, True)],
        [(0.5, np.bool_(True), True)],
    ):
        with pytest.raises(ValueError, match=r"^env_frame: history = .*two real numbers"):
            env_frame(s, 1, d, sg, history)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^env_frame: weights = 123; valid: a str"):
        env_frame(s, 1, d, sg, [(0.5, 1.0, True)], weights=123)  # type: ignore[arg-type]
    good = [(np.float32(0.5), np.float64(1.0), np.bool_(True)), (1, 2, False)]
    assert env_frame(s, 1, d, sg, good, weights="adapted weights").dtype == np.uint8


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--every", "0"], r"every = 0"),
        (["--fps", "nan"], r"fps = nan"),
        (["--stream-seed", "999999"], r"no table for Night/999999"),
        (["--task", "Nope"], r"unknown task 'Nope'; valid: \["),
        (["--entry", "nope"], r"no entry named 'nope'"),
        (["--out", "x.png"], r"x.png must end in .gif"),
    ],
)
def test_episode_gif_cli_reports_one_line_and_exits_2(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``python -m ut3_gym.leaderboard.animation --every 0`` (and ``--fps nan``,
    ``--stream-seed 999999``, ``--task Nope``, ``--entry nope``, ``--out x.png``) had exited 1
    with a full traceback; the ``ut3-gym`` command prints one line and exits 2."""
    from ut3_gym.leaderboard.animation import main

    out = ["--out", str(tmp_path / "x.gif")] if "--out" not in argv else []
    assert main([*argv, *out]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("python -m ut3_gym.leaderboard.animation: error: ")
    assert re.search(message, err)
    assert not list(tmp_path.iterdir())


def test_curves_cli_reports_one_line_and_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``python -m ut3_gym.ttt.curves nope.csv`` had exited 1 with a traceback."""
    from ut3_gym.ttt.curves import main

    assert main([str(tmp_path / "nope.csv")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("python -m ut3_gym.ttt.curves: error: ") and err.count("\n") == 1
    assert "nope.csv cannot be read" in err
    assert main([str(_curve(tmp_path))]) == 0


def test_network_latency_benchmark_has_a_help() -> None:
    """``python benchmarks/network_latency.py --help`` had ignored ``--help`` and started the
    benchmark (minutes of timing)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    script = str(ROOT / "benchmarks" / "network_latency.py")
    done = subprocess.run(
        [sys.executable, script, "--help"], capture_output=True, text=True, env=env, timeout=60
    )
    assert done.returncode == 0 and "Latency of the Y-network" in done.stdout
    assert "inference" not in done.stdout.split("options:")[-1]


def test_frame_masks_take_whole_numbers() -> None:
    """``frame_masks(m, 0, [1.5], 1, 64, 224)``, ``[True]`` and ``stream_seed=2.5`` had been
    accepted, truncated by ``int()`` into another frame's mask."""
    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.model.inference import frame_masks

    m = source_model().model
    for args, message in (
        ((0, [1.5], 1), r"frame indices \[1.5\]; valid: one or more integers"),
        ((0, [True], 1), r"frame indices \[True\]"),
        ((2.5, [1], 1), r"stream seed 2.5; valid: an integer"),
        ((0, [1], 0.5), r"mask step 0.5; valid: an integer ≥ -1"),
        ((0, [1], -2), r"mask step -2"),
    ):
        with pytest.raises(ValueError, match=message):
            frame_masks(m, *args, 64, 224)  # type: ignore[arg-type]
    same = frame_masks(m, np.int64(3), [np.int64(1)], -1, 64, 224)
    assert torch.equal(same, frame_masks(m, 3, [1], -1, 64, 224))


def test_schedules_renderer_and_intrinsics_check_their_numbers() -> None:
    """``draw_intensity(rng, "ramp", -1 or 2.5, …)`` had given shape (0,) or (3,), ``level=(nan,
    1)`` numpy's raw OverflowError, ``Renderer(0, 0)`` numpy's zero-size error and
    ``intrinsics(nan, 4)`` a NaN matrix."""
    from ut3_gym.world.render import Renderer, intrinsics
    from ut3_gym.world.schedules import draw_intensity, draw_mixed

    rng = np.random.default_rng(0)
    for length in (-1, 0, 2.5, True, 10**6):
        with pytest.raises(ValueError, match=r"^draw_intensity: length = .*; valid: an integer"):
            draw_intensity(rng, "ramp", length, (0.6, 1.0))  # type: ignore[arg-type]
    for level in ((math.nan, 1), (0.8, 0.2), (0, 2), (0.5,), "ab", (True, 1)):
        with pytest.raises(ValueError, match=r"^draw_intensity: level = .*; valid: \(lo, hi\)"):
            draw_intensity(rng, "ramp", 5, level)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match=r"^draw_mixed: level = "):
            draw_mixed(rng, ("fog", "night"), 5, level)  # type: ignore[arg-type]
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    curve = draw_intensity(a, "plateau", 7, (0.6, 1))
    assert np.array_equal(curve, draw_intensity(b, "plateau", np.int64(7), [0.6, 1.0]))
    for size in ((0, 0), (math.nan, 4), (64.0, 224), (-1, 4), (4, 10**6)):
        with pytest.raises(ValueError, match=r"^intrinsics: (height|width) = .*; valid: an int"):
            intrinsics(*size)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match=r"^Renderer: (height|width) = "):
            Renderer(*size)  # type: ignore[arg-type]
    assert intrinsics(np.int64(64), 224)[0, 0] == np.float32(0.58 * 224)
