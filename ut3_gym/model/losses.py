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
import torch.nn.functional as F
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


# --------------------------------------------------------------------------------------------
# Photometric (view-synthesis) losses
# --------------------------------------------------------------------------------------------


class WindowStats(NamedTuple):
    """Local 3 × 3 statistics of one image, as :func:`ssim` uses them (see :func:`window_stats`)."""

    padded: Tensor
    """[B, C, H + 2, W + 2] the image, reflection-padded by one pixel."""
    mu: Tensor
    """[B, C, H, W] local mean."""
    var: Tensor
    """[B, C, H, W] local variance."""


def window_stats(y: Tensor) -> WindowStats:
    """The part of :func:`ssim` that depends on its second image only.

    TTT compares many warped images against one target frame; computing these once per frame
    instead of once per step gives bitwise the same SSIM.

    Args:
        y: [B, C, H, W] image in [0, 1].
    """
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_y = F.avg_pool2d(y, 3, 1)
    return WindowStats(y, mu_y, F.avg_pool2d(y * y, 3, 1) - mu_y * mu_y)


def ssim(x: Tensor, y: Tensor, y_stats: WindowStats | None = None) -> Tensor:
    """SSIM dissimilarity ``clamp((1 − SSIM)/2, 0, 1)`` over 3 × 3 windows (monodepth2's form).

    Inputs are reflection-padded by one pixel and local statistics use a 3 × 3 average pool.

    Args:
        x: [B, C, H, W] image in [0, 1].
        y: [B, C, H, W] image in [0, 1].
        y_stats: ``window_stats(y)`` if already known (saves three of five poolings).

    Returns:
        [B, C, H, W] dissimilarity in [0, 1] (0 where the images agree).
    """
    y_pad, mu_y, sigma_y = y_stats if y_stats is not None else window_stats(y)
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    mu_x = F.avg_pool2d(x, 3, 1)
    sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x * mu_x
    sigma_xy = F.avg_pool2d(x * y_pad, 3, 1) - mu_x * mu_y
    numerator = (2.0 * mu_x * mu_y + SSIM_C1) * (2.0 * sigma_xy + SSIM_C2)
    denominator = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
    return torch.clamp((1.0 - numerator / denominator) / 2.0, 0.0, 1.0)


def photometric_error(
    pred: Tensor, target: Tensor, alpha: float = 0.85, target_stats: WindowStats | None = None
) -> Tensor:
    """Per-pixel photometric error ``α·SSIM-term + (1 − α)·L1``, each averaged over channels.

    Args:
        pred: [B, 3, H, W] synthesised image in [0, 1].
        target: [B, 3, H, W] target image in [0, 1].
        alpha: Weight of the SSIM term (monodepth2 uses 0.85).
        target_stats: ``window_stats(target)`` if already known.

    Returns:
        [B, 1, H, W] error.
    """
    l1 = (pred - target).abs().mean(dim=1, keepdim=True)  # [B, 1, H, W]
    ssim_term = ssim(pred, target, target_stats).mean(dim=1, keepdim=True)  # [B, 1, H, W]
    return alpha * ssim_term + (1.0 - alpha) * l1


def pixel_grid(height: int, width: int, device: torch.device | None = None) -> Tensor:
    """Homogeneous pixel coordinates ``(u, v, 1)`` in row-major order.

    Args:
        height: [px] Image height H.
        width: [px] Image width W.
        device: Device of the result.

    Returns:
        [3, H·W] float32, u = column index, v = row index.
    """
    v, u = torch.meshgrid(
        torch.arange(height, dtype=torch.float32, device=device),
        torch.arange(width, dtype=torch.float32, device=device),
        indexing="ij",
    )
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)])


def backproject(
    depth: Tensor, inv_K: Tensor | None = None, *, rays: Tensor | None = None
) -> Tensor:
    """Lift every pixel to a 3-D point in its camera's coordinates, ``X = z · K⁻¹ (u, v, 1)ᵀ``.

    Args:
        depth: [B, 1, H, W] z-depth [m].
        inv_K: [B, 3, 3] inverse intrinsics [1/px] (needed unless ``rays`` is given).
        rays: [B, 3, H·W] ``inv_K @ pixel_grid(H, W)`` if already known.

    Returns:
        points: [B, 3, H·W] camera-frame points [m], row-major pixel order.
    """
    b, _, h, w = depth.shape
    if rays is None:
        if inv_K is None:
            raise ValueError("backproject needs inv_K or rays")
        pix = pixel_grid(h, w, device=depth.device).to(depth.dtype)  # [3, H·W]
        rays = inv_K @ pix  # [B, 3, H·W]
    return rays * depth.reshape(b, 1, h * w)


def project(points: Tensor, K: Tensor, T: Tensor, height: int, width: int) -> Tensor:
    """Transform points by ``T`` and project them with ``K`` to a ``grid_sample`` grid.

    Pixel index u maps to ``2u/(W − 1) − 1`` (and v likewise), the ``align_corners=True``
    convention. Points at or behind the camera are pushed to z = 1e-6, which sends them far
    outside the image (where border padding applies) rather than mirroring them.

    Args:
        points: [B, 3, N] points [m] in the frame that ``T`` maps from, N = H·W.
        K: [B, 3, 3] intrinsics [px] of the camera that ``T`` maps to.
        T: [B, 4, 4] rigid transform into that camera's coordinates.
        height: [px] Height H of the grid (and of the image it indexes).
        width: [px] Width W of the grid.

    Returns:
        grid: [B, H, W, 2] normalised (x = u, y = v) sampling coordinates.
    """
    b = points.shape[0]
    cam = T[:, :3, :3] @ points + T[:, :3, 3:]  # [B, 3, N]
    pix = K @ cam  # [B, 3, N]
    uv = pix[:, :2] / pix[:, 2:].clamp_min(1e-6)  # [B, 2, N]
    scale = torch.tensor([2.0 / (width - 1), 2.0 / (height - 1)], dtype=uv.dtype, device=uv.device)
    grid = uv * scale.view(1, 2, 1) - 1.0
    return grid.reshape(b, 2, height, width).permute(0, 2, 3, 1)


def warp(
    src: Tensor, depth_tgt: Tensor, K: Tensor, T_tgt_to_src: Tensor, rays: Tensor | None = None
) -> Tensor:
    """Synthesise the target view by sampling the source image at reprojected target pixels.

    Args:
        src: [B, 3, H, W] source image.
        depth_tgt: [B, 1, H, W] target z-depth [m].
        K: [B, 3, 3] intrinsics [px], shared by both views.
        T_tgt_to_src: [B, 4, 4] maps target-camera points to source-camera points; with
            camera-to-world poses it is ``inv(P_src) @ P_tgt``.
        rays: [B, 3, H·W] back-projection rays ``K⁻¹ (u, v, 1)ᵀ`` if already known.

    Returns:
        [B, 3, H, W] warped source (bilinear, border padding, ``align_corners=True``).
    """
    _, _, h, w = depth_tgt.shape
    if rays is None:
        points = backproject(depth_tgt, torch.linalg.inv(K))  # [B, 3, H·W]
    else:
        points = backproject(depth_tgt, rays=rays)
    grid = project(points, K, T_tgt_to_src, h, w)  # [B, H, W, 2]
    return F.grid_sample(src, grid, mode="bilinear", padding_mode="border", align_corners=True)


class PhotoPair(NamedTuple):
    """The depth-independent part of :func:`photometric_loss` for one (target, source) pair.

    TTT takes k steps on one frame pair; these terms do not change between steps, and
    computing them once gives bitwise the same loss (:func:`prepare_photometric`).
    """

    target_stats: WindowStats
    """SSIM window statistics of the target."""
    identity: Tensor
    """[B, 1, H, W] error of the unwarped source plus the tie-break (auto-mask threshold)."""
    rays: Tensor
    """[B, 3, H·W] back-projection rays ``K⁻¹ (u, v, 1)ᵀ``."""


def prepare_photometric(target: Tensor, source: Tensor, K: Tensor) -> PhotoPair:
    """Precompute the terms of :func:`photometric_loss` that do not depend on depth.

    Args:
        target: [B, 3, H, W] target image in [0, 1].
        source: [B, 3, H, W] source image in [0, 1].
        K: [B, 3, 3] intrinsics [px].
    """
    with torch.no_grad():
        stats = window_stats(target)
        identity = photometric_error(source, target, target_stats=stats) + IDENTITY_TIE_BREAK
        h, w = target.shape[2:]
        rays = torch.linalg.inv(K) @ pixel_grid(h, w, device=target.device).to(target.dtype)
    return PhotoPair(stats, identity, rays)


def photometric_loss(
    target: Tensor,
    source: Tensor,
    depth: Tensor,
    K: Tensor,
    T_tgt_to_src: Tensor,
    automask: bool = True,
    pair: PhotoPair | None = None,
) -> PhotoLoss:
    """Monodepth2 view-synthesis loss with per-pixel auto-masking against the unwarped source.

    With ``automask``, each pixel takes ``min(reprojection, identity + 1e-5)``, where identity is
    the error of the unwarped source: pixels that do not move (static camera, objects moving with
    it, textureless regions) then stop pulling the depth. The constant tie-break replaces
    monodepth2's random noise so the result is deterministic.

    Args:
        target: [B, 3, H, W] target image in [0, 1].
        source: [B, 3, H, W] source image in [0, 1].
        depth: [B, 1, H, W] predicted target depth [m].
        K: [B, 3, 3] intrinsics [px].
        T_tgt_to_src: [B, 4, 4] target-to-source camera transform (see :func:`warp`).
        automask: Apply the auto-mask; if False the loss is the mean reprojection error.
        pair: ``prepare_photometric(target, source, K)`` if already known (same result).

    Returns:
        :class:`PhotoLoss` (scalar loss, reprojection error map, auto-mask).
    """
    if pair is None:
        pair = prepare_photometric(target, source, K)
    warped = warp(source, depth, K, T_tgt_to_src, pair.rays)
    reprojection = photometric_error(warped, target, target_stats=pair.target_stats)
    if not automask:
        return PhotoLoss(reprojection.mean(), reprojection, torch.ones_like(reprojection))
    identity = pair.identity  # [B, 1, H, W]
    chosen = torch.minimum(reprojection, identity)
    mask = (reprojection < identity).to(reprojection.dtype)
    return PhotoLoss(chosen.mean(), reprojection, mask)


def edge_weights(img: Tensor) -> tuple[Tensor, Tensor]:
    """Edge-aware smoothness weights ``exp(−|∂x I|)`` [B, 1, H, W−1], ``exp(−|∂y I|)``
    [B, 1, H−1, W] of an image (channel-averaged gradients); see :func:`smoothness_loss`."""
    grad_img_x = (img[..., :, :-1] - img[..., :, 1:]).abs().mean(dim=1, keepdim=True)
    grad_img_y = (img[..., :-1, :] - img[..., 1:, :]).abs().mean(dim=1, keepdim=True)
    return torch.exp(-grad_img_x), torch.exp(-grad_img_y)


def smoothness_loss(
    disp: Tensor, img: Tensor, weights: tuple[Tensor, Tensor] | None = None
) -> Tensor:
    """Edge-aware first-order smoothness of mean-normalised disparity (monodepth2).

    ``mean |∂x d*|·exp(−|∂x I|) + mean |∂y d*|·exp(−|∂y I|)`` with ``d* = d / mean(d)`` per
    image; normalising stops the loss from simply shrinking the disparity.

    Args:
        disp: [B, 1, H, W] disparity (> 0).
        img: [B, 3, H, W] image in [0, 1] whose edges allow disparity edges.
        weights: ``edge_weights(img)`` if already known (same result).

    Returns:
        Scalar loss.
    """
    weight_x, weight_y = weights if weights is not None else edge_weights(img)
    disp = disp / (disp.mean(dim=(2, 3), keepdim=True) + 1e-7)
    grad_disp_x = (disp[..., :, :-1] - disp[..., :, 1:]).abs()  # [B, 1, H, W-1]
    grad_disp_y = (disp[..., :-1, :] - disp[..., 1:, :]).abs()  # [B, 1, H-1, W]
    return (grad_disp_x * weight_x).mean() + (grad_disp_y * weight_y).mean()
