"""Photometric (view-synthesis) losses for UT³'s self-supervised test-time training: SSIM,
back-projection and warping between two frames, the auto-masked photometric loss and
edge-aware smoothness (monodepth2, Godard et al. 2019).

Conventions as in :mod:`ut3_gym.model.losses`: images ``[B, 3, H, W]`` in [0, 1], z-depth in
metres, intrinsics in pixels, OpenCV camera axes; ``T_tgt_to_src`` maps target-camera points
to source-camera coordinates.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from ut3_gym.model.losses import IDENTITY_TIE_BREAK, SSIM_C1, SSIM_C2, PhotoLoss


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
    if not bool(torch.isfinite(grid).all()):  # torch's grid_sample backward crashes on these
        raise FloatingPointError(
            "the reprojection grid is not finite: the depth or the pose it warps by holds NaN "
            "or ±inf"
        )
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
