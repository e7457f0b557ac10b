"""Typed, frozen configuration of the UT³ Y-shaped network and its self-supervised task."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Annotated, Any

from pydantic import Field

_Channels = Annotated[
    tuple[Annotated[int, Field(ge=1, le=1024)], ...], Field(min_length=1, max_length=8)
]
"""Channel counts of a network's stages: 1 … 8 stages of 1 … 1024 channels (10⁶ had been
accepted, −3 a raw torch error)."""
_Depth = Annotated[float, Field(gt=0.0, le=10_000.0, allow_inf_nan=False)]
"""[m] A depth bound: finite, in (0, 10 km]."""
_Patch = Annotated[int, Field(ge=1, le=256)]
"""[px] A patch side."""


@dataclass(frozen=True)
class ModelConfig:
    """Architecture and masking hyper-parameters of :class:`~ut3_gym.model.network.UT3Net`.

    The encoder has one stage per entry of ``encoder_channels``, each halving the resolution, so
    the deepest feature map of a 64 × 224 image is 2 × 7 with the default five stages. Both heads
    share the decoder layout given by ``decoder_channels`` (one level per encoder stage but the
    deepest, finest first; the finest runs at stride 2 and a sub-pixel convolution restores the
    full resolution).
    """

    encoder_channels: _Channels = (16, 24, 32, 80, 128)
    """Output channels of encoder stages 1..N (stride 2 each; stage i has stride 2^i)."""
    decoder_channels: _Channels = (16, 24, 32, 64)
    """Channels of the N − 1 decoder levels, finest first (level i runs at stride 2^(i+1))."""
    min_depth: _Depth = 0.1
    """[m] Smallest depth the depth head can express (monodepth2's disparity scaling)."""
    max_depth: _Depth = 80.0
    """[m] Largest depth the depth head can express."""
    mask_ratio: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5
    """Fraction of ``mask_patch`` × ``mask_patch`` patches hidden from the encoder for S."""
    mask_patch: _Patch = 8
    """[px] Side of a square mask patch."""
    norm_pix: bool = True
    """Reconstruct per-patch normalized pixels (MAE's norm_pix_loss) rather than raw RGB."""
    norm_patch: _Patch = 8
    """[px] Side of the square patch over which reconstruction targets are normalized."""
    sigma_min: Annotated[float, Field(gt=0.0, le=1.0)] = 1e-3
    """Floor added to the softplus σ of the S head, so that ln σ² stays finite."""

    def __post_init__(self) -> None:
        from ut3_gym._internal.schema import check_call

        check_call(type(self), asdict(self), "ModelConfig")  # strict types and bounds, once
        if len(self.encoder_channels) < 2:
            raise ValueError("the encoder needs at least two stages (one decoder level)")
        if len(self.decoder_channels) != len(self.encoder_channels) - 1:
            raise ValueError(
                f"decoder_channels needs one level fewer than encoder_channels, got "
                f"{len(self.decoder_channels)} levels for {len(self.encoder_channels)} stages"
            )
        if not 0.0 < self.min_depth < self.max_depth:
            raise ValueError(
                f"need 0 < min_depth < max_depth, got {self.min_depth=}, {self.max_depth=}"
            )
        if not 0.0 <= self.mask_ratio <= 1.0:
            raise ValueError(f"mask_ratio must lie in [0, 1], got {self.mask_ratio}")
        if self.mask_patch < 1 or self.norm_patch < 1:
            raise ValueError("mask_patch and norm_patch must be positive")
        if self.sigma_min <= 0.0:
            raise ValueError(f"sigma_min must be positive, got {self.sigma_min}")

    @property
    def stride(self) -> int:
        """Total down-sampling factor of the encoder; H and W must be multiples of it."""
        return 2 ** len(self.encoder_channels)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (tuples become lists) for run manifests."""
        out = asdict(self)
        out["encoder_channels"] = list(self.encoder_channels)
        out["decoder_channels"] = list(self.decoder_channels)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys are rejected so that typos do not pass."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown ModelConfig fields: {sorted(unknown)}")
        kwargs = dict(data)
        for key in ("encoder_channels", "decoder_channels"):
            if key in kwargs:
                kwargs[key] = tuple(kwargs[key])  # 16.9 is no channel count: the check says so
        return cls(**kwargs)
