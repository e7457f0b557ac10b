"""TTT objectives as records: which losses, which modules train, what a frame must provide.

One :class:`Objective` per objective, looked up by name (:func:`get_objective`); the TTT engine,
task specs, device profiles, the CLI, the TTT curves and the benchmarks read these records and
compare no objective names of their own. Adding an objective is one :func:`register_objective`
call; a new loss term is one object with ``prepare`` and ``add`` (as :mod:`ut3_gym.ttt.terms`)
and one :func:`register_loss_term` call. Profiles calibrated before it still load, and charge it
once it is calibrated.

Objectives (UT³ §3 and Table 2):

- ``mae``: L_uSS (eq. 5) on a masked copy of the current frame; E and S trainable, T frozen.
- ``photo``: monodepth2 self-supervision on (previous → current) with the stream's known
  ego-motion as the pose; E and T trainable. On a stream's first frame (or without poses) there
  is no pair: the step falls back to ``mae``.
- ``photo+mae``: both; E, T and S trainable (the paper's best, the default).

>>> get_objective("photo").fallback, get_objective("photo+mae").losses
('mae', ('photo', 'uss'))
"""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass
from typing import Any

from ut3_gym._internal.registry import Registry


@dataclass(frozen=True)
class LossTerm:
    """One TTT loss term: a name objectives list and the object that computes it."""

    name: str
    """Its name in an objective's ``losses``, e.g. ``uss``."""
    implementation: str
    """``"package.module:attr"`` of an object with ``prepare`` and ``add``
    (:mod:`ut3_gym.ttt.terms`), imported when a step first needs it."""
    needs_pair: bool = False
    """It needs the previous frame and the relative pose."""
    description: str = ""
    weights: tuple[str, ...] = ()
    """The :class:`~ut3_gym.ttt.engine.TTTConfig` fields that weight it (all 0: it adds
    nothing, and an objective of such terms only is refused)."""

    def resolve(self) -> Any:
        """The term's implementation object."""
        module, _, attr = self.implementation.partition(":")
        return getattr(importlib.import_module(module), attr)


LOSS_TERMS: Registry[LossTerm] = Registry("loss term")
"""Registered loss terms by name."""


def register_loss_term(term: LossTerm) -> LossTerm:
    """Add ``term`` to :data:`LOSS_TERMS` (then objectives may list it): its implementation
    reads ``module:attr`` (a ``ValueError`` otherwise; the engine checks its weights against
    :class:`~ut3_gym.ttt.engine.TTTConfig` when it first builds the term)."""
    ref = term.implementation
    if not (isinstance(ref, str) and re.fullmatch(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*", ref)):
        raise ValueError(f"loss term {term.name!r}: implementation {ref!r}; valid: 'module:attr'")
    return LOSS_TERMS.register(term)


register_loss_term(
    LossTerm(
        "photo",
        "ut3_gym.ttt.terms:PHOTO",
        needs_pair=True,
        description="photometric reprojection + edge-aware smoothness",
        weights=("lambda_photo", "smoothness"),
    )
)
register_loss_term(
    LossTerm(
        "uss",
        "ut3_gym.ttt.terms:USS",
        description="L_uSS on a masked copy (eq. 5)",
        weights=("lambda_uss",),
    )
)
LOSSES = tuple(LOSS_TERMS)
"""The shipped loss terms' names (:data:`LOSS_TERMS` holds those registered since)."""
MODULES = ("encoder", "depth_head", "ss_head")
"""Submodules of the network (:class:`ut3_gym.model.protocol.DepthModel`) an objective trains."""


@dataclass(frozen=True)
class Objective:
    """One TTT objective."""

    name: str
    """Its name in task files, configs and profiles, e.g. ``photo+mae``."""
    losses: tuple[str, ...]
    """Loss terms summed each step, in this order, among :data:`LOSS_TERMS`."""
    trains: tuple[str, ...]
    """Submodules whose parameters train, among :data:`MODULES` (in this order)."""
    needs_pair: bool
    """It needs the previous frame and the relative pose (``Frame.prev_rgb``)."""
    fallback: str | None = None
    """The objective used instead on a frame without a predecessor (``needs_pair`` only)."""
    description: str = ""

    def __post_init__(self) -> None:
        bad = [x for x in self.losses if x not in LOSS_TERMS] or [
            m for m in self.trains if m not in MODULES
        ]
        if bad or not self.losses or not self.trains:
            raise ValueError(
                f"objective {self.name!r}: losses among {tuple(LOSS_TERMS)} and trains among "
                f"{MODULES} (at least one each), got {self.losses} and {self.trains}"
            )
        if self.needs_pair and self.fallback is None:
            raise ValueError(f"objective {self.name!r} needs a pair: name its fallback")
        if len(set(self.losses)) != len(self.losses) or len(set(self.trains)) != len(self.trains):
            raise ValueError(
                f"objective {self.name!r}: each loss and submodule once, got {self.losses} and "
                f"{self.trains}"
            )
        if self.fallback is not None and (self.fallback == self.name or not self.needs_pair):
            raise ValueError(
                f"objective {self.name!r}: fallback {self.fallback!r}; valid: another "
                "objective, for an objective that needs a pair only"
            )

    def uses(self, loss: str) -> bool:
        """Whether loss term ``loss`` (one of :data:`LOSS_TERMS`) is part of the objective."""
        return loss in self.losses

    def for_frame(self, paired: bool) -> Objective:
        """The objective that runs on a frame with (``paired``) or without a predecessor."""
        if self.needs_pair and not paired:
            return get_objective(str(self.fallback))
        return self


OBJECTIVES: Registry[Objective] = Registry("objective")
"""Registered objectives by name, in registration order (the order curves, calibration and
benchmarks list them in)."""


def register_objective(objective: Objective) -> Objective:
    """Add ``objective`` to :data:`OBJECTIVES` (a different one of the same name is an error)."""
    return OBJECTIVES.register(objective)


def get_objective(name: str) -> Objective:
    """The registered objective ``name``; an unknown one names the valid ones."""
    return OBJECTIVES.lookup(name)


register_objective(
    Objective(
        "photo+mae",
        ("photo", "uss"),
        ("encoder", "depth_head", "ss_head"),
        needs_pair=True,
        fallback="mae",
        description="photometric + L_uSS (the default)",
    )
)
register_objective(
    Objective("mae", ("uss",), ("encoder", "ss_head"), needs_pair=False, description="L_uSS")
)
register_objective(
    Objective(
        "photo",
        ("photo",),
        ("encoder", "depth_head"),
        needs_pair=True,
        fallback="mae",
        description="photometric self-supervision",
    )
)

__all__ = [
    "LOSSES",
    "LOSS_TERMS",
    "MODULES",
    "OBJECTIVES",
    "LossTerm",
    "Objective",
    "get_objective",
    "register_loss_term",
    "register_objective",
]
