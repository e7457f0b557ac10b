"""Loss and geometry functions of :mod:`ut3_gym.model.losses`."""

from __future__ import annotations

import math

import pytest
import torch

from ut3_gym.model.losses import (
    apply_mask,
    disp_to_depth,
    entropy_map,
    log_l1_loss,
    patch_normalize,
    random_patch_mask,
    silog_loss,
    uss_loss,
)
from ut3_gym.model.photometric import (
    backproject,
    edge_weights,
    photometric_error,
    photometric_loss,
    prepare_photometric,
    project,
    smoothness_loss,
    ssim,
    warp,
)

torch.set_num_threads(1)

H, W = 16, 32


def intrinsics(height: int = H, width: int = W, batch: int = 1) -> torch.Tensor:
    """The benchmark's K [B, 3, 3] for a height × width image."""
    k = torch.tensor(
        [[0.58 * width, 0.0, 0.5 * width], [0.0, 1.92 * height, 0.5 * height], [0.0, 0.0, 1.0]]
    )
    return k.expand(batch, 3, 3).clone()


def translation(x: float, y: float = 0.0, z: float = 0.0) -> torch.Tensor:
    """A [4, 4] pose that only translates."""
    t = torch.eye(4)
    t[:3, 3] = torch.tensor([x, y, z])
    return t


def texture(batch: int = 1, height: int = H, width: int = W, seed: int = 0) -> torch.Tensor:
    """A random RGB image [B, 3, H, W] in [0, 1]."""
    return torch.rand(batch, 3, height, width, generator=torch.Generator().manual_seed(seed))


# ------------------------------------------------------------------------------------------------
# disp_to_depth
# ------------------------------------------------------------------------------------------------


def test_disp_to_depth_bounds_and_monotonic() -> None:
    disp = torch.linspace(0.0, 1.0, 101)
    scaled, depth = disp_to_depth(disp, 0.1, 80.0)
    assert depth[0].item() == pytest.approx(80.0)
    assert depth[-1].item() == pytest.approx(0.1)
    assert scaled[0].item() == pytest.approx(1 / 80.0)
    assert scaled[-1].item() == pytest.approx(10.0)
    assert torch.all(depth[1:] < depth[:-1])
    torch.testing.assert_close(depth * scaled, torch.ones_like(depth))


# ------------------------------------------------------------------------------------------------
# Masking
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("ratio", [0.0, 0.25, 0.5, 0.75, 1.0])
def test_random_patch_mask_exact_ratio(ratio: float) -> None:
    mask = random_patch_mask(3, 16, 40, ratio, 8, torch.Generator().manual_seed(0))
    assert mask.shape == (3, 1, 16, 40)
    assert mask.dtype == torch.float32
    patches = mask[:, 0, ::8, ::8]  # [B, 2, 5] one sample per patch
    n_patches = 2 * 5
    assert torch.all(patches.sum(dim=(1, 2)) == round(ratio * n_patches))
    # Constant over each patch.
    torch.testing.assert_close(
        mask, patches[:, None].repeat_interleave(8, dim=2).repeat_interleave(8, dim=3)
    )


def test_random_patch_mask_deterministic() -> None:
    def draw(seed: int) -> torch.Tensor:
        return random_patch_mask(4, 64, 224, 0.5, 8, torch.Generator().manual_seed(seed))

    torch.testing.assert_close(draw(7), draw(7))
    assert not torch.equal(draw(7), draw(8))
    a = draw(7)
    assert not torch.equal(a[0], a[1])  # each image draws its own patches


def test_random_patch_mask_rejects_bad_patch() -> None:
    with pytest.raises(ValueError, match="multiple of the patch size"):
        random_patch_mask(1, 20, 32, 0.5, 8, torch.Generator())


def test_apply_mask() -> None:
    x = texture()
    mask = random_patch_mask(1, H, W, 0.5, 4, torch.Generator().manual_seed(0))
    xm = apply_mask(x, mask)
    m = mask.bool().expand_as(x)
    assert torch.all(xm[m] == 0.5)
    assert torch.equal(xm[~m], x[~m])


# ------------------------------------------------------------------------------------------------
# Self-supervised loss and entropy
# ------------------------------------------------------------------------------------------------


def test_patch_normalize_zero_mean_unit_variance() -> None:
    x = texture(batch=2)
    y = patch_normalize(x, 8)
    tiles = y.reshape(2, 3, H // 8, 8, W // 8, 8)
    mean = tiles.mean(dim=(3, 5))
    var = tiles.var(dim=(3, 5), unbiased=False)
    torch.testing.assert_close(mean, torch.zeros_like(mean), atol=1e-5, rtol=0)
    torch.testing.assert_close(var, torch.ones_like(var), atol=1e-3, rtol=0)


def test_patch_normalize_flat_patch_is_zero_and_divisibility_checked() -> None:
    x = torch.full((1, 3, 8, 8), 0.3)
    assert torch.allclose(patch_normalize(x, 4), torch.zeros_like(x), atol=1e-6)
    with pytest.raises(ValueError, match="multiple"):
        patch_normalize(torch.zeros(1, 3, 10, 8), 4)


def test_uss_loss_hand_computed() -> None:
    target = torch.zeros(1, 3, 1, 4)
    mu = torch.zeros(1, 3, 1, 4)
    sigma = torch.ones(1, 3, 1, 4)
    mask = torch.tensor([1.0, 1.0, 0.0, 0.0]).view(1, 1, 1, 4)
    # Masked pixel 0: error 2, σ = 1 → 4/2 + ln 1 = 2.
    mu[:, :, 0, 0] = 2.0
    # Masked pixel 1: error 2, σ = 2 → 4/8 + ln 2.
    mu[:, :, 0, 1] = 2.0
    sigma[:, :, 0, 1] = 2.0
    # Visible pixels carry a huge error and must be ignored.
    mu[:, :, 0, 2:] = 100.0
    expected = (2.0 + 0.5 + math.log(2.0)) / 2
    assert uss_loss(mu, sigma, target, mask).item() == pytest.approx(expected, rel=1e-6)


def test_uss_loss_per_channel_average_and_empty_mask() -> None:
    target = torch.zeros(1, 3, 2, 2)
    mu = torch.zeros(1, 3, 2, 2)
    mu[:, 0] = 1.0  # only the red channel is wrong: (1/2 + 0 + 0) / 3 channels
    sigma = torch.ones(1, 3, 2, 2)
    mask = torch.ones(1, 1, 2, 2)
    assert uss_loss(mu, sigma, target, mask).item() == pytest.approx(0.5 / 3)
    assert uss_loss(mu, sigma, target, torch.zeros_like(mask)).item() == 0.0


def test_uss_loss_minimised_at_sigma_equal_error() -> None:
    # d/dσ [e²/(2σ²) + ln σ] = 0 at σ = |e|: the head learns its own error scale.
    target, mu, mask = (
        torch.zeros(1, 3, 1, 1),
        torch.full((1, 3, 1, 1), 0.3),
        torch.ones(1, 1, 1, 1),
    )
    losses = [uss_loss(mu, torch.full_like(mu, s), target, mask).item() for s in (0.2, 0.3, 0.4)]
    assert losses[1] < losses[0] and losses[1] < losses[2]


def test_entropy_map_formula() -> None:
    sigma = torch.ones(2, 3, 4, 5)
    sigma[:, 1] = 2.0
    sigma[:, 2] = 0.5
    ent = entropy_map(sigma)
    assert ent.shape == (2, 4, 5)
    expected = sum(0.5 * math.log(2 * math.pi * math.e * s**2) for s in (1.0, 2.0, 0.5)) / 3
    torch.testing.assert_close(ent, torch.full((2, 4, 5), expected))


# ------------------------------------------------------------------------------------------------
# Supervised depth losses
# ------------------------------------------------------------------------------------------------


def test_silog_loss_values() -> None:
    gt = torch.rand(2, 1, 4, 4) * 10 + 1
    valid = torch.ones_like(gt, dtype=torch.bool)
    pred = gt * 2.0
    # d = ln 2 everywhere: sqrt(d² − λ d²) = sqrt(1 − λ)·ln 2.
    assert silog_loss(pred, gt, valid).item() == pytest.approx(math.sqrt(0.15) * math.log(2))
    assert silog_loss(pred, gt, valid, variance_focus=1.0).item() == pytest.approx(0.0, abs=1e-5)
    assert silog_loss(gt, gt, valid, variance_focus=0.0).item() == pytest.approx(0.0, abs=1e-5)


def test_log_l1_loss_ignores_invalid() -> None:
    gt = torch.rand(1, 1, 3, 3) + 1
    pred = gt * math.e
    valid = torch.ones_like(gt, dtype=torch.bool)
    valid[0, 0, 0, 0] = False
    pred[0, 0, 0, 0] = 1e6
    assert log_l1_loss(pred, gt, valid).item() == pytest.approx(1.0, rel=1e-6)
    # Ground truth without the channel axis is accepted too.
    assert log_l1_loss(pred, gt[:, 0], valid[:, 0]).item() == pytest.approx(1.0, rel=1e-6)
    empty = torch.zeros_like(valid)
    assert log_l1_loss(pred, gt, empty).item() == 0.0
    assert silog_loss(pred, gt, empty).item() == 0.0


# ------------------------------------------------------------------------------------------------
# Photometric terms
# ------------------------------------------------------------------------------------------------


def test_ssim_and_photometric_error() -> None:
    x, y = texture(seed=0), texture(seed=1)
    s = ssim(x, y)
    assert s.shape == x.shape
    assert torch.all((s >= 0) & (s <= 1))
    assert s.mean() > 0.1
    torch.testing.assert_close(ssim(x, x), torch.zeros_like(x), atol=1e-6, rtol=0)
    err = photometric_error(x, y)
    assert err.shape == (1, 1, H, W)
    l1 = (x - y).abs().mean(dim=1, keepdim=True)
    torch.testing.assert_close(photometric_error(x, y, alpha=0.0), l1)
    torch.testing.assert_close(err, 0.85 * s.mean(dim=1, keepdim=True) + 0.15 * l1)


def test_backproject_project_roundtrip() -> None:
    k = intrinsics(batch=2)
    depth = torch.rand(2, 1, H, W) * 20 + 1
    points = backproject(depth, torch.linalg.inv(k))
    assert points.shape == (2, 3, H * W)
    torch.testing.assert_close(points[:, 2], depth.reshape(2, -1))
    grid = project(points, k, torch.eye(4).expand(2, 4, 4), H, W)
    assert grid.shape == (2, H, W, 2)
    v, u = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    expected = torch.stack([2 * u / (W - 1) - 1, 2 * v / (H - 1) - 1], dim=-1).float()
    torch.testing.assert_close(grid, expected.expand(2, H, W, 2), atol=1e-5, rtol=0)


def test_warp_identity_pose_returns_source() -> None:
    src = texture(batch=2)
    depth = torch.rand(2, 1, H, W) * 50 + 0.5  # any depth
    warped = warp(src, depth, intrinsics(batch=2), torch.eye(4).expand(2, 4, 4))
    torch.testing.assert_close(warped[..., 1:-1, 1:-1], src[..., 1:-1, 1:-1], atol=1e-4, rtol=0)


@pytest.mark.parametrize("shift", [2, 4])
def test_warp_lateral_translation_shifts_by_disparity(shift: int) -> None:
    z = 10.0
    fx = 0.58 * W
    baseline = shift * z / fx  # fx·tx/z = shift pixels
    p_tgt = torch.eye(4)
    p_src = translation(baseline)  # source camera sits to the right of the target camera
    t_tgt_to_src = (torch.linalg.inv(p_src) @ p_tgt)[None]
    src = texture()
    warped = warp(src, torch.full((1, 1, H, W), z), intrinsics(), t_tgt_to_src)
    # A point seen at column u by the target appears at u − shift in the source.
    torch.testing.assert_close(warped[..., shift:], src[..., :-shift], atol=1e-4, rtol=0)


def test_photometric_loss_zero_for_identical_views() -> None:
    x = texture(batch=2)
    out = photometric_loss(
        x, x, torch.full((2, 1, H, W), 5.0), intrinsics(batch=2), torch.eye(4)[None].repeat(2, 1, 1)
    )
    assert out.loss.item() < 2e-5
    assert out.reprojection.shape == (2, 1, H, W)
    assert out.automask.shape == (2, 1, H, W)


def test_photometric_loss_prefers_correct_geometry() -> None:
    z, shift = 8.0, 3
    target = texture(seed=3)
    # The source view sees the target's column u + shift at column u (camera moved right).
    source = torch.cat([target[..., shift:], target[..., -1:].expand(-1, -1, -1, shift)], dim=-1)
    t = torch.linalg.inv(translation(shift * z / (0.58 * W)))[None]
    depth = torch.full((1, 1, H, W), z)
    good = photometric_loss(target, source, depth, intrinsics(), t)
    interior = good.reprojection[..., 1:-1, shift + 1 : -1]
    assert interior.max().item() < 1e-4
    assert good.automask[..., 1:-1, shift + 1 : -1].min().item() == 1.0
    plain = photometric_loss(target, source, depth * 4, intrinsics(), t, automask=False)
    assert torch.all(plain.automask == 1)
    assert plain.loss.item() > good.loss.item()


def test_photometric_loss_backpropagates_to_depth() -> None:
    target, source = texture(seed=4), texture(seed=5)
    depth = torch.full((1, 1, H, W), 6.0, requires_grad=True)
    loss = photometric_loss(target, source, depth, intrinsics(), translation(0.3)[None]).loss
    loss.backward()
    assert depth.grad is not None and depth.grad.abs().sum() > 0


def test_prepared_photometric_terms_are_bitwise_the_same() -> None:
    """TTT precomputes the depth-independent terms once per frame; loss and gradient must not
    move by a single bit (the shipped tables were computed before the precomputation)."""
    target, source = texture(seed=6), texture(seed=7)
    K, T = intrinsics(), translation(0.2, z=0.5)[None]
    pair, edges = prepare_photometric(target, source, K), edge_weights(target)
    grads, losses = [], []
    for prepared in (False, True):
        depth = torch.full((1, 1, H, W), 6.0) + texture(seed=8)[:, :1]
        depth.requires_grad_(True)
        out = photometric_loss(target, source, depth, K, T, pair=pair if prepared else None)
        loss = out.loss + smoothness_loss(1.0 / depth, target, edges if prepared else None)
        loss.backward()
        losses.append(loss.detach())
        grads.append(depth.grad)
    assert torch.equal(losses[0], losses[1])
    assert torch.equal(grads[0], grads[1])
    with pytest.raises(ValueError, match="inv_K or rays"):
        backproject(torch.ones(1, 1, H, W))


def test_smoothness_loss() -> None:
    img = texture()
    flat = torch.full((1, 1, H, W), 0.3)
    assert smoothness_loss(flat, img).item() == pytest.approx(0.0, abs=1e-7)
    disp = torch.rand(1, 1, H, W) + 0.1
    # Mean normalisation makes the loss invariant to the disparity's scale.
    assert smoothness_loss(disp * 5, img).item() == pytest.approx(
        smoothness_loss(disp, img).item(), rel=1e-5
    )
    # Image edges discount disparity edges.
    edgy = smoothness_loss(disp, torch.zeros_like(img)).item()
    assert smoothness_loss(disp, img).item() < edgy
