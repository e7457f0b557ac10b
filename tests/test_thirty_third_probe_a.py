"""Regression tests of the thirty-third probe's low-severity defects, group A (metrics, the
env's frame, contact sheets, the SB3 observation transforms and ``policy_kwargs``, TTT curves
and the episode GIF): each was a raw numpy/pathlib/pydantic error or a silently wrong number."""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from ut3_gym._internal.arguments import ArgumentError
from ut3_gym.world.stream import Stream, make_stream


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


G = np.array([[[1.0, 2.0], [4.0, 8.0]]])
P = np.array([[[2.0, 2.0], [2.0, 8.0]]])


@pytest.mark.parametrize("scale", [-1.0, 0.0])
def test_batch_errors_refuses_median_scaling_of_a_non_positive_median(scale: float) -> None:
    """``batch_errors(g, -p, median_scaling=True)`` had scored −p exactly as p and 0·p as a
    prediction, while ``compute_errors`` refused both frame by frame."""
    from ut3_gym.metrics import batch_errors, compute_errors

    with pytest.raises(ValueError, match=r"compute_errors: median_scaling needs a median"):
        compute_errors(G[0], scale * P[0], median_scaling=True)
    with pytest.raises(ValueError, match=r"batch_errors: median_scaling needs a median .*\[0\]"):
        batch_errors(G, scale * P, median_scaling=True)
    # a frame without an evaluated pixel still gives a NaN row, not a refusal
    rows = batch_errors(np.concatenate([G, np.zeros_like(G)]), np.concatenate([P, P]), None, True)
    assert np.isfinite(rows[0]).all() and np.isnan(rows[1]).all()


def test_frame_and_lagged_errors_refuse_nan_predictions_and_bad_spans() -> None:
    """A NaN prediction had given ``frame_errors`` a row ``[nan…, 0, 0, 0]`` that reads as "no
    ground truth"; ``lagged_errors(lag_max=-1)`` was numpy's "negative dimensions",
    ``first=-2`` a broadcast error (``frame_errors``: other frames scored silently)."""
    from ut3_gym.metrics import frame_errors, frame_targets, lag_targets, lagged_errors

    gt = np.concatenate([G, G, G])
    truth, lag = frame_targets(gt, None), lag_targets(gt, np.ones(gt.shape, bool))
    with pytest.raises(ValueError, match=r"frame_errors: pred is NaN on evaluated pixels"):
        frame_errors(frame_targets(G, None), np.full((1, 2, 2), np.nan), 0)
    sky = P.copy()
    sky[0, 0, 0] = np.nan  # NaN on a pixel without ground truth: not scored
    assert np.isfinite(
        frame_errors(frame_targets(np.where(np.isnan(sky), 0.0, G), None), sky, 0)
    ).all()
    with pytest.raises(ValueError, match=r"lagged_errors: pred holds NaN"):
        lagged_errors(lag, np.full((1, 2, 2), np.nan), 0, 2)
    with pytest.raises(ValueError, match=r"lagged_errors: lag_max = -1; valid: an integer in 0"):
        lagged_errors(lag, P, 0, -1)
    for fn, args in ((frame_errors, (truth, P, -2)), (lagged_errors, (lag, P, -2, 2))):
        with pytest.raises(ValueError, match=rf"{fn.__name__}: first = -2 for 1 frames; valid"):
            fn(*args)
        with pytest.raises(ValueError, match=rf"{fn.__name__}: first = 3 "):
            fn(args[0], P, 3, *args[3:])
        with pytest.raises(ValueError, match=rf"{fn.__name__}: pred is complex128"):
            fn(args[0], P + 1j, 0, *args[3:])
        with pytest.raises(ValueError, match=rf"{fn.__name__}: pred is float64 \[1, 1, 2\]"):
            fn(args[0], P[:, :1], 0, *args[3:])  # had broadcast silently in lagged_errors
    assert lagged_errors(lag, P, 2, 2).shape == (1, 2, 2)  # the last frame: NaN, no error
    assert np.isfinite(frame_errors(truth, np.concatenate([P, P]), 1)).all()
    assert frame_errors(truth, P, 0).shape == (1, 7)  # one row per predicted frame
    assert np.array_equal(frame_errors(truth, P, 2), frame_errors(frame_targets(G, None), P, 0))


def _stream() -> Stream:

    return make_stream("Night", 1, 3)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"depth": "str"}, r"depth is <U1 \[64, 224\]; valid: a real array"),
        ({"depth": "none"}, r"depth is object"),
        ({"depth": "complex"}, r"depth is complex128"),
        ({"sigma": "inf"}, r"sigma holds ±inf"),
        ({"depth": "list"}, r"depth is list"),
        ({"history": [(1, 2)]}, r"history = \[\(1, 2\)\]; valid: a list of \(intensity"),
        ({"history": "abc"}, r"history = abc"),
        ({"stream": None}, r"stream is a NoneType; valid: a Stream"),
    ],
)
def test_env_frame_refuses_what_it_cannot_draw_in_one_line(change: dict, message: str) -> None:
    """A string depth had been numpy's DTypePromotionError, an object one a TypeError, a
    complex one a ComplexWarning, ``history=[(1, 2)]`` an unpack error, ``stream=None`` a
    TypeError from ``len``."""
    from ut3_gym.viz.frame import env_frame

    stream = _stream()
    H, W = stream.rgb.shape[1:3]
    d = np.full((H, W), 5.0)
    values = {
        "str": np.full((H, W), "a"),
        "none": np.full((H, W), None),
        "complex": d + 1j,
        "inf": np.full((H, W), np.inf),
        "list": d.tolist(),
    }
    args = {"stream": stream, "t": 0, "depth": d, "sigma": d, "history": [(0.5, 1.0, True)]}
    args.update({k: values.get(v, v) if isinstance(v, str) else v for k, v in change.items()})
    with pytest.raises(ValueError, match=rf"^env_frame: {message}"):
        env_frame(**args)
    nan = d.copy()
    nan[0, 0] = np.nan  # NaN is drawable (finite or NaN, as documented)
    assert env_frame(stream, 0, nan, d, [(float("nan"), 1.0, np.bool_(True))]).shape == (
        216,
        1344,
        3,
    )


def test_the_documented_render_size_is_the_rendered_one() -> None:
    """The docstrings had said 224 × 1344 for 64 × 224 frames; ``render()`` returns 216 × 1344
    (2·(16 + 64) + 56 = 216)."""
    from ut3_gym.viz import env_render, frame

    for text in (inspect.getdoc(frame.env_frame), inspect.getdoc(env_render.Rendering)):
        assert text is not None and "216 × 1344 for 64 × 224 frames" in text
        assert "224 × 1344" not in text
    H, W = _stream().rgb.shape[1:3]
    assert (frame.SCALE * (frame.HEADER_HEIGHT + H) + frame.STRIP_HEIGHT, 2 * 3 * W) == (216, 1344)


def test_contact_sheet_names_an_out_that_is_no_path(tmp_path: Path) -> None:
    """``contact_sheet(stream, 5, 2)`` had been pathlib's TypeError."""
    from ut3_gym.world.sheet import contact_sheet

    for out in (5, None, [str(tmp_path / "a.png")]):
        with pytest.raises(ValueError, match=r"^contact_sheet: out = .*; valid: a path"):
            contact_sheet(_stream(), out, 2)  # type: ignore[arg-type]


def test_the_observation_transforms_check_their_input() -> None:
    """``observer(["raw"])`` had been an unhashable TypeError; ``StreamRelative()`` of a
    2-array a broadcast error, of a scalar an IndexError; one NaN observation made every later
    field-0 value of the episode NaN silently."""
    from ut3_gym.agents.sb3.observe import Raw, StreamRelative, observer

    with pytest.raises(ArgumentError, match=r"^observer: name = \['raw'\]"):
        observer(["raw"])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"unknown observation 'x'"):
        observer("x")
    for transform, short in ((StreamRelative(), np.array([1.0, 2.0])), (Raw(), np.zeros(0))):
        name = type(transform).__name__
        for bad in (short, np.float32(1), np.zeros((2, 8)), np.full(8, "a"), [np.nan] * 8):
            with pytest.raises(
                ValueError, match=rf"^{name}: the observation is .*; valid: a finite"
            ):
                transform(bad)  # type: ignore[arg-type]
    relative = StreamRelative()
    obs = np.arange(8.0)
    relative(obs)
    poisoned = obs.copy()
    poisoned[0] = np.nan
    with pytest.raises(ValueError, match=r"StreamRelative: the observation"):
        relative(poisoned)
    assert np.array_equal(relative(obs), [0, 0, 0, 0, 4, 5, 6, 7])  # the refusal left no trace


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"log_std_init": float("nan")}, "log_std_init"),
        ({"log_std_init": 1e308}, "log_std_init"),
        ({"log_std_init": -float("inf")}, "log_std_init"),
        ({"activation_fn": torch.nn.MultiheadAttention}, "activation_fn"),
        ({"activation_fn": torch.nn.Threshold}, "activation_fn"),
        ({"activation_fn": torch.nn.Softmin}, "activation_fn"),
        ({"activation_fn": torch.nn.Softmax}, "activation_fn"),
        ({"net_arch": [{"pi": [64]}] * 1000}, "net_arch"),
        ({"net_arch": [{"pi": [64]}] * 9}, "net_arch"),
    ],
)
def test_policy_kwargs_bound_log_std_activations_and_list_length(kwargs: dict, field: str) -> None:
    """``log_std_init`` NaN or 1e308, ``MultiheadAttention`` / ``Threshold`` (need arguments)
    and ``Softmin`` (no elementwise activation) as ``activation_fn``, and a 1000-entry
    list-of-dicts ``net_arch`` (the docs promise ≤ 8) had been accepted."""
    from ut3_gym.agents.sb3.refs import PolicyKwargs, UnsafeModelError, _policy_kwargs

    with pytest.raises(UnsafeModelError, match=rf"^policy_kwargs: field '{field}"):
        _policy_kwargs(kwargs)
    with pytest.raises(ValueError):
        PolicyKwargs.model_validate(kwargs)


def test_policy_kwargs_still_take_what_sb3_users_pass() -> None:
    """The allow-list keeps SB3's usual activations and settings (the shipped zips hold
    ``{}``)."""
    import json
    import zipfile

    from ut3_gym.agents.sb3.refs import ACTIVATIONS, PolicyKwargs, _policy_kwargs

    for name in ("ReLU", "Tanh", "ELU", "GELU", "LeakyReLU", "SiLU", "Sigmoid", "Mish"):
        assert name in ACTIVATIONS
        PolicyKwargs.model_validate({"activation_fn": getattr(torch.nn, name)})
    for name in ACTIVATIONS:
        getattr(torch.nn, name)()  # each builds without arguments
    ok = {"net_arch": [{"pi": [64], "vf": [64]}] * 8, "log_std_init": -2.0, "ortho_init": False}
    assert _policy_kwargs(ok) == ok
    for z in sorted((Path(__file__).parents[1] / "policies").glob("*.zip")):
        kwargs = json.loads(zipfile.ZipFile(z).read("data")).get("policy_kwargs", {})
        assert isinstance(_policy_kwargs(kwargs), dict)


@pytest.fixture(scope="module")
def curve_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.ttt.curves import ttt_curve

    torch.set_num_threads(1)
    table = ttt_curve(
        source_model(), "Night", seeds=[1], ks=[1, 2], objectives=["mae"], length=3, progress=False
    )
    path = tmp_path_factory.mktemp("curve") / "curve.csv"
    table.to_csv(path, index=False)
    return path


@pytest.mark.parametrize(
    "column, value, message",
    [
        ("abs_rel", -1.0, r"abs_rel = -1; valid: finite values in 0 … 80000"),
        ("a1", 1.5, r"a1 = 1.5; valid: finite values in 0 … 1"),
        ("k", 10**30, r"k = 1e\+30; valid: whole counts in 0 … 1024"),
        ("frames", 0, r"frames = 0; valid: whole counts in 1 … ∞"),
        ("ms_per_step", -3.0, r"ms_per_step = -3"),
        ("rmse_log", -0.5, r"rmse_log = -0.5"),
        ("abs_rel", np.nan, r"abs_rel = nan; valid: finite values"),
    ],
)
def test_replot_refuses_curve_values_out_of_their_range(
    curve_csv: Path, tmp_path: Path, column: str, value: float, message: str
) -> None:
    """A curve CSV edited to ``abs_rel = -1`` had been drawn; ``k = 10**30`` failed inside
    matplotlib."""
    from ut3_gym.ttt.curves import replot

    table = pd.read_csv(curve_csv)
    table[column] = table[column].astype(object)
    table.loc[0, column] = value
    path = tmp_path / "edited.csv"
    table.to_csv(path, index=False)
    with pytest.raises(
        ValueError, match=rf"edited.csv: its k are not whole counts ≥ 0 .* ranges: {message}"
    ):
        replot(path)
    assert not path.with_suffix(".png").exists()
    assert replot(curve_csv).exists()  # the unedited curve draws


def test_ttt_curve_refuses_a_repeated_seed_or_k() -> None:
    """``ttt_curve(..., seeds=[1, 1])`` had been accepted (the stream's weight doubled in the
    means; ``tabulate`` refuses repeated seeds), and so had a k of 10³⁰ steps."""
    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.ttt.curves import ttt_curve

    for kwargs, message in (
        ({"seeds": [1, 1]}, r"ttt_curve: seeds = \[1, 1\]; valid: a non-empty list, each once"),
        ({"ks": [1, 1]}, r"ttt_curve: ks = \[1, 1\]; valid"),
        ({"ks": [10**30]}, r"ttt_curve: ks = \[10{30}\].*1 024"),
        ({"seeds": [-1]}, r"ttt_curve: seeds = \[-1\]"),
    ):
        kwargs = {"seeds": [1], "ks": [1], **kwargs}
        with pytest.raises(ValueError, match=message.replace("10{30}", str(10**30))):
            ttt_curve(source_model(), "Night", objectives=["mae"], length=3, **kwargs)


def test_the_gif_refuses_actions_outside_the_set_and_mismatched_maps() -> None:
    """``_action_name(-1, (1, 2))`` had given "TTT-1" (and ``depth_maps`` adapted with ks[−2]),
    ``(9, (1, 2))`` an IndexError; ``error_colormap`` of [2, 2] and [2, 3] maps a broadcast
    error."""
    from ut3_gym.leaderboard.animation import _action_name, error_colormap

    assert [_action_name(a, (1, 2)) for a in range(4)] == ["skip", "TTT-1", "TTT-2", "reset"]
    assert _action_name(np.int64(1), (1, 2)) == "TTT-1"
    for a in (-1, 4, 9, True, 1.0):
        with pytest.raises(ValueError, match=r"^episode: action a = .*; valid: 0 … 3"):
            _action_name(a, (1, 2))  # type: ignore[arg-type]
    ones = np.ones((2, 2))
    with pytest.raises(ValueError, match=r"^error_colormap: shapes .*'depth': \[2, 3\]"):
        error_colormap(ones, np.ones((2, 3)), ones > 0)
    with pytest.raises(ValueError, match=r"^error_colormap: dtypes"):
        error_colormap(ones + 1j, ones, ones > 0)
    with pytest.raises(ValueError, match=r"^error_colormap: dtypes"):
        error_colormap(ones, ones, ones)  # a float mask
    assert error_colormap(ones, ones, ones > 0).shape == (2, 2, 3)
