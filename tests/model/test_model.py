"""The UT³ network and its configuration."""

from __future__ import annotations

import json
from dataclasses import FrozenInstanceError

import pytest
import torch
from torch import nn

from ut3_gym.model import (
    ModelConfig,
    UT3Net,
    apply_mask,
    count_parameters,
    patch_normalize,
    random_patch_mask,
    uss_loss,
)

torch.set_num_threads(1)

TINY = ModelConfig(encoder_channels=(4, 8, 8, 16, 16), decoder_channels=(4, 8, 8, 16))


@pytest.fixture(scope="module")
def tiny_net() -> UT3Net:
    torch.manual_seed(0)
    return UT3Net(TINY).eval()


def test_default_parameter_count_in_budget() -> None:
    n = count_parameters(UT3Net())
    assert 300_000 <= n <= 1_500_000


def test_count_parameters_known_module() -> None:
    lin = nn.Linear(3, 4)
    assert count_parameters(lin) == 16
    lin.bias.requires_grad_(False)
    assert count_parameters(lin, trainable_only=True) == 12


def test_input_normalisation_is_not_learned() -> None:
    net = UT3Net(TINY)
    assert "image_mean" not in net.state_dict()
    assert all(not name.startswith("image_") for name, _ in net.named_parameters())


def test_encode_feature_shapes(tiny_net: UT3Net) -> None:
    feats = tiny_net.encode(torch.rand(2, 3, 32, 64))
    assert [f.shape for f in feats] == [
        (2, c, 32 // 2**i, 64 // 2**i) for i, c in enumerate(TINY.encoder_channels, start=1)
    ]


@pytest.mark.parametrize(("height", "width"), [(32, 64), (64, 224)])
def test_forward_shapes_and_depth_range(tiny_net: UT3Net, height: int, width: int) -> None:
    with torch.no_grad():
        out = tiny_net(torch.rand(2, 3, height, width))
    assert out.disp.shape == out.depth.shape == (2, 1, height, width)
    assert torch.all((out.disp >= 0) & (out.disp <= 1))
    assert torch.all((out.depth >= TINY.min_depth - 1e-6) & (out.depth <= TINY.max_depth + 1e-4))


def test_extreme_inputs_stay_in_depth_range() -> None:
    net = UT3Net(TINY).eval()
    out = net.depth_head.out
    assert out.bias is not None
    with torch.no_grad():
        out.weight.zero_()
        out.bias.fill_(-50.0)  # sigmoid → 0: the far limit
        far = net(torch.rand(1, 3, 32, 64)).depth
        out.bias.fill_(50.0)  # sigmoid → 1: the near limit
        near = net(torch.rand(1, 3, 32, 64)).depth
    torch.testing.assert_close(far, torch.full_like(far, TINY.max_depth), rtol=1e-4, atol=0)
    torch.testing.assert_close(near, torch.full_like(near, TINY.min_depth), rtol=1e-4, atol=0)


def test_default_network_forward() -> None:
    net = UT3Net().eval()
    x = torch.rand(1, 3, 64, 224)
    with torch.no_grad():
        feats = net.encode(x)
        out = net.predict_depth(feats)
        rec = net.reconstruct(feats)
    assert out.depth.shape == (1, 1, 64, 224)
    assert torch.all((out.depth >= 0.1 - 1e-6) & (out.depth <= 80.0 + 1e-4))
    assert rec.mu.shape == rec.sigma.shape == (1, 3, 64, 224)
    assert torch.all(rec.sigma >= net.config.sigma_min)


def test_reconstruction_sigma_positive(tiny_net: UT3Net) -> None:
    with torch.no_grad():
        rec = tiny_net.reconstruct(tiny_net.encode(torch.rand(2, 3, 32, 64)))
    assert rec.mu.shape == rec.sigma.shape == (2, 3, 32, 64)
    assert torch.all(rec.sigma > TINY.sigma_min)


def test_reconstruction_sigma_floor() -> None:
    net = UT3Net(TINY).eval()
    out = net.ss_head.out
    assert out.bias is not None
    with torch.no_grad():
        # Pixel shuffle maps raw channels 4c..4c+3 to output channel c, so σ is raw 12..23.
        out.weight.zero_()
        out.bias.zero_()
        out.bias[12:].fill_(-100.0)  # softplus → 0, only the floor remains
        rec = net.reconstruct(net.encode(torch.rand(1, 3, 32, 64)))
    torch.testing.assert_close(rec.sigma, torch.full_like(rec.sigma, TINY.sigma_min))
    torch.testing.assert_close(rec.mu, torch.zeros_like(rec.mu))


def test_rejects_size_not_multiple_of_stride(tiny_net: UT3Net) -> None:
    with pytest.raises(ValueError, match="stride 32"):
        tiny_net.encode(torch.rand(1, 3, 40, 64))


def test_ttt_step_updates_encoder() -> None:
    torch.manual_seed(0)
    net = UT3Net(TINY).train()
    opt = torch.optim.Adam(net.encoder.parameters(), lr=1e-3)
    x = torch.rand(1, 3, 32, 64)
    mask = random_patch_mask(1, 32, 64, TINY.mask_ratio, TINY.mask_patch, torch.Generator())
    before = [p.detach().clone() for p in net.encoder.parameters()]
    feats = net.encode(apply_mask(x, mask))
    rec = net.reconstruct(feats)
    loss = uss_loss(rec.mu, rec.sigma, patch_normalize(x, TINY.norm_patch), mask)
    assert torch.isfinite(loss)
    opt.zero_grad()
    loss.backward()
    opt.step()
    assert any(not torch.equal(a, b) for a, b in zip(before, net.encoder.parameters(), strict=True))
    assert all(p.grad is None for p in net.depth_head.parameters())


def test_state_dict_roundtrip(tiny_net: UT3Net) -> None:
    other = UT3Net(TINY).eval()
    other.load_state_dict(tiny_net.state_dict())
    x = torch.rand(1, 3, 32, 64)
    with torch.no_grad():
        torch.testing.assert_close(other(x).depth, tiny_net(x).depth)


def test_config_roundtrip_and_validation() -> None:
    cfg = ModelConfig(mask_ratio=0.75, encoder_channels=(8, 16, 32), decoder_channels=(8, 16))
    data = json.loads(json.dumps(cfg.to_dict()))
    assert ModelConfig.from_dict(data) == cfg
    assert cfg.stride == 8
    with pytest.raises(FrozenInstanceError):
        cfg.mask_ratio = 0.1  # type: ignore[misc]
    with pytest.raises(ValueError, match="unknown"):
        ModelConfig.from_dict({"mask_ration": 0.5})
    with pytest.raises(ValueError, match="decoder_channels"):
        ModelConfig(decoder_channels=(8,))
    with pytest.raises(ValueError, match="min_depth"):
        ModelConfig(min_depth=100.0)


def test_default_config_values() -> None:
    cfg = ModelConfig()
    assert (cfg.min_depth, cfg.max_depth) == (0.1, 80.0)
    assert (cfg.mask_ratio, cfg.mask_patch, cfg.norm_pix, cfg.norm_patch) == (0.5, 8, True, 8)
    assert cfg.sigma_min > 0
