"""The clairvoyant oracle: the return-maximizing schedule of a stream, by exact dynamic
programming over the table's weight states.

At frame t the weights are the source (label ``None``) or (j, k) with j < t. Skip keeps the
label, TTT-k makes it (t, k) — whatever the label was (scratch) — and reset makes it the source.
So V_t(L) = max(skip(L) + V_{t+1}(L), max_k ttt_k + V_{t+1}((t, k)), reset(L) + V_{t+1}(source)),
O(T²·|K|) work, vectorized per frame. It is the leaderboard's upper bound, not a competitor.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any, NamedTuple

import numpy as np
from pydantic import Field

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.schema import check_ks
from ut3_gym.replay.storage import check_cells
from ut3_gym.replay.tables import Table, held_rows, row_of
from ut3_gym.ttt.cost import DeviceProfile

if TYPE_CHECKING:
    from ut3_gym.ttt.clock import Clock

Lam = Annotated[float, Field(ge=0.0, le=1e6, allow_inf_nan=False)]
"""[1/ms] An oracle's price of device time: finite, 0 … 10⁶ (a NaN had solved to all-skip and
a NaN return, 1e308 to a return of −inf; above the envs' bound of 1 it prices adaptation out,
as tests of the solvers do)."""


def check_solvable(table: Table, what: str, clock: Clock | None = None) -> None:
    """Refuse what an oracle cannot solve exactly: cells no tabulation writes
    (:func:`~ut3_gym.replay.storage.check_cells`: a NaN in one TTT cell had been scored as no
    error, a negative abs_rel as a gain), or a ``clock`` of another stream length or action set
    than the table's (its costs would be another action's: a clock of ks (1, 1, 1, 1, 1) for a
    table of (1, 2, 4, 8, 16), checked exactly on the clock's integer ticks: a TTT-k action
    adds k step costs to the pass a reset costs). A ``ValueError`` naming ``what``."""
    ks: Any = getattr(getattr(table, "key", None), "ks", None)
    check_ks(ks, f"{what}: the table's")  # a key replaced by another object: its ks again
    T, nk = table.T, len(ks)
    try:
        check_cells(np.asarray(table.data), T, nk)
    except ValueError as err:
        raise ValueError(f"{what}: the table's cells: {err}") from None
    if clock is None:
        return
    if clock.n_frames != T:
        raise ValueError(f"{what}: the clock has {clock.n_frames} frames, the table {T}")
    same = len(clock.extra[0]) == nk + 2 and all(
        (row[1 + i] - row[-1]) * ks[0] == (row[1] - row[-1]) * k
        for row in clock.extra
        for i, k in enumerate(ks)
    )
    if not same:
        raise ValueError(
            f"{what}: the clock prices {len(clock.extra[0]) - 2} TTT actions other than the "
            f"table's ks = {list(ks)}: build the clock with the table's ks"
        )


class OracleResult(NamedTuple):
    actions: np.ndarray
    """[T] int64 optimal action per frame (0 skip, 1..|K| TTT-ks[a−1], |K|+1 reset)."""
    ret: float
    """The optimal return (sum of rewards)."""


@checked
def solve(table: Table, lam: Lam, profile: DeviceProfile, objective: str) -> OracleResult:
    """Optimal actions and return of the table's stream at reward weight ``lam`` [1/ms]
    (:data:`Lam`; the table's cells checked first, :func:`check_solvable`)."""
    check_solvable(table, "solve")
    T, ks = table.T, table.key.ks
    nk = len(ks)
    data = np.asarray(table.data, dtype=np.float64)
    abs_rel = np.nan_to_num(data[:, 0], nan=0.0)  # frames without ground truth: no depth term

    def err(label_rows: np.ndarray) -> np.ndarray:
        return abs_rel[label_rows]

    # Labels at frame t: index 0 = source, 1 + j·nk + i = (j, ks[i]) for j < t.
    # V holds V_{t+1} over labels of frame t+1 (1 + (t+1)·nk entries).
    V = np.zeros(1 + T * nk)
    policy: list[tuple[np.ndarray, np.ndarray]] = []
    for t in range(T - 1, -1, -1):
        n_lab = 1 + t * nk
        rows = held_rows(T, nk, t)
        c_skip = profile.step_cost_ms(objective, t, False, 0)
        skip = -err(rows) - lam * c_skip + V[:n_lab]
        ttt_rows = row_of(T, nk, t, np.arange(nk), t)
        ttt = np.array(
            [
                -abs_rel[ttt_rows[i]]
                - lam * profile.step_cost_ms(objective, t, True, ks[i])
                + V[1 + t * nk + i]
                for i in range(nk)
            ]
        )
        best_i = int(np.argmax(ttt))
        reset = np.full(n_lab, -abs_rel[t] - lam * profile.step_cost_ms(objective, t, True, 0))
        reset[0] = -np.inf  # at the source, reset is skip (ties go to skip)
        reset += V[0]
        choice = np.zeros(n_lab, np.int64)
        value = skip.copy()
        better = ttt[best_i] > value
        value = np.where(better, ttt[best_i], value)
        choice = np.where(better, 1 + best_i, choice)
        better = reset > value
        value = np.where(better, reset, value)
        choice = np.where(better, nk + 1, choice)
        policy.append((choice, value))
        V = np.concatenate([value, np.zeros(len(V) - n_lab)])
    policy.reverse()
    actions = np.zeros(T, np.int64)
    lab = 0
    for t in range(T):
        a = int(policy[t][0][lab])
        actions[t] = a
        if 1 <= a <= nk:
            lab = 1 + t * nk + (a - 1)
        elif a == nk + 1:
            lab = 0
    return OracleResult(actions=actions, ret=float(policy[0][1][0]))
