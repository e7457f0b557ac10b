"""Depth metrics (monodepth2's seven) and the one-sided AUROC."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ut3_gym.metrics import METRIC_NAMES, DepthMetrics, auroc, batch_errors, compute_errors


def test_metric_names_match_fields() -> None:
    assert DepthMetrics._fields == METRIC_NAMES


def test_compute_errors_hand_computed() -> None:
    gt = np.array([[1.0, 2.0], [4.0, 10.0]])
    pred = np.array([[1.0, 1.0], [5.0, 10.0]])
    m = compute_errors(gt, pred)
    # |gt - pred| = (0, 1, 1, 0); gt/pred ratios (1, 2, 1.25, 1).
    assert m.abs_rel == pytest.approx((0 + 1 / 2 + 1 / 4 + 0) / 4)
    assert m.sq_rel == pytest.approx((0 + 1 / 2 + 1 / 4 + 0) / 4)
    assert m.rmse == pytest.approx(math.sqrt(2 / 4))
    assert m.rmse_log == pytest.approx(math.sqrt((math.log(2) ** 2 + math.log(1.25) ** 2) / 4))
    assert m.a1 == pytest.approx(0.5)  # 1.25 itself is not < 1.25
    assert m.a2 == pytest.approx(0.75)
    assert m.a3 == pytest.approx(0.75)  # 2 > 1.25³ = 1.953


def test_compute_errors_masks_and_clips() -> None:
    gt = np.array([1.0, 2.0, 0.0, 100.0, 40.0, 3.0, 5.0])
    pred = np.array([1.0, 1.0, 7.0, 7.0, 200.0, 0.0, 9.0])
    valid = np.array([True, True, True, True, True, True, False])
    m = compute_errors(gt, pred, valid)
    # Evaluated: gt (1, 2, 40, 3) (gt = 0 and 100 are out of range, the last is invalid);
    # pred (1, 1, 200 → 80, 0 → 1e-3).
    g = np.array([1.0, 2.0, 40.0, 3.0])
    p = np.array([1.0, 1.0, 80.0, 1e-3])
    assert m.abs_rel == pytest.approx(np.mean(np.abs(g - p) / g))
    assert m.sq_rel == pytest.approx(np.mean((g - p) ** 2 / g))
    assert m.rmse == pytest.approx(math.sqrt((0 + 1 + 40**2 + (3 - 1e-3) ** 2) / 4))
    assert m.rmse_log == pytest.approx(np.sqrt(np.mean(np.log(g / p) ** 2)))
    assert (m.a1, m.a2, m.a3) == pytest.approx((0.25, 0.25, 0.25))


def test_compute_errors_median_scaling() -> None:
    gt = np.array([1.0, 2.0, 4.0])
    pred = np.array([3.0, 4.0, 4.0])
    m = compute_errors(gt, pred, median_scaling=True)
    # ratio = median(gt) / median(pred) = 2 / 4, so pred becomes (1.5, 2, 2).
    assert m.abs_rel == pytest.approx((0.5 + 0 + 0.5) / 3)
    assert m.sq_rel == pytest.approx((0.25 + 0 + 1.0) / 3)
    assert m.rmse == pytest.approx(math.sqrt((0.25 + 0 + 4.0) / 3))
    assert m.rmse_log == pytest.approx(math.sqrt((math.log(1.5) ** 2 + math.log(2) ** 2) / 3))
    assert (m.a1, m.a2, m.a3) == pytest.approx((1 / 3, 2 / 3, 2 / 3))


def test_compute_errors_perfect_prediction() -> None:
    gt = np.linspace(1.0, 50.0, 20).reshape(4, 5)
    m = compute_errors(gt, gt.copy())
    assert m == pytest.approx(DepthMetrics(0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0))


def test_compute_errors_no_valid_pixel_is_nan() -> None:
    gt = np.full((3, 4), 5.0)
    m = compute_errors(gt, gt, valid=np.zeros((3, 4), dtype=bool))
    assert all(math.isnan(v) for v in m)
    assert all(math.isnan(v) for v in compute_errors(np.zeros((2, 2)), np.ones((2, 2))))


@pytest.mark.parametrize("median_scaling", [False, True])
def test_batch_errors_matches_compute_errors(median_scaling: bool) -> None:
    rng = np.random.default_rng(0)
    n, h, w = 5, 6, 7
    gt = rng.uniform(0.5, 90.0, (n, h, w))
    gt[0, 0, :3] = [0.0, np.inf, np.nan]
    pred = gt * rng.uniform(0.5, 1.5, (n, h, w))
    pred[1, 2, :2] = [0.0, 500.0]  # exercises both clips
    valid = rng.random((n, h, w)) > 0.3
    valid[3] = False  # a frame without ground truth gives a NaN row
    out = batch_errors(gt, pred, valid, median_scaling=median_scaling)
    assert out.shape == (n, len(METRIC_NAMES))
    assert out.dtype == np.float64
    expected = np.array(
        [compute_errors(gt[i], pred[i], valid[i], median_scaling=median_scaling) for i in range(n)]
    )
    assert np.isnan(out[3]).all()
    np.testing.assert_allclose(out, expected, rtol=1e-10, atol=1e-12, equal_nan=True)


def test_batch_errors_without_valid_and_float32_input() -> None:
    rng = np.random.default_rng(1)
    gt = rng.uniform(1.0, 60.0, (2, 4, 4)).astype(np.float32)
    pred = (gt * 1.1).astype(np.float32)
    out = batch_errors(gt, pred)
    expected = np.array([compute_errors(gt[i], pred[i]) for i in range(2)])
    np.testing.assert_allclose(out, expected, rtol=1e-10)
    assert out[:, 0] == pytest.approx([0.1 / 1.0] * 2, rel=1e-5)  # abs_rel of a 10 % bias


def test_batch_errors_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError, match="shape"):
        batch_errors(np.ones((4, 4)), np.ones((4, 4)))


@pytest.mark.parametrize(
    ("shifted", "clear", "expected"),
    [
        ([3.0, 4.0, 5.0], [0.0, 1.0, 2.0], 1.0),  # separable
        ([0.0, 1.0], [2.0, 3.0, 4.0], 0.0),  # reversed
        ([1.0, 1.0], [1.0, 1.0, 1.0], 0.5),  # all tied
        ([1.0, 3.0], [2.0, 2.0], 0.5),
        ([2.0, 3.0], [1.0, 2.0], 3.5 / 4),  # one tie counts ½
    ],
)
def test_auroc_cases(shifted: list[float], clear: list[float], expected: float) -> None:
    assert auroc(np.array(shifted), np.array(clear)) == pytest.approx(expected)


def test_auroc_matches_pairwise_count() -> None:
    rng = np.random.default_rng(2)
    shifted = rng.integers(0, 6, 40).astype(float)  # small integers force many ties
    clear = rng.integers(0, 5, 30).astype(float)
    diff = shifted[:, None] - clear[None, :]
    expected = ((diff > 0).sum() + 0.5 * (diff == 0).sum()) / diff.size
    assert auroc(shifted, clear) == pytest.approx(expected)


def test_auroc_empty_and_nan() -> None:
    assert math.isnan(auroc(np.array([]), np.array([1.0])))
    with pytest.raises(ValueError, match="NaN"):
        auroc(np.array([np.nan]), np.array([1.0]))
