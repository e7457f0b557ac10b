"""Bring your own depth network: the protocol the TTT engine, the env and the tables rely on.

They use a network through exactly this surface and nothing else:

- ``encode(x)``: x [B, 3, H, W] in [0, 1] → a list of feature tensors (any structure the two
  heads agree on; batch first, so slicing ``f[:b]`` splits a batch);
- ``predict_depth(feats)`` → :class:`~ut3_gym.model.network.DepthOutput` (``disp``
  [B, 1, H, W] > 0 and ``depth`` [B, 1, H, W] in metres);
- ``reconstruct(feats)`` → :class:`~ut3_gym.model.network.Reconstruction` (``mu``, ``sigma``
  [B, 3, H, W], σ > 0: a per-pixel Gaussian over RGB, whose entropy ½·ln(2πe·σ²) is the UT³
  signal);
- the submodules ``encoder``, ``depth_head`` and ``ss_head`` (which parameters each TTT
  objective trains: ``mae`` E + S, ``photo`` E + T, ``photo+mae`` all three);
- ``config`` with ``mask_ratio``, ``mask_patch`` [px], ``norm_pix``, ``norm_patch`` [px] (the
  masked-reconstruction settings of :func:`~ut3_gym.model.inference.frame_masks` and L_uSS) and
  ``to_dict()`` (a JSON-able description of the architecture: it enters the weights digest that
  keys tables);
- the ``nn.Module`` machinery: ``parameters``, ``modules`` (BatchNorm layers, if any, get the
  TTT statistics policy), ``state_dict`` / ``load_state_dict``, ``train`` / ``eval``; the TTT
  engine works on a ``copy.deepcopy`` of the network, on the CPU, in float32.

Inference runs the clean and the masked frame as one batch of 2B and splits the features with
``f[:B]`` / ``f[B:]``, so every feature tensor must be batch-first.

Wrap a trained network with :func:`ut3_gym.model.checkpoint.source_from_model` and pass the
result as ``gym.make(..., source=...)``; :func:`check_model` reports what is missing.
:class:`~ut3_gym.model.network.UT3Net` is the reference implementation.
"""

from __future__ import annotations

import json
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor, nn

from ut3_gym._internal.schema import whole
from ut3_gym.model.network import DepthOutput, Reconstruction


class ModelSettings(Protocol):
    """What the engine reads of ``model.config``."""

    @property
    def mask_ratio(self) -> float: ...
    @property
    def mask_patch(self) -> int: ...
    @property
    def norm_pix(self) -> bool: ...
    @property
    def norm_patch(self) -> int: ...
    def to_dict(self) -> dict[str, Any]: ...


@runtime_checkable
class DepthModel(Protocol):
    """A Y-shaped depth network usable by ut3-gym (see the module docstring)."""

    @property
    def config(self) -> ModelSettings: ...
    @property
    def encoder(self) -> nn.Module: ...
    @property
    def depth_head(self) -> nn.Module: ...
    @property
    def ss_head(self) -> nn.Module: ...
    @property
    def training(self) -> bool: ...

    def encode(self, x: Tensor) -> list[Tensor]: ...
    def predict_depth(self, feats: list[Tensor]) -> DepthOutput: ...
    def reconstruct(self, feats: list[Tensor]) -> Reconstruction: ...
    def parameters(self, recurse: bool = True) -> Any: ...
    def modules(self) -> Any: ...
    def state_dict(self, *args: Any, **kwargs: Any) -> Any: ...
    def load_state_dict(
        self, state_dict: Any, strict: bool = True, assign: bool = False
    ) -> Any: ...
    def train(self, mode: bool = True) -> Any: ...
    def eval(self) -> Any: ...


def _check_config(cfg: Any, height: int, width: int) -> None:
    """The masking settings a network's ``config`` gives inference and TTT: a mask ratio in
    (0, 1), patch sides that divide the image, a boolean ``norm_pix``."""
    ratio = cfg.mask_ratio
    number = isinstance(ratio, int | float | np.integer | np.floating)
    if isinstance(ratio, bool) or not number or not 0 < ratio < 1:
        raise TypeError(f"config.mask_ratio = {ratio!r}; valid: a number in (0, 1)")
    for name in ("mask_patch", "norm_patch"):
        side = getattr(cfg, name)
        if not whole(side) or side < 1:
            raise TypeError(f"config.{name} = {side!r}; valid: a whole number of pixels ≥ 1")
        if height % side or width % side:
            raise TypeError(
                f"config.{name} = {side} does not divide the {height}×{width} image; valid: a "
                "common divisor of its sides"
            )
    patches = (height // cfg.mask_patch) * (width // cfg.mask_patch)
    if round(ratio * patches) * cfg.mask_patch**2 < 2:  # the entropy's std needs 2 pixels
        raise TypeError(
            f"config.mask_ratio = {ratio!r} masks {round(ratio * patches)} of the {patches} "
            f"patches of {cfg.mask_patch} px in a {height}×{width} image; the entropy statistics "
            f"need ≥ 2 masked pixels: valid: a ratio ≥ {1.5 / patches:.3g}"
        )
    if not isinstance(cfg.norm_pix, bool):
        raise TypeError(f"config.norm_pix = {cfg.norm_pix!r}; valid: true or false")
    settings = cfg.to_dict()
    if not isinstance(settings, dict):
        raise TypeError("config.to_dict() must return a dict (the checkpoint's manifest)")
    try:
        json.dumps(settings, allow_nan=False, sort_keys=True)  # as the weights digest reads it
    except (TypeError, ValueError) as err:
        raise TypeError(f"config.to_dict() must return JSON data (the manifest): {err}") from None


def check_model(model: Any, height: int = 64, width: int = 224) -> None:
    """Raise ``TypeError`` naming what ``model`` lacks of :class:`DepthModel`, or what its
    outputs get wrong on gray [2, 3, height, width] images split as inference splits them: a
    float32 network on the CPU, masking settings that fit the image, ``DepthOutput`` and
    ``Reconstruction`` of the right shapes, finite, differentiable in the network's parameters
    (TTT trains through them), σ > 0."""
    from ut3_gym._internal.schema import check_frame_size

    height, width = check_frame_size(height, width, "check_model")
    if not isinstance(model, nn.Module):
        raise TypeError(f"a depth model must be a torch.nn.Module, got {type(model).__name__}")
    missing = [
        name
        for name in ("encode", "predict_depth", "reconstruct", "encoder", "depth_head", "ss_head")
        if not hasattr(model, name)
    ]
    cfg = getattr(model, "config", None)
    missing += [
        f"config.{name}"
        for name in ("mask_ratio", "mask_patch", "norm_pix", "norm_patch", "to_dict")
        if not hasattr(cfg, name)
    ]
    if missing:
        raise TypeError(
            f"{type(model).__name__} lacks {', '.join(missing)} (ut3_gym.model.protocol)"
        )
    for name in ("encoder", "depth_head", "ss_head"):
        if not isinstance(getattr(model, name), nn.Module):
            raise TypeError(f"{type(model).__name__}.{name} must be an nn.Module")
    tensors = [*model.parameters(), *model.buffers()]
    odd = sorted(
        {f"{t.dtype} on {t.device}" for t in tensors if t.is_floating_point() or t.is_complex()}
        - {"torch.float32 on cpu"}
    )
    if odd:
        raise TypeError(
            f"{type(model).__name__} holds {odd[0]} tensors; ut3-gym runs float32 networks on "
            "the CPU (model.float().cpu())"
        )
    _check_config(cfg, height, width)
    m: Any = model
    was_training = m.training
    m.eval()
    try:
        with torch.enable_grad():  # TTT differentiates both outputs
            x = torch.full((2, 3, height, width), 0.5)
            feats = m.encode(x)  # as inference does: a batch of 2, split batch-first
            if not isinstance(feats, list | tuple) or not all(
                isinstance(f, torch.Tensor) and f.shape[0] == 2 for f in feats
            ):
                raise TypeError("encode must return a list of batch-first feature tensors")
            out = m.predict_depth([f[:1] for f in feats])
            rec = m.reconstruct([f[1:] for f in feats])
    finally:
        m.train(was_training)
    for what, got, fields in (("predict_depth", out, ("disp", "depth")),
                              ("reconstruct", rec, ("mu", "sigma"))):  # fmt: skip
        if not all(isinstance(getattr(got, f, None), torch.Tensor) for f in fields):
            kind = "DepthOutput(disp, depth)" if what == "predict_depth" else "Reconstruction"
            raise TypeError(f"{what} must return a {kind} of tensors, got {type(got).__name__}")
    shape = (1, 1, height, width)
    if tuple(out.depth.shape) != shape or tuple(out.disp.shape) != shape:
        raise TypeError(
            f"predict_depth must return disp and depth of shape {shape}, got "
            f"{tuple(out.disp.shape)} and {tuple(out.depth.shape)}"
        )
    if tuple(rec.mu.shape) != (1, 3, height, width) or rec.sigma.shape != rec.mu.shape:
        raise TypeError(f"reconstruct must return mu and sigma of shape (1, 3, {height}, {width})")
    for name, t in (("depth", out.depth), ("disp", out.disp), ("mu", rec.mu), ("sigma", rec.sigma)):
        if t.dtype != torch.float32:
            raise TypeError(f"the network's {name} is {t.dtype}; valid: torch.float32")
        if not bool(torch.isfinite(t).all()):
            raise TypeError(f"the network's {name} on a gray image is not finite")
        if any(p.requires_grad for p in model.parameters()) and not t.requires_grad:
            raise TypeError(
                f"the network's {name} does not depend on its parameters (detached?); TTT "
                "trains through it"
            )
    for name, t in (("sigma", rec.sigma), ("disp", out.disp), ("depth", out.depth)):
        if not bool((t > 0).all()):
            raise TypeError(f"the network's {name} on a gray image is not > 0 (the protocol's)")


__all__ = ["DepthModel", "ModelSettings", "check_model"]
