"""Asynchronous adaptation (``UT3StreamAsync-<Task>-v0``): inference on every frame with the
newest *published* weights while one adapter runs TTT beside it, and its exact oracle.

Compute costs how long old weights stay in use, never a missing prediction (Alfarra et al.,
ICML'24; asynchronous TTA). Every outcome this clock needs is a cell of the scratch-mode table:
the published weights (j, k) on a later frame i, at lag 0.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

import numpy as np
from gymnasium import spaces
from pydantic import Field

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.schema import BOUNDS, check_call
from ut3_gym.envs.common import CLOCK, OBS_NAMES, action_index, check_can_step
from ut3_gym.envs.lam import UT3StreamEnv
from ut3_gym.envs.streaming import Fps, Speed
from ut3_gym.metrics import METRIC_NAMES
from ut3_gym.replay.oracle import check_solvable
from ut3_gym.replay.tables import Table, held_rows
from ut3_gym.ttt.clock import DEFAULT_FPS, Clock

ASYNC_OBS_NAMES = (*OBS_NAMES, "adapter_busy", "adapter_left")
"""Observation layout: the λ env's eight fields (frame i under the published weights), then
whether the adapter is busy and the fraction of its job still to run."""
DEFAULT_SHARE = 0.9
"""[-] The adapter's speed as a fraction of the device's. At the reference profile a pass
takes 10 ms of each 100 ms frame period (10 fps), and inference has priority: an adapter that
time-slices the one device gets the other 90 % (``share=1.0``: a device of its own)."""
Share = Annotated[float, Field(ge=BOUNDS["share"].lo, le=BOUNDS["share"].hi, allow_inf_nan=False)]
"""[-] The adapter's share of a device, in [0.05, 1] (a smaller share stretches the oracle's
time axis past memory)."""


class UT3StreamAsyncEnv(UT3StreamEnv):
    """
    ## Description

    The asynchronous protocol. Frames arrive every Δ = 1000/fps ms; every frame is inferred at
    once with the weights published by then (scored at lag 0: a pass fits a frame interval),
    while one *adapter* runs TTT beside inference. TTT-k launches a job that adapts the source
    weights for k steps on the frame just inferred (scratch, as the tables' states); the
    adapted weights (j, k) are published when the job ends and predict every later frame until
    replaced. Compute costs how long old weights stay in use, never a missing prediction.

    ## Order of events (exact, on the clock's 1 ms grid)

    - Frame i arrives at i·Δ. Weights whose job ended at or before i·Δ are published first;
      then frame i's pass runs under the published weights W (c_pass, scored at lag 0 with W).
    - After the pass (i·Δ + c_pass) the agent decides on frame i: skip; TTT-k, which launches
      a job on frame i ending at i·Δ + c_pass + ⌈k·c_step / share⌉; reset, which publishes
      the source weights at once (frame i + 1 is inferred with them) and cancels a running job.
    - One adapter: while a job runs, a TTT request is a skip (``info["action_mask"]`` and
      :meth:`action_masks` say which actions act). At the source weights with no job running,
      reset is skip.
    - Costs are the device profile's divided by ``speed``, each rounded to whole ticks.

    ## Action Space

    As :class:`~ut3_gym.envs.lam.UT3StreamEnv`: ``Discrete(7)``, 0 skip, 1–5 TTT-k with
    k ∈ (1, 2, 4, 8, 16), 6 reset.

    ## Observation Space

    ``Box(10,)`` float32: the λ env's eight fields for frame i under W (``frames_since_keyframe``
    and ``last_k`` describe W: frames since its frame j, its k), then ``adapter_busy`` (0 or 1)
    and ``adapter_left`` (the fraction of the running job still to run, 0 when idle). A
    scheduler trained on the λ env's eight fields reads the prefix.

    ## Rewards

    ``reward = −abs_rel`` of frame i under W (0 without ground truth); no λ. ``info`` holds frame
    i's metrics, ``k`` (the TTT launched, 0 if none), ``masked`` (a TTT request the busy adapter
    turned into a skip), ``published`` (weights published before frame i's pass, as
    ``[j, k]``, ``[]`` for the source after a reset, or None), ``cost_ms`` (device time this
    decision spends: the pass, plus the job's steps) and ``action_mask`` for the next decision.

    ## Episode End

    ``terminated`` after the last frame's decision (one step per frame).

    ## Arguments

    Those of :class:`~ut3_gym.envs.lam.UT3StreamEnv` (``cost`` must be ``profile``; there is no
    ``lam``), plus ``fps`` [Hz] (default 10), ``speed`` (default 1) and ``share`` (default
    :data:`DEFAULT_SHARE`).

    >>> import gymnasium as gym
    >>> import ut3_gym
    >>> env = gym.make("ut3_gym:UT3StreamAsync-Night-v0", split="test", backend="table")
    >>> obs, info = env.reset(options={"stream_seed": 1})
    >>> obs.shape, info["action_mask"].tolist()
    ((10,), [1, 1, 1, 1, 1, 1, 1])
    >>> obs, reward, terminated, truncated, info = env.step(5)  # TTT-16: the adapter is busy
    >>> info["action_mask"].tolist()
    [1, 0, 0, 0, 0, 0, 1]

    ## Version History

    - v0: initial release.
    """

    obs_names = ASYNC_OBS_NAMES
    clock = CLOCK  # checked whenever it is set (ut3_gym.envs.common.CLOCK)
    trace_info = ("masked",)

    def __init__(
        self,
        task: Any = "Night",
        *,
        fps: Fps = DEFAULT_FPS,
        speed: Speed = 1.0,
        share: Share = DEFAULT_SHARE,
        cost: str = "profile",
        **kwargs: Any,
    ) -> None:
        if cost != "profile":
            raise ValueError(
                f"the asynchronous clock runs on a device profile; cost={cost!r} is not "
                "supported (valid: 'profile')"
            )
        if "lam" in kwargs:
            raise TypeError("the asynchronous clock has no λ: its reward is −abs_rel per frame")
        mine = {"task": task, "fps": fps, "speed": speed, "share": share, "cost": cost}
        check_call(UT3StreamAsyncEnv.__init__, mine, f"{type(self).__name__}({task})")
        super().__init__(task, lam=0.0, cost="profile", **kwargs)
        self.fps, self.speed, self.share = float(fps), float(speed), float(share)
        self.metadata = {**self.metadata, "render_fps": self.fps}
        self.clock = self._make_clock(self.length)  # refuses a pass longer than a frame
        base = self.observation_space
        assert isinstance(base, spaces.Box)
        lo = np.concatenate([base.low, np.zeros(2, np.float32)])
        hi = np.concatenate([base.high, np.ones(2, np.float32)])
        self.observation_space = spaces.Box(lo, hi, dtype=np.float32)

    def _make_clock(self, n_frames: int) -> Clock:
        return Clock.from_profile(
            self.profile, self.objective, self.ks, n_frames, self.fps, self.speed, check_lag=False
        )

    def ready_tick(self, i: int, a: int) -> int:
        """[ticks] When a job launched by action ``a`` (TTT) on frame ``i`` publishes."""
        return ready_tick(self.clock, i, a, self.share)

    # -- Gymnasium API -------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = super().reset(seed=seed, options=options)
        if self.clock.n_frames != self._T:
            self.clock = self._make_clock(self._T)
        self._job: tuple[Any, int, int, int] | None = None  # (label, launch, ready, k)
        info["action_mask"] = self.action_masks()
        return np.concatenate([obs, np.zeros(2, np.float32)]), info

    def action_masks(self) -> np.ndarray:
        """[n_actions] int8: 1 where the action acts at the next decision (TTT only while the
        adapter is idle); MaskablePPO's hook."""
        mask = np.ones(self._n_actions, np.int8)
        if getattr(self, "_job", None) is not None:
            mask[1:-1] = 0
        return mask

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        check_can_step(self)
        assert self._backend is not None and self._stream is not None  # checked above
        a = action_index(action, self._n_actions)
        self._apply_threads()
        backend, i, held = self._backend, self._t, self._label
        values = self._values(held, i)  # frame i's pass under the published weights
        reset_action = self._n_actions - 1
        masked = self._job is not None and 0 < a < reset_action
        k, adapter_ms = 0, 0.0
        if masked:
            a = 0
        elif 0 < a < reset_action:
            k = self.ks[a - 1]
            label = backend.adapt(held, i, k, keep=held)
            launch = i * self.clock.frame + self.clock.inference[i]
            self._job = (label, launch, self.ready_tick(i, a), k)
            adapter_ms = self.clock.extra[i][a] - self.clock.extra[i][reset_action]
            adapter_ms *= self.clock.tick_ms
        elif a == reset_action:
            self._label, self._job, self._k = None, None, 0
        m = values[:7]
        valid = m[0] == m[0]
        reward = -(m[0] if valid else 0.0)
        cost_ms = self.clock.inference[i] * self.clock.tick_ms + adapter_ms
        backend.take_wall_ms()
        self._history.append((float(self._stream.intensity[i]), values[7], k > 0))
        self._t = i + 1
        terminated = self._t >= self._T
        published = None
        if not terminated:
            published = self._publish(self._t)
            self._since += 1
        info: dict[str, Any] = dict(zip(METRIC_NAMES, m, strict=True))
        info.update(
            cost_ms=cost_ms,
            k=k,
            keyframe=k > 0,
            masked=masked,
            published=published,
            valid=valid,
            intensity=self._intensity[i],
            kind=self._stream.kind[i],
            frame=i,
            stream_seed=self._stream.seed,
            action_mask=self.action_masks(),
        )
        if terminated:
            return np.zeros(len(ASYNC_OBS_NAMES), np.float32), reward, True, False, info
        obs = self._observe(self._label, self._t, self._adapter_fields(self._t))
        return obs, reward, False, False, info

    def _publish(self, i: int) -> list[int] | None:
        """Publish a job that ended by frame i's arrival; its [j, k], or None."""
        job = self._job
        if job is None or job[2] > i * self.clock.frame:
            return None
        label, _, _, k = job
        self._label, self._job, self._k = label, None, k
        j = label[0] if isinstance(label, tuple) and isinstance(label[0], int) else i
        self._since = i - j - 1  # step() adds the frame
        return [int(j), int(k)]

    def _adapter_fields(self, i: int) -> tuple[float, float]:
        job = self._job
        if job is None:
            return 0.0, 0.0
        _, launch, ready, _ = job
        left = (ready - i * self.clock.frame) / max(1, ready - launch)
        return 1.0, min(1.0, max(0.0, left))

    def optimal_actions(self) -> np.ndarray:
        """[T] the asynchronous oracle's actions for the current episode (its table)."""
        return solve_async(self.table(), self.clock, self.share)[0]

    @property
    def oracle_inputs(self) -> dict[str, Any]:
        """What the oracle's decisions depend on besides the table (the board caches them)."""
        return {"clock": repr(self.clock), "share": self.share}


def ready_tick(clock: Clock, i: int, a: int, share: float) -> int:
    """[ticks] When TTT action ``a`` launched on frame ``i`` publishes: after frame i's pass,
    its k steps at the adapter's ``share`` of the device (whole ticks)."""
    steps = clock.extra[i][a] - clock.extra[i][-1]  # k·c_step: TTT-k's extra less a pass
    return i * clock.frame + clock.inference[i] + math.ceil(steps / share - 1e-9)


def _offer(best: np.ndarray, choice: np.ndarray, value: Any, a: int, cols: Any) -> None:
    """Where ``value`` beats ``best[:, cols]``, take it and record action ``a`` (ties: the
    earlier offer, i.e. the lower action)."""
    better = value > best[:, cols]
    best[:, cols] = np.where(better, value, best[:, cols])
    choice[:, cols] = np.where(better, a, choice[:, cols])


@checked
def solve_async(
    table: Table,
    clock: Clock,
    share: Annotated[float, Field(ge=BOUNDS["share"].lo, le=BOUNDS["share"].hi)],
) -> tuple[np.ndarray, float]:
    """The return-maximizing actions [T] and return of the table's stream on the asynchronous
    clock, by exact dynamic programming, backward over frames.

    A state at frame i (after publication) is (W, J): the published weights W (source, or
    (j, k) with j < i; index 1 + j·|K| + k_index as :func:`~ut3_gym.replay.tables.held_rows`)
    and the running job J (none, or (d, k): launched d frames ago, not yet published). Then

        V_i(W, J) = −abs_rel(W, i) + max_a V_{i+1}(publish(next(W, J, a)))

    vectorized over W; a TTT request while J runs is a skip, reset publishes the source and
    cancels J, ties go to the lowest action (skip first).
    """
    check_solvable(table, "solve_async", clock)
    T, ks = table.T, table.key.ks
    nk = len(ks)
    reset_action = nk + 1
    ready = np.array([[ready_tick(clock, i, a, share) for a in range(1, nk + 1)] for i in range(T)])
    # H: the most frames a job stays unpublished after its launch frame.
    # A job unpublished past the episode's end is one state to the end: H ≤ T is exact, and
    # bounds the oracle whatever the profile's costs.
    H = max(1, min(T, int(np.max(-(-ready // clock.frame) - np.arange(T)[:, None]))))
    S = 1 + H * nk  # slot 0: no job; 1 + (d − 1)·nk + kx: launched d frames ago with ks[kx]
    abs_rel = np.nan_to_num(np.asarray(table.data[:, 0], np.float64), nan=0.0)
    V = np.zeros((1 + nk * T, S))  # V_T
    choices: list[np.ndarray] = [np.zeros(0)] * T
    for i in range(T - 1, -1, -1):
        L = 1 + nk * i
        err = abs_rel[held_rows(T, nk, i)]  # [L]
        nxt = (i + 1) * clock.frame
        best = np.full((L, S), -np.inf)
        choice = np.zeros((L, S), np.int8)

        # No job running: skip, TTT-k (published by frame i + 1 or still running), reset.
        _offer(best, choice, V[:L, 0:1], 0, slice(0, 1))
        for kx in range(nk):
            if ready[i, kx] <= nxt:
                value = np.full((L, 1), V[1 + i * nk + kx, 0])
            else:
                value = V[:L, 1 + kx : 2 + kx]  # d = 1 at frame i + 1
            _offer(best, choice, value, 1 + kx, slice(0, 1))
        # A job (d, kx) running since frame j = i − d: skip carries it (or publishes it).
        for d in range(1, H + 1):
            j = i - d
            for kx in range(nk):
                s = 1 + (d - 1) * nk + kx
                if j < 0 or ready[j, kx] <= i * clock.frame:
                    continue  # not a state: it would have been published at frame i
                if ready[j, kx] <= nxt:
                    value = np.full((L, 1), V[1 + j * nk + kx, 0])
                elif d < H:
                    value = V[:L, s + nk : s + nk + 1]
                else:
                    continue
                _offer(best, choice, value, 0, slice(s, s + 1))
        reset = np.full((L, S), V[0, 0])
        reset[0, 0] = -np.inf  # at the source with no job, reset is skip
        _offer(best, choice, reset, reset_action, slice(None))
        V = best - err[:, None]
        choices[i] = choice
    actions = np.zeros(T, np.int64)
    w, s = 0, 0
    for i in range(T):
        a = int(choices[i][w, s])
        actions[i] = a
        # The state at frame i + 1, published first.
        if a == reset_action:
            w, s = 0, 0
            continue
        if a > 0 and s == 0:
            job: tuple[int, int] | None = (i, a - 1)
        elif s:
            d, kx = (s - 1) // nk + 1, (s - 1) % nk
            job = (i - d, kx)
        else:
            job = None
        if job is None:
            continue
        j, kx = job
        if ready[j, kx] <= (i + 1) * clock.frame:
            w, s = 1 + j * nk + kx, 0
        else:
            s = 1 + (i - j) * nk + kx
    return actions, float(V[0, 0])


__all__ = ["ASYNC_OBS_NAMES", "DEFAULT_SHARE", "UT3StreamAsyncEnv", "ready_tick", "solve_async"]
