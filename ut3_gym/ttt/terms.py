"""TTT loss terms, one record each: what a term prepares once per frame and what it adds to a
step's loss. The records are registered in :data:`ut3_gym.ttt.objectives.LOSS_TERMS` by
reference (``"ut3_gym.ttt.terms:PHOTO"``), so objectives can name terms without importing the
network; :meth:`ut3_gym.ttt.engine.TTTEngine.adapt_many` sums the terms of the objective, in
the objective's order, onto one loss.

A term is an object with two methods:

- ``prepare(engine, frame, x, steps) -> state``: what the term needs once per frame (targets,
  masks, depth-independent statistics), from the frame, its image tensor ``x`` [1, 3, H, W]
  and the number of steps to come;
- ``add(loss, engine, x, state, step, objective) -> loss``: the step's loss with this term
  added (each weighted sum onto ``loss`` as the engine always added it, so the adapted weights
  stay bitwise the same).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from ut3_gym.model.inference import frame_masks, to_tensor
from ut3_gym.model.losses import apply_mask, patch_normalize, uss_loss
from ut3_gym.model.photometric import (
    edge_weights,
    photometric_loss,
    prepare_photometric,
    smoothness_loss,
)
from ut3_gym.ttt.objectives import Objective


class Photometric:
    """monodepth2's self-supervision: photometric reprojection of the previous frame with the
    stream's known ego-motion, plus edge-aware smoothness (weights ``lambda_photo`` and
    ``smoothness`` of the engine's :class:`~ut3_gym.ttt.engine.TTTConfig`)."""

    def prepare(self, engine: Any, frame: Any, x: Tensor, steps: int) -> dict[str, Any]:
        prev = to_tensor(frame.prev_rgb)
        K = torch.from_numpy(np.array(frame.K, np.float32))[None]  # a writable copy
        T = torch.from_numpy(np.asarray(frame.T_cur_to_prev, np.float32))[None]
        # Depth-independent terms (target SSIM statistics, the auto-mask's identity error,
        # rays, edge weights) once per frame, not per step: the same loss, ~10 % less time.
        pair = prepare_photometric(x, prev, K) if engine.precompute else None
        edges = edge_weights(x) if engine.precompute else None
        return {"prev": prev, "K": K, "T": T, "pair": pair, "edges": edges}

    def add(
        self, loss: Tensor, engine: Any, x: Tensor, state: dict[str, Any], step: int,
        objective: Objective,
    ) -> Tensor:  # fmt: skip
        cfg, model = engine.config, engine.model
        out = model.predict_depth(model.encode(x))
        if not (out.depth.requires_grad and out.disp.requires_grad):
            raise ValueError(
                "the network's depth in TTT mode is detached from the trained parameters (the "
                "photometric term would train nothing)"
            )
        if not bool((out.depth > 0).all()):  # NaN fails too; eval mode is checked by check_model
            if not bool(out.depth.isfinite().all()):
                raise FloatingPointError("the depth in TTT mode is not finite")
            raise ValueError(
                f"the network's depth in TTT mode (BatchNorm in train mode) is not positive "
                f"(min {float(out.depth.min()):.3g} m): a depth network's output is > 0"
            )
        photo = photometric_loss(x, state["prev"], out.depth, state["K"], state["T"],
                                 pair=state["pair"]).loss  # fmt: skip
        loss = loss + cfg.lambda_photo * photo
        return loss + cfg.smoothness * smoothness_loss(out.disp, x, state["edges"])


class MaskedReconstruction:
    """L_uSS (UT³ eq. 5): the S head reconstructs a masked copy of the frame, its uncertainty
    weighting the error (weight ``lambda_uss``); step i has its own mask, seeded by (stream
    seed, frame, i)."""

    def prepare(self, engine: Any, frame: Any, x: Tensor, steps: int) -> dict[str, Any]:
        mc = engine.model.config
        target = patch_normalize(x, mc.norm_patch) if mc.norm_pix else x
        H, W = x.shape[2:]
        seed, t = frame.stream_seed, frame.frame
        masks = [frame_masks(engine.model, seed, [t], i, H, W) for i in range(steps)]
        return {"target": target, "masks": torch.cat(masks)}

    def add(
        self, loss: Tensor, engine: Any, x: Tensor, state: dict[str, Any], step: int,
        objective: Objective,
    ) -> Tensor:  # fmt: skip
        cfg, model = engine.config, engine.model
        mask = state["masks"][step : step + 1]
        clean_pass = objective.uses("photo") and cfg.bn_momentum is not None
        if clean_pass:  # the clean pass refreshes BatchNorm statistics; the masked copy must not
            engine._set_bn_momentum(0.0)
        rec = model.reconstruct(model.encode(apply_mask(x, mask)))
        if clean_pass:
            engine._set_bn_momentum(cfg.bn_momentum)
        if not (rec.mu.requires_grad and rec.sigma.requires_grad):
            raise ValueError(
                "the network's reconstruction in TTT mode is detached from the trained "
                "parameters (the masked-reconstruction term would train nothing)"
            )
        return loss + cfg.lambda_uss * uss_loss(rec.mu, rec.sigma, state["target"], mask)


PHOTO = Photometric()
"""The ``photo`` term."""
USS = MaskedReconstruction()
"""The ``uss`` term."""

__all__ = ["PHOTO", "USS", "MaskedReconstruction", "Photometric"]
