"""The clairvoyant oracle: the return-maximizing schedule of a stream, by exact dynamic
programming over the table's weight states.

At frame t the weights are the source (label ``None``) or (j, k) with j < t. Skip keeps the
label, TTT-k makes it (t, k) — whatever the label was (scratch) — and reset makes it the source.
So V_t(L) = max(skip(L) + V_{t+1}(L), max_k ttt_k + V_{t+1}((t, k)), reset(L) + V_{t+1}(source)),
O(T²·|K|) work, vectorized per frame. It is the leaderboard's upper bound, not a competitor.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ut3_gym._internal.schema import SchemaError
from ut3_gym.replay.tables import Table, held_rows, row_of
from ut3_gym.ttt.cost import DeviceProfile


class OracleResult(NamedTuple):
    actions: np.ndarray
    """[T] int64 optimal action per frame (0 skip, 1..|K| TTT-ks[a−1], |K|+1 reset)."""
    ret: float
    """The optimal return (sum of rewards)."""


def solve(table: Table, lam: float, profile: DeviceProfile, objective: str) -> OracleResult:
    """Optimal actions and return of the table's stream at reward weight ``lam`` [1/ms]
    (a finite number ≥ 0: a NaN had solved to all-skip and a NaN return; above the envs'
    bound of 1 it prices adaptation out, as tests of the solver do)."""
    number = isinstance(lam, int | float | np.integer | np.floating)
    if isinstance(lam, bool | np.bool_) or not number or not 0 <= lam < float("inf"):
        raise SchemaError(f"solve: lam = {lam!r}; valid: a finite number ≥ 0 [1/ms]")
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
