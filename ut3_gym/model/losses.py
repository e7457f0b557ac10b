"""Pure loss and geometry functions for UT³ test-time training and supervised depth training.

Everything here is stateless and differentiable where that makes sense. Tensors are float32
unless noted; images are ``[B, 3, H, W]`` in [0, 1], depth is z-depth in metres ``[B, 1, H, W]``.

Geometry conventions: pixel coordinates are integer indices (u column, v row), intrinsics ``K``
are in pixels, cameras use OpenCV axes (x right, y down, z forward). ``T_tgt_to_src`` maps a 3-D
point in target-camera coordinates to source-camera coordinates; with camera-to-world poses
``P_tgt`` and ``P_src`` it is ``inv(P_src) @ P_tgt``.

References: UT³ (uncertainty-aware test-time training, eq. 5 for the self-supervised loss),
monodepth2 (Godard et al. 2019: disparity scaling, SSIM, auto-masking, smoothness), MAE (He et al.
2022: per-patch normalized targets), BTS (Lee et al. 2019: scale-invariant log loss).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

MASK_FILL = 0.5
"""Gray level that replaces masked pixels (the mid-point of the [0, 1] image range)."""
SSIM_C1 = 0.01**2
"""SSIM stabiliser for the luminance term, (K1·L)² with K1 = 0.01 and L = 1."""
SSIM_C2 = 0.03**2
"""SSIM stabiliser for the contrast/structure term, (K2·L)² with K2 = 0.03 and L = 1."""
IDENTITY_TIE_BREAK = 1e-5
"""Added to the identity (unwarped) error so that exact ties prefer the warped source.

monodepth2 adds random noise of this size; a constant keeps the loss deterministic.
"""


class ScaledDepth(NamedTuple):
    """Output of :func:`disp_to_depth`."""

    scaled_disp: Tensor
    """Disparity [1/m] in [1/max_depth, 1/min_depth], same shape as the input."""
    depth: Tensor
    """Depth [m] in [min_depth, max_depth], same shape as the input."""


class PhotoLoss(NamedTuple):
    """Output of :func:`photometric_loss`."""

    loss: Tensor
    """Scalar: mean over pixels of the (auto-masked) photometric error."""
    reprojection: Tensor
    """[B, 1, H, W] photometric error of the warped source against the target."""
    automask: Tensor
    """[B, 1, H, W] float, 1 where the warped source beat the unwarped one (pixel is used)."""


# --------------------------------------------------------------------------------------------
# Depth parameterisation
# --------------------------------------------------------------------------------------------


def disp_to_depth(disp: Tensor, min_depth: float, max_depth: float) -> ScaledDepth:
    """Map a sigmoid disparity to metric depth (monodepth2's ``disp_to_depth``).

    ``scaled_disp = 1/max_depth + (1/min_depth − 1/max_depth)·disp`` and ``depth = 1/scaled_disp``.

    Args:
        disp: Sigmoid output in [0, 1], any shape (usually [B, 1, H, W]).
        min_depth: [m] Depth at ``disp = 1``.
        max_depth: [m] Depth at ``disp = 0``.

    Returns:
        :class:`ScaledDepth` with tensors shaped like ``disp``.
    """
    min_disp = 1.0 / max_depth
    max_disp = 1.0 / min_depth
    scaled_disp = min_disp + (max_disp - min_disp) * disp
    return ScaledDepth(scaled_disp=scaled_disp, depth=1.0 / scaled_disp)


# --------------------------------------------------------------------------------------------
# Masking and the self-supervised (S) task
# --------------------------------------------------------------------------------------------


def _patch_grid(height: int, width: int, patch: int) -> tuple[int, int]:
    """Number of patch rows and columns, after checking that ``patch`` tiles the image."""
    if patch < 1 or height % patch or width % patch:
        raise ValueError(
            f"image size {height}x{width} is not a multiple of the patch size {patch}; "
            "choose a patch size that divides both H and W"
        )
    return height // patch, width // patch


def random_patch_mask(
    batch: int,
    height: int,
    width: int,
    ratio: float,
    patch: int,
    generator: torch.Generator,
) -> Tensor:
    """Random square-patch mask with exactly ``round(ratio · n_patches)`` patches per image.

    The image is tiled by non-overlapping ``patch`` × ``patch`` squares (MAE-style random
    masking, used by UT³ for the self-supervised head). Each image draws its own patches.

    Args:
        batch: Number of images B.
        height: [px] Image height H, a multiple of ``patch``.
        width: [px] Image width W, a multiple of ``patch``.
        ratio: Fraction of patches to mask, in [0, 1]; the count uses Python's ``round``.
        patch: [px] Side of a square patch.
        generator: Source of randomness; the mask is a deterministic function of its state and
            is created on its device.

    Returns:
        mask: [B, 1, H, W] float32, 1 on masked pixels and 0 on visible ones.
    """
    if not 0.0 <= ratio <= 1.0:
        raise ValueError(f"ratio must lie in [0, 1], got {ratio}")
    rows, cols = _patch_grid(height, width, patch)
    n_patches = rows * cols
    n_masked = round(ratio * n_patches)
    scores = torch.rand(batch, n_patches, generator=generator, device=generator.device)
    # The rank of an i.i.d. uniform score is a uniform random permutation of the patches.
    ranks = scores.argsort(dim=1).argsort(dim=1)  # [B, n_patches]
    patch_mask = (ranks < n_masked).float().view(batch, 1, rows, cols)
    return patch_mask.repeat_interleave(patch, dim=2).repeat_interleave(patch, dim=3)


def apply_mask(x: Tensor, mask: Tensor, fill: float = MASK_FILL) -> Tensor:
    """Replace masked pixels by a constant gray.

    Args:
        x: [B, 3, H, W] image in [0, 1].
        mask: [B, 1, H, W] float, 1 = masked (see :func:`random_patch_mask`).
        fill: Value written into masked pixels (default 0.5, mid-gray).

    Returns:
        [B, 3, H, W] masked image.
    """
    return x * (1.0 - mask) + fill * mask


def patch_normalize(x: Tensor, patch: int, eps: float = 1e-6) -> Tensor:
    """Per-patch, per-channel standardised image (MAE's ``norm_pix_loss`` target).

    Each non-overlapping ``patch`` × ``patch`` square of each channel becomes
    ``(x − mean) / sqrt(var + eps)``. Unlike MAE, statistics are per channel and the variance is
    the population (biased) one, so a textured patch has exactly zero mean and unit variance.

    Args:
        x: [B, C, H, W] image; H and W must be multiples of ``patch``.
        patch: [px] Side of a normalisation patch.
        eps: Variance floor that keeps flat patches finite (they map to zero).

    Returns:
        [B, C, H, W] normalised image.
    """
    b, c, h, w = x.shape
    rows, cols = _patch_grid(h, w, patch)
    tiles = x.reshape(b, c, rows, patch, cols, patch)
    mean = tiles.mean(dim=(3, 5), keepdim=True)  # [B, C, rows, 1, cols, 1]
    var = tiles.var(dim=(3, 5), keepdim=True, unbiased=False)
    return ((tiles - mean) / torch.sqrt(var + eps)).reshape(b, c, h, w)


def _masked_mean(values: Tensor, weight: Tensor) -> Tensor:
    """Weighted mean of ``values`` ([B, C, H, W]) with ``weight`` broadcast over channels.

    Returns 0 (still attached to the graph) when the weight sums to zero.
    """
    weight = weight.expand_as(values)
    return (values * weight).sum() / weight.sum().clamp_min(1.0)


def gaussian_nll(mu: Tensor, sigma: Tensor, target: Tensor) -> Tensor:
    """Per-element heteroscedastic Gaussian NLL without the constant (UT³ eq. 5).

    ``|μ − x|² / (2σ²) + ½·ln σ²``.

    Args:
        mu: Predicted mean, any shape.
        sigma: Predicted standard deviation (> 0), same shape as ``mu``.
        target: Target x, same shape as ``mu``.

    Returns:
        Element-wise loss, same shape as ``mu``.
    """
    return (mu - target).square() / (2.0 * sigma.square()) + torch.log(sigma)


def uss_loss(mu: Tensor, sigma: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Uncertainty-aware self-supervised loss L_uss of UT³ (eq. 5) over the masked pixels.

    Args:
        mu: [B, 3, H, W] reconstructed mean from the S head.
        sigma: [B, 3, H, W] reconstructed standard deviation (> 0).
        target: [B, 3, H, W] reconstruction target (raw image or :func:`patch_normalize` of it).
        mask: [B, 1, H, W] float, 1 on masked pixels; only those contribute.

    Returns:
        Scalar mean of :func:`gaussian_nll` over masked pixels and the 3 channels (0 if no pixel
        is masked).
    """
    return _masked_mean(gaussian_nll(mu, sigma, target), mask)


def entropy_map(sigma: Tensor) -> Tensor:
    """Per-pixel differential entropy of the S head's Gaussian, ½·ln(2πe·σ²), channel-averaged.

    This is UT³'s uncertainty score: high entropy flags pixels (and frames) out of distribution.

    Args:
        sigma: [B, 3, H, W] predicted standard deviation (> 0).

    Returns:
        [B, H, W] entropy in nats.
    """
    return (0.5 * math.log(2.0 * math.pi * math.e) + torch.log(sigma)).mean(dim=1)


# --------------------------------------------------------------------------------------------
# Supervised depth losses
# --------------------------------------------------------------------------------------------


def _log_ratio(pred: Tensor, gt: Tensor, valid: Tensor) -> Tensor:
    """ln(pred) − ln(gt) on valid pixels, flattened to [N_valid].

    ``gt`` and ``valid`` may drop the channel axis ([B, H, W]); they are reshaped to ``pred``'s.
    """
    gt = gt.reshape(pred.shape)
    valid = valid.reshape(pred.shape).bool()
    return torch.log(pred[valid]) - torch.log(gt[valid])


def silog_loss(
    pred_depth: Tensor, gt_depth: Tensor, valid: Tensor, variance_focus: float = 0.85
) -> Tensor:
    """Scale-invariant log loss (Eigen et al. 2014, in BTS's form).

    ``sqrt(mean(d²) − λ·mean(d)²)`` with ``d = ln pred − ln gt`` over all valid pixels of the
    batch and λ = ``variance_focus``. BTS multiplies this by 10; here it is left unscaled.

    Args:
        pred_depth: [B, 1, H, W] predicted depth [m] (> 0).
        gt_depth: [B, 1, H, W] (or [B, H, W]) ground-truth depth [m] (> 0 where valid).
        valid: [B, 1, H, W] (or [B, H, W]) bool mask of pixels with ground truth.
        variance_focus: λ in [0, 1]; 1 is fully scale invariant, 0 is a log-RMSE.

    Returns:
        Scalar loss (0, still attached to the graph, when no pixel is valid).
    """
    d = _log_ratio(pred_depth, gt_depth, valid)
    if d.numel() == 0:
        return pred_depth.sum() * 0.0
    # The clamp only guards round-off (the value is ≥ 0 for λ ≤ 1) and the sqrt's gradient at 0.
    return torch.sqrt((d.square().mean() - variance_focus * d.mean().square()).clamp_min(1e-12))


def log_l1_loss(pred: Tensor, gt: Tensor, valid: Tensor) -> Tensor:
    """Mean absolute log-depth error ``mean |ln pred − ln gt|`` over valid pixels.

    Args:
        pred: [B, 1, H, W] predicted depth [m] (> 0).
        gt: [B, 1, H, W] (or [B, H, W]) ground-truth depth [m] (> 0 where valid).
        valid: [B, 1, H, W] (or [B, H, W]) bool mask of pixels with ground truth.

    Returns:
        Scalar loss (0, still attached to the graph, when no pixel is valid).
    """
    d = _log_ratio(pred, gt, valid)
    if d.numel() == 0:
        return pred.sum() * 0.0
    return d.abs().mean()
