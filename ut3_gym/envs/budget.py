"""A compute budget (``UT3StreamBudget-<Task>-v0``): adaptation may spend a fixed overhead of
device time per episode, then must stop (Tempora's amortised utility), and its exact oracle.

The budget is counted in whole :data:`BUDGET_TICK_MS` units of the profile's device, so that
the oracle's dynamic program has an integer budget axis and gives exactly the env's return.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from gymnasium import spaces
from pydantic import Field

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.schema import BOUNDS, check_call
from ut3_gym.envs.common import OBS_NAMES, ResetNeeded, action_index, check_can_step
from ut3_gym.envs.lam import UT3StreamEnv
from ut3_gym.replay.oracle import check_solvable
from ut3_gym.replay.tables import Table, held_rows, row_of

BUDGET_OBS_NAMES = (*OBS_NAMES, "budget_left")
"""Observation layout: the λ env's eight fields, then the fraction of the budget left."""
BUDGET_TICK_MS = 10.0
"""[ms of the profile's device] the budget's unit: an action's overhead is charged in whole
units (rounded, at least one); at the reference profile a pass is 1 unit, TTT-16 48."""
DEFAULT_BUDGET_FRAMES = 0.2
"""The default budget: the overhead of TTT-16 on this fraction of an episode's frames."""
BudgetMs = Annotated[
    float, Field(ge=BOUNDS["budget_ms"].lo, le=BOUNDS["budget_ms"].hi, allow_inf_nan=False)
]
"""[ms] A budget of device time per episode."""
Fraction = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
"""[-] A fraction of an episode's frames."""


class UT3StreamBudgetEnv(UT3StreamEnv):
    """
    ## Description

    The budget protocol: the λ env's clock (one step a frame; TTT-k adapts on frame t and frame
    t is scored under the adapted weights) without a λ. Adaptation's *overhead* — what an
    action costs beyond the frame's inference pass (TTT-k: k steps and a second pass; reset: a
    pass) — is paid from a budget of device time per episode. Once the budget cannot pay an
    action, that action is masked and acts as skip.

    ## Order of events

    - Frame t is observed under the held weights W (its pass), then the agent acts: skip;
      TTT-k (paid ⌈overhead⌉ from the budget, then frame t is scored under the adapted
      weights); reset (a pass, paid; at the source weights reset is skip and costs nothing).
    - An action the budget cannot pay is skip. The observation of frame t + 1 carries the
      fraction of the budget left.
    - Overheads are the device profile's, rounded to whole :data:`BUDGET_TICK_MS` units.

    ## Action Space

    As :class:`~ut3_gym.envs.lam.UT3StreamEnv`: ``Discrete(7)``, 0 skip, 1–5 TTT-k with
    k ∈ (1, 2, 4, 8, 16), 6 reset.

    ## Observation Space

    ``Box(9,)`` float32: the λ env's eight fields, then ``budget_left`` ∈ [0, 1].

    ## Rewards

    ``reward = −abs_rel`` of frame t (0 without ground truth); no λ. ``info`` adds ``masked`` (a
    requested action the budget could not pay, played as skip), ``spent_units``, ``budget_left``
    (units) and ``action_mask`` (the actions the budget can pay at the next frame).

    ## Arguments

    Those of :class:`~ut3_gym.envs.lam.UT3StreamEnv` (no ``lam``; ``cost`` must be ``profile``),
    plus ``budget_ms`` [ms] per episode (counted in whole :data:`BUDGET_TICK_MS` units, rounded
    down), or ``budget_frames``: the overhead of TTT-16 on that fraction of the episode's frames
    (default :data:`DEFAULT_BUDGET_FRAMES`; ``UT3StreamBudgetLow`` ids set 0.05); not both: a
    ``budget_ms`` with another ``budget_frames`` than the default is refused.

    >>> import gymnasium as gym
    >>> import ut3_gym
    >>> env = gym.make("ut3_gym:UT3StreamBudget-Night-v0", split="test", backend="table")
    >>> obs, info = env.reset(options={"stream_seed": 1})
    >>> obs.shape, info["budget_left"]  # 20 % of 100 frames at TTT-16: 20 × 48 units
    ((9,), 960)

    ## Version History

    - v0: initial release.
    """

    obs_names = BUDGET_OBS_NAMES
    trace_info = ("masked", "spent_units")

    def __init__(
        self,
        task: Any = "Night",
        *,
        budget_ms: BudgetMs | None = None,
        budget_frames: Fraction = DEFAULT_BUDGET_FRAMES,
        cost: str = "profile",
        **kwargs: Any,
    ) -> None:
        if cost != "profile":
            raise ValueError(
                f"the budget is device time of a profile; cost={cost!r} is not supported "
                "(valid: 'profile')"
            )
        if "lam" in kwargs:
            raise TypeError("the budget clock has no λ: its reward is −abs_rel per frame")
        mine = {"task": task, "budget_ms": budget_ms, "budget_frames": budget_frames}
        check_call(UT3StreamBudgetEnv.__init__, mine, f"{type(self).__name__}({task})")
        if budget_ms is not None and budget_frames != DEFAULT_BUDGET_FRAMES:
            raise ValueError(
                f"pass budget_ms or budget_frames, not both (got budget_ms={budget_ms!r} and "
                f"budget_frames={budget_frames!r}; a UT3StreamBudgetLow id sets budget_frames="
                "0.05 itself: give budget_ms to a UT3StreamBudget-<Task>-v0 id)"
            )
        self.budget_ms = budget_ms  # set first: the base's errors name the id these select
        self.budget_frames = budget_frames
        self._units: dict[tuple[bool, int, bool], int] = {}  # see units()
        super().__init__(task, lam=0.0, cost="profile", **kwargs)
        base = self.observation_space
        assert isinstance(base, spaces.Box)
        lo = np.concatenate([base.low, np.zeros(1, np.float32)])
        hi = np.concatenate([base.high, np.ones(1, np.float32)])
        self.observation_space = spaces.Box(lo, hi, dtype=np.float32)

    def units(self, t: int, a: int, held_source: bool) -> int:
        """Budget units action ``a`` costs at frame ``t`` (0 for skip, and for reset at the
        source weights). A profile's costs differ only on a stream's first frame (its objective
        falls back there), so they are computed once per case, not on every step."""
        key = (t == 0, a, held_source)
        units = self._units.get(key)
        if units is None:
            units = self._units[key] = overhead_units(self, t, a, held_source)
        return units

    def budget_units(self, n_frames: int) -> int:
        """The episode's budget in units."""
        if self.budget_ms is not None:  # whole units, rounded down (5 ms buys nothing)
            return int(self.budget_ms // BUDGET_TICK_MS)
        return round(self.budget_frames * n_frames * self.units(1, len(self.ks), False))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = super().reset(seed=seed, options=options)
        self._budget = self.budget_units(self._T)
        where = f"{type(self).__name__}({self.spec_task.name}, profile {self.profile.name})"
        check_oracle_size(self.unit_table(), self._budget, len(self.ks), where)
        self._left = self._budget
        info.update(budget_left=self._left, action_mask=self.action_masks())
        left = np.array([1.0 if self._budget else 0.0], np.float32)  # as step() reports it
        return np.concatenate([obs, left]), info

    def action_masks(self) -> np.ndarray:
        """[n_actions] int8: 1 where the budget can pay the action at the next frame."""
        if getattr(self, "_left", None) is None:
            raise ResetNeeded("call reset() before action_masks()")
        t = min(self._t, self._T - 1)
        source = self._label is None
        costs = [self.units(t, a, source) for a in range(self._n_actions)]
        return np.array([c <= self._left for c in costs], np.int8)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        check_can_step(self)
        a = action_index(action, self._n_actions)
        spend = self.units(self._t, a, self._label is None)
        masked = spend > self._left
        if masked:
            a, spend = 0, 0
        obs, reward, terminated, truncated, info = super().step(a)
        self._left -= spend
        info.update(
            masked=masked, spent_units=spend, budget_left=self._left,
            action_mask=self.action_masks(),
        )  # fmt: skip
        left = np.array([self._left / self._budget if self._budget else 0.0], np.float32)
        return np.concatenate([obs, left]), reward, terminated, truncated, info

    def optimal_actions(self) -> np.ndarray:
        """[T] the budget oracle's actions for the current episode (its table)."""
        return solve_budget(self.table(), self.unit_table(), self._budget)[0]

    def unit_table(self) -> np.ndarray:
        """[T, n_actions] units each action costs at each frame away from the source weights
        (reset at the source costs nothing)."""
        return np.array(
            [[self.units(t, a, False) for a in range(self._n_actions)] for t in range(self._T)]
        )

    @property
    def oracle_inputs(self) -> dict[str, Any]:
        """What the oracle's decisions depend on besides the table (the board caches them)."""
        return {"budget_units": self._budget, "units": self.unit_table()[:2].tolist()}


def overhead_units(env: UT3StreamEnv, t: int, a: int, held_source: bool) -> int:
    """Whole :data:`BUDGET_TICK_MS` units of action ``a``'s overhead at frame ``t`` on
    ``env``'s profile: its step cost less a skip's (0 for skip and for reset at the source)."""
    n = env._n_actions
    if a == 0 or (a == n - 1 and held_source):
        return 0
    k = env.ks[a - 1] if a < n - 1 else 0
    cost = env.profile.step_cost_ms(env.objective, t, True, k)
    base = env.profile.step_cost_ms(env.objective, t, False, 0)
    return max(1, round((cost - base) / BUDGET_TICK_MS))


ORACLE_MAX_CELLS = 1 << 30
"""The budget oracle's decisions are int8 cells [states, budget axis] (1 GiB at most)."""


def budget_axis(units: np.ndarray, budget: int) -> int:
    """[units] The budget oracle's axis: the budget, capped where it can no longer bind (more
    than every frame's dearest action can never be spent); ``units`` [T, n_actions] (int64
    products had overflowed into an axis of 0, an all-skip "optimum")."""
    return min(int(budget), int(units[:, 1:].max(initial=0)) * len(units))  # Python ints: exact


def check_oracle_size(units: np.ndarray, budget: int, n_k: int, what: str) -> None:
    """Refuse a budget whose exact oracle would exceed :data:`ORACLE_MAX_CELLS` (a profile of
    huge costs counts its budget in millions of :data:`BUDGET_TICK_MS` units)."""
    T, B = len(units), budget_axis(units, budget)
    cells = (T + n_k * T * (T - 1) // 2) * (B + 1)
    if cells > ORACLE_MAX_CELLS:
        raise ValueError(
            f"{what}: its budget spans {B} units of {BUDGET_TICK_MS:g} ms over {T} frames, "
            f"whose exact oracle needs {cells / 2**30:.1f} GiB (at most "
            f"{ORACLE_MAX_CELLS / 2**30:.0f}); lower budget_ms or budget_frames, or use a "
            "profile of smaller costs"
        )


@checked
def solve_budget(
    table: Table, units: np.ndarray, budget: Annotated[int, Field(ge=0)]
) -> tuple[np.ndarray, float]:
    """The return-maximizing actions [T] and return of the table's stream under a budget of
    ``budget`` units (``units`` [T, n_actions], as :meth:`UT3StreamBudgetEnv.unit_table`), by
    exact dynamic programming backward over frames on the budget's integer axis:

        V_t(W, b) = max( −abs_rel(W, t) + V_{t+1}(W, b),
                         max_k −abs_rel((t, k), t) + V_{t+1}((t, k), b − c_t(k)),
                         −abs_rel(source, t) + V_{t+1}(source, b − c_t(reset)) )   (W ≠ source)

    vectorized over the held weights W and b ∈ [0, budget] (capped where it can no longer
    bind). TTT and reset do not depend on W (scratch), so each costs one row per frame.
    """
    check_solvable(table, "solve_budget")
    T, ks = table.T, table.key.ks
    nk = len(ks)
    if not (units.dtype.kind in "iu" and units.shape == (T, nk + 2) and (units >= 0).all()):
        raise ValueError(
            f"solve_budget: units are {units.dtype} {units.shape}; valid: whole units ≥ 0 of "
            f"shape ({T}, {nk + 2}) (frames, actions: UT3StreamBudgetEnv.unit_table)"
        )
    check_oracle_size(units, budget, nk, "solve_budget")
    B = budget_axis(units, budget)
    abs_rel = np.nan_to_num(np.asarray(table.data[:, 0], np.float64), nan=0.0)
    V = np.zeros((1 + nk * T, B + 1))
    choices: list[np.ndarray] = [np.zeros(0)] * T
    for t in range(T - 1, -1, -1):
        L = 1 + nk * t
        err = abs_rel[held_rows(T, nk, t)]
        skip = V[:L] - err[:, None]  # [L, B + 1]
        # A change (TTT-k, reset) does not depend on the held weights: one row per action.
        change = np.full(B + 1, -np.inf)  # the best change away from the source
        arg = np.zeros(B + 1, np.int8)
        change0, arg0 = change.copy(), arg.copy()  # at the source (reset is skip there)
        for a in range(1, nk + 2):
            c = int(units[t, a])
            if c > B:
                continue
            if a <= nk:
                row, nxt = row_of(T, nk, t, a - 1, t), 1 + t * nk + (a - 1)
            else:
                row, nxt = t, 0  # reset: the source's row of frame t
            value = np.full(B + 1, -np.inf)
            value[c:] = -abs_rel[row] + V[nxt, : B + 1 - c]
            better = value > change
            change, arg = np.where(better, value, change), np.where(better, a, arg)
            if a <= nk:
                change0, arg0 = change.copy(), arg.copy()
        other = np.vstack([change0, np.broadcast_to(change, (L - 1, B + 1))])
        which = np.vstack([arg0, np.broadcast_to(arg, (L - 1, B + 1))])
        better = other > skip  # ties: skip
        V = np.where(better, other, skip)
        choices[t] = np.where(better, which, 0).astype(np.int8)
    actions = np.zeros(T, np.int64)
    w, b = 0, B
    for t in range(T):
        a = int(choices[t][w, b])
        actions[t] = a
        if a:
            b -= int(units[t, a])
            w = 1 + t * nk + (a - 1) if a <= nk else 0
    return actions, float(V[0, B])


__all__ = [
    "BUDGET_OBS_NAMES",
    "BUDGET_TICK_MS",
    "DEFAULT_BUDGET_FRAMES",
    "UT3StreamBudgetEnv",
    "budget_axis",
    "check_oracle_size",
    "overhead_units",
    "solve_budget",
]
