"""Depth-estimation metrics (monodepth2's seven) and a dependency-free one-sided AUROC.

Depth arrays are z-depth in metres. A pixel is evaluated when it is valid and its ground truth
lies strictly inside (``min_depth``, ``max_depth``); predictions are (optionally median-scaled
and then) clipped to [``min_depth``, ``max_depth``], exactly as in monodepth2's evaluation.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, NamedTuple

import numpy as np

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.schema import BOUNDS, whole

MIN_DEPTH = 1e-3
"""[m] The default ``min_depth``: ground truth must exceed it; predictions are clipped to it."""
MAX_DEPTH = 80.0
"""[m] The default ``max_depth`` (monodepth2's KITTI cap)."""
ABS_REL_MAX = MAX_DEPTH / MIN_DEPTH
"""The largest abs_rel the default clipping allows (|gt − pred| / gt with both in
(``MIN_DEPTH``, ``MAX_DEPTH``]): a stored metric above it was never computed."""

METRIC_NAMES: tuple[str, ...] = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
"""Column order of :class:`DepthMetrics` and of :func:`batch_errors`' output."""


class DepthMetrics(NamedTuple):
    """Monodepth2's depth metrics of one frame (lower is better for errors, higher for a1..a3)."""

    abs_rel: float
    """mean(|gt − pred| / gt), unitless."""
    sq_rel: float
    """mean((gt − pred)² / gt) [m]."""
    rmse: float
    """sqrt(mean((gt − pred)²)) [m]."""
    rmse_log: float
    """sqrt(mean((ln gt − ln pred)²)), unitless."""
    a1: float
    """Fraction of pixels with max(gt/pred, pred/gt) < 1.25."""
    a2: float
    """Fraction with the ratio < 1.25²."""
    a3: float
    """Fraction with the ratio < 1.25³."""


def _eval_mask(gt: np.ndarray, valid: Any, min_depth: float, max_depth: float) -> np.ndarray:
    """Pixels that count: valid and min_depth < gt < max_depth (NaN and inf fail the test)."""
    mask = (gt > min_depth) & (gt < max_depth)
    if valid is not None:
        mask &= np.asarray(valid, dtype=bool)
    return mask


def _check_inputs(gt: np.ndarray, pred: Any, valid: Any, lo: Any, hi: Any, name: str) -> None:
    """Raise ``ValueError`` unless ``pred`` (None: no prediction) and ``valid`` have ``gt``'s
    shape, ``valid`` is None or bool and 0 < ``lo`` < ``hi`` < ∞ [m] are real numbers (numpy
    would broadcast a mismatch into a wrong number; a bound of 0 had given rmse_log = inf)."""
    shapes = [gt.shape] + [np.shape(a) for a in (pred, valid) if a is not None]
    if len(set(shapes)) > 1:
        what = "gt and valid" if pred is None else "gt, pred and valid"
        raise ValueError(f"{name}: {what} must have one shape, got {shapes}")
    finite = all(
        (isinstance(v, float | np.floating) or whole(v)) and math.isfinite(v) for v in (lo, hi)
    )
    if not (finite and 0 < lo < hi):
        raise ValueError(
            f"{name}: min_depth = {lo!r}, max_depth = {hi!r}; valid: 0 < min_depth < max_depth [m]"
        )
    if valid is not None and np.asarray(valid).dtype != np.bool_:
        raise ValueError(f"{name}: valid is {np.asarray(valid).dtype}; valid: a bool mask")


def _real(gt: Any, pred: Any, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``gt`` and ``pred`` as float64 when they hold real numbers (a complex prediction had
    lost its imaginary part silently, a bool one been read as 1 m); ``ValueError`` if not."""
    for label, a in (("gt", gt), ("pred", pred)):
        if np.asarray(a).dtype.kind not in "iuf":
            raise ValueError(f"{name}: {label} is {np.asarray(a).dtype}; valid: real depths [m]")
    return np.asarray(gt, dtype=np.float64), np.asarray(pred, dtype=np.float64)


def _check_pred(pred: np.ndarray, mask: np.ndarray, name: str) -> None:
    """Raise ``ValueError`` when ``pred`` is NaN on an evaluated pixel: its metrics would be
    NaN, which reads as "no ground truth" (any other value is clipped, as in monodepth2)."""
    n = int(np.isnan(pred[mask]).sum())
    if n:
        raise ValueError(
            f"{name}: {n} predicted depths on evaluated pixels are NaN; a prediction is a "
            "depth [m] (values outside [min_depth, max_depth] are clipped)"
        )


@checked
def compute_errors(
    gt: np.ndarray,
    pred: np.ndarray,
    valid: np.ndarray | None = None,
    median_scaling: bool = False,
    min_depth: float = MIN_DEPTH,
    max_depth: float = MAX_DEPTH,
) -> DepthMetrics:
    """Monodepth2's ``compute_errors`` on one frame, with its evaluation masking and clipping.

    Args:
        gt: [H, W] ground-truth depth [m] (any shape works; ``pred`` and ``valid`` must match).
        pred: [H, W] predicted depth [m].
        valid: [H, W] bool mask of pixels with ground truth; None means all pixels.
        median_scaling: Multiply ``pred`` by median(gt) / median(pred) over the evaluated pixels
            first (for scale-ambiguous predictions).
        min_depth: [m] Lower ground-truth bound and prediction clip.
        max_depth: [m] Upper ground-truth bound and prediction clip.

    Returns:
        :class:`DepthMetrics` as Python floats; every field is NaN when no pixel is evaluated.
    """
    gt, pred = _real(gt, pred, "compute_errors")
    _check_inputs(gt, pred, valid, min_depth, max_depth, "compute_errors")
    mask = _eval_mask(gt, valid, min_depth, max_depth)
    _check_pred(pred, mask, "compute_errors")
    if not mask.any():
        return DepthMetrics(*([float("nan")] * len(METRIC_NAMES)))
    gt, pred = gt[mask], pred[mask]
    if median_scaling:
        if not np.median(pred) > 0:  # the scale would be inf or NaN
            raise ValueError("compute_errors: median_scaling needs a median prediction > 0 [m]")
        pred = pred * (np.median(gt) / np.median(pred))
    pred = np.clip(pred, min_depth, max_depth)

    thresh = np.maximum(gt / pred, pred / gt)
    a1 = (thresh < 1.25).mean()
    a2 = (thresh < 1.25**2).mean()
    a3 = (thresh < 1.25**3).mean()
    rmse = np.sqrt(((gt - pred) ** 2).mean())
    rmse_log = np.sqrt(((np.log(gt) - np.log(pred)) ** 2).mean())
    abs_rel = np.mean(np.abs(gt - pred) / gt)
    sq_rel = np.mean(((gt - pred) ** 2) / gt)
    return DepthMetrics(*(float(v) for v in (abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3)))


@checked
def batch_errors(
    gt: np.ndarray,
    pred: np.ndarray,
    valid: np.ndarray | None = None,
    median_scaling: bool = False,
    min_depth: float = MIN_DEPTH,
    max_depth: float = MAX_DEPTH,
) -> np.ndarray:
    """Vectorised :func:`compute_errors` for a batch of frames (one row per frame).

    Args:
        gt: [N, H, W] ground-truth depth [m].
        pred: [N, H, W] predicted depth [m].
        valid: [N, H, W] bool mask of pixels with ground truth; None means all pixels.
        median_scaling: Per-frame median scaling, as in :func:`compute_errors`.
        min_depth: [m] Lower ground-truth bound and prediction clip.
        max_depth: [m] Upper ground-truth bound and prediction clip.

    Returns:
        [N, 7] float64 in :data:`METRIC_NAMES` order; rows of frames without an evaluated pixel
        are NaN.
    """
    pred = _real(gt, pred, "batch_errors")[1]
    gt, mask = _truth(gt, valid, min_depth, max_depth, "batch_errors", pred)
    _check_pred(pred, mask, "batch_errors")
    if median_scaling:
        with warnings.catch_warnings():
            # Frames without an evaluated pixel give an all-NaN slice; their rows become NaN.
            warnings.simplefilter("ignore", RuntimeWarning)
            med_gt = np.nanmedian(np.where(mask, gt, np.nan), axis=(1, 2))
            med_pred = np.nanmedian(np.where(mask, pred, np.nan), axis=(1, 2))
        bad = np.flatnonzero(mask.any(axis=(1, 2)) & ~(med_pred > 0))  # as compute_errors
        if bad.size:  # −pred had scored as pred, 0·pred as a prediction
            raise ValueError(
                f"batch_errors: median_scaling needs a median prediction > 0 [m] on every "
                f"frame; frames {bad[:5].tolist()} have {med_pred[bad[:5]].tolist()}"
            )
        pred = pred * np.nan_to_num(med_gt / med_pred, nan=1.0)[:, None, None]
    return frame_errors(_frame_targets(gt, mask), pred, 0, min_depth, max_depth)


class FrameTargets(NamedTuple):
    """A batch's ground truth prepared once for :func:`frame_errors` ([T, H, W] float64 each,
    1 on unevaluated pixels so that every term is finite there)."""

    gt: np.ndarray
    inv_gt: np.ndarray
    log_gt: np.ndarray
    mask: np.ndarray
    """bool: the evaluated pixels."""
    n: np.ndarray
    """[T] evaluated pixels per frame."""


def _frame_targets(gt64: np.ndarray, mask: np.ndarray) -> FrameTargets:
    g = np.where(mask, gt64, 1.0)
    return FrameTargets(g, 1.0 / g, np.log(g), mask, mask.sum(axis=(1, 2)).astype(np.float64))


def _check_span(
    targets: Any, kind: type[Any], pred: Any, first: Any, lo: Any, hi: Any, name: str
) -> tuple[int, int]:
    """``(T, N)`` when ``targets`` is a ``kind``, ``pred`` real [N, H, W] of its [T, H, W]
    frames, frames ``first … first + N − 1`` in the stream and the depth bounds those of
    :func:`_check_inputs`; ``ValueError`` if not (by hand: these run per batch; a negative
    ``first`` had scored other frames silently, wrong targets been an ``AttributeError``)."""
    if not isinstance(targets, kind):
        raise ValueError(
            f"{name}: targets is a {type(targets).__name__}; valid: the {kind.__name__} of "
            f"{'frame' if kind is FrameTargets else 'lag'}_targets(gt, valid)"
        )
    (T, *frame), shape, kind_ = targets.gt.shape, np.shape(pred), np.asarray(pred).dtype.kind
    if kind_ not in "iuf" or len(shape) != 3 or list(shape[1:]) != frame:
        raise ValueError(
            f"{name}: pred is {np.asarray(pred).dtype} {list(shape)}; valid: real depths [m] "
            f"[N, H, W] with [H, W] = {frame}"
        )
    if not (whole(first) and first >= 0 and first + shape[0] <= T):
        raise ValueError(
            f"{name}: first = {first!r} for {shape[0]} frames; valid: an integer in "
            f"0 … {T - shape[0]} (the stream has {T} frames)"
        )
    _check_inputs(targets.gt, None, None, lo, hi, name)
    return T, shape[0]


def _truth(
    gt: Any, valid: Any, lo: Any, hi: Any, name: str, pred: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """``gt`` as float64 and its evaluation mask when ``gt`` is real [T, H, W] [m] and
    :func:`_check_inputs` passes (``valid``: None for all pixels); ``ValueError`` if not (a
    mask of another shape had been broadcast, a float one read as bool, None as no pixel)."""
    if np.asarray(gt).dtype.kind not in "iuf" or np.ndim(gt) != 3:
        raise ValueError(f"{name}: gt is {np.asarray(gt).dtype} of shape {list(np.shape(gt))}; "
                         "valid: real depths [m] of shape [T, H, W]")  # fmt: skip
    gt64 = np.asarray(gt, dtype=np.float64)
    _check_inputs(gt64, pred, valid, lo, hi, name)
    return gt64, _eval_mask(gt64, valid, lo, hi)


def frame_targets(
    gt: np.ndarray,
    valid: np.ndarray | None,
    min_depth: float = MIN_DEPTH,
    max_depth: float = MAX_DEPTH,
) -> FrameTargets:
    """Prepare ``gt`` [T, H, W] [m] and ``valid`` ([T, H, W] bool; None: all pixels) once for
    :func:`frame_errors` (a tabulator scores hundreds of weight states on the same frames)."""
    return _frame_targets(*_truth(gt, valid, min_depth, max_depth, "frame_targets"))


def frame_errors(
    targets: FrameTargets,
    pred: np.ndarray,
    first: int,
    min_depth: float = MIN_DEPTH,
    max_depth: float = MAX_DEPTH,
) -> np.ndarray:
    """The seven metrics of ``pred`` [N, H, W] [m] against frames ``first … first + N − 1`` of
    ``targets`` (:func:`frame_targets`): [N, 7] float64 in :data:`METRIC_NAMES` order (the
    kernel of :func:`batch_errors`, without median scaling); NaN rows where a frame has no
    evaluated pixel. ``ValueError`` unless ``pred`` is real of the frames' [H, W], ``first`` an
    integer in 0 … T − N, the depth bounds and ``pred`` those :func:`batch_errors` takes."""
    n = _check_span(targets, FrameTargets, pred, first, min_depth, max_depth, "frame_errors")[1]
    sl = slice(first, first + n)
    gt, inv_gt, mask = targets.gt[sl], targets.inv_gt[sl], targets.mask[sl]
    pred = np.where(mask, np.clip(np.asarray(pred, dtype=np.float64), min_depth, max_depth), 1.0)
    # One [N, 7] row of per-frame sums, a term at a time (a stacked [N, H, W, 7] array summed
    # over H and W is strided and was 2-3x slower).
    diff = gt - pred
    sq = diff * diff
    log_diff = targets.log_gt[sl] - np.log(pred)
    ratio = pred * inv_gt
    thresh = np.maximum(ratio, 1.0 / ratio)
    thresh[~mask] = np.inf
    sums = np.empty((len(gt), len(METRIC_NAMES)))
    sums[:, 0] = np.einsum("nhw,nhw->n", np.abs(diff), inv_gt)
    sums[:, 1] = np.einsum("nhw,nhw->n", sq, inv_gt)
    sums[:, 2] = sq.sum(axis=(1, 2))
    sums[:, 3] = np.einsum("nhw,nhw->n", log_diff, log_diff)
    for col, bound in ((4, 1.25), (5, 1.25**2), (6, 1.25**3)):
        sums[:, col] = np.count_nonzero(thresh < bound, axis=(1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = sums / targets.n[sl, None]
    out[:, 2:4] = np.sqrt(out[:, 2:4])
    nan = np.flatnonzero(np.isnan(out[:, 0]) & (targets.n[sl] > 0))  # no sum over H, W again
    if nan.size:  # a NaN row had read as "no ground truth"
        raise ValueError(
            f"frame_errors: pred is NaN on evaluated pixels of frames {(nan[:5] + first).tolist()}"
            "; a prediction is a depth [m] (values outside [min_depth, max_depth] are clipped)"
        )
    return out


STREAM_METRIC_NAMES = ("abs_rel", "a1")
"""Metrics a table holds for an output scored on later frames (the streaming protocol)."""
STREAM_METRIC_INDEX = tuple(METRIC_NAMES.index(m) for m in STREAM_METRIC_NAMES)
"""Their columns among :data:`METRIC_NAMES` (lag 0 is read from the seven metrics)."""


class LagTargets(NamedTuple):
    """A stream's ground truth prepared once for :func:`lagged_errors` ([T, H, W] each)."""

    inv_gt: np.ndarray
    """float32 1/gt on evaluated pixels, 0 elsewhere."""
    gt: np.ndarray
    """float32 gt on evaluated pixels, 0 elsewhere."""
    lo: np.ndarray
    """float32 gt/1.25 on evaluated pixels, +inf elsewhere (a1's lower bound)."""
    hi: np.ndarray
    """float32 1.25·gt on evaluated pixels, −inf elsewhere (a1's upper bound)."""
    n: np.ndarray
    """[T] evaluated pixels per frame."""


def lag_targets(
    gt: np.ndarray,
    valid: np.ndarray | None,
    min_depth: float = MIN_DEPTH,
    max_depth: float = MAX_DEPTH,
) -> LagTargets:
    """Prepare ``gt`` [T, H, W] [m] and ``valid`` ([T, H, W] bool; None: all pixels) for
    :func:`lagged_errors` (the evaluation mask of :func:`batch_errors`)."""
    gt64, mask = _truth(gt, valid, min_depth, max_depth, "lag_targets")
    g = np.where(mask, gt64, 0.0).astype(np.float32)
    with np.errstate(divide="ignore"):
        inv = np.where(mask, 1.0 / np.where(mask, gt64, 1.0), 0.0).astype(np.float32)
    lo = np.where(mask, gt64 / 1.25, np.inf).astype(np.float32)
    hi = np.where(mask, gt64 * 1.25, -np.inf).astype(np.float32)
    return LagTargets(inv, g, lo, hi, mask.sum(axis=(1, 2)).astype(np.float64))


def lagged_errors(
    targets: LagTargets,
    pred: np.ndarray,
    first: int,
    lag_max: int,
    min_depth: float = MIN_DEPTH,
    max_depth: float = MAX_DEPTH,
) -> np.ndarray:
    """Errors of predictions against the ground truth of *later* frames (the streaming
    protocol scores a depth map on the frames that arrive before the next one is out).

    Args:
        targets: the stream's ground truth (:func:`lag_targets`).
        pred: [N, H, W] predicted depth [m] of frames ``first … first + N − 1``.
        first: the frame of ``pred[0]``, an integer in 0 … T − N.
        lag_max: [frames] how many later frames each prediction is scored on (0 … 10 000).

    Returns [N, lag_max, 2] float64: abs_rel and a1 (:data:`STREAM_METRIC_NAMES`) of ``pred[r]``
    against frame ``first + r + l`` at ``[r, l − 1]``, l = 1 … lag_max, on that frame's
    evaluated pixels (as :func:`batch_errors`, with its depth bounds); NaN past the stream's
    end or where the frame has no evaluated pixel. A NaN in ``pred`` is a ``ValueError``."""
    T, n = _check_span(targets, LagTargets, pred, first, min_depth, max_depth, "lagged_errors")
    hi = int(BOUNDS["length"].hi)
    if not (whole(lag_max) and 0 <= lag_max <= hi):
        top = f"{hi:,}".replace(",", " ")
        raise ValueError(f"lagged_errors: lag_max = {lag_max!r}; valid: an integer in 0 … {top}")
    p = np.clip(np.asarray(pred, dtype=np.float32), min_depth, max_depth)
    if np.isnan(p).any():  # 0 · NaN: one NaN pixel makes every later frame's sums NaN
        raise ValueError("lagged_errors: pred holds NaN; a prediction is a depth [m]")
    out = np.full((n, lag_max, len(STREAM_METRIC_NAMES)), np.nan)
    for lag in range(1, lag_max + 1):
        m = min(n, T - first - lag)
        if m <= 0:
            break
        sl = slice(first + lag, first + lag + m)
        q = p[:m]
        abs_sum = (np.abs(targets.gt[sl] - q) * targets.inv_gt[sl]).sum(axis=(1, 2), dtype=float)
        a1_sum = ((q > targets.lo[sl]) & (q < targets.hi[sl])).sum(axis=(1, 2))
        with np.errstate(invalid="ignore", divide="ignore"):
            out[:m, lag - 1, 0] = abs_sum / targets.n[sl]
            out[:m, lag - 1, 1] = a1_sum / targets.n[sl]
    return out


def auroc(shifted_scores: np.ndarray, clear_scores: np.ndarray) -> float:
    """One-sided AUROC in [0, 1]: P(score of a shifted frame > score of a clear frame), ties
    counting ½ (the Mann–Whitney U statistic divided by n_shifted · n_clear: 1 means every
    shifted frame scores above every clear one, 0.5 chance, 0 the reverse). ``shifted_scores``
    [N_s] are scores (e.g. mean entropy) of frames under domain shift, ``clear_scores`` [N_c]
    of clear (in-distribution) frames; NaN if either set is empty, a ``ValueError`` if a score
    is NaN (its ordering would be undefined)."""
    for name, scores in (("shifted_scores", shifted_scores), ("clear_scores", clear_scores)):
        if np.asarray(scores).dtype.kind not in "iuf":
            raise ValueError(f"auroc: {name} are {np.asarray(scores).dtype}; valid: real numbers")
    shifted = np.asarray(shifted_scores, dtype=np.float64).ravel()
    clear = np.sort(np.asarray(clear_scores, dtype=np.float64).ravel())
    if np.isnan(shifted).any() or np.isnan(clear).any():
        raise ValueError("auroc scores must not be NaN")
    if shifted.size == 0 or clear.size == 0:
        return float("nan")
    below = np.searchsorted(clear, shifted, side="left")  # clear < s
    below_or_tied = np.searchsorted(clear, shifted, side="right")  # clear <= s
    u = below.sum() + 0.5 * (below_or_tied - below).sum()
    return float(u / (shifted.size * clear.size))
