"""Loss terms are registry records: a term registered from a test module (its object and one
``register_loss_term``) is summed by the engine for an objective that lists it, with no edit
to the engine; the shipped terms keep the adapted weights bitwise the same."""

from __future__ import annotations

from typing import Any

import torch

from ut3_gym.model.checkpoint import load_checkpoint
from ut3_gym.ttt.engine import TTTConfig, TTTEngine
from ut3_gym.ttt.frames import frame_from_stream
from ut3_gym.ttt.objectives import (
    LOSS_TERMS,
    OBJECTIVES,
    LossTerm,
    Objective,
    register_loss_term,
    register_objective,
)
from ut3_gym.world.stream import make_stream


class Nothing:
    """A term that adds nothing: the objective it joins adapts exactly as without it."""

    def prepare(self, engine: Any, frame: Any, x: torch.Tensor, steps: int) -> None:
        return None

    def add(self, loss, engine, x, state, step, objective):
        return loss


class WeightDecay:
    """A term that pulls the trainable weights to zero."""

    def prepare(self, engine: Any, frame: Any, x: torch.Tensor, steps: int) -> None:
        return None

    def add(self, loss, engine, x, state, step, objective):
        params = [p for p in engine.model.parameters() if p.requires_grad]
        return loss + 1e-2 * sum((p**2).sum() for p in params)


NOTHING, DECAY = Nothing(), WeightDecay()


def test_a_registered_term_is_summed_without_editing_the_engine() -> None:
    torch.set_num_threads(1)
    added = []
    try:
        for name, ref in (("nothing", "NOTHING"), ("decay", "DECAY")):
            register_loss_term(LossTerm(name, f"{__name__}:{ref}"))
            register_objective(
                Objective(f"mae+{name}", ("uss", name), ("encoder", "ss_head"), needs_pair=False)
            )
            added.append(name)
        source, stream = load_checkpoint(), make_stream("Night", 3, length=2)
        states = {}
        for objective in ("mae", "mae+nothing", "mae+decay"):
            engine = TTTEngine(source, TTTConfig(objective=objective))
            states[objective] = engine.adapt(frame_from_stream(stream, 1), 2).state
    finally:  # the registries are the process's: leave them as shipped
        for name in added:
            del OBJECTIVES[f"mae+{name}"], LOSS_TERMS[name]
    same = states["mae"], states["mae+nothing"]
    assert all(torch.equal(same[0][k], same[1][k]) for k in same[0])
    decayed = states["mae+decay"]
    assert any(not torch.equal(states["mae"][k], decayed[k]) for k in decayed)


def test_an_objective_naming_an_unregistered_term_is_refused() -> None:
    import pytest

    with pytest.raises(ValueError, match="losses among"):
        Objective("bad", ("no-such-term",), ("encoder",), needs_pair=False)
