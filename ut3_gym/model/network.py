"""UT³'s Y-shaped network: a shared encoder E, a depth head T and a self-supervision head S.

E is a plain conv-BN-ReLU encoder with five stride-2 stages (features at strides 2..32). T and S
are identical U-Net decoders with skip connections; T ends in a sigmoid disparity mapped to depth
with monodepth2's scaling, S in a per-pixel Gaussian (μ, σ) over RGB for UT³'s masked
reconstruction (eq. 5).

Channel counts were chosen by measured CPU latency (``python benchmarks/network_latency.py``
measures inference and a TTT step; the figures are in docs/RESULTS.md, *Source model*).
Where the time goes: backward passes of few-channel convolutions at strides 1–2 dominate on CPU,
so the decoders stop at stride 2 and finish with a sub-pixel convolution, the encoder stem is a
single conv, and most parameters sit in the cheap deep stages.
"""

from __future__ import annotations

import itertools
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
    """Encoder E: a stride-2 stem conv, then stages of a stride-2 and a stride-1 conv-BN-ReLU.

    Every stage (the stem included) emits one feature map. The stem is a single conv because the
    stride-2 maps are the most expensive ones on CPU (a second conv there cost ~2 ms, ~10 %, per
    TTT step; ResNet stems are single strided convs too).

    Args:
        channels: Output channels of each stage; stage i (from 1) has stride 2^i.
        in_channels: Channels of the (normalised) input image.
    """

    def __init__(self, channels: tuple[int, ...], in_channels: int = 3) -> None:
        super().__init__()
        stages: list[nn.Module] = [conv_bn_relu(in_channels, channels[0], stride=2)]
        for prev, out in itertools.pairwise(channels):
            stages.append(nn.Sequential(conv_bn_relu(prev, out, stride=2), conv_bn_relu(out, out)))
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

    Starting from the deepest encoder feature, each level (deepest first) convolves, upsamples ×2
    (nearest), concatenates the encoder feature of the new stride and convolves again.
    The finest level runs at stride 2; a sub-pixel convolution (3 × 3 conv to 4·out channels and
    a pixel shuffle) then produces the full-resolution output. That replaces monodepth2's
    full-resolution conv layers, whose few-channel backward passes dominated the CPU time of a
    TTT step, without losing per-pixel freedom (there is no full-resolution skip to use anyway).

    Args:
        encoder_channels: Channels of the N encoder features, finest first.
        channels: Channels of the N − 1 decoder levels, finest first (level i at stride 2^(i+1)).
        out_channels: Channels of the raw full-resolution output.
    """

    def __init__(
        self, encoder_channels: tuple[int, ...], channels: tuple[int, ...], out_channels: int
    ) -> None:
        super().__init__()
        if len(channels) != len(encoder_channels) - 1:
            raise ValueError("need one decoder level per encoder feature except the deepest")
        self.pre = nn.ModuleList()
        self.post = nn.ModuleList()
        prev = encoder_channels[-1]
        for level in reversed(range(len(channels))):
            self.pre.append(conv_elu(prev, channels[level]))
            self.post.append(conv_elu(channels[level] + encoder_channels[level], channels[level]))
            prev = channels[level]
        self.out = nn.Conv2d(channels[0], 4 * out_channels, 3, padding=1)

    def forward(self, feats: list[Tensor]) -> Tensor:
        """Decode encoder features to full resolution.

        Args:
            feats: N encoder features, finest first (see :meth:`Encoder.forward`).

        Returns:
            [B, out_channels, H, W] raw (pre-activation) maps.
        """
        x = feats[-1]  # [B, C_N, H/2^N, W/2^N]
        skips = feats[-2::-1]  # deepest first, matching the level order
        for pre, post, skip in zip(self.pre, self.post, skips, strict=True):
            x = F.interpolate(pre(x), scale_factor=2.0, mode="nearest")
            x = post(torch.cat([x, skip], dim=1))
        return F.pixel_shuffle(self.out(x), 2)  # [B, out_channels, H, W]


class UT3Net(nn.Module):
    """Y-shaped UT³ network: shared encoder E, depth head T and self-supervision head S.

    The input is normalised inside the network with fixed ImageNet constants, so callers pass
    [0, 1] RGB. ``forward`` is the depth path; the S path is used through :meth:`encode` and
    :meth:`reconstruct` on a masked image.

    Args:
        config: Architecture hyper-parameters; defaults to :class:`ModelConfig`'s defaults.
    """

    image_mean: Tensor
    """[1, 3, 1, 1] buffer of :data:`IMAGE_MEAN`."""
    image_std: Tensor
    """[1, 3, 1, 1] buffer of :data:`IMAGE_STD`."""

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
                f"image size {tuple(x.shape[-2:])} is not a multiple of the encoder stride {stride}"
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
