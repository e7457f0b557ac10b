"""The streaming oracle: the return-maximizing schedule of a stream under the streaming clock,
by exact dynamic programming over decision points.

A decision point is (f, s, W): the job on frame f started at tick s under weights W. Given
(f, s) the job's timing under each action is fixed (:func:`~ut3_gym.ttt.clock.plan_job`),
so the reachable (f, s) pairs form a DAG ordered by f; W only changes which table rows score
the frames. Backward over f:

    V(f, s)[W] = max_a  −(abs_rel of the frames scored with f's outputs) + V(next(f, s, a))[W'],

vectorized over the weight labels W of frame f (source, and (j, k) for j < f), with W' = W for
skip, (f, k) for TTT-k and the source for reset (at the source reset is skip, and ties go to
skip). Time is exact on the clock's 1 ms grid, so the oracle's return is exactly what the env
gives for its actions (up to float32 sums). It is the streaming board's upper bound.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ut3_gym._internal.arguments import checked
from ut3_gym.metrics import METRIC_NAMES
from ut3_gym.replay.oracle import Lam, check_solvable
from ut3_gym.replay.storage import N_BASE
from ut3_gym.replay.tables import Table, held_rows, row_of
from ut3_gym.ttt.clock import LAG_MAX, Clock, Job, Segment, plan_job

STATES_MAX = 50_000
"""Decision points (f, s) the oracle holds at most (≈ 400 MB of values and choices)."""
A1_COLUMN = METRIC_NAMES.index("a1")
"""The table column of a1 at lag 0."""


class StreamingOracleResult(NamedTuple):
    actions: np.ndarray
    """[n_decisions] int64 optimal action per decision (0 skip, 1..|K| TTT, |K|+1 reset)."""
    ret: float
    """The optimal return (−sum of abs_rel over every scored frame, minus lam·ms)."""
    n_states: int
    """Decision points (f, s) reachable from the start."""


def _seg_sum(csum: np.ndarray, f: int, seg: Segment) -> np.ndarray:
    """Sum over the frames of ``seg`` of an output of frame f: csum [..., L + 2] over lags."""
    if seg.last < seg.first:
        return np.zeros(csum.shape[:-1])
    lo, hi = seg.first - f, seg.last - f
    if hi > LAG_MAX:
        raise ValueError(f"a segment reaches lag {hi} > LAG_MAX = {LAG_MAX}")
    return csum[..., hi + 1] - csum[..., lo]


@checked
def solve_streaming(
    table: Table, clock: Clock, lam: Lam = 0.0, miss: bool = False
) -> StreamingOracleResult:
    """Optimal decisions and return of the table's stream on ``clock``.

    Args:
        table: the stream's table (format 2: lagged abs_rel columns).
        clock: the episode's clock (fps, speed, profile costs).
        lam: [1/ms] optional price of device time (the env's ``lam``; 0 by default).
        miss: deadline-miss scoring (:mod:`ut3_gym.envs.miss`): a job earns the a1 of its own
            frame f under the output that serves f by its deadline (the first output when f
            is in its ``before`` segment, the adapted one in ``after``), 0 when f is missed;
            every other frame of its window is a miss (0).
    """
    check_solvable(table, "solve_streaming", clock)
    T, ks = table.T, table.key.ks
    nk = len(ks)
    cols = [0, *range(N_BASE, N_BASE + LAG_MAX)]
    lagged = np.nan_to_num(np.asarray(table.data[:, cols], dtype=np.float64), nan=0.0)
    csum = np.zeros((len(lagged), LAG_MAX + 2))
    np.cumsum(lagged, axis=1, out=csum[:, 1:])
    n_actions = nk + 2

    # Reachable decision points, by frame.
    jobs: dict[tuple[int, int], list[Job]] = {}
    frontier = {(0, 0)}
    by_frame: dict[int, set[int]] = {}
    while frontier:
        nxt_frontier: set[tuple[int, int]] = set()
        for f, s in frontier:
            if (f, s) in jobs:
                continue
            js = [plan_job(clock, f, s, a) for a in range(n_actions)]
            jobs[(f, s)] = js
            if len(jobs) > STATES_MAX:  # values and choices: ≤ 8 kB a decision point
                raise ValueError(
                    f"the streaming oracle of this clock (frame interval "
                    f"{clock.frame * clock.tick_ms:g} ms, its profile's costs) reaches more than "
                    f"{STATES_MAX} decision points (the shipped settings reach ≈ 4 000); lower "
                    "speed or the profile's costs, or raise fps"
                )
            by_frame.setdefault(f, set()).add(s)
            nxt_frontier.update(j.next for j in js if j.next is not None)
        frontier = nxt_frontier

    values: dict[tuple[int, int], np.ndarray] = {}
    choices: dict[tuple[int, int], np.ndarray] = {}
    a1 = np.nan_to_num(np.asarray(table.data[:, A1_COLUMN], dtype=np.float64), nan=0.0)
    for f in sorted(by_frame, reverse=True):
        held = csum[held_rows(T, nk, f)]  # [n_lab, L + 2]
        if miss:
            held_a1 = a1[held_rows(T, nk, f)]  # [n_lab]: lag 0
        n_lab = len(held)
        ttt_rows = row_of(T, nk, f, np.arange(nk), f)
        for s in by_frame[f]:
            js = jobs[(f, s)]
            best = np.full(n_lab, -np.inf)
            choice = np.zeros(n_lab, np.int64)
            for a, job in enumerate(js):
                cont = values.get(job.next) if job.next is not None else None
                cost = lam * (job.end - s) * clock.tick_ms if lam else 0.0
                if miss:
                    pre = held_a1 if job.before.first <= f <= job.before.last else np.zeros(n_lab)
                else:
                    pre = -_seg_sum(held, f, job.before) - cost
                if a == 0:
                    val = pre + (0.0 if cont is None else cont[:n_lab])
                else:
                    final = ttt_rows[a - 1] if a <= nk else f
                    new_index = 1 + f * nk + (a - 1) if a <= nk else 0
                    if miss:
                        post = float(a1[final]) if job.after.first <= f <= job.after.last else 0.0
                    else:
                        post = -float(_seg_sum(csum[final], f, job.after))
                    val = pre + post + (0.0 if cont is None else cont[new_index])
                    if a == nk + 1:
                        val = np.asarray(val, dtype=np.float64).copy()
                        val[0] = -np.inf  # at the source reset is skip
                better = val > best
                best = np.where(better, val, best)
                choice = np.where(better, a, choice)
            values[(f, s)] = best
            choices[(f, s)] = choice

    actions = []
    state: tuple[int, int] | None = (0, 0)
    lab = 0
    while state is not None:
        f, _ = state
        a = int(choices[state][lab])
        actions.append(a)
        if 1 <= a <= nk:
            lab = 1 + f * nk + (a - 1)
        elif a == nk + 1:
            lab = 0
        state = jobs[state][a].next
    return StreamingOracleResult(
        actions=np.array(actions, np.int64), ret=float(values[(0, 0)][0]), n_states=len(jobs)
    )
