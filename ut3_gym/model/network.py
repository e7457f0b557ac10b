"""UT³'s Y-shaped network: a shared encoder E, a depth head T and a self-supervision head S.

PLACEHOLDER
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ut3_gym.model.config import ModelConfig
from ut3_gym.model.losses import disp_to_depth

IMAGE_MEAN = (0.485, 0.456, 0.406)
"""Per-channel mean subtracted from [0, 1] RGB before the encoder (ImageNet statistics)."""
IMAGE_STD = (0.229, 0.224, 0.225)
"""Per-channel standard deviation that divides the centred RGB (ImageNet statistics)."""


class DepthOutput(NamedTuple):
    """Output of the depth head T."""

    disp: Tensor
    """[B, 1, H, W] sigmoid disparity in [0, 1] (the quantity that smoothness acts on)."""
    depth: Tensor
    """[B, 1, H, W] depth [m] in [min_depth, max_depth]."""


class Reconstruction(NamedTuple):
    """Output of the self-supervision head S: a per-pixel heteroscedastic Gaussian."""

    mu: Tensor
    """[B, 3, H, W] mean of the reconstruction (unbounded: targets may be patch-normalised)."""
    sigma: Tensor
    """[B, 3, H, W] standard deviation, ≥ ``sigma_min``."""


def conv_bn_relu(in_channels: int, out_channels: int, stride: int = 1) -> nn.Sequential:
    """3 × 3 convolution, BatchNorm and ReLU (the encoder's unit)."""
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(inplace=True),
    )


def conv_elu(in_channels: int, out_channels: int) -> nn.Sequential:
    """3 × 3 convolution and ELU (monodepth2's decoder unit; no normalisation)."""
    return nn.Sequential(nn.Conv2d(in_channels, out_channels, 3, padding=1), nn.ELU(inplace=True))


class Encoder(nn.Module):
    """Encoder E: stages of a stride-2 and a stride-1 conv-BN-ReLU, one feature map per stage.

    Args:
        channels: Output channels of each stage; stage i (from 1) has stride 2^i.
        in_channels: Channels of the (normalised) input image.
    """

    def __init__(self, channels: tuple[int, ...], in_channels: int = 3) -> None:
        super().__init__()
        stages = []
        prev = in_channels
        for out in channels:
            stages.append(nn.Sequential(conv_bn_relu(prev, out, stride=2), conv_bn_relu(out, out)))
            prev = out
        self.stages = nn.ModuleList(stages)
        self.channels = tuple(channels)

    def forward(self, x: Tensor) -> list[Tensor]:
        """Multi-scale features of a normalised image.

        Args:
            x: [B, 3, H, W] normalised image; H and W multiples of 2^len(channels).

        Returns:
            Features, finest first: entry i is [B, channels[i], H/2^(i+1), W/2^(i+1)].
        """
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        return feats


class Decoder(nn.Module):
    """U-Net decoder with skip connections (monodepth2's layout), shared by the T and S heads.

    Level i (deepest first) convolves, upsamples ×2 (nearest) to stride 2^i, concatenates the
    encoder feature of that stride when there is one, and convolves again. A final 3 × 3 conv at
    full resolution produces ``out_channels`` raw maps.

    Args:
        encoder_channels: Channels of the encoder features, finest first.
        channels: Channels of decoder levels 0..N-1 (level i at stride 2^i).
        out_channels: Channels of the raw output.
    """

    def __init__(
        self, encoder_channels: tuple[int, ...], channels: tuple[int, ...], out_channels: int
    ) -> None:
        super().__init__()
        n = len(encoder_channels)
        self.pre = nn.ModuleList()
        self.post = nn.ModuleList()
        prev = encoder_channels[-1]
        for level in reversed(range(n)):
            self.pre.append(conv_elu(prev, channels[level]))
            skip = encoder_channels[level - 1] if level > 0 else 0
            self.post.append(conv_elu(channels[level] + skip, channels[level]))
            prev = channels[level]
        self.out = nn.Conv2d(channels[0], out_channels, 3, padding=1)

    def forward(self, feats: list[Tensor]) -> Tensor:
        """Decode encoder features to full resolution.

        Args:
            feats: Encoder features, finest first (see :meth:`Encoder.forward`).

        Returns:
            [B, out_channels, H, W] raw (pre-activation) maps.
        """
        x = feats[-1]
        n = len(feats)
        for step, (pre, post) in enumerate(zip(self.pre, self.post, strict=True)):
            level = n - 1 - step
            x = F.interpolate(pre(x), scale_factor=2.0, mode="nearest")
            if level > 0:
                x = torch.cat([x, feats[level - 1]], dim=1)
            x = post(x)
        return self.out(x)


class UT3Net(nn.Module):
    """Y-shaped UT³ network: shared encoder E, depth head T and self-supervision head S.

    The input is normalised inside the network with fixed ImageNet constants, so callers pass
    [0, 1] RGB. ``forward`` is the depth path; the S path is used through :meth:`encode` and
    :meth:`reconstruct` on a masked image.

    Args:
        config: Architecture hyper-parameters; defaults to :class:`ModelConfig`'s defaults.
    """

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config if config is not None else ModelConfig()
        enc, dec = self.config.encoder_channels, self.config.decoder_channels
        # Non-persistent: constants of the architecture, not weights, so state dicts stay clean.
        self.register_buffer(
            "image_mean", torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1), persistent=False
        )
        self.register_buffer(
            "image_std", torch.tensor(IMAGE_STD).view(1, 3, 1, 1), persistent=False
        )
        self.encoder = Encoder(enc)
        self.depth_head = Decoder(enc, dec, out_channels=1)
        self.ss_head = Decoder(enc, dec, out_channels=6)

    def encode(self, x: Tensor) -> list[Tensor]:
        """Encoder E on a [0, 1] image.

        Args:
            x: [B, 3, H, W] image in [0, 1]; H and W multiples of ``config.stride``.

        Returns:
            Multi-scale features, finest first (entry i has stride 2^(i+1)).
        """
        stride = self.config.stride
        if x.shape[-2] % stride or x.shape[-1] % stride:
            raise ValueError(
                f"image size {tuple(x.shape[-2:])} must be a multiple of the encoder stride {stride}"
            )
        return self.encoder((x - self.image_mean) / self.image_std)

    def predict_depth(self, feats: list[Tensor]) -> DepthOutput:
        """Depth head T: sigmoid disparity and metric depth (monodepth2 scaling).

        Args:
            feats: Features from :meth:`encode`.

        Returns:
            :class:`DepthOutput` with [B, 1, H, W] disparity in [0, 1] and depth [m].
        """
        disp = torch.sigmoid(self.depth_head(feats))  # [B, 1, H, W]
        _, depth = disp_to_depth(disp, self.config.min_depth, self.config.max_depth)
        return DepthOutput(disp=disp, depth=depth)

    def reconstruct(self, feats: list[Tensor]) -> Reconstruction:
        """Self-supervision head S: per-pixel Gaussian (μ, σ) over RGB.

        Args:
            feats: Features from :meth:`encode`, usually of a masked image.

        Returns:
            :class:`Reconstruction` with [B, 3, H, W] μ and σ ≥ ``sigma_min``.
        """
        raw = self.ss_head(feats)  # [B, 6, H, W]
        mu, sigma_raw = raw[:, :3], raw[:, 3:]
        # Softplus keeps σ smooth and positive; the floor bounds the ln σ² term of eq. 5.
        sigma = F.softplus(sigma_raw) + self.config.sigma_min
        return Reconstruction(mu=mu, sigma=sigma)

    def forward(self, x: Tensor) -> DepthOutput:
        """Depth of a [0, 1] image: E then T.

        Args:
            x: [B, 3, H, W] image in [0, 1].

        Returns:
            :class:`DepthOutput`.
        """
        return self.predict_depth(self.encode(x))


def count_parameters(model: nn.Module, trainable_only: bool = False) -> int:
    """Number of parameters of ``model`` (all of them unless ``trainable_only``)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)
