"""Deadline misses (``UT3StreamMiss-<Task>-v0``): the streaming clock, where a frame counts as
served only if an output *of that frame* is published by its deadline (Tempora, ICML'26).

System accuracy scores a miss as a1 = 0; served accuracy and abs_rel are over the served
frames; availability is the served fraction. Every outcome is a lag-0 cell of the table.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ut3_gym.envs.streaming import UT3StreamRTEnv


class UT3StreamMissEnv(UT3StreamRTEnv):
    """
    ## Description

    The deadline-miss protocol: the streaming clock of
    :class:`~ut3_gym.envs.streaming.UT3StreamRTEnv` (the same jobs, the same order of events),
    scored differently. Frame i is *served* when an output of frame i itself is published by
    its deadline (i + 1)·Δ, and then scored with the latest such output; otherwise it is a
    *miss* (a dropped frame, or one whose first pass ended after its deadline), and a stale
    depth map of an earlier frame does not count.

    ## Order of events

    As the streaming env: the job on frame f publishes its first pass's depth at p, and after
    TTT-k its adapted depth at E. Frame f is served by the adapted depth when E ≤ (f + 1)·Δ,
    by the first one when p ≤ (f + 1)·Δ < E, and missed when (f + 1)·Δ < p. Every other frame
    whose deadline falls in the job's window is a miss.

    ## Action and Observation Spaces

    As the streaming env's: ``Discrete(7)``; ``Box(10,)`` (the λ env's eight fields, then
    ``output_lag`` and ``frames_dropped``).

    ## Rewards

    ``reward`` = the frame's *system* a1 summed over the frames of the job's window: the a1 of
    frame f when served, 0 for every miss (Tempora's system accuracy). ``info`` adds
    ``served`` (whether f was served), ``n_served``, ``served_a1``, ``served_abs_rel`` (of f
    when served, else 0) besides the streaming env's fields. Shipped tables hold a1 to
    1/254 (packed): a replayed reward is within 1/508 of the live one per frame, exact on a
    float32 table.

    ## Episode End and Arguments

    As the streaming env (``fps``, ``speed``; there is no ``lam``).

    >>> import gymnasium as gym
    >>> import ut3_gym
    >>> env = gym.make("ut3_gym:UT3StreamMiss-Night-v0", split="test", backend="table")
    >>> obs, info = env.reset(options={"stream_seed": 1})
    >>> obs, reward, terminated, truncated, info = env.step(5)  # TTT-16: frame 1 is missed
    >>> info["served"], info["scored"]
    (True, [0, 1])

    ## Version History

    - v0: initial release.
    """

    trace_info: tuple[str, ...] = (
        *UT3StreamRTEnv.trace_info,
        "n_served",
        "served_a1",
        "served_abs_rel",
    )

    def __init__(self, task: Any = "Night", **kwargs: Any) -> None:
        if "lam" in kwargs:
            raise TypeError("the deadline-miss clock has no λ: its reward is the system a1")
        super().__init__(task, **kwargs)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        f = self._f
        obs, _, terminated, truncated, info = super().step(action)
        served = f in info["scored"]
        a1 = abs_rel = 0.0
        if served:
            at = info["scored"].index(f)  # the latest output of f by its deadline
            a1, abs_rel = info["scored_a1"][at], info["scored_abs_rel"][at]
            a1 = a1 if a1 == a1 else 0.0  # no ground truth: nothing to score
            abs_rel = abs_rel if abs_rel == abs_rel else 0.0
        info.update(served=served, n_served=int(served), served_a1=a1, served_abs_rel=abs_rel)
        return obs, float(a1), terminated, truncated, info

    def optimal_actions(self) -> np.ndarray:
        """[n_decisions] the deadline-miss oracle's actions for the current episode."""
        from ut3_gym.replay.streaming_oracle import solve_streaming

        return solve_streaming(self.table(), self.clock, miss=True).actions

    @property
    def oracle_inputs(self) -> dict[str, Any]:
        """What the oracle's decisions depend on besides the table (the board caches them)."""
        return {"clock": repr(self.clock), "miss": True}


def summarize_miss(trace: Any) -> dict[str, float]:
    """One deadline-miss episode: system a1 (a miss scores 0), served a1 and abs_rel (over the
    served frames), availability (the served fraction), TTT fraction, device time [ms per
    frame] and the return."""
    n = float(np.sum(trace["n_scored"]))  # every frame of the stream, once
    served = float(np.sum(trace["n_served"]))
    a1 = float(np.sum(trace["served_a1"]))
    return {
        "system_a1": a1 / n,
        "served_a1": a1 / served if served else float("nan"),
        "served_abs_rel": float(np.sum(trace["served_abs_rel"])) / served
        if served
        else float("nan"),
        "availability": served / n,
        "ttt_fraction": float(np.mean(np.asarray(trace["k"]) > 0)),
        "ms_per_frame": float(np.sum(trace["cost_ms"])) / n,
        "return": float(np.sum(trace["reward"])),
        "frames": int(n),
    }


__all__ = ["UT3StreamMissEnv", "summarize_miss"]
