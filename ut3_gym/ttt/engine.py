"""The TTT engine: adapt the Y-network to the frame in front of it, deterministically.

Objectives (``mae``, ``photo``, ``photo+mae``) are records of :mod:`ut3_gym.ttt.objectives`: which
loss terms a step sums (each a record of ``LOSS_TERMS``, computed by :mod:`ut3_gym.ttt.terms`),
which submodules train, and the fallback on a frame without a predecessor (reported by
:class:`Adaptation`).

Init modes are the caller's choice of starting weights: ``scratch`` passes the source weights,
``warm`` the current adapted ones; ``reset`` is loading the source weights.

Determinism: the only randomness is the patch masks, drawn from a generator seeded by (stream
seed, frame index, step) (:func:`ut3_gym.model.inference.mask_seed`); the optimizer is created
fresh for each adaptation. The adapted weights are a pure function of (initial weights, frames,
k): bitwise identical on the CPU with fixed threads. Ground truth never enters: the engine's
inputs are images, intrinsics and odometry only.
"""

from __future__ import annotations

import copy
import hashlib
import json
import time
from dataclasses import asdict, dataclass
from typing import Annotated, Any, NamedTuple

import numpy as np
import torch
from pydantic import Field
from torch import Tensor, nn

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.schema import BOUNDS, SchemaError, check_call, check_frame_size
from ut3_gym.model.checkpoint import SourceModel
from ut3_gym.model.inference import Inference, frame_masks, infer, sound, to_tensor
from ut3_gym.model.protocol import DepthModel
from ut3_gym.ttt.frames import Frame, check_frame
from ut3_gym.ttt.objectives import LOSS_TERMS, Objective, get_objective

StateDict = dict[str, Tensor]

_Weight = Annotated[float, Field(ge=0.0, le=100.0, allow_inf_nan=False)]
"""A loss weight: finite, in [0, 100]."""


class DivergedError(FloatingPointError):
    """A prediction or adapted weights that are not finite: adaptation diverged. Never scored
    (a NaN depth would otherwise read as "no ground truth" and earn the cost-only reward)."""


def _why(step: int, cfg: TTTConfig) -> str:
    """Why TTT step ``step`` (0-based) met a non-finite value."""
    if step == 0:
        return (
            "before any update: the network itself gives non-finite values on this frame "
            "(its starting weights or its forward pass are not sound)"
        )
    return f"adaptation diverged (TTT {cfg}); lower lr"


@dataclass(frozen=True)
class TTTConfig:
    """Optimizer, loss weights and BatchNorm policy of test-time training.

    The defaults were chosen by measurement on this world (``docs/RESULTS.md``, *TTT*;
    ``python benchmarks/ttt_sweep.py``).
    """

    objective: str = "photo+mae"
    """A registered objective's name (:data:`ut3_gym.ttt.objectives.OBJECTIVES`)."""
    lr: Annotated[float, Field(gt=0.0, le=BOUNDS["lr"].hi, allow_inf_nan=False)] = 1e-5
    """Adam learning rate, in (0, 10] (measured: 1e-4 and above hurt Clear by ≥ 28 % at
    k = 16)."""
    bn_momentum: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] | None = 0.3
    """BatchNorm during TTT: train mode with this running-statistics momentum (a statistics
    refresh towards the frame); ``None`` keeps BatchNorm in eval mode (frozen statistics)."""
    params: str = "all"
    """``all`` trains every parameter of the objective's modules; ``norm`` only BatchNorm affine
    parameters of the encoder plus the heads (Tent-like)."""
    lambda_photo: _Weight = 1.0
    """Weight of the photometric term."""
    lambda_uss: _Weight = 0.5
    """Weight of L_uSS (as in pretraining)."""
    smoothness: _Weight = 1e-3
    """Edge-aware smoothness weight (monodepth2)."""

    def __post_init__(self) -> None:
        # The schema layer: strict types and the ranges above, one line naming the field.
        for name in ("lr", "bn_momentum", "lambda_photo", "lambda_uss", "smoothness"):
            value = getattr(self, name)  # 1, 1.0, np.float64(1), array(1.0): one setting
            if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
                value = value.item()
            if isinstance(value, int | float | np.integer | np.floating) and not isinstance(
                value, bool | np.bool_
            ):
                try:
                    object.__setattr__(self, name, float(value) + 0.0)  # −0.0 is 0.0
                except OverflowError:  # 10**400: no float; the range check names it
                    raise SchemaError(
                        f"TTTConfig: {name} is an integer of {len(str(abs(value)))} digits; "
                        "valid: lr in (0, 10], bn_momentum in [0, 1], weights in [0, 100]"
                    ) from None
        check_call(type(self), asdict(self), "TTTConfig")
        objective = get_objective(self.objective)  # an unknown name lists the registered ones
        weights = [w for term in objective.losses for w in LOSS_TERMS[term].weights]
        fields = asdict(self)
        if unknown := sorted(
            {w for w in weights if w not in fields or w in ("objective", "params")}
        ):
            raise SchemaError(
                f"TTTConfig: objective {self.objective!r} weights its terms by {unknown}: no "
                f"weights of TTTConfig; valid: {sorted(fields)}"
            )
        if weights and not any(getattr(self, w) for w in weights):
            raise SchemaError(
                f"TTTConfig: {', '.join(f'{w} = 0' for w in weights)}: objective "
                f"{self.objective!r} would add nothing to its loss (TTT would train on 0)"
            )
        if self.params not in ("all", "norm"):
            raise SchemaError(f"TTTConfig: params must be 'all' or 'norm', got {self.params!r}")

    def digest(self) -> str:
        """A stable hash of the configuration (keys tables)."""
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:16]


class Adaptation(NamedTuple):
    """Result of :meth:`TTTEngine.adapt`."""

    state: StateDict
    """The adapted weights (a fresh copy)."""
    losses: list[float]
    """Total loss before each step."""
    fell_back: bool
    """``True`` when the objective needs a pair but the frame had no predecessor (its fallback,
    ``mae`` for the photometric ones, was used)."""
    ms: float
    """[ms] wall-clock of the k steps."""


def _bn_layers(model: Any) -> list[nn.modules.batchnorm._BatchNorm]:
    return [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]


class TTTEngine:
    """Holds a working copy of the network and adapts it; never touches the source weights."""

    def __init__(self, source: SourceModel, config: TTTConfig | None = None) -> None:
        if not isinstance(source, SourceModel):
            raise TypeError(
                f"TTTEngine: source is a {type(source).__name__}; valid: a SourceModel "
                "(ut3_gym.model.checkpoint.source_model() or source_from_model(your network))"
            )
        if config is not None and not isinstance(config, TTTConfig):
            raise TypeError(f"TTTEngine: config is a {type(config).__name__}; valid: a TTTConfig")
        self.source = source
        self.config = config or TTTConfig()
        self.model: DepthModel = copy.deepcopy(source.model)
        self.model.eval()
        self.source_state: StateDict = {
            k: v.detach().clone() for k, v in source.model.state_dict().items()
        }
        self._bn = _bn_layers(self.model)
        self._source_finite = False  # set once load() has checked the source weights
        self.precompute = True
        """Compute the depth-independent photometric terms once per frame (bitwise the same
        result as recomputing them every step, which ``False`` does: the reference of
        ``ut3-gym bench ttt``)."""

    # -- weights -------------------------------------------------------------------------
    @checked
    def load(self, state: StateDict) -> None:
        """Make ``state`` the working weights (copied in): the network's very keys and shapes
        (a ``ValueError`` naming the first that differ otherwise)."""
        own = self.source_state  # a dict of tensors: @checked
        missing, extra = sorted(set(own) - set(state)), sorted(set(state) - set(own))
        odd = [
            k
            for k in own
            if k in state
            and (getattr(state[k], "shape", None), getattr(state[k], "dtype", None))
            != (own[k].shape, own[k].dtype)
        ]
        if missing or extra or odd:
            raise ValueError(
                f"weights are not this network's: missing {missing[:3]}, unknown {extra[:3]}, "
                f"of another shape or dtype {odd[:3]} (give a state() of this engine, or None)"
            )
        checked_source = state is own and self._source_finite  # its copy never changes
        bad = [] if checked_source else [
            k for k, v in state.items() if v.is_floating_point() and not v.isfinite().all()
        ]  # fmt: skip
        if bad:  # ≈ 2 ms for the shipped network, against ≈ 30 ms a TTT step
            whose = (
                "the source weights (before any TTT): the network itself is not sound"
                if state is self.source_state
                else "adapted weights that diverged (lower lr) or weights of an unsound network"
            )
            raise DivergedError(f"weights {bad[:3]} are not finite: {whose}")
        self._source_finite = self._source_finite or state is own
        self.model.load_state_dict(state)

    def state(self) -> StateDict:
        """A copy of the working weights."""
        return {k: v.detach().clone() for k, v in self.model.state_dict().items()}

    # -- inference -----------------------------------------------------------------------
    @checked
    def infer(self, rgb: np.ndarray, stream_seed: int, frames: list[int]) -> Inference:
        """Depth and raw entropy statistics of frames ``rgb`` [B, H, W, 3] under the working
        weights (observation masks of (stream_seed, frame))."""
        x = to_tensor(rgb)
        check_frame_size(x.shape[2], x.shape[3], f"infer: stream {stream_seed}'s frames")
        if len(frames) != x.shape[0]:
            raise ValueError(
                f"infer: {x.shape[0]} images but frames {list(frames)[:5]} ({len(frames)} "
                "indices); valid: one frame index per image"
            )
        self.source.check_size(x.shape[2], x.shape[3], f"stream {stream_seed}'s frames")
        masks = frame_masks(self.model, stream_seed, frames, -1, x.shape[2], x.shape[3])
        out = infer(self.model, x, masks)
        if not (sound(out.depth) and torch.isfinite(out.stats).all()):
            raise DivergedError(
                f"stream {stream_seed}: the prediction of frames {frames} is not finite and "
                "positive — "
                f"the network's weights give non-finite values: TTT diverged (TTT {self.config}; "
                "lower lr) or, before any TTT, the source network's own weights are not sound"
            )
        return out

    # -- adaptation ----------------------------------------------------------------------
    def _trainable(self, objective: Objective) -> list[nn.Parameter]:
        m = self.model
        out: list[nn.Parameter] = []
        for name in objective.trains:
            module: nn.Module = getattr(m, name)
            if name == "encoder" and self.config.params == "norm":
                out += [p for b in _bn_layers(module) for p in (b.weight, b.bias)]
            else:
                out += list(module.parameters())
        return out

    def _set_mode(self, objective: Objective) -> None:
        m = self.model
        m.eval()
        for p in m.parameters():
            p.requires_grad_(False)
        for p in self._trainable(objective):
            p.requires_grad_(True)
        if self.config.bn_momentum is not None:
            for bn in self._bn:
                bn.train()
                bn.momentum = self.config.bn_momentum

    def _set_bn_momentum(self, momentum: float) -> None:
        for bn in self._bn:
            bn.momentum = momentum

    @checked
    def adapt(self, frame: Frame, k: int, init: StateDict | None = None) -> Adaptation:
        """Run k TTT steps on ``frame`` starting from ``init`` (default: the source weights).

        The working weights are left at the adapted state, which is also returned.
        """
        return self.adapt_many(frame, (k,), init)[k]

    @checked
    def adapt_many(
        self, frame: Frame, ks: tuple[int, ...] | list[int], init: StateDict | None = None
    ) -> dict[int, Adaptation]:
        """TTT-k for every k in ``ks`` in one run of max(ks) steps, snapshotting after step k.

        Exact: step i uses the same mask and the same fresh optimizer trajectory whatever the
        final k, so TTT-8 is the 8-step prefix of TTT-16. The working weights end at max(ks).
        """
        if not ks or min(ks) < 0 or max(ks) > BOUNDS["k"].hi:  # whole counts: @checked
            raise SchemaError(
                f"ks must be whole step counts in 0 … {int(BOUNDS['k'].hi)}, got {list(ks)}"
            )
        check_frame(frame)
        h, w = np.shape(frame.rgb)[:2]
        self.source.check_size(h, w, f"stream {frame.stream_seed}'s frames")
        ks = sorted(set(int(k) for k in ks))
        k = ks[-1]
        self.load(init if init is not None else self.source_state)
        cfg = self.config
        requested = get_objective(cfg.objective)
        objective = requested.for_frame(paired=frame.prev_rgb is not None)
        fell_back = objective is not requested
        results: dict[int, Adaptation] = {}
        if ks[0] == 0:
            results[0] = Adaptation(self.state(), [], fell_back, 0.0)
        if k == 0:
            return results
        t0 = time.perf_counter()
        self._set_mode(objective)
        params = [p for p in self.model.parameters() if p.requires_grad]
        opt = torch.optim.Adam(params, lr=cfg.lr, fused=True)  # ~3 ms/step cheaper on CPU
        x = to_tensor(frame.rgb)  # [1, 3, H, W]
        terms = [LOSS_TERMS[name].resolve() for name in objective.losses]
        states = [term.prepare(self, frame, x, k) for term in terms]
        seed, t = frame.stream_seed, frame.frame
        losses = []
        for i in range(k):
            loss = torch.zeros(())
            try:
                for term, state in zip(terms, states, strict=True):
                    loss = term.add(loss, self, x, state, i, objective)
            except FloatingPointError as e:
                raise DivergedError(
                    f"stream {seed} frame {t}: TTT step {i + 1} of {k}: {e} — {_why(i, cfg)}"
                ) from None
            except ValueError as e:  # a term's refusal of what the network gave
                raise ValueError(f"stream {seed} frame {t}: TTT step {i + 1} of {k}: {e}") from None
            except Exception as e:  # a network that fails in TTT's mode only (any error)
                raise ValueError(
                    f"stream {seed} frame {t}: TTT step {i + 1} of {k}: the network's forward "
                    "pass in TTT mode (BatchNorm layers in train mode; check_model checks eval "
                    f"mode) failed: {type(e).__name__}: {' '.join(str(e).split())[:300]}"
                ) from e
            if not loss.requires_grad:  # depth detached from the weights in TTT's mode
                raise ValueError(
                    f"stream {seed} frame {t}: TTT step {i + 1} of {k}: the loss does not depend "
                    "on the trained parameters (the network's output is detached in TTT mode)"
                )
            losses.append(loss.item())
            if not np.isfinite(losses[-1]):  # before backward: torch may crash on it
                raise DivergedError(
                    f"stream {seed} frame {t}: TTT step {i + 1} of {k} has loss {losses[-1]} — "
                    f"{_why(i, cfg)}"
                )
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if i + 1 in ks:
                ms = (time.perf_counter() - t0) * 1000.0
                results[i + 1] = Adaptation(self.state(), list(losses), fell_back, ms)
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.model.eval()
        return results
